"""The vehicle's sensors: AHRS heading, yaw-rate gyro, DVL velocity, depth and position fixes.

`Sensors.measure` is called once per control step. It always draws the same numbers from its rng
(7 standard normals, then 2 uniforms), whatever is due or dropped, so the same seed and the same
sequence of calls give bit-identical readings, however fast the steps are driven.

Position fixes (USBL / DVL-aided INS) fall due on a fixed grid at `position_rate_hz`, starting at
the time of the first call; a call at or after a grid time emits that fix (one fix per call at
most: a late call does not emit the ones it skipped). A due fix drops out with
`position_dropout_probability`; otherwise it is an outlier with `position_outlier_probability`,
whose error per axis is N(0, position_outlier_m) instead of N(0, position_noise_m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vehicle_sim.dynamics import VehicleState, wrap_angle

if TYPE_CHECKING:  # annotations only: keeps this module importable on its own
    from auv_sil.sections.sensors import SensorsConfig

_GRID_TOLERANCE = 1e-6
"""In periods: a call this close before a grid time counts as on it (float time stamps)."""


@dataclass(frozen=True)
class PositionFix:
    """A position measurement in local NED."""

    time_s: float
    """Sim time the fix refers to, s."""
    north: float
    """m."""
    east: float
    """m."""
    is_outlier: bool
    """Ground truth for tests and metrics: this fix has the outlier error (a receiver can't know)."""


@dataclass(frozen=True)
class Measurement:
    """One control step's sensor readings."""

    time_s: float
    """Sim time of the readings, s."""
    heading: float
    """rad, from north clockwise, wrapped to (-pi, pi], noisy."""
    yaw_rate: float
    """rad/s, noisy, with the gyro's constant bias."""
    velocity_ned: tuple[float, float]
    """Velocity over ground (north, east), m/s, noisy (DVL bottom lock)."""
    depth: float
    """m, noisy."""
    position_fix: PositionFix | None
    """A fix when one fell due and did not drop out, else None."""


class Sensors:
    """Noisy readings of the true state; all randomness comes from `rng`."""

    def __init__(self, cfg: SensorsConfig, rng: np.random.Generator, depth_m: float):
        self.cfg = cfg
        self._rng = rng
        self._depth_m = float(depth_m)
        self._heading_sigma = math.radians(cfg.heading_noise_deg)
        self._yaw_rate_sigma = math.radians(cfg.yaw_rate_noise_deg_s)
        self._yaw_rate_bias = math.radians(cfg.yaw_rate_bias_deg_h) / 3600.0
        self._fix_period = 1.0 / cfg.position_rate_hz
        self._first_time: float | None = None
        self._next_fix_index = 0

    @property
    def yaw_rate_bias(self) -> float:
        """The gyro's constant bias, rad/s."""
        return self._yaw_rate_bias

    def measure(self, time_s: float, state: VehicleState, velocity_ned: tuple[float, float]) -> Measurement:
        """Read every sensor at `time_s` (true state and true velocity over ground in)."""
        cfg = self.cfg
        n_heading, n_rate, n_vn, n_ve, n_depth, n_north, n_east = self._rng.standard_normal(7).tolist()
        u_dropout, u_outlier = self._rng.random(2).tolist()
        fix = None
        if self._fix_due(time_s) and u_dropout >= cfg.position_dropout_probability:
            outlier = u_outlier < cfg.position_outlier_probability
            sigma = cfg.position_outlier_m if outlier else cfg.position_noise_m
            fix = PositionFix(time_s, state.north + sigma * n_north, state.east + sigma * n_east, outlier)
        sigma_v = cfg.velocity_noise_m_s
        return Measurement(
            time_s=time_s,
            heading=wrap_angle(state.heading + self._heading_sigma * n_heading),
            yaw_rate=state.yaw_rate + self._yaw_rate_bias + self._yaw_rate_sigma * n_rate,
            velocity_ned=(velocity_ned[0] + sigma_v * n_vn, velocity_ned[1] + sigma_v * n_ve),
            depth=self._depth_m + cfg.depth_noise_m * n_depth,
            position_fix=fix,
        )

    def _fix_due(self, time_s: float) -> bool:
        """Whether a fix falls due at this call (and move the schedule past it)."""
        if self._first_time is None:
            self._first_time = time_s
        index = math.floor((time_s - self._first_time) / self._fix_period + _GRID_TOLERANCE)
        if index < self._next_fix_index:
            return False
        self._next_fix_index = index + 1
        return True
