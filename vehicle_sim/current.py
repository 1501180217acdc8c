"""Ocean current: a fixed direction and a speed that follows a first-order Gauss-Markov process.

    dVc/dt = -mu (Vc - V0) + w,    w white noise of intensity q = speed_noise (m/s/sqrt(s)),

clipped to [min_speed, max_speed] (Fossen). Each `advance` uses the exact discretisation of that
process over its duration, so the statistics do not depend on how time is cut into steps:
Vc <- V0 + (Vc - V0) e^{-mu dt} + q sqrt((1 - e^{-2 mu dt}) / (2 mu)) n,  n ~ N(0, 1)
(for mu = 0 a random walk, q sqrt(dt) n). One normal is drawn per `advance` call when
speed_noise > 0 and none at all when it is 0, so a constant current never touches the rng.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: keeps this module importable on its own
    from auv_sil.sections.current import CurrentConfig


class OceanCurrent:
    """The water's velocity over ground, uniform in space."""

    def __init__(self, cfg: CurrentConfig, rng: np.random.Generator):
        self.cfg = cfg
        self._rng = rng
        self._mean = cfg.speed
        self._speed = cfg.speed
        self._direction = math.radians(cfg.direction_deg)
        self._cos, self._sin = math.cos(self._direction), math.sin(self._direction)

    @property
    def speed(self) -> float:
        """Current speed, m/s."""
        return self._speed

    @property
    def direction(self) -> float:
        """Direction the water flows towards, rad from north clockwise."""
        return self._direction

    @property
    def velocity_ned(self) -> tuple[float, float]:
        """Water velocity (north, east), m/s."""
        return (self._speed * self._cos, self._speed * self._sin)

    def advance(self, duration_s: float) -> None:
        """Step the Gauss-Markov speed by `duration_s` seconds."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
        q = self.cfg.speed_noise
        if q == 0.0:
            return
        mu = self.cfg.gauss_markov_mu
        noise = float(self._rng.standard_normal())
        if mu > 0.0:
            decay = math.exp(-mu * duration_s)
            sigma = q * math.sqrt((1.0 - decay * decay) / (2.0 * mu))
        else:
            decay, sigma = 1.0, q * math.sqrt(duration_s)
        speed = self._mean + (self._speed - self._mean) * decay + sigma * noise
        self._speed = min(self.cfg.max_speed, max(self.cfg.min_speed, speed))
