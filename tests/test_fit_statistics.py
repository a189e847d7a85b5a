"""The one misfit test and the one covariance, against checks written independently here.

- the chi-square test's two tails against the regularised gamma functions, and its false-alarm
  rate against a Monte Carlo of Gaussian residuals of a linear fit: the fraction flagged on each
  tail is the nominal significance within binomial error;
- the covariance of a straight-line fit ``y = a + b t`` against the textbook sums (known noise,
  noise estimated from the residuals, and an unweighted fit of rows with unequal noise);
- the fit, the Delta procedure and both report pages giving the verdict of that one test: the
  page agrees with ``result.json`` on a campaign whose p-value lies between the old report's
  two-sided 1 % rule and the rule ``result.json`` uses.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
import re

import numpy as np
import pytest
from scipy.special import gammainc, gammaincc
from scipy.stats import chi2

from identification.cli import main
from identification.errors import IdentificationError
from identification.fit import (
    MISFIT_SIGNIFICANCE,
    ChiSquareTest,
    block_diagonal,
    chi_square_test,
    fit,
    least_squares_covariance,
)


def test_chi_square_tails_are_the_regularised_gamma_functions():
    for statistic, dof in ((3.2, 1), (12.0, 10), (95.0, 94), (5800.0, 5800), (1e-3, 7)):
        test = chi_square_test(statistic, dof)
        assert test.p_value == pytest.approx(gammaincc(dof / 2, statistic / 2), rel=1e-10)
        assert test.p_below == pytest.approx(gammainc(dof / 2, statistic / 2), rel=1e-10)
        assert test.significance == MISFIT_SIGNIFICANCE == 1e-3
    # the lower tail keeps its precision where 1 - sf is zero
    tiny = chi_square_test(1e-6, 10)
    assert 0.0 < tiny.p_below < 1e-30 and tiny.too_small and tiny.verdict == "noise overstated"


def test_verdict_at_each_threshold():
    dof = 20
    above = chi2.isf(MISFIT_SIGNIFICANCE, dof)
    below = chi2.ppf(MISFIT_SIGNIFICANCE, dof)
    assert chi_square_test(above * 1.001, dof).verdict == "misfit"
    assert chi_square_test(above * 0.999, dof).passed
    assert chi_square_test(below * 1.001, dof).passed
    assert chi_square_test(below * 0.999, dof).too_small
    fits = chi_square_test(dof, dof)
    assert fits.verdict == "fits" and "20 degrees of freedom" in fits.description and "fits" in fits.description
    # nothing to test: no degrees of freedom
    none = chi_square_test(3.0, 0)
    assert none.passed and none.verdict == "untested" and math.isnan(none.p_value)
    with pytest.raises(IdentificationError, match="significance 0.7"):
        chi_square_test(3.0, 2, significance=0.7)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fits.statistic = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("significance", [MISFIT_SIGNIFICANCE, 0.05])
def test_false_alarm_rate_of_gaussian_residuals_is_the_significance(significance):
    """N fits of a linear model (m = 12 rows, n = 3) to unit Gaussian noise: chi^2 = |r|^2 on 9
    degrees of freedom. Each tail flags a Binomial(N, alpha) count; it must lie within 4.5 of its
    standard deviations sqrt(N alpha (1 - alpha)) of N alpha (a test that used one tail's p-value
    for both, or 2 alpha, or m instead of m - n, is off by far more)."""
    rng = np.random.default_rng(7)
    m, n, trials = 12, 3, 200_000
    a = rng.normal(size=(m, n))
    projector = np.eye(m) - a @ np.linalg.solve(a.T @ a, a.T)  # residuals of the least-squares fit
    residuals = rng.normal(size=(trials, m)) @ projector
    tests = [chi_square_test(float(s), m - n, significance) for s in np.einsum("ij,ij->i", residuals, residuals)]
    expected = trials * significance
    spread = math.sqrt(trials * significance * (1.0 - significance))
    for flagged in (sum(t.too_large for t in tests), sum(t.too_small for t in tests)):
        assert abs(flagged - expected) < 4.5 * spread, (flagged, expected)
    assert sum(not t.passed for t in tests) == sum(t.too_large for t in tests) + sum(t.too_small for t in tests)


def _line(m=15, seed=3):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(-2.0, 5.0, m))
    return t, np.column_stack([np.ones(m), t])


def test_covariance_of_a_straight_line_fit_is_the_textbook_sums():
    """``y = a + b t`` with noise sigma: var b = sigma^2 / Sxx, var a = sigma^2 sum t^2 / (m Sxx),
    cov(a, b) = -sigma^2 mean(t) / Sxx with ``Sxx = sum (t - mean t)^2``."""
    t, design = _line()
    m = len(t)
    sxx = float(np.sum((t - t.mean()) ** 2))
    sigma = 0.02
    closed = sigma**2 / sxx * np.array([[np.sum(t**2) / m, -t.mean()], [-t.mean(), 1.0]])
    # known noise: the rows divided by it, C = (J^T J)^-1
    np.testing.assert_allclose(least_squares_covariance(design / sigma), closed, rtol=1e-12)
    # noise estimated from the residuals: sigma^2 replaced by |r|^2 / (m - 2)
    y = 0.3 - 1.2 * t + np.random.default_rng(4).normal(0.0, sigma, m)
    b = float(np.sum((t - t.mean()) * (y - y.mean())) / sxx)
    r = y - (y.mean() - b * t.mean()) - b * t
    s2 = float(r @ r) / (m - 2)
    np.testing.assert_allclose(least_squares_covariance(design, residuals=r), closed * s2 / sigma**2, rtol=1e-10)
    # unweighted fit, row i with its own std: b = sum c_i y_i, a = sum (1/m - mean(t) c_i) y_i
    row_std = np.linspace(0.01, 0.05, m)
    c = (t - t.mean()) / sxx
    coefficients = np.vstack([1.0 / m - t.mean() * c, c])
    sandwich = (coefficients * row_std**2) @ coefficients.T
    np.testing.assert_allclose(least_squares_covariance(design, row_std=row_std), sandwich, rtol=1e-10)
    # equal stated std: the sandwich is the known-noise covariance
    np.testing.assert_allclose(least_squares_covariance(design, row_std=np.full(m, sigma)), closed, rtol=1e-10)


def test_covariance_rejects_what_it_cannot_use():
    t, design = _line()
    with pytest.raises(IdentificationError, match="not both"):
        least_squares_covariance(design, residuals=t, row_std=t)
    with pytest.raises(IdentificationError, match=r"row_std must be \(15,\).*shape \(3,\)"):
        least_squares_covariance(design, row_std=np.ones(3))
    with pytest.raises(IdentificationError, match=r"m >= n.*shape \(2, 3\)"):
        least_squares_covariance(np.ones((2, 3)))
    with pytest.raises(IdentificationError, match="m > n to estimate the noise"):
        least_squares_covariance(np.eye(2), residuals=np.zeros(2))


def test_block_diagonal_stacks_independent_estimates():
    first, second = np.array([[4.0, 1.0], [1.0, 9.0]]), np.array([[2.5]])
    stacked = block_diagonal([first, second])
    np.testing.assert_array_equal(stacked, [[4.0, 1.0, 0.0], [1.0, 9.0, 0.0], [0.0, 0.0, 2.5]])
    assert block_diagonal([]).shape == (0, 0)
    with pytest.raises(IdentificationError, match=r"block 1 must be square, got shape \(1, 2\)"):
        block_diagonal([first, np.ones((1, 2))])


def test_the_fit_reports_the_one_tests_verdict():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(30, 2)) * 100.0
    keys = ("a_mm", "b_deg")
    for noise, verdict in ((1.0, "fits"), (3.0, "misfit"), (0.2, "noise overstated")):
        y = a @ np.array([1e-3, 2e-3]) + noise * rng.normal(size=30)
        result = fit(lambda x, y=y: (a @ x - y, a), keys, noise_known=True)
        test = result.chi_square_test
        assert isinstance(test, ChiSquareTest) and test.verdict == verdict
        assert (test.statistic, test.dof, test.p_value) == (result.chi_square, 28, result.chi_square_p)
        assert result.misfit == (not test.passed)
        assert any(w.startswith("misfit: ") for w in result.warnings) == test.too_large
        assert any("smaller than the stated noise" in w for w in result.warnings) == test.too_small
    unknown = fit(lambda x: (a @ x - y, a), keys)
    assert unknown.chi_square_test is None and not unknown.misfit


# ---- the Delta 4: its page and result.json give one verdict -------------------------------------


def _table_rows(text: str, table_id: str) -> list[list[str]]:
    table = re.search(rf"<table[^>]*id='{table_id}'[^>]*>(.*?)</table>", text, re.S).group(1)
    rows = re.findall(r"<tr>(.*?)</tr>", table, re.S)
    return [[html.unescape(re.sub("<[^>]+>", "", c)) for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", r, re.S)]
            for r in rows]


@pytest.fixture(scope="module")
def delta_campaign(tmp_path_factory):
    from identification.delta4.cramer_rao import with_grid
    from identification.delta4.setup import load_setup, paper_setup, write_setup

    folder = tmp_path_factory.mktemp("delta")
    write_setup(with_grid(paper_setup(), knots=(4, 4)), folder / "input.toml")
    (folder / "truth.json").write_text('{"delta_x_deg": 0.3, "theta2_off_deg": -0.4, "d_y_mm": 1.5}')
    campaign = folder / "campaign"
    assert main(["simulate", "--setup", str(folder / "input.toml"), "--truth", str(folder / "truth.json"),
                 "--out", str(campaign)]) == 0
    return campaign, load_setup(campaign / "setup.toml")


def _identify(campaign, setup_path, out, report=None) -> dict:
    args = ["identify", "--setup", str(setup_path), "--plane", str(campaign / "plane.csv"),
            "--edges", str(campaign / "edges.csv"), "--json", str(out), "--quiet"]
    assert main(args + (["--report", str(report)] if report else [])) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize("tail", ["upper", "lower"])
def test_the_delta_page_gives_result_jsons_verdict_between_the_old_thresholds(delta_campaign, tmp_path, tail):
    """Stage 1's residual statistic scales as 1 / sigma^2: stating the noise scaled by
    ``sqrt(chi0 / chi*)`` puts its p-value at 0.003 on the chosen tail, where the old page's
    two-sided 1 % rule (0.005 < p < 0.995) failed it and result.json's rule passes it."""
    from identification.delta4.setup import write_setup

    campaign, stated = delta_campaign
    first = _identify(campaign, campaign / "setup.toml", tmp_path / "first.json")
    recorded = first["misfit"]["plane"]["residuals"]
    dof = recorded["dof"]
    target = chi2.isf(0.003, dof) if tail == "upper" else chi2.ppf(0.003, dof)
    scaled = dataclasses.replace(stated, sensor_noise=stated.sensor_noise * math.sqrt(recorded["chi_square"] / target))
    write_setup(scaled, tmp_path / "setup.toml")
    result = _identify(campaign, tmp_path / "setup.toml", tmp_path / "result.json", tmp_path / "report.html")
    plane = result["misfit"]["plane"]["residuals"]
    p_value = plane["p_value"] if tail == "upper" else 1.0 - plane["p_value"]
    assert p_value == pytest.approx(0.003, rel=1e-3)
    assert not 0.005 < plane["p_value"] < 0.995  # the old page failed it ...
    assert not any("stage 1 residuals" in c for c in result["checks"])  # ... result.json does not
    rows = {r[0]: r for r in _table_rows((tmp_path / "report.html").read_text(), "misfit-table")[1:]}
    assert rows["stage 1 (plane)"][4] == "passes"
    # every test on the page: its statistic and verdict are result.json's
    for name, stage, test, label in (("stage 1 (plane)", "plane", "residuals", "stage 1 residuals"),
                                     ("stage 1 (plane), visit spreads", "plane", "spreads", "stage 1 spreads"),
                                     ("stage 2 (edges)", "edges", "residuals", "stage 2 residuals")):
        values = result["misfit"][stage][test]
        assert float(rows[name][1]) == pytest.approx(values["chi_square"], rel=1e-3)
        assert int(rows[name][2]) == values["dof"]
        assert (rows[name][4] == "FAILS") == any(label in c for c in result["checks"]), name


@pytest.mark.parametrize("tail", ["above", "below"])
@pytest.mark.parametrize("probability, rejected", [(0.004, True), (0.006, False)])
def test_a_stated_noise_is_rejected_at_one_percent_on_either_tail(tail, probability, rejected):
    """The stated-noise test is two-sided at 1 % in all: 0.5 % on each tail, both tails counted."""
    from identification.fit.variance_components import block_variances

    rows = 40
    # one extra row carries the only parameter: the tested block spends none of it (dof = rows exactly)
    jacobian = np.zeros((rows + 1, 1))
    jacobian[rows, 0] = 1.0
    quantile = 1.0 - probability if tail == "above" else probability
    statistic = chi2.ppf(quantile, rows)
    residuals = np.append(np.full(rows, math.sqrt(statistic / rows)), 0.0)
    (block,) = block_variances(residuals, jacobian, [np.arange(rows)])
    assert block.dof == pytest.approx(rows)
    assert (block.p_above if tail == "above" else block.p_below) == pytest.approx(probability, rel=1e-6)
    assert block.factor == pytest.approx(math.sqrt(statistic / rows))
    assert block.rejected is rejected


# ---- the edges of each rule: what a mutation of one comparison or argument would change -------------


@pytest.mark.parametrize("significance", [0.0, 0.5, -0.1, 0.7])
def test_a_significance_outside_the_open_interval_is_refused(significance):
    with pytest.raises(IdentificationError, match=rf"significance {significance!r}: valid is a probability in \(0, 0.5\)"):
        chi_square_test(3.0, 2, significance=significance)


@pytest.mark.parametrize("significance", [1e-12, 0.4999])
def test_a_significance_just_inside_the_interval_is_used_on_both_tails(significance):
    test = chi_square_test(2.0, 2, significance=significance)
    assert test.significance == significance
    # chi-square(2) has the closed form P(X >= s) = exp(-s / 2)
    assert test.p_value == pytest.approx(math.exp(-1.0), rel=1e-12)
    assert test.p_below == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)
    assert test.too_large == (math.exp(-1.0) < significance)


@pytest.mark.parametrize("dof", [0, -3])
def test_no_degrees_of_freedom_keep_the_statistic_and_leave_both_tails_untested(dof):
    test = chi_square_test(7.5, dof, significance=0.02)
    assert (test.statistic, test.dof, test.significance) == (7.5, dof, 0.02)
    assert math.isnan(test.p_value) and math.isnan(test.p_below)
    assert test.passed and test.verdict == "untested" and "no degrees of freedom" in test.description


def test_a_square_jacobian_of_known_noise_is_its_inverse_squared():
    """m = n: nothing is left to estimate a noise from, but with the noise known ``C = J^-1 J^-T``."""
    jacobian = np.array([[2.0, 1.0], [0.0, 4.0]])
    inverse = np.linalg.inv(jacobian)
    np.testing.assert_allclose(least_squares_covariance(jacobian), inverse @ inverse.T, rtol=1e-12)


def test_integer_inputs_give_the_covariance_of_their_float_copies():
    """Small integer types (a design of counts) are converted before any product: in int8, ``J^T J``,
    ``r^T r`` and ``sigma^2`` would wrap around."""
    jacobian = np.array([[10, 1], [9, 2], [8, 3], [7, 5]], dtype=np.int8)
    residuals = np.array([12, -11, 9, 13], dtype=np.int8)
    row_std = np.array([12, 11, 13, 12], dtype=np.int8)
    design = jacobian.astype(float)
    normal = np.linalg.inv(design.T @ design)
    np.testing.assert_allclose(least_squares_covariance(jacobian), normal, rtol=1e-12)
    r = residuals.astype(float)
    np.testing.assert_allclose(least_squares_covariance(jacobian, residuals=residuals), r @ r / 2 * normal, rtol=1e-12)
    gain = normal @ design.T
    np.testing.assert_allclose(least_squares_covariance(jacobian, row_std=row_std),
                               gain @ np.diag(row_std.astype(float) ** 2) @ gain.T, rtol=1e-12)


def test_the_shape_errors_name_the_argument():
    t, design = _line()
    with pytest.raises(IdentificationError, match=r"^residuals must be \(15,\) like the jacobian's rows, got shape \(3,\)$"):
        least_squares_covariance(design, residuals=np.ones(3))
    with pytest.raises(IdentificationError, match=r"^give residuals \(noise estimated\) or row_std \(noise stated\), not both$"):
        least_squares_covariance(design, residuals=t, row_std=t)


def test_three_blocks_of_three_sizes_sit_on_the_diagonal_in_order():
    blocks = [np.array([[1.0]]), np.array([[2.0, 0.5], [0.5, 3.0]]), np.arange(9.0).reshape(3, 3) + 4.0]
    stacked = block_diagonal(blocks)
    expected = np.zeros((6, 6))
    expected[0, 0] = 1.0
    expected[1:3, 1:3] = blocks[1]
    expected[3:6, 3:6] = blocks[2]
    np.testing.assert_array_equal(stacked, expected)
    # a scalar is a 1 x 1 block; a complex block is refused, not cut to its real part
    np.testing.assert_array_equal(block_diagonal([2.0, [[3.0]]]), [[2.0, 0.0], [0.0, 3.0]])
    with pytest.raises(TypeError):
        block_diagonal([[[1.0 + 2.0j]]])


def test_a_block_without_degrees_of_freedom_has_no_factor_and_the_next_block_still_has_one():
    """Rows 0-1 carry one parameter each (leverage 1: dof 0); rows 2-5 share one more (dof 3); a
    block of one row with leverage 1/2 has dof 1/2 and still a factor."""
    from identification.fit.variance_components import block_variances, hat_diagonal

    jacobian = np.zeros((8, 4))
    jacobian[0, 0] = jacobian[1, 1] = 1.0
    jacobian[2:6, 2] = 1.0
    jacobian[6:8, 3] = 1.0
    residuals = np.array([0.3, -0.4, 1.0, -2.0, 0.5, 0.5, 0.25, -0.25])
    np.testing.assert_allclose(hat_diagonal(jacobian), [1.0, 1.0, 0.25, 0.25, 0.25, 0.25, 0.5, 0.5], atol=1e-15)
    none, shared, half = block_variances(residuals, jacobian, [[0, 1], np.arange(2, 6), [6]])
    assert math.isnan(none.factor) and math.isnan(none.p_above) and math.isnan(none.p_below)
    assert (none.statistic, none.dof, none.rows) == (pytest.approx(0.25), 0.0, 2)
    assert not none.rejected
    statistic = 1.0 + 4.0 + 0.25 + 0.25
    assert (shared.statistic, shared.dof, shared.rows) == (pytest.approx(statistic), pytest.approx(3.0), 4)
    assert shared.factor == pytest.approx(math.sqrt(statistic / 3.0))
    assert shared.p_above == pytest.approx(chi2.sf(statistic, 3.0)) and shared.p_below == pytest.approx(
        chi2.cdf(statistic, 3.0))
    assert (half.dof, half.rows, half.statistic) == (pytest.approx(0.5), 1, pytest.approx(0.0625))
    assert half.factor == pytest.approx(math.sqrt(0.0625 / 0.5))


@pytest.mark.parametrize("limit, tested", [(1.0, False), (1.0 - 1e-9, True)])
def test_degrees_of_freedom_at_most_the_limit_are_none_and_said_as_zero(monkeypatch, limit, tested):
    """A block's degrees of freedom within ``_NO_DOF`` of zero are none (the rounding of its rows'
    leverage decides nothing): a block of one row of leverage 1/2 (dof 1/2), the limit set at its
    computed dof and just below it (the rule, not the value, is tested)."""
    from identification.fit import variance_components
    from identification.fit.variance_components import block_variances

    jacobian = np.zeros((2, 1))
    jacobian[:, 0] = 1.0
    residuals = np.array([0.25, -0.25])
    (free,) = block_variances(residuals, jacobian, [[0]])
    assert free.dof == pytest.approx(0.5)
    monkeypatch.setattr(variance_components, "_NO_DOF", free.dof * limit)
    (half,) = block_variances(residuals, jacobian, [[0]])
    if tested:
        assert half.dof == free.dof and half.factor == pytest.approx(math.sqrt(0.0625 / 0.5))
    else:
        assert half.dof == 0.0 and math.isnan(half.factor) and math.isnan(half.p_above)


def test_block_variances_take_float_row_indices_and_integer_residuals():
    """Row indices computed as floats are indices; int8 residuals are squared without wrapping."""
    from identification.fit.variance_components import block_variances

    jacobian = np.zeros((5, 1))
    jacobian[4, 0] = 1.0
    residuals = np.array([12, -12, 12, 12, 0], dtype=np.int8)
    (block,) = block_variances(residuals, jacobian, [np.array([0.0, 1.0, 2.0, 3.0])])
    assert block.statistic == 576.0 and block.dof == pytest.approx(4.0) and block.factor == pytest.approx(12.0)
