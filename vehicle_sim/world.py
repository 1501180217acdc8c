"""The simulated world without any I/O: vehicle, current and sensors on one integer clock.

Time is an integer number of control steps, so a run is bit-identical however fast or slow the
steps are driven (real time, any speed factor, lockstep) as long as the same commands arrive at
the same steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from auv_sil.config import Config
from vehicle_sim.current import OceanCurrent
from vehicle_sim.dynamics import Vehicle
from vehicle_sim.sensors import Measurement, Sensors


@dataclass
class StepResult:
    """What one step produced: the sim time after it and the sensor readings at that time."""

    step: int
    time_s: float
    measurement: Measurement


class World:
    """Vehicle + current + sensors; the rudder command is normalised to -1..1 (+ = starboard)."""

    def __init__(self, config: Config, seed: int):
        self.control_period_s = config.sim.control_period_s
        self.depth_m = config.vehicle.depth_m
        self.vehicle = Vehicle(config.vehicle)
        self.config, self.seed = config, seed
        self.reseed(None)
        self.step_count = 0
        self.rudder_command = 0.0
        self.vehicle.reset(
            config.sim.start_north,
            config.sim.start_east,
            math.radians(config.sim.start_heading_deg),
            config.vehicle.cruise_speed,
        )
        self.last = StepResult(0, 0.0, self._measure())

    @property
    def time_s(self) -> float:
        return self.step_count * self.control_period_s

    @property
    def rudder_limit_rad(self) -> float:
        return self.vehicle.rudder_limit_rad

    def set_rudder(self, normalised: float) -> None:
        """Set the rudder command (-1..1, clamped; non-finite -> neutral)."""
        if not math.isfinite(normalised):
            normalised = 0.0
        self.rudder_command = max(-1.0, min(1.0, normalised))

    def reseed(self, episode_seed: int | None) -> None:
        """New noise and current streams from (seed, episode_seed): an episode's noise then depends
        only on its own seed, so a resumed run replays exactly what an uninterrupted one would."""
        entropy = [self.seed] if episode_seed is None else [self.seed, episode_seed]
        current_rng, sensor_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(entropy).spawn(2))
        self.current = OceanCurrent(self.config.current, current_rng)
        self.sensors = Sensors(self.config.sensors, sensor_rng, self.config.vehicle.depth_m)

    def reset(self, north: float, east: float, heading_rad: float, speed: float) -> None:
        """Place the vehicle (simulation only). The clock keeps running forward."""
        self.vehicle.reset(north, east, heading_rad, speed)
        self.rudder_command = 0.0
        self.last = StepResult(self.step_count, self.time_s, self._measure())

    def step(self, rudder_active: bool = True) -> StepResult:
        """Advance one control period; the rudder goes to neutral when not active (disarmed/failsafe)."""
        command_rad = self.rudder_command * self.rudder_limit_rad if rudder_active else 0.0
        self.vehicle.advance(self.control_period_s, command_rad, self.current.velocity_ned)
        self.current.advance(self.control_period_s)
        self.step_count += 1
        self.last = StepResult(self.step_count, self.time_s, self._measure())
        return self.last

    def advance_for(self, duration_s: float, time_s: float, rudder_rad: float, shaft_rpm: float) -> Measurement:
        """Firmware in the loop: advance the vehicle and the current by `duration_s` (one firmware
        frame; the control-step clock stays where it is), with the rudder angle and the shaft speed
        commanded directly, and read the sensors at `time_s` (the firmware's clock)."""
        self.vehicle.advance(duration_s, rudder_rad, self.current.velocity_ned, shaft_rpm, exact=True)
        self.current.advance(duration_s)
        return self.sensors.measure(time_s, self.vehicle.state, self.vehicle.velocity_ned)

    def _measure(self) -> Measurement:
        return self.sensors.measure(self.time_s, self.vehicle.state, self.vehicle.velocity_ned)
