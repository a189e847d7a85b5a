"""The noise model's terms against their formulas: spreads, the gain error, the rounding step,
the surface state's std and correlation, and the simulator reading through them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from identification.delta4.noise_models import LB12_LINEARITY, LB12_RESOLUTION, NoiseModel, SensorState
from identification.errors import IdentificationError, InvalidValueError

N = 20000  # sampling error of a std ~ 1/sqrt(2N) = 0.5 %


@pytest.mark.parametrize("kind, std", [("uniform", 1e-4 / math.sqrt(3.0)), ("gaussian", 1e-4)])
def test_reading_noise_has_the_stated_std(kind, std):
    noise = NoiseModel(1e-4, kind)
    assert noise.std == pytest.approx(std)
    samples = noise.sample(np.random.default_rng(0), N)
    assert np.std(samples) == pytest.approx(std, rel=0.03)
    assert abs(np.mean(samples)) < 4 * std / math.sqrt(N)


def test_without_systematic_terms_a_reading_is_the_distance_plus_the_same_noise():
    noise = NoiseModel(1e-4)
    plain = 0.04 + noise.sample(np.random.default_rng(3), 30)
    rng = np.random.default_rng(3)
    state = noise.realise(rng)  # draws nothing: the stream is the one of the plain sample
    assert np.array_equal(state.read(rng, 0.04, 30), plain)


def test_gain_error_is_within_the_linearity_and_has_its_std():
    noise = NoiseModel(linearity=LB12_LINEARITY)
    rng = np.random.default_rng(1)
    gains = np.array([noise.realise(rng).gain for _ in range(N)])
    assert np.all(np.abs(gains) <= LB12_LINEARITY)
    assert np.std(gains) == pytest.approx(LB12_LINEARITY / math.sqrt(3.0), rel=0.03)
    assert noise.gain_std == pytest.approx(LB12_LINEARITY / math.sqrt(3.0))
    state = SensorState(noise, gain=0.004)
    distances = np.array([0.031, 0.04, 0.049])
    errors = [state.read(rng, d, 1)[0] - d for d in distances]
    assert np.allclose(errors, 0.004 * distances, rtol=0, atol=1e-15)  # 0.5 % of 40 mm = 0.2 mm at most


def test_readings_are_multiples_of_the_resolution_and_the_rounding_has_its_std():
    rng = np.random.default_rng(2)
    exact = NoiseModel(resolution=LB12_RESOLUTION).realise(rng)
    distances = rng.uniform(0.03, 0.05, N)
    readings = np.array([exact.read(rng, d, 1)[0] for d in distances])
    steps = readings / LB12_RESOLUTION
    assert np.allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    errors = readings - distances
    assert np.max(np.abs(errors)) <= LB12_RESOLUTION / 2 * (1 + 1e-9)
    assert np.std(errors) == pytest.approx(LB12_RESOLUTION / math.sqrt(12.0), rel=0.03)
    noisy = NoiseModel(1e-4, resolution=LB12_RESOLUTION)
    assert noisy.reading_std == pytest.approx(math.hypot(1e-4 / math.sqrt(3), 2e-6 / math.sqrt(12)))
    visit = noisy.realise(rng).read(rng, 0.04, N)
    assert np.std(visit) == pytest.approx(noisy.reading_std, rel=0.03)


def test_surface_state_has_its_std_and_gaussian_correlation_and_is_shared_by_a_visit():
    noise = NoiseModel(surface=1e-5, surface_length=4e-3)
    rng = np.random.default_rng(4)
    lag = np.array([4e-3, 0.0])
    pairs = []
    for _ in range(4000):
        surface = noise.realise(rng).surface
        pairs.append((surface.height((0.1, 0.05)), surface.height(np.array([0.1, 0.05]) + lag)))
    pairs = np.array(pairs)
    assert np.std(pairs[:, 0]) == pytest.approx(1e-5, rel=0.05)
    assert np.corrcoef(pairs.T)[0, 1] == pytest.approx(math.exp(-0.5), abs=0.05)
    state = noise.realise(rng)
    visit = state.read(rng, 0.04, 30, (0.0, 0.0))
    assert np.allclose(visit, 0.04 + state.surface.height((0.0, 0.0)), rtol=0, atol=1e-15)
    with pytest.raises(InvalidValueError, match="spot"):
        state.read(rng, 0.04, 3)


def test_bad_values_raise_the_packages_own_error():
    with pytest.raises(InvalidValueError, match="kind"):
        NoiseModel(1e-4, "laplace")
    with pytest.raises(IdentificationError, match="amplitude"):
        NoiseModel(-1.0)
    with pytest.raises(InvalidValueError, match="resolution"):
        NoiseModel(resolution=math.nan)
    with pytest.raises(InvalidValueError, match="surface_length"):
        NoiseModel(surface=1e-5, surface_length=0.0)


def test_simulated_plane_readings_carry_the_gain_and_the_rounding(delta_setup_and_robot):
    # the simulator's readings, noise-free, are exactly Q((1 + g) t) of its true distances t
    from identification.delta4.simulator import simulate_plane

    setup, robot, kinematics, planner = delta_setup_and_robot
    plain = simulate_plane(kinematics, setup, planner, np.random.default_rng(0), NoiseModel())
    lb12 = NoiseModel.lb12()
    rng = np.random.default_rng(5)
    gain = lb12.realise(np.random.default_rng(5)).gain
    read = simulate_plane(kinematics, setup, planner, rng, lb12)
    expected = LB12_RESOLUTION * np.round(plain.distance * (1 + gain) / LB12_RESOLUTION)
    assert gain != 0.0
    assert np.allclose(read.distance, expected, rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def delta_setup_and_robot():
    from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
    from identification.delta4.setup import paper_setup

    setup = paper_setup()
    setup = dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=(3, 3), samples=2))
    robot = campaign_robot(setup)
    kinematics = calibration_kinematics(robot, setup)
    return setup, robot, kinematics, campaign_planner(setup, robot)


def test_a_gain_error_goes_into_d_z_as_the_gain_times_the_stand_off():
    # readings (1 + g) t: the fit scales every parameter by 1 + g and d_z takes up g t0
    from identification.delta4.setup import paper_setup
    from identification.delta4.studies.sensor_studies import SENSOR_STUDY_TRUTH, sensor_plane_trial

    setup = paper_setup()
    setup = dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=(4, 4), samples=1))
    model = NoiseModel(linearity=LB12_LINEARITY)
    gain = model.realise(np.random.default_rng([3])).gain
    estimates = sensor_plane_trial(setup, SENSOR_STUDY_TRUTH, model, (3,))
    stand_off_mm = (setup.grid.height + setup.sensor_offset[2] - setup.plane_height) * 1e3
    truth = SENSOR_STUDY_TRUTH
    shift = estimates["d_z_mm"] - truth["d_z_mm"]
    assert shift == pytest.approx(gain * (stand_off_mm + truth["d_z_mm"]), rel=0.03)
    assert abs(shift) > 0.05  # a tenth of a millimetre for a 0.4 % gain
    for key in ("delta_x_deg", "delta_y_deg", "theta1_off_deg", "theta2_off_deg", "theta3_off_deg"):
        assert estimates[key] == pytest.approx((1 + gain) * truth[key], abs=1e-3), key
