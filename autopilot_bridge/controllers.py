"""Classic controllers that stand in for the agent: the LOS+PID baseline."""

from __future__ import annotations

from autopilot_bridge.observation import Observation


class LosPid:
    """Rudder = kp * (c_d - c) + ki * integral(c_d - c) - kd * yaw_rate (rad; + = starboard)."""

    def __init__(self, kp: float, ki: float, kd: float, limit_rad: float):
        self.kp, self.ki, self.kd, self.limit_rad = kp, ki, kd, limit_rad
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def __call__(self, obs: Observation, dt: float) -> float:
        error = obs.course_error
        command = self.kp * error + self.ki * self.integral - self.kd * obs.estimate.yaw_rate
        if abs(command) < self.limit_rad:  # anti-windup: integrate only when not saturated
            self.integral += error * dt
        return max(-self.limit_rad, min(self.limit_rad, command))
