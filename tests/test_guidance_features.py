"""Property tests of LOS guidance (autopilot_bridge.guidance) and the RL state and reward
(autopilot_bridge.features)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_sil.config import load_config
from autopilot_bridge.features import environment_reward, rl_state, state_and_reward, state_dim
from autopilot_bridge.geometry import from_frame, mirror_course, mirror_point, wrap_angle
from autopilot_bridge.guidance import (IntegralLOS, LosGuidance, desired_course, select_course)
from autopilot_bridge.paths import Polyline, Sinusoid, StraightLine

FAST = settings(deadline=None, max_examples=60)
coord = st.floats(-200.0, 200.0)
offset = st.floats(-40.0, 40.0)
angle = st.floats(-4 * math.pi, 4 * math.pi)
lookahead = st.floats(1.0, 30.0)


@st.composite
def lines(draw):
    return StraightLine(draw(coord), draw(coord), draw(angle), draw(st.floats(1.0, 500.0)))


@st.composite
def sinusoids(draw):
    return Sinusoid(draw(coord), draw(coord), draw(angle), draw(st.floats(0.0, 20.0)),
                    draw(st.floats(20.0, 120.0)), 300.0)


def _at(path, x, y):
    dn, de = from_frame(x, y, path.base_course)
    return path.start[0] + dn, path.start[1] + de


# ---------------------------------------------------------------- LOS

@FAST
@given(lines(), st.floats(-50.0, 550.0), offset, lookahead)
def test_line_los_is_fossens_law(line, x, y, la):
    c_d, (sn, se), p = desired_course(line, *_at(line, x, y), la)
    assert c_d == pytest.approx(wrap_angle(line.base_course - math.atan(y / la)), abs=1e-9)
    assert math.hypot(sn - p.north, se - p.east) == pytest.approx(la)


@FAST
@given(st.one_of(lines(), sinusoids()), st.floats(-20.0, 300.0), offset, lookahead)
def test_desired_course_points_towards_the_path(path, x, y, la):
    n, e = _at(path, x, y)
    paper = path.paper_point(n, e)
    for p in (paper, path.nearest_point(n, e)):
        c_d, _, _ = desired_course(path, n, e, la, p)
        turn = wrap_angle(c_d - p.tangent_course)
        if p.slope == 0.0 or p is not paper:  # offset along the normal: S is ahead
            assert abs(turn) < math.pi / 2
        if abs(p.signed_distance) > 1e-6:  # starboard of the path: steer to port, and back
            assert math.copysign(1.0, turn) == -math.copysign(1.0, p.signed_distance)
        else:
            assert turn == pytest.approx(0.0, abs=1e-6)


def _does_not_fold_back(points) -> bool:
    """Consecutive legs turn by less than 170 deg: a leg that runs back over the last one leaves
    no side of the path to steer towards at the corner (found by hypothesis: east, then west)."""
    for a, b, c in zip(points, points[1:], points[2:]):
        first = math.atan2(b[1] - a[1], b[0] - a[0])
        second = math.atan2(c[1] - b[1], c[0] - b[0])
        if abs(wrap_angle(second - first)) > math.radians(170):
            return False
    return True


@FAST
@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=2, max_size=5)
       .filter(lambda ps: all(math.dist(a, b) > 1.0 for a, b in zip(ps, ps[1:])))
       .filter(_does_not_fold_back),
       coord, coord, lookahead)
def test_polyline_desired_course_points_towards_the_leg(points, n, e, la):
    path = Polyline(points)
    c_d, _, p = desired_course(path, n, e, la)
    turn = wrap_angle(c_d - p.tangent_course)
    # at a corner (P on a vertex) the vehicle is off both legs' ends: which leg's side it is on is
    # not defined (found by hypothesis: a 153 deg corner, the vehicle beyond it)
    at_a_corner = any(math.dist((p.north, p.east), v) < 1e-6 for v in points[1:-1])
    if abs(p.signed_distance) > 1e-6 and not at_a_corner:
        assert math.copysign(1.0, turn) == -math.copysign(1.0, p.signed_distance)


def test_guidance_from_config_and_reference_point():
    path = Sinusoid(0.0, 0.0, 0.0, 10.0, 60.0, 150.0)
    paper = LosGuidance.from_config(load_config(None, []).guidance)
    near = LosGuidance.from_config(load_config(None, ["guidance.reference_point=nearest"]).guidance)
    a, b = paper.update(path, 15.0, 0.0), near.update(path, 15.0, 0.0)
    assert a.point == path.paper_point(15.0, 0.0) and b.point == path.nearest_point(15.0, 0.0)
    assert a.integral_correction == 0.0
    c_d, target, _ = desired_course(path, 15.0, 0.0, 10.0)
    assert (a.desired_course, a.target) == (c_d, target)


# ---------------------------------------------------------------- integral LOS

def test_ilos_integrator():
    ilos = IntegralLOS(10.0, 0.5)
    assert ilos.update(0.0, 0.1) == 0.0 and ilos.integral == 0.0
    corrections = [ilos.update(2.0, 0.1) for _ in range(50)]
    assert corrections[0] == 0.0
    assert all(b > a for a, b in zip(corrections, corrections[1:]))
    rates = [b - a for a, b in zip(corrections, corrections[1:])]
    assert all(r <= 0.5 * 0.1 * 2.0 / 10.0 + 1e-12 for r in rates)  # kappa dt L y / L^2
    assert rates[-1] < rates[0]  # the rate falls as the corrected error grows
    ilos.reset()
    assert ilos.correction == 0.0
    with pytest.raises(ValueError):
        IntegralLOS(0.0, 0.1)


@FAST
@given(lines(), st.floats(-50.0, 550.0), offset, st.floats(-10.0, 10.0))
def test_ilos_on_a_line_is_fossens_law(line, x, y, integral):
    guidance = LosGuidance(10.0, integral=True, integral_gain=0.3)
    guidance.ilos.integral = integral
    out = guidance.update(line, *_at(line, x, y), dt=0.1)
    assert out.integral_correction == pytest.approx(0.3 * integral)
    expected = line.base_course - math.atan((y + out.integral_correction) / 10.0)
    assert wrap_angle(out.desired_course - expected) == pytest.approx(0.0, abs=1e-9)
    guidance.reset()
    assert guidance.ilos.integral == 0.0


def _cross_current_offset(integral: bool) -> float:
    """Kinematic vehicle steering heading = c_d at 1.5 m/s through a 0.3 m/s cross current."""
    line = StraightLine(0.0, 0.0, 0.0, 1e4)
    guidance = LosGuidance(10.0, integral=integral, integral_gain=0.4)
    n, e, dt = 0.0, 5.0, 0.1
    for _ in range(4000):
        psi = guidance.update(line, n, e, dt).desired_course
        n, e = n + dt * 1.5 * math.cos(psi), e + dt * (1.5 * math.sin(psi) + 0.3)
    return line.paper_point(n, e).signed_distance


def test_ilos_removes_the_current_offset():
    plain = _cross_current_offset(False)
    assert plain == pytest.approx(10.0 * math.tan(math.asin(0.2)), abs=0.05)  # LOS settles off
    assert abs(_cross_current_offset(True)) < 0.1


def test_select_course():
    assert select_course("heading", 0.3, 0.0, 1.0) == 0.3
    assert select_course("course_over_ground", 0.3, 0.0, 1.0) == pytest.approx(math.pi / 2)
    assert select_course("course_over_ground", 0.3, 0.05, 0.05, min_speed=0.2) == 0.3
    assert select_course("course_over_ground", 0.3, -1.0, 0.0) == math.pi


# ---------------------------------------------------------------- reward

@FAST
@given(angle)
def test_reward_maximal_on_path_along_desired_course(c_d):
    assert environment_reward(c_d, c_d, 0.0) == pytest.approx(0.4)
    assert environment_reward(c_d, c_d + 2 * math.pi, 0.0) == pytest.approx(0.4)


@FAST
@given(angle, st.floats(-math.pi, math.pi), st.floats(0.0, 100.0), st.floats(0.0, 50.0),
       st.floats(0.0, 1.0))
def test_reward_decreases_with_distance_and_course_error(c_d, err, d, more_d, more_err):
    r = environment_reward(c_d, c_d + err, d)
    assert r <= 0.4
    assert environment_reward(c_d, c_d + err, -d) == r  # uses |d|
    assert environment_reward(c_d, c_d + err, d + more_d) <= r
    bigger = math.copysign(min(math.pi, abs(err) + more_err), err if err else 1.0)
    assert environment_reward(c_d, c_d + bigger, d) <= r + 1e-12
    if more_d > 1e-6:
        assert environment_reward(c_d, c_d + err, d + more_d) < r


def test_reward_values():
    assert environment_reward(0.0, 0.0, 10.0) == pytest.approx(0.2)
    assert environment_reward(0.0, 1.0, 0.0) == pytest.approx(-0.9 + 0.4)
    assert environment_reward(math.pi - 0.1, -math.pi + 0.1, 0.0) == pytest.approx(-0.18 + 0.4)


# ---------------------------------------------------------------- state

@pytest.mark.parametrize("task", ["line", "sinusoid", "waypoints"])
@pytest.mark.parametrize("extended", [False, True])
def test_state_dim_matches_state(task, extended):
    s = rl_state(task, 1.0, 0.2, 0.3, 0.4, extended=extended, yaw_rate=0.05, rudder=-0.1)
    assert s.dtype == np.float32 and s.shape == (state_dim(task, extended),)
    if extended:
        assert s[-2:] == pytest.approx([0.05, -0.1])
    with pytest.raises(ValueError):
        state_dim("spiral")


def _state(task, path, n, e, course, la=10.0):
    c_d, _, p = desired_course(path, n, e, la)
    return state_and_reward(task, path, p, c_d, course)


@FAST
@given(lines(), coord, coord, angle)
def test_line_mirrored_positions_give_mirrored_state(line, n, e, course):
    s, r = _state("line", line, n, e, course)
    mn, me = mirror_point(n, e, *line.start, line.base_course)
    m, rm = _state("line", line, mn, me, mirror_course(course, line.base_course))
    assert m[0] == pytest.approx(-s[0], abs=1e-4)
    assert wrap_angle(float(m[1]) + float(s[1])) == pytest.approx(0.0, abs=1e-5)
    assert rm == pytest.approx(r, abs=1e-9)


@FAST
@given(st.floats(-50.0, 200.0), offset, angle, angle)
def test_line_in_any_direction_gives_the_papers_state(x, y, course_rel, direction):
    paper_line = StraightLine(0.0, 0.0, 0.0, 150.0)  # the path frame's own axis
    rotated = StraightLine(7.0, -3.0, direction, 150.0)
    s, r = _state("line", paper_line, *_at(paper_line, x, y), course_rel)
    t, q = _state("line", rotated, *_at(rotated, x, y), course_rel + direction)
    assert t[0] == pytest.approx(s[0], abs=1e-4)
    assert wrap_angle(float(t[1]) - float(s[1])) == pytest.approx(0.0, abs=1e-5)
    assert q == pytest.approx(r, abs=1e-9)


@FAST
@given(sinusoids(), st.floats(-20.0, 200.0), offset, st.floats(-math.pi, math.pi))
def test_sinusoid_symmetric_points_give_mirrored_state(path, x, y, course_rel):
    s, r = _state("sinusoid", path, *_at(path, x, y), path.base_course + course_rel)
    m, rm = _state("sinusoid", path, *_at(path, x + path.wavelength / 2, -y),
                   path.base_course - course_rel)
    assert m[0] == pytest.approx(-s[0], abs=1e-4)
    assert m[2] == pytest.approx(-s[2], abs=1e-5)
    for i in (1, 3):
        assert wrap_angle(float(m[i]) + float(s[i])) == pytest.approx(0.0, abs=1e-5)
    assert rm == pytest.approx(r, abs=1e-6)


def test_sinusoid_state_example():
    path = Sinusoid(0.0, 0.0, math.pi / 2, 10.0, 60.0, 150.0)  # base east
    state, reward = _state("sinusoid", path, 0.0, 0.0, math.pi / 2)  # at the start, on the path
    k = 10 * 2 * math.pi / 60
    assert state == pytest.approx([0.0, 0.0, k, math.atan(k)], abs=1e-6)
    assert reward == pytest.approx(-0.9 * math.atan(k) + 0.4)


def test_waypoint_state_is_relative_to_the_leg():
    path = Polyline([(0, 0), (0, 100)])  # one leg heading east
    state, reward = _state("waypoints", path, 3.0, 50.0, math.pi / 2)  # 3 m north = port
    assert state == pytest.approx([-3.0, 0.0])
    assert reward == pytest.approx(-0.9 * math.atan(0.3) + 0.1 * 2 ** (2 - 0.3))
