"""The rerun layout (blueprint) of a run's recording: what a person sees when it opens.

Left, two 2D views of the same scene, north up: the whole path, and one that follows the vehicle
(its origin is `world/follow`, a frame the recorder moves with the vehicle, so the vehicle stays
in the middle at a fixed scale); below them the event log and, in a tab, the human-reward
credits. Right, one unit per plot: three scopes over the last `recording.plot_window_s` of the
time cursor (distance to the path, course error and rudder, reward per step) and the learning
over the whole run (tracking error and return per episode, epsilon, TD loss). Legends are hidden
(the view names say which colour is which). The time panel follows the newest data, so a file
opens at its end and a live viewer keeps up.
"""

from __future__ import annotations

from typing import Any

from auv_sil.lazy_import import lazy

rrb = lazy("rerun.blueprint", globals(), "rrb")  # rerun is imported when a layout is first built

GRID_M = 10.0
"""Spacing of the scene's grid lines (world/grid), m."""

EARLIER_TRACKS = "/world/earlier_tracks"
"""One faded polyline per finished episode, shown from the start of the run up to the cursor."""
TRAIL_ENTITIES = ("/world/auv/truth", "/world/auv/estimate")
"""Per-step dots, shown `recording.trail_s` behind the cursor."""


def _up_to_cursor(start: Any) -> rrb.VisibleTimeRanges:
    return rrb.VisibleTimeRanges([
        rrb.VisibleTimeRange(name, start=start(name), end=rrb.TimeRangeBoundary.cursor_relative())
        for name in ("sim_time", "step", "episode")])


def _trail(cfg: Any, control_period_s: float) -> rrb.VisibleTimeRanges:
    """The last `trail_s` seconds (and as many steps) behind the cursor; 0: all of it."""
    if cfg.trail_s <= 0:
        return _up_to_cursor(lambda name: rrb.TimeRangeBoundary.infinite())
    steps = max(1, round(cfg.trail_s / control_period_s))
    return _up_to_cursor(lambda name: rrb.TimeRangeBoundary.cursor_relative(
        seconds=-cfg.trail_s) if name == "sim_time" else rrb.TimeRangeBoundary.cursor_relative(seq=-steps))


def _scene_overrides(cfg: Any, control_period_s: float) -> dict[str, Any]:
    trail = _trail(cfg, control_period_s)
    overrides: dict[str, Any] = {entity: trail for entity in TRAIL_ENTITIES}
    overrides[EARLIER_TRACKS] = _up_to_cursor(lambda name: rrb.TimeRangeBoundary.infinite())
    return overrides


def _plot(name: str, *entities: str, window_s: float | None = None) -> rrb.TimeSeriesView:
    """One plot of `plots/<entity>` series over `window_s` before the cursor (None: from the
    start of the run to the cursor)."""
    start = (rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s) if window_s
             else rrb.TimeRangeBoundary.infinite())
    end = rrb.TimeRangeBoundary.cursor_relative(seconds=window_s / 20 if window_s else 0.0)
    axis = rrb.TimeAxis(link=rrb.components.LinkAxis.Independent, view_range=rrb.TimeRange(start=start, end=end))
    return rrb.TimeSeriesView(name=name, origin="/plots", contents=[f"$origin/{e}" for e in entities],
                              plot_legend=rrb.PlotLegend(visible=False), axis_x=axis)


def default_blueprint(cfg: Any, control_period_s: float = 0.1, replay: bool = False) -> rrb.Blueprint:
    """The layout of a run's recording (cfg: the `recording` section). replay: a tlog replay,
    which has the steering servo's PWM instead of the learner's epsilon."""
    overrides = _scene_overrides(cfg, control_period_s)
    half = cfg.follow_view_m / 2
    grid = f"grid {GRID_M:g} m"
    scene = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(name=f"whole path (north up, {grid})", origin="/world",
                              contents=["/world/**", "-/world/follow"], overrides=overrides),
            rrb.Spatial2DView(name=f"following the vehicle ({grid})", origin="/world/follow",
                              contents=["/world/**"], overrides=overrides,
                              visual_bounds=rrb.VisualBounds2D(x_range=[-half, half], y_range=[-half * 0.7, half * 0.7])),
        ),
        rrb.Tabs(rrb.TextLogView(name="events", origin="/events"),
                 rrb.TextLogView(name="human rewards", origin="/credits")),
        row_shares=[3, 1],
    )
    window = cfg.plot_window_s
    learning = [
        _plot("tracking error per episode, mean |d| (m)", "tracking_error"),
        _plot("return per episode", "episode_return"),
        _plot("rudder travel per episode (deg/s)", "rudder_travel"),
        _plot("steering servo (us)", "rudder_pwm", window_s=window) if replay else _plot("epsilon", "epsilon"),
        _plot("TD loss", "loss"),
    ]
    plots = rrb.Vertical(
        _plot("distance to path (m): red d (estimate), green truth", "d", "truth_cross_track", window_s=window),
        _plot("degrees: orange course error c_d - c, purple rudder", "course_error", "rudder", window_s=window),
        _plot("reward per step: teal environment, green diamonds human", "env_reward", "human_reward", window_s=window),
        rrb.Horizontal(*learning[:3]),
        rrb.Horizontal(*learning[3:]),
    )
    return rrb.Blueprint(
        rrb.Horizontal(scene, plots, column_shares=[3, 2]),
        rrb.TimePanel(timeline="sim_time", play_state="following", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
