"""The `recording` section: the rerun recording every process of a run writes (auv_sil.recording).

One run is one rerun recording: every process opens its own `RecordingStream` with the same
`application_id` and recording id and writes its own `.rrd` part (and/or streams to a viewer);
rerun shows parts with the same (application id, recording id) as one recording.
"""

import math
import re
from dataclasses import dataclass

from auv_sil.sections.validation import require

MEMORY_LIMIT = re.compile(r"^\d+(\.\d+)?\s*(%|B|[KMGT]i?B)$")
"""What rerun's `memory_limit` accepts: a share of RAM ("25%") or a size ("2GB", "512MiB")."""
RECORDING_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,127}$")
VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


@dataclass(frozen=True)
class RecordingConfig:
    """What goes into the rerun recording and where it goes."""

    enabled: bool = True
    """Record at all. False: every Recorder call is a no-op and nothing is written."""
    application_id: str = "auv-sil"
    """rerun application id; with the recording id it names the one recording of a run (the
    viewer keys its blueprint by it, too)."""
    recording_id: str = ""
    """rerun recording id shared by the processes of one run. '' lets the launcher choose (the
    learner derives it from its run directory, `auv-sil up` passes that to the others); set it
    to make separately started processes (sim, learn, station) join one recording."""
    viewer_url: str = "rerun+http://127.0.0.1:9876/proxy"
    """gRPC address of the viewer to stream to (Recorder.open's `connect=True`)."""
    stream_to_viewer: bool = False
    """Every Recorder also streams to `viewer_url` live (a launcher that spawned one viewer sets
    this for all its processes, e.g. `auv-sil up --viewer`)."""
    viewer_memory_limit: str = "25%"
    """Memory cap of a viewer this program spawns (rerun `spawn(memory_limit=...)`): a share of
    RAM or a size like '2GB'. At the cap the viewer drops the oldest data (static data, e.g. the
    path, is kept), so an endless training run never exhausts the machine. A viewer you start
    yourself takes the same option: `rerun --memory-limit 2GB`."""
    viewer_server_memory_limit: str = "1GiB"
    """What the spawned viewer's gRPC server buffers for viewers that connect late (rerun
    `spawn(server_memory_limit=...)`); the oldest data goes first."""
    scene_every: int = 1
    """Log the 2D scene (world/...) every this many control steps (1: every step)."""
    plots_every: int = 1
    """Log the per-step time series (plots/...) every this many control steps."""
    trail_s: float = 15.0
    """The 2D views show the per-step dots of the true and estimated position this far behind
    the time cursor (seconds of sim time; a blueprint visible-time range). 0: all of them. The
    current episode's whole track is drawn as a line anyway (auv_sil/recording.py)."""
    human_reward_window_s: float = 10.0
    """A human reward's marker stays in the scene this long after it is credited (seconds of sim
    time), and never past the end of its episode."""
    follow_view_m: float = 60.0
    """Width of the 2D view that follows the vehicle, m."""
    plot_window_s: float = 60.0
    """The per-step plots show this much sim time before the time cursor, s (the per-episode
    ones show the whole run)."""
    uncertainty_sigma: float = 2.0
    """Draw the estimate's position uncertainty ellipse at this many standard deviations."""
    heading_arrow_m: float = 5.0
    """Length of the heading arrow in the 2D scene, m."""
    batch_steps: int = 50
    """Per-step data is sent to rerun in columns of up to this many steps (1: every step on its
    own), and at the latest after `flush_tick_s`; at most this many steps are held."""
    flush_tick_s: float = 0.2
    """Longest a logged row waits before it goes out to the file/viewer, s (also the rerun
    batcher tick), so a live viewer lags by at most about twice this."""
    write_footer: bool = False
    """Write the .rrd footer (a chunk manifest for fast random access). Off by default: the SDK
    keeps ~2.4 KB per written chunk in memory until the file closes, which made a learner grow
    ~66 MB per 1e5 steps (benchmarks/README.md, soak). Without it the file is complete and the
    viewer reads it; `auv-sil up --save` merges the parts into one file, and
    `rerun rrd optimize` writes an optimised copy."""

    def __post_init__(self) -> None:
        require(bool(self.application_id.strip()) and not any(c.isspace() for c in self.application_id),
                "application_id", f"must be a non-empty name without spaces, got {self.application_id!r}")
        require(self.recording_id == "" or RECORDING_ID.match(self.recording_id) is not None,
                "recording_id", "must be '' or 1-128 characters of letters, digits, '_.:-' "
                f"(e.g. a UUID), got {self.recording_id!r}")
        require(self.viewer_url.startswith(VIEWER_SCHEMES) and self.viewer_url.endswith("/proxy"),
                "viewer_url", "must be rerun://, rerun+http:// or rerun+https://HOST:PORT/proxy, "
                f"got {self.viewer_url!r}")
        require(MEMORY_LIMIT.match(self.viewer_memory_limit) is not None, "viewer_memory_limit",
                f"must be a share of RAM like '25%' or a size like '2GB', got {self.viewer_memory_limit!r}")
        require(MEMORY_LIMIT.match(self.viewer_server_memory_limit) is not None, "viewer_server_memory_limit",
                f"must be a share of RAM like '10%' or a size like '1GiB', got {self.viewer_server_memory_limit!r}")
        for key in ("viewer_memory_limit", "viewer_server_memory_limit"):
            value = getattr(self, key)
            if value.endswith("%"):
                require(0 < float(value[:-1]) <= 100, key, f"must be in (0%, 100%], got {value}")
        require(1 <= self.batch_steps <= 1000, "batch_steps", f"must be in [1, 1000], got {self.batch_steps}")
        for key in ("scene_every", "plots_every"):
            require(getattr(self, key) >= 1, key, f"must be >= 1, got {getattr(self, key)}")
        require(math.isfinite(self.trail_s) and self.trail_s >= 0, "trail_s", f"must be >= 0 s, got {self.trail_s}")
        for key in ("human_reward_window_s", "follow_view_m", "plot_window_s"):
            value = getattr(self, key)
            require(math.isfinite(value) and value > 0, key, f"must be > 0, got {value}")
        require(math.isfinite(self.uncertainty_sigma) and 0 < self.uncertainty_sigma <= 10,
                "uncertainty_sigma", f"must be in (0, 10], got {self.uncertainty_sigma}")
        require(math.isfinite(self.heading_arrow_m) and self.heading_arrow_m > 0, "heading_arrow_m",
                f"must be > 0 m, got {self.heading_arrow_m}")
        require(math.isfinite(self.flush_tick_s) and 0.01 <= self.flush_tick_s <= 10, "flush_tick_s",
                f"must be in [0.01, 10] s, got {self.flush_tick_s}")
