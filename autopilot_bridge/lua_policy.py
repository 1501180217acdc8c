"""`auv-sil export --lua`: the policy as an ArduPilot Lua 5.3 script that steers ArduRover itself.

The script is generated from a policy file (auv_sil/policy_file.py), never kept by hand: the
network's weights, the path, guidance, safety and output settings of the config the policy carries
are written into it as constants. Running at 1 / link.control_period_s (10 Hz) inside the
autopilot (SCR_ENABLE=1), it computes the RL state from the autopilot's own position, velocity,
yaw and yaw rate the way autopilot_bridge/bridge.py `Bridge.observe` does (select_course ->
LosGuidance.update -> features.state_and_reward), runs the network (auv_sil/mlp.py), limits the
rudder like safety.SafetyGuard.limit and drives the GroundSteering servo output directly, inside
a safety envelope (docs/lua-policy.md). tests/test_lua_policy.py runs the generated script under
Lua 5.3 (lupa) with the vehicle's bindings stubbed and compares it with this Python code.

Only numpy, the standard library and this project's modules: it runs on a companion computer.
"""

from __future__ import annotations

import math
import string
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from auv_sil.config import ConfigError, load_config_text
from auv_sil.policy_file import Policy, PolicyFileError
from autopilot_bridge.features import state_names
from autopilot_bridge.paths import Polyline, Sinusoid, StraightLine, make_path

ROVER_MODES = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOOP", 6: "FOLLOW",
               7: "SIMPLE", 8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL",
               15: "GUIDED"}
"""ArduRover's mode numbers (Rover's mode.h); the script acts in one of them."""
HOLD_MODE = 4
GROUND_STEERING = 26
"""SERVOn_FUNCTION of a rover's steering output (SRV_Channel::k_steering)."""


@dataclass(frozen=True)
class LuaOptions:
    """What the team chooses for the script (the policy's own settings come from its config)."""

    corridor_m: float = 20.0
    """|d| above this: the policy lets go of the rudder (as envelope.corridor_m)."""
    course_error_deg: float = 90.0
    """|wrap(c_d - c)| above this: the policy lets go of the rudder."""
    hold_s: float = 3.0
    """Seconds continuously inside the envelope before the policy steers again after a takeover."""
    fallback: str = "firmware"
    """Outside the envelope: "firmware" (stop overriding the servo: the mode's own steering takes
    over within override_ms) or "stop" (centre the rudder and switch to HOLD)."""
    mode: int = 10
    """The ArduRover mode the policy steers in (10 = AUTO: the firmware drives the throttle and,
    as the fallback, steers its own mission along the same path). In any other mode, or disarmed,
    the script only watches."""
    servo_function: int = GROUND_STEERING
    """SERVOn_FUNCTION of the output the script drives (26 = GroundSteering)."""
    override_ms: int | None = None
    """How long each PWM the script sets holds (set_output_pwm_chan_timeout): when the script
    stops (fallback, error, script killed) the firmware has the servo back this long after the
    last command. None: three control periods."""
    name: str = "RLP"
    """Prefix of the script's messages (gcs:send_text)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.corridor_m) and self.corridor_m > 0):
            raise ValueError(f"corridor_m must be > 0, got {self.corridor_m}")
        if not 0 < self.course_error_deg <= 180:
            raise ValueError(f"course_error_deg must be in (0, 180], got {self.course_error_deg}")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ValueError(f"hold_s must be >= 0, got {self.hold_s}")
        if self.fallback not in ("firmware", "stop"):
            raise ValueError(f"fallback must be firmware or stop, got {self.fallback!r}")
        if self.mode not in ROVER_MODES or self.mode == HOLD_MODE:
            raise ValueError(f"mode must be an ArduRover mode other than HOLD "
                             f"({', '.join(f'{k} {v}' for k, v in ROVER_MODES.items() if k != HOLD_MODE)}), "
                             f"got {self.mode}")
        if not 1 <= self.servo_function <= 200:
            raise ValueError(f"servo_function must be a SERVOn_FUNCTION, got {self.servo_function}")
        if self.override_ms is not None and not 50 <= self.override_ms <= 10000:
            raise ValueError(f"override_ms must be in [50, 10000], got {self.override_ms}")
        if not (self.name.isascii() and self.name.isalnum() and len(self.name) <= 8):
            raise ValueError(f"name must be 1-8 ASCII letters or digits, got {self.name!r}")


# ----------------------------------------------------------------------------- numbers as Lua text
def _num(value: float) -> str:
    """A float as a Lua literal that reads back as the same double (repr: shortest round trip)."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"non-finite constant {value!r}")
    text = repr(value)
    return text if any(c in text for c in ".e") else text + ".0"


def _weight(value: np.float32) -> str:
    """A float32 weight with enough digits to read back as the same float32 (%.9g)."""
    return "%.9g" % float(value)


def _lua_string(text: str) -> str:
    """A short Lua string literal (ASCII, quotes and backslashes escaped)."""
    safe = text.encode("ascii", "replace").decode().replace("\\", "\\\\").replace('"', '\\"')
    return '"' + "".join(c if c.isprintable() else "?" for c in safe) + '"'


def _comment(text: str) -> str:
    """One line of text safe inside a Lua line comment."""
    return "".join(c if c.isprintable() and c.isascii() else "?" for c in str(text))


def _f32_exact(value: float) -> str:
    """The float32 nearest `value`, written as the double that equals it exactly."""
    return _num(float(np.float32(value)))


# ----------------------------------------------------------------------------- the script
def lua_script(policy: Policy, options: LuaOptions | None = None) -> str:
    """The ArduPilot Lua 5.3 script that flies `policy` (see the module doc and docs/lua-policy.md)."""
    options = options or LuaOptions()
    if not policy.config_yaml.strip():
        raise PolicyFileError("the policy carries no config: the script needs its path, guidance and "
                              "safety settings (export it from a run directory)")
    try:
        cfg = load_config_text(policy.config_yaml, "<policy>")
    except ConfigError as err:
        raise PolicyFileError(f"the config the policy carries does not load: {err}") from None
    if policy.task != cfg.path.task:
        raise PolicyFileError(f"the policy is for task {policy.task!r}, its config's path.task is {cfg.path.task!r}")
    expected = tuple(state_names(policy.task, policy.extended_state))
    if tuple(policy.state_names) != expected:
        raise PolicyFileError(f"state_names {list(policy.state_names)} are not the state this code builds "
                              f"for {policy.task} (extended {policy.extended_state}): {list(expected)}")
    period_ms = round(cfg.link.control_period_s * 1000)
    override_ms = options.override_ms if options.override_ms is not None else 3 * period_ms
    path = make_path(cfg.path)
    g, safety, profile = cfg.guidance, cfg.safety, cfg.profile
    layer_sizes = [policy.params[0][0].shape[0]] + [W.shape[1] for W, _ in policy.params]
    values = {
        "header": _header(policy, cfg, options, layer_sizes, period_ms),
        "name": _lua_string(options.name),
        "corridor_m": _num(options.corridor_m),
        "course_error_deg": _num(options.course_error_deg),
        "hold_s": _num(options.hold_s),
        "fallback": _lua_string(options.fallback),
        "mode": str(options.mode),
        "mode_name": ROVER_MODES[options.mode],
        "servo_function": str(options.servo_function),
        "override_ms": str(override_ms),
        "period_ms": str(period_ms),
        "period_s": _num(period_ms / 1000.0),
        "max_rudder_rad": _num(math.radians(safety.max_rudder_deg)),
        "max_rate_rad_s": _num(math.radians(safety.max_rudder_rate_deg_s)),
        "max_rudder_deg": f"{safety.max_rudder_deg:g}",
        "max_rate_deg_s": f"{safety.max_rudder_rate_deg_s:g}",
        "full_deflection_rad": _num(math.radians(profile.full_deflection_deg)),
        "full_deflection_deg": f"{profile.full_deflection_deg:g}",
        "profile_reversed": "true" if profile.reversed else "false",
        "pwm_min": str(profile.pwm_min), "pwm_trim": str(profile.pwm_trim), "pwm_max": str(profile.pwm_max),
        "lookahead": _num(g.lookahead_m),
        "integral": "true" if g.integral else "false",
        "integral_gain": _num(g.integral_gain),
        "nearest": "true" if g.reference_point == "nearest" else "false",
        "reference_point": g.reference_point,
        "course_from_heading": "true" if g.course_source == "heading" else "false",
        "course_source": g.course_source,
        "min_speed": _num(g.min_speed_for_course_m_s),
        "path_code": _path_code(path),
        "state_code": _state_code(policy.task, policy.extended_state),
        "network": _network_code(policy),
    }
    return string.Template(_TEMPLATE).substitute(values)


def write_script(policy: Policy, path: FilePath | str, options: LuaOptions | None = None) -> int:
    """Write the script of `policy` to `path` (atomically); returns the bytes written."""
    data = lua_script(policy, options).encode("ascii")
    path = FilePath(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return len(data)


def instruction_estimate(policy: Policy) -> int:
    """An upper bound of the Lua VM instructions the script needs in one go, which
    SCR_VM_I_COUNT must exceed: the larger of loading (~7.5 per weight read from its row
    string) and one update (~4.5 per multiply-add of the network plus the guidance, where the
    sinusoid's nearest-point search is the dearest). tests/test_lua_policy.py measures both."""
    macs = sum(W.shape[0] * W.shape[1] for W, _ in policy.params)
    weights = macs + sum(W.shape[1] for W, _ in policy.params)
    update = 8 * macs + 8000
    load = 8 * weights + 5000
    return max(update, load)


def _header(policy: Policy, cfg: Any, options: LuaOptions, layer_sizes: list[int], period_ms: int) -> str:
    prov = policy.provenance or {}
    lines = [
        "auv-sil RL policy for ArduRover: generated by `auv-sil export --lua` from a policy file.",
        "Do not edit by hand: regenerate it from the policy file (docs/lua-policy.md).",
        "",
        f"policy source:  {_comment(prov.get('source', '?'))}",
        f"episode:        {_comment(prov.get('episode', '?'))}   agent: {_comment(prov.get('agent', '?'))}"
        f"   seed: {_comment(prov.get('seed', '?'))}",
        f"commit:         {_comment(prov.get('commit', '?') or '?')}",
        f"config sha256:  {_comment(prov.get('config_sha256', '?'))}",
    ]
    evaluation = prov.get("evaluation")
    if isinstance(evaluation, dict):
        lines.append("evaluation:     " + _comment(", ".join(f"{k}={v}" for k, v in evaluation.items())))
    lines += [
        f"task:           {policy.task}, state [{', '.join(policy.state_names)}]"
        f"{' x input_scale' if policy.input_scale is not None else ''}",
        f"network:        {' -> '.join(str(n) for n in layer_sizes)} (ReLU between layers), greedy action",
        f"rudder actions: {', '.join(f'{a:g}' for a in policy.rudder_actions_deg)} deg",
        f"runs every {period_ms} ms (link.control_period_s) in mode {options.mode} ({ROVER_MODES[options.mode]}), armed",
        "",
        "Needs: SCR_ENABLE=1; SCR_VM_I_COUNT >= "
        f"{instruction_estimate(policy)} (Lua instructions of one update, estimated);",
        "SCR_HEAP_SIZE with room for the weights (docs/lua-policy.md); a SERVOn_FUNCTION="
        f"{options.servo_function} output.",
    ]
    return "\n".join("-- " + line if line else "--" for line in lines)


def _path_code(path: Any) -> str:
    """Lua for the policy's path: paper_point, nearest_point, frame_course, finished."""
    if isinstance(path, StraightLine):
        return string.Template(_LINE).substitute(
            start_n=_num(path.start[0]), start_e=_num(path.start[1]), course=_num(path.base_course),
            cos=_num(path._cos), sin=_num(path._sin), length=_num(path.length))
    if isinstance(path, Sinusoid):
        return string.Template(_SINUSOID).substitute(
            start_n=_num(path.start[0]), start_e=_num(path.start[1]), course=_num(path.base_course),
            cos=_num(math.cos(path.base_course)), sin=_num(math.sin(path.base_course)),
            amplitude=_num(path.amplitude), wavelength=_num(path.wavelength), w=_num(path._w),
            length=_num(path.length))
    if isinstance(path, Polyline):
        legs = ",\n".join("  {" + ", ".join(_num(v) for v in leg) + "}" for leg in path._legs)
        return string.Template(_POLYLINE).substitute(legs=legs, length=_num(path.length), n=len(path._legs))
    raise PolicyFileError(f"no Lua for a path of type {type(path).__name__}")


def _state_code(task: str, extended: bool) -> str:
    if task == "sinusoid":
        values = ["p.d", "wrap(course - frame)", "p.slope", "wrap(desired - frame)"]
    else:  # line, waypoints
        values = ["p.d", "wrap(course - frame)"]
    if extended:
        values += ["yaw_rate", "rudder"]
    return ", ".join(values)


def _network_code(policy: Policy) -> str:
    """The layers as Lua tables: W as rows (one per input, `out` weights each), b; input scale."""
    parts = []
    if policy.input_scale is None:
        parts.append("local INPUT_SCALE = nil")
    else:
        parts.append("local INPUT_SCALE = {" + ", ".join(_f32_exact(v) for v in policy.input_scale) + "}")
    parts.append("local ACTIONS_RAD = {" + ", ".join(_num(math.radians(a)) for a in policy.rudder_actions_deg) + "}")
    rule = policy.greedy_rule
    parts.append(f"-- the greedy rule: {rule} (auv_sil/greedy.py)")
    parts.append(f"local HYSTERESIS = {_num(rule.hysteresis)}  -- 0: no hysteresis")
    parts.append(f"local BLEND_TEMPERATURE = {_num(rule.temperature)}  -- 0: one action's angle, no blend")
    parts.append(f"local LOWPASS = {_num(rule.lowpass)}  -- the new angle's weight in the command (1: no filter)")
    # Each row is a string of numbers read into a table at load: ~250 KB of heap at the peak of
    # loading a 64 x 64 network, where ~5,000 numeric literals cost ~550 KB (Lua 5.3's parser keeps
    # every constant of the chunk in one hash table while it compiles).
    parts.append("local function row(text)")
    parts.append("  local r = {}")
    parts.append('  for v in string.gmatch(text, "%S+") do r[#r + 1] = tonumber(v) end')
    parts.append("  return r")
    parts.append("end")
    parts.append("local LAYERS = {")
    for i, (W, b) in enumerate(policy.params):
        parts.append(f"  {{ -- layer {i + 1}: {W.shape[0]} -> {W.shape[1]}; W: one row of {W.shape[1]} per input")
        parts.append("    W = {")
        for row in np.asarray(W, np.float32):
            parts.append('      row"' + " ".join(_weight(v) for v in row) + '",')
        parts.append("    },")
        parts.append('    b = row"' + " ".join(_weight(v) for v in np.asarray(b, np.float32)) + '",')
        parts.append("  },")
    parts.append("}")
    return "\n".join(parts)


_LINE = """\
-- The paper's straight line: from START along COURSE for LENGTH m (autopilot_bridge/paths.py StraightLine).
local START_N, START_E, COURSE, LENGTH = ${start_n}, ${start_e}, ${course}, ${length}
local COS, SIN = ${cos}, ${sin}

local function paper_point(n, e)
  local x, y = to_frame(n - START_N, e - START_E, COURSE)
  return {north = START_N + x * COS, east = START_E + x * SIN, tangent = COURSE, slope = 0.0,
          along = x, d = y}
end
local nearest_point = paper_point  -- the foot of the perpendicular is also the nearest point
local function frame_course(p) return COURSE end
local function finished(n, e) return (to_frame(n - START_N, e - START_E, COURSE)) >= LENGTH end
"""

_SINUSOID = """\
-- The paper's sinusoid y = A sin(W x) in the path frame from START along COURSE, x in [0, LENGTH]
-- (autopilot_bridge/paths.py Sinusoid; wavelength ${wavelength} m).
local START_N, START_E, COURSE, LENGTH = ${start_n}, ${start_e}, ${course}, ${length}
local COS, SIN = ${cos}, ${sin}
local A, W, WAVELENGTH = ${amplitude}, ${w}, ${wavelength}

local function curve_y(x) return A * math.sin(W * x) end
local function curve_slope(x) return A * W * math.cos(W * x) end

local function point_at(x, d)
  local k = curve_slope(x)
  local dn, de = from_frame(x, curve_y(x), COURSE)
  return {north = START_N + dn, east = START_E + de, tangent = wrap(COURSE + math.atan(k)),
          slope = k, along = x, d = d}
end

local function paper_point(n, e)
  local x, y = to_frame(n - START_N, e - START_E, COURSE)
  return point_at(x, y - curve_y(x))
end

local function dist2(x, xa, ya)
  local dy = curve_y(x) - ya
  return (x - xa) * (x - xa) + dy * dy
end

-- Local minima of the squared distance sampled on [xa - r, xa + r]; the best three, best first.
local function coarse_minima(xa, ya, r, h)
  local steps = math.min(128, math.max(2, math.ceil(2.0 * r / h)))
  local xs, d2 = {}, {}
  for i = 0, steps do
    xs[i] = xa - r + 2.0 * r * i / steps
    d2[i] = dist2(xs[i], xa, ya)
  end
  local best = {}  -- indices, kept sorted by d2 (stable: ties stay in x order, as Python's sort)
  for i = 1, steps - 1 do
    if d2[i] <= d2[i - 1] and d2[i] <= d2[i + 1] then
      local at = #best + 1
      while at > 1 and d2[best[at - 1]] > d2[i] do at = at - 1 end
      table.insert(best, at, i)
    end
  end
  local out = {}
  for j = 1, math.min(3, #best) do out[j] = xs[best[j]] end
  return out
end

-- Root of g = d(dist^2)/dx / 2 in [x0 - hw, x0 + hw]: Newton, bisecting when Newton leaves the
-- bracket or the curvature is not positive.
local function refine(xa, ya, x0, hw)
  local function g_and_h(x)
    local s, c = math.sin(W * x), math.cos(W * x)
    local f, f1 = A * s - ya, A * W * c
    return (x - xa) + f * f1, 1.0 + f1 * f1 - f * A * W * W * s
  end
  local lo, hi = x0 - hw, x0 + hw
  if g_and_h(lo) > 0.0 or g_and_h(hi) < 0.0 then return x0 end
  local x = x0
  for _ = 1, 40 do
    local g, h = g_and_h(x)
    if g == 0.0 then return x end
    if g < 0.0 then lo = x else hi = x end
    local x_new
    if h > 0.0 then x_new = x - g / h else x_new = lo - 1.0 end
    if not (lo < x_new and x_new < hi) then x_new = 0.5 * (lo + hi) end
    if math.abs(x_new - x) < 1e-10 then return x_new end
    x = x_new
  end
  return x
end

local function nearest_point(n, e)
  local xa, ya = to_frame(n - START_N, e - START_E, COURSE)
  local d_paper = math.abs(ya - curve_y(xa))
  if d_paper == 0.0 then return point_at(xa, 0.0) end
  local h = WAVELENGTH / 32.0
  local best_x, best = xa, d_paper * d_paper
  for _, x0 in ipairs(coarse_minima(xa, ya, d_paper, h)) do
    local x = refine(xa, ya, x0, h)
    local d2 = dist2(x, xa, ya)
    if d2 < best then best_x, best = x, d2 end
  end
  local dx, dy = xa - best_x, ya - curve_y(best_x)
  local cross = dy - curve_slope(best_x) * dx
  local d = math.sqrt(dx * dx + dy * dy)
  if cross < 0 or (cross == 0 and 1 / cross < 0) then d = -d end  -- copysign(d, cross)
  return point_at(best_x, d)
end

local function frame_course(p) return COURSE end
local function finished(n, e) return (to_frame(n - START_N, e - START_E, COURSE)) >= LENGTH end
"""

_POLYLINE = """\
-- Straight legs through the waypoints, end legs extended (autopilot_bridge/paths.py Polyline).
-- Each leg: {start north, start east, unit north, unit east, length, arc length at start, course}.
local LEGS = {
${legs}
}
local LENGTH = ${length}

local function nearest_point(n, e)
  local best_d2, best_i, best_t, best_rn, best_re
  for i = 1, ${n} do
    local leg = LEGS[i]
    local dn, de = n - leg[1], e - leg[2]
    local t = dn * leg[3] + de * leg[4]
    if i > 1 and t < 0.0 then t = 0.0 end
    if i < ${n} and t > leg[5] then t = leg[5] end
    local rn, re = dn - t * leg[3], de - t * leg[4]
    local d2 = rn * rn + re * re
    if best_d2 == nil or d2 <= best_d2 then  -- ties go to the later leg
      best_d2, best_i, best_t, best_rn, best_re = d2, i, t, rn, re
    end
  end
  local leg = LEGS[best_i]
  local d = math.sqrt(best_d2)
  local side = leg[3] * best_re - leg[4] * best_rn  -- > 0: to starboard
  if side < 0 or (side == 0 and 1 / side < 0) then d = -d end
  return {north = leg[1] + best_t * leg[3], east = leg[2] + best_t * leg[4], tangent = leg[7],
          slope = 0.0, along = leg[6] + best_t, d = d}
end
local paper_point = nearest_point
local function frame_course(p) return p.tangent end
local function finished(n, e) return nearest_point(n, e).along >= LENGTH end
"""


_TEMPLATE = r"""${header}

-- ============================================================ parameters the team may change
-- (regenerate with `auv-sil export --lua` options rather than editing: see docs/lua-policy.md)
local NAME = ${name}                    -- prefix of the messages to the GCS
local CORRIDOR_M = ${corridor_m}             -- |d| above this: the policy lets go
local COURSE_ERROR_RAD = math.rad(${course_error_deg})  -- |c_d - c| above this: the policy lets go
local HOLD_S = ${hold_s}                 -- s inside the envelope before the policy steers again
local FALLBACK = ${fallback}            -- "firmware": the mode's own steering; "stop": centre, HOLD
local MODE = ${mode}                       -- ${mode_name}: the mode the policy steers in
local MODE_HOLD = 4
local SERVO_FUNCTION = ${servo_function}            -- the output driven (26 = GroundSteering)
local OVERRIDE_MS = ${override_ms}              -- each PWM holds this long: the firmware's again after it

-- ============================================================ from the policy's config
-- (what the policy learned with: changing these changes what it sees)
local PERIOD_MS = ${period_ms}               -- link.control_period_s
local PERIOD_S = ${period_s}
local MAX_RUDDER = ${max_rudder_rad}  -- safety.max_rudder_deg = ${max_rudder_deg}, rad
local MAX_RATE = ${max_rate_rad_s}    -- safety.max_rudder_rate_deg_s = ${max_rate_deg_s}, rad/s
local FULL_DEFLECTION = ${full_deflection_rad}  -- profile.full_deflection_deg = ${full_deflection_deg}: PWM max
local PROFILE_REVERSED = ${profile_reversed}    -- profile.reversed
local PWM_MIN, PWM_TRIM, PWM_MAX = ${pwm_min}, ${pwm_trim}, ${pwm_max}  -- if SERVOn_MIN/TRIM/MAX are not readable
local LOOKAHEAD = ${lookahead}            -- guidance.lookahead_m (the paper's L)
local INTEGRAL, KAPPA = ${integral}, ${integral_gain}  -- guidance.integral, integral_gain (ILOS)
local NEAREST = ${nearest}              -- guidance.reference_point = ${reference_point}
local COURSE_FROM_HEADING = ${course_from_heading}  -- guidance.course_source = ${course_source}
local MIN_SPEED = ${min_speed}            -- guidance.min_speed_for_course_m_s

-- ============================================================ geometry (autopilot_bridge/geometry.py)
local PI, TAU = math.pi, 2.0 * math.pi

-- angle wrapped to (-pi, pi]; fmod is exact, so this equals Python's math.remainder form
local function wrap(a)
  local r = math.fmod(a, TAU)
  if r > PI then r = r - TAU elseif r <= -PI then r = r + TAU end
  return r
end

local function course_of(dn, de) return wrap(math.atan(de, dn)) end

local function to_frame(dn, de, course)
  local c, s = math.cos(course), math.sin(course)
  return dn * c + de * s, -dn * s + de * c
end

local function from_frame(x, y, course)
  local c, s = math.cos(course), math.sin(course)
  return x * c - y * s, x * s + y * c
end

-- the float32 nearest x: the Python state is a float32 array
local function f32(x) return (string.unpack("f", string.pack("f", x))) end

local function finite(x) return x == x and x ~= math.huge and x ~= -math.huge end

-- WGS-84 flat earth about an origin, as auv_sil/geodesy.py (the bridge's north/east)
local WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3
local function metres_per_radian(lat_deg)
  local s2 = math.sin(math.rad(lat_deg)) ^ 2
  local prime_vertical = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s2)
  local meridian = prime_vertical * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2)
  return meridian, prime_vertical * math.cos(math.rad(lat_deg))
end

-- ============================================================ the path (autopilot_bridge/paths.py)
${path_code}
-- ============================================================ guidance (autopilot_bridge/guidance.py)
local ilos_integral = 0.0

-- c_d and P for a vehicle at (n, e); dt (s) advances the ILOS integral
local function guidance(n, e, dt)
  local p
  if NEAREST then p = nearest_point(n, e) else p = paper_point(n, e) end
  local cos_t, sin_t = math.cos(p.tangent), math.sin(p.tangent)
  if not INTEGRAL then
    return course_of(p.north + LOOKAHEAD * cos_t - n, p.east + LOOKAHEAD * sin_t - e), p
  end
  local corr = KAPPA * ilos_integral
  local corrected = p.d + corr
  ilos_integral = ilos_integral + math.max(dt, 0.0) * LOOKAHEAD * p.d / (LOOKAHEAD * LOOKAHEAD + corrected * corrected)
  local s_n = p.north + LOOKAHEAD * cos_t + corr * sin_t
  local s_e = p.east + LOOKAHEAD * sin_t - corr * cos_t
  return course_of(s_n - n, s_e - e), p
end

-- c: course over ground, or the heading below MIN_SPEED (or when configured)
local function select_course(heading, vn, ve)
  if COURSE_FROM_HEADING or vn * vn + ve * ve < MIN_SPEED * MIN_SPEED then return heading end
  return course_of(vn, ve)
end

-- ============================================================ state (autopilot_bridge/features.py)
local function rl_state(p, course, desired, yaw_rate, rudder)
  local frame = frame_course(p)
  local s = {${state_code}}
  for i = 1, #s do s[i] = f32(s[i]) end
  return s
end

-- ============================================================ network (auv_sil/mlp.py, weights of the policy file)
${network}

for _, layer in ipairs(LAYERS) do layer.y = {} end  -- each layer's output, reused every step

-- Q-values of a state: x * INPUT_SCALE, then x W + b with ReLU between layers
local function q_values(state)
  local x = {}
  for i = 1, #state do
    if INPUT_SCALE then x[i] = f32(state[i] * INPUT_SCALE[i]) else x[i] = state[i] end
  end
  for l = 1, #LAYERS do
    local Wl, bl, y = LAYERS[l].W, LAYERS[l].b, LAYERS[l].y
    local out = #bl
    for j = 1, out do y[j] = 0.0 end
    for i = 1, #Wl do
      local xi = x[i]
      if xi ~= 0.0 then  -- after a ReLU many inputs are 0
        local row = Wl[i]
        for j = 1, out do y[j] = y[j] + xi * row[j] end
      end
    end
    for j = 1, out do
      local v = y[j] + bl[j]
      if l < #LAYERS and v < 0.0 then v = 0.0 end
      y[j] = v
    end
    x = y
  end
  return x
end

-- the greedy action: the first of the largest Q-values (numpy's argmax)
local function greedy(q)
  local best = 1
  for a = 2, #q do if q[a] > q[best] then best = a end end
  return best
end

-- the greedy action with hysteresis (auv_sil/greedy.py sticky_choice): the previous action
-- again unless the greedy one beats it by more than HYSTERESIS of the Q spread
local last_action = nil
local last_command = nil  -- the previous command, before the limits (the low-pass)
local function sticky(q, previous)
  local best = greedy(q)
  if previous == nil or HYSTERESIS <= 0 or previous == best then return best end
  local low = q[1]
  for a = 2, #q do if q[a] < low then low = q[a] end end
  if q[best] - q[previous] <= HYSTERESIS * (q[best] - low) then return previous end
  return best
end

-- the blended rudder (auv_sil/greedy.py blended_rudder_rad): the actions' angles weighted by
-- softmax(Q / (BLEND_TEMPERATURE x the Q spread)); the greedy angle when all Q-values are equal
local function blended(q, best)
  local low = q[1]
  for a = 2, #q do if q[a] < low then low = q[a] end end
  local spread = q[best] - low
  if not (spread > 0) then return ACTIONS_RAD[best] end
  local sum, total = 0.0, 0.0
  for a = 1, #q do
    local w = math.exp((q[a] - q[best]) / (BLEND_TEMPERATURE * spread))
    sum, total = sum + w * ACTIONS_RAD[a], total + w
  end
  return sum / total
end

-- ============================================================ rudder limits (autopilot_bridge/safety.py)
local last_rudder = 0.0

local function limit(angle, dt)
  if not finite(angle) then angle = 0.0 end
  local limited = math.max(-MAX_RUDDER, math.min(MAX_RUDDER, angle))
  local max_change = MAX_RATE * math.max(dt, 0.0)
  limited = math.max(last_rudder - max_change, math.min(last_rudder + max_change, limited))
  last_rudder = limited
  return limited
end

-- ============================================================ the servo (autopilot_bridge/profiles.py mapping)
-- angle -> -1..1 of FULL_DEFLECTION (PROFILE_REVERSED), then the output's SERVOn_MIN/TRIM/MAX and
-- SERVOn_REVERSED (a raw PWM override bypasses the output's own reversal, so it is applied here)
local servo_chan = nil     -- 0-based output channel of SERVO_FUNCTION
local servo = {low = PWM_MIN, trim = PWM_TRIM, high = PWM_MAX, reversed = false}

local function round_half_even(x)  -- Python's round()
  local f = math.floor(x)
  local r = x - f
  if r > 0.5 or (r == 0.5 and f % 2 == 1) then f = f + 1 end
  return math.tointeger(f) or f
end

local function find_servo()
  servo_chan = SRV_Channels:find_channel(SERVO_FUNCTION)
  if servo_chan == nil then return false end
  local n = servo_chan + 1
  local low, trim, high = param:get("SERVO" .. n .. "_MIN"), param:get("SERVO" .. n .. "_TRIM"), param:get("SERVO" .. n .. "_MAX")
  if low and trim and high and low <= trim and trim <= high and low < high then
    servo.low, servo.trim, servo.high = math.floor(low), math.floor(trim), math.floor(high)
  end
  servo.reversed = (param:get("SERVO" .. n .. "_REVERSED") or 0) ~= 0
  return true
end

local function pwm_of(angle)
  local v = math.max(-1.0, math.min(1.0, angle / FULL_DEFLECTION))
  if PROFILE_REVERSED then v = -v end
  if servo.reversed then v = -v end
  local span
  if v >= 0 then span = servo.high - servo.trim else span = servo.trim - servo.low end
  return round_half_even(servo.trim + v * span)
end

local function angle_of(pwm)  -- inverse of pwm_of (the servo's present angle)
  local v
  if pwm >= servo.trim then v = (pwm - servo.trim) / math.max(1, servo.high - servo.trim)
  else v = (pwm - servo.trim) / math.max(1, servo.trim - servo.low) end
  if servo.reversed then v = -v end
  if PROFILE_REVERSED then v = -v end
  return v * FULL_DEFLECTION
end

-- ============================================================ envelope and update loop
-- What the script did last, for logs and tests (a script's globals are its own in ArduPilot).
rlp_status = {active = false, steering = false, takeovers = {}, takeover_count = 0, errors = 0}
local status = rlp_status

local active = false       -- armed and in MODE: the script is at work
local steering = false     -- the policy has the rudder
local inside_since = nil   -- ms (uint32) since when the envelope holds again after a takeover
local last_ms = nil        -- time of the last guidance update
local first_command = true
local origin_n, origin_e = nil, nil
local said = nil

local function say(severity, text)
  if text ~= said then gcs:send_text(severity, NAME .. ": " .. text) end
  said = text
end

local function now_ms() return millis() end
local function ms_between(a, b) return (b - a):tofloat() end  -- uint32 difference, exact

-- The autopilot's own navigation: north, east (m about the EKF origin), vn, ve, yaw, yaw rate;
-- or nil and why not.
local function navigation()
  if not ahrs:healthy() then return nil, "AHRS unhealthy" end
  local here, origin = ahrs:get_location(), ahrs:get_origin()
  if here == nil or origin == nil then return nil, "no position" end
  local velocity = ahrs:get_velocity_NED()
  if velocity == nil then return nil, "no velocity" end
  local gyro = ahrs:get_gyro()
  local yaw
  if ahrs.get_yaw_rad then yaw = ahrs:get_yaw_rad() else yaw = ahrs:get_yaw() end
  local lat0, lon0 = origin:lat(), origin:lng()
  local m_lat, m_lon = metres_per_radian(lat0 * 1e-7)
  -- integer difference first: exact, even where Lua numbers are 32-bit
  local n = math.rad((here:lat() - lat0) * 1e-7) * m_lat
  local e = math.rad((here:lng() - lon0) * 1e-7) * m_lon
  local nav = {north = n, east = e, vn = velocity:x(), ve = velocity:y(), yaw = yaw,
               yaw_rate = gyro and gyro:z() or 0.0}
  for _, v in pairs(nav) do if not finite(v) then return nil, "non-finite navigation" end end
  return nav
end

-- Hand the rudder to the fallback (cause and text for the GCS).
local function let_go(cause, text)
  inside_since = nil
  if not steering then return end
  steering = false
  status.takeover_count = status.takeover_count + 1
  status.takeovers[cause] = (status.takeovers[cause] or 0) + 1
  if FALLBACK == "stop" then
    SRV_Channels:set_output_pwm_chan_timeout(servo_chan, servo.trim, OVERRIDE_MS)
    vehicle:set_mode(MODE_HOLD)
    say(4, "stop: " .. text)
  else
    say(4, "firmware steers: " .. text)  -- our last PWM lapses after OVERRIDE_MS
  end
end

-- The envelope: nil inside, else (cause, text).
local function outside(p, course, desired, n, e)
  if math.abs(p.d) > CORRIDOR_M then
    return "corridor", string.format("|d| %.1f m > %g", math.abs(p.d), CORRIDOR_M)
  end
  local err = math.abs(wrap(desired - course))
  if err > COURSE_ERROR_RAD then
    return "course_error", string.format("course err %.0f > %.0f deg", math.deg(err), math.deg(COURSE_ERROR_RAD))
  end
  if finished(n, e) then return "path_end", "past the end of the path" end
  return nil
end

local function begin()  -- armed and in MODE: a fresh start, like an episode's
  active, steering, inside_since, last_ms, first_command = true, true, nil, nil, true
  ilos_integral, last_action, last_command = 0.0, nil, nil
  local pwm = SRV_Channels:get_output_pwm(SERVO_FUNCTION)
  last_rudder = pwm and angle_of(pwm) or 0.0  -- the rate limit starts from where the rudder is
  say(6, "policy steers in ${mode_name}")
end

local function step()
  if servo_chan == nil and not find_servo() then
    say(3, "no SERVOn_FUNCTION=" .. SERVO_FUNCTION .. " output")
    return
  end
  if not arming:is_armed() or vehicle:get_mode() ~= MODE then
    if active then
      active, steering = false, false
      say(6, "idle (not armed in ${mode_name})")
    end
    status.active, status.steering = false, false
    return
  end
  if not active then begin() end
  local now = now_ms()
  local nav, why = navigation()
  if nav == nil then
    let_go("estimator", why)
    status.active, status.steering = true, steering
    return
  end
  local dt = 0.0
  if last_ms ~= nil then dt = ms_between(last_ms, now) / 1000.0 end
  last_ms = now
  local course = select_course(nav.yaw, nav.vn, nav.ve)
  local desired, p = guidance(nav.north, nav.east, dt)
  local state = rl_state(p, course, desired, nav.yaw_rate, last_rudder)
  status.state, status.d, status.course, status.desired = state, p.d, course, desired
  status.active = true
  for i = 1, #state do
    if not finite(state[i]) then let_go("estimator", "non-finite state"); status.steering = steering; return end
  end
  local cause, text = outside(p, course, desired, nav.north, nav.east)
  if cause then
    let_go(cause, text)
  elseif not steering then
    if inside_since == nil then inside_since = now end
    if ms_between(inside_since, now) >= HOLD_S * 1000.0 then
      steering, first_command, last_action, last_command = true, true, nil, nil
      local pwm = SRV_Channels:get_output_pwm(SERVO_FUNCTION)
      last_rudder = pwm and angle_of(pwm) or 0.0
      state = rl_state(p, course, desired, nav.yaw_rate, last_rudder)
      status.state = state
      say(6, string.format("policy steers again after %g s inside", HOLD_S))
    end
  end
  status.steering = steering
  if not steering then return end
  local q = q_values(state)
  local action = sticky(q, last_action)
  last_action = action
  local chosen = ACTIONS_RAD[action]
  if BLEND_TEMPERATURE > 0 then chosen = blended(q, greedy(q)) end
  if LOWPASS < 1 and last_command ~= nil then chosen = last_command + LOWPASS * (chosen - last_command) end
  last_command = chosen
  local rate_dt = dt
  if first_command then rate_dt = PERIOD_S end  -- as the bridge's first command of an episode
  first_command = false
  local rudder = limit(chosen, rate_dt)
  local pwm = pwm_of(rudder)
  SRV_Channels:set_output_pwm_chan_timeout(servo_chan, pwm, OVERRIDE_MS)
  status.q, status.action, status.rudder, status.pwm = q, action, rudder, pwm
end

-- A Lua error must not leave the rudder to a dead script: report it, let go, keep running.
local function update()
  local ok, err = pcall(step)
  if not ok then
    status.errors = status.errors + 1
    status.last_error = tostring(err)
    pcall(let_go, "error", "error: " .. tostring(err))
    if not steering then pcall(say, 3, "error: " .. tostring(err)) end
  end
  return update, PERIOD_MS
end

gcs:send_text(6, NAME .. ": loaded; steers in ${mode_name}, fallback " .. FALLBACK)
return update, PERIOD_MS
"""
