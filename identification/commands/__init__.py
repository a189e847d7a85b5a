"""The core commands of ``delta-calib``: ``calibrate`` and ``resolve`` any project, ``compare`` two results,
and the planning and noise study of any project that ``plan --project`` and ``study --project`` hand over to."""
