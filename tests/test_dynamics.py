"""Vehicle dynamics, rudder servo and ocean current: tests that catch a wrong model.

Every model-level property runs on all three models; the numbers come from docs/sources.md
(Fossen's remus100 turns on ~21 m at 15 deg rudder, Prestero's on ~6 m, Nomoto on U / (K delta)).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auv_sil.config import load_config
from auv_sil.sections.current import CurrentConfig
from auv_sil.sections.vehicle import VehicleConfig
from vehicle_sim.current import OceanCurrent
from vehicle_sim.dynamics import Vehicle, VehicleState, wrap_angle

MODELS = ("fossen", "prestero", "nomoto")
CONTROL_PERIOD = 0.1
NO_CURRENT = (0.0, 0.0)


def vehicle_config(model: str = "fossen", **changes) -> VehicleConfig:
    return dataclasses.replace(load_config(None).vehicle, model=model, **changes)


def make_vehicle(model: str = "fossen", heading: float = 0.0, speed: float | None = None, **changes) -> Vehicle:
    cfg = vehicle_config(model, **changes)
    vehicle = Vehicle(cfg)
    vehicle.reset(0.0, 0.0, heading, cfg.cruise_speed if speed is None else speed)
    return vehicle


def run(vehicle: Vehicle, seconds: float, rudder: float, current=NO_CURRENT) -> list[VehicleState]:
    """Advance by control periods, returning the state after each one."""
    states = []
    for _ in range(round(seconds / CONTROL_PERIOD)):
        vehicle.advance(CONTROL_PERIOD, rudder, current)
        states.append(vehicle.state)
    return states


def ground_speed(s: VehicleState) -> float:
    return math.hypot(s.surge, s.sway)


def hold_heading(vehicle: Vehicle, seconds: float, heading: float, current) -> None:
    """A PD heading autopilot (needed by Prestero's model, which is unstable in yaw)."""
    for _ in range(round(seconds / CONTROL_PERIOD)):
        s = vehicle.state
        vehicle.advance(CONTROL_PERIOD, -1.0 * wrap_angle(s.heading - heading) - 1.0 * s.yaw_rate, current)


# ------------------------------------------------------------------------------------------
# Straight running, speed, sign convention, symmetry
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("cruise", [1.0, 1.5, 2.5])
def test_straight_run_settles_at_cruise_speed(model, cruise):
    vehicle = make_vehicle(model, speed=0.3, cruise_speed=cruise)
    final = run(vehicle, 90.0, 0.0)[-1]
    assert final.surge == pytest.approx(cruise, rel=0.05)
    assert final.sway == 0.0 and final.yaw_rate == 0.0


@pytest.mark.parametrize("model", MODELS)
def test_zero_rudder_keeps_heading_without_current(model):
    heading = 0.7
    vehicle = make_vehicle(model, heading=heading)
    final = run(vehicle, 300.0, 0.0)[-1]
    assert final.heading == pytest.approx(heading, abs=1e-9)
    # The track is the straight line through the start along the heading.
    assert final.north * math.sin(heading) - final.east * math.cos(heading) == pytest.approx(0.0, abs=1e-6)
    assert math.hypot(final.north, final.east) == pytest.approx(300.0 * 1.5, rel=0.01)


@pytest.mark.parametrize("model", MODELS)
def test_positive_rudder_turns_to_starboard(model):
    vehicle = make_vehicle(model, heading=0.0)  # heading north: a starboard turn goes east
    states = run(vehicle, 10.0, math.radians(10.0))
    assert states[20].yaw_rate > 0.0 and states[20].heading > 0.0
    assert states[-1].heading > states[20].heading
    assert states[-1].east > 0.0
    assert states[-1].rudder_angle == pytest.approx(math.radians(10.0))


@pytest.mark.parametrize("model", MODELS)
def test_port_and_starboard_turns_mirror_each_other(model):
    sequence = [12.0] * 150 + [-4.0] * 100 + [20.0] * 150  # degrees, per control period
    tracks = []
    for sign in (1.0, -1.0):
        vehicle = make_vehicle(model)
        for deg in sequence:
            vehicle.advance(CONTROL_PERIOD, sign * math.radians(deg), NO_CURRENT)
        tracks.append(vehicle.state)
    starboard, port = tracks
    assert starboard.heading != 0.0
    assert port.north == pytest.approx(starboard.north, abs=1e-9)
    assert port.east == pytest.approx(-starboard.east, abs=1e-9)
    assert port.heading == pytest.approx(-starboard.heading, abs=1e-12)
    assert port.surge == pytest.approx(starboard.surge, abs=1e-12)
    assert port.sway == pytest.approx(-starboard.sway, abs=1e-12)
    assert port.yaw_rate == pytest.approx(-starboard.yaw_rate, abs=1e-12)
    assert port.rudder_angle == pytest.approx(-starboard.rudder_angle, abs=1e-15)


# ------------------------------------------------------------------------------------------
# Turning circle
# ------------------------------------------------------------------------------------------


def steady_turn(model: str, rudder_deg: float) -> tuple[float, float, float]:
    """(geometric radius of one full steady circle, U / r, steady ground speed)."""
    vehicle = make_vehicle(model)
    run(vehicle, 120.0, math.radians(rudder_deg))  # settle
    s = vehicle.state
    period = 2.0 * math.pi / s.yaw_rate
    circle = run(vehicle, period, math.radians(rudder_deg))
    north = np.array([c.north for c in circle])
    east = np.array([c.east for c in circle])
    radius = float(np.mean(np.hypot(north - north.mean(), east - east.mean())))
    final = vehicle.state
    return radius, ground_speed(final) / final.yaw_rate, ground_speed(final)


@pytest.mark.parametrize(
    "model, low, high",
    [("fossen", 15.0, 30.0), ("prestero", 3.0, 12.0), ("nomoto", None, None)],
)
def test_turning_radius_at_15_degrees(model, low, high):
    radius, kinematic_radius, _ = steady_turn(model, 15.0)
    assert radius == pytest.approx(kinematic_radius, rel=0.02)  # a steady circle, not a spiral
    if model == "nomoto":
        cfg = vehicle_config(model)
        assert radius == pytest.approx(cfg.cruise_speed / (cfg.nomoto_gain * math.radians(15.0)), rel=0.02)
    else:
        assert low <= radius <= high


@pytest.mark.parametrize("model", MODELS)
def test_more_rudder_turns_tighter(model):
    radii = [steady_turn(model, deg)[1] for deg in (5.0, 10.0, 20.0)]
    assert radii[0] > radii[1] > radii[2] > 0.0


@pytest.mark.parametrize("model", ["fossen", "prestero"])
def test_speed_drops_a_little_in_a_turn(model):
    _, _, speed = steady_turn(model, 20.0)
    cruise = vehicle_config(model).cruise_speed
    assert 0.6 * cruise < speed < 0.99 * cruise


def test_nomoto_holds_cruise_speed_in_a_turn():
    _, _, speed = steady_turn("nomoto", 20.0)
    assert speed == pytest.approx(vehicle_config("nomoto").cruise_speed, abs=1e-9)


def test_nomoto_yaw_rate_has_gain_k_and_time_constant_t():
    cfg = vehicle_config("nomoto", rudder_time_constant_s=0.0, rudder_rate_limit_deg_s=1e6)
    vehicle = Vehicle(cfg)
    vehicle.reset(0.0, 0.0, 0.0, cfg.cruise_speed)
    delta = math.radians(10.0)
    steps = round(cfg.nomoto_time_constant_s / cfg.integration_step_s)
    for _ in range(steps):
        vehicle.advance(cfg.integration_step_s, delta, NO_CURRENT)
    steady = cfg.nomoto_gain * delta
    assert vehicle.state.yaw_rate == pytest.approx(steady * (1.0 - math.exp(-1.0)), rel=0.01)
    run(vehicle, 20.0, delta)
    assert vehicle.state.yaw_rate == pytest.approx(steady, rel=1e-6)


# ------------------------------------------------------------------------------------------
# Ocean current in the dynamics
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_cross_current_drifts_the_track_downstream(model):
    current = (0.0, 0.3)  # eastward, the vehicle heads north
    vehicle = make_vehicle(model, heading=0.0)
    hold_heading(vehicle, 200.0, 0.0, current)
    s = vehicle.state
    assert s.east == pytest.approx(0.3 * 200.0, rel=0.05)
    assert s.north == pytest.approx(1.5 * 200.0, rel=0.05)
    assert abs(s.heading) < math.radians(1.0)
    north_speed, east_speed = vehicle.velocity_ned
    assert east_speed == pytest.approx(0.3, abs=0.01)
    assert north_speed == pytest.approx(1.5, rel=0.02)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("along", [0.3, -0.3])
def test_current_along_the_heading_adds_to_the_speed_over_ground(model, along):
    vehicle = make_vehicle(model, heading=math.pi / 2)  # heading east
    # Held by the autopilot: rounding in cos(pi/2) is enough to start Prestero's unstable yaw.
    hold_heading(vehicle, 90.0, math.pi / 2, (0.0, along))
    assert vehicle.state.surge == pytest.approx(1.5 + along, rel=0.05)  # cruise through the water
    assert vehicle.state.heading == pytest.approx(math.pi / 2, abs=1e-6)
    assert vehicle.state.rudder_angle == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("model", MODELS)
def test_a_steady_turn_in_a_current_drifts_downstream(model):
    """Circling at full rudder in a current, each whole circle moves on by current x period."""
    current = (0.2, -0.1)
    vehicle = make_vehicle(model)
    run(vehicle, 300.0, vehicle.rudder_limit_rad, current)  # settle into the steady circle
    start = vehicle.state
    steps = 3 * round(2.0 * math.pi / start.yaw_rate / CONTROL_PERIOD)  # three whole circles
    end = run(vehicle, steps * CONTROL_PERIOD, vehicle.rudder_limit_rad, current)[-1]
    elapsed = steps * CONTROL_PERIOD
    assert end.north - start.north == pytest.approx(current[0] * elapsed, abs=0.3)
    assert end.east - start.east == pytest.approx(current[1] * elapsed, abs=0.3)


# ------------------------------------------------------------------------------------------
# Robustness
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_an_hour_at_full_rudder_stays_finite_and_bounded(model):
    # The coarsest integration step the config allows, the widest rudder, and a current.
    vehicle = make_vehicle(model, integration_step_s=0.02, rudder_limit_deg=45.0)
    current = (0.3, 0.4)
    bound = vehicle.cfg.cruise_speed + 0.5 + 0.1
    for second in range(3600):
        vehicle.advance(1.0, vehicle.rudder_limit_rad, current)
        s = vehicle.state
        values = (s.north, s.east, s.heading, s.surge, s.sway, s.yaw_rate, s.rudder_angle)
        assert all(math.isfinite(x) for x in values), (second, s)
        assert ground_speed(s) < bound and abs(s.yaw_rate) < 1.0, (second, s)
        assert -math.pi < s.heading <= math.pi


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rudder_command_is_neutral_and_counted(bad):
    vehicle = make_vehicle()
    run(vehicle, 5.0, math.radians(10.0))
    vehicle.advance(5.0, bad, NO_CURRENT)
    assert vehicle.non_finite_commands == 1
    s = vehicle.state
    assert all(math.isfinite(x) for x in (s.north, s.east, s.heading, s.surge, s.sway, s.yaw_rate))
    assert s.rudder_angle == pytest.approx(0.0, abs=1e-6)  # the servo went back to neutral


def test_bad_duration_and_current_are_refused():
    vehicle = make_vehicle()
    for duration in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError):
            vehicle.advance(duration, 0.0, NO_CURRENT)
    with pytest.raises(ValueError):
        vehicle.advance(0.1, 0.0, (math.nan, 0.0))
    with pytest.raises(ValueError):
        vehicle.reset(0.0, math.inf, 0.0, 1.5)


def test_advance_takes_a_whole_number_of_internal_steps():
    a, b, c = make_vehicle(), make_vehicle(), make_vehicle()
    a.advance(0.1, 0.2, NO_CURRENT)
    b.advance(0.1 + 0.004, 0.2, NO_CURRENT)  # rounds to the same 10 steps of 0.01 s
    c.advance(0.0, 0.2, NO_CURRENT)  # no step: nothing moves
    assert a.state == b.state
    assert c.state == VehicleState(0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0)


def test_reset_places_the_vehicle_at_rest_in_yaw():
    vehicle = make_vehicle()
    run(vehicle, 20.0, 0.3)
    vehicle.reset(10.0, -5.0, 4.0, 1.2)
    assert vehicle.state == VehicleState(10.0, -5.0, wrap_angle(4.0), 1.2, 0.0, 0.0, 0.0)


def test_velocity_ned_rotates_the_body_velocity():
    vehicle = make_vehicle(heading=math.pi / 2, speed=1.5)
    north, east = vehicle.velocity_ned
    assert north == pytest.approx(0.0, abs=1e-12) and east == pytest.approx(1.5)
    vehicle.state = dataclasses.replace(vehicle.state, heading=0.0, surge=1.0, sway=0.5)
    assert vehicle.velocity_ned == pytest.approx((1.0, 0.5))


# ------------------------------------------------------------------------------------------
# Rudder servo: limit, lag, slew rate
# ------------------------------------------------------------------------------------------


def rudder_trace(vehicle: Vehicle, commands: list[float]) -> list[float]:
    """Rudder angle after each internal step, one command per internal step."""
    h = vehicle.cfg.integration_step_s
    trace = []
    for command in commands:
        vehicle.advance(h, command, NO_CURRENT)
        trace.append(vehicle.state.rudder_angle)
    return trace


def test_rudder_command_is_clamped_to_the_limit():
    vehicle = make_vehicle(rudder_limit_deg=20.0)
    assert vehicle.rudder_limit_rad == pytest.approx(math.radians(20.0))
    trace = rudder_trace(vehicle, [1.5] * 300 + [-1.5] * 300)
    limit = vehicle.rudder_limit_rad
    assert max(abs(x) for x in trace) <= limit + 1e-12
    assert trace[299] == pytest.approx(limit, abs=1e-9)
    assert trace[-1] == pytest.approx(-limit, abs=1e-9)


def test_rudder_slew_rate_is_limited():
    vehicle = make_vehicle(rudder_rate_limit_deg_s=40.0, rudder_time_constant_s=0.1)
    h = vehicle.cfg.integration_step_s
    commands = [0.35, -0.35, 0.1, 0.35] * 50
    trace = rudder_trace(vehicle, [c for c in commands for _ in range(40)])
    steps = np.diff([0.0] + trace)
    assert np.max(np.abs(steps)) <= math.radians(40.0) * h * (1 + 1e-9)
    assert np.max(np.abs(steps)) == pytest.approx(math.radians(40.0) * h)  # and the limit is reached
    # A full 20 deg swing therefore takes at least half a second.
    vehicle = make_vehicle(rudder_rate_limit_deg_s=40.0)
    assert rudder_trace(vehicle, [math.radians(20.0)] * 49)[-1] < math.radians(20.0) - 1e-3


def test_rudder_follows_a_first_order_lag():
    vehicle = make_vehicle(rudder_time_constant_s=0.1, rudder_rate_limit_deg_s=1e6)
    step = math.radians(5.0)
    trace = rudder_trace(vehicle, [step] * 50)
    assert trace[9] == pytest.approx(step * (1.0 - math.exp(-1.0)), rel=1e-9)  # after T = 0.1 s
    assert trace[29] == pytest.approx(step * (1.0 - math.exp(-3.0)), rel=1e-9)
    assert all(b > a for a, b in zip(trace, trace[1:]))  # monotonic, no overshoot
    assert max(trace) < step


def test_rudder_without_lag_is_only_rate_limited():
    vehicle = make_vehicle(rudder_time_constant_s=0.0, rudder_rate_limit_deg_s=100.0)
    trace = rudder_trace(vehicle, [math.radians(5.0)] * 10)
    assert trace[0] == pytest.approx(math.radians(1.0))
    assert trace[4] == pytest.approx(math.radians(5.0))
    assert trace[-1] == pytest.approx(math.radians(5.0))


# ------------------------------------------------------------------------------------------
# wrap_angle
# ------------------------------------------------------------------------------------------


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_angle_lands_in_half_open_interval_and_keeps_the_direction(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-6)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-6)


def test_wrap_angle_edges():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(-0.5) == -0.5
    assert math.isnan(wrap_angle(math.nan)) and math.isnan(wrap_angle(math.inf))


# ------------------------------------------------------------------------------------------
# OceanCurrent
# ------------------------------------------------------------------------------------------


def test_constant_current_never_draws_from_the_rng():
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    current = OceanCurrent(CurrentConfig(speed=0.4, direction_deg=90.0), rng)
    for _ in range(100):
        current.advance(0.1)
    assert rng.bit_generator.state == before
    assert current.speed == 0.4
    assert current.direction == pytest.approx(math.pi / 2)
    north, east = current.velocity_ned
    assert north == pytest.approx(0.0, abs=1e-12) and east == pytest.approx(0.4)


def test_current_direction_is_where_the_water_goes():
    current = OceanCurrent(CurrentConfig(speed=0.5, direction_deg=225.0), np.random.default_rng(0))
    north, east = current.velocity_ned
    assert north == pytest.approx(-0.5 / math.sqrt(2)) and east == pytest.approx(-0.5 / math.sqrt(2))


def test_gauss_markov_current_has_the_stationary_statistics():
    mu, q, mean = 0.05, 0.02, 0.3
    cfg = CurrentConfig(speed=mean, gauss_markov_mu=mu, speed_noise=q, min_speed=0.0, max_speed=2.0)
    current = OceanCurrent(cfg, np.random.default_rng(7))
    speeds = []
    for _ in range(100_000):
        current.advance(1.0)
        speeds.append(current.speed)
    speeds = np.array(speeds)
    stationary_std = q / math.sqrt(2.0 * mu)  # 0.063 m/s
    assert speeds.mean() == pytest.approx(mean, abs=0.01)
    assert speeds.std() == pytest.approx(stationary_std, rel=0.1)
    # Correlation time 1/mu = 20 s: lag-20 autocorrelation ~ e^-1.
    x = speeds - speeds.mean()
    assert np.dot(x[:-20], x[20:]) / np.dot(x, x) == pytest.approx(math.exp(-1.0), abs=0.06)
    assert current.direction == pytest.approx(math.radians(cfg.direction_deg))


def test_gauss_markov_current_is_clipped_and_reproducible():
    cfg = CurrentConfig(speed=0.2, gauss_markov_mu=0.0, speed_noise=0.5, min_speed=0.1, max_speed=0.4)
    a = OceanCurrent(cfg, np.random.default_rng(11))
    b = OceanCurrent(cfg, np.random.default_rng(11))
    trace_a, trace_b = [], []
    for _ in range(2000):
        a.advance(0.1)
        b.advance(0.1)
        trace_a.append(a.speed)
        trace_b.append(b.speed)
    assert trace_a == trace_b
    assert min(trace_a) == 0.1 and max(trace_a) == 0.4  # hits both clips and never passes them
