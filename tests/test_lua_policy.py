"""The Lua script `auv-sil export --lua` generates (autopilot_bridge/lua_policy.py), run under a
real Lua 5.3 (lupa) with ArduPilot's bindings stubbed, against the Python pipeline it copies.

The navigation replayed comes from a real run: the simulator (lockstep) flown by LOS+PID
(`auv-sil follow`) writes a telemetry log; each ATTITUDE (10 Hz) with the newest position fix,
dead-reckoned by its velocity as an autopilot's EKF would, is one step the script sees as the
autopilot's own position, velocity, yaw and yaw rate. The Python reference is what
autopilot_bridge/bridge.py does with the same values: select_course -> LosGuidance.update ->
state_and_reward -> Policy.rudder_rad -> SafetyGuard.limit -> the ArduRover profile's PWM.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

lupa = pytest.importorskip("lupa", reason="lupa (PyPI, in the dev extras) runs the generated Lua script")
from lupa import lua53  # noqa: E402

from auv_sil.config import config_to_dict, load_config, load_config_text  # noqa: E402
from auv_sil.geodesy import GeodeticOrigin  # noqa: E402
from auv_sil.mav import mavutil  # noqa: E402
from auv_sil.greedy import GreedyRule, sticky_choice  # noqa: E402
from auv_sil.policy_file import Policy, PolicyFileError  # noqa: E402
from autopilot_bridge.features import state_and_reward, state_names, state_scale  # noqa: E402
from autopilot_bridge.guidance import LosGuidance, select_course  # noqa: E402
from autopilot_bridge.lua_policy import LuaOptions, instruction_estimate, lua_script, write_script  # noqa: E402
from autopilot_bridge.paths import make_path  # noqa: E402
from autopilot_bridge.profiles import ArduRoverProfile  # noqa: E402
from autopilot_bridge.safety import SafetyGuard  # noqa: E402
from conftest import CONFIGS, REPO, free_udp_port  # noqa: E402

WIDE = LuaOptions(corridor_m=1000.0, course_error_deg=180.0)
"""An envelope the replays never leave: agreement is measured on every step."""


# ----------------------------------------------------------------------------- a policy
def make_policy(config_file: Path, seed: int = 0, rule: GreedyRule = GreedyRule(), **overrides) -> Policy:
    """A policy with the shape of a fresh agent's (state -> 64 -> 64 -> 7, input scale) and
    random weights, carrying the resolved config of `config_file` with `overrides`
    ({"guidance.extended_state": False, ...})."""
    data = config_to_dict(load_config(config_file))
    for dotted, value in overrides.items():
        section, key = dotted.split(".")
        data[section][key] = value
    config_yaml = yaml.safe_dump(data, sort_keys=False)
    cfg = load_config_text(config_yaml, "<test>")
    task, extended = cfg.path.task, cfg.guidance.extended_state
    sizes = [len(state_names(task, extended)), 64, 64, len(cfg.agent.rudder_actions_deg)]
    rng = np.random.default_rng(seed)
    params = [(rng.normal(0, math.sqrt(2.0 / n_in), (n_in, n_out)).astype(np.float32),
               rng.normal(0, 0.1, n_out).astype(np.float32)) for n_in, n_out in zip(sizes, sizes[1:])]
    scale = (1.0 / np.asarray(state_scale(task, extended), np.float32)).astype(np.float32)
    return Policy(params, scale, tuple(cfg.agent.rudder_actions_deg), task, extended,
                  tuple(state_names(task, extended)), config_yaml,
                  {"source": "tests/test_lua_policy.py", "episode": 0, "agent": "dqne", "seed": seed}, rule)


# ----------------------------------------------------------------------------- a real telemetry log
def fly_log(config_file: Path, tlog: Path) -> Path:
    """The simulator in lockstep flown by LOS+PID along 60 m of the config's path; its tlog."""
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(config_file), "--lockstep",
                            "--out", f"udpout:127.0.0.1:{port}", "--tlog", ""], cwd=REPO,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        done = subprocess.run([sys.executable, "-m", "auv_sil", "follow", "--config", str(config_file),
                               "--master", f"udpin:127.0.0.1:{port}", "--tlog", str(tlog),
                               "--set", "path.length_m=60"], cwd=REPO, capture_output=True, text=True, timeout=90)
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
    assert done.returncode == 0, f"follow failed: {done.stderr[-2000:]}"
    return tlog


def navigation(tlog: Path) -> tuple[tuple[int, int], list[dict]]:
    """(EKF origin in degE7, one navigation dict per ATTITUDE of the first episode)."""
    conn = mavutil.mavlink_connection(str(tlog))
    origin, fix, steps, last_ms = None, None, [], -1
    while (msg := conn.recv_match()) is not None:
        kind = msg.get_type()
        if kind == "GPS_GLOBAL_ORIGIN":
            origin = (msg.latitude, msg.longitude)
        elif kind == "LOCAL_POSITION_NED":
            fix = (msg.time_boot_ms, msg.x, msg.y, msg.vx, msg.vy)
        elif kind == "ATTITUDE" and fix is not None and origin is not None:
            if msg.time_boot_ms < last_ms:
                break  # the next episode
            last_ms = msg.time_boot_ms
            t_fix, north, east, vn, ve = fix
            age = (msg.time_boot_ms - t_fix) / 1000.0  # dead-reckoned between the 1 Hz fixes
            geo = GeodeticOrigin(origin[0] * 1e-7, origin[1] * 1e-7)
            lat, lon = geo.to_degE7(north + vn * age, east + ve * age)
            steps.append({"lat": lat, "lng": lon, "vn": vn, "ve": ve, "yaw": msg.yaw, "yaw_rate": msg.yawspeed})
    assert origin is not None and len(steps) > 100, f"{tlog}: {len(steps)} steps"
    return origin, steps


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, tuple[tuple[int, int], list[dict]]]:
    out = tmp_path_factory.mktemp("tlogs")
    return {task: navigation(fly_log(CONFIGS / f"{task}.yaml", out / f"{task}.tlog")) for task in ("line", "sinusoid")}


# ----------------------------------------------------------------------------- ArduPilot, stubbed
STUBS = r"""
NAV = {healthy = true, armed = true, mode = 10, now = 0, servo_pwm = 1500,
       lat = 0, lng = 0, lat0 = 0, lng0 = 0, vn = 0.0, ve = 0.0, yaw = 0.0, yaw_rate = 0.0}
OUT = {commands = 0, texts = {}, modes = {}}
PARAMS = {SERVO1_MIN = 1100, SERVO1_TRIM = 1500, SERVO1_MAX = 1900, SERVO1_REVERSED = 0, SERVO1_FUNCTION = 26}

local U32 = {}  -- ArduPilot's uint32_t_ud: millis() wraps at 2^32, differences stay exact
U32.__index = {tofloat = function(self) return self.v + 0.0 end}
U32.__sub = function(a, b) return setmetatable({v = (a.v - b.v) % 4294967296}, U32) end
local function vec(x, y, z)
  return {x = function() return x end, y = function() return y end, z = function() return z end}
end
local function loc(lat, lng) return {lat = function() return lat end, lng = function() return lng end} end

millis = function() return setmetatable({v = NAV.now % 4294967296}, U32) end
ahrs = {
  healthy = function() return NAV.healthy end,
  get_location = function() if NAV.lat == nil then return nil end return loc(NAV.lat, NAV.lng) end,
  get_origin = function() return loc(NAV.lat0, NAV.lng0) end,
  get_velocity_NED = function() return vec(NAV.vn, NAV.ve, 0.0) end,
  get_gyro = function() if NAV.gyro_error then error("gyro stub fails") end return vec(0.0, 0.0, NAV.yaw_rate) end,
  get_yaw_rad = function() return NAV.yaw end,
}
SRV_Channels = {
  find_channel = function(self, fn) if fn == PARAMS.SERVO1_FUNCTION then return 0 end return nil end,
  set_output_pwm_chan_timeout = function(self, chan, pwm, ms)
    OUT.commands = OUT.commands + 1
    OUT.chan, OUT.pwm, OUT.timeout_ms = chan, pwm, ms
    NAV.servo_pwm = pwm  -- what the output then shows
  end,
  get_output_pwm = function(self, fn) return NAV.servo_pwm end,
}
param = {get = function(self, name) return PARAMS[name] end}
gcs = {send_text = function(self, severity, text) OUT.texts[#OUT.texts + 1] = text end}
vehicle = {
  get_mode = function(self) return NAV.mode end,
  set_mode = function(self, mode) OUT.modes[#OUT.modes + 1] = mode; NAV.mode = mode; return true end,
}
arming = {is_armed = function(self) return NAV.armed end}
"""


class Autopilot:
    """The generated script in a Lua 5.3 runtime with the bindings above."""

    def __init__(self, script: str, origin: tuple[int, int] = (360000000, 1205000000), max_memory: int | None = None,
                 **params):
        self.lua = lua53.LuaRuntime(max_memory=max_memory) if max_memory else lua53.LuaRuntime()
        assert self.lua.eval("_VERSION") == "Lua 5.3"
        self.lua.execute(STUBS)
        self.nav, self.out, self.params = self.lua.globals().NAV, self.lua.globals().OUT, self.lua.globals().PARAMS
        for name, value in params.items():
            self.params[name] = value
        self.nav.lat0, self.nav.lng0 = origin
        self.geo = GeodeticOrigin(origin[0] * 1e-7, origin[1] * 1e-7)
        self.heap_before_kb = self.lua.eval("collectgarbage('count')")
        self.lua.execute("RLP_COUNT = 0; debug.sethook(function() RLP_COUNT = RLP_COUNT + 1 end, '', 1)")
        self.update, period = self.lua.execute(script)
        self.lua.execute("debug.sethook()")
        self.load_instructions = int(self.lua.globals().RLP_COUNT)
        self.lua.execute("collectgarbage()")
        self.heap_kb = self.lua.eval("collectgarbage('count')") - self.heap_before_kb
        self.period_ms = int(period)
        self.status = self.lua.globals().rlp_status

    def set(self, **values) -> None:
        for key, value in values.items():
            self.nav[key] = value

    def at(self, north: float, east: float, heading: float, speed: float = 1.5, yaw_rate: float = 0.0) -> None:
        lat, lng = self.geo.to_degE7(north, east)
        self.set(lat=lat, lng=lng, vn=speed * math.cos(heading), ve=speed * math.sin(heading), yaw=heading,
                 yaw_rate=yaw_rate)

    def step(self) -> None:
        fn, period = self.update()
        assert int(period) == self.period_ms
        self.update = fn
        self.nav.now = self.nav.now + self.period_ms

    def texts(self) -> list[str]:
        return list(self.out.texts.values())

    def instructions_of_one_step(self) -> int:
        self.lua.execute("RLP_COUNT = 0; debug.sethook(function() RLP_COUNT = RLP_COUNT + 1 end, '', 1)")
        self.step()
        self.lua.execute("debug.sethook()")
        return int(self.lua.globals().RLP_COUNT)


class Reference:
    """The Python pipeline of Bridge.observe + SafetyGuard + ArduRoverProfile for one policy."""

    def __init__(self, policy: Policy, origin: tuple[int, int]):
        self.policy = policy
        self.cfg = cfg = load_config_text(policy.config_yaml, "<policy>")
        self.path = make_path(cfg.path)
        self.guidance = LosGuidance.from_config(cfg.guidance)
        self.guard = SafetyGuard(cfg.safety)
        self.profile = ArduRoverProfile(dataclasses.replace(cfg.profile, name="ardupilot-rover"), None)
        self.geo = GeodeticOrigin(origin[0] * 1e-7, origin[1] * 1e-7)
        self.period = cfg.link.control_period_s
        self.first = True
        self.previous = None  # the action chosen last (the greedy choice's hysteresis)
        self.pilot = policy.pilot()

    def step(self, nav: dict) -> dict:
        g = self.cfg.guidance
        north, east = self.geo.from_degE7(nav["lat"], nav["lng"])
        course = select_course(g.course_source, nav["yaw"], nav["vn"], nav["ve"], g.min_speed_for_course_m_s)
        out = self.guidance.update(self.path, north, east, 0.0 if self.first else self.period)
        state, _ = state_and_reward(self.cfg.path.task, self.path, out.point, out.desired_course, course,
                                    extended=g.extended_state, yaw_rate=nav["yaw_rate"], rudder=self.guard.last_angle_rad)
        self.first = False
        q = self.policy.q_values(state)
        action = self.previous = sticky_choice(q, self.previous, self.policy.greedy_rule.hysteresis)
        chosen = self.pilot(state)  # the policy's own rule: the action's angle, or the blend
        rudder = self.guard.limit(chosen, self.period)
        return {"state": state, "action": action, "rudder": rudder, "pwm": self.profile.pwm(rudder),
                "gap": float(np.sort(q)[-1] - np.sort(q)[-2])}


def replay(policy: Policy, origin: tuple[int, int], steps: list[dict], options: LuaOptions = WIDE) -> dict:
    """Both sides over the same navigation: per-step agreement figures."""
    script = lua_script(policy, options)
    autopilot, reference = Autopilot(script, origin), Reference(policy, origin)
    names = list(policy.state_names)
    same_pwm = same_action = 0
    worst_state, min_gap = 0.0, math.inf
    actions, changes, last_action = set(), 0, None
    rudders_agreed, rudders = True, []
    for nav in steps:
        autopilot.set(**nav)
        commands = autopilot.out.commands
        autopilot.step()
        assert autopilot.out.commands == commands + 1, f"the script did not steer: {autopilot.texts()}"
        ref = reference.step(nav)
        lua_state = np.array([autopilot.status.state[i + 1] for i in range(len(names))])
        for i, name in enumerate(names):
            if name == "rudder" and not rudders_agreed:
                continue  # fed back: it differs after a step whose action differed
            diff = abs(lua_state[i] - float(ref["state"][i]))
            assert diff <= 1e-6 + 1e-6 * abs(float(ref["state"][i])), \
                f"state {name}: Lua {lua_state[i]!r} vs Python {float(ref['state'][i])!r}"
            worst_state = max(worst_state, diff)
        lua_pwm, lua_action = int(autopilot.out.pwm), int(autopilot.status.action) - 1
        same_pwm += lua_pwm == ref["pwm"]
        same_action += lua_action == ref["action"]
        rudders_agreed = abs(float(autopilot.status.rudder) - ref["rudder"]) < 1e-12
        rudders.append(ref["rudder"])
        actions.add(ref["action"])
        changes += last_action is not None and ref["action"] != last_action
        last_action, min_gap = ref["action"], min(min_gap, ref["gap"])
    return {"steps": len(steps), "pwm_agreement": same_pwm / len(steps), "action_agreement": same_action / len(steps),
            "worst_state_diff": float(worst_state), "actions_seen": len(actions), "action_changes": changes,
            "smallest_q_gap": min_gap, "script_bytes": len(script),
            "rudder_travel_rad": float(np.abs(np.diff(rudders)).sum())}


# ----------------------------------------------------------------------------- agreement on replayed logs
CASES = {
    "line": ("line", {}),
    "line-paper-state": ("line", {"guidance.extended_state": False}),
    "sinusoid": ("sinusoid", {}),
    "sinusoid-paper-state": ("sinusoid", {"guidance.extended_state": False}),
    "sinusoid-nearest-ilos": ("sinusoid", {"guidance.reference_point": "nearest", "guidance.integral": True}),
    "waypoints-on-the-line-log": ("line", {"path.task": "waypoints",
                                           "path.waypoints": [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0]]}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_script_steers_as_the_python_policy_on_a_replayed_log(logs, case):
    log_name, overrides = CASES[case]
    origin, steps = logs[log_name]
    policy = make_policy(CONFIGS / f"{log_name}.yaml", seed=5, **overrides)
    result = replay(policy, origin, steps)
    print(f"\n{case}: {result}")
    assert result["actions_seen"] >= 3 and result["action_changes"] >= 5, \
        f"the test policy hardly varies its action: {result}"
    assert result["pwm_agreement"] >= 0.99, result
    assert result["action_agreement"] >= 0.99, result


# ----------------------------------------------------------------------------- the envelope
def line_autopilot(**options) -> Autopilot:
    return Autopilot(lua_script(make_policy(CONFIGS / "line.yaml"), LuaOptions(**options)))


def test_leaving_the_corridor_hands_back_to_the_firmware_until_hold_s_inside():
    ap = line_autopilot(corridor_m=15.0, hold_s=3.0)
    for i in range(5):
        ap.at(10.0 + i * 0.15, 2.0, 0.0)
        ap.step()
    assert ap.out.commands == 5 and ap.status.steering
    assert int(ap.out.timeout_ms) == 300  # 3 control periods: the firmware's again 0.3 s after the last
    ap.at(11.0, 20.0, 0.0)  # 20 m off the line: outside
    ap.step()
    assert ap.out.commands == 5 and not ap.status.steering
    assert any("firmware steers" in t and "|d| 20.0 m > 15" in t for t in ap.texts()), ap.texts()
    assert ap.status.takeovers["corridor"] == 1 and ap.status.takeover_count == 1
    for _ in range(5):
        ap.step()  # still outside: nothing commanded, no second takeover
    assert ap.out.commands == 5 and ap.status.takeover_count == 1
    ap.at(12.0, 2.0, 0.0)
    for _ in range(30):  # inside for 0 .. 2.9 s: the firmware keeps the rudder
        ap.step()
        assert ap.out.commands == 5
    ap.step()  # 3.0 s inside
    assert ap.out.commands == 6 and ap.status.steering
    assert any("policy steers again" in t for t in ap.texts())
    ap.at(12.0, 20.0, 0.0)
    ap.step()
    assert ap.status.takeover_count == 2


def test_an_excursion_shorter_than_hold_s_restarts_the_wait():
    ap = line_autopilot(hold_s=1.0)
    ap.at(10.0, 25.0, 0.0)  # beyond the default 20 m corridor
    ap.step()
    assert ap.out.commands == 0 and ap.status.takeovers["corridor"] == 1
    ap.at(10.0, 2.0, 0.0)
    for _ in range(5):
        ap.step()
    ap.at(10.0, 25.0, 0.0)
    ap.step()
    ap.at(10.0, 2.0, 0.0)
    for _ in range(10):
        ap.step()
    assert ap.out.commands == 0
    ap.step()
    assert ap.out.commands == 1


def test_a_course_error_beyond_the_bound_hands_back():
    ap = line_autopilot(course_error_deg=60.0)
    ap.at(10.0, 0.0, math.radians(80.0))  # the line goes north, the vehicle east
    ap.step()
    assert ap.out.commands == 0 and ap.status.takeovers["course_error"] == 1
    assert any("course err 80 > 60 deg" in t for t in ap.texts()), ap.texts()


def test_an_unhealthy_ahrs_hands_back_and_the_policy_returns_after_hold_s():
    ap = line_autopilot(hold_s=0.5)
    ap.at(10.0, 1.0, 0.0)
    ap.step()
    assert ap.out.commands == 1
    ap.set(healthy=False)
    ap.step()
    assert ap.out.commands == 1 and ap.status.takeovers["estimator"] == 1
    assert any("AHRS unhealthy" in t for t in ap.texts())
    ap.set(healthy=True)
    for _ in range(5):
        ap.step()
    assert ap.out.commands == 1
    ap.step()
    assert ap.out.commands == 2


def test_no_position_is_an_estimator_takeover():
    ap = line_autopilot()
    ap.at(10.0, 1.0, 0.0)
    ap.step()
    ap.set(lat=None)
    ap.step()
    assert ap.status.takeovers["estimator"] == 1 and any("no position" in t for t in ap.texts())


def test_fallback_stop_centres_the_rudder_and_holds():
    ap = line_autopilot(fallback="stop")
    ap.at(10.0, 1.0, 0.0)
    ap.step()
    ap.at(10.0, 30.0, 0.0)
    ap.step()
    assert list(ap.out.modes.values()) == [4]  # HOLD
    assert int(ap.out.pwm) == 1500 and ap.out.commands == 2  # centred once
    assert any(t.startswith("RLP: stop:") for t in ap.texts()), ap.texts()
    ap.at(10.0, 1.0, 0.0)
    for _ in range(50):  # back inside, but in HOLD: the team must put it back in AUTO
        ap.step()
    assert ap.out.commands == 2 and not ap.status.active


def test_outside_the_mode_or_disarmed_the_script_only_watches():
    ap = line_autopilot()
    ap.at(10.0, 1.0, 0.0)
    ap.set(mode=0)  # MANUAL
    for _ in range(3):
        ap.step()
    ap.set(mode=10, armed=False)
    ap.step()
    assert ap.out.commands == 0 and ap.status.takeover_count == 0
    ap.set(armed=True)
    ap.step()
    assert ap.out.commands == 1  # a fresh start in AUTO: it steers at once


def test_a_lua_error_hands_back_and_is_reported():
    ap = line_autopilot()
    ap.at(10.0, 1.0, 0.0)
    ap.step()
    ap.set(gyro_error=True)
    ap.step()
    ap.step()
    assert ap.out.commands == 1 and ap.status.errors == 2 and ap.status.takeovers["error"] == 1
    assert any("gyro stub fails" in t for t in ap.texts())


def test_a_reversed_servo_and_its_own_range_are_honoured():
    policy = make_policy(CONFIGS / "line.yaml")
    script = lua_script(policy)
    plain, flipped = Autopilot(script), Autopilot(script, SERVO1_REVERSED=1, SERVO1_MIN=1000, SERVO1_MAX=2000)
    pwms = []
    for north, east in ((10.0, 8.0), (10.5, -8.0), (11.0, 3.0)):
        for ap in (plain, flipped):
            ap.at(north, east, 0.0)
            ap.step()
        pwms.append((int(plain.out.pwm), int(flipped.out.pwm)))
    for a, b in pwms:
        assert (a - 1500) * 500 == -(b - 1500) * 400, pwms


def test_the_script_steers_the_servo_the_config_names():
    ap = Autopilot(lua_script(make_policy(CONFIGS / "line.yaml")), SERVO1_FUNCTION=0)
    ap.at(10.0, 1.0, 0.0)
    ap.step()
    assert ap.out.commands == 0 and any("no SERVOn_FUNCTION=26" in t for t in ap.texts())


# ----------------------------------------------------------------------------- the file itself
def test_the_script_fits_the_autopilot_and_says_where_it_came_from(tmp_path):
    policy = make_policy(CONFIGS / "sinusoid.yaml", **{"guidance.reference_point": "nearest"})
    size = write_script(policy, tmp_path / "rl_policy.lua")
    text = (tmp_path / "rl_policy.lua").read_text()
    assert size == len(text.encode())
    assert "tests/test_lua_policy.py" in text and "6 -> 64 -> 64 -> 7" in text
    assert "SCR_VM_I_COUNT >= %d" % instruction_estimate(policy) in text
    ap = Autopilot(text)
    ap.at(5.0, 12.0, 0.3)
    ap.step()
    ap.at(5.2, 12.0, 0.3)
    counted = ap.instructions_of_one_step()
    peak = peak_heap_bytes(text)
    print(f"\nscript {size} bytes; Lua heap {ap.heap_kb:.0f} KB after load, {peak / 1024:.0f} KB at the peak of "
          f"loading (lupa, 64-bit, stubs and libraries included); VM instructions: {ap.load_instructions} to load, "
          f"{counted} per update (estimate {instruction_estimate(policy)})")
    assert max(counted, ap.load_instructions) < instruction_estimate(policy)
    assert peak < 400 * 1024


def peak_heap_bytes(script: str) -> int:
    """The least Lua heap (lupa's max_memory, 4 KB steps) in which the script loads and runs one update."""
    def fits(limit: int) -> bool:
        try:
            ap = Autopilot(script, max_memory=limit)
            ap.at(5.0, 12.0, 0.3)
            ap.step()
            return True
        except lua53.LuaMemoryError:
            return False
    low, high = 64 * 1024, 4 * 1024 * 1024
    assert fits(high)
    while high - low > 4096:
        mid = (low + high) // 2
        low, high = (low, mid) if fits(mid) else (mid, high)
    return high


def test_a_policy_the_script_cannot_fly_is_refused():
    policy = make_policy(CONFIGS / "line.yaml")
    with pytest.raises(PolicyFileError, match="no config"):
        lua_script(dataclasses.replace(policy, config_yaml=""))
    with pytest.raises(PolicyFileError, match="task"):
        lua_script(dataclasses.replace(policy, task="sinusoid"))
    with pytest.raises(ValueError, match="fallback"):
        LuaOptions(fallback="glide")
    with pytest.raises(ValueError, match="mode"):
        LuaOptions(mode=4)


def test_the_scripts_blended_and_low_passed_rudder_is_the_python_one_and_calms_the_rudder(logs):
    origin, steps = logs["sinusoid"]
    plain = replay(make_policy(CONFIGS / "sinusoid.yaml", seed=5), origin, steps)
    policy = make_policy(CONFIGS / "sinusoid.yaml", seed=5, rule=GreedyRule(temperature=0.2))
    assert "local BLEND_TEMPERATURE = 0.2" in lua_script(policy)
    blend = replay(policy, origin, steps)
    assert blend["pwm_agreement"] >= 0.99, blend
    assert blend["rudder_travel_rad"] < 0.8 * plain["rudder_travel_rad"], (blend, plain)
    policy = make_policy(CONFIGS / "sinusoid.yaml", seed=5, rule=GreedyRule(hysteresis=0.15, lowpass=0.5))
    assert "local LOWPASS = 0.5" in lua_script(policy)
    smooth = replay(policy, origin, steps)
    assert smooth["pwm_agreement"] >= 0.99 and smooth["action_agreement"] == 1.0, smooth
    assert smooth["rudder_travel_rad"] < 0.8 * plain["rudder_travel_rad"], (smooth, plain)


def test_the_scripts_greedy_hysteresis_is_the_python_one_and_holds_the_rudder(logs):
    origin, steps = logs["sinusoid"]
    plain = replay(make_policy(CONFIGS / "sinusoid.yaml", seed=5), origin, steps)
    sticky = replay(make_policy(CONFIGS / "sinusoid.yaml", seed=5, rule=GreedyRule(hysteresis=0.3)), origin, steps)
    assert sticky["pwm_agreement"] == 1.0 and sticky["action_agreement"] == 1.0
    assert sticky["action_changes"] < plain["action_changes"], (sticky, plain)
