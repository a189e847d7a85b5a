"""The report page of the Delta 4's two-stage calibration: the core's page, filled by the stages.

:func:`delta_report_data` fills :class:`~identification.report.report_page.ReportData` from a
two-stage result: the parameters beside their Cramer-Rao bound, both stages' residuals and
misfit tests, and the positioning error over the workspace before and after. The misfit tests are
the calibration's own (``result.json``'s ``misfit``) whenever it tested a stage against the noise
the page states, so the page and ``result.json`` give the same verdict by the same rule
(:func:`~identification.fit.statistics.chi_square_test`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from identification.fit.statistics import block_diagonal, chi_square_test
from identification.report.report_page import MisfitTest, ParameterRow, PositioningMap, ReportData, ResidualSet

__all__ = ["WHOLE_ROBOT_VIEW_JS", "delta_report_data"]

#: Script for a meshcat page: a camera that frames the whole Delta (base, arms, plane, cylinders).
#: meshcat's camera reads three.js' y-up axes: world (x, y, z) is (x, z, -y).
WHOLE_ROBOT_VIEW_JS = (
    "viewer.camera.position.set(0.55, 0.3, 0.8); viewer.controls.target.set(0.0, -0.32, 0.0); "
    "viewer.controls.update(); viewer.set_dirty();"
)


def _misfit_tests(name: str, recorded: Mapping | None, stated: float | None, sigma: float, residuals: np.ndarray,
                  n_parameters: int, detail: str) -> list[MisfitTest]:
    """A stage's misfit tests: the calibration's own when it tested against this noise, else the residuals'.

    Args:
        name: The stage, as the page names it.
        recorded: The stage's tests in ``result.misfit`` (``{"residuals": {...}, "spreads": {...}}``),
            or None.
        stated: The noise the calibration tested against (the set-up's std, SI), or None.
        sigma: The noise this page states, std (SI).
        residuals: The stage's residuals, each divided by its std relative to ``sigma``.
        n_parameters: Parameters the stage identified.
        detail: The noise in words.
    """
    if recorded and stated is not None and math.isclose(stated, sigma, rel_tol=1e-9):
        # stage 2's statistic carries stage 1's uncertainty: recomputing it here would differ
        return [MisfitTest.of(name if test == "residuals" else f"{name}, visit {test}",
                              chi_square_test(values["chi_square"], values["dof"]), detail)
                for test, values in recorded.items()]
    statistic = float(np.sum((residuals / sigma) ** 2))
    return [MisfitTest.of(name, chi_square_test(statistic, residuals.size - n_parameters), detail)]


def delta_report_data(
    result,
    setup,
    plane=None,
    edges=None,
    *,
    truth_mm_deg: Mapping[str, float] | None = None,
    noise_mm: float | None = None,
    edge_noise_deg: float | None = None,
    noise_kind: str = "uniform",
    combine: str = "paper",
    scene: bool = True,
    title: str = "Delta 4 calibration report",
    facts: Mapping[str, str] | None = None,
) -> ReportData:
    """Fill :class:`ReportData` for the Delta 4's two-stage calibration.

    Args:
        result: The :class:`~identification.delta4.procedure.CalibrationResult`.
        setup: The campaign set-up.
        plane: Stage-1 readings (or None).
        edges: Stage-2 readings (or None).
        truth_mm_deg: True errors of a simulation (mm, deg); with it the positioning error is the
            true robot's, before and after compensation; without it, "before" is the identified
            model's prediction of the nominal controller's error and "after" the 1-sigma position
            uncertainty the identification leaves.
        noise_mm: Stated noise of one distance reading: the half-width of the law, mm (the
            misfit test and the bounds need it). When it is the set-up's ``sensor.noise_mm``, the
            page shows the calibration's tests; another value tests the residuals against it here.
        edge_noise_deg: Stated noise of one joint at an edge detection, half-width, deg (likewise
            against ``sensor.edge_noise_deg``).
        noise_kind: "uniform" (amplitude = half-width) or "gaussian" (amplitude = std).
        combine: The fit's combination of a knot's visits (as given to ``calibrate``).
        scene: Embed the 3D scene of the campaign under the identified parameters.
        title: Page title.
        facts: Extra lines for the header.
    """
    from delta_pin import from_si, to_si
    from identification.delta4.cramer_rao import edge_stage_bound, plane_stage_bound
    from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
    from identification.delta4.laser import LaserSensor
    from identification.delta4.noise_models import NoiseModel
    from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
    from identification.delta4.procedure import (
        calibration_kinematics,
        campaign_planner,
        campaign_robot,
        compensated_commands,
    )

    def std_of(amplitude: float | None, scale: float) -> float | None:
        if amplitude is None or amplitude <= 0:
            return None
        return amplitude * scale / (math.sqrt(3.0) if noise_kind == "uniform" else 1.0)

    sigma_plane = std_of(noise_mm, 1e-3)
    sigma_joint = std_of(edge_noise_deg, math.pi / 180.0)
    robot = campaign_robot(setup)
    nominal = calibration_kinematics(robot, setup)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    identified_si = to_si(dict(result.parameters))
    point = {k: v for k, v in identified_si.items()}
    bounds: dict[str, float] = {}
    residuals, misfit, singular = [], [], {}
    if plane is not None and result.plane is not None:
        visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
        stage = PlaneStage(nominal, visits, setup.plane_height, PLANE_KEYS, {}, sensor, combine)
        before, _ = stage.evaluate(np.zeros(len(PLANE_KEYS)))
        # the file's rows are readings, its poses the visits, the fit's residuals one per knot
        residuals.append(ResidualSet("plane (stage 1), per knot", "mm", tuple(before * 1e3),
                                     tuple(result.plane.residuals * 1e3), poses=len(visits), rows=len(plane)))
        singular["stage 1 (plane)"] = result.plane.singular_values.tolist()
        if sigma_plane is not None:
            # a knot's row is sum_k w_k mean_k over its visits: variance sigma^2 sum_k w_k^2 / n_k
            relative = np.array([math.sqrt(sum(w**2 / visits[i].count for i, w in zip(rows, weights)))
                                 for rows, weights in stage.groups])
            misfit += _misfit_tests("stage 1 (plane)", result.misfit.get("plane"), setup.sensor_noise, sigma_plane,
                                    result.plane.residuals / relative, len(result.plane.keys),
                                    f"std {sigma_plane * 1e3:.3g} mm per reading"
                                    + (f" (uniform +-{noise_mm:g} mm)" if noise_kind == "uniform" else ""))
            if setup.grid is not None:
                bound = plane_stage_bound(setup, identified_si, NoiseModel(sigma_plane, "gaussian"))
                bounds.update(bound.std)
    if edges is not None and result.edges is not None:
        stage = EdgeStage(nominal, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, {}, sensor)
        before, _ = stage.evaluate(np.zeros(len(EDGE_KEYS)))
        poses = len(np.unique(np.round(np.asarray(edges.joints, dtype=float), 12) + 0.0, axis=0))
        residuals.append(ResidualSet("edges (stage 2), per crossing", "deg of joint angle",
                                     tuple(np.degrees(before)), tuple(np.degrees(result.edges.residuals)),
                                     poses=poses, rows=len(edges)))
        singular["stage 2 (edges)"] = result.edges.singular_values.tolist()
        if sigma_joint is not None:
            misfit += _misfit_tests("stage 2 (edges)", result.misfit.get("edges"), setup.edge_noise, sigma_joint,
                                    result.edges.residuals, len(result.edges.keys),
                                    f"std {math.degrees(sigma_joint):.3g} deg per joint at a detection"
                                    + (f" (uniform +-{edge_noise_deg:g} deg)" if noise_kind == "uniform" else ""))
            if setup.sweep is not None:
                try:
                    bounds.update(edge_stage_bound(setup, identified_si, NoiseModel(sigma_joint, "gaussian")).std)
                except Exception:  # noqa: BLE001 - a bound that cannot be simulated is left out
                    pass
    parameters = tuple(
        ParameterRow(k, float(v), None if math.isnan(result.std.get(k, math.nan)) else float(result.std[k]),
                     bounds.get(k), None if truth_mm_deg is None else float(truth_mm_deg.get(k, 0.0)))
        for k, v in result.parameters.items()
    )
    stages = [fit for fit in (result.plane, result.edges) if fit is not None]
    keys = [k for fit in stages for k in fit.keys]
    correlation = block_diagonal([fit.correlation for fit in stages])
    unobservable = tuple(w for w in result.warnings if "cannot be separated" in w or "strongly correlated" in w
                         or "no first-order effect" in w)
    positioning = _positioning(setup, robot, nominal, result, truth_mm_deg, point, calibration_kinematics,
                               campaign_planner, compensated_commands, from_si)
    scene_html = None
    if scene:
        from identification.delta4.view import campaign_html

        scene_html = campaign_html(setup, plane, edges, result.parameters)
    header = {"robot": setup.robot, "set-up": setup.source or "-",
              "plane readings": str(len(plane)) if plane is not None else "-",
              "edge crossings": str(len(edges)) if edges is not None else "-", **(facts or {})}
    return ReportData(
        title=title, parameters=parameters, correlation_keys=tuple(keys),
        correlation=tuple(tuple(float(c) for c in row) for row in correlation),
        residuals=tuple(residuals), singular_values=singular, misfit=tuple(misfit),
        unobservable=unobservable, positioning=positioning, scene_html=scene_html,
        scene_view_js=WHOLE_ROBOT_VIEW_JS if scene_html else "",
        warnings=tuple(w for w in result.warnings if w not in unobservable), facts=header,
    )


def _positioning(setup, robot, nominal, result, truth_mm_deg, identified_si, calibration_kinematics,
                 campaign_planner, compensated_commands, from_si) -> PositioningMap | None:
    from delta_pin import to_si

    if setup.robot != "delta4":
        return None
    x0, y0, _ = setup.base_position
    z = setup.grid.height if setup.grid is not None else -0.55
    axis = np.linspace(-0.15, 0.15, 7)
    targets = np.array([(x0 + x, y0 + y, z) for y in axis for x in axis])
    planner = campaign_planner(setup, robot)
    identified = calibration_kinematics(robot, setup)
    identified.set_parameters(identified_si)
    before, after = [], []
    if truth_mm_deg is not None:
        true = calibration_kinematics(robot, setup)
        true.set_parameters(to_si(dict(truth_mm_deg)))
        for target in targets:
            commands = planner.commands(target, 0.0)
            before.append(np.linalg.norm(true.frame_placement("plate", commands).translation - target))
            corrected = compensated_commands(identified, target, 0.0, commands)
            after.append(np.linalg.norm(true.frame_placement("plate", corrected).translation - target))
        label = "after compensation (true robot)"
    else:
        covariance, keys = _covariance(result)
        for target in targets:
            commands = planner.commands(target, 0.0)
            reached = identified.frame_placement("plate", commands).translation
            before.append(np.linalg.norm(reached - target))
            jac = np.zeros((3, len(keys)))
            for j, key in enumerate(keys):
                step = 1e-6
                shifted = dict(identified_si)
                shifted[key] = shifted.get(key, 0.0) + step
                identified.set_parameters(shifted)
                jac[:, j] = (identified.frame_placement("plate", commands).translation - reached) / step
                identified.set_parameters(identified_si)
            after.append(math.sqrt(max(float(np.trace(jac @ covariance @ jac.T)), 0.0)))
        label = "after: 1-sigma uncertainty left"
    return PositioningMap(tuple(targets[:, 0] * 1e3), tuple(targets[:, 1] * 1e3),
                          tuple(np.array(before) * 1e3), tuple(np.array(after) * 1e3), label)


def _covariance(result) -> tuple[np.ndarray, list[str]]:
    """Block-diagonal covariance (SI) of the stages' identified keys (the stages as independent)."""
    stages = [fit for fit in (result.plane, result.edges) if fit is not None]
    return block_diagonal([fit.covariance for fit in stages]), [k for fit in stages for k in fit.keys]


