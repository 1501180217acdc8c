"""The `episode` section: start conditions and termination of an episode (follow and learn)."""

from dataclasses import dataclass

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class EpisodeConfig:
    """Start pose relative to the path start, and when an episode ends (the paper's ifend)."""

    start_offset_min_m: float = 5.0
    start_offset_max_m: float = 15.0
    """Lateral start offset from the path, drawn uniformly in [min, max] (equal: fixed)."""
    random_side: bool = True
    """Start on a random side of the path (else always to starboard)."""
    start_heading_error_deg: float = 0.0
    """Start heading relative to the path direction, deg."""
    start_speed: float = 1.5
    """Start speed, m/s."""
    max_steps: int = 1500
    """Step cap per episode (full-rudder circling stays in the corridor forever)."""
    corridor_m: float = 40.0
    """Leaving this distance from the path ends the episode."""
    reset: str = "sim"
    """sim: SIM_RESET command; los: return to the start by LOS guidance (real vehicles)."""
    seed: int = 0
    """Seed of the start conditions (and of each episode's simulator noise)."""
    eval_every: int = 0
    """learn: every this many episodes, greedy evaluation episodes from fixed starts (0: off)."""
    eval_starts: int = 2
    """Number of fixed start poses per evaluation (alternating sides)."""
    record_trajectories: tuple[int, ...] = (1, 5, 10, 15, 20, 25, 50, 60, 100)
    """learn: training episodes whose track is written to trajectories/episode_NNNN.csv."""
    checkpoint_every: int = 5
    """learn: write a checkpoint every this many episodes."""

    def __post_init__(self) -> None:
        require(0 <= self.start_offset_min_m <= self.start_offset_max_m, "start_offset_min_m",
                "need 0 <= start_offset_min_m <= start_offset_max_m")
        require(self.start_offset_max_m < self.corridor_m, "start_offset_max_m", "must be inside the corridor")
        require(-180 <= self.start_heading_error_deg <= 180, "start_heading_error_deg", "must be in [-180, 180]")
        require(0 < self.start_speed <= 3, "start_speed", "must be in (0, 3] m/s")
        require(self.max_steps >= 1, "max_steps", "must be >= 1")
        require(self.eval_every >= 0, "eval_every", "must be >= 0")
        require(self.eval_starts >= 1, "eval_starts", "must be >= 1")
        require(all(e >= 1 for e in self.record_trajectories), "record_trajectories", "episodes start at 1")
        require(self.checkpoint_every >= 1, "checkpoint_every", "must be >= 1")
        require(self.corridor_m > 0, "corridor_m", "must be > 0")
        require(self.reset in ("sim", "los"), "reset", "must be 'sim' or 'los'")
