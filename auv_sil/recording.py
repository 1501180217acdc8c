"""The run's rerun recording: one scene shared by the simulator, the learner and the station.

One run, one recording
----------------------
rerun identifies a recording by (application id, recording id). Every process of a run opens
its *own* `rerun.RecordingStream` with the same two ids (`Recorder.open(cfg, recording_id,
role, ...)`) and either

* saves its own part, `<run dir>/recording.<role>.rrd` (`part_path`); `rerun <run dir>/*.rrd`
  opens all parts as one recording, and `rerun rrd merge <run dir>/*.rrd -o run.rrd` (or
  `merge_parts`) makes one file of them; or
* streams to one viewer over gRPC (`connect=` its URL, `recording.viewer_url`), which merges
  what arrives from every process into the same recording live; a process may do both.

The id comes from `recording.recording_id` when it is set (so separately started processes
join one recording), else from the caller: the learner uses `recording_id_for(run_dir)`
(stable, so `--resume` appends a new part to the same recording) and `auv-sil up` passes that
id to the simulator and the station (`--set recording.recording_id=...`).

Only the process that owns the scene (role learner, follow or replay: `scene=True`) writes the
series styles, the default blueprint and (`log_path`) the static path; the others log what only
they know (their events) under their own role.

Entities, timelines, units
--------------------------
The 2D scene lives under `world/`, in metres, x = east and y = -north, so that north is up in
rerun's 2D view (whose y axis points down): `world/path` (static LineStrips2D), `world/grid`
(static, every `recording_layout.GRID_M`), `world/auv/truth` (Points2D, from SIM_STATE),
`world/auv/estimate` (Points2D, the EKF or the vehicle's own position report) with
`world/auv/estimate/uncertainty` (the position covariance as a LineStrips2D ellipse at
`recording.uncertainty_sigma`), `world/auv/heading` (Arrows2D), `world/auv/hull` (the vehicle
drawn as a pointed outline `VEHICLE_DRAWN_M` long at its pose: the truth when known, else the
estimate), `world/follow` (Transform3D: a frame at the vehicle, the origin of the follow view),
`world/los/S`, `world/los/P` (Points2D), `world/los/d` (the segment from the vehicle to P) and
`world/los/sight` (vehicle to S).

Only the current episode is drawn bright, as latest-at data (what the viewer shows at the time
cursor without any blueprint): `world/track/truth` and `world/track/estimate` (this episode's
track, a LineStrips2D re-sent every `TRACK_EVERY` points, thinned to at most `TRACK_POINTS`
points) and `world/human_reward` (the markers, coloured by sign, without labels, of the human
rewards credited in this episode over the last `recording.human_reward_window_s`: one Points2D
batch per change). At an episode's end its track goes to `world/earlier_tracks` (one faded
polyline per episode, logged at the end) and both are cleared (`Clear`).
Time series under `plots/` (Scalars): d, cross_track, truth_cross_track (m), course_error,
rudder (deg: degrees at the display edge), env_reward, epsilon, loss, human_reward, and per
episode tracking_error (mean |d|, m) and episode_return. Text under `events/<role>` (TextLog:
episode starts and ends, warnings, link and safety events) and, apart so they do not bury
those, one line per credited human reward under `credits/<role>`. The layout is
auv_sil/recording_layout.py.

Timelines: `sim_time` (duration: the vehicle's clock, seconds since it booted, the same clock
the MAVLink messages and the station's reward stamps carry), `step` (sequence: the learner's
global step counter) and `episode` (sequence); rerun adds `log_time` (wall clock) to what is
logged one row at a time, and replays add `wall_time` (the tlog's receive time).

Bounded memory
--------------
Nothing grows in this process. Per-step rows wait in a small buffer of at most
`recording.batch_steps` steps (and at most `recording.flush_tick_s`) and go out with
`send_columns`, ~20x cheaper per row than `log`; the SDK's batcher then writes them to the file
or the viewer. The current episode's track is held thinned to at most `TRACK_POINTS` points
(every other point dropped when full), the markers to the last `human_reward_window_s`. A Recorder with no
sink (no save path, no viewer) is disabled, because a stream without a sink would buffer
everything in memory. A viewer spawned here (`spawn=True`, `spawn_viewer`) gets
`memory_limit=recording.viewer_memory_limit`, at which it drops the oldest data, and its gRPC
server keeps at most `recording.viewer_server_memory_limit` for viewers that join late; start
your own the same way: `rerun --memory-limit 2GB --server-memory-limit 512MiB`. The .rrd
footer is off by default (`recording.write_footer`): the SDK would keep an entry per written
chunk until the file closes, ~66 MB per 1e5 learner steps.
A viewer that cannot be reached is logged, never raised (closing then waits up to ~10 s).
"""

from __future__ import annotations

import logging
import math
import os
import time
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

# The SDK warns on every file opened without a footer (our default, see above); keep its other
# warnings. Must be set before rerun is imported; a RUST_LOG of the user's wins.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")
from auv_sil.lazy_import import lazy  # noqa: E402

rr = lazy("rerun", globals(), "rr")  # imported when a recorder first records (not with recording off)

from auv_sil.mav import mavlink as _mav  # noqa: E402
from auv_sil.recording_layout import EARLIER_TRACKS, GRID_M, default_blueprint  # noqa: E402

log = logging.getLogger("auv_sil.recording")

SCENE_ROLES = ("learner", "follow", "replay")
"""Roles that own the scene (path, styles, blueprint) unless told otherwise."""

PLOTS = {  # entity under plots/ -> (legend name, colour)
    "d": ("d (m)", (230, 80, 60)),
    "cross_track": ("cross-track, estimate (m)", (70, 130, 230)),
    "truth_cross_track": ("cross-track, truth (m)", (60, 180, 90)),
    "course_error": ("course error c_d - c (deg)", (200, 120, 40)),
    "rudder": ("rudder (deg)", (150, 80, 200)),
    "env_reward": ("environment reward", (60, 160, 160)),
    "epsilon": ("epsilon", (120, 120, 120)),
    "loss": ("TD loss", (200, 60, 140)),
    "episode_return": ("episode return", (60, 160, 160)),
    "tracking_error": ("tracking error, mean |d| per episode (m)", (230, 80, 60)),
    "rudder_travel": ("rudder travel per episode (deg/s)", (150, 80, 200)),
    "rudder_pwm": ("steering servo (us)", (150, 80, 200)),
    "heading": ("heading (deg)", (70, 130, 230)),
}
PER_EPISODE = ("tracking_error", "episode_return", "rudder_travel")
"""Series with one value per episode: drawn as dots joined by lines."""
COLORS = {
    "path": (160, 160, 160), "truth": (60, 180, 90), "estimate": (70, 130, 230),
    "uncertainty": (70, 130, 230, 140), "heading": (70, 130, 230), "S": (255, 160, 0),
    "P": (240, 220, 40), "d": (230, 80, 60), "sight": (255, 160, 0, 120),
    "good": (40, 200, 80), "bad": (230, 50, 50), "hull": (255, 255, 255),
    "earlier": (45, 95, 60), "track": (90, 235, 120), "grid": (55, 55, 55), "grid_major": (85, 85, 85),
}
VEHICLE_DRAWN_M = 5.0
"""Length of the vehicle outline in the scene, m (longer than a small AUV, to be seen)."""
TRACK_POINTS = 256
"""The current episode's track is thinned to at most about this many points."""
TRACK_EVERY = 10
"""Re-send the current episode's track every this many new points."""
LEVELS = {"CRITICAL": "CRITICAL", "ERROR": "ERROR", "WARN": "WARN", "WARNING": "WARN", "INFO": "INFO",
          "DEBUG": "DEBUG", "TRACE": "TRACE"}
"""Log level names -> the name of their rerun.TextLogLevel."""


def new_recording_id() -> str:
    """A fresh recording id (UUID4)."""
    return str(uuid.uuid4())


def recording_id_for(key: str | Path) -> str:
    """A stable recording id for a run directory (or any key): the same run, the same id."""
    text = str(Path(key).resolve()) if isinstance(key, Path) else str(key)
    return str(uuid.uuid5(uuid.NAMESPACE_URL, "auv-sil:" + text))


def part_path(directory: str | Path, role: str) -> Path:
    """Where process `role` saves its part of a run's recording: `recording.<role>.rrd` in
    `directory`, or `recording.<role>.<n>.rrd` when that is taken (a resumed run)."""
    directory = Path(directory)
    candidate = directory / f"recording.{role}.rrd"
    n = 2
    while candidate.exists():
        candidate = directory / f"recording.{role}.{n}.rrd"
        n += 1
    return candidate


def merge_parts(parts: Iterable[str | Path], out: str | Path) -> Path:
    """Merge the parts of one recording into one .rrd, blueprint included: rerun's own `rerun rrd
    merge` (the rerun CLI of this venv), after checking that the parts are one recording."""
    import subprocess
    import sys

    from rerun.chunk import RrdReader

    parts = [str(p) for p in parts]
    if not parts:
        raise ValueError("no parts to merge")
    with warnings.catch_warnings():  # parts have no footer by default: read whole, as intended
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        stores = {(s.application_id, s.recording_id) for p in parts for s in RrdReader(p).recordings()}
    if len(stores) != 1:
        raise ValueError(f"parts belong to {len(stores)} recordings, not one: {sorted(stores)}")
    done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "merge", *parts, "-o", str(out)],
                          capture_output=True, text=True, env={**os.environ, "RUST_LOG": "warn"})
    if done.returncode != 0:
        raise RuntimeError(f"rerun rrd merge into {out} failed: {done.stderr.strip()[-500:]}")
    return Path(out)


def spawn_viewer(cfg: Any, url: str | None = None, stream: rr.RecordingStream | None = None) -> str:
    """Start a rerun viewer listening at `url` (default `recording.viewer_url`) with the
    configured memory limits, and return its URL. Blocks until it accepts connections. A
    launcher calls this once, then every process connects to the URL (`Recorder.open(...,
    connect=url)`)."""
    url = url or cfg.viewer_url
    rr.spawn(port=_port_of(url), connect=False, memory_limit=cfg.viewer_memory_limit,
             server_memory_limit=cfg.viewer_server_memory_limit, hide_welcome_screen=True,
             recording=stream or rr.RecordingStream(cfg.application_id))
    return url


MARKER_RADIUS = 0.8
"""Radius of a human-reward marker in the 2D scene, m."""
MAX_MARKERS = 40
"""At most this many human-reward markers are shown at once (the newest)."""


def scene_xy(north: float, east: float) -> list[float]:
    """Scene coordinates of a local NED point: x = east, y = -north (north up on screen)."""
    return [float(east), -float(north)]


def ellipse_points(north: float, east: float, covariance: Sequence[Sequence[float]],
                   sigma: float, segments: int = 32) -> list[list[float]] | None:
    """The sigma-ellipse of a 2x2 (north, east) covariance as a closed polyline in the scene."""
    (pnn, pne), (_, pee) = covariance
    if not all(math.isfinite(v) for v in (pnn, pne, pee)):
        return None
    half_trace, det_term = (pnn + pee) / 2, math.hypot((pnn - pee) / 2, pne)
    l1, l2 = half_trace + det_term, max(half_trace - det_term, 0.0)
    if l1 <= 0:
        return None
    angle = 0.5 * math.atan2(2 * pne, pnn - pee)  # major axis, from north towards east
    a, b = sigma * math.sqrt(l1), sigma * math.sqrt(l2)
    ca, sa = math.cos(angle), math.sin(angle)
    points = []
    for i in range(segments + 1):
        t = 2 * math.pi * i / segments
        u, v = a * math.cos(t), b * math.sin(t)
        points.append(scene_xy(north + u * ca - v * sa, east + u * sa + v * ca))
    return points


TIMELINES = {"sim_time": "duration", "step": "sequence", "episode": "sequence", "wall_time": "timestamp"}
"""Our timelines and their kind (wall_time: the tlog's receive time, replays only)."""


def _time_column(name: str, values: list) -> rr.TimeColumn:
    """A TimeColumn from our timeline values (seconds rounded to ns the way `set_time` does)."""
    kind = TIMELINES[name]
    if kind == "sequence":
        return rr.TimeColumn(name, sequence=np.asarray(values, dtype=np.int64))
    nanos = np.rint(np.asarray(values, dtype=np.float64) * 1e9).astype(np.int64)
    if kind == "duration":
        return rr.TimeColumn(name, duration=nanos.astype("timedelta64[ns]"))
    return rr.TimeColumn(name, timestamp=nanos.astype("datetime64[ns]"))


class _Columns:
    """The last few rows per entity, sent in one `send_columns` call each.

    Bounded: `flush_due` is true once any entity holds `max_rows` rows or the oldest row is
    `max_age_s` old, and the owner then flushes. Sending columns costs ~1/20 of a `log` call
    per row, which keeps recording every step cheap next to the learner's own work.
    """

    def __init__(self, max_rows: int, max_age_s: float):
        self.max_rows, self.max_age_s = max_rows, max_age_s
        self.rows: dict[tuple[str, str, tuple[str, ...]], tuple[list, list]] = {}
        self.oldest: float | None = None
        self.longest = 0

    def add(self, entity: str, kind: str, now: dict[str, float | int], value: Any) -> None:
        key = (entity, kind, tuple(now))
        times, values = self.rows.setdefault(key, ([], []))
        times.append(tuple(now.values()))
        values.append(value)
        self.longest = max(self.longest, len(values))
        if self.oldest is None:
            self.oldest = time.monotonic()

    def flush_due(self) -> bool:
        return self.longest >= self.max_rows or (
            self.oldest is not None and time.monotonic() - self.oldest >= self.max_age_s)

    def send(self, stream: rr.RecordingStream) -> None:
        rows, self.rows, self.oldest, self.longest = self.rows, {}, None, 0
        shared: dict[tuple, list[rr.TimeColumn]] = {}  # most entities share one set of rows
        for (entity, kind, names), (times, values) in rows.items():
            key = (names, tuple(times))
            indexes = shared.get(key)
            if indexes is None:
                indexes = shared[key] = [_time_column(name, [t[i] for t in times])
                                         for i, name in enumerate(names)]
            if kind == "scalar":
                columns = rr.Scalars.columns(scalars=values)
            elif kind == "point":
                columns = rr.Points2D.columns(positions=np.asarray(values, dtype=np.float32))
            elif kind == "strip":
                lengths = {len(v) for v in values}  # equal lengths: one array, converted at once
                strips = np.asarray(values, dtype=np.float32) if len(lengths) == 1 else values
                columns = rr.LineStrips2D.columns(strips=strips)
            elif kind == "markers":  # a batch of (position, color) per row, possibly empty
                flat = [marker for batch in values for marker in batch]
                columns = rr.Points2D.columns(
                    positions=np.asarray([m[0] for m in flat], dtype=np.float32).reshape(-1, 2),
                    colors=np.asarray([m[1] for m in flat], dtype=np.uint8).reshape(-1, 3),
                    radii=np.full(len(flat), MARKER_RADIUS, dtype=np.float32),
                ).partition([len(batch) for batch in values])
            elif kind == "translation":  # (x, y) of a frame
                xy = np.asarray(values, dtype=np.float32)
                columns = rr.Transform3D.columns(translation=np.c_[xy, np.zeros(len(xy), dtype=np.float32)])
            elif kind == "text":  # (text, level)
                columns = rr.TextLog.columns(text=[v[0] for v in values], level=[v[1] for v in values])
            else:  # arrow: (origin, vector)
                pairs = np.asarray(values, dtype=np.float32)
                columns = rr.Arrows2D.columns(origins=pairs[:, 0], vectors=pairs[:, 1])
            stream.send_columns(entity, indexes=indexes, columns=columns)


class _Track:
    """This episode's track as one polyline of at most ~TRACK_POINTS points: every point until
    full, then every other one dropped and only every second new one kept (so memory stays
    bounded however long the episode), plus always the newest point."""

    def __init__(self) -> None:
        self.points: list[list[float]] = []
        self.stride, self.seen, self.last = 1, 0, None

    def add(self, xy: list[float]) -> bool:
        """Add a point; True when the polyline is due to be re-sent."""
        if self.seen % self.stride == 0:
            self.points.append(xy)
            if len(self.points) > TRACK_POINTS:
                self.points, self.stride = self.points[::2], self.stride * 2
        self.seen += 1
        self.last = xy
        return self.seen % TRACK_EVERY == 0

    def strip(self) -> list[list[float]]:
        return self.points + ([self.last] if self.points and self.last is not self.points[-1] else [])


def hull_outline(north: float, east: float, heading: float, length_m: float = VEHICLE_DRAWN_M) -> list[list[float]]:
    """A closed, pointed outline of the vehicle at (north, east), bow towards `heading` (rad
    from north, clockwise), in scene coordinates."""
    body = [(0.5, 0.0), (0.1, 0.2), (-0.5, 0.18), (-0.5, -0.18), (0.1, -0.2), (0.5, 0.0)]  # (fwd, stbd) / length
    c, s = math.cos(heading), math.sin(heading)
    return [scene_xy(north + length_m * (f * c - r * s), east + length_m * (f * s + r * c)) for f, r in body]


class Recorder:
    """Logs one process's share of the run's recording. Every method is a no-op when disabled.

    Use `Recorder.open(...)`; close it (or use it as a context manager) to flush the file.
    Per-step data (`log_step`, `log_truth`, `log_estimate`, `log_los`, `log_scalar`) and human
    rewards (at the moment they judge) are sent in columns of up to `recording.batch_steps`
    rows, at the latest `recording.flush_tick_s` after they were logged; events and episode
    ends go out at once.
    """

    def __init__(self, stream: rr.RecordingStream | None, cfg: Any, role: str,
                 recording_id: str | None = None, save_path: Path | None = None):
        self.stream, self.cfg, self.role = stream, cfg, role
        self.recording_id = recording_id
        self.save_path = save_path
        self._events = f"events/{role}"
        self._now: dict[str, float | int] = {}
        self._styled = False
        self._columns = _Columns(cfg.batch_steps, cfg.flush_tick_s)
        self._tracks: dict[str, _Track] = {}  # "truth" / "estimate" -> this episode's track
        self._track_episode: int | None = None
        self._markers: list[tuple[float, list[float], tuple[int, int, int]]] = []  # (sim time, xy, colour)

    # ------------------------------------------------------------------ lifecycle
    @classmethod
    def open(cls, cfg: Any, recording_id: str | None, role: str, save_path: str | Path | None = None,
             connect: str | bool | None = None, spawn: bool = False, *, scene: bool | None = None,
             name: str | None = None, control_period_s: float = 0.1) -> "Recorder":
        """Open this process's stream of the run's recording.

        cfg: the `recording` config section. recording_id: the run's id (`recording.recording_id`
        wins when set; None and unset: a fresh id). role: learner | sim | station | replay | ...
        save_path: write this process's part there (`part_path(run_dir, role)`). connect: stream
        to a viewer at this gRPC URL (True: `recording.viewer_url`; None: per
        `recording.stream_to_viewer`). spawn: start a viewer (with
        `recording.viewer_memory_limit`) and stream to it. scene: write the series styles and
        the default blueprint (default: for roles learner/follow/replay); the path itself is
        `log_path`. name: recording name shown in the viewer. control_period_s: to size the
        blueprint's trail on the step timeline. With no sink at all the recorder is disabled.
        """
        rid = cfg.recording_id or recording_id or new_recording_id()
        if connect is None and cfg.stream_to_viewer:
            connect = True
        url = cfg.viewer_url if connect is True else (connect or None)
        if spawn and url is None:
            url = cfg.viewer_url
        if not cfg.enabled or (save_path is None and url is None):
            return cls(None, cfg, role, rid)
        owns_scene = role in SCENE_ROLES if scene is None else scene
        stream = rr.RecordingStream(
            cfg.application_id, recording_id=rid, send_properties=owns_scene,
            batcher_config=rr.ChunkBatcherConfig(flush_tick=cfg.flush_tick_s))
        blueprint = default_blueprint(cfg, control_period_s, replay=role == "replay") if owns_scene else None
        sinks: list[Any] = []
        path = None
        if save_path is not None:
            path = Path(save_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path), write_footer=cfg.write_footer))
        if url is not None:
            if spawn:
                spawn_viewer(cfg, url, stream)
            sinks.append(rr.GrpcSink(url))
        stream.set_sinks(*sinks, default_blueprint=blueprint)
        if blueprint is not None and url is not None:
            # A viewer shows the default blueprint only while it has no other layout for the app;
            # the simulator's stream may have given it rerun's automatic one first: replace it.
            stream.send_blueprint(blueprint, make_active=True, make_default=True)
        recorder = cls(stream, cfg, role, rid, path)
        if owns_scene:
            if name:
                stream.send_recording_name(name)
            recorder._log_styles()
            recorder._log_scene_styles()
        log.info("rerun recording %s (%s) as %s: %s", rid, cfg.application_id, role,
                 ", ".join(filter(None, [str(path) if path else None, url])))
        return recorder

    @property
    def enabled(self) -> bool:
        return self.stream is not None

    def flush(self, timeout_s: float = 5.0) -> None:
        """Send what is batched and wait (up to `timeout_s`) until the SDK has handed it to the
        sinks. A viewer that cannot be reached is logged, never raised: recording must not stop
        the run."""
        if self.stream is None:
            return
        self._columns.send(self.stream)
        try:
            self.stream.flush(timeout_sec=timeout_s)
        except Exception as err:  # rerun raises RuntimeError when a gRPC viewer is unreachable
            log.warning("rerun recording %s: flush incomplete: %s", self.recording_id, err)

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush and close the sinks (writes the .rrd footer). Safe to call twice."""
        if self.stream is not None:
            self.flush(timeout_s)
            stream, self.stream = self.stream, None
            try:
                stream.disconnect()
            except Exception as err:
                log.warning("rerun recording %s: disconnect: %s", self.recording_id, err)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ time
    def set_time(self, time_s: float | None = None, step: int | None = None,
                 episode: int | None = None, wall_time_s: float | None = None) -> None:
        """Set the timelines of what is logged next (the ones not given keep their value).

        time_s: the vehicle clock, s since boot; step: the global step; wall_time_s: Unix time."""
        stream = self.stream
        if stream is None:
            return
        for name, value in (("sim_time", time_s), ("step", step), ("episode", episode),
                            ("wall_time", wall_time_s)):
            if value is not None:
                value = float(value) if TIMELINES[name] != "sequence" else int(value)
                self._now[name] = value
                stream.set_time(name, **{TIMELINES[name]: value})

    @staticmethod
    def _stamps(time_s: float | None, step: int | None, episode: int | None) -> dict[str, float | int]:
        """The timeline values of one entry off the current step (the ones given)."""
        return {name: int(value) if TIMELINES[name] == "sequence" else float(value)
                for name, value in (("sim_time", time_s), ("step", step), ("episode", episode))
                if value is not None}

    def _at(self, time_s: float | None, step: int | None, episode: int | None) -> list[str]:
        """Set timelines for one entry off the current step; `_back` undoes it."""
        stamps = self._stamps(time_s, step, episode)
        for name, value in stamps.items():
            self.stream.set_time(name, **{TIMELINES[name]: value})
        return list(stamps)

    def _back(self, changed: list[str]) -> None:
        for name in changed:
            if name in self._now:
                self.stream.set_time(name, **{TIMELINES[name]: self._now[name]})
            else:
                self.stream.disable_timeline(name)

    def _add(self, entity: str, kind: str, value: Any, now: dict[str, float | int] | None = None) -> None:
        """Queue one row at the current timelines (or at `now`) for the next send_columns."""
        columns = self._columns
        columns.add(entity, kind, self._now if now is None else now, value)
        if columns.flush_due():
            columns.send(self.stream)

    # ------------------------------------------------------------------ the scene
    def log_path(self, path: Any, samples: int = 400) -> None:
        """The target path (a `paths.Path` or a list of (north, east)), static at `world/path`."""
        if self.stream is None:
            return
        points = path.sample(samples) if hasattr(path, "sample") else list(path)
        self.stream.log("world/path", rr.LineStrips2D([[scene_xy(n, e) for n, e in points]],
                                                      colors=[COLORS["path"]], radii=[0.3], draw_order=3), static=True)
        self.log_grid([n for n, _ in points], [e for _, e in points])

    def log_grid(self, norths: Sequence[float], easts: Sequence[float], margin_m: float = 30.0) -> None:
        """A static grid every GRID_M (brighter every 5th line) over these points plus a margin,
        so the scene has a scale and the vehicle is not at its edge."""
        if self.stream is None or not norths:
            return

        def span(values: Sequence[float]) -> np.ndarray:
            low = math.floor((min(values) - margin_m) / GRID_M) * GRID_M
            high = math.ceil((max(values) + margin_m) / GRID_M) * GRID_M
            return np.arange(low, high + GRID_M / 2, GRID_M)

        ns, es = span(norths), span(easts)
        strips, colors = [], []
        for n in ns:
            strips.append([scene_xy(n, es[0]), scene_xy(n, es[-1])])
            colors.append(COLORS["grid_major"] if round(n / GRID_M) % 5 == 0 else COLORS["grid"])
        for e in es:
            strips.append([scene_xy(ns[0], e), scene_xy(ns[-1], e)])
            colors.append(COLORS["grid_major"] if round(e / GRID_M) % 5 == 0 else COLORS["grid"])
        self.stream.log("world/grid", rr.LineStrips2D(strips, colors=colors, radii=[-0.5], draw_order=0), static=True)

    def _log_styles(self) -> None:
        stream = self.stream
        for entity, (label, color) in PLOTS.items():
            stream.log(f"plots/{entity}", rr.SeriesLines(names=label, colors=[color], widths=1.5), static=True)
            if entity in PER_EPISODE:  # a dot per episode on the line (one series: the same name)
                stream.log(f"plots/{entity}", rr.SeriesPoints(names=label, colors=[color], markers="circle",
                                                              marker_sizes=3.0), static=True)
        stream.log("plots/human_reward", rr.SeriesPoints(names="human reward", colors=[COLORS["good"]],
                                                          markers="diamond", marker_sizes=4.0), static=True)

    def _log_scene_styles(self) -> None:
        """Colours, sizes and labels of the scene entities, once and static: each step then
        sends only positions."""
        self._styled = True
        stream, c = self.stream, COLORS
        # draw_order: higher is on top; the vehicle over everything, markers and old tracks under.
        static = [
            ("world/auv/truth", rr.Points2D.from_fields(colors=[c["truth"]], radii=[0.5], draw_order=8)),
            ("world/auv/estimate", rr.Points2D.from_fields(colors=[c["estimate"]], radii=[0.5], draw_order=8)),
            ("world/auv/estimate/uncertainty", rr.LineStrips2D.from_fields(colors=[c["uncertainty"]], radii=[0.15],
                                                                           draw_order=15)),
            ("world/auv/heading", rr.Arrows2D.from_fields(colors=[c["heading"]], radii=[0.25], draw_order=16)),
            ("world/los/P", rr.Points2D.from_fields(colors=[c["P"]], radii=[0.6], labels=["P"], draw_order=18)),
            ("world/los/S", rr.Points2D.from_fields(colors=[c["S"]], radii=[0.6], labels=["S"], draw_order=18)),
            ("world/los/d", rr.LineStrips2D.from_fields(colors=[c["d"]], radii=[0.15], draw_order=17)),
            ("world/los/sight", rr.LineStrips2D.from_fields(colors=[c["sight"]], radii=[0.1], draw_order=17)),
            ("world/auv/hull", rr.LineStrips2D.from_fields(colors=[c["hull"]], radii=[-2.0], draw_order=30)),  # ui points
            ("world/track/truth", rr.LineStrips2D.from_fields(colors=[c["track"]], radii=[-2.0], draw_order=10)),
            ("world/track/estimate", rr.LineStrips2D.from_fields(colors=[c["estimate"]], radii=[-1.0], draw_order=11)),
            (EARLIER_TRACKS, rr.LineStrips2D.from_fields(colors=[c["earlier"]], radii=[-0.75], draw_order=2)),
            ("world/human_reward", rr.Points2D.from_fields(draw_order=5)),
        ]
        for entity, style in static:
            stream.log(entity, style, static=True)

    def log_truth(self, north: float, east: float) -> None:
        """The true position (simulator ground truth), at the current timelines."""
        if self.stream is None:
            return
        if not self._styled:
            self._log_scene_styles()
        here = scene_xy(north, east)
        self._add("world/auv/truth", "point", here)
        self._extend_track("truth", here)

    def log_estimate(self, north: float, east: float, heading: float | None = None,
                     covariance: Sequence[Sequence[float]] | None = None) -> None:
        """The estimated (or vehicle-reported) position, its heading arrow (heading in rad from
        north) and its uncertainty ellipse (2x2 (north, east) covariance, m^2)."""
        if self.stream is None:
            return
        if not self._styled:
            self._log_scene_styles()
        here = scene_xy(north, east)
        self._add("world/auv/estimate", "point", here)
        self._extend_track("estimate", here)
        if heading is not None and math.isfinite(heading):
            self.log_heading(north, east, heading)
        if covariance is not None:
            ring = ellipse_points(north, east, covariance, self.cfg.uncertainty_sigma)
            if ring is not None:
                self._add("world/auv/estimate/uncertainty", "strip", ring)

    def log_heading(self, north: float, east: float, heading: float) -> None:
        """The heading arrow (rad from north, clockwise) from (north, east)."""
        if self.stream is None or not math.isfinite(heading):
            return
        length = self.cfg.heading_arrow_m
        self._add("world/auv/heading", "arrow",
                  (scene_xy(north, east), [length * math.sin(heading), -length * math.cos(heading)]))

    def log_vehicle(self, north: float, east: float, heading: float) -> None:
        """The vehicle's outline at its pose (heading in rad from north) and the follow view's
        frame (`world/follow`) at its position."""
        if self.stream is None or not all(math.isfinite(v) for v in (north, east, heading)):
            return
        if not self._styled:
            self._log_scene_styles()
        self._add("world/auv/hull", "strip", hull_outline(north, east, heading))
        self._add("world/follow", "translation", scene_xy(north, east))

    # ------------------------------------------------------------------ episodes in the scene
    def _extend_track(self, which: str, xy: list[float]) -> None:
        episode = self._now.get("episode")
        if episode != self._track_episode:
            self._end_episode_scene()
            self._track_episode = episode
        track = self._tracks.setdefault(which, _Track())
        if track.add(xy):
            self._add(f"world/track/{which}", "strip", track.strip())
        if self._markers and self._markers[0][0] < self._now.get("sim_time", 0.0) - self.cfg.human_reward_window_s - 1.0:
            self._send_markers()  # the oldest marker left the window (trimmed at most about once a second)

    def _send_markers(self) -> None:
        oldest = self._now.get("sim_time", 0.0) - self.cfg.human_reward_window_s
        self._markers = [m for m in self._markers[-MAX_MARKERS:] if m[0] >= oldest]
        self._add("world/human_reward", "markers", [(xy, color) for _, xy, color in self._markers])

    def _end_episode_scene(self) -> None:
        """The episode's track becomes a faded line among the earlier ones; its track and
        markers are cleared (at the current time)."""
        track = self._tracks.get("truth") or self._tracks.get("estimate")
        if track is not None and len(track.strip()) >= 2:
            self._add(EARLIER_TRACKS, "strip", track.strip())
        if self._tracks or self._markers:
            self._columns.send(self.stream)  # rows before the clear get the earlier row ids
            for entity in ("world/track", "world/human_reward"):
                self.stream.log(entity, rr.Clear(recursive=True))
        self._tracks, self._markers, self._track_episode = {}, [], None

    def log_los(self, north: float, east: float, point: Sequence[float], target: Sequence[float]) -> None:
        """P, S (each (north, east)), the d segment (vehicle -> P) and the sight line (-> S)."""
        if self.stream is None:
            return
        if not self._styled:
            self._log_scene_styles()
        here, p, s = scene_xy(north, east), scene_xy(*point), scene_xy(*target)
        self._add("world/los/P", "point", p)
        self._add("world/los/S", "point", s)
        self._add("world/los/d", "strip", [here, p])
        self._add("world/los/sight", "strip", [here, s])

    def log_scalar(self, name: str, value: float | None) -> None:
        """One sample of the time series `plots/<name>` (None and non-finite values are skipped)."""
        if self.stream is not None and value is not None and math.isfinite(value):
            self._add(f"plots/{name}", "scalar", float(value))

    # ------------------------------------------------------------------ the learner's API
    def log_step(self, step: int, episode: int, time_s: float, obs: Any, rudder: float,
                 env_reward: float, epsilon: float | None = None, loss: float | None = None) -> None:
        """One control step: `obs` is the bridge's Observation after the step, `rudder` the
        commanded angle (rad), `time_s` the vehicle clock (s since boot), `step` the global step
        counter. The scene every `scene_every` steps, the series every `plots_every`."""
        if self.stream is None:
            return
        self.set_time(time_s, step, episode)
        cfg = self.cfg
        if step % cfg.plots_every == 0:
            self.log_scalar("d", obs.d)
            self.log_scalar("cross_track", obs.cross_track)
            self.log_scalar("truth_cross_track", getattr(obs, "truth_cross_track", None))
            self.log_scalar("course_error", math.degrees(obs.course_error))
            self.log_scalar("rudder", math.degrees(rudder))
            self.log_scalar("env_reward", env_reward)
            self.log_scalar("epsilon", epsilon)
            self.log_scalar("loss", loss)
        if step % cfg.scene_every == 0:
            est = obs.estimate
            self.log_estimate(est.north, est.east, est.heading, est.position_covariance)
            pose = est
            if obs.truth is not None:
                self.log_truth(obs.truth.north, obs.truth.east)
                pose = obs.truth
            self.log_vehicle(pose.north, pose.east, pose.heading)
            self.log_los(est.north, est.east, obs.point, obs.target)

    def log_human_reward(self, value: float, time_s: float | None = None, *, step: int | None = None,
                         episode: int | None = None, position: Sequence[float] | None = None,
                         note: str = "") -> None:
        """A human reward: a sample of `plots/human_reward` and a line under `credits/<role>` at
        the vehicle time it judges (`time_s`), and a marker in the scene at `position` (north,
        east) when given, shown from now (when it is credited) for `human_reward_window_s`."""
        if self.stream is None:
            return
        now = {**self._now, **self._stamps(time_s, step, episode)}  # the judged moment, batched like a step
        self._add("plots/human_reward", "scalar", float(value), now)
        if position is not None:
            color = COLORS["good"] if value > 0 else COLORS["bad"]
            self._markers.append((self._now.get("sim_time", 0.0), scene_xy(*position), color))
            self._send_markers()
        when = f" at t={time_s:.1f}s" if time_s is not None else ""
        self._add(f"credits/{self.role}", "text", (f"human reward {value:+.2f}{when}" + (f": {note}" if note else ""),
                                                    "INFO"), now)

    def log_episode_end(self, episode: int, mean_abs_d: float, *, env_return: float | None = None,
                        steps: int | None = None, termination: str = "", step: int | None = None,
                        time_s: float | None = None, rudder_travel_deg_s: float | None = None) -> None:
        """The end of an episode: `plots/tracking_error` (mean |d|, m) on the episode timeline
        (and at the last step's time), `plots/episode_return`, `plots/rudder_travel` (deg/s), and
        a text line."""
        stream = self.stream
        if stream is None:
            return
        self.set_time(time_s, step, episode)
        self._end_episode_scene()
        if math.isfinite(mean_abs_d):
            stream.log("plots/tracking_error", rr.Scalars(float(mean_abs_d)))
        if env_return is not None and math.isfinite(env_return):
            stream.log("plots/episode_return", rr.Scalars(float(env_return)))
        if rudder_travel_deg_s is not None and math.isfinite(rudder_travel_deg_s):
            stream.log("plots/rudder_travel", rr.Scalars(float(rudder_travel_deg_s)))
        parts = [f"episode {episode} ended", termination and f"({termination})",
                 steps is not None and f"after {steps} steps", f"mean |d| {mean_abs_d:.2f} m"]
        if env_return is not None:
            parts.append(f"return {env_return:.1f}")
        if rudder_travel_deg_s is not None:
            parts.append(f"rudder travel {rudder_travel_deg_s:.1f} deg/s")
        stream.log(self._events, rr.TextLog(" ".join(p for p in parts if p), level=rr.TextLogLevel.INFO))

    def log_event(self, text: str, level: str | int = "INFO", time_s: float | None = None) -> None:
        """A line in the event log (`events/<role>`) at the current time (or vehicle time
        `time_s`); level: a rerun or logging level name, or a logging level number."""
        stream = self.stream
        if stream is None:
            return
        changed = self._at(time_s, None, None)
        stream.log(self._events, rr.TextLog(str(text), level=_level(level)))
        self._back(changed)


def _level(level: str | int) -> rr.TextLogLevel:
    name = logging.getLevelName(level) if isinstance(level, int) else str(level).upper()
    return getattr(rr.TextLogLevel, LEVELS.get(name, "INFO"))


def _port_of(url: str) -> int:
    from urllib.parse import urlsplit

    try:
        return urlsplit(url).port or 9876
    except ValueError:
        return 9876


def severity_level(severity: int) -> str:
    """The rerun TextLog level of a MAVLink STATUSTEXT severity."""
    if severity <= _mav.MAV_SEVERITY_CRITICAL:
        return "CRITICAL"
    if severity == _mav.MAV_SEVERITY_ERROR:
        return "ERROR"
    if severity == _mav.MAV_SEVERITY_WARNING:
        return "WARN"
    return "DEBUG" if severity >= _mav.MAV_SEVERITY_DEBUG else "INFO"
