"""Target paths in local NED (north, east metres): the paper's line and sinusoid, and polylines.

Each path has a *path frame*: origin at its start, x axis along `base_course`, y to starboard
(Fossen's along/cross-track frame). A path point is a `PathPoint`; two are defined:

- `paper_point` is the paper's P: "the intersection of the perpendicular to the horizontal axis
  at the position of the AUV and the target path", i.e. the path point at the vehicle's own x in
  the path frame. For a line it is also the nearest point; on a sinusoid it is not.
- `nearest_point` is the true nearest point (sinusoid: coarse search then Newton).

Paths continue beyond their ends (a line and a polyline's end legs along their direction, the
sinusoid by its formula), so guidance is defined before the start and after the end;
`is_finished` says when the end is passed. Everything is pure-Python floats: these run every
control step.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Sequence

from autopilot_bridge.geometry import from_frame, starboard_offset, to_frame, wrap_angle

if TYPE_CHECKING:
    from auv_sil.sections.path import PathConfig


@dataclass(frozen=True, slots=True)
class PathPoint:
    """A point of a path, seen from the vehicle that asked for it."""

    north: float
    """Position of the point, m north of the origin."""
    east: float
    """Position of the point, m east of the origin."""
    tangent_course: float
    """Direction of travel along the path at the point, rad from north clockwise, (-pi, pi]."""
    slope: float
    """The paper's k: tangent slope dy/dx in the path frame (0 for lines and polylines)."""
    along_track: float
    """Progress at the point, m: the path-frame x for line and sinusoid (for the sinusoid this is
    distance along the base axis, not arc length), the arc length from the first waypoint for a
    polyline. It runs from 0 at the start to `Path.length` at the end."""
    signed_distance: float
    """Distance from the point to the vehicle, m; > 0 when the vehicle is to starboard (right)
    of the direction of travel. For a sinusoid's paper point it is the path-frame y offset."""


class Path(abc.ABC):
    """A target path. Subclasses set `base_course` (rad), `length` (m, end value of along_track)
    and `start` ((north, east))."""

    base_course: float
    length: float
    start: tuple[float, float]

    @abc.abstractmethod
    def paper_point(self, north: float, east: float) -> PathPoint:
        """The paper's P for a vehicle at (north, east)."""

    @abc.abstractmethod
    def nearest_point(self, north: float, east: float) -> PathPoint:
        """The path point nearest to (north, east)."""

    @abc.abstractmethod
    def is_finished(self, north: float, east: float) -> bool:
        """True once a vehicle at (north, east) has passed the end of the path."""

    @abc.abstractmethod
    def sample(self, n: int = 200) -> list[tuple[float, float]]:
        """At least `n` (>= 2) points (north, east) from start to end, for drawing the path."""

    def frame_course(self, point: PathPoint) -> float:
        """Course the RL state's angles are measured from at `point` (see features.rl_state):
        the path frame's x axis for line and sinusoid (the paper's horizontal axis)."""
        return self.base_course

    @property
    def arc_length(self) -> float:
        """Length of the path measured along it, m."""
        return self.length


def _linspace(a: float, b: float, n: int) -> list[float]:
    n = max(2, n)
    return [a + (b - a) * i / (n - 1) for i in range(n)]


class StraightLine(Path):
    """The paper's straight line: from `start` along `course` (rad) for `length` m."""

    def __init__(self, start_north: float, start_east: float, course: float, length: float):
        if not length > 0:
            raise ValueError(f"line length must be > 0, got {length}")
        self.start = (float(start_north), float(start_east))
        self.base_course = wrap_angle(course)
        self.length = float(length)
        self._cos, self._sin = math.cos(self.base_course), math.sin(self.base_course)

    def _frame(self, north: float, east: float) -> tuple[float, float]:
        return to_frame(north - self.start[0], east - self.start[1], self.base_course)

    def paper_point(self, north: float, east: float) -> PathPoint:
        """The foot of the perpendicular (also the nearest point)."""
        x, y = self._frame(north, east)
        return PathPoint(self.start[0] + x * self._cos, self.start[1] + x * self._sin,
                         self.base_course, 0.0, x, y)

    def nearest_point(self, north: float, east: float) -> PathPoint:
        """The same as `paper_point` for a line."""
        return self.paper_point(north, east)

    def is_finished(self, north: float, east: float) -> bool:
        """Past the perpendicular through the end point."""
        return self._frame(north, east)[0] >= self.length

    def sample(self, n: int = 2) -> list[tuple[float, float]]:
        """`n` equally spaced points from start to end."""
        return [(self.start[0] + s * self._cos, self.start[1] + s * self._sin)
                for s in _linspace(0.0, self.length, n)]


class Sinusoid(Path):
    """The paper's sinusoid: y = A sin(2 pi x / wavelength) in the path frame, x in [0, length].

    The path frame starts at `start` with x along `base_course` (rad) and y to starboard, so a
    positive amplitude first swings to starboard. `length` is measured along x.
    """

    def __init__(self, start_north: float, start_east: float, base_course: float,
                 amplitude: float, wavelength: float, length: float):
        if not (wavelength > 0 and length > 0 and amplitude >= 0):
            raise ValueError("sinusoid needs wavelength > 0, length > 0, amplitude >= 0")
        self.start = (float(start_north), float(start_east))
        self.base_course = wrap_angle(base_course)
        self.amplitude, self.wavelength, self.length = float(amplitude), float(wavelength), float(length)
        self._w = 2.0 * math.pi / self.wavelength

    def _frame(self, north: float, east: float) -> tuple[float, float]:
        return to_frame(north - self.start[0], east - self.start[1], self.base_course)

    def y(self, x: float) -> float:
        """Path-frame y of the curve at path-frame x."""
        return self.amplitude * math.sin(self._w * x)

    def slope(self, x: float) -> float:
        """The paper's k = dy/dx at path-frame x."""
        return self.amplitude * self._w * math.cos(self._w * x)

    def _point(self, x: float, signed_distance: float) -> PathPoint:
        k = self.slope(x)
        dn, de = from_frame(x, self.y(x), self.base_course)
        return PathPoint(self.start[0] + dn, self.start[1] + de,
                         wrap_angle(self.base_course + math.atan(k)), k, x, signed_distance)

    def paper_point(self, north: float, east: float) -> PathPoint:
        """The curve point at the vehicle's path-frame x; signed distance = y_vehicle - y(x)."""
        x, y = self._frame(north, east)
        return self._point(x, y - self.y(x))

    def nearest_point(self, north: float, east: float) -> PathPoint:
        """Coarse search within the paper point's distance, then safeguarded Newton from each
        local minimum of the samples; never farther than the paper point."""
        xa, ya = self._frame(north, east)
        d_paper = abs(ya - self.y(xa))
        if d_paper == 0.0:
            return self._point(xa, 0.0)
        h = self.wavelength / 32.0
        best_x, best = xa, d_paper * d_paper
        for x0 in self._coarse_minima(xa, ya, d_paper, h):
            x = self._refine(xa, ya, x0, h)
            d2 = self._dist2(x, xa, ya)
            if d2 < best:
                best_x, best = x, d2
        dx, dy = xa - best_x, ya - self.y(best_x)
        cross = dy - self.slope(best_x) * dx
        return self._point(best_x, math.copysign(math.hypot(dx, dy), cross))

    def _dist2(self, x: float, xa: float, ya: float) -> float:
        dy = self.y(x) - ya
        return (x - xa) * (x - xa) + dy * dy

    def _coarse_minima(self, xa: float, ya: float, radius: float, h: float) -> list[float]:
        """Local minima of the squared distance sampled on [xa - radius, xa + radius], where
        the nearest point must lie; the best three, best first."""
        steps = min(128, max(2, math.ceil(2.0 * radius / h)))
        xs = [xa - radius + 2.0 * radius * i / steps for i in range(steps + 1)]
        d2 = [self._dist2(x, xa, ya) for x in xs]
        minima = [i for i in range(1, steps) if d2[i] <= d2[i - 1] and d2[i] <= d2[i + 1]]
        minima.sort(key=d2.__getitem__)
        return [xs[i] for i in minima[:3]]

    def _refine(self, xa: float, ya: float, x0: float, half_width: float) -> float:
        """Root of g = d(dist^2)/dx / 2 in [x0 -+ half_width]: Newton, bisecting when Newton
        leaves the bracket or the curvature is not positive."""
        a, w = self.amplitude, self._w

        def g_and_h(x: float) -> tuple[float, float]:
            s, c = math.sin(w * x), math.cos(w * x)
            f, f1 = a * s - ya, a * w * c
            return (x - xa) + f * f1, 1.0 + f1 * f1 - f * a * w * w * s

        lo, hi = x0 - half_width, x0 + half_width
        if g_and_h(lo)[0] > 0.0 or g_and_h(hi)[0] < 0.0:
            return x0
        x = x0
        for _ in range(40):
            g, h = g_and_h(x)
            if g == 0.0:
                return x
            lo, hi = (x, hi) if g < 0.0 else (lo, x)
            x_new = x - g / h if h > 0.0 else lo - 1.0
            if not lo < x_new < hi:
                x_new = 0.5 * (lo + hi)
            if abs(x_new - x) < 1e-10:
                return x_new
            x = x_new
        return x

    def is_finished(self, north: float, east: float) -> bool:
        """Past the path-frame x = length."""
        return self._frame(north, east)[0] >= self.length

    def sample(self, n: int = 200) -> list[tuple[float, float]]:
        """`n` points equally spaced along x."""
        out = []
        for x in _linspace(0.0, self.length, n):
            dn, de = from_frame(x, self.y(x), self.base_course)
            out.append((self.start[0] + dn, self.start[1] + de))
        return out

    @cached_property
    def arc_length(self) -> float:
        """Arc length over x in [0, length] (Simpson's rule)."""
        n = 2 * max(100, math.ceil(self.length / self.wavelength * 64))
        h = self.length / n
        f = lambda x: math.sqrt(1.0 + self.slope(x) ** 2)  # noqa: E731
        total = f(0.0) + f(self.length) + sum((4 if i % 2 else 2) * f(i * h) for i in range(1, n))
        return total * h / 3.0


class Polyline(Path):
    """Straight legs through waypoints (north, east); the first and last legs extend beyond the ends.

    Choices for a polyline: `paper_point` is the nearest point (the paper defines P only for a
    graph y(x); a lawnmower is not one), `slope` is 0 (each leg is its own path frame) and
    `frame_course` is the current leg's course, so each leg looks like the paper's line task.
    `base_course` is the first leg's course. Ties between legs go to the later leg, so at a
    corner guidance already looks along the next leg.
    """

    def __init__(self, points: Sequence[Sequence[float]]):
        pts: list[tuple[float, float]] = []
        for p in points:
            q = (float(p[0]), float(p[1]))
            if not pts or q != pts[-1]:
                pts.append(q)
        if len(pts) < 2:
            raise ValueError("a polyline needs at least 2 distinct points")
        self.points = tuple(pts)
        self._legs: list[tuple[float, float, float, float, float, float, float]] = []
        s = 0.0
        for (an, ae), (bn, be) in zip(pts, pts[1:]):
            seg = math.hypot(bn - an, be - ae)
            tn, te = (bn - an) / seg, (be - ae) / seg
            self._legs.append((an, ae, tn, te, seg, s, wrap_angle(math.atan2(te, tn))))
            s += seg
        self.start = pts[0]
        self.length = s
        self.base_course = self._legs[0][6]

    def nearest_point(self, north: float, east: float) -> PathPoint:
        """Nearest point over all legs (end legs extended)."""
        last = len(self._legs) - 1
        best = None
        for i, (an, ae, tn, te, seg, s0, course) in enumerate(self._legs):
            dn, de = north - an, east - ae
            t = dn * tn + de * te
            if i > 0 and t < 0.0:
                t = 0.0
            if i < last and t > seg:
                t = seg
            rn, re = dn - t * tn, de - t * te
            d2 = rn * rn + re * re
            if best is None or d2 <= best[0]:
                best = (d2, i, t, rn, re)
        d2, i, t, rn, re = best  # type: ignore[misc]
        an, ae, tn, te, seg, s0, course = self._legs[i]
        d = math.copysign(math.sqrt(d2), starboard_offset(tn, te, rn, re))
        return PathPoint(an + t * tn, ae + t * te, course, 0.0, s0 + t, d)

    def paper_point(self, north: float, east: float) -> PathPoint:
        """The nearest point (see the class docstring)."""
        return self.nearest_point(north, east)

    def frame_course(self, point: PathPoint) -> float:
        """The course of the leg `point` lies on."""
        return point.tangent_course

    def is_finished(self, north: float, east: float) -> bool:
        """The nearest point is at or past the last waypoint."""
        return self.nearest_point(north, east).along_track >= self.length

    def point_at(self, along_track: float) -> tuple[float, float]:
        """(north, east) at arc length `along_track` (clamped to [0, length])."""
        s = min(max(along_track, 0.0), self.length)
        for an, ae, tn, te, seg, s0, _ in self._legs:
            if s <= s0 + seg:
                return an + (s - s0) * tn, ae + (s - s0) * te
        return self.points[-1]

    def sample(self, n: int = 2) -> list[tuple[float, float]]:
        """Every waypoint plus `n` points equally spaced by arc length, in path order."""
        marks = sorted(set(_linspace(0.0, self.length, n)) | {leg[5] for leg in self._legs})
        return [self.point_at(s) for s in marks]


def lawnmower(start_north: float, start_east: float, course: float, legs: int, spacing_m: float,
              leg_length_m: float, first_turn: str = "starboard") -> Polyline:
    """A lawnmower (boustrophedon) survey: `legs` parallel legs of `leg_length_m`, alternately
    along `course` (rad) and back, stepping `spacing_m` to `first_turn` (starboard|port) of
    `course` between legs."""
    if legs < 1 or spacing_m <= 0 or leg_length_m <= 0:
        raise ValueError("lawnmower needs legs >= 1, spacing_m > 0, leg_length_m > 0")
    if first_turn not in ("starboard", "port"):
        raise ValueError(f"first_turn must be starboard or port, got {first_turn!r}")
    side = course + (math.pi / 2 if first_turn == "starboard" else -math.pi / 2)
    sn, se = spacing_m * math.cos(side), spacing_m * math.sin(side)
    ln, le = leg_length_m * math.cos(course), leg_length_m * math.sin(course)
    n, e = float(start_north), float(start_east)
    points = [(n, e)]
    for i in range(legs):
        sign = 1.0 if i % 2 == 0 else -1.0
        n, e = n + sign * ln, e + sign * le
        points.append((n, e))
        if i < legs - 1:
            n, e = n + sn, e + se
            points.append((n, e))
    return Polyline(points)


def make_path(cfg: PathConfig) -> Path:
    """The path a `path` config section describes (degrees in config, radians here)."""
    direction = math.radians(cfg.direction_deg)
    if cfg.task == "line":
        return StraightLine(cfg.start_north, cfg.start_east, direction, cfg.length_m)
    if cfg.task == "sinusoid":
        return Sinusoid(cfg.start_north, cfg.start_east, direction, cfg.amplitude_m,
                        cfg.wavelength_m, cfg.length_m)
    if cfg.task == "waypoints":
        if cfg.waypoints:
            return Polyline(cfg.waypoints)
        return lawnmower(cfg.start_north, cfg.start_east, direction, cfg.lawnmower_legs,
                         cfg.lawnmower_spacing_m, cfg.lawnmower_leg_length_m,
                         cfg.lawnmower_first_turn)
    raise ValueError(f"unknown path task {cfg.task!r}")
