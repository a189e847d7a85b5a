"""The self-contained HTML report page of a calibration."""

from delta_pin._moved import export_lazily

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor SciPy).
_EXPORTS = {
    "identification.report.report_page": (
        "MisfitTest", "ParameterRow", "PositioningMap", "ReportData", "ResidualSet", "project_report",
        "project_report_data", "render_report", "write_report",
    ),
}

export_lazily(__name__, _EXPORTS)

__all__ = sorted({name for names in _EXPORTS.values() for name in names})
