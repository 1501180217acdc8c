"""Sensors: the emitted noise, bias, fix schedule, outliers and dropouts match the config."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from auv_sil.config import load_config
from auv_sil.sections.sensors import SensorsConfig
from vehicle_sim.dynamics import VehicleState, wrap_angle
from vehicle_sim.sensors import Measurement, PositionFix, Sensors

PERIOD = 0.1
STATE = VehicleState(north=120.0, east=-40.0, heading=0.3, surge=1.5, sway=0.1, yaw_rate=0.05, rudder_angle=0.0)
VELOCITY = (1.4, 0.55)
QUIET = SensorsConfig(
    heading_noise_deg=0.0, yaw_rate_noise_deg_s=0.0, yaw_rate_bias_deg_h=0.0, position_noise_m=0.0,
    position_outlier_probability=0.0, position_dropout_probability=0.0, velocity_noise_m_s=0.0,
    depth_noise_m=0.0,
)


def measure_many(cfg: SensorsConfig, n: int, seed: int = 1, state: VehicleState = STATE) -> list[Measurement]:
    sensors = Sensors(cfg, np.random.default_rng(seed), depth_m=2.0)
    return [sensors.measure(i * PERIOD, state, VELOCITY) for i in range(n)]


def fixes(measurements: list[Measurement]) -> list[PositionFix]:
    return [m.position_fix for m in measurements if m.position_fix is not None]


def test_without_noise_the_readings_are_the_truth():
    m = measure_many(QUIET, 1)[0]
    assert (m.time_s, m.heading, m.yaw_rate, m.velocity_ned, m.depth) == (0.0, 0.3, 0.05, VELOCITY, 2.0)
    assert m.position_fix == PositionFix(0.0, 120.0, -40.0, False)


def test_heading_velocity_and_depth_noise_have_the_configured_sigma():
    cfg = SensorsConfig(heading_noise_deg=1.5, velocity_noise_m_s=0.03, depth_noise_m=0.2)
    ms = measure_many(cfg, 20_000)
    heading_error = np.array([wrap_angle(m.heading - STATE.heading) for m in ms])
    assert heading_error.mean() == pytest.approx(0.0, abs=4 * math.radians(1.5) / math.sqrt(len(ms)))
    assert heading_error.std() == pytest.approx(math.radians(1.5), rel=0.03)
    for axis in (0, 1):
        error = np.array([m.velocity_ned[axis] - VELOCITY[axis] for m in ms])
        assert error.std() == pytest.approx(0.03, rel=0.03)
        assert abs(error.mean()) < 4 * 0.03 / math.sqrt(len(ms))
    depth = np.array([m.depth for m in ms])
    assert depth.std() == pytest.approx(0.2, rel=0.03)
    assert depth.mean() == pytest.approx(2.0, abs=4 * 0.2 / math.sqrt(len(ms)))


def test_yaw_rate_has_the_configured_bias_and_noise():
    sigma_deg_s, bias_deg_h = 0.05, 360.0  # a bias as large as 2 sigma, so the test can see it
    cfg = SensorsConfig(yaw_rate_noise_deg_s=sigma_deg_s, yaw_rate_bias_deg_h=bias_deg_h)
    ms = measure_many(cfg, 20_000)
    error = np.array([m.yaw_rate - STATE.yaw_rate for m in ms])
    sigma, bias = math.radians(sigma_deg_s), math.radians(bias_deg_h) / 3600.0
    assert error.mean() == pytest.approx(bias, abs=4 * sigma / math.sqrt(len(ms)))
    assert error.std() == pytest.approx(sigma, rel=0.03)


def test_default_gyro_bias_is_one_degree_per_hour():
    sensors = Sensors(SensorsConfig(), np.random.default_rng(0), depth_m=2.0)
    assert sensors.yaw_rate_bias == pytest.approx(math.radians(1.0) / 3600.0)
    quiet = Sensors(dataclasses.replace(QUIET, yaw_rate_bias_deg_h=1.0), np.random.default_rng(0), depth_m=2.0)
    assert quiet.measure(0.0, STATE, VELOCITY).yaw_rate == pytest.approx(STATE.yaw_rate + math.radians(1.0) / 3600)


def test_heading_is_wrapped():
    near_pi = dataclasses.replace(STATE, heading=math.pi - 1e-4)
    ms = measure_many(SensorsConfig(heading_noise_deg=2.0), 2000, state=near_pi)
    headings = np.array([m.heading for m in ms])
    assert np.all((headings > -math.pi) & (headings <= math.pi))
    assert np.any(headings < 0) and np.any(headings > 0)  # noise crosses the +-pi seam


def test_fixes_come_at_the_configured_rate_from_the_first_call():
    cfg = dataclasses.replace(QUIET, position_rate_hz=1.0)
    sensors = Sensors(cfg, np.random.default_rng(0), depth_m=2.0)
    start = 5.0
    ms = [sensors.measure(start + i * PERIOD, STATE, VELOCITY) for i in range(1000)]  # 100 s
    times = [f.time_s for f in fixes(ms)]
    assert len(times) == 100
    assert times[0] == start
    assert np.allclose(np.diff(times), 1.0)
    # A repeated call at the same time (e.g. after an episode reset) gives no second fix.
    assert sensors.measure(ms[-1].time_s, STATE, VELOCITY).position_fix is None


@pytest.mark.parametrize("rate_hz, seconds, expected", [(0.5, 100.0, 50), (0.3, 100.0, 30), (2.0, 50.0, 100)])
def test_fix_count_matches_the_rate(rate_hz, seconds, expected):
    cfg = dataclasses.replace(QUIET, position_rate_hz=rate_hz)
    assert len(fixes(measure_many(cfg, round(seconds / PERIOD)))) == expected


def test_fix_rate_above_the_call_rate_gives_one_fix_per_call():
    cfg = dataclasses.replace(QUIET, position_rate_hz=50.0)
    assert len(fixes(measure_many(cfg, 100))) == 100


def test_position_noise_outliers_and_dropouts_match_the_config():
    cfg = SensorsConfig(
        position_rate_hz=10.0,  # a fix is due at every call
        position_noise_m=1.5,
        position_outlier_probability=0.05,
        position_outlier_m=20.0,
        position_dropout_probability=0.1,
    )
    n = 40_000
    got = fixes(measure_many(cfg, n))
    dropout_fraction = 1.0 - len(got) / n
    assert dropout_fraction == pytest.approx(0.1, abs=4 * math.sqrt(0.1 * 0.9 / n))
    outliers = [f for f in got if f.is_outlier]
    inliers = [f for f in got if not f.is_outlier]
    assert len(outliers) / len(got) == pytest.approx(0.05, abs=4 * math.sqrt(0.05 * 0.95 / len(got)))
    for pick, sigma in ((inliers, 1.5), (outliers, 20.0)):
        north = np.array([f.north - STATE.north for f in pick])
        east = np.array([f.east - STATE.east for f in pick])
        assert north.std() == pytest.approx(sigma, rel=0.06)
        assert east.std() == pytest.approx(sigma, rel=0.06)
        assert abs(north.mean()) < 4 * sigma / math.sqrt(len(pick))


def test_dropout_fraction_at_the_default_rate():
    cfg = SensorsConfig(position_dropout_probability=0.2)  # 1 Hz fixes, 10 Hz calls
    n_due = 4000
    got = fixes(measure_many(cfg, n_due * 10))
    assert 1.0 - len(got) / n_due == pytest.approx(0.2, abs=4 * math.sqrt(0.2 * 0.8 / n_due))


def test_same_seed_same_calls_give_identical_readings():
    cfg = SensorsConfig()
    assert measure_many(cfg, 500, seed=42) == measure_many(cfg, 500, seed=42)
    assert measure_many(cfg, 50, seed=42) != measure_many(cfg, 50, seed=43)


def test_every_call_draws_the_same_amount_whatever_is_due():
    """Branches (fix due or not, dropped, outlier) never change the rng's position."""
    generators = []
    for rate_hz, dropout, outlier in ((1.0, 0.05, 0.05), (10.0, 0.0, 0.0), (0.1, 0.9, 0.9)):
        rng = np.random.default_rng(9)
        cfg = SensorsConfig(position_rate_hz=rate_hz, position_dropout_probability=dropout,
                            position_outlier_probability=outlier)
        sensors = Sensors(cfg, rng, depth_m=2.0)
        for i in range(300):
            sensors.measure(i * PERIOD, STATE, VELOCITY)
        generators.append(rng.bit_generator.state)
    assert generators[0] == generators[1] == generators[2]
