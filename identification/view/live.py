"""The fit watched live: the robot and every row redrawn at each evaluation's estimate.

:class:`LiveCalibrationView` is a ``CalibrationProblem.solve(callback=)``: it draws the project's
rows under the nominal model (a ghost) and under the current estimate (the ``calibrated`` model),
and at each evaluation evaluates the estimate on a kinematics of its own, so the solver's state is
never touched. The errors keep the nominal model's magnification while the fit runs (they shrink
as it converges); :meth:`LiveCalibrationView.show_solution` draws the solution at the end, its
outliers marked and its noise in use, with the animation over the poses.
"""

from __future__ import annotations

import viz
from identification.project.problem import CalibrationProblem, CalibrationSolution, EvaluationState
from identification.view.drawing import CalibrationDrawing
from identification.view.scene import ModelState, calibration_scene, model_kinematics, nominal_values, solution_models

__all__ = ["LiveCalibrationView"]


class LiveCalibrationView:
    """A solve callback that redraws the fit at the current estimate.

    Args:
        viewer: Where to draw (a live server, or headless for a test).
        problem: The problem whose rows are drawn (a problem of the same project as the one being
            solved; the view reads its rows and noise, and evaluates them on its own kinematics).
        every: Redraw every ``every``-th evaluation.

    Attributes:
        updates: Number of redraws so far.
        last: The last state drawn, or None.
    """

    def __init__(self, viewer: viz.SceneViewer, problem: CalibrationProblem, every: int = 1) -> None:
        if every < 1:
            raise viz.VizError(f"every must be at least 1 evaluation, got {every}")
        self.viewer = viewer
        self.problem = problem
        self.every = int(every)
        self.updates = 0
        self.last: EvaluationState | None = None
        self._kinematics = {"calibrated": model_kinematics(problem)}
        nominal = nominal_values(problem)
        scene = calibration_scene(problem, [ModelState("calibrated", "current estimate", nominal),
                                            ModelState("nominal", "nominal", nominal)], kinematics=self._kinematics)
        self._magnification = scene.models[0].magnification
        self.drawing = CalibrationDrawing(viewer, problem.kinematics.robot)
        self.drawing.draw(scene, animate=False, models={"calibrated": self._kinematics["calibrated"].model})
        self.drawing.aim_live_camera(scene)

    def __call__(self, state: EvaluationState) -> None:
        """Redraw at ``state`` (every ``every``-th evaluation)."""
        if (state.evaluation - 1) % self.every:
            return
        values = {**nominal_values(self.problem), **dict(zip(state.keys, map(float, state.x)))}
        current = ModelState("calibrated", "current estimate", values, magnification=self._magnification)
        scene = calibration_scene(self.problem, [current], kinematics=self._kinematics)
        self.drawing.update(scene.models[0])
        self.updates += 1
        self.last = state

    def show_solution(self, solution: CalibrationSolution) -> None:
        """Draw a solution: the calibrated model (its outliers, its noise in use) and the nominal
        one, with the animation over the poses."""
        scene = calibration_scene(solution.problem, solution_models(solution))
        self.drawing.draw(scene)
        self.drawing.aim_live_camera(scene)
