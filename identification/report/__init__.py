"""The self-contained HTML report page of a calibration."""

from identification.report.report_page import (
    MisfitTest,
    ParameterRow,
    PositioningMap,
    ReportData,
    ResidualSet,
    project_report,
    project_report_data,
    render_report,
    write_report,
)

__all__ = [
    "MisfitTest",
    "ParameterRow",
    "PositioningMap",
    "ReportData",
    "ResidualSet",
    "project_report",
    "project_report_data",
    "render_report",
    "write_report",
]
