"""A calibration project: ``calibration.toml``, its measurement files, the problem and its solution,
resampling, and planning on it."""
