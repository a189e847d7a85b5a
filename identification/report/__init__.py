"""The self-contained HTML report page of a calibration."""
