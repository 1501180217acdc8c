"""Property tests of autopilot_bridge.geometry and autopilot_bridge.paths, and of the path config."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_sil.config import ConfigError, load_config
from autopilot_bridge.geometry import (from_frame, mirror_point, to_frame,
                                       wrap_angle)
from autopilot_bridge.paths import (Polyline, Sinusoid, StraightLine, lawnmower, make_path)

FAST = settings(deadline=None, max_examples=60)
coord = st.floats(-200.0, 200.0)
offset = st.floats(-40.0, 40.0)
angle = st.floats(-4 * math.pi, 4 * math.pi)


# ---------------------------------------------------------------- geometry

@FAST
@given(st.floats(-1e6, 1e6))
def test_wrap_angle_range_and_idempotence(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert wrap_angle(w) == w
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_angle_edges():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    assert wrap_angle(0.0) == 0.0


@FAST
@given(coord, coord, angle)
def test_frame_round_trip(n, e, c):
    x, y = to_frame(n, e, c)
    back = from_frame(x, y, c)
    assert back == pytest.approx((n, e), abs=1e-9)
    assert math.hypot(x, y) == pytest.approx(math.hypot(n, e), abs=1e-9)


def test_frame_y_is_starboard():
    assert to_frame(0.0, 1.0, 0.0) == pytest.approx((0.0, 1.0))  # east is right of north
    assert to_frame(0.0, 1.0, math.pi / 2)[1] == pytest.approx(0.0, abs=1e-12)
    assert to_frame(-1.0, 0.0, math.pi / 2)[1] == pytest.approx(1.0)  # south is right of east


# ---------------------------------------------------------------- straight line

@st.composite
def lines(draw):
    return StraightLine(draw(coord), draw(coord), draw(angle), draw(st.floats(1.0, 500.0)))


@FAST
@given(lines(), st.floats(-50.0, 550.0))
def test_line_distance_zero_on_path(line, s):
    n = line.start[0] + s * math.cos(line.base_course)
    e = line.start[1] + s * math.sin(line.base_course)
    for p in (line.paper_point(n, e), line.nearest_point(n, e)):
        assert p.signed_distance == pytest.approx(0.0, abs=1e-9)
        assert p.along_track == pytest.approx(s, abs=1e-9)
        assert (p.north, p.east) == pytest.approx((n, e), abs=1e-9)
        assert p.slope == 0.0


@FAST
@given(lines(), coord, coord)
def test_line_mirrored_positions(line, n, e):
    mn, me = mirror_point(n, e, *line.start, line.base_course)
    p, q = line.paper_point(n, e), line.paper_point(mn, me)
    assert q.signed_distance == pytest.approx(-p.signed_distance, abs=1e-9)
    assert q.along_track == pytest.approx(p.along_track, abs=1e-9)
    assert (q.north, q.east) == pytest.approx((p.north, p.east), abs=1e-9)


def test_line_sign_and_finish():
    line = StraightLine(0.0, 0.0, 0.0, 150.0)  # heading north
    assert line.paper_point(10.0, 5.0).signed_distance == pytest.approx(5.0)  # east = starboard
    assert line.paper_point(10.0, -5.0).signed_distance == pytest.approx(-5.0)
    assert not line.is_finished(149.9, 30.0)
    assert line.is_finished(150.0, -30.0)
    pts = line.sample(4)
    assert len(pts) == 4 and pts[0] == (0.0, 0.0) and pts[-1] == pytest.approx((150.0, 0.0))


# ---------------------------------------------------------------- sinusoid

@st.composite
def sinusoids(draw):
    return Sinusoid(draw(coord), draw(coord), draw(angle), draw(st.floats(0.0, 20.0)),
                    draw(st.floats(20.0, 120.0)), draw(st.floats(10.0, 300.0)))


def _at(path, x, y):
    dn, de = from_frame(x, y, path.base_course)
    return path.start[0] + dn, path.start[1] + de


@FAST
@given(sinusoids(), st.floats(-30.0, 330.0))
def test_sinusoid_distance_zero_on_path(path, x):
    n, e = _at(path, x, path.y(x))
    p = path.paper_point(n, e)
    assert p.signed_distance == pytest.approx(0.0, abs=1e-9)
    assert p.along_track == pytest.approx(x, abs=1e-9)
    assert abs(path.nearest_point(n, e).signed_distance) < 1e-6


@FAST
@given(sinusoids(), st.floats(-30.0, 330.0), offset)
def test_sinusoid_paper_point_geometry(path, x, y):
    n, e = _at(path, x, y)
    p = path.paper_point(n, e)
    assert p.signed_distance == pytest.approx(y - path.y(x), abs=1e-9)
    assert p.slope == pytest.approx(path.slope(x), abs=1e-12)
    assert p.tangent_course == pytest.approx(wrap_angle(path.base_course + math.atan(p.slope)), abs=1e-12)
    assert math.hypot(n - p.north, e - p.east) == pytest.approx(abs(p.signed_distance), abs=1e-9)


@FAST
@given(sinusoids(), st.floats(-30.0, 330.0), offset)
def test_sinusoid_glide_symmetry_mirrors_features(path, x, y):
    """(x, y) and (x + lambda/2, -y) see the same curve mirrored: d, k and angles flip sign."""
    p = path.paper_point(*_at(path, x, y))
    q = path.paper_point(*_at(path, x + path.wavelength / 2, -y))
    assert q.signed_distance == pytest.approx(-p.signed_distance, abs=1e-7)
    assert q.slope == pytest.approx(-p.slope, abs=1e-7)
    assert wrap_angle(q.tangent_course - path.base_course) == pytest.approx(
        -wrap_angle(p.tangent_course - path.base_course), abs=1e-7)


def _brute_nearest(path, n, e):
    xs = np.linspace(-200.0, 550.0, 300001)
    ys = path.amplitude * np.sin(2 * np.pi * xs / path.wavelength)
    c, s = math.cos(path.base_course), math.sin(path.base_course)
    pn, pe = path.start[0] + xs * c - ys * s, path.start[1] + xs * s + ys * c
    return float(np.sqrt((pn - n) ** 2 + (pe - e) ** 2).min())


@settings(deadline=None, max_examples=40)
@given(sinusoids(), st.floats(-30.0, 330.0), offset)
def test_sinusoid_nearest_point(path, x, y):
    n, e = _at(path, x, y)
    near, paper = path.nearest_point(n, e), path.paper_point(n, e)
    assert abs(near.signed_distance) <= abs(paper.signed_distance) + 1e-12
    assert math.hypot(n - near.north, e - near.east) == pytest.approx(abs(near.signed_distance), abs=1e-9)
    assert abs(near.signed_distance) <= _brute_nearest(path, n, e) + 1e-6
    if abs(near.signed_distance) > 1e-6:  # same side as the paper point, and on the normal
        assert math.copysign(1, near.signed_distance) == math.copysign(1, paper.signed_distance)
        t = (math.cos(near.tangent_course), math.sin(near.tangent_course))
        assert t[0] * (n - near.north) + t[1] * (e - near.east) == pytest.approx(0.0, abs=1e-6)


def test_sinusoid_examples():
    path = Sinusoid(0.0, 0.0, 0.0, 10.0, 60.0, 150.0)  # base north, swings east first
    p = path.paper_point(15.0, 0.0)  # crest at x = 15: y = 10 east
    assert (p.north, p.east) == pytest.approx((15.0, 10.0))
    assert p.signed_distance == pytest.approx(-10.0) and p.slope == pytest.approx(0.0, abs=1e-12)
    assert path.paper_point(0.0, 0.0).slope == pytest.approx(10 * 2 * math.pi / 60)
    assert path.is_finished(150.0, 0.0) and not path.is_finished(149.0, 0.0)
    flat = Sinusoid(0.0, 0.0, 0.0, 0.0, 60.0, 150.0)
    assert flat.arc_length == pytest.approx(150.0)
    pts = path.sample(2001)
    chord = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
    assert path.arc_length == pytest.approx(chord, rel=1e-4)
    assert path.length == 150.0


# ---------------------------------------------------------------- polylines and lawnmower

def _segment_distance(n, e, a, b):
    dn, de = b[0] - a[0], b[1] - a[1]
    t = min(1.0, max(0.0, ((n - a[0]) * dn + (e - a[1]) * de) / (dn * dn + de * de)))
    return math.hypot(n - a[0] - t * dn, e - a[1] - t * de)


polyline_points = st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)),
                           min_size=2, max_size=6).filter(
    lambda ps: all(math.dist(a, b) > 1.0 for a, b in zip(ps, ps[1:])))


@FAST
@given(polyline_points, coord, coord)
def test_polyline_nearest_point(points, n, e):
    path = Polyline(points)
    p = path.nearest_point(n, e)
    assert path.paper_point(n, e) == p
    assert math.hypot(n - p.north, e - p.east) == pytest.approx(abs(p.signed_distance), abs=1e-9)
    inner = min(_segment_distance(n, e, a, b) for a, b in zip(points, points[1:]))
    assert abs(p.signed_distance) <= inner + 1e-9  # end legs extend, so never farther
    assert path.frame_course(p) == p.tangent_course


@FAST
@given(polyline_points, st.data())
def test_polyline_distance_zero_on_path(points, data):
    path = Polyline(points)
    s = data.draw(st.floats(0.0, path.length))
    n, e = path.point_at(s)
    p = path.nearest_point(n, e)
    assert abs(p.signed_distance) < 1e-9


def test_polyline_sign_ties_and_errors():
    path = Polyline([(0, 0), (0, 0), (100, 0), (100, 50)])  # north, then east
    assert path.points == ((0.0, 0.0), (100.0, 0.0), (100.0, 50.0))
    assert path.length == 150.0
    assert path.nearest_point(50.0, 3.0).signed_distance == pytest.approx(3.0)
    corner = path.nearest_point(101.0, 0.0)  # tie: goes to the later (eastward) leg
    assert corner.tangent_course == pytest.approx(math.pi / 2)
    assert corner.signed_distance == pytest.approx(-1.0)  # north of an eastward leg = port
    assert path.nearest_point(102.0, 20.0).along_track == pytest.approx(120.0)
    assert path.is_finished(100.0, 50.0) and path.is_finished(90.0, 60.0)
    assert not path.is_finished(90.0, 40.0)
    assert path.nearest_point(-10.0, 2.0).along_track == pytest.approx(-10.0)  # first leg extends
    pts = path.sample(4)
    assert pts[0] == (0.0, 0.0) and pts[-1] == (100.0, 50.0) and (100.0, 0.0) in pts
    with pytest.raises(ValueError):
        Polyline([(1, 2), (1, 2)])


@FAST
@given(st.integers(1, 6), st.floats(1.0, 50.0), st.floats(5.0, 200.0), angle,
       st.sampled_from(["starboard", "port"]))
def test_lawnmower_properties(legs, spacing, leg_length, course, turn):
    path = lawnmower(3.0, -4.0, course, legs, spacing, leg_length, turn)
    assert len(path.points) == 2 * legs
    assert path.start == (3.0, -4.0)
    assert path.length == pytest.approx(legs * leg_length + (legs - 1) * spacing)
    assert path.base_course == pytest.approx(wrap_angle(course), abs=1e-9)
    first = StraightLine(3.0, -4.0, course, leg_length)
    side = 1.0 if turn == "starboard" else -1.0
    for i in range(legs):
        a, b = path.points[2 * i], path.points[2 * i + 1]
        leg_course = math.atan2(b[1] - a[1], b[0] - a[0])
        expected = course if i % 2 == 0 else course + math.pi
        assert wrap_angle(leg_course - expected) == pytest.approx(0.0, abs=1e-9)
        assert math.dist(a, b) == pytest.approx(leg_length)
        for q in (a, b):  # legs are parallel, `spacing` apart, stepping to `turn`
            assert first.paper_point(*q).signed_distance == pytest.approx(side * i * spacing, abs=1e-6)
    for q in path.points:
        assert abs(path.nearest_point(*q).signed_distance) < 1e-9


# ---------------------------------------------------------------- config and make_path

def test_make_path_defaults_line_north_150m():
    cfg = load_config(None, [])
    path = make_path(cfg.path)
    assert isinstance(path, StraightLine)
    assert path.start == (0.0, 0.0) and path.base_course == 0.0 and path.length == 150.0
    assert cfg.guidance.lookahead_m == 10.0
    assert cfg.guidance.course_source == "course_over_ground"


def test_make_path_from_overrides():
    sin = make_path(load_config(None, ["path.task=sinusoid", "path.direction_deg=90"]).path)
    assert isinstance(sin, Sinusoid)
    assert (sin.amplitude, sin.wavelength, sin.length) == (10.0, 100.0, 150.0)
    assert sin.base_course == pytest.approx(math.pi / 2)
    wp = make_path(load_config(None, ["path.task=waypoints", "path.waypoints=[[0,0],[30,40]]"]).path)
    assert isinstance(wp, Polyline) and wp.length == pytest.approx(50.0)
    mower = make_path(load_config(None, ["path.task=waypoints", "path.lawnmower_legs=3",
                                         "path.lawnmower_first_turn=port"]).path)
    assert isinstance(mower, Polyline) and len(mower.points) == 6
    assert mower.points[2] == pytest.approx((100.0, -20.0))


@pytest.mark.parametrize("overrides, key", [
    (["path.task=waypoints", "path.waypoints=[[0,0]]"], "path.waypoints"),
    (["path.waypoints=[[5,5],[5,5]]"], "path.waypoints"),
    (["path.waypoints=[[0,0,1],[3,4]]"], "path.waypoints"),
    (["path.waypoints=[[0,'a'],[3,4]]"], "path.waypoints"),
    (["path.task=spiral"], "path.task"),
    (["path.length_m=0"], "path.length_m"),
    (["path.wavelength_m=-1"], "path.wavelength_m"),
    (["path.amplitude_m=-1"], "path.amplitude_m"),
    (["path.lawnmower_legs=0"], "path.lawnmower_legs"),
    (["path.lookahead_m=10"], "path.lookahead_m"),
    (["guidance.lookahead_m=0"], "guidance.lookahead_m"),
    (["guidance.integral_gain=-0.1"], "guidance.integral_gain"),
    (["guidance.course_source=gps"], "guidance.course_source"),
    (["guidance.integral=1"], "guidance.integral"),
])
def test_config_errors_name_the_key(overrides, key):
    with pytest.raises(ConfigError) as err:
        load_config(None, overrides)
    assert err.value.key == key
    assert key in str(err.value)
