"""Plane geometry in local NED: x = north, y = east, angles from north clockwise, in radians.

Pure-Python floats on purpose: these run every control step, where numpy's per-call overhead on
two-element arrays costs more than the arithmetic.
"""

from __future__ import annotations

import math

TAU = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """`angle` wrapped to (-pi, pi]. Exact and idempotent (math.remainder is exact)."""
    r = math.remainder(angle, TAU)
    return r if r > -math.pi else r + TAU


def angle_difference(a: float, b: float) -> float:
    """a - b wrapped to (-pi, pi]: how far to turn clockwise from b to reach a."""
    return wrap_angle(a - b)


def course_of(d_north: float, d_east: float) -> float:
    """Course (from north, clockwise) of the vector (d_north, d_east); 0 for the zero vector."""
    return wrap_angle(math.atan2(d_east, d_north))


def to_frame(d_north: float, d_east: float, frame_course: float) -> tuple[float, float]:
    """NED offset expressed in a frame whose x axis points along `frame_course`.

    y is to starboard (right) of x, as in Fossen's along/cross-track errors (x_e, y_e).
    """
    c, s = math.cos(frame_course), math.sin(frame_course)
    return d_north * c + d_east * s, -d_north * s + d_east * c


def from_frame(x: float, y: float, frame_course: float) -> tuple[float, float]:
    """Inverse of `to_frame`: frame coordinates (x along `frame_course`, y starboard) to NED."""
    c, s = math.cos(frame_course), math.sin(frame_course)
    return x * c - y * s, x * s + y * c


def starboard_offset(t_north: float, t_east: float, d_north: float, d_east: float) -> float:
    """Cross product t x d: > 0 when d points to starboard (right) of the direction t."""
    return t_north * d_east - t_east * d_north


def mirror_point(north: float, east: float, line_north: float, line_east: float,
                 line_course: float) -> tuple[float, float]:
    """Reflection of a point about the line through (line_north, line_east) along `line_course`."""
    x, y = to_frame(north - line_north, east - line_east, line_course)
    dn, de = from_frame(x, -y, line_course)
    return line_north + dn, line_east + de


def mirror_course(course: float, line_course: float) -> float:
    """Reflection of a course about a line along `line_course`."""
    return wrap_angle(2.0 * line_course - course)
