"""Looking at a calibration: every measurement row as the model predicts it and as it was read.

:mod:`identification.view.scene` evaluates a problem under the nominal and the calibrated model
(plain arrays, in the world); :mod:`identification.view.drawing` draws that with :mod:`viz` (live,
or one standalone page); :mod:`identification.view.live` redraws a fit as it runs
(``calibrate --view``). The viewer is optional: ``pip install "delta-pin[viz]"``.
"""

from delta_pin._moved import export_lazily

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor meshcat).
_EXPORTS = {
    "identification.view.drawing": ("CalibrationDrawing", "robot_visuals", "scene_page", "solution_scene_html"),
    "identification.view.live": ("LiveCalibrationView",),
    "identification.view.scene": (
        "NOISE_RED", "CalibrationScene", "MeasurementLayer", "ModelScene", "ModelState", "calibration_scene",
        "magnification_for", "model_kinematics", "nominal_values", "result_models", "solution_models",
    ),
}

export_lazily(__name__, _EXPORTS)

__all__ = sorted({name for names in _EXPORTS.values() for name in names})
