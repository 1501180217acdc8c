"""The navigation EKF against a synthetic torpedo truth generated here.

Truth: 1.5 m/s through the water (slower in turns), straight legs and constant-rate turns with a
first-order yaw lag, crossing heading +-pi, optionally a current. Measurements at realistic rates:
heading and yaw rate 10 Hz, over-ground velocity 5 Hz, position 1 Hz with 1 m noise and 5 % outliers
of 20 m.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from filterpy.kalman import ExtendedKalmanFilter

from auv_sil.config import ConfigError, load_config
from autopilot_bridge.estimator import (
    NavigationEKF,
    _MotionModel,
    _velocity_hx,
    _velocity_jacobian,
    wrap_angle,
)
from auv_sil.sections.estimator import EstimatorConfig

DT = 0.1
HEADING_SIGMA = math.radians(0.5)
YAW_RATE_SIGMA = math.radians(0.05)
YAW_RATE_BIAS = math.radians(1.0) / 3600.0
VELOCITY_SIGMA = 0.02
POSITION_SIGMA = 1.0
OUTLIER_PROBABILITY = 0.05
OUTLIER_M = 20.0
# (duration s, commanded yaw rate rad/s): straight legs and turns both ways.
SCHEDULE = ((30.0, 0.0), (25.0, 0.10), (20.0, 0.0), (18.0, -0.15), (25.0, 0.0), (40.0, 0.06))


@dataclasses.dataclass
class Truth:
    t: np.ndarray
    north: np.ndarray
    east: np.ndarray
    heading: np.ndarray
    yaw_rate: np.ndarray
    velocity_north: np.ndarray
    velocity_east: np.ndarray


def simulate_truth(duration_s: float, current=(0.0, 0.0), heading0=2.9, speed=1.5) -> Truth:
    """Kinematic torpedo: yaw rate follows the schedule with a 0.8 s lag; 10 substeps per DT."""
    steps = int(round(duration_s / DT))
    out = np.zeros((steps + 1, 7))
    n = e = r = 0.0
    psi = heading0
    cn, ce = current
    h = DT / 10
    cycle = sum(d for d, _ in SCHEDULE)
    bounds = np.cumsum([d for d, _ in SCHEDULE])

    def velocity(psi, r):
        u = speed * (1.0 - abs(r))  # a torpedo slows down in turns
        return u * math.cos(psi) + cn, u * math.sin(psi) + ce

    for k in range(steps + 1):
        t = k * DT
        vn, ve = velocity(psi, r)
        out[k] = (t, n, e, wrap_angle(psi), r, vn, ve)
        r_cmd = SCHEDULE[int(np.searchsorted(bounds, t % cycle, side="right")) % len(SCHEDULE)][1]
        for _ in range(10):  # midpoint rule
            r_mid = r + 0.5 * h * (r_cmd - r) / 0.8
            psi_mid = psi + 0.5 * h * r
            vn, ve = velocity(psi_mid, r_mid)
            n += h * vn
            e += h * ve
            psi += h * r_mid
            r += h * (r_cmd - r_mid) / 0.8
    return Truth(*out.T)


def measurements(truth: Truth, seed: int, outliers: bool = True):
    """In-order list of (time, kind, values, is_outlier); kinds in the filter's fusion order."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(1, len(truth.t)):
        t = float(truth.t[k])
        out.append((t, "heading", (wrap_angle(truth.heading[k] + rng.normal(0, HEADING_SIGMA)),),
                    False))
        out.append((t, "yaw_rate", (truth.yaw_rate[k] + YAW_RATE_BIAS
                                    + rng.normal(0, YAW_RATE_SIGMA),), False))
        if k % 2 == 0:
            out.append((t, "velocity", (truth.velocity_north[k] + rng.normal(0, VELOCITY_SIGMA),
                                        truth.velocity_east[k] + rng.normal(0, VELOCITY_SIGMA)),
                        False))
        if k % 10 == 3:
            fn = truth.north[k] + rng.normal(0, POSITION_SIGMA)
            fe = truth.east[k] + rng.normal(0, POSITION_SIGMA)
            is_outlier = bool(rng.random() < OUTLIER_PROBABILITY)
            angle = rng.uniform(-math.pi, math.pi)  # always drawn: same noise either way
            if is_outlier and outliers:
                fn += OUTLIER_M * math.cos(angle)
                fe += OUTLIER_M * math.sin(angle)
            out.append((t, "position", (fn, fe), is_outlier and outliers))
    return out


def deliver(ekf: NavigationEKF, time_s: float, kind: str, values) -> bool:
    return getattr(ekf, f"update_{kind}")(time_s, *values)


def new_filter(truth: Truth, cfg: EstimatorConfig | None = None) -> NavigationEKF:
    ekf = NavigationEKF(cfg or EstimatorConfig())
    ekf.initialize(0.0, truth.north[0] + 0.5, truth.east[0] - 0.5, truth.heading[0] + 0.02)
    return ekf


def run_in_order(ekf: NavigationEKF, truth: Truth, meas, check_every: int = 0, check=None):
    """Deliver measurements in time order; return the estimate at every truth step."""
    estimates = [ekf.estimate(0.0)]
    i = 0
    for k in range(1, len(truth.t)):
        t = truth.t[k]
        while i < len(meas) and meas[i][0] <= t:
            deliver(ekf, meas[i][0], meas[i][1], meas[i][2])
            i += 1
        estimates.append(ekf.estimate(t))
        if check_every and k % check_every == 0:
            check(k, estimates[-1])
    return estimates


def position_errors(estimates, truth: Truth) -> np.ndarray:
    return np.array([math.hypot(est.north - truth.north[k], est.east - truth.east[k])
                     for k, est in enumerate(estimates)])


def heading_errors(estimates, truth: Truth) -> np.ndarray:
    return np.array([abs(wrap_angle(est.heading - truth.heading[k]))
                     for k, est in enumerate(estimates)])


@pytest.fixture(scope="module")
def current_run():
    """10 minutes with a 0.3 m/s current, outliers on."""
    truth = simulate_truth(600.0, current=(0.15, 0.26))
    meas = measurements(truth, seed=1)
    ekf = new_filter(truth)
    estimates = run_in_order(ekf, truth, meas)
    return truth, meas, ekf, estimates


def test_truth_crosses_heading_pi():
    truth = simulate_truth(600.0)
    jumps = np.abs(np.diff(truth.heading))
    assert np.any(jumps > math.pi), "the scenario must cross +-pi"


def test_position_rms_well_below_raw_fixes(current_run):
    truth, meas, ekf, estimates = current_run
    skip = 300  # 30 s to converge
    raw, fused = [], []
    for t, kind, values, is_outlier in meas:
        if kind != "position" or t < skip * DT:
            continue
        k = int(round(t / DT))
        fused.append(math.hypot(estimates[k].north - truth.north[k],
                                estimates[k].east - truth.east[k]))
        if not is_outlier:  # the fair comparison: raw fixes without their outliers
            raw.append(math.hypot(values[0] - truth.north[k], values[1] - truth.east[k]))
    raw_rms = float(np.sqrt(np.mean(np.square(raw))))
    ekf_rms = float(np.sqrt(np.mean(np.square(fused))))
    print(f"\nposition RMS: raw inlier fixes {raw_rms:.3f} m, EKF {ekf_rms:.3f} m")
    assert ekf_rms <= 0.6 * raw_rms
    errors = position_errors(estimates[skip:], dataclasses.replace(
        truth, north=truth.north[skip:], east=truth.east[skip:]))
    assert errors.max() < 1.5


def test_heading_course_and_current(current_run):
    truth, _, ekf, estimates = current_run
    skip = 300
    heading_rms = math.sqrt(np.mean(np.square(heading_errors(estimates[skip:], dataclasses.replace(
        truth, heading=truth.heading[skip:])))))
    course_true = np.arctan2(truth.velocity_east, truth.velocity_north)
    course_err = np.array([abs(wrap_angle(est.course_over_ground - course_true[k]))
                           for k, est in enumerate(estimates)])[skip:]
    print(f"\nheading RMS {math.degrees(heading_rms):.3f} deg, "
          f"course RMS {math.degrees(math.sqrt(np.mean(course_err**2))):.3f} deg")
    assert math.degrees(heading_rms) < 0.5
    assert math.degrees(course_err.max()) < 5.0
    final = estimates[-1]
    assert abs(final.current_north - 0.15) < 0.05 and abs(final.current_east - 0.26) < 0.05
    speed_true = math.hypot(truth.velocity_north[-1], truth.velocity_east[-1])
    assert abs(final.speed_over_ground - speed_true) < 0.05
    assert abs(final.yaw_rate - truth.yaw_rate[-1]) < math.radians(0.5)


def test_outliers_rejected_and_do_not_pull(current_run):
    truth, meas, ekf, estimates = current_run
    n_outliers = sum(1 for m in meas if m[3])
    n_fixes = sum(1 for m in meas if m[1] == "position")
    gated = ekf.counters["position_gated"]
    assert n_outliers >= 15
    assert gated >= n_outliers  # every 20 m outlier is gated ...
    assert gated <= n_outliers + 0.02 * n_fixes  # ... and few good fixes are
    assert ekf.counters["position_accepted"] + gated == n_fixes
    assert ekf.counters["position_reacquired"] == 0
    # The same noise without the outliers gives (nearly) the same track.
    clean = run_in_order(new_filter(truth), truth, measurements(truth, seed=1, outliers=False))
    difference = [math.hypot(a.north - b.north, a.east - b.east)
                  for a, b in zip(estimates, clean)]
    assert max(difference) < 0.3


def test_garbage_fix_rejected():
    truth = simulate_truth(60.0)
    ekf = new_filter(truth)
    run_in_order(ekf, truth, measurements(truth, seed=2, outliers=False))
    t = 60.05  # not a time the stream used (that would be a duplicate)
    before = ekf.estimate(t)
    assert not ekf.update_position(t, 1e6, -3e5)
    assert ekf.estimate(t) == before
    assert not ekf.update_heading(t, truth.heading[-1] + 1.0)
    assert not ekf.update_velocity(t, 30.0, 0.0)
    assert not ekf.update_yaw_rate(t, 2.0)
    assert ekf.estimate(t) == before
    for kind in ("position", "heading", "velocity", "yaw_rate"):
        assert ekf.counters[f"{kind}_gated"] >= 1


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(bad):
    truth = simulate_truth(30.0)
    ekf = new_filter(truth)
    run_in_order(ekf, truth, measurements(truth, seed=3, outliers=False))
    before = ekf.estimate(30.0)
    P = ekf.covariance
    calls = [
        ("position", (30.0, bad, 1.0)), ("position", (30.0, 1.0, bad)), ("position", (bad, 1.0, 1.0)),
        ("heading", (30.0, bad)), ("heading", (bad, 0.0)),
        ("yaw_rate", (30.0, bad)), ("yaw_rate", (bad, 0.0)),
        ("velocity", (30.0, bad, 0.0)), ("velocity", (30.0, 0.0, bad)), ("velocity", (bad, 0.0, 0.0)),
    ]
    for kind, args in calls:
        assert getattr(ekf, f"update_{kind}")(*args) is False
    assert ekf.estimate(30.0) == before
    assert np.array_equal(ekf.covariance, P)
    assert ekf.counters["position_non_finite"] == 3
    assert ekf.counters["velocity_non_finite"] == 3
    assert ekf.counters["heading_non_finite"] == 2
    assert ekf.counters["yaw_rate_non_finite"] == 2
    assert ekf.update_heading(30.05, truth.heading[-1])  # still working
    assert np.all(np.isfinite(ekf.covariance))


def test_out_of_order_within_lag_matches_in_order():
    truth = simulate_truth(120.0, current=(0.2, -0.2))
    meas = measurements(truth, seed=4)
    cfg = EstimatorConfig(max_lag_s=2.0)
    in_order = new_filter(truth, cfg)
    for t, kind, values, _ in meas:
        deliver(in_order, t, kind, values)
    rng = np.random.default_rng(5)
    arrival = [t + rng.uniform(0.0, 1.8) for t, *_ in meas]
    shuffled = new_filter(truth, cfg)
    for i in np.argsort(arrival, kind="stable"):
        t, kind, values, _ = meas[i]
        deliver(shuffled, t, kind, values)
    # The replay runs the same operations as in-order delivery: the same numbers, exactly.
    assert in_order.estimate(120.0) == shuffled.estimate(120.0)
    assert np.array_equal(in_order.covariance, shuffled.covariance)
    assert in_order.counters == shuffled.counters
    assert shuffled.counters["position_stale"] == 0


def test_same_timestamp_any_arrival_order():
    truth = simulate_truth(20.0)
    meas = measurements(truth, seed=6, outliers=False)
    forward, backward = new_filter(truth), new_filter(truth)
    by_time: dict[float, list] = {}
    for m in meas:
        by_time.setdefault(m[0], []).append(m)
    for t in sorted(by_time):
        for m in by_time[t]:
            deliver(forward, *m[:3])
        for m in reversed(by_time[t]):
            deliver(backward, *m[:3])
    assert forward.estimate(20.0) == backward.estimate(20.0)


def test_stale_rejected():
    truth = simulate_truth(30.0)
    ekf = new_filter(truth, EstimatorConfig(max_lag_s=1.0))
    run_in_order(ekf, truth, measurements(truth, seed=7, outliers=False))
    before = ekf.estimate(30.0)
    assert not ekf.update_position(28.5, truth.north[285], truth.east[285])
    assert not ekf.update_heading(-1.0, 0.0)  # before initialize()
    assert ekf.counters["position_stale"] == 1 and ekf.counters["heading_stale"] == 1
    assert ekf.estimate(30.0) == before
    # Within the lag it is fused (and moves the estimate a little).
    assert ekf.update_position(29.45, truth.north[294] + 0.8, truth.east[294])
    assert ekf.estimate(30.0) != before


def test_duplicates_ignored():
    truth = simulate_truth(30.0)
    meas = measurements(truth, seed=8, outliers=False)
    once, twice = new_filter(truth), new_filter(truth)
    for m in meas:
        deliver(once, *m[:3])
        deliver(twice, *m[:3])
        assert deliver(twice, *m[:3]) is False  # a copy straight after
    for m in meas[-40:]:  # late copies, within the lag
        assert deliver(twice, *m[:3]) is False
    t, kind, values, _ = meas[-30]  # same kind and time, another value: the first one wins
    assert deliver(twice, t, kind, tuple(v + 0.3 for v in values)) is False
    duplicates = sum(v for k, v in twice.counters.items() if k.endswith("_duplicate"))
    assert duplicates == len(meas) + 41
    assert twice.estimate(30.0) == once.estimate(30.0)


def test_uninitialized_rejected():
    ekf = NavigationEKF(EstimatorConfig())
    assert not ekf.initialized
    assert not ekf.update_position(0.0, 1.0, 2.0)
    assert ekf.counters["position_uninitialized"] == 1
    with pytest.raises(RuntimeError):
        ekf.estimate(0.0)
    with pytest.raises(ValueError, match="heading"):
        ekf.initialize(0.0, 0.0, 0.0, math.nan)
    ekf.initialize(0.0, 0.0, 0.0, 0.0)
    assert ekf.initialized


def test_estimate_does_not_change_filter():
    truth = simulate_truth(30.0)
    meas = measurements(truth, seed=9, outliers=False)
    a, b = new_filter(truth), new_filter(truth)
    for m in meas:
        deliver(a, *m[:3])
        deliver(b, *m[:3])
        b.estimate(m[0] + 3.7)
        b.estimate(m[0] - 0.5)
    assert a.estimate(31.0) == b.estimate(31.0)
    ahead = a.estimate(35.0)  # 5 s of dead reckoning: still close
    k = len(truth.t) - 1
    assert math.hypot(ahead.north - truth.north[k], ahead.east - truth.east[k]) < 10.0
    assert ahead.position_covariance[0][0] > a.estimate(30.0).position_covariance[0][0]


def test_reacquires_after_a_jump():
    truth = simulate_truth(60.0)
    meas = measurements(truth, seed=10, outliers=False)
    ekf = new_filter(truth, EstimatorConfig(reacquire_after=5))
    run_in_order(ekf, truth, meas)
    est = ekf.estimate(60.0)
    # The vehicle is moved 50 m (e.g. a reset the filter was not told of); fixes say so.
    for i in range(8):
        t = 60.5 + i
        ekf.update_position(t, est.north + 50.0, est.east)
    assert ekf.counters["position_gated"] == 4
    assert ekf.counters["position_reacquired"] == 1
    assert abs(ekf.estimate(67.5).north - (est.north + 50.0)) < 15.0


def test_one_hour_stays_bounded():
    truth = simulate_truth(3600.0, current=(-0.2, 0.1))
    meas = measurements(truth, seed=11)
    ekf = new_filter(truth)
    worst = {"position": 0.0, "heading": 0.0, "position_std": 0.0, "heading_std": 0.0,
             "asymmetry": 0.0}

    def check(k, est):
        P = ekf.covariance
        asymmetry = np.abs(P - P.T).max() / np.abs(P).max()
        worst["asymmetry"] = max(worst["asymmetry"], asymmetry)
        assert asymmetry < 1e-12
        assert np.linalg.eigvalsh(P).min() > 0.0
        if k > 300:
            worst["position"] = max(worst["position"], math.hypot(
                est.north - truth.north[k], est.east - truth.east[k]))
            worst["heading"] = max(worst["heading"], abs(wrap_angle(est.heading - truth.heading[k])))
            worst["position_std"] = max(worst["position_std"], math.sqrt(
                est.position_covariance[0][0] + est.position_covariance[1][1]))
            worst["heading_std"] = max(worst["heading_std"], est.heading_std)

    estimates = run_in_order(ekf, truth, meas, check_every=50, check=check)
    errors = position_errors(estimates[300:], dataclasses.replace(
        truth, north=truth.north[300:], east=truth.east[300:]))
    print(f"\n1 h: position RMS {np.sqrt(np.mean(errors**2)):.3f} m, worst {worst}")
    assert worst["position"] < 2.0 and errors.max() < 2.0
    assert math.degrees(worst["heading"]) < 2.0
    assert worst["position_std"] < 1.0
    assert math.degrees(worst["heading_std"]) < 1.0
    final = ekf.estimate(3600.0)
    assert abs(final.current_north + 0.2) < 0.05 and abs(final.current_east - 0.1) < 0.05
    assert ekf.counters["position_reacquired"] == 0
    assert ekf.counters["heading_gated"] < 0.01 * ekf.counters["heading_accepted"]
    assert ekf.counters["velocity_gated"] < 0.01 * ekf.counters["velocity_accepted"]


def test_heading_across_pi_is_a_small_residual():
    ekf = NavigationEKF(EstimatorConfig())
    ekf.initialize(0.0, 0.0, 0.0, math.radians(179.9), speed=1.5)
    assert ekf.update_heading(0.1, math.radians(-179.9))  # 0.2 deg away, not 359.8
    heading = ekf.estimate(0.1).heading
    assert abs(wrap_angle(heading - math.pi)) < math.radians(0.2)
    assert -math.pi < heading <= math.pi


# ---------------------------------------------------------------- property tests


@given(st.floats(-1e6, 1e6))
def test_wrap_angle_range_and_congruence(angle):
    wrapped = wrap_angle(angle)
    assert -math.pi < wrapped <= math.pi
    turns = (angle - wrapped) / (2 * math.pi)
    assert abs(turns - round(turns)) < 1e-9
    assert wrap_angle(wrapped) == wrapped


def _filter_at(heading: float) -> NavigationEKF:
    ekf = NavigationEKF(EstimatorConfig())
    ekf.initialize(0.0, 10.0, -5.0, heading, speed=1.5)
    ekf.update_yaw_rate(0.1, 0.05)
    return ekf


@settings(max_examples=60, deadline=None)
@given(st.floats(-math.pi, math.pi), st.integers(-100, 100))
def test_heading_equal_to_estimate_plus_2pi_k_changes_nothing(heading, k):
    ekf = _filter_at(heading)
    before = ekf.estimate(0.2)
    assert ekf.update_heading(0.2, before.heading + 2 * math.pi * k)
    after = ekf.estimate(0.2)
    assert abs(wrap_angle(after.heading - before.heading)) < 1e-9
    for field in ("north", "east", "yaw_rate", "surge_speed"):
        assert getattr(after, field) == pytest.approx(getattr(before, field), abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-0.1, 0.1), st.integers(-100, 100))
def test_heading_measurement_is_invariant_to_2pi(heading, offset, k):
    a, b = _filter_at(heading), _filter_at(heading)
    measured = heading + offset
    assert a.update_heading(0.2, measured) == b.update_heading(0.2, measured + 2 * math.pi * k)
    ea, eb = a.estimate(0.3), b.estimate(0.3)
    assert abs(wrap_angle(ea.heading - eb.heading)) < 1e-9
    assert -math.pi < eb.heading <= math.pi
    assert ea.north == pytest.approx(eb.north, abs=1e-9)
    assert ea.heading_std == pytest.approx(eb.heading_std, rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.floats(math.pi - 0.05, math.pi), st.floats(0.0, 0.05))
def test_heading_near_pi_takes_the_short_way(heading, step):
    ekf = _filter_at(heading)
    measured = wrap_angle(heading + step)  # possibly just past +pi, i.e. near -pi
    assert ekf.update_heading(0.2, measured)
    est = ekf.estimate(0.2)
    assert abs(wrap_angle(est.heading - heading)) <= step + math.radians(0.5) + 1e-9


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(0.0, 2.5), st.floats(-0.5, 0.5),
       st.floats(-0.5, 0.5), st.floats(0.0, 2.0), st.sampled_from([0.0, 300.0]))
def test_motion_jacobian_matches_finite_differences(psi, u, r, c, dt, tau):
    model = _MotionModel(EstimatorConfig(current_time_constant_s=tau))
    x = np.array([3.0, -2.0, psi, u, r, c, -c])
    F, Q = np.eye(7), np.zeros((7, 7))
    model.step(x, dt, F, Q)
    eps = 1e-6
    numeric = np.zeros((7, 7))
    for j in range(7):
        dx = np.zeros(7)
        dx[j] = eps
        hi = model.step(x + dx, dt, np.eye(7), np.zeros((7, 7)))
        lo = model.step(x - dx, dt, np.eye(7), np.zeros((7, 7)))
        diff = hi - lo
        diff[2] = wrap_angle(diff[2])
        numeric[:, j] = diff / (2 * eps)
    assert np.allclose(F, numeric, atol=1e-6)
    assert np.array_equal(Q, Q.T) and np.all(np.linalg.eigvalsh(Q) >= -1e-15)


def test_motion_model_is_an_exact_arc():
    model = _MotionModel(EstimatorConfig())
    r, u, dt = 0.2, 1.5, 2.0
    x = model.step(np.array([0.0, 0.0, 0.0, u, r, 0.0, 0.0]), dt, np.eye(7), np.zeros((7, 7)))
    radius = u / r  # turning to starboard from heading north: circle centred at (0, radius)
    assert math.hypot(x[0], x[1] - radius) == pytest.approx(radius, rel=1e-12)
    assert x[2] == pytest.approx(r * dt)


def test_velocity_jacobian_matches_finite_differences():
    x = np.array([0.0, 0.0, 2.5, 1.4, 0.1, 0.2, -0.1])
    H = np.zeros((2, 7))
    H[0, 5] = H[1, 6] = 1.0  # the current columns are constant (set once by the filter)
    H = _velocity_jacobian(x, H)
    for j in range(7):
        dx = np.zeros(7)
        dx[j] = 1e-6
        numeric = (_velocity_hx(x + dx) - _velocity_hx(x - dx)) / 2e-6
        assert np.allclose(H[:, j], numeric, atol=1e-6)


# ---------------------------------------------------------------- config


def test_config_defaults_match_sensor_defaults():
    cfg = load_config()
    assert cfg.estimator.heading_noise_deg == cfg.sensors.heading_noise_deg
    assert cfg.estimator.yaw_rate_noise_deg_s == cfg.sensors.yaw_rate_noise_deg_s
    assert cfg.estimator.position_noise_m == cfg.sensors.position_noise_m
    assert cfg.estimator.velocity_noise_m_s == cfg.sensors.velocity_noise_m_s


@pytest.mark.parametrize("override, key", [
    ("estimator.gate_probability=0", "estimator.gate_probability"),
    ("estimator.position_noise_m=0", "estimator.position_noise_m"),
    ("estimator.max_lag_s=-1", "estimator.max_lag_s"),
    ("estimator.reacquire_after=1.5", "estimator.reacquire_after"),
    ("estimator.heading_noise_deg=.nan", "estimator.heading_noise_deg"),
    ("estimator.no_such_key=1", "estimator.no_such_key"),
])
def test_config_rejects_bad_values(override, key):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert err.value.key == key


def test_gating_can_be_switched_off():
    ekf = NavigationEKF(load_config(overrides=["estimator.gate_probability=1"]).estimator)
    ekf.initialize(0.0, 0.0, 0.0, 0.0)
    assert ekf.update_position(0.1, 500.0, 0.0)


class FilterpyTorpedo(ExtendedKalmanFilter):
    """filterpy's EKF with the filter's nonlinear motion model in predict_x (F = its Jacobian)."""

    def __init__(self, state):
        super().__init__(dim_x=len(state.x), dim_z=1)
        self.model, self.dt, self.x, self.P, self.Q = state.model, state.dt, state.x, state.P, state.Q

    def predict_x(self, u=0):
        self.x = self.model.step(self.x, self.dt, self.F, self.Q)


class FilterpyAlgebra(NavigationEKF):
    """The same filter with filterpy's own predict() and update() (general matrix code, LAPACK
    inverse, Joseph form): the algebra the closed-form updates replaced, as the oracle."""

    def _predict_step(self, dt):
        self._kf.dt = dt
        self._kf.predict()

    def _measure(self, kind_index, z):
        kf, kind = self._kf, self._kinds[kind_index]
        kf.update(np.array(z), kind.jacobian, kind.hx, R=kind.R, residual=kind.residual)
        y = kf.y
        return float(y.dot(kf.SI).dot(y)), float(y @ y)


def hostile_sequence(duration_s: float, seed: int):
    """measurements() plus what the gate and the history must handle: heading and velocity
    outliers, a 60 m jump of the fixes (gated, then reacquired), late (out-of-order) and
    duplicate deliveries, stale ones and non-finite values. In delivery order."""
    truth = simulate_truth(duration_s, current=(0.15, -0.2))
    rng = np.random.default_rng(seed)
    meas = []
    for t, kind, values, _ in measurements(truth, seed=seed):
        if kind == "heading" and rng.random() < 0.02:
            values = (wrap_angle(values[0] + 0.5),)
        elif kind == "velocity" and rng.random() < 0.03:
            values = (values[0] + 1.0, values[1] - 0.5)
        elif kind == "position" and 0.4 * duration_s < t < 0.4 * duration_s + 14.0:
            values = (values[0] + 60.0, values[1])
        meas.append((t, kind, values))
    arrival = [t + (rng.uniform(0.0, 1.5) if rng.random() < 0.1 else 0.0) for t, *_ in meas]
    out = []
    for i in np.argsort(arrival, kind="stable"):
        out.append(meas[i])
        if rng.random() < 0.01:
            out.append(meas[i])  # a duplicate
        if rng.random() < 0.005:
            t, kind, values = meas[i]
            out.append((t - 5.0, kind, values))  # stale
        if rng.random() < 0.005:
            t, kind, values = meas[i]
            out.append((t, kind, (math.nan,) * len(values)))
    return truth, out


def test_closed_form_updates_match_filterpy_over_a_long_hostile_sequence():
    truth, seq = hostile_sequence(1200.0, seed=31)
    fast, oracle = new_filter(truth), new_filter(truth)
    oracle.__class__ = FilterpyAlgebra
    oracle._kf = FilterpyTorpedo(oracle._kf)
    worst_x = worst_P = 0.0
    for t, kind, values in seq:
        assert deliver(fast, t, kind, values) == deliver(oracle, t, kind, values), (t, kind)
        dx = fast._kf.x - oracle._kf.x
        dx[2] = wrap_angle(dx[2])
        worst_x = max(worst_x, float(np.max(np.abs(dx))))
        worst_P = max(worst_P, float(np.max(np.abs(fast._kf.P - oracle._kf.P) / (1.0 + np.abs(oracle._kf.P)))))
    assert fast.counters == oracle.counters
    for reason in ("gated", "reacquired", "duplicate", "stale", "non_finite"):
        assert sum(v for k, v in fast.counters.items() if k.endswith(reason)) > 0, reason
    assert fast.counters["position_reacquired"] >= 1 and fast.counters["heading_gated"] > 0
    assert worst_x < 1e-9 and worst_P < 1e-9, (worst_x, worst_P)
    a, b = fast.estimate(1200.3), oracle.estimate(1200.3)
    assert abs(a.north - b.north) < 1e-9 and abs(wrap_angle(a.heading - b.heading)) < 1e-12
    assert np.allclose(fast.covariance, fast.covariance.T, rtol=0, atol=0)  # exactly symmetric
    assert np.all(np.linalg.eigvalsh(fast.covariance) > 0)
