"""Navigation EKF over a torpedo AUV's noisy telemetry, horizontal plane.

Frames and units: local NED metres, radians, headings from north clockwise wrapped to (-pi, pi].

State (7): x = [north, east, heading psi, surge speed u (through the water), yaw rate r,
current_north, current_east]. Over-ground velocity is v = u (cos psi, sin psi) + c.

Process model (a torpedo: constant speed, constant turn rate, slowly varying current), integrated
exactly over dt for constant u, r, c: the vehicle moves along a circular arc, so the position
advances by the chord u dt sinc(r dt / 2) in the direction psi + r dt / 2, plus the current's
drift; psi += r dt; u and r are random walks; the current is a random walk, or a first-order
Gauss-Markov process when `current_time_constant_s` > 0. `_FilterState.predict_x` runs this
nonlinear model and writes its Jacobian into F (and the discretised Q) before P = F P F' + Q is
propagated.

Measurements, each with its own timestamp: heading (residual wrapped to (-pi, pi]), yaw rate,
position fix (north, east), over-ground velocity (north, east; nonlinear in psi and u). Each
update is gated: if the Mahalanobis distance y' S^-1 y of the innovation exceeds the chi-square
quantile `gate_probability` (1 or 2 dof), the update is undone (an update makes new arrays, so
undoing is restoring two references) and counted as "gated". After `reacquire_after`
consecutive gated measurements of one kind the filter has lost track: the states that kind
observes get their initial uncertainty plus the squared miss and the measurement is applied
("reacquired").
Non-finite input never reaches the state ("non_finite").

The algebra is filterpy's EKF equations written out for the sizes that occur, because at
10 Hz the general matrix code (an LAPACK inverse of S, the Joseph form's 7x7 products, copies
of the prior and posterior) was most of the filter's cost. `_FilterState` holds x, P, F and Q as
filterpy's ExtendedKalmanFilter did, so the module needs numpy alone (a policy flies on a
companion computer without filterpy: `auv-sil fly`); tests/test_estimator.py checks it against
filterpy's own update and predict
over a long sequence with gated and reacquired measurements: same decisions, state and
covariance to rounding, ~1e-12):
* predict: P = F P F' + Q (as filterpy, without its prior copies), then P is symmetrised.
* heading and yaw rate observe one state i: S = P_ii + r is a scalar, K = P[:, i] / S, and
  P -= P[:, i] P[:, i]' / S (the Joseph form's value for this optimal gain; exactly symmetric).
* position and velocity (2 rows): S is 2x2 and inverted in closed form; P -= K S K' with
  K = P H' S^-1, then symmetrised.
P stays symmetric and, with r > 0, positive definite (P_ii shrinks by the factor r / S).

Late / out-of-order data: the filter keeps, for the last `max_lag_s` of measurement time, every
measurement with the state and covariance after it, ordered by (timestamp, kind). A measurement
newer than all others is fused directly (the cheap, common path). An older one within the window
is inserted: the filter restores the snapshot just before it and replays the later measurements,
so the result is the same as in-order delivery (counters are corrected when a replay changes an
earlier decision). Older than the window (or than initialize()) -> "stale". Same kind and same
timestamp as a held measurement -> "duplicate", ignored (the first one wins). Measurements at the
same timestamp are fused in a fixed kind order (heading, yaw rate, velocity, position), so the
arrival order never matters. estimate(t) predicts to t without changing the filter (t may also be
before the newest measurement: the model is then run backwards).

Limits: no side-slip state (sway in turns is absorbed by position process noise and, briefly, by
the current); surge speed and the along-track current are only told apart by turns, so on a long
straight leg their split (not their sum, the over-ground velocity) grows uncertain.

Counters: ``counters["<kind>_<reason>"]`` for kind in position, heading, yaw_rate, velocity and
reason in accepted, reacquired, gated, stale, duplicate, non_finite, uninitialized; cumulative
over the filter's life (initialize() does not reset them).
"""

from __future__ import annotations

import logging
import math
from bisect import bisect_left
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from auv_sil.sections.estimator import EstimatorConfig

__all__ = ["NavEstimate", "NavigationEKF", "wrap_angle"]

log = logging.getLogger("autopilot_bridge.estimator")

TWO_PI = 2.0 * math.pi
N, E, PSI, U, R, CN, CE = range(7)
DIM_X = 7

# Measurement kinds; the index is also the fusion order at equal timestamps.
HEADING, YAW_RATE, VELOCITY, POSITION = range(4)
KIND_NAMES = ("heading", "yaw_rate", "velocity", "position")
REASONS = ("accepted", "reacquired", "gated", "stale", "duplicate", "non_finite", "uninitialized")
_MAX_PREDICT_STEP_S = 1.0  # longer gaps are predicted in steps, so P follows the arc


def wrap_angle(angle: float) -> float:
    """Wrap an angle in radians to (-pi, pi] (exactly: IEEE remainder)."""
    wrapped = math.remainder(angle, TWO_PI)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class NavEstimate:
    """The filter's estimate at `time_s` (local NED, m, m/s, rad, rad/s)."""

    time_s: float
    north: float
    east: float
    heading: float
    """From north, clockwise, (-pi, pi]."""
    course_over_ground: float
    """Direction of the over-ground velocity, (-pi, pi]; the heading when nearly at rest."""
    speed_over_ground: float
    yaw_rate: float
    current_north: float
    current_east: float
    position_covariance: tuple[tuple[float, float], tuple[float, float]]
    """2x2 covariance of (north, east), m^2."""
    heading_std: float
    """1-sigma heading uncertainty, rad."""
    surge_speed: float
    """Speed through the water along the heading, m/s."""


class _MotionModel:
    """Constant speed / constant turn rate / slowly varying current, exact over dt."""

    def __init__(self, cfg: EstimatorConfig):
        self.q_position = cfg.position_process_noise_m**2
        self.q_heading = math.radians(cfg.heading_process_noise_deg) ** 2
        self.q_yaw_rate = math.radians(cfg.yaw_acceleration_noise_deg_s2) ** 2
        self.q_speed = cfg.surge_acceleration_noise_m_s2**2
        self.q_current = cfg.current_process_noise_m_s**2
        self.tau = cfg.current_time_constant_s

    def step(self, x: np.ndarray, dt: float, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Return the state dt later (a new array); write the Jacobian into F and Q(dt) into Q.

        F and Q must start as identity / zeros: only the entries that depend on dt are written.
        """
        n, e, psi, u, r, cn, ce = x.tolist()
        half = 0.5 * dt
        a = r * half
        if abs(a) < 1e-4:  # series of sin(a)/a and its derivative, exact to rounding here
            sinc = 1.0 - a * a / 6.0
            dsinc = -a / 3.0
        else:
            sa = math.sin(a)
            sinc = sa / a
            dsinc = (a * math.cos(a) - sa) / (a * a)
        mid = psi + a
        cm = math.cos(mid)
        sm = math.sin(mid)
        chord = u * dt * sinc
        if self.tau > 0.0:
            decay = math.exp(-dt / self.tau)
            drift = self.tau * (1.0 - decay)
            q_current = 0.5 * self.q_current * self.tau * abs(1.0 - decay * decay)
        else:
            decay, drift, q_current = 1.0, dt, self.q_current * abs(dt)
        x_new = np.array((
            n + chord * cm + drift * cn,
            e + chord * sm + drift * ce,
            wrap_angle(psi + r * dt),
            u,
            r,
            decay * cn,
            decay * ce,
        ))
        dchord_dr = u * dt * dsinc * half
        F[N, PSI] = -chord * sm
        F[N, U] = dt * sinc * cm
        F[N, R] = dchord_dr * cm - chord * sm * half
        F[N, CN] = drift
        F[E, PSI] = chord * cm
        F[E, U] = dt * sinc * sm
        F[E, R] = dchord_dr * sm + chord * cm * half
        F[E, CE] = drift
        F[PSI, R] = dt
        F[CN, CN] = decay
        F[CE, CE] = decay
        adt = abs(dt)
        Q[N, N] = Q[E, E] = self.q_position * adt
        Q[PSI, PSI] = self.q_heading * adt + self.q_yaw_rate * adt**3 / 3.0
        Q[PSI, R] = Q[R, PSI] = self.q_yaw_rate * dt * adt * 0.5  # sign of dt: runs backwards too
        Q[R, R] = self.q_yaw_rate * adt
        Q[U, U] = self.q_speed * adt
        Q[CN, CN] = Q[CE, CE] = q_current
        return x_new


class _FilterState:
    """The filter's x and P, with the motion model's Jacobian F and noise Q written in place by
    predict_x: the fields of filterpy's ExtendedKalmanFilter that this filter uses, initialised
    as filterpy does (F the identity)."""

    def __init__(self, model: _MotionModel):
        self.model = model
        self.dt = 0.0
        self.x = np.zeros(DIM_X)
        self.P = np.eye(DIM_X)
        self.F = np.eye(DIM_X)
        self.Q = np.zeros((DIM_X, DIM_X))

    def predict_x(self, u=0) -> None:  # noqa: ARG002 (filterpy's signature)
        # A new array, never in place: snapshots in the history hold references to old states.
        self.x = self.model.step(self.x, self.dt, self.F, self.Q)


def _heading_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    return np.array((wrap_angle(float(z[0]) - float(hx[0])),))


def _velocity_jacobian(x: np.ndarray, H: np.ndarray) -> np.ndarray:
    psi, u = float(x[PSI]), float(x[U])
    c, s = math.cos(psi), math.sin(psi)
    H[0, PSI], H[0, U] = -u * s, c
    H[1, PSI], H[1, U] = u * c, s
    return H


def _velocity_hx(x: np.ndarray) -> np.ndarray:
    psi, u = float(x[PSI]), float(x[U])
    return np.array((u * math.cos(psi) + float(x[CN]), u * math.sin(psi) + float(x[CE])))


def _chi_square_quantile(probability: float, dof: int) -> float:
    if probability >= 1.0:
        return math.inf
    if dof == 1:
        return NormalDist().inv_cdf(0.5 + 0.5 * probability) ** 2
    if dof == 2:
        return -2.0 * math.log1p(-probability)
    raise ValueError(f"dof {dof} not supported")


class _Kind:
    """How one measurement kind enters the filter: its model in filterpy's terms (jacobian(x) ->
    H, hx(x), R, residual(z, hx)), which the 2-row update uses, and for the 1-row kinds the one
    state it observes (`index`) and its variance `r`."""

    __slots__ = ("name", "jacobian", "hx", "R", "residual", "gate", "observed", "keys", "index", "r")

    def __init__(self, name, jacobian, hx, R, residual, observed):
        self.name = name
        self.jacobian = jacobian
        self.hx = hx
        self.R = R
        self.residual = residual
        self.gate = 0.0
        self.observed = observed
        self.keys = {reason: f"{name}_{reason}" for reason in REASONS}
        self.index = observed[0] if R.shape[0] == 1 else None
        self.r = float(R[0, 0])


class _Entry:
    """One fused measurement of the history, with the filter's state just after it."""

    __slots__ = ("time_s", "kind", "z", "x", "P", "outcome", "streaks")

    def __init__(self, time_s, kind, z, x, P, outcome, streaks):
        self.time_s, self.kind, self.z = time_s, kind, z
        self.x, self.P, self.outcome, self.streaks = x, P, outcome, streaks


def _linear_h(*indices: int) -> np.ndarray:
    H = np.zeros((len(indices), DIM_X))
    for row, index in enumerate(indices):
        H[row, index] = 1.0
    return H


class NavigationEKF:
    """Gated, lag-tolerant EKF of position, heading, speed, yaw rate and current (module doc)."""

    def __init__(self, cfg: EstimatorConfig):
        self.cfg = cfg
        self.counters: dict[str, int] = {
            f"{kind}_{reason}": 0 for kind in KIND_NAMES for reason in REASONS
        }
        self.initialized = False
        self._kf = _FilterState(_MotionModel(cfg))
        self._max_lag = cfg.max_lag_s
        self._reacquire_after = cfg.reacquire_after
        self._initial_variance = np.array([
            cfg.initial_position_std_m**2,
            cfg.initial_position_std_m**2,
            math.radians(cfg.initial_heading_std_deg) ** 2,
            cfg.initial_speed_std_m_s**2,
            math.radians(cfg.initial_yaw_rate_std_deg_s) ** 2,
            cfg.initial_current_std_m_s**2,
            cfg.initial_current_std_m_s**2,
        ])
        h_heading = _linear_h(PSI)
        h_yaw_rate = _linear_h(R)
        h_position = _linear_h(N, E)
        h_velocity = _linear_h(CN, CE)  # the psi / u columns are filled per update
        self._kinds = (
            _Kind("heading", lambda x: h_heading, lambda x: x[PSI:PSI + 1],
                  np.array([[math.radians(cfg.heading_noise_deg) ** 2]]), _heading_residual,
                  [PSI]),
            _Kind("yaw_rate", lambda x: h_yaw_rate, lambda x: x[R:R + 1],
                  np.array([[math.radians(cfg.yaw_rate_noise_deg_s) ** 2]]), np.subtract, [R]),
            _Kind("velocity", lambda x: _velocity_jacobian(x, h_velocity), _velocity_hx,
                  np.eye(2) * cfg.velocity_noise_m_s**2, np.subtract, [U, CN, CE]),
            _Kind("position", lambda x: h_position, lambda x: x[N:E + 1],
                  np.eye(2) * cfg.position_noise_m**2, np.subtract, [N, E]),
        )
        for kind in self._kinds:
            kind.gate = _chi_square_quantile(cfg.gate_probability, kind.R.shape[0])
        # Filter time, gated-streak per kind, the history window and the snapshot before it.
        self._time = 0.0
        self._streaks = [0, 0, 0, 0]
        self._history: list[_Entry] = []
        self._keys: list[tuple[float, int]] = []
        self._base: tuple[float, np.ndarray, np.ndarray, tuple[int, ...]] | None = None
        self._F_scratch = np.eye(DIM_X)
        self._Q_scratch = np.zeros((DIM_X, DIM_X))

    # ------------------------------------------------------------------ public API

    def initialize(self, time_s: float, north: float, east: float, heading: float,
                   speed: float = 0.0) -> None:
        """(Re)start the filter at a known pose; forgets all held measurements."""
        for name, value in (("time_s", time_s), ("north", north), ("east", east),
                            ("heading", heading), ("speed", speed)):
            if not math.isfinite(value):
                raise ValueError(f"initialize: {name} must be finite, got {value!r}")
        kf = self._kf
        kf.x = np.array([north, east, wrap_angle(heading), speed, 0.0, 0.0, 0.0], dtype=float)
        kf.P = np.diag(self._initial_variance)
        self._time = float(time_s)
        self._streaks = [0, 0, 0, 0]
        self._history.clear()
        self._keys.clear()
        self._base = (self._time, kf.x, kf.P, (0, 0, 0, 0))
        self.initialized = True

    def update_heading(self, time_s: float, heading: float) -> bool:
        """Fuse a heading (rad, any wrapping). False if rejected (see counters)."""
        if not (math.isfinite(time_s) and math.isfinite(heading)):
            return self._reject(HEADING, "non_finite")
        return self._submit(HEADING, time_s, (wrap_angle(heading),))

    def update_yaw_rate(self, time_s: float, yaw_rate: float) -> bool:
        """Fuse a gyro yaw rate (rad/s, positive turning clockwise seen from above)."""
        if not (math.isfinite(time_s) and math.isfinite(yaw_rate)):
            return self._reject(YAW_RATE, "non_finite")
        return self._submit(YAW_RATE, time_s, (yaw_rate,))

    def update_velocity(self, time_s: float, velocity_north: float, velocity_east: float) -> bool:
        """Fuse an over-ground velocity (DVL bottom lock / GPS), NED m/s."""
        if not (math.isfinite(time_s) and math.isfinite(velocity_north)
                and math.isfinite(velocity_east)):
            return self._reject(VELOCITY, "non_finite")
        return self._submit(VELOCITY, time_s, (velocity_north, velocity_east))

    def update_position(self, time_s: float, north: float, east: float) -> bool:
        """Fuse a position fix (USBL / LBL / GPS), local NED m."""
        if not (math.isfinite(time_s) and math.isfinite(north) and math.isfinite(east)):
            return self._reject(POSITION, "non_finite")
        return self._submit(POSITION, time_s, (north, east))

    def estimate(self, time_s: float) -> NavEstimate:
        """The estimate predicted to `time_s`; the filter itself is not changed."""
        if not self.initialized:
            raise RuntimeError("estimate() before initialize()")
        if not math.isfinite(time_s):
            raise ValueError(f"estimate: time_s must be finite, got {time_s!r}")
        x, P = self._kf.x, self._kf.P
        dt = time_s - self._time
        if dt != 0.0:
            F, Q = self._F_scratch, self._Q_scratch
            x = self._kf.model.step(x, dt, F, Q)
            P = F @ P @ F.T + Q
        n, e, psi, u, r, cn, ce = x.tolist()
        vn = u * math.cos(psi) + cn
        ve = u * math.sin(psi) + ce
        sog = math.hypot(vn, ve)
        cog = wrap_angle(math.atan2(ve, vn)) if sog > 1e-3 else psi
        (p_nn, p_ne), (p_en, p_ee) = P[:2, :2].tolist()
        p_ne = 0.5 * (p_ne + p_en)
        return NavEstimate(
            time_s=time_s, north=n, east=e, heading=psi, course_over_ground=cog,
            speed_over_ground=sog, yaw_rate=r, current_north=cn, current_east=ce,
            position_covariance=((p_nn, p_ne), (p_ne, p_ee)),
            heading_std=math.sqrt(max(float(P[PSI, PSI]), 0.0)), surge_speed=u,
        )

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the state covariance at the newest measurement (state order: module doc)."""
        return self._kf.P.copy()

    # ------------------------------------------------------------------ internals

    def _reject(self, kind: int, reason: str) -> bool:
        self.counters[self._kinds[kind].keys[reason]] += 1
        return False

    def _submit(self, kind: int, time_s: float, values: tuple[float, ...]) -> bool:
        if not self.initialized:
            return self._reject(kind, "uninitialized")
        time_s = float(time_s)
        if time_s < self._base[0] or time_s < self._time - self._max_lag:
            return self._reject(kind, "stale")
        key = (time_s, kind)
        keys = self._keys
        z = values
        if not keys or key > keys[-1]:  # the common case: newer than everything held
            outcome = self._fuse(kind, time_s, z)
            self._history.append(_Entry(time_s, kind, z, self._kf.x, self._kf.P, outcome,
                                        tuple(self._streaks)))
            keys.append(key)
        else:
            index = bisect_left(keys, key)
            if keys[index] == key:
                return self._reject(kind, "duplicate")
            outcome = self._insert(index, kind, time_s, z)
        self.counters[self._kinds[kind].keys[outcome]] += 1
        self._prune()
        return outcome != "gated"

    def _insert(self, index: int, kind: int, time_s: float, z: tuple[float, ...]) -> str:
        """Fuse an out-of-order measurement at position `index` and replay the later ones."""
        history, kf = self._history, self._kf
        if index == 0:
            self._time, kf.x, kf.P, streaks = self._base
        else:
            before = history[index - 1]
            self._time, kf.x, kf.P, streaks = before.time_s, before.x, before.P, before.streaks
        self._streaks = list(streaks)
        outcome = self._fuse(kind, time_s, z)
        history.insert(index, _Entry(time_s, kind, z, kf.x, kf.P, outcome, tuple(self._streaks)))
        self._keys.insert(index, (time_s, kind))
        for entry in history[index + 1:]:
            replayed = self._fuse(entry.kind, entry.time_s, entry.z)
            if replayed != entry.outcome:  # a replay may change an earlier gating decision
                keys = self._kinds[entry.kind].keys
                self.counters[keys[entry.outcome]] -= 1
                self.counters[keys[replayed]] += 1
                entry.outcome = replayed
            entry.x, entry.P, entry.streaks = kf.x, kf.P, tuple(self._streaks)
        return outcome

    def _prune(self) -> None:
        cutoff = self._time - self._max_lag
        history = self._history
        count = 0
        while count < len(history) and history[count].time_s < cutoff:
            count += 1
        if count:
            last = history[count - 1]
            self._base = (last.time_s, last.x, last.P, last.streaks)
            del history[:count]
            del self._keys[:count]

    def _predict_to(self, time_s: float) -> None:
        kf = self._kf
        remaining = time_s - self._time
        while remaining > 0.0:
            dt = min(remaining, _MAX_PREDICT_STEP_S)
            self._predict_step(dt)
            remaining -= dt
        # Symmetrise once per time step (predict made a new array, no snapshot holds it).
        P = kf.P
        P += P.T
        P *= 0.5
        self._time = time_s

    def _predict_step(self, dt: float) -> None:
        """x and P dt later: filterpy's predict() without its copies of the prior."""
        kf = self._kf
        kf.dt = dt
        kf.predict_x()
        F = kf.F
        kf.P = np.dot(F, kf.P).dot(F.T) + kf.Q

    def _measure(self, kind_index: int, z: tuple[float, ...]) -> tuple[float, float]:
        """One measurement update into new kf.x and kf.P arrays (the old ones stay as they
        were: the gate's undo and the history's snapshots hold them). Returns the innovation's
        Mahalanobis distance y' S^-1 y and its squared length y'y. The module doc has the
        algebra; it is filterpy's update for these sizes."""
        kf, kind = self._kf, self._kinds[kind_index]
        x, P = kf.x, kf.P
        i = kind.index
        if i is not None:  # one row, H = e_i: S = P_ii + r
            y = z[0] - x.item(i)
            if kind_index == HEADING:
                y = wrap_angle(y)
            p = P[:, i]
            si = 1.0 / (P.item(i, i) + kind.r)
            kf.x = x + (p * si) * y
            kf.P = P - (p[:, None] * p) * si  # outer(p, p): symmetric to the bit
            return y * si * y, y * y
        H = kind.jacobian(x)
        PHT = np.dot(P, H.T)
        (a, b), (c, d) = (np.dot(H, PHT) + kind.R).tolist()
        det = a * d - b * c
        SI = np.array(((d / det, -b / det), (-c / det, a / det)))
        K = np.dot(PHT, SI)
        hx0, hx1 = kind.hx(x).tolist()
        y = np.array((z[0] - hx0, z[1] - hx1))
        kf.x = x + np.dot(K, y)
        P = P - np.dot(K, PHT.T)
        P += P.T
        P *= 0.5
        kf.P = P
        return float(y.dot(SI).dot(y)), float(y @ y)

    def _fuse(self, kind_index: int, time_s: float, z: tuple[float, ...]) -> str:
        """Predict to time_s, then a gated update; returns the outcome (a counter reason)."""
        if time_s > self._time:
            self._predict_to(time_s)
        kf, kind = self._kf, self._kinds[kind_index]
        x_prior, P_prior = kf.x, kf.P
        distance, miss = self._measure(kind_index, z)
        if distance <= kind.gate:
            outcome = "accepted"
        else:
            kf.x, kf.P = x_prior, P_prior
            self._streaks[kind_index] += 1
            log.debug("gated %s at t=%.2f: z=%s, Mahalanobis %.1f > %.1f", kind.name, time_s, z, distance, kind.gate)
            if not (self._reacquire_after and self._streaks[kind_index] >= self._reacquire_after):
                return "gated"
            # The filter lost track: forget what it knew of the observed states, and make
            # their variance cover the miss, so the update lands on the measurement.
            P = P_prior.copy()
            observed = kind.observed
            P[observed, :] = 0.0
            P[:, observed] = 0.0
            P[observed, observed] = self._initial_variance[observed] + miss
            kf.P = P
            self._measure(kind_index, z)
            outcome = "reacquired"
        self._streaks[kind_index] = 0
        x = kf.x  # update() made a new array: wrapping in place touches no snapshot
        psi = x.item(PSI)
        if not -math.pi < psi <= math.pi:
            x[PSI] = wrap_angle(psi)
        return outcome
