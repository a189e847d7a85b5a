"""What the commands write and read back: text, CSV and JSON files, atomic output sets, run records,
result comparison, and the outputs clients add to ``calibrate``."""

from delta_pin._moved import export_lazily

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor SciPy).
_EXPORTS = {
    "identification.outputs.atomic_output": (
        "TEMPORARY_SUFFIX", "OutputError", "OutputSet", "Terminated", "remove_stale_temporaries", "signals_raise",
    ),
    "identification.outputs.result_comparison": (
        "THRESHOLD_STD", "IdentifiedValues", "KeyComparison", "ResultComparison", "compare_files", "compare_results",
        "format_comparison", "read_result",
    ),
    "identification.outputs.run_record": (
        "PACKAGES", "FileCheck", "FileRecord", "RecordCheck", "RunRecord", "check_record", "package_versions",
        "record_run", "sha256_file",
    ),
    "identification.outputs.solution_outputs": (
        "OutputOption", "RenderedOutput", "SolutionOutput", "register_output", "registered_outputs",
    ),
    "identification.outputs.text_files": (
        "MAX_JSON_DEPTH", "MAX_JSON_DIGITS", "MAX_ROWS", "CsvRow", "csv_header", "csv_rows", "describe_json", "read_json",
        "read_parameters_json", "read_text", "render_json", "write_bytes_atomic", "write_json", "write_text_atomic",
    ),
}

export_lazily(__name__, _EXPORTS)

__all__ = sorted({name for names in _EXPORTS.values() for name in names})
