"""The fit's edges: budgets, rank, left-out keys, bounds and the result's own fields.

Each reference is written here: a Jacobian whose singular values and null direction are chosen
(so the condition number and the inseparable combination are known), the evaluations counted by
the residual function itself, the clock read around the call, and the result's fields read back
from its JSON form.
"""

from __future__ import annotations

import json
import math
import re
import time
import warnings

import numpy as np
import pytest
from scipy.optimize import least_squares

from delta_pin import unit_scale
from identification.errors import ModelDomainError, SolverError, UnobservableError
from identification.fit.least_squares import CRITERIA, RANK_DEFICIENT_CONDITION, fit, fit_problem

KEYS = ("a_mm", "b_deg", "c_mm")
SCALES = np.array([unit_scale(k) for k in KEYS])


def _design(m: int = 10, seed: int = 3) -> np.ndarray:
    """(m, 3) columns per SI unit, well conditioned per key unit."""
    return np.random.default_rng(seed).normal(size=(m, 3)) / SCALES * 0.01


def _counted(evaluate):
    """``evaluate`` that records every point it is called at."""
    points: list[np.ndarray] = []

    def wrapped(x):
        points.append(np.array(x))
        return evaluate(x)

    return wrapped, points


def _exponential(t: np.ndarray, y: np.ndarray):
    """``r_i = exp(a t_i) - y_i`` with ``a`` in mm (a nonlinear fit that takes several steps)."""

    def evaluate(x):
        e = np.exp(x[0] / 1e-3 * t)
        return e - y, (t * e / 1e-3)[:, None]

    return evaluate


def _two_exponentials(t: np.ndarray, y: np.ndarray):
    """``r_i = exp(a t_i) + b t_i^2 - y_i`` with ``a`` in mm and ``b`` in deg."""
    one = _exponential(t, y)

    def evaluate(x):
        r, j = one(x[:1])
        return r + x[1] * t**2, np.column_stack([j, t**2])

    return evaluate


def test_the_budget_is_the_solvers_and_named_when_it_runs_out():
    t = np.linspace(0.0, 1.0, 8)
    evaluate = _two_exponentials(t, np.exp(2.5 * t) + 0.3 * t**2)
    keys = ("a_mm", "b_deg")
    with pytest.raises(SolverError, match=r"^least squares on a_mm, b_deg did not converge within its budget of 3 "
                                          r"evaluations$"):
        fit(evaluate, keys, max_evaluations=3)
    wrapped, points = _counted(evaluate)
    result = fit(wrapped, keys, max_evaluations=300)
    assert result.estimates == pytest.approx({"a_mm": 2.5, "b_deg": math.degrees(0.3)}, rel=1e-8)
    assert result.max_evaluations == 300 and fit(evaluate, keys).max_evaluations == 200
    # the count is the solver's: each point the residuals were evaluated at, once (the solver asks for the
    # residuals and the Jacobian apart; they are computed together)
    assert result.evaluations == len(points) == len({p.tobytes() for p in points}) > 3
    with pytest.raises(SolverError, match=r"budget of \d+ evaluations"):
        fit(evaluate, keys, max_evaluations=result.evaluations - 1)


def test_a_solver_that_gives_up_is_named(monkeypatch):
    """scipy's other failure (improper input: status -1) is reported with its message."""
    from scipy.optimize import OptimizeResult

    from identification.fit import least_squares as module

    a = _design()
    given_up = OptimizeResult(x=np.zeros(3), status=-1, success=False, message="improper input", nfev=1,
                              optimality=0.0)
    monkeypatch.setattr(module, "least_squares", lambda *args, **kwargs: given_up)
    with pytest.raises(SolverError, match=r"^least squares on a_mm, b_deg, c_mm did not converge: improper input$"):
        fit(lambda x: (a @ x - 1.0, a), KEYS)


def test_the_solver_runs_in_key_units():
    """x_scale = the keys' units: the same Levenberg-Marquardt run as on the problem rewritten in
    mm and deg, step for step (an unscaled run takes another path)."""
    t = np.linspace(0.0, 1.0, 8)
    y = np.exp(2.5 * t) + 0.01 * np.cos(9 * t)
    evaluate = _exponential(t, y)
    result = fit(evaluate, ("a_mm",))

    def in_mm(u):
        r, j = evaluate(u * 1e-3)
        return r

    rewritten = least_squares(in_mm, [0.0], jac=lambda u: evaluate(u * 1e-3)[1] * 1e-3, method="lm", x_scale=1.0,
                              **CRITERIA)
    assert result.estimates["a_mm"] == pytest.approx(float(rewritten.x[0]), rel=1e-9)
    assert result.evaluations == rewritten.nfev
    # the optimality is the gradient's in SI: per metre, a thousand times the one per mm
    assert result.message == rewritten.message
    assert result.optimality == pytest.approx(rewritten.optimality / 1e-3, rel=1e-6)


def test_time_is_the_solves_own():
    a = _design()
    y = a @ np.array([1e-3, 0.02, -2e-3])
    before = time.perf_counter()
    result = fit(lambda x: (a @ x - y, a), KEYS)
    assert 0.0 <= result.time_s <= time.perf_counter() - before


def test_the_statistics_come_from_the_final_evaluation_at_the_solution():
    """A fit whose trial points answer a Jacobian 1 % off (the residuals exact) still ends on the
    least-squares solution, and ``final`` at that point gives the statistics: the covariance
    ``s^2 (A^T A)^-1`` and the Jacobian ``A`` to rounding, the residuals its own. Without
    ``final``, or when it answers None (the trial's evaluation there was exact), they are those of
    the trial Jacobian; a failed solve never calls it."""
    a = _design(m=12)
    y = a @ np.array([1e-3, 0.02, -2e-3]) + np.random.default_rng(4).normal(size=12) * 1e-5
    calls: list[np.ndarray] = []

    def final(x):
        calls.append(np.array(x))
        return a @ x - y, a

    trial = fit(lambda x: (a @ x - y, a * 1.01), KEYS)
    result = fit(lambda x: (a @ x - y, a * 1.01), KEYS, final=final)
    best = np.linalg.lstsq(a, y, rcond=None)[0]
    assert len(calls) == 1 and np.array_equal(calls[0], result.solution_si)
    assert np.allclose(result.solution_si / SCALES, best / SCALES, rtol=0, atol=1e-9)
    s2 = float(np.sum((a @ result.solution_si - y) ** 2)) / (12 - 3)
    covariance = s2 * np.linalg.inv(a.T @ a)
    assert np.allclose(result.covariance, covariance, rtol=1e-10, atol=0)
    assert np.array_equal(result.jacobian, a)
    assert np.allclose(trial.covariance, covariance / 1.01**2, rtol=1e-10, atol=0)
    kept = fit(lambda x: (a @ x - y, a * 1.01), KEYS, final=lambda x: calls.append(x))
    assert np.array_equal(kept.covariance, trial.covariance) and len(calls) == 2
    calls.clear()
    with pytest.raises(SolverError, match="budget"):
        fit(_exponential(np.linspace(0, 1, 20), np.exp(3.0 * np.linspace(0, 1, 20))), ("a_mm",),
            max_evaluations=2, final=final)
    assert not calls


def test_exact_data_have_zero_std_and_no_correlation_without_a_warning():
    """Residuals exactly zero at the start: s^2 = 0, every std 0, the correlations 0 / 0 (NaN), quietly."""
    a = _design()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = fit(lambda x: (a @ x, a), KEYS)
    assert result.std == {k: 0.0 for k in KEYS} and np.isnan(result.correlation).all()
    assert result.estimates == {k: 0.0 for k in KEYS} and result.warnings == ()


def test_noise_free_data_have_zero_std_without_a_warning():
    a = _design()
    y = a @ np.array([1e-3, 0.02, -2e-3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = fit(lambda x: (a @ x - y, a), KEYS)
    assert result.std == pytest.approx({k: 0.0 for k in KEYS}, abs=1e-9)
    assert result.estimates == pytest.approx({"a_mm": 1.0, "b_deg": math.degrees(0.02), "c_mm": -2.0}, rel=1e-9)


def _singular_jacobian(singular, right: np.ndarray, m: int = 8, seed: int = 4) -> np.ndarray:
    """An (m, 3) SI Jacobian whose unit-scaled form has these singular values and right vectors."""
    u, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(m, 3)))
    return u @ np.diag(singular) @ right.T / SCALES


def _rotation(third: np.ndarray) -> np.ndarray:
    """An orthonormal basis whose last column is ``third`` (normalised)."""
    third = third / np.linalg.norm(third)
    basis, _ = np.linalg.qr(np.column_stack([third, np.eye(3)[:, :2]]))
    return np.column_stack([basis[:, 1], basis[:, 2], basis[:, 0] * np.sign(basis[:, 0] @ third)])


def _well_at_start(bad: np.ndarray, start: np.ndarray):
    """Residuals ``r = A x`` whose Jacobian is A at ``start`` and ``bad`` everywhere else: the start
    is separable, the solution is not (so the check at the solution decides)."""
    good = _design(m=bad.shape[0])

    def evaluate(x):
        jacobian = good if np.array_equal(x, start) else bad
        return jacobian @ x, jacobian

    return evaluate


def test_a_jacobian_beyond_the_condition_limit_at_the_solution_names_its_weakest_direction():
    """Singular values 1, 1e-4 and 5e-10 per key unit: condition 2e9, beyond 1e9, but every column
    at more than 1e-9 from the span of the others (separable), so the weakest direction is named."""
    direction = np.array([0.04, 0.6, -0.8])
    bad = _singular_jacobian([1.0, 1e-4, 5e-10], _rotation(direction))
    start = np.array([1e-3, 0.01, 1e-3])
    with pytest.raises(SolverError) as raised:
        fit(_well_at_start(bad, start), KEYS, start)
    unit = direction / np.linalg.norm(direction)
    words = [f"{s * unit[2]:+.3f} c_mm {s * unit[1]:+.3f} b_deg" for s in (1.0, -1.0)]
    assert str(raised.value) in [f"rank-deficient identification: the data cannot separate {w} (condition number 2e+09)"
                                 for w in words]
    assert not isinstance(raised.value, UnobservableError)
    # the same Jacobian at the start is refused before the solver runs
    with pytest.raises(SolverError, match=r"condition number 2e\+09"):
        fit(lambda x: (bad @ x, bad), KEYS)


@pytest.mark.parametrize("smallest, refused", [(0.9e-9, True), (1.1e-9, False)])
def test_the_condition_limit_at_the_solution_on_both_sides(smallest, refused):
    """Singular values 1, 1e-3 and ``smallest``: the largest over the smallest decides, not the
    middle one; condition 1.1e9 is refused, 0.9e9 fitted (keys without a unit: SI is per key)."""
    assert RANK_DEFICIENT_CONDITION == 1e9
    keys = ("a", "b", "c")
    bad = _singular_jacobian([1.0, 1e-3, smallest], _rotation(np.array([0.3, 0.5, -0.8]))) * SCALES
    start = np.array([1e-3, 0.01, 1e-3])
    if refused:
        with pytest.raises(SolverError, match="rank-deficient identification"):
            fit(_well_at_start(bad, start), keys, start)
    else:
        result = fit(_well_at_start(bad, start), keys, start)
        assert result.condition_number == pytest.approx(1.0 / smallest, rel=1e-6)


@pytest.mark.parametrize("large", [False, True])
def test_the_start_is_judged_per_key_unit(monkeypatch, large):
    """Per unit of each key (1 mm, and 1 of a key without a unit) the columns are 1e3 and 1e-4: a
    condition of 1e7; in SI over the units it would be 1e10 and refused (through the triangular
    factor of a large Jacobian too)."""
    if large:
        _force_large(monkeypatch)
    keys = ("a_mm", "b")
    jacobian = np.array([[1e6, 0.0], [0.0, 1e-4], [0.0, 0.0]])
    result = fit(lambda x: (jacobian @ x - np.array([1e3, 1e-4, 0.0]), jacobian), keys)
    assert result.condition_number == pytest.approx(1e7, rel=1e-9)
    assert result.estimates == pytest.approx({"a_mm": 1.0, "b": 1.0}, rel=1e-9)


@pytest.mark.parametrize("loss, names", [("cauchy", "loss 'cauchy'; valid: linear, soft_l1, huber")])
def test_an_unknown_loss_and_too_few_rows_are_refused_in_words(loss, names):
    a = _design()
    with pytest.raises(SolverError, match=rf"^{names}$"):
        fit(lambda x: (a @ x, a), KEYS, loss=loss)
    with pytest.raises(SolverError, match=r"^3 residuals cannot identify 3 parameters \(a_mm, b_deg, c_mm\): more "
                                          r"observations are needed$"):
        fit(lambda x: (a[:3] @ x, a[:3]), KEYS)


def test_a_start_outside_the_bounds_is_brought_inside():
    a = _design()
    y = a @ np.array([1e-3, 0.02, -2e-3])
    lower, upper = [0.0, -1.0, -1.0], [1.0, 1.0, -1e-3]
    result = fit(lambda x: (a @ x - y, a), KEYS, [-0.5, 0.0, 0.5], bounds=(lower, upper))
    assert result.estimates == pytest.approx({"a_mm": 1.0, "b_deg": math.degrees(0.02), "c_mm": -2.0}, rel=1e-6)


@pytest.mark.parametrize("limit, distance, on_bound", [
    (2.0, 1.5e-9, True), (2.0, 2.5e-9, False), (0.5, 0.9e-9, True), (0.5, 1.2e-9, False), (0.0, 1.0e-9, True),
    (0.0, 1e-9 + 1e-12, True)])  # the last exactly at the tolerance
def test_the_on_bound_tolerance_is_1e_9_of_the_bound_at_least_of_one_unit(limit, distance, on_bound):
    """|x - limit| <= 1e-9 max(1, |limit|) + 1e-12, in SI, on either side."""
    from identification.fit.least_squares import _on_bound

    for side in ("lower", "upper"):
        x = np.array([limit + distance if side == "lower" else limit - distance])
        bounds = ([limit], [np.inf]) if side == "lower" else ([-np.inf], [limit])
        warned: list[str] = []
        assert _on_bound(x, ("a",), np.array([1.0]), bounds, warned) == (["a"] if on_bound else [])
        assert warned == ([f"a ends on its {side} bound {limit:.6g}: the data pull it further; its std is not "
                           "meaningful"] if on_bound else [])


def test_a_robust_fit_of_stated_noise_has_the_reweighted_information_as_covariance():
    """Noise known, soft L1: C = (J^T W J)^-1 with W = 1 / sqrt(1 + r^2), without s^2."""
    rng = np.random.default_rng(12)
    a = rng.normal(size=(30, 3)) * 100.0
    y = a @ np.array([1e-3, 2e-3, -1e-3]) + rng.normal(size=30)
    y[[3, 11]] += [15.0, -20.0]
    result = fit(lambda x: (a @ x - y, a), ("a", "b", "c"), noise_known=True, loss="soft_l1")
    r = result.residuals
    weight = 1.0 / np.sqrt(1.0 + r**2)
    np.testing.assert_allclose(result.covariance, np.linalg.inv(a.T @ (weight[:, None] * a)), rtol=1e-9)


def test_an_inseparable_solution_raises_the_observability_report():
    bad = _singular_jacobian([1.0, 0.5, 0.0], np.eye(3))
    start = np.array([1e-3, 0.01, 1e-3])
    with pytest.raises(UnobservableError, match="c_mm has no effect on these data") as raised:
        fit(_well_at_start(bad, start), KEYS, start)
    assert raised.value.report.kept == ("a_mm", "b_deg")


def _line(m: int = 12, seed: int = 2):
    """A linear problem whose largest singular value per key unit is far from 1."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, 3)) / SCALES * np.array([1000.0, 20.0, 5.0])
    y = a @ np.array([1e-3, 0.01, -1e-3]) + rng.normal(0.0, 1e-3, m)
    return a, y


def _orthogonal_to(a: np.ndarray, seed: int = 8) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=a.shape[0])
    v -= a @ np.linalg.lstsq(a, v, rcond=None)[0]
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("key", ["u_deg", "u_mm"])
def test_a_left_out_key_has_no_effect_below_1e_9_of_the_largest_singular_value(key):
    a, y = _line()
    largest = np.linalg.svd(a * SCALES, compute_uv=False)[0]
    assert largest > 100.0
    outside = _orthogonal_to(a)
    # per unit of the key: 0.5e-9 of the largest singular value (no effect), then 50e-9 (an effect
    # outside the span: neither a warning nor an alias worth naming)
    for size, silent in ((0.5e-9, False), (50e-9, True)):
        column = outside * size * largest / unit_scale(key)
        result = fit(lambda x: (a @ x - y, a), KEYS, alias_jacobian=lambda x, c=column: c[:, None], alias_keys=(key,))
        named = [w for w in result.warnings if w.startswith(key)]
        if silent:
            assert named == []
        else:
            assert named == [f"{key} has no first-order effect on these data (it cancels out); it is neither "
                             "identified nor a bias here"]


@pytest.mark.parametrize("leftover, inseparable", [(1e-8, True), (1e-5, False)])
def test_a_left_out_key_within_1e_6_of_the_span_cannot_be_separated(leftover, inseparable):
    a, y = _line()
    combination = np.array([2e-3, -0.05, 1e-3])  # SI per SI
    inside = a @ combination
    column = inside + leftover * np.linalg.norm(inside) * _orthogonal_to(a)
    result = fit(lambda x: (a @ x - y, a), KEYS, alias_jacobian=lambda x: column[:, None], alias_keys=("u_deg",))
    shift = {k: combination[i] * unit_scale("u_deg") / unit_scale(k) for i, k in enumerate(KEYS)}
    assert result.aliases["u_deg"] == pytest.approx(shift, rel=1e-6)
    moved = ", ".join(f"{k} by {v:+.4g}" for k, v in result.aliases["u_deg"].items())
    expected = f"u_deg cannot be separated from the identified parameters: 1 unit of it moves {moved}"
    assert (expected in result.warnings) is inseparable
    assert not any(w.startswith("u_deg") and w != expected for w in result.warnings)


def test_alias_keys_without_their_jacobian_are_ignored():
    a, y = _line()
    result = fit(lambda x: (a @ x - y, a), KEYS, alias_keys=("u_deg",))
    assert result.aliases == {}


def test_the_misfit_warnings_say_the_rms_in_noise_units():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(30, 2)) * 100.0
    keys = ("a_mm", "b_deg")
    for noise in (3.0, 0.2):
        y = a @ np.array([1e-3, 2e-3]) + noise * rng.normal(size=30)
        result = fit(lambda x, y=y: (a @ x - y, a), keys, noise_known=True)
        test = result.chi_square_test
        if noise > 1.0:
            expected = (f"misfit: the residuals do not fit the stated noise (chi-square {test.statistic:.4g} for 28 "
                        f"degrees of freedom, p = {test.p_value:.2g}; rms {math.sqrt(result.chi_square / 30):.3g} times "
                        "the noise): a wrong set-up value (frame, point, plane, target) or data that do not belong "
                        "together")
        else:
            expected = (f"the residuals are smaller than the stated noise (chi-square {test.statistic:.4g} for 28 "
                        f"degrees of freedom, p = {test.p_value:.4g}): the stated noise is too large, so the std are "
                        "pessimistic")
        assert result.warnings == (expected,)
        assert result.residual_rms == pytest.approx(math.sqrt(result.chi_square / 30), rel=1e-12)


def test_the_misfit_warning_comes_after_the_others():
    rng = np.random.default_rng(6)
    a = rng.normal(size=(30, 2)) * 100.0
    a[:, 1] = a[:, 0] + 0.5 * rng.normal(size=30)  # strongly correlated
    y = a @ np.array([1e-3, 2e-3]) + 3.0 * rng.normal(size=30)
    result = fit(lambda x: (a @ x - y, a), ("a_mm", "b_mm"), noise_known=True)
    assert len(result.warnings) == 2
    assert "strongly correlated" in result.warnings[0] and result.warnings[1].startswith("misfit: ")


def test_a_key_on_its_lower_bound_beyond_one_si_unit_is_reported():
    """A bound of -100 deg (-1.75 rad): the tolerance grows with the bound's size."""
    a, y = _line()
    y = y + a[:, 1] * math.radians(-150.0)  # b wants -150 deg; its lower bound holds it at -100
    lower, upper = [-np.inf, math.radians(-100.0), -np.inf], [np.inf, np.inf, np.inf]
    result = fit(lambda x: (a @ x - y, a), KEYS, bounds=(lower, upper))
    assert result.estimates["b_deg"] == pytest.approx(-100.0, abs=1e-6)
    assert result.on_bound == ("b_deg",)
    assert [w for w in result.warnings if "bound" in w] == [
        "b_deg ends on its lower bound -100: the data pull it further; its std is not meaningful"]


def test_the_json_form_holds_every_field():
    a, y = _line()
    result = fit(lambda x: (a @ x - y, a), KEYS, noise_known=True, loss="soft_l1")
    summary = json.loads(json.dumps(result.to_dict()))
    assert summary == {
        "parameters": result.estimates, "std": result.std,
        "correlation": {"keys": list(KEYS), "matrix": np.round(result.correlation, 6).tolist()},
        "condition_number": result.condition_number, "singular_values": result.singular_values.tolist(),
        "residual_rms": result.residual_rms, "n_observations": 12, "evaluations": result.evaluations,
        "time_s": result.time_s, "success": True, "message": result.message, "optimality": result.optimality,
        "warnings": list(result.warnings), "aliases": {}, "noise_known": True, "chi_square": result.chi_square,
        "chi_square_dof": 9, "chi_square_p": result.chi_square_p, "on_bound": [], "loss": "soft_l1",
    }
    assert any(abs(v * 1e6 - round(v * 1e6)) > 1e-3 for v in result.correlation.ravel())  # rounding shows


class _Kinematics:
    def __init__(self, keys):
        self.parameters = set(keys)


class _Problem:
    """A stage: keys, a kinematics whose parameters bound the alias keys, and evaluate(x, keys)."""

    def __init__(self, kinematics=None):
        self.keys = ("a_mm", "b_deg")
        a, y = _line()
        self._columns = {"a_mm": a[:, 0], "b_deg": a[:, 1], "c_mm": a[:, 2], "u_mm": a[:, 0] * 0.5 + 2.0 * a[:, 1]}
        self._y = y
        if kinematics is not None:
            self.kinematics = kinematics

    def evaluate(self, x, keys=None):
        keys = self.keys if keys is None else tuple(keys)
        own = np.column_stack([self._columns[k] for k in self.keys])
        return own @ x - self._y, np.column_stack([self._columns[k] for k in keys])


def test_fit_problem_reports_only_the_left_out_keys_its_kinematics_has():
    alias = ("a_mm", "c_mm", "u_mm", "zz_mm")
    bounded = fit_problem(_Problem(_Kinematics({"a_mm", "b_deg", "c_mm", "u_mm"})), alias_keys=alias)
    assert set(bounded.aliases) == {"c_mm", "u_mm"}
    assert bounded.aliases["u_mm"] == pytest.approx({"a_mm": 0.5, "b_deg": 2.0 * 1e-3 / unit_scale("b_deg")}, rel=1e-9)
    free = fit_problem(_Problem(), alias_keys=("c_mm", "u_mm"))
    assert set(free.aliases) == {"c_mm", "u_mm"}
    with pytest.raises(KeyError):
        fit_problem(_Problem(), alias_keys=("zz_mm",))  # no kinematics to say it does not exist
    calls = []
    problem = _Problem(_Kinematics({"a_mm", "b_deg"}))
    fit_problem(problem, x0=[1e-3, 0.02], evaluate=lambda x: (calls.append(np.array(x)), problem.evaluate(x))[1])
    np.testing.assert_array_equal(calls[0], [1e-3, 0.02])  # the start given


def _exact_edge(bad_at_start: bool):
    """Residuals ``A x - y`` of two keys without a unit whose Jacobian has singular values exactly 1
    and 1e-9 (condition exactly at the limit) at the start or everywhere but the start, and 1 and
    0.5 elsewhere."""
    edge = np.array([[1.0, 0.0], [0.0, 1e-9], [0.0, 0.0]])
    good = np.array([[1.0, 0.0], [0.0, 0.5], [0.0, 0.0]])
    start = np.array([0.25, 0.0])

    def evaluate(x):
        jacobian = edge if np.array_equal(x, start) == bad_at_start else good
        return jacobian @ x - np.array([1.0, 0.2, 0.0]), jacobian

    return evaluate, start


@pytest.mark.parametrize("bad_at_start", [True, False])
def test_a_condition_exactly_at_the_limit_is_refused_at_the_start_and_at_the_solution(bad_at_start):
    """Singular values exactly 1 and 1e-9 (a diagonal Jacobian): condition 1e9 is refused, at the
    start (then no step is taken) and at the solution alike."""
    evaluate, start = _exact_edge(bad_at_start)
    singular = np.linalg.svd(evaluate(start if bad_at_start else start + 1.0)[1], compute_uv=False)
    assert singular[-1] == singular[0] / RANK_DEFICIENT_CONDITION
    with pytest.raises(UnobservableError, match="^rank-deficient identification: .* b has no effect on these data"):
        fit(evaluate, ("a", "b"), start)


@pytest.mark.parametrize("large", [False, True])
@pytest.mark.parametrize("condition", [5e8, 2e9])
def test_the_start_is_judged_per_key_unit_when_its_columns_are_too_close_for_the_gram_factor(
        monkeypatch, condition, large):
    """A start whose Jacobian has singular values 1, 0.3 and 1/condition per key unit, its columns
    mixed so that ``J^T J`` cannot be used (its SVD, or its triangular factor when large, decides);
    elsewhere a well-conditioned one: refused at the start beyond 1e9, fitted below it."""
    from identification.fit.large_jacobians import gram_factor

    bad = _singular_jacobian([1.0, 0.3, 1.0 / condition], _rotation(np.array([0.04, 0.6, -0.8])), m=12)
    assert gram_factor(bad) is None
    good = _design(m=12)
    start = np.array([1e-3, 0.01, 1e-3])
    y = good @ np.array([2e-3, 0.02, -1e-3])

    def evaluate(x):
        jacobian = bad if np.array_equal(x, start) else good
        return jacobian @ x - y, jacobian

    if large:
        _force_large(monkeypatch)
    if condition > RANK_DEFICIENT_CONDITION:
        with pytest.raises(SolverError, match=r"^rank-deficient identification: .*\(condition number 2e\+09\)"):
            fit(evaluate, KEYS, start)
    else:
        assert fit(evaluate, KEYS, start).success


def _force_large(monkeypatch) -> None:
    from identification.fit import large_jacobians

    monkeypatch.setattr(large_jacobians, "LARGE_JACOBIAN_BYTES", 0)
    monkeypatch.setattr(large_jacobians, "_BLOCK_ROWS", 7)


@pytest.mark.parametrize("gram", [True, False])
def test_the_reduced_rows_keep_the_sum_of_squares_the_gradient_and_the_curvature(monkeypatch, gram):
    """``[c; e]`` and ``[R; 0]`` on n + 1 rows: ``|c|^2 + e^2 = |r|^2``, ``R^T c = J^T r`` and
    ``R^T R = J^T J``, with ``R`` from ``J^T J`` or (columns too close for it) from the QR of ``[J | r]``."""
    from identification.fit import large_jacobians
    from identification.fit.least_squares import _Reduced

    if not gram:
        monkeypatch.setattr(large_jacobians, "GRAM_CONDITION", 0.0)
    rng = np.random.default_rng(8)
    jacobian = rng.normal(size=(200, 4)) * [1.0, 1e3, 1e-3, 10.0]
    residuals = jacobian @ rng.normal(size=4) + 0.1 * rng.normal(size=200)
    reduced, factor = _Reduced(lambda x: (residuals, jacobian))(np.zeros(4))
    assert reduced.shape == (5,) and factor.shape == (5, 4) and not factor[4].any()
    assert reduced @ reduced == pytest.approx(residuals @ residuals, rel=1e-13)
    gradient = jacobian.T @ residuals
    np.testing.assert_allclose(factor.T @ reduced, gradient, rtol=1e-10, atol=1e-12 * np.abs(gradient).max())
    np.testing.assert_allclose(factor.T @ factor, jacobian.T @ jacobian, rtol=1e-12, atol=0.0)
    exact, _ = _Reduced(lambda x: (np.zeros(200), jacobian))(np.zeros(4))  # exact data: nothing left
    assert not exact.any()


@pytest.mark.parametrize("gram", [True, False])
def test_the_solver_on_reduced_rows_takes_the_steps_it_takes_on_all_of_them(monkeypatch, gram):
    """A curved problem on 300 rows, fitted on all rows and on the n + 1 reduced ones (the limit set
    to 0; ``R`` from ``J^T J`` or from the QR): the solver saw 4 rows, and gives the same estimates,
    std and number of evaluations."""
    from identification.fit import large_jacobians
    from identification.fit import least_squares as module

    rng = np.random.default_rng(9)
    a = rng.normal(size=(300, 3)) / SCALES * np.array([1.0, 20.0, 0.3]) * 0.01
    truth = np.array([2e-3, 0.03, -1e-3])
    y = a @ truth + 5.0 * (a @ truth) ** 2 + rng.normal(0.0, 1e-4, 300)

    def evaluate(x):
        z = a @ x
        return z + 5.0 * z**2 - y, a * (1.0 + 10.0 * z)[:, None]

    full = fit(evaluate, KEYS)
    seen = []
    solver = module.least_squares

    def spy(fun, x0, jac, **options):
        seen.append(jac(x0).shape)
        return solver(fun, x0, jac=jac, **options)

    monkeypatch.setattr(module, "least_squares", spy)
    monkeypatch.setattr(module, "REDUCED_ROWS_WORK", 0)
    if not gram:
        monkeypatch.setattr(large_jacobians, "GRAM_CONDITION", 0.0)
    reduced = fit(evaluate, KEYS)
    assert seen == [(4, 3)]
    assert full.evaluations > 3 and reduced.evaluations == full.evaluations
    for key in KEYS:
        assert reduced.estimates[key] == pytest.approx(full.estimates[key], abs=1e-6 * full.std[key])
        assert reduced.std[key] == pytest.approx(full.std[key], rel=1e-9)


@pytest.mark.parametrize("loss, bounded", [("linear", False), ("linear", True), ("soft_l1", False)])
def test_a_large_jacobian_fits_as_the_dense_one(monkeypatch, loss, bounded):
    """Levenberg-Marquardt on the reduced rows, the trust region on all of them (a robust loss
    weighs each row): the estimates, std and singular values per key unit of the dense fit."""
    rng = np.random.default_rng(21)
    a = rng.normal(size=(40, 3)) / SCALES * np.array([1.0, 20.0, 0.3])
    y = a @ np.array([1e-3, 0.01, -1e-3]) + rng.normal(0.0, 1e-3, 40)
    y[[5, 17]] += [0.05, -0.08]
    bounds = ([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]) if bounded else None
    dense = fit(lambda x: (a @ x - y, a), KEYS, bounds=bounds, loss=loss)
    _force_large(monkeypatch)
    large = fit(lambda x: (a @ x - y, a), KEYS, bounds=bounds, loss=loss)
    for key in KEYS:
        assert large.estimates[key] == pytest.approx(dense.estimates[key], abs=1e-6 * dense.std[key])
        assert large.std[key] == pytest.approx(dense.std[key], rel=1e-6)
    np.testing.assert_allclose(large.singular_values, dense.singular_values, rtol=1e-10)
    assert large.condition_number == pytest.approx(dense.condition_number, rel=1e-10)


def _signed_terms(message: str, sign: int = 1) -> tuple:
    """The combination of a rank-deficient message, its signs times ``sign`` (the SVD's sign is its
    own), and the condition number."""
    import re

    terms = tuple((sign * float(c), k) for c, k in re.findall(r"([+-][0-9.]+) (\w+)", message.split("(")[0]))
    return terms, message.split("(")[1]


@pytest.mark.parametrize("at_start", [True, False])
def test_a_large_rank_deficient_jacobian_is_named_as_the_dense_one(monkeypatch, at_start):
    """The weakest direction and the condition number per key unit, through the triangular factor."""
    bad = _singular_jacobian([1.0, 1e-4, 5e-10], _rotation(np.array([0.04, 0.6, -0.8])), m=12)
    start = np.array([1e-3, 0.01, 1e-3])
    evaluate = (lambda x: (bad @ x, bad)) if at_start else _well_at_start(bad, start)
    with pytest.raises(SolverError) as dense:
        fit(evaluate, KEYS, start)
    _force_large(monkeypatch)
    with pytest.raises(SolverError) as large:
        fit(evaluate, KEYS, start)
    assert "condition number 2e+09" in str(dense.value)
    assert _signed_terms(str(large.value)) in (_signed_terms(str(dense.value)), _signed_terms(str(dense.value), -1))


def test_a_tall_jacobian_never_costs_a_square_of_its_rows():
    """5000 rows of 3 columns: the fit and the naming of its weakest direction hold a few copies
    of the Jacobian (120 kB), never the 200 MB of a full left singular basis."""
    import tracemalloc

    rng = np.random.default_rng(22)
    a = rng.normal(size=(5000, 3)) / SCALES
    y = a @ np.array([1e-3, 0.01, -1e-3]) + rng.normal(0.0, 1e-3, 5000)
    direction = _rotation(np.array([0.04, 0.6, -0.8]))
    left, _ = np.linalg.qr(rng.normal(size=(5000, 3)))
    bad = left @ np.diag([1.0, 1e-4, 5e-10]) @ direction.T / SCALES
    tracemalloc.start()
    try:
        fit(lambda x: (a @ x - y, a), KEYS)
        with pytest.raises(SolverError, match="rank-deficient identification: the data cannot separate"):
            fit(lambda x: (bad @ x, bad), KEYS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * a.nbytes


def test_a_left_out_key_exactly_at_the_limits():
    """Unit-free keys and an identity Jacobian, so every figure is exact: a shift of exactly 1e-9 is
    left out of the aliases; an effect of exactly 1e-9 of the largest singular value is one."""
    a = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    y = np.array([1.0, 2.0, 0.0])
    column = np.array([[1e-9], [0.5], [0.0]])
    result = fit(lambda x: (a @ x - y, a), ("a", "b"), alias_jacobian=lambda x: column, alias_keys=("u",))
    assert result.aliases == {"u": {"b": 0.5}}
    assert result.warnings == ("u cannot be separated from the identified parameters: 1 unit of it moves b by +0.5",)
    edge = np.array([[1e-9], [0.0], [0.0]])  # norm 1e-9, the largest singular value 1
    result = fit(lambda x: (a @ x - y, a), ("a", "b"), alias_jacobian=lambda x: edge, alias_keys=("u",))
    assert result.warnings == ("u cannot be separated from the identified parameters: 1 unit of it moves nothing",)


def test_a_left_out_key_that_moves_every_key_by_less_than_1e_9_moves_nothing():
    """An effect of 0.9e-9 of each of two keys: 1.27e-9 of the largest singular value (not "no
    effect"), inside the span (inseparable), every shift below 1e-9 (nothing named)."""
    a = 1e3 * np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    y = np.array([1.0, 2.0, 0.0])
    column = a @ np.array([[0.9e-9], [0.9e-9]])
    result = fit(lambda x: (a @ x - y, a), ("a", "b"), alias_jacobian=lambda x: column, alias_keys=("u",))
    assert result.aliases == {"u": {}}
    assert result.warnings == ("u cannot be separated from the identified parameters: 1 unit of it moves nothing",)


@pytest.mark.parametrize("below", [0, 1])
def test_the_point_before_is_kept_below_the_size_limit(monkeypatch, below):
    """The fit's cache answers the last point and, while the Jacobian is within ``KEPT_JACOBIAN_BYTES``,
    the one before (where the solver comes back after a rejected trial); one byte under the
    Jacobian's size, only the last. Whichever it answers, it gives that point's own values."""
    from identification.fit import large_jacobians
    from identification.fit.least_squares import _Cached

    monkeypatch.setattr(large_jacobians, "KEPT_JACOBIAN_BYTES", 3 * 2 * 8 - below)
    seen = []

    def evaluate(x):
        seen.append(float(x[0]))
        return np.full(3, x[0]), np.full((3, 2), 2.0 * x[0])

    cached = _Cached(evaluate)
    for x in (1.0, 1.0, 2.0, 1.0, 2.0, 1.0, 3.0, 2.0):
        r, j = cached(np.array([x, 0.0]))
        assert r[0] == x and j[0, 0] == 2.0 * x
    assert seen == ([1.0, 2.0, 3.0, 2.0] if below == 0 else [1.0, 2.0, 1.0, 2.0, 1.0, 3.0, 2.0])


def test_the_result_carries_the_solvers_own_point():
    """``FitResult.x()`` is the solver's point in SI, bit for bit: scipy's Levenberg-Marquardt run
    here on the same residuals, from the same start with the same scales and criteria, ends on it.
    The estimates are it over the units; without it, ``x()`` is the estimates times the units."""
    import dataclasses

    keys = ("a_mm", "b_deg", "c_mm")
    scales = np.array([unit_scale(k) for k in keys])
    rng = np.random.default_rng(17)  # a seed whose solution does not survive the round trip in every bit
    design = rng.normal(size=(12, 3))
    target = design @ np.array([1.234567e-3, 0.0123456, -7.654321e-4]) + rng.normal(0.0, 1e-6, 12)

    bend = rng.normal(size=12)

    def evaluate(x):  # linear in the keys but for a square term in the first
        return design @ x + 50.0 * x[0] ** 2 * bend - target, design + np.outer(100.0 * x[0] * bend, [1.0, 0.0, 0.0])

    result = fit(evaluate, keys, np.zeros(3), noise_known=True)
    direct = least_squares(lambda x: evaluate(x)[0], np.zeros(3), jac=lambda x: evaluate(x)[1], x_scale=scales,
                           method="lm", max_nfev=result.max_evaluations, **CRITERIA)
    np.testing.assert_array_equal(result.solution_si, direct.x)
    np.testing.assert_array_equal(result.x(), direct.x)
    assert result.estimates == {k: float(v / s) for k, v, s in zip(keys, direct.x, scales)}
    bare = dataclasses.replace(result, solution_si=None)
    np.testing.assert_array_equal(bare.x(), [result.estimates[k] * s for k, s in zip(keys, scales)])
    # the round trip through the units is not the solver's point in every bit, here
    assert not np.array_equal(bare.x(), direct.x)


# ---- points where the model cannot be evaluated ----------------------------------------------

_T = np.linspace(0.0, 1.0, 30)
_CURVE = 2.0 * np.exp(_T) + np.random.default_rng(1).normal(0.0, 1e-3, 30)


def _scaled_exponential(edge=None, domain_error=False):
    """``b exp(a t)`` against a curve of a = 1, b = 2 (keys in mm, values in their units), which
    cannot be evaluated where ``a > edge``: non-finite residuals, or a ``ModelDomainError``."""
    failed = []

    def evaluate(x):
        a, b = x * 1e3
        if edge is not None and a > edge:
            failed.append(a)
            if domain_error:
                raise ModelDomainError(f"probe.csv row 3: out of reach at a = {a:.3g}")
            return np.full(_T.size, np.nan), np.full((_T.size, 2), np.nan)
        e = np.exp(a * _T)
        return b * e - _CURVE, np.column_stack([b * _T * e, e]) * 1e3

    return evaluate, failed


@pytest.mark.parametrize("domain_error", [False, True])
@pytest.mark.parametrize("loss", ["linear", "soft_l1"])
def test_a_trial_step_the_model_cannot_take_is_rejected_and_the_fit_goes_on(domain_error, loss):
    """A far start whose first steps leave the model's domain: the solver rejects them and ends on
    the minimum the same fit finds where the model has no edge."""
    free, _ = _scaled_exponential()
    reference = fit(free, ("a_mm", "b_mm"), [-4e-3, 1e-3], loss=loss)
    evaluate, failed = _scaled_exponential(edge=3.0, domain_error=domain_error)
    result = fit(evaluate, ("a_mm", "b_mm"), [-4e-3, 1e-3], loss=loss)
    assert failed  # the case is what it says
    assert result.success
    for key in ("a_mm", "b_mm"):
        assert result.estimates[key] == pytest.approx(reference.estimates[key], rel=1e-7)


def _walled_line(rows: int, columns: int, edge_mm: float, domain_error: bool = False):
    """A linear fit of ``columns`` keys (mm) whose truth has a_mm = 20, its residuals not finite
    at row 3 where a_mm > ``edge_mm`` (or a ``ModelDomainError`` raised there); with the calls
    that failed, the design and the target."""
    rng = np.random.default_rng(5)
    design = rng.normal(size=(rows, columns)) * 1e3
    truth = np.zeros(columns)
    truth[0] = 0.020
    target = design @ truth + rng.normal(0.0, 1e-3, rows)
    failed = []

    def evaluate(x):
        r = design @ x - target
        if x[0] * 1e3 > edge_mm:
            failed.append(np.array(x))
            if domain_error:
                raise ModelDomainError("probe.csv row 4 (line 5): out of the rods' reach")
            r[3] = np.nan
        return r, design

    return evaluate, failed, design, target


@pytest.mark.parametrize("domain_error", [False, True])
@pytest.mark.parametrize(("rows", "columns", "options"), [
    (50, 2, {}),                                              # Levenberg-Marquardt on all rows
    (4000, 10, {}),                                           # on the n + 1 reduced rows
    (50, 2, {"loss": "huber"}),                               # the trust region, a robust loss
    (50, 2, {"bounds": ([-1.0, -1.0], [1.0, 1.0])}),          # the trust region, bounds far away
])
def test_a_fit_stopped_at_the_edge_of_the_models_domain_is_a_failure(rows, columns, options, domain_error):
    """The minimum (a_mm = 20) lies where the model cannot be evaluated (a_mm > 10): the solver
    stops at the edge. That is reported as a failure that counts the evaluations that failed,
    says why the last did and names the keys the step would move, largest first (three at most);
    with the edge beyond the minimum, the same fit succeeds."""
    keys = ("a_mm", *(f"k{i}_mm" for i in range(1, columns)))
    evaluate, failed, _, _ = _walled_line(rows, columns, 10.0, domain_error)
    with pytest.raises(ModelDomainError) as caught:
        fit(evaluate, keys, **options)
    message = str(caught.value)
    assert message.startswith(f"least squares on {', '.join(keys)} stopped where the model cannot be evaluated, "
                              f"not at a minimum: {len(failed)} of its ")
    why = "probe.csv row 4 (line 5): out of the rods' reach" if domain_error else \
        f"residuals not finite at 1 of {rows} rows, the first row 3"
    assert f"(the last: {why})" in message
    moved = message[message.index("% (") + 3:message.index("); start nearer")].split(", ")
    assert moved[0].startswith("a_mm by +") and len(moved) == min(columns, 3)
    assert all(re.fullmatch(r"(a|k\d)_mm by [+-][0-9.e+-]+", item) for item in moved), moved
    result = fit(_walled_line(rows, columns, 30.0)[0], keys, **options)
    assert result.estimates["a_mm"] == pytest.approx(20.0, abs=1e-3)


def test_a_budget_spent_on_points_the_model_cannot_take_says_so():
    """The solver's budget runs out while it keeps trying steps past the model's edge: the message
    counts those evaluations and says why the last one failed."""
    evaluate, failed, _, _ = _walled_line(50, 2, 10.0)
    with pytest.raises(SolverError) as caught:
        fit(evaluate, ("a_mm", "b_mm"), max_evaluations=15)
    assert failed
    assert str(caught.value) == (
        f"least squares on a_mm, b_mm did not converge within its budget of 15 evaluations ({len(failed)} of them "
        "at points the model cannot be evaluated at, the last: residuals not finite at 1 of 50 rows, the first row 3)")


def test_a_stall_a_tenth_of_a_micrometre_short_is_one_in_the_keys_units():
    """The edge 1e-4 mm short of the least-squares minimum (solved here in closed form): the fit
    stops on it, a step of about +1e-4 mm (1e-7 m, below the step threshold in metres) that would
    lower the cost by the share a projection on the columns gives at the point where it stopped."""
    design, target = _walled_line(50, 2, 0.0)[2:]
    best = np.linalg.lstsq(design, target, rcond=None)[0]
    evaluate, failed, _, _ = _walled_line(50, 2, best[0] * 1e3 - 1e-4)
    evaluate, points = _counted(evaluate)
    with pytest.raises(ModelDomainError) as caught:
        fit(evaluate, ("a_mm", "b_mm"))
    costs = [np.sum((design @ x - target) ** 2) for x in points]
    stopped = points[int(np.nanargmin(np.where([x[0] * 1e3 <= best[0] * 1e3 - 1e-4 for x in points], costs, np.nan)))]
    r = design @ stopped - target
    explained = design @ np.linalg.lstsq(design, r, rcond=None)[0]
    share = explained @ explained / (r @ r)
    assert 1e-4 < share < 0.9
    message = str(caught.value)
    assert f"lower the cost by {100.0 * share:.3g} % (" in message, message
    assert "a_mm by +0.0001" in message  # 1e-4 mm, not 1e-7 m
    assert failed


def _noisy_units_exponential(edge: float, loss_outliers: bool = True):
    """``b exp(a t)`` against a = 1, b = 2 with noise 1e-3 and three points 50 noise units off,
    the residuals in noise units; not finite where a > ``edge``."""
    t = np.linspace(0.0, 1.0, 40)
    rng = np.random.default_rng(9)
    y = 2.0 * np.exp(t) + rng.normal(0.0, 1e-3, t.size)
    if loss_outliers:
        y[[5, 17, 30]] += 0.05
    failed = []

    def evaluate(x):
        a, b = x * 1e3
        if a > edge:
            failed.append(a)
            return np.full(t.size, np.nan), np.full((t.size, 2), np.nan)
        e = np.exp(a * t)
        return (b * e - y) / 1e-3, np.column_stack([b * t * e, e]) * 1e6

    return evaluate, failed


@pytest.mark.parametrize("loss", ["soft_l1", "huber", "linear"])
def test_a_robust_minimum_with_steps_rejected_on_the_way_is_no_stall(loss):
    """A robust fit with outliers, from a far start whose steps leave the model's domain: at its
    minimum the least-squares step would still move the keys (towards the outliers), the step of
    the robust loss's own weights does not; at the least-squares minimum, the other way round (its
    residuals are many noise units: Huber's weights would move it). Each fit ends where it ends
    without the edge."""
    options = {"loss": loss}
    reference = fit(_noisy_units_exponential(np.inf)[0], ("a_mm", "b_mm"), [0.0, 1e-3], **options)
    assert np.abs(reference.residuals).max() > 10.0
    evaluate, failed = _noisy_units_exponential(1.5)
    result = fit(evaluate, ("a_mm", "b_mm"), [-4e-3, 1e-3] if loss == "linear" else [0.0, 1e-3], **options)
    assert failed
    for key in ("a_mm", "b_mm"):
        assert result.estimates[key] == pytest.approx(reference.estimates[key], rel=1e-7)


def test_a_key_held_on_its_bound_is_not_a_stall():
    """The minimum beyond a bound: the fit ends on the bound, with trial steps rejected on the way
    (the model's edge at a > 1.5); the step the held key would take is not counted against it."""
    evaluate, failed = _scaled_exponential(edge=1.5)
    result = fit(evaluate, ("a_mm", "b_mm"), [-4e-3, 1e-3], bounds=([-np.inf, -np.inf], [np.inf, 1.9e-3]))
    assert failed
    assert result.on_bound == ("b_mm",)
    assert result.estimates["b_mm"] == pytest.approx(1.9, rel=1e-9)


def test_exact_data_ends_without_a_stall_whatever_its_rounding():
    """Exact data, trial steps rejected on the way: at the minimum the rounding of the residuals
    may lie in the columns' span (a large share of a nil cost), but the step it asks is nil."""
    t = np.linspace(0.0, 1.0, 30)
    exact = np.exp(0.7 * t + math.log(1.3))  # computed otherwise than the model: rounding left

    def evaluate(x):
        a, b = x * 1e3
        if a > 3.0:
            return np.full(t.size, np.nan), np.full((t.size, 2), np.nan)
        e = np.exp(a * t)
        return b * e - exact, np.column_stack([b * t * e, e]) * 1e3

    evaluate, points = _counted(evaluate)
    result = fit(evaluate, ("a_mm", "b_mm"), [-4e-3, 1e-3])
    assert any(x[0] * 1e3 > 3.0 for x in points)
    assert result.estimates["a_mm"] == pytest.approx(0.7, abs=1e-9)
    r, j = evaluate(result.x())
    explained = j @ np.linalg.lstsq(j, r, rcond=None)[0]
    assert explained @ explained > 1e-6 * (r @ r)  # the rounding lies in the span: a share, no step


def test_a_start_the_model_cannot_be_evaluated_at_is_refused_as_it_is():
    """At the start there is nothing to fall back to: a ModelDomainError goes out unchanged, and
    non-finite residuals or Jacobian are named with their first row."""
    evaluate, _ = _scaled_exponential(edge=0.5, domain_error=True)
    with pytest.raises(ModelDomainError, match="probe.csv row 3"):
        fit(evaluate, ("a_mm", "b_mm"), [1e-3, 1e-3])
    design = _design()

    def bad_residuals(x):
        r = design @ x - 1e-3
        r[4] = np.nan
        return r, design

    with pytest.raises(SolverError, match=r"^least squares on a_mm, b_deg, c_mm: the residuals are not finite at "
                                          r"the start, at 1 of 10 rows, the first row 4$"):
        fit(bad_residuals, KEYS)
    wrong = design.copy()
    wrong[6, 1] = np.inf
    with pytest.raises(SolverError, match=r"Jacobian are not finite at the start, at 1 of 10 rows, the first row 6"):
        fit(lambda x: (design @ x - 1e-3, wrong), KEYS)


@pytest.mark.parametrize(("step_mm", "share", "stalls"), [
    (1.1e-6, 0.5, True), (0.9e-6, 0.5, False),      # STALL_STEP, 1e-6 of the key's unit, both sides
    (1.0, 1.1e-6, True), (1.0, 0.9e-6, False),      # STALL_REDUCTION, 1e-6 of the cost, both sides
])
def test_the_stall_limits_on_both_sides(step_mm, share, stalls):
    """At a point whose Gauss-Newton step and the share of the cost it removes are set in closed
    form (one key, ``r = a c + b e``, ``c`` the column, ``e`` orthogonal to it): a stall exactly
    when both are above their limits."""
    from types import SimpleNamespace

    from identification.fit.least_squares import STALL_REDUCTION, STALL_STEP, _refuse_stall

    assert (STALL_REDUCTION, STALL_STEP) == (1e-6, 1e-6)
    column = np.zeros(6)
    column[0] = 2.0                                   # m of residual per m of the key
    a = -step_mm * 1e-3                               # the step -(r . c) / (c . c) is -a [m]
    along = a * column
    other = np.zeros(6)
    other[1] = abs(along[0]) * math.sqrt(1.0 / share - 1.0)
    residuals = along + other
    cached = SimpleNamespace(failed=2, reason="probe.csv row 3: out of reach")
    solution = SimpleNamespace(active_mask=np.zeros(1), nfev=9)
    call = (cached, solution, residuals, column[:, None], ("a_mm",), np.array([1e-3]), "linear")
    if stalls:
        with pytest.raises(ModelDomainError, match=rf"^least squares on a_mm stopped .*: 2 of its 9 evaluations failed "
                                                   rf"\(the last: probe.csv row 3: out of reach\), .* lower the cost "
                                                   rf"by {100 * share:.3g} % \(a_mm by \+{step_mm:.4g}\)"):
            _refuse_stall(*call)
    else:
        assert _refuse_stall(*call) is None
