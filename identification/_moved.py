"""Old module paths kept for one release: ``import identification.campaign_setup`` still works,
with a :class:`DeprecationWarning` naming the module's new place.

The flat package became a core (``measurements``, ``fit``, ``project``, ``outputs``, ``report``,
``commands``) and its clients (``delta4``, ``linear_delta``).
"""

from __future__ import annotations

from delta_pin._moved import install

#: Old module -> new module.
MOVED_MODULES = {
    "identification.atomic_output": "identification.outputs.atomic_output",
    "identification.calibrate_command": "identification.commands.calibrate",
    "identification.calibration_procedure": "identification.delta4.procedure",
    "identification.calibration_project": "identification.project",
    "identification.calibration_report": "identification.report.report_page",
    "identification.campaign_duration": "identification.delta4.duration",
    "identification.campaign_files": "identification.delta4.files",
    "identification.campaign_setup": "identification.delta4.setup",
    "identification.campaign_validation": "identification.delta4.validation",
    "identification.campaign_view": "identification.delta4.view",
    "identification.cramer_rao": "identification.delta4.cramer_rao",
    "identification.edge_averaging": "identification.delta4.edge_averaging",
    "identification.edge_stage": "identification.delta4.edge_stage",
    "identification.firmware_export": "identification.linear_delta.firmware_export",
    "identification.first_order_model": "identification.delta4.first_order_model",
    "identification.first_order_study": "identification.delta4.studies.first_order_study",
    "identification.laser_measurements": "identification.delta4.laser",
    "identification.least_squares_fit": "identification.fit.least_squares",
    "identification.measurement_files": "identification.project.measurement_files",
    "identification.measurement_plan": "identification.delta4.planner",
    "identification.noise_models": "identification.delta4.noise_models",
    "identification.observability": "identification.fit.observability",
    "identification.plane_stage": "identification.delta4.plane_stage",
    "identification.project_commands": "identification.commands.project",
    "identification.project_planning": "identification.project.planning",
    "identification.protocols": "identification.delta4.protocols",
    "identification.reference_campaign": "identification.delta4.reference_campaign",
    "identification.result_comparison": "identification.outputs.result_comparison",
    "identification.run_record": "identification.outputs.run_record",
    "identification.sensor_studies": "identification.delta4.studies.sensor_studies",
    "identification.simulator": "identification.delta4.simulator",
    "identification.studies": "identification.delta4.studies.runner",
    "identification.target_frame": "identification.delta4.target_frame",
}

install(MOVED_MODULES)
