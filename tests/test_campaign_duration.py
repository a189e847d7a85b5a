"""The campaign duration model against closed forms of its motions and the paper's minutes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from identification.delta4.duration import (
    CampaignTiming,
    campaign_duration,
    largest_grid_within,
    plane_stage_duration,
    stops_duration,
    sweep_duration,
    sweep_edge_positions,
    trapezoidal_move_time,
)
from identification.delta4.setup import Cylinder, GridPlan, SweepPlan, paper_setup
from identification.errors import IdentificationError, InvalidValueError


def _profile_time(distance: float, speed: float, acceleration: float) -> float:
    # peak speed min(v, sqrt(D a)); ramps cover v_peak^2 / a together, the rest is cruise
    peak = min(speed, math.sqrt(distance * acceleration))
    ramps = 2.0 * peak / acceleration
    return ramps + (distance - peak * peak / acceleration) / peak


def _reach(duration: float, speed: float, acceleration: float) -> float:
    # farthest a rest-to-rest move can go in this time: integral of min(v, a t, a (T - t))
    t = np.linspace(0.0, duration, 200001)
    velocity = np.minimum(speed, acceleration * np.minimum(t, duration - t))
    return float(np.sum((velocity[1:] + velocity[:-1]) * np.diff(t)) / 2.0)


@pytest.mark.parametrize("distance", [0.001, 0.02, 0.04, 0.2, 1.3])
def test_move_time_is_the_trapezoidal_profile(distance):
    speed, acceleration = 0.2, 1.0  # cruise reached from 0.04 m on
    expected = _profile_time(distance, speed, acceleration)
    assert trapezoidal_move_time(distance, speed, acceleration) == pytest.approx(expected, rel=1e-12)
    assert trapezoidal_move_time(-distance, speed, acceleration) == pytest.approx(expected, rel=1e-12)
    # the shortest time: the limits let the plate cover the distance in it, not in 1 % less
    time = trapezoidal_move_time(distance, speed, acceleration)
    assert _reach(time, speed, acceleration) == pytest.approx(distance, rel=1e-6)
    assert _reach(0.99 * time, speed, acceleration) < distance


def test_move_time_of_nothing_is_zero_and_bad_limits_are_refused():
    assert trapezoidal_move_time(0.0, 1.0, 1.0) == 0.0
    with pytest.raises(InvalidValueError, match="speed"):
        trapezoidal_move_time(1.0, 0.0, 1.0)
    with pytest.raises(IdentificationError, match="acceleration"):
        trapezoidal_move_time(1.0, 1.0, -2.0)
    with pytest.raises(InvalidValueError, match="dwell"):
        CampaignTiming(dwell=-1.0)


def test_stops_add_moves_dwell_and_readings_written_out():
    timing = CampaignTiming()
    grid = GridPlan(height=-0.52, size=(0.1, 0.1), knots=(2, 2), samples=30)
    duration = plane_stage_duration(grid, timing)
    # order: (x0,y0) at 0, pi; (x1,y0) at 0, pi; (x0,y1) ...: half turns in place, and a
    # 0.1 m move (or the 0.1 sqrt(2) diagonal back) while theta4 turns back
    half_turn = _profile_time(math.pi, timing.theta4_speed, timing.theta4_acceleration)
    side = _profile_time(0.1, timing.speed, timing.acceleration)
    diagonal = _profile_time(0.1 * math.sqrt(2.0), timing.speed, timing.acceleration)
    moves = 4 * half_turn + 2 * max(side, half_turn) + max(diagonal, half_turn)
    assert duration.moves == pytest.approx(moves, rel=1e-12)
    assert duration.dwell == pytest.approx(8 * timing.dwell)
    assert duration.readings == pytest.approx(8 * 30 / timing.sampling_rate)
    assert duration.total == pytest.approx(moves + 8 * (timing.dwell + 0.6))
    with pytest.raises(InvalidValueError, match="theta4"):
        stops_duration(np.zeros((3, 3)), [0.0, 1.0], 30)


def test_edge_positions_are_where_the_simulated_spot_crosses_the_rims():
    from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
    from identification.delta4.simulator import simulate_edges

    setup = paper_setup()
    setup = dataclasses.replace(setup, sweep=dataclasses.replace(setup.sweep, theta4=(0.0,)))
    robot = campaign_robot(setup)
    kinematics = calibration_kinematics(robot, setup)
    edges = simulate_edges(kinematics, setup, campaign_planner(setup, robot), np.random.default_rng(0))
    spots = np.array([kinematics.frame_placement("plate", q).translation[:2] for q in edges.joints])
    arcs = np.sort((np.arctan2(spots[:, 1], spots[:, 0]) % (2 * math.pi)) * setup.sweep.radius)
    expected = sweep_edge_positions(setup.sweep, setup.cylinders)
    # the first cylinder's entry is at a negative azimuth, wrapped by the simulator's atan2
    expected = np.sort(expected % (2 * math.pi * setup.sweep.radius))
    assert np.allclose(arcs, expected, atol=1e-9)


def test_sweep_counts_one_search_per_rim_and_sweep():
    timing = CampaignTiming()
    sweep = SweepPlan(radius=0.2, height=-0.48, theta4=(0.0, math.pi))
    cylinders = (Cylinder((0.2, 0.0), 0.015, -0.61), Cylinder((-0.2, 0.0), 0.015, -0.61))
    duration = sweep_duration(sweep, cylinders, timing)
    search = _profile_time(timing.search_margin, timing.search_speed, timing.acceleration)
    assert duration.stops == 8
    assert duration.search == pytest.approx(8 * search, rel=1e-12)
    half = 0.2 * math.acos(1.0 - 0.015**2 / (2 * 0.2**2))   # rim to cylinder centre, as an arc
    across = 2 * half - timing.search_margin                # exit's search start from the entry
    between = math.pi * 0.2 - 2 * half - timing.search_margin
    moves = 2 * (2 * _profile_time(across, timing.speed, timing.acceleration)
                 + _profile_time(between, timing.speed, timing.acceleration))
    moves += max(_profile_time(between, timing.speed, timing.acceleration),
                 _profile_time(math.pi, timing.theta4_speed, timing.theta4_acceleration))
    assert duration.moves == pytest.approx(moves, rel=1e-9)
    with pytest.raises(InvalidValueError, match="does not cross"):
        sweep_duration(sweep, (Cylinder((0.1, 0.0), 0.015, -0.61),), timing)


def test_the_papers_campaigns_take_less_than_its_minutes():
    setup = paper_setup()
    largest = dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=(11, 11)))
    duration = campaign_duration(largest)
    assert duration.plane.minutes < 8.0          # "carried out in less than 8 minutes" (M = 121)
    assert duration.edges.minutes < 15.0         # "run in less than 15 mn" (8 cylinders)
    assert duration.summary().startswith("campaign time: stage 1 ")
    assert campaign_duration(setup).plane.minutes < duration.plane.minutes


def test_largest_grid_within_a_budget_is_the_brute_force_one():
    grid = paper_setup().grid
    seconds = {n: plane_stage_duration(dataclasses.replace(grid, knots=(n, n))).total for n in range(1, 20)}
    assert all(seconds[n] < seconds[n + 1] for n in range(1, 19))
    for budget_min in (0.05, 1.0, 6.3, 8.0):
        budget = budget_min * 60.0
        fitting = [n for n, s in seconds.items() if s <= budget]
        assert largest_grid_within(budget, grid, max_side=19) == (max(fitting) if fitting else None)
    assert largest_grid_within(8.0 * 60.0, grid) == 11  # the paper's M = 121 in under 8 minutes
