"""Bad input never reaches the features: TelemetryIntake + NavigationEKF with crafted pymavlink
messages, and configs that name an unknown profile or an impossible limit.

Pure (no process, no socket). The checks compare a filter that saw the bad message with a twin
that saw only the good stream (plus, where a message carries one good and one bad quantity, the
good one fed to the twin directly), so "unchanged" means bit-identical.
"""

from __future__ import annotations

import math

import pytest

from auv_sil.config import ConfigError, load_config
from auv_sil.geodesy import GeodeticOrigin
from auv_sil.mav import mavlink
from auv_sil.sections.estimator import EstimatorConfig
from autopilot_bridge.estimator import NavigationEKF
from autopilot_bridge.intake import TelemetryIntake

ORIGIN = GeodeticOrigin(36.0, 120.5, 0.0)
SPEED = 1.5  # m/s due north from (0, 0), heading 0
SKEW_S = 5.0


def attitude(t_ms: int, yaw: float = 0.0, yawspeed: float = 0.0):
    return mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, yawspeed)


def global_position(t_ms: int, north: float, east: float, vn: float = SPEED, ve: float = 0.0,
                    lat: int | None = None, lon: int | None = None):
    lat_e7, lon_e7 = ORIGIN.to_degE7(north, east)
    return mavlink.MAVLink_global_position_int_message(
        t_ms, lat_e7 if lat is None else lat, lon_e7 if lon is None else lon, -2000, -2000,
        round(vn * 100), round(ve * 100), 0, 0)


def local_position(t_ms: int, north: float, east: float, vn: float = SPEED, ve: float = 0.0):
    return mavlink.MAVLink_local_position_ned_message(t_ms, north, east, 2.0, vn, ve, 0.0)


def wiggle(i: int) -> float:
    """Deterministic stand-in for sensor noise (a few tenths of a unit)."""
    return 0.3 * math.sin(1.7 * i) + 0.2 * math.cos(0.9 * i)


def good_stream(t0_ms: int, t1_ms: int, source: str = "global_position_int"):
    """ATTITUDE at 10 Hz and a position fix at 1 Hz of a vehicle going north at 1.5 m/s."""
    out = []
    for t_ms in range(t0_ms, t1_ms, 100):
        i = t_ms // 100
        out.append(attitude(t_ms, math.radians(0.5) * wiggle(i), math.radians(0.05) * wiggle(i + 3)))
        if t_ms % 1000 == 0:
            north, east = SPEED * t_ms / 1000 + wiggle(i + 5), wiggle(i + 7)
            out.append(global_position(t_ms, north, east) if source == "global_position_int"
                       else local_position(t_ms, north, east))
    return out


def make_intake(source: str = "global_position_int") -> TelemetryIntake:
    """An intake whose EKF was started at t = 0 at the origin, fed 10 s of good telemetry."""
    ekf = NavigationEKF(EstimatorConfig())
    intake = TelemetryIntake(ekf, ORIGIN, source, SKEW_S)
    intake.feed(attitude(0))
    ekf.initialize(0.0, 0.0, 0.0, 0.0, SPEED)
    for msg in good_stream(100, 10_000, source):
        intake.feed(msg)
    return intake


def pair(source: str = "global_position_int") -> tuple[TelemetryIntake, TelemetryIntake]:
    return make_intake(source), make_intake(source)


def same_estimate(a: TelemetryIntake, b: TelemetryIntake, t: float) -> bool:
    return a.ekf.estimate(t) == b.ekf.estimate(t) and a.vehicle_time_s == b.vehicle_time_s


def counters(intake: TelemetryIntake) -> dict[str, int]:
    return {k: v for k, v in intake.ekf.counters.items() if v}


def continue_both(bad: TelemetryIntake, ref: TelemetryIntake, t0_ms: int = 10_000, t1_ms: int = 15_000,
                  source: str = "global_position_int") -> None:
    for msg in good_stream(t0_ms, t1_ms, source):
        bad.feed(msg)
        ref.feed(msg)


def test_the_good_stream_is_tracked():
    intake = make_intake()
    est = intake.ekf.estimate(intake.vehicle_time_s)
    assert intake.vehicle_time_s == pytest.approx(9.9)
    assert abs(est.north - SPEED * 9.9) < 1.0 and abs(est.east) < 1.0
    assert not intake.refused
    c = counters(intake)
    assert c["position_accepted"] >= 8 and c["heading_accepted"] >= 95


@pytest.mark.parametrize("bad", [
    attitude(10_000, math.nan, 0.0),
    attitude(10_000, 0.0, math.nan),
    attitude(10_000, math.inf, 0.0),
    attitude(10_000, 0.0, -math.inf),
    attitude(10_000, 100.0, 0.0),  # not an angle in radians
], ids=["yaw_nan", "yawspeed_nan", "yaw_inf", "yawspeed_-inf", "yaw_100rad"])
def test_non_finite_or_impossible_attitude_is_refused_and_leaves_no_trace(bad):
    a, b = pair()
    before = counters(a)
    a.feed(bad)
    assert a.refused == {"attitude_invalid": 1}
    assert counters(a) == before  # never reached the EKF
    assert same_estimate(a, b, 9.9) and same_estimate(a, b, 10.5)
    continue_both(a, b)
    assert same_estimate(a, b, b.vehicle_time_s)


@pytest.mark.parametrize("source,bad", [
    ("local_position_ned", local_position(10_000, math.nan, 0.0)),
    ("local_position_ned", local_position(10_000, 15.0, math.inf)),
    ("local_position_ned", local_position(10_000, 15.0, 0.0, vn=math.nan)),
    ("local_position_ned", local_position(10_000, 15.0, 0.0, vn=300.0)),  # 300 m/s
    ("global_position_int", global_position(10_000, 15.0, 0.0, lat=950_000_000)),  # 95 deg N
    ("global_position_int", global_position(10_000, 15.0, 0.0, lon=-1_900_000_000)),
    ("global_position_int", global_position(10_000, 15.0, 0.0, lat=0, lon=0)),  # "no fix"
    ("global_position_int", global_position(10_000, 15.0, 0.0, vn=-250.0)),
], ids=["ned_x_nan", "ned_y_inf", "ned_vx_nan", "ned_vx_300", "lat_95", "lon_-190", "latlon_0",
        "gpi_vx_-250"])
def test_invalid_position_is_refused_and_leaves_no_trace(source, bad):
    a, b = pair(source)
    before = counters(a)
    a.feed(bad)
    assert a.refused == {"position_invalid": 1}
    assert counters(a) == before
    assert same_estimate(a, b, 10.0)
    continue_both(a, b, source=source)
    assert same_estimate(a, b, b.vehicle_time_s)


@pytest.mark.parametrize("kilometres", [2.0, 50.0, 5000.0])
def test_a_position_jump_of_kilometres_is_gated(kilometres):
    """A fix kilometres away (coordinates plausible, so the intake passes it) is the EKF's job:
    gated, and only its (plausible) velocity is fused."""
    a, b = pair()
    t_ms, t = 10_000, 10.0
    a.feed(global_position(t_ms, SPEED * t + 1000.0 * kilometres, 300.0))
    b.ekf.update_velocity(t, SPEED, 0.0)  # the twin fuses the same velocity, not the position
    assert not a.refused
    assert a.ekf.counters["position_gated"] == b.ekf.counters["position_gated"] + 1
    assert same_estimate(a, b, 10.0)
    est = a.ekf.estimate(10.0)
    assert abs(est.north - SPEED * t) < 2.0 and abs(est.east) < 2.0
    # later good fixes are accepted (the jump did not knock the filter off track)
    accepted = a.ekf.counters["position_accepted"]
    continue_both(a, b, t0_ms=10_100)
    assert a.ekf.counters["position_accepted"] >= accepted + 4
    assert same_estimate(a, b, b.vehicle_time_s)


def test_an_impossible_yaw_rate_is_gated_and_the_heading_beside_it_fused():
    a, b = pair()
    a.feed(attitude(10_000, 0.001, 50.0))  # 50 rad/s: finite, so the EKF's gate decides
    b.ekf.update_heading(10.0, 0.001)
    assert a.ekf.counters["yaw_rate_gated"] == b.ekf.counters["yaw_rate_gated"] + 1
    assert a.ekf.estimate(10.0) == b.ekf.estimate(10.0)
    assert abs(a.ekf.estimate(10.0).yaw_rate) < math.radians(1.0)


@pytest.mark.parametrize("bad", [
    attitude(10_000 + 3_600_000, 1.0, 0.0),
    global_position(10_000 + 3_600_000, 5400.0, 0.0),
    local_position(10_000 + 86_400_000, 15.0, 0.0),
], ids=["attitude_+1h", "gpi_+1h", "ned_+1d"])
def test_far_future_timestamps_are_refused(bad):
    source = "local_position_ned" if bad.get_type() == "LOCAL_POSITION_NED" else "global_position_int"
    a, b = pair(source)
    before = counters(a)
    a.feed(bad)
    assert a.refused == {"time_ahead": 1}
    assert a.vehicle_time_s == pytest.approx(9.9)  # the vehicle clock did not jump
    assert counters(a) == before
    assert same_estimate(a, b, 9.9)
    continue_both(a, b, source=source)
    assert same_estimate(a, b, b.vehicle_time_s)


@pytest.mark.parametrize("bad", [
    attitude(2_000, 1.0, 0.3),
    global_position(3_000, -400.0, 200.0),
], ids=["attitude_8s_old", "position_7s_old"])
def test_stale_timestamps_are_refused(bad):
    """Older than the EKF's out-of-order window (max_lag_s = 2 s): refused by the intake (an
    ATTITUDE from the past: the clock went back) or counted stale by the EKF; no effect."""
    a, b = pair()
    a.feed(bad)
    assert a.vehicle_time_s == pytest.approx(9.9)
    kinds = ("heading", "yaw_rate") if bad.get_type() == "ATTITUDE" else ("velocity", "position")
    stale = [a.ekf.counters[f"{kind}_stale"] - b.ekf.counters[f"{kind}_stale"] for kind in kinds]
    assert stale == [1, 1] or (stale == [0, 0] and sum(a.refused.values()) == 1), (stale, a.refused)
    assert same_estimate(a, b, 9.9)
    continue_both(a, b)
    assert same_estimate(a, b, b.vehicle_time_s)


def test_a_repeated_timestamp_with_other_values_is_ignored():
    a, b = pair()
    a.feed(attitude(9_900, 2.5, 0.4))  # the time of the last good ATTITUDE, a different heading
    assert a.ekf.counters["heading_duplicate"] == b.ekf.counters["heading_duplicate"] + 1
    a.feed(global_position(9_000, 500.0, 500.0))  # the last fix's time re-sent with other values
    assert same_estimate(a, b, 9.9)


def test_a_stream_of_garbage_never_moves_the_estimate():
    a, b = pair()
    nan, inf = math.nan, math.inf
    garbage = [attitude(10_000, nan, nan), attitude(10_000, inf, 0.0), attitude(99_999_999, 0.0, 0.0),
               local_position(10_000, nan, nan), global_position(10_000, 0.0, 0.0, lat=0, lon=0),
               global_position(99_999_999, 15.0, 0.0), attitude(1_000, 3.0, 0.0),
               global_position(2_000, 7000.0, 0.0),
               mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
               mavlink.MAVLink_sim_state_message(*([nan] * 21), 0, 0)]
    for msg in garbage * 5:
        a.feed(msg)
    assert same_estimate(a, b, 9.9)
    assert a.truth is None  # a SIM_STATE without a position is not truth
    continue_both(a, b)
    assert same_estimate(a, b, b.vehicle_time_s)


@pytest.mark.parametrize("bad", [
    attitude(10_000 + 4_500, 0.0, 0.0),
    global_position(10_000 + 4_500, 16.5, 0.0),
    local_position(10_000 + 4_500, 16.5, 0.0),
], ids=["attitude", "global_position_int", "local_position_ned"])
def test_a_timestamp_a_few_seconds_ahead_does_not_blind_the_filter(bad):
    """4.5 s ahead: inside the 5 s skew allowance but beyond the EKF's 2 s window. It must not
    move the filter's clock (which would make the next seconds of real telemetry stale)."""
    source = "local_position_ned" if bad.get_type() == "LOCAL_POSITION_NED" else "global_position_int"
    a, b = pair(source)
    a.feed(bad)
    continue_both(a, b, 10_000, 13_000, source=source)
    for kind in ("heading", "yaw_rate", "velocity", "position"):
        assert a.ekf.counters[f"{kind}_stale"] == b.ekf.counters[f"{kind}_stale"], kind
    assert a.vehicle_time_s == pytest.approx(b.vehicle_time_s)
    est_a, est_b = a.ekf.estimate(12.9), b.ekf.estimate(12.9)
    assert abs(est_a.north - est_b.north) < 0.05 and abs(est_a.east - est_b.east) < 0.05


# ------------------------------------------------------------------ config errors


def write(tmp_path, text: str):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text,key", [
    ("profile:\n  name: betaflight\n", "profile.name"),
    ("profile:\n  name: 3\n", "profile.name"),
    ("safety:\n  max_rudder_deg: 90\n", "safety.max_rudder_deg"),
    ("safety:\n  max_rudder_deg: 0\n", "safety.max_rudder_deg"),
    ("safety:\n  max_rudder_deg: .nan\n", "safety.max_rudder_deg"),
    ("safety:\n  max_rudder_rate_deg_s: -5\n", "safety.max_rudder_rate_deg_s"),
    ("safety:\n  geofence_cross_track_m: 0\n", "safety.geofence_cross_track_m"),
    ("safety:\n  geofence_radius_m: -1\n", "safety.geofence_radius_m"),
    ("safety:\n  max_rudder: 10\n", "safety.max_rudder"),
    ("profile:\n  full_deflection_deg: 90\n", "profile.full_deflection_deg"),
    ("profile:\n  resend_hz: 1\n", "profile.resend_hz"),
    ("vehicle:\n  rudder_limit_deg: -20\n", "vehicle.rudder_limit_deg"),
    ("link:\n  max_time_skew_s: 0\n", "link.max_time_skew_s"),
], ids=lambda v: v.split("\n")[1].strip() if "\n" in v else v)
def test_a_bad_profile_or_limit_is_a_config_error_naming_key_and_file(tmp_path, text, key):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.key == key
    assert key in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize("override,key", [
    ("profile.name=ardupilot-copter", "profile.name"),
    ("safety.max_rudder_deg=90", "safety.max_rudder_deg"),
    ("safety.max_rudder_rate_deg_s=0", "safety.max_rudder_rate_deg_s"),
])
def test_a_bad_override_is_a_config_error_naming_key_and_file(tmp_path, override, key):
    path = write(tmp_path, "safety:\n  max_rudder_deg: 15\n")
    with pytest.raises(ConfigError) as err:
        load_config(path, [override])
    assert err.value.key == key and str(path) in str(err.value)


def test_every_profile_name_loads():
    for name in ("sim", "ardupilot-rover", "ardusub", "px4"):
        assert load_config(None, [f"profile.name={name}"]).profile.name == name


def test_one_old_stamp_is_refused_but_a_whole_stream_from_the_past_is_a_reboot():
    a, _ = pair()
    a.feed(attitude(1_000))  # one replayed old message: refused, the clock stays
    assert not a.rebooted and a.vehicle_time_ms >= 9_900
    for t_ms in range(2_000, 3_000, 100):  # ten in a row: the vehicle restarted its clock
        a.feed(attitude(t_ms))
    assert a.rebooted
    a.feed(attitude(3_000))
    assert a.vehicle_time_ms == 3_000  # and the new clock is followed from now on
