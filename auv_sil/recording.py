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
rerun's 2D view (whose y axis points down): `world/path` (static LineStrips2D),
`world/auv/truth` (Points2D, from SIM_STATE), `world/auv/estimate` (Points2D, the EKF or the
vehicle's own position report) with `world/auv/estimate/uncertainty` (the position covariance
as a LineStrips2D ellipse at `recording.uncertainty_sigma`), `world/auv/heading` (Arrows2D),
`world/los/S`, `world/los/P` (Points2D), `world/los/d` (the segment from the vehicle to P) and
`world/los/sight` (vehicle to S), `world/human_reward` (a marker per human reward).
Time series under `plots/` (Scalars): d, cross_track, truth_cross_track (m), course_error,
rudder (deg: degrees at the display edge), env_reward, epsilon, loss, human_reward, and per
episode tracking_error (mean |d|, m) and episode_return. Text under `events/<role>` (TextLog).

Timelines: `sim_time` (duration: the vehicle's clock, seconds since it booted, the same clock
the MAVLink messages and the station's reward stamps carry), `step` (sequence: the learner's
global step counter) and `episode` (sequence); rerun adds `log_time` (wall clock) to what is
logged one row at a time, and replays add `wall_time` (the tlog's receive time).

Bounded memory
--------------
Nothing grows in this process. Per-step rows wait in a small buffer of at most
`recording.batch_steps` steps (and at most `recording.flush_tick_s`) and go out with
`send_columns`, ~20x cheaper per row than `log`; the SDK's batcher then writes them to the file
or the viewer. Tracks are drawn by the viewer from the per-step points (the blueprint's visible
time range of `recording.trail_s`), not by re-sending growing polylines. A Recorder with no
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
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb

log = logging.getLogger("auv_sil.recording")

SCENE_ROLES = ("learner", "follow", "replay")
"""Roles that own the scene (path, styles, blueprint) unless told otherwise."""

TRAIL_ENTITIES = ("/world/auv/truth", "/world/auv/estimate")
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
}
COLORS = {
    "path": (160, 160, 160), "truth": (60, 180, 90), "estimate": (70, 130, 230),
    "uncertainty": (70, 130, 230, 140), "heading": (70, 130, 230), "S": (255, 160, 0),
    "P": (240, 220, 40), "d": (230, 80, 60), "sight": (255, 160, 0, 120),
    "good": (40, 200, 80), "bad": (230, 50, 50),
}
LEVELS = {"CRITICAL": rr.TextLogLevel.CRITICAL, "ERROR": rr.TextLogLevel.ERROR,
          "WARN": rr.TextLogLevel.WARN, "WARNING": rr.TextLogLevel.WARN,
          "INFO": rr.TextLogLevel.INFO, "DEBUG": rr.TextLogLevel.DEBUG,
          "TRACE": rr.TextLogLevel.TRACE}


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
    """Merge the parts of one recording into one .rrd (what `rerun rrd merge` does)."""
    from rerun.chunk import LazyChunkStream, RrdReader

    with warnings.catch_warnings():  # parts have no footer by default: read whole, as intended
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        readers = [RrdReader(p) for p in parts]
    if not readers:
        raise ValueError("no parts to merge")
    stores = {(s.application_id, s.recording_id) for r in readers for s in r.recordings()}
    if len(stores) != 1:
        raise ValueError(f"parts belong to {len(stores)} recordings, not one: {sorted(stores)}")
    application_id, recording_id = stores.pop()
    LazyChunkStream.merge(*(r.stream() for r in readers)).write_rrd(
        out, application_id=application_id, recording_id=recording_id)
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


MARKER_RADIUS = 1.2
"""Radius of a human-reward marker in the 2D scene, m."""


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


def default_blueprint(cfg: Any, control_period_s: float = 0.1) -> rrb.Blueprint:
    """The 2D scene with track trails, the time series and the event log."""
    if cfg.trail_s > 0:
        trail = rrb.VisibleTimeRanges([
            rrb.VisibleTimeRange("sim_time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-cfg.trail_s),
                                 end=rrb.TimeRangeBoundary.cursor_relative()),
            rrb.VisibleTimeRange("step", start=rrb.TimeRangeBoundary.cursor_relative(
                seq=-max(1, round(cfg.trail_s / control_period_s))), end=rrb.TimeRangeBoundary.cursor_relative()),
        ])
    else:
        trail = rrb.VisibleTimeRanges([
            rrb.VisibleTimeRange(name, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
            for name in ("sim_time", "step", "episode")])
    every_event = rrb.VisibleTimeRanges([
        rrb.VisibleTimeRange(name, start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.cursor_relative())
        for name in ("sim_time", "step", "episode")])
    overrides: dict[str, Any] = {entity: trail for entity in TRAIL_ENTITIES}
    overrides["/world/human_reward"] = every_event

    def series(name: str, *entities: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/plots",
                                  contents=[f"$origin/{e}" for e in entities])

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="scene (north up, m)", origin="/world", overrides=overrides),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                series("cross-track", "d", "cross_track", "truth_cross_track"),
                series("course and rudder", "course_error", "rudder"),
                series("reward", "env_reward", "human_reward"),
                series("learning", "epsilon", "loss"),
                series("per episode", "tracking_error", "episode_return"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time"),
    )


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
            elif kind == "marker":  # (position, color, label)
                columns = rr.Points2D.columns(
                    positions=np.asarray([v[0] for v in values], dtype=np.float32),
                    colors=[v[1] for v in values], labels=[v[2] for v in values],
                    radii=np.full(len(values), MARKER_RADIUS, dtype=np.float32))
            elif kind == "text":  # (text, level)
                columns = rr.TextLog.columns(text=[v[0] for v in values], level=[v[1] for v in values])
            else:  # arrow: (origin, vector)
                pairs = np.asarray(values, dtype=np.float32)
                columns = rr.Arrows2D.columns(origins=pairs[:, 0], vectors=pairs[:, 1])
            stream.send_columns(entity, indexes=indexes, columns=columns)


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
        blueprint = default_blueprint(cfg, control_period_s) if owns_scene else None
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
                                                      colors=[COLORS["path"]], radii=[0.3]), static=True)

    def _log_styles(self) -> None:
        stream = self.stream
        for entity, (label, color) in PLOTS.items():
            stream.log(f"plots/{entity}", rr.SeriesLines(names=label, colors=[color], widths=1.5), static=True)
        stream.log("plots/human_reward", rr.SeriesPoints(names="human reward", colors=[COLORS["good"]],
                                                          markers="diamond", marker_sizes=4.0), static=True)
        stream.log("plots/tracking_error", rr.SeriesLines(
            names="tracking error, mean |d| per episode (m)", colors=[(230, 80, 60)], widths=2.0), static=True)
        stream.log("plots/tracking_error", rr.SeriesPoints(colors=[(230, 80, 60)], markers="circle",
                                                            marker_sizes=3.0), static=True)

    def _log_scene_styles(self) -> None:
        """Colours, sizes and labels of the scene entities, once and static: each step then
        sends only positions."""
        self._styled = True
        stream, c = self.stream, COLORS
        static = [
            ("world/auv/truth", rr.Points2D.from_fields(colors=[c["truth"]], radii=[0.5])),
            ("world/auv/estimate", rr.Points2D.from_fields(colors=[c["estimate"]], radii=[0.5])),
            ("world/auv/estimate/uncertainty", rr.LineStrips2D.from_fields(colors=[c["uncertainty"]], radii=[0.15])),
            ("world/auv/heading", rr.Arrows2D.from_fields(colors=[c["heading"]], radii=[0.25])),
            ("world/los/P", rr.Points2D.from_fields(colors=[c["P"]], radii=[0.6], labels=["P"])),
            ("world/los/S", rr.Points2D.from_fields(colors=[c["S"]], radii=[0.6], labels=["S"])),
            ("world/los/d", rr.LineStrips2D.from_fields(colors=[c["d"]], radii=[0.15])),
            ("world/los/sight", rr.LineStrips2D.from_fields(colors=[c["sight"]], radii=[0.1])),
        ]
        for entity, style in static:
            stream.log(entity, style, static=True)

    def log_truth(self, north: float, east: float) -> None:
        """The true position (simulator ground truth), at the current timelines."""
        if self.stream is None:
            return
        if not self._styled:
            self._log_scene_styles()
        self._add("world/auv/truth", "point", scene_xy(north, east))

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
            if obs.truth is not None:
                self.log_truth(obs.truth.north, obs.truth.east)
            self.log_los(est.north, est.east, obs.point, obs.target)

    def log_human_reward(self, value: float, time_s: float | None = None, *, step: int | None = None,
                         episode: int | None = None, position: Sequence[float] | None = None,
                         note: str = "") -> None:
        """A human reward: a sample of `plots/human_reward` and a text line at the vehicle time it
        judges (`time_s`), and a marker in the scene at `position` (north, east) when given."""
        if self.stream is None:
            return
        now = {**self._now, **self._stamps(time_s, step, episode)}  # the judged moment, batched like a step
        self._add("plots/human_reward", "scalar", float(value), now)
        if position is not None:
            color = COLORS["good"] if value > 0 else COLORS["bad"]
            self._add("world/human_reward", "marker", (scene_xy(*position), color, f"{value:+.1f}"), now)
        when = f" at t={time_s:.1f}s" if time_s is not None else ""
        self._add(self._events, "text", (f"human reward {value:+.2f}{when}" + (f": {note}" if note else ""),
                                         "INFO"), now)

    def log_episode_end(self, episode: int, mean_abs_d: float, *, env_return: float | None = None,
                        steps: int | None = None, termination: str = "", step: int | None = None,
                        time_s: float | None = None) -> None:
        """The end of an episode: `plots/tracking_error` (mean |d|, m) on the episode timeline
        (and at the last step's time), `plots/episode_return`, and a text line."""
        stream = self.stream
        if stream is None:
            return
        self.set_time(time_s, step, episode)
        if math.isfinite(mean_abs_d):
            stream.log("plots/tracking_error", rr.Scalars(float(mean_abs_d)))
        if env_return is not None and math.isfinite(env_return):
            stream.log("plots/episode_return", rr.Scalars(float(env_return)))
        parts = [f"episode {episode} ended", termination and f"({termination})",
                 steps is not None and f"after {steps} steps", f"mean |d| {mean_abs_d:.2f} m"]
        if env_return is not None:
            parts.append(f"return {env_return:.1f}")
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
    if isinstance(level, int):
        return LEVELS[logging.getLevelName(level)] if logging.getLevelName(level) in LEVELS else rr.TextLogLevel.INFO
    return LEVELS.get(str(level).upper(), rr.TextLogLevel.INFO)


def _port_of(url: str) -> int:
    from urllib.parse import urlsplit

    try:
        return urlsplit(url).port or 9876
    except ValueError:
        return 9876
