"""How the learner treats a real autopilot, without the firmware: the rules it reads from the
vehicle's parameters (PWM ranges, dead zone, what happens when the learner dies), the dialect it
parses, and the estimator tuning for an autopilot's telemetry. The same rules against real
ArduPilot SITL firmware: tests/test_ardupilot_firmware.py."""

from __future__ import annotations

import collections
import dataclasses
import math
import select
import socket

import pytest

from auv_sil.config import load_config
from auv_sil.mav import connect, read_messages
from auv_sil.sections.estimator import AUTOPILOT_TUNING
from autopilot_bridge.estimator import NavigationEKF
from autopilot_bridge.profiles import SAFE, UNSAFE, WARN, ArduRoverProfile, ManualControlProfile, PwmRange
from tests.conftest import free_udp_port

ROVER_PARM = {"RC1_MIN": 1000, "RC1_TRIM": 1500, "RC1_MAX": 2000, "RC1_REVERSED": 0,
              "RC3_MIN": 1000, "RC3_TRIM": 1500, "RC3_MAX": 2000, "RC3_REVERSED": 0, "RC3_DZ": 30,
              "MAV_GCS_SYSID": 255, "FS_GCS_ENABLE": 0, "RC_OVERRIDE_TIME": 3, "FS_TIMEOUT": 1.5,
              "FS_ACTION": 2}


class Sent:
    """The messages a profile hands its link (the link's send), decoded."""

    target_system, target_component = 1, 1

    def __init__(self):
        self.messages = []

    def send(self, msg):
        self.messages.append(msg)


def rover(*overrides: str) -> tuple[ArduRoverProfile, Sent]:
    link = Sent()
    return ArduRoverProfile(load_config(None, ["profile.name=ardupilot-rover", *overrides]).profile, link), link


def test_rover_pwm_comes_from_the_vehicles_own_ranges_and_reversal():
    profile, _ = rover()
    full = math.radians(profile.cfg.full_deflection_deg)
    assert profile.pwm(full) == 1900  # the config's range until the vehicle's is read
    profile.adopt(ROVER_PARM)
    assert (profile.pwm(full), profile.pwm(0.0), profile.pwm(-full)) == (2000, 1500, 1000)
    profile.adopt({**ROVER_PARM, "RC1_REVERSED": 1})
    assert profile.pwm(full) == 1000  # RCn_REVERSED: starboard is below trim


def test_rover_throttle_is_neutral_until_engaged_and_on_release():
    profile, link = rover()
    profile.adopt(ROVER_PARM)
    profile.neutral()
    assert link.messages[-1].chan3_raw == 1500 and link.messages[-1].chan1_raw == 1500
    profile.engage()
    profile.command(0.1)
    assert link.messages[-1].chan3_raw == round(1500 + 0.08 * 500)  # the profile's default thrust
    profile.release()
    neutral, released = link.messages[-2:]
    assert neutral.chan3_raw == 1500 and neutral.chan1_raw == 1500
    assert released.chan3_raw == 0 and released.chan1_raw == 0  # handed back to the RC receiver
    assert released.chan2_raw == 65535  # other channels left alone


def test_rover_thrust_follows_the_vehicles_own_cruise_parameters():
    """Unset, the thrust is the vehicle's CRUISE_THROTTLE at CRUISE_SPEED scaled to 1.5 m/s:
    SITL's rover.parm (30 % at 5 m/s) gives 0.09; our REMUS under the firmware (75 % at 1.5 m/s)
    0.75; without them the profile's 0.08; a set profile.thrust wins."""
    cases = [({}, 0.08), ({"CRUISE_SPEED": 5, "CRUISE_THROTTLE": 30}, 0.09),
             ({"CRUISE_SPEED": 1.5, "CRUISE_THROTTLE": 75}, 0.75)]
    for extra, thrust in cases:
        profile, _ = rover()
        profile.adopt({**ROVER_PARM, **extra})
        assert profile.cruise_thrust == pytest.approx(thrust)
    profile, _ = rover("profile.thrust=0.3")
    profile.adopt({**ROVER_PARM, "CRUISE_SPEED": 5, "CRUISE_THROTTLE": 30})
    assert profile.cruise_thrust == 0.3


def test_a_thrust_inside_the_throttle_dead_zone_is_refused_naming_it():
    profile, _ = rover("profile.thrust=0.05")
    with pytest.raises(ValueError, match=r"RC3_DZ=30"):
        profile.adopt(ROVER_PARM)


@pytest.mark.parametrize("params,verdict,words", [
    ({"FS_GCS_ENABLE": 1, "FS_ACTION": 2}, SAFE, "Hold"),
    ({"FS_GCS_ENABLE": 0, "RC_OVERRIDE_TIME": 3}, WARN, "no GCS failsafe"),
    ({"FS_GCS_ENABLE": 0, "RC_OVERRIDE_TIME": -1}, UNSAFE, "RC_OVERRIDE_TIME=-1"),
])
def test_what_the_rover_does_when_the_learner_dies_is_read_from_its_parameters(params, verdict, words):
    profile, _ = rover()
    found, text = profile.failsafe({**ROVER_PARM, **params})
    assert found == verdict and words in text, text


@pytest.mark.parametrize("params,verdict", [
    ({"FS_PILOT_INPUT": 2}, SAFE), ({"FS_PILOT_INPUT": 0, "FS_GCS_ENABLE": 2}, SAFE),
    ({"FS_PILOT_INPUT": 1, "FS_GCS_ENABLE": 0}, UNSAFE),
])
def test_what_the_sub_does_when_the_learner_dies_is_read_from_its_parameters(params, verdict):
    link = Sent()
    profile = ManualControlProfile(load_config(None, ["profile.name=ardusub"]).profile, link)
    assert profile.failsafe(params)[0] == verdict
    profile.engage()
    profile.command(0.0)
    assert link.messages[-1].x == 1000 and link.messages[-1].z == 500  # forward thrust, neutral heave


def test_pwm_range_clamps_and_mirrors_about_trim():
    pwm = PwmRange(1000, 1500, 2000)
    assert [pwm.of(v) for v in (-5, -1, 0, 0.5, 5)] == [1000, 1000, 1500, 1750, 2000]
    assert PwmRange(1000, 1400, 2000, reversed=True).of(1) == 1000


def _datagram_link(dialect: str):
    port = free_udp_port()
    conn = connect(f"udpin:127.0.0.1:{port}", 255, 191, dialect)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return conn, out, port


@pytest.mark.parametrize("dialect", ["common", "ardupilotmega"])
def test_ardupilot_messages_are_parsed_or_counted_as_unknown_never_as_bad(dialect):
    """An ArduPilot-only message (AHRS2) over real UDP: an ardupilotmega link parses it; a common
    link given an `unknown` counter counts it there, not as a bad frame."""
    from pymavlink.dialects.v20 import ardupilotmega

    conn, out, port = _datagram_link(dialect)
    try:
        mav = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
        out.sendto(ardupilotmega.MAVLink_ahrs2_message(0.1, 0.2, 0.3, 10.0, 1, 2).pack(mav), ("127.0.0.1", port))
        unknown = collections.Counter()
        assert select.select([conn.fd], [], [], 5.0)[0], "the datagram did not arrive"
        msgs, bad, _ = read_messages(conn, unknown)
        assert bad == 0
        if dialect == "ardupilotmega":
            assert [m.get_type() for m in msgs] == ["AHRS2"]
        else:
            assert not msgs and sum(unknown.values()) == 1
    finally:
        conn.close()
        out.close()


def test_autopilot_tuning_still_rejects_a_fix_20_m_off():
    """On a real autopilot the estimator follows a fast boat, but a fix 20 m off is still gated."""
    cfg = dataclasses.replace(load_config(None, []).estimator, **AUTOPILOT_TUNING)
    ekf = NavigationEKF(cfg)
    ekf.initialize(0.0, 0.0, 0.0, 0.0, 2.0)
    for k in range(1, 60):  # 2 m/s north, fixes at 1 Hz, attitude at 10 Hz
        t = k / 10
        ekf.update_heading(t, 0.0)
        ekf.update_yaw_rate(t, 0.0)
        if k % 10 == 0:
            assert ekf.update_velocity(t, 2.0, 0.0)
            assert ekf.update_position(t, 2.0 * t, 0.0)
    assert not ekf.update_position(6.0, 12.0 + 20.0, 0.0)
    assert ekf.counters["position_gated"] == 1
