"""The linear delta printer, a client of the core: its firmware export
(:mod:`~identification.linear_delta.firmware_export`) of the firmware's own refit
(:mod:`~identification.linear_delta.firmware_refit`), offered by ``delta-calib calibrate`` as an
output (:mod:`~identification.linear_delta.calibrate_output`), and ``delta-calib import klipper``
(:mod:`~identification.linear_delta.commands`), which reads a printer.cfg into a project
(:mod:`~identification.linear_delta.klipper_import`)."""
