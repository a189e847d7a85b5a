"""The core commands of ``delta-calib``: ``calibrate`` any project, and ``bound``, ``plan``, ``noise`` on it."""
