"""Horizontal-plane (surge, sway, yaw) dynamics of a REMUS 100-class AUV, with its rudder servo.

Sign convention (the one place it is written down): positions are local NED (north, east), the
heading psi is measured from north, clockwise, wrapped to (-pi, pi], the body frame is x forward,
y starboard, and the yaw rate r = d(psi)/dt. A POSITIVE RUDDER ANGLE TURNS THE VEHICLE TO
STARBOARD: it makes r positive and the heading increase, in every model. (Fossen's remus100 already
does so; Prestero's published rudder derivatives turn to port, so his rudder sign is flipped here.)

Three models, chosen by `VehicleConfig.model`:

- "fossen" (default): Fossen's remus100 numbers (Handbook of Marine Craft Hydrodynamics; MSS /
  PythonVehicleSimulator), restricted to the horizontal plane: spheroid rigid-body mass and Lamb
  added mass, rigid-body Coriolis (the added-mass Coriolis and Munk terms are zero, as in his
  model), linear damping from time constants (surge/sway 20 s scaled by exp(-3 U_r), yaw 1 s),
  axial drag Cd = 0.42 on pi b^2, strip-theory cross-flow drag (Cd_2D = 1.2, integrated in closed
  form over the hull instead of 20 strips) and a rudder lift Y = -1/2 rho U_r^2 A CL delta acting
  at x_r = -L/2, with its induced drag.
- "prestero": Prestero's 2001 nonlinear coefficients (MIT/WHOI thesis). Straight running is
  unstable in yaw at cruise speed (his Munk moment outweighs the fin lift), exactly as published:
  with zero rudder a perturbed vehicle drifts into a turn; a heading controller holds it.
- "nomoto": first-order Nomoto yaw, r_dot = (K delta - r) / T, surge at cruise speed through the
  water, no sway. Cheap, and what the paper's controller "sees" to first order.

The propeller gives a constant thrust equal to the hull's drag at cruise speed through the water,
so a straight run settles at `cruise_speed` and the vehicle slows in turns (rudder drag,
centripetal terms). When a shaft speed is commanded (`advance(..., shaft_command_rpm=...)`: the
firmware's throttle servo), the shaft follows it with a first-order lag and the thrust goes as
n|n| (Prestero's X_prop), scaled so that `propeller_cruise_rpm` gives that cruise thrust: the
thrust ratio k = (n/n_cruise)|n/n_cruise| multiplies it (k = 1 is the constant propeller, exactly);
the nomoto model's speed through the water goes as n. The ocean current enters through the velocity relative to the water, (u_r,
v_r) = (u, v) - (u_c, v_c), as in Fossen: for a current that is constant in NED the body-frame
current turns with the vehicle, d(u_c)/dt = r v_c, d(v_c)/dt = -r u_c. The state holds the
velocity over ground.

Integration: classic RK4 on a fixed internal step (`integration_step_s`) with the rudder held over
each step; the servo (angle limit, first-order lag, slew-rate limit) is updated before each step.
Pure-Python floats: the state is six numbers, and numpy's per-call overhead would dominate.

Non-finite rudder commands (NaN, +-inf) never reach the state: `advance` treats them as neutral
(0 rad) and counts them in `Vehicle.non_finite_commands`. A non-finite or negative duration, or a
non-finite current, is a programming error and raises ValueError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:  # annotations only: keeps this module importable on its own
    from auv_sil.sections.vehicle import VehicleConfig

_TWO_PI = 2.0 * math.pi
RHO_WATER = 1026.0
"""Sea-water density, kg/m^3 (Fossen's remus100)."""

Derivative = Callable[[float, float, float, float, float, float, float, float], tuple]
"""(psi, u, v, r, delta, current_north, current_east, thrust_ratio) -> (dN, dE, dpsi, du, dv, dr)."""


def wrap_angle(a: float) -> float:
    """Wrap an angle in radians to (-pi, pi]. A non-finite input gives NaN."""
    if not math.isfinite(a):
        return math.nan
    w = math.remainder(a, _TWO_PI)  # in [-pi, pi]
    return w + _TWO_PI if w <= -math.pi else w


@dataclass
class VehicleState:
    """The true state of the vehicle (ground truth)."""

    north: float
    """m, local NED."""
    east: float
    """m, local NED."""
    heading: float
    """rad, from north clockwise, wrapped to (-pi, pi]."""
    surge: float
    """m/s, body x (forward), over ground."""
    sway: float
    """m/s, body y (starboard), over ground."""
    yaw_rate: float
    """rad/s, positive turning to starboard."""
    rudder_angle: float
    """rad, actual servo angle (positive turns to starboard)."""


# --------------------------------------------------------------------------------------------
# Fossen's remus100, horizontal plane
# --------------------------------------------------------------------------------------------


def _spheroid_added_mass(m: float, izz: float, a: float, b: float) -> tuple[float, float, float]:
    """Lamb's k-factors for a prolate spheroid with semi-axes a > b: (A11, A22, A66)."""
    e = math.sqrt(1.0 - (b / a) ** 2)
    log_term = math.log((1.0 + e) / (1.0 - e))
    alpha0 = 2.0 * (1.0 - e * e) / e**3 * (0.5 * log_term - e)
    beta0 = 1.0 / (e * e) - (1.0 - e * e) / (2.0 * e**3) * log_term
    k1 = alpha0 / (2.0 - alpha0)
    k2 = beta0 / (2.0 - beta0)
    k_prime = e**4 * (beta0 - alpha0) / ((2.0 - e * e) * (2.0 * e * e - (2.0 - e * e) * (beta0 - alpha0)))
    return m * k1, m * k2, k_prime * izz


def _fossen_model(cruise_speed: float) -> Derivative:
    """Fossen's remus100 in surge, sway and yaw (m = 31.03 kg, M22 = 60.5 kg, M66 = 7.45 kg m^2)."""
    length, diameter = 1.6, 0.19
    a, b = length / 2.0, diameter / 2.0
    m = 4.0 / 3.0 * math.pi * RHO_WATER * a * b * b  # 31.03 kg, neutrally buoyant spheroid
    izz = m / 5.0 * (a * a + b * b)  # 4.03 kg m^2
    a11, a22, a66 = _spheroid_added_mass(m, izz, a, b)  # 0.84 kg, 29.44 kg, 3.43 kg m^2
    m11, m22, m66 = m + a11, m + a22, izz + a66
    d11, d22, d66 = m11 / 20.0, m22 / 20.0, m66 / 1.0  # time constants 20 s, 20 s, 1 s
    drag = 0.5 * RHO_WATER * 0.42 * math.pi * b * b  # axial drag, N/(m/s)^2
    rudder = 0.5 * RHO_WATER * 0.0133 * 0.5  # 1/2 rho A_r CL_delta
    x_rudder = -a
    cross = 0.5 * RHO_WATER * diameter * 1.2  # strip cross-flow, per (m/s)^2 per m of hull
    a2, a3, a4 = a * a, a**3, a**4
    inv_m11, inv_m22, inv_m66 = 1.0 / m11, 1.0 / m22, 1.0 / m66
    # Constant thrust: drag plus linear damping at cruise speed on a straight run.
    thrust = drag * cruise_speed**2 + d11 * math.exp(-3.0 * cruise_speed) * cruise_speed

    def crossflow(vr: float, r: float) -> tuple[float, float]:
        """Y = -c int w|w| dx, N = -c int x w|w| dx over x in [-a, a], w = v_r + x r (exact)."""
        if r == 0.0:
            return -cross * 2.0 * a * vr * abs(vr), 0.0
        x0 = -vr / r  # where the local cross-flow changes sign
        if x0 <= -a or x0 >= a:
            s = 1.0 if vr > 0.0 else -1.0
            p = 2.0 * a * vr * vr + 2.0 / 3.0 * r * r * a3  # int w^2 dx
            q = 4.0 / 3.0 * vr * r * a3  # int x w^2 dx
            return -cross * s * p, -cross * s * q
        s = 1.0 if vr - r * a > 0.0 else -1.0  # sign of w on [-a, x0]
        x02, x03 = x0 * x0, x0**3
        vv, vr2, rr = vr * vr, 2.0 * vr * r, r * r
        p_lo = vv * (x0 + a) + 0.5 * vr2 * (x02 - a2) + rr * (x03 + a3) / 3.0
        p_hi = vv * (a - x0) + 0.5 * vr2 * (a2 - x02) + rr * (a3 - x03) / 3.0
        q_lo = 0.5 * vv * (x02 - a2) + vr2 * (x03 + a3) / 3.0 + 0.25 * rr * (x02 * x02 - a4)
        q_hi = 0.5 * vv * (a2 - x02) + vr2 * (a3 - x03) / 3.0 + 0.25 * rr * (a4 - x02 * x02)
        return -cross * s * (p_lo - p_hi), -cross * s * (q_lo - q_hi)

    def derivative(psi, u, v, r, delta, cn, ce, k):
        c, s = math.cos(psi), math.sin(psi)
        uc = cn * c + ce * s
        vc = ce * c - cn * s
        ur, vr = u - uc, v - vc
        ur2 = ur * ur + vr * vr
        speed_r = math.sqrt(ur2)
        fade = math.exp(-3.0 * speed_r)  # linear damping vanishes at speed
        lift = rudder * ur2
        y_rudder = -lift * delta
        y_cross, n_cross = crossflow(vr, r)
        x_force = thrust * k - drag * speed_r * ur - lift * delta * delta + m * vr * r - d11 * fade * ur
        y_force = y_rudder + y_cross - m * ur * r - d22 * fade * vr
        n_moment = x_rudder * y_rudder + n_cross - d66 * r
        return (
            u * c - v * s,
            u * s + v * c,
            r,
            x_force * inv_m11 + r * vc,
            y_force * inv_m22 - r * uc,
            n_moment * inv_m66,
        )

    return derivative


# --------------------------------------------------------------------------------------------
# Prestero 2001
# --------------------------------------------------------------------------------------------


def _prestero_model(cruise_speed: float) -> Derivative:
    """Prestero's nonlinear REMUS coefficients, rudder sign flipped to turn to starboard."""
    m, izz = 30.48, 3.45
    x_udot, y_vdot, y_rdot, n_vdot, n_rdot = -0.93, -35.5, 1.93, 1.93, -4.88
    x_uu, x_vr, x_rr = -1.62, 35.5, -1.93
    y_vv, y_rr, y_uv, y_ur, y_uudr = -1310.0, 0.632, -28.6, 5.22, 9.64
    n_vv, n_rr, n_uv, n_ur, n_uudr = -3.18, -94.0, -24.0, -2.00, -6.15
    y_delta, n_delta = -y_uudr, -n_uudr  # his positive rudder turns to port; ours to starboard
    inv_m11 = 1.0 / (m - x_udot)
    # Sway-yaw mass matrix [[m - Y_vdot, -Y_rdot], [-N_vdot, Izz - N_rdot]] and its inverse.
    m22, m26, m62, m66 = m - y_vdot, -y_rdot, -n_vdot, izz - n_rdot
    det = m22 * m66 - m26 * m62
    i22, i26, i62, i66 = m66 / det, -m26 / det, -m62 / det, m22 / det
    thrust = -x_uu * cruise_speed**2

    def derivative(psi, u, v, r, delta, cn, ce, k):
        c, s = math.cos(psi), math.sin(psi)
        uc = cn * c + ce * s
        vc = ce * c - cn * s
        ur, vr = u - uc, v - vc
        uu_delta = ur * ur * delta
        vabs, rabs = abs(vr), abs(r)
        x_force = thrust * k + x_uu * ur * abs(ur) + (x_vr + m) * vr * r + x_rr * r * r
        y_force = (y_vv * vr * vabs + y_rr * r * rabs + y_uv * ur * vr + (y_ur - m) * ur * r
                   + y_delta * uu_delta)
        n_moment = n_vv * vr * vabs + n_rr * r * rabs + n_uv * ur * vr + n_ur * ur * r + n_delta * uu_delta
        return (
            u * c - v * s,
            u * s + v * c,
            r,
            x_force * inv_m11 + r * vc,
            i22 * y_force + i26 * n_moment - r * uc,
            i62 * y_force + i66 * n_moment,
        )

    return derivative


# --------------------------------------------------------------------------------------------
# First-order Nomoto
# --------------------------------------------------------------------------------------------


def _nomoto_model(cruise_speed: float, gain: float, time_constant: float) -> Derivative:
    """r_dot = (K delta - r) / T; surge = cruise speed through the water, no sway."""
    inv_t = 1.0 / time_constant

    def derivative(psi, u, v, r, delta, cn, ce, k):
        c, s = math.cos(psi), math.sin(psi)
        # The velocity over ground is the water-relative (speed, 0) plus the current; u and v
        # are outputs here, set after each step, so their derivative is unused (zero).
        speed = cruise_speed * _shaft_ratio(k)
        return (speed * c + cn, speed * s + ce, r, 0.0, 0.0, (gain * delta - r) * inv_t)

    return derivative


def _shaft_ratio(thrust_ratio: float) -> float:
    """n / n_cruise from k = (n/n_cruise)|n/n_cruise| (exactly 1.0 for k = 1.0)."""
    return math.copysign(math.sqrt(abs(thrust_ratio)), thrust_ratio)


def _lag_factor(step_s: float, time_constant_s: float) -> float:
    """Fraction of the gap a first-order lag closes in one step (exact; 1 with no lag)."""
    return 1.0 - math.exp(-step_s / time_constant_s) if time_constant_s > 0 else 1.0


# --------------------------------------------------------------------------------------------
# The vehicle: model + rudder servo + propeller shaft + integrator
# --------------------------------------------------------------------------------------------


class Vehicle:
    """One AUV: call `reset` to place it, then `advance` it by control periods."""

    def __init__(self, cfg: VehicleConfig):
        self.cfg = cfg
        self.model = cfg.model
        self._step = cfg.integration_step_s
        self._limit = math.radians(cfg.rudder_limit_deg)
        self._max_slew = math.radians(cfg.rudder_rate_limit_deg_s) * self._step
        self._lag = _lag_factor(self._step, cfg.rudder_time_constant_s)
        if cfg.model == "fossen":
            self._derivative = _fossen_model(cfg.cruise_speed)
        elif cfg.model == "prestero":
            self._derivative = _prestero_model(cfg.cruise_speed)
        elif cfg.model == "nomoto":
            self._derivative = _nomoto_model(cfg.cruise_speed, cfg.nomoto_gain, cfg.nomoto_time_constant_s)
        else:  # the config's Literal type already refuses this
            raise ValueError(f"unknown vehicle model {cfg.model!r}")
        self.non_finite_commands = 0
        """How many `advance` calls got a NaN/inf rudder command (treated as neutral)."""
        self.state = VehicleState(0.0, 0.0, 0.0, cfg.cruise_speed, 0.0, 0.0, 0.0)
        self.shaft_rpm = cfg.propeller_cruise_rpm
        """Propeller shaft speed, rpm (moves only when `advance` is given a shaft command)."""

    @property
    def rudder_limit_rad(self) -> float:
        """Mechanical rudder limit, +- rad."""
        return self._limit

    @property
    def velocity_ned(self) -> tuple[float, float]:
        """Velocity over ground (north, east), m/s."""
        st = self.state
        c, s = math.cos(st.heading), math.sin(st.heading)
        return (st.surge * c - st.sway * s, st.surge * s + st.sway * c)

    def reset(self, north: float, east: float, heading: float, speed: float) -> None:
        """Place the vehicle: surge = `speed` over ground, no sway, no yaw rate, rudder neutral.

        The nomoto model runs at cruise speed through the water from its first step on; `speed`
        only sets the state until then.
        """
        values = (north, east, heading, speed)
        if not all(math.isfinite(x) for x in values):
            raise ValueError(f"reset needs finite values, got {values}")
        self.state = VehicleState(float(north), float(east), wrap_angle(heading), float(speed), 0.0, 0.0, 0.0)
        self.shaft_rpm = self.cfg.propeller_cruise_rpm * float(speed) / self.cfg.cruise_speed

    def _substeps(self, duration_s: float, exact: bool) -> tuple[int, float, float, float]:
        """(count, step, rudder lag, rudder slew per step) to integrate `duration_s`: the nearest
        whole number of integration steps (the control-step clock), or with `exact` (and not a
        multiple of one) the fewest equal steps no longer than one (a firmware frame, 1/1200 s)."""
        steps = round(duration_s / self._step)
        if not exact or abs(steps * self._step - duration_s) <= 1e-9:
            return steps, self._step, self._lag, self._max_slew
        steps = math.ceil(duration_s / self._step - 1e-9)
        h = duration_s / steps
        return (steps, h, _lag_factor(h, self.cfg.rudder_time_constant_s),
                math.radians(self.cfg.rudder_rate_limit_deg_s) * h)

    def advance(self, duration_s: float, rudder_command_rad: float, current_ned: tuple[float, float],
                shaft_command_rpm: float | None = None, exact: bool = False) -> None:
        """Integrate round(duration_s / integration_step_s) internal steps, or with `exact` all of
        `duration_s` in equal steps no longer than integration_step_s (see `_substeps`).

        The command is clamped to +-rudder_limit_rad (NaN/inf -> 0, counted); the servo then
        follows it with its lag and slew-rate limit. `current_ned` is the water velocity (north,
        east) in m/s, held constant over the call. `shaft_command_rpm` (clamped to
        +-propeller_max_rpm; NaN/inf -> 0, counted) drives the propeller shaft through its lag;
        None keeps the constant cruise thrust.
        """
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
        cn, ce = float(current_ned[0]), float(current_ned[1])
        if not (math.isfinite(cn) and math.isfinite(ce)):
            raise ValueError(f"current_ned must be finite, got {current_ned}")
        command = float(rudder_command_rad)
        if not math.isfinite(command):
            self.non_finite_commands += 1
            command = 0.0
        limit = self._limit
        command = -limit if command < -limit else (limit if command > limit else command)

        steps, h, lag, max_slew = self._substeps(duration_s, exact)
        half, sixth = 0.5 * h, h / 6.0
        shaft, k, shaft_lag, n_cruise = self.shaft_rpm, 1.0, 0.0, self.cfg.propeller_cruise_rpm
        if shaft_command_rpm is not None:
            shaft_command = float(shaft_command_rpm)
            if not math.isfinite(shaft_command):
                self.non_finite_commands += 1
                shaft_command = 0.0
            n_max = self.cfg.propeller_max_rpm
            shaft_command = max(-n_max, min(n_max, shaft_command))
            shaft_lag = _lag_factor(h, self.cfg.propeller_time_constant_s)
        f = self._derivative
        st = self.state
        x, y, psi, u, v, r, delta = st.north, st.east, st.heading, st.surge, st.sway, st.yaw_rate, st.rudder_angle
        nomoto = self.model == "nomoto"
        for _ in range(steps):
            slew = (command - delta) * lag
            delta += -max_slew if slew < -max_slew else (max_slew if slew > max_slew else slew)
            if shaft_lag:
                shaft += (shaft_command - shaft) * shaft_lag
                k = shaft * abs(shaft) / (n_cruise * n_cruise)
            k1 = f(psi, u, v, r, delta, cn, ce, k)
            k2 = f(psi + half * k1[2], u + half * k1[3], v + half * k1[4], r + half * k1[5], delta, cn, ce, k)
            k3 = f(psi + half * k2[2], u + half * k2[3], v + half * k2[4], r + half * k2[5], delta, cn, ce, k)
            k4 = f(psi + h * k3[2], u + h * k3[3], v + h * k3[4], r + h * k3[5], delta, cn, ce, k)
            x += sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            y += sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            psi += sixth * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            u += sixth * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            v += sixth * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
            r += sixth * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5])
        if nomoto and steps:
            # Over-ground body velocity = cruise through the water + the current in body axes.
            c, s = math.cos(psi), math.sin(psi)
            u = self.cfg.cruise_speed * _shaft_ratio(k) + cn * c + ce * s
            v = ce * c - cn * s
        self.shaft_rpm = shaft
        self.state = VehicleState(x, y, wrap_angle(psi), u, v, r, delta)
