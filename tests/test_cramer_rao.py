"""The Cramer-Rao bound against Monte Carlo spreads, and the measurement plan's improvement."""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from delta_pin import to_si
from identification.delta4.cramer_rao import edge_stage_bound, observability, plane_stage_bound, with_grid
from identification.delta4.edge_stage import EDGE_KEYS
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS
from identification.delta4.planner import format_plan_comparison, propose_plan
from identification.delta4.setup import paper_setup
from identification.delta4.studies.runner import PAPER_NOISE, PAPER_TRUTH_MM_DEG, edge_trial, plane_trial

TRIALS = 120  # sampling error of a std ~ 1/sqrt(2N) = 6.5 %, well inside the 20 % tolerance


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(2) as executor:
        yield executor


def _spread(results, keys):
    good = [r for r in results if r is not None]
    assert len(good) == len(results)
    return {k: float(np.std([r[k] for r in good], ddof=1)) for k in keys}


def test_observability_matches_a_linear_model_written_out():
    rng = np.random.default_rng(1)
    jacobian = rng.normal(size=(40, 2))
    bound = observability(jacobian, ("a_mm", "b_deg"), 2e-3)
    covariance = 4e-6 * np.linalg.inv(jacobian.T @ jacobian)
    assert np.allclose(bound.covariance, covariance)
    assert bound.std["a_mm"] == pytest.approx(math.sqrt(covariance[0, 0]) / 1e-3)
    assert bound.std["b_deg"] == pytest.approx(math.degrees(math.sqrt(covariance[1, 1])))
    s = np.linalg.svd(jacobian * [1e-3, math.radians(1)], compute_uv=False)
    assert bound.condition_number == pytest.approx(s[0] / s[1])
    assert bound.noise_amplification == pytest.approx(s[1] ** 2 / s[0])


@pytest.mark.slow
def test_stage_1_monte_carlo_spread_agrees_with_the_bound(pool):
    # A 4 x 4 grid keeps the fits quick; the statistics (30 uniform +-0.1 mm samples per visit,
    # theta4 and theta4 + pi, the paper's weights) are the paper's.
    setup = with_grid(paper_setup(), knots=(4, 4))
    truth = PAPER_TRUTH_MM_DEG
    n = TRIALS
    results = list(pool.map(plane_trial, [setup] * n, [truth] * n, [PAPER_NOISE.amplitude] * n,
                            ["uniform"] * n, [(7, 0, t) for t in range(n)]))
    spread = _spread(results, PLANE_KEYS)
    bound = plane_stage_bound(setup, to_si(truth), PAPER_NOISE)
    for key in PLANE_KEYS:
        assert spread[key] / bound.std[key] == pytest.approx(1.0, abs=0.2), key


@pytest.mark.slow
def test_stage_2_monte_carlo_spread_agrees_with_the_bound(pool):
    setup = paper_setup()
    noise = NoiseModel(math.radians(0.1))
    n = TRIALS
    results = list(pool.map(edge_trial, [setup] * n, [PAPER_TRUTH_MM_DEG] * n, [noise.amplitude] * n,
                            ["uniform"] * n, [(7, 1, t) for t in range(n)]))
    spread = _spread(results, EDGE_KEYS)
    bound = edge_stage_bound(setup, to_si(PAPER_TRUTH_MM_DEG), noise)
    for key in EDGE_KEYS:
        assert spread[key] / bound.std[key] == pytest.approx(1.0, abs=0.2), key


@pytest.mark.slow
def test_plan_lowers_the_worst_bound_and_simulation_confirms(pool):
    # The plan keeps every reading in range over its prior error box (tests/test_plan.py), which
    # confines the knots near the paper's grid: 1.4x lower, where the nominal-only plan gave 5x.
    setup = paper_setup()
    plan = propose_plan(setup)
    assert plan.knots.shape == (100, 3)
    assert plan.improvement >= 1.3
    text = format_plan_comparison(plan)
    assert "theta1_off_deg" in text and "x lower" in text
    # Simulated campaigns with the proposed knots under the paper's errors: the readings stay in
    # the sensor's range (simulate_plane refuses otherwise) and the spread follows the bound.
    n = 40
    results = list(pool.map(plane_trial, [setup] * n, [PAPER_TRUTH_MM_DEG] * n, [PAPER_NOISE.amplitude] * n,
                            ["uniform"] * n, [(8, 0, t) for t in range(n)], [np.asarray(plan.knots)] * n))
    spread = _spread(results, PLANE_KEYS)
    bound = plane_stage_bound(setup, to_si(PAPER_TRUTH_MM_DEG), PAPER_NOISE, knots=plan.knots)
    reference = plane_stage_bound(setup, to_si(PAPER_TRUTH_MM_DEG), PAPER_NOISE)
    worst_simulated = max(spread.values())
    assert reference.worst[1] / worst_simulated >= 1.3 * 0.8
    for key in PLANE_KEYS:
        assert spread[key] / bound.std[key] == pytest.approx(1.0, abs=0.35), key
