"""The `current` section: ocean current as a first-order Gauss-Markov process."""

from dataclasses import dataclass

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class CurrentConfig:
    """Vc_dot + mu (Vc - speed) = w, clipped to [min_speed, max_speed] (Fossen)."""

    speed: float = 0.0
    """Mean current speed, m/s (0: no current)."""
    direction_deg: float = 90.0
    """Direction the current flows towards, deg from north clockwise."""
    gauss_markov_mu: float = 0.01
    """Gauss-Markov rate constant mu, 1/s."""
    speed_noise: float = 0.0
    """White-noise intensity of w, m/s/sqrt(s) (0: constant current)."""
    min_speed: float = 0.0
    """Lower clip of the current speed, m/s."""
    max_speed: float = 1.0
    """Upper clip of the current speed, m/s."""

    def __post_init__(self) -> None:
        require(self.speed >= 0, "speed", f"must be >= 0, got {self.speed}")
        require(self.gauss_markov_mu >= 0, "gauss_markov_mu", "must be >= 0")
        require(self.speed_noise >= 0, "speed_noise", "must be >= 0")
        require(0 <= self.min_speed <= self.max_speed, "min_speed", "must satisfy 0 <= min_speed <= max_speed")
        require(self.min_speed <= self.speed <= self.max_speed, "speed", "must lie in [min_speed, max_speed]")
