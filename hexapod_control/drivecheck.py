"""Drive-aware check of a planned trajectory (issue 13 §4), numpy only.

Along a sampled trajectory of the platform, the motor currents and voltages
that the computed-torque feedforward needs — the model of feedforward_node
with zero following error: ``dynamics.inverse_dynamics`` → motor torque τ_m
(82) → i = τ_m/K_t (94) → v = L di/dt + R i + K_b θ̇_m (95), (96) — against the
machine's ``motor.current_limit`` and ``motor.voltage_limit``.

* :func:`drive_report`: i and v per sample and strut, the fraction of each
  limit used at peak, and the worst sample.
* :func:`time_scaling`: per sample, the smallest local time-stretch factor
  k ≥ 1 (q̇ → q̇/k, q̈ → q̈/k² on the same path) after which i and v stay within
  ``margin`` × limit, for k and every slower traversal; ∞ where even rest
  exceeds them (gravity alone).
* :func:`drive_terms` → :class:`DriveTerms`: the coefficients of the scaling
  law, computed once; ``scaling(margin)`` is time_scaling's k, ``binding``
  also names the strut and limit that set it, ``current(k)``/``voltage(k)``
  evaluate the law at any stretch.

The scaling law (see docs/drivecheck.md).  At a fixed pose, the motor-side
force splits into a part quadratic in (q̇, q̈) jointly — rigid and actuator
inertia and Coriolis/centripetal, homogeneous of degree 2 under q̇ → q̇x,
q̈ → q̈x² —, the viscous damping V_a l̇ (degree 1) and gravity (degree 0).
With x = 1/k, the current per strut is exactly

    i(x) = A x² + B x + C                                   [A]

and the back-emf is W x (W = K_b θ̇_m at k = 1).  Traversed uniformly k times
slower, d/dt' = x d/dt, so L di/dt' = L x (Ȧ x² + Ḃ x + Ċ) and

    v(x) = L Ȧ x³ + (R A + L Ḃ) x² + (R B + W + L Ċ) x + R C   [V].

Ȧ, Ḃ, Ċ are the time derivatives along the given timing: from q⃛ by the
directional difference of ``drives.feedforward_voltages`` (``qddd``), or the
change over one sample as feedforward_node forms di/dt (backward difference
over ``dt``), or omitted (neither given).  k varying along the path is taken
as locally uniform (its own derivative is not in the model).

Coulomb joint friction (``friction=True``) is not homogeneous in x (it follows
the reactions' magnitude and the regularisation at slow sliding): the check
tightens both limits by a per-sample bound of the friction current,
max(|friction at k = 1|, |friction at the static reactions, same sliding
direction|), R times that for the voltage.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from . import drives
from . import dynamics as dyn

__all__ = ['DriveReport', 'DriveTerms', 'drive_report', 'drive_terms', 'time_scaling']

_SLOW = 1e-6            # q̇ scale of the static-reaction friction evaluation
_SLOW_OMEGA_EPS = 1e-6  # rad/s, friction regularisation there (relative to the unscaled speeds)
_ITER_MAX = 100         # steps of the exit-point search (it ends at a few ulps, ~10 steps)


# ---------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------

def _traj(name, a, n=None):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 6 or a.shape[0] < 1:
        raise ValueError(f'{name} must have shape (N, 6) with N ≥ 1, got {a.shape}')
    if n is not None and a.shape[0] != n:
        raise ValueError(f'{name} has {a.shape[0]} samples, q has {n}')
    if not np.all(np.isfinite(a)):
        k = int(np.argmin(np.all(np.isfinite(a), axis=1)))
        raise ValueError(f'{name} is not finite at sample {k}: {a[k].tolist()}')
    return np.ascontiguousarray(a)


def _inputs(q, qd, qdd, qddd, dt):
    q = _traj('q', q)
    n = q.shape[0]
    qd, qdd = _traj('qd', qd, n), _traj('qdd', qdd, n)
    qddd = None if qddd is None else _traj('qddd', qddd, n)
    if dt is not None:
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be finite and > 0 [s], got {dt}')
    return q, qd, qdd, qddd, dt


def _margin(margin):
    margin = float(margin)
    if not (0.0 < margin <= 1.0):
        raise ValueError(f'margin must be in (0, 1], got {margin}')
    return margin


def _backward_rate(x, dt):
    """(x[n] − x[n−1]) / dt along axis 0, 0 at n = 0 (feedforward_node's di/dt)."""
    d = np.zeros_like(x)
    d[1:] = (x[1:] - x[:-1]) / dt
    return d


# ---------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class DriveReport:
    """Motor currents and voltages of the feedforward along a trajectory.

    current : (N, 6) i per sample and strut [A] (94).
    voltage : (N, 6) v per sample and strut [V] (95), not clamped to the rail.
    current_margin, voltage_margin : (6,) max over samples of |i| / current_limit
        and |v| / voltage_limit per strut (fraction of the limit used at peak;
        NaN where a sample is singular).
    worst : (sample index, strut index 0-5, 'current' | 'voltage', value, limit):
        the sample and strut using the largest fraction of its limit, the
        signed value there [A or V] and that limit [A or V] (a NaN value —
        singular pose — counts as the worst).
    """

    current: np.ndarray
    voltage: np.ndarray
    current_margin: np.ndarray
    voltage_margin: np.ndarray
    worst: tuple

    def within(self, margin: float = 1.0) -> bool:
        """True iff every |i| ≤ margin · current_limit and |v| ≤ margin · voltage_limit."""
        return bool(np.all(self.current_margin <= margin) and np.all(self.voltage_margin <= margin))


def _report(model, i, v) -> DriveReport:
    ilim, vlim = model.motor.current_limit, model.motor.voltage_limit
    fi, fv = np.abs(i) / ilim, np.abs(v) / vlim
    frac = np.stack((fi, fv))                                  # (2, N, 6)
    frac = np.where(np.isnan(frac), np.inf, frac)
    kind, n, j = np.unravel_index(int(np.argmax(frac)), frac.shape)
    val = (i if kind == 0 else v)[n, j]
    worst = (int(n), int(j), 'current' if kind == 0 else 'voltage', float(val),
             float(ilim if kind == 0 else vlim))
    return DriveReport(current=i, voltage=v, current_margin=fi.max(axis=0),
                       voltage_margin=fv.max(axis=0), worst=worst)


def drive_report(model, q, qd, qdd, qddd=None, friction=False, dt=None) -> DriveReport:
    """Currents and voltages the feedforward needs along a sampled trajectory.

    Parameters
    ----------
    model : HexapodModel
        The machine (its drive, motor and limits).
    q, qd, qdd : (N, 6) pose [X, Y, Z, φ, θ, ψ] in W [m, rad] (z-x-z Euler
        angles) and its first two time derivatives [m/s, rad/s; m/s², rad/s²].
    qddd : (N, 6) third derivative [m/s³, rad/s³] or None.  Given: di/dt is the
        exact time derivative along the trajectory (``drives.feedforward_voltages``,
        three inverse-dynamics evaluations per sample).
    friction : include the Coulomb joint friction (§10) in the inverse dynamics,
        as feedforward_node does when its friction term is on.
    dt : [s] sample period, used when qddd is None: di/dt = (i[n] − i[n−1])/dt,
        0 at the first sample — feedforward_node's inductance compensation at
        control period dt.  With neither qddd nor dt the L di/dt term is left out.

    Returns
    -------
    DriveReport.  Raises ValueError on shapes other than (N, 6), non-finite
    input or dt ≤ 0.

    """
    q, qd, qdd, qddd, dt = _inputs(q, qd, qdd, qddd, dt)
    friction = bool(friction)
    if qddd is not None:
        v, i, _ = drives.feedforward_voltages(model, q, qd, qdd, qddd, friction=friction)
        return _report(model, i, v)
    res = dyn.inverse_dynamics(model, q, qd, qdd, friction=friction, terms=False)
    i = drives.motor_current_from_torque(model, res.motor_torques)                  # (82), (94)
    di = _backward_rate(i, dt) if dt is not None else np.zeros_like(i)
    v = drives.motor_voltage(model, i, di, res.ld)                                  # (95), (96)
    return _report(model, i, v)


# ---------------------------------------------------------------------------
# the scaling law
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class DriveTerms:
    """The per-sample coefficients of the scaling law (module docstring).

    A, B, C : (N, 6) current [A] of the part ∝ x² (rigid + actuator inertia,
        Coriolis), ∝ x (damping V_a l̇) and x-independent (gravity), x = 1/k,
        without friction: i(x) = A x² + B x + C.
    W : (N, 6) back-emf K_b θ̇_m at k = 1 [V] (∝ x).
    dA, dB, dC : (N, 6) time derivatives of A, B, C along the given timing
        [A/s] (zeros when the L di/dt term is left out).
    friction_bound : (N, 6) ≥ 0, bound of the friction current [A] (zeros
        without friction).
    resistance [Ω], inductance [H], current_limit [A], voltage_limit [V]:
        the motor's.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    W: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    dC: np.ndarray
    friction_bound: np.ndarray
    resistance: float
    inductance: float
    current_limit: float
    voltage_limit: float

    def _x(self, k):
        k = np.asarray(k, dtype=float)
        if np.any(~(k >= 1.0)):
            raise ValueError('k must be ≥ 1 (inf allowed)')
        x = 1.0 / k
        return x[:, None] if x.ndim == 1 else x

    def current(self, k=1.0):
        """Current i (N, 6) [A] without friction, the path traversed k times slower
        (k scalar or (N,) ≥ 1: locally uniform).
        """
        x = self._x(k)
        return (self.A * x + self.B) * x + self.C

    def voltage(self, k=1.0):
        """Voltage v (N, 6) [V] without friction at stretch k (as :meth:`current`)."""
        x = self._x(k)
        di = x * ((self.dA * x + self.dB) * x + self.dC)
        return self.resistance * self.current(k) + self.W * x + self.inductance * di

    def _exits(self, margin):
        """x* (N, 12) per sample for [current of struts 0-5, voltage of 0-5],
        and the two tightened limits (N, 6) [A], [V].
        """
        margin = _margin(margin)
        R, L = self.resistance, self.inductance
        fb = self.friction_bound
        lim_i = margin * self.current_limit - fb
        lim_v = margin * self.voltage_limit - R * fb
        z = np.zeros_like(self.A)
        p3 = np.stack((z, L * self.dA))
        p2 = np.stack((self.A, R * self.A + L * self.dB))
        p1 = np.stack((self.B, R * self.B + self.W + L * self.dC))
        p0 = np.stack((self.C, R * self.C))
        lim = np.stack((lim_i, lim_v))
        x = _first_exit(p3.ravel(), p2.ravel(), p1.ravel(), p0.ravel(), lim.ravel())
        x = np.swapaxes(x.reshape(p0.shape), 0, 1).reshape(self.A.shape[0], 12)
        return x, lim_i, lim_v

    def scaling(self, margin: float = 0.9):
        """Stretch k (N,) ≥ 1: the smallest stretch after which |i| ≤ margin·current_limit
        and |v| ≤ margin·voltage_limit (each tightened by the friction bound)
        hold at k and at every k' > k; inf where they fail at rest or a
        coefficient is not finite (singular pose).
        """
        x = self._exits(margin)[0].min(axis=1)
        with np.errstate(divide='ignore'):
            return 1.0 / x

    def binding(self, margin: float = 0.9):
        """(k, strut, limit): :meth:`scaling`'s k (N,), and per sample the strut
        (N,) int 0-5 and the limit (N,) str 'current' | 'voltage' that sets it;
        where k = 1, the one using the largest fraction of its limit.
        """
        x, lim_i, lim_v = self._exits(margin)
        n = x.shape[0]
        j = np.argmin(x, axis=1)
        xm = x[np.arange(n), j]
        free = xm >= 1.0
        if np.any(free):
            with np.errstate(divide='ignore', invalid='ignore'):
                used = np.concatenate((np.abs(self.current()) / lim_i,
                                       np.abs(self.voltage()) / lim_v), axis=1)
            j = np.where(free, np.argmax(np.nan_to_num(used, nan=np.inf), axis=1), j)
        with np.errstate(divide='ignore'):
            k = 1.0 / xm
        return k, j % 6, np.where(j < 6, 'current', 'voltage')


def _poly(p3, p2, p1, p0, x):
    return ((p3 * x + p2) * x + p1) * x + p0


def _quadratic_roots(a, b, c):
    """Real roots (r1 ≤ r2) of a x² + b x + c, NaN where absent; a may be 0."""
    disc = b * b - 4.0 * a * c
    ok = disc >= 0
    s = np.sqrt(np.where(ok, disc, 0.0))
    qq = -0.5 * (b + np.copysign(s, b))
    with np.errstate(divide='ignore', invalid='ignore'):
        r1 = np.where(a != 0, qq / a, np.nan)
        r2 = np.where(qq != 0, c / qq, np.where(a != 0, 0.0, np.nan))
    r1 = np.where(ok, r1, np.nan)
    r2 = np.where(ok, r2, np.nan)
    return np.fmin(r1, r2), np.fmax(r1, r2)


def _first_exit(p3, p2, p1, p0, lim):
    """x* (M,) in [0, 1]: the largest x with |P(x')| ≤ lim for every x' ∈ [0, x],
    P(x) = p3 x³ + p2 x² + p1 x + p0 (all (M,)); 0 where |P(0)| > lim or a
    coefficient is not finite.

    [0, 1] splits at the real roots of P' into at most three pieces on each of
    which P is monotone, so |P| peaks at their ends: the first end beyond the
    limit closes the piece that holds the exit, found there by a bracketing
    secant (Illinois) search that keeps its feasible end.
    """
    x = np.ones_like(p0)
    finite = np.isfinite(p3) & np.isfinite(p2) & np.isfinite(p1) & np.isfinite(p0) & np.isfinite(lim)
    bad0 = ~(np.abs(p0) <= lim) | ~finite
    # |P(x)| ≤ Σ|pₖ| on [0, 1]: most polynomials of a feasible plan need nothing more
    hard = ~bad0 & ~(np.abs(p3) + np.abs(p2) + np.abs(p1) + np.abs(p0) <= lim)
    idx = np.nonzero(hard)[0]
    x[bad0] = 0.0
    if not idx.size:
        return x
    c3, c2, c1, c0, li = p3[idx], p2[idx], p1[idx], p0[idx], lim[idx]
    r1, r2 = _quadratic_roots(3.0 * c3, 2.0 * c2, c1)
    inside = lambda r: np.where((r > 0) & (r < 1), r, 1.0)                      # noqa: E731
    knots = np.sort(np.stack((inside(r1), inside(r2), np.ones_like(c0))), axis=0)   # (3, S)
    vals = _poly(c3, c2, c1, c0, knots)
    over = np.abs(vals) > li
    ex = np.nonzero(over.any(axis=0))[0]
    if not ex.size:
        return x
    first = np.argmax(over[:, ex], axis=0)
    hi = knots[first, ex]
    lo = np.where(first == 0, 0.0, knots[np.maximum(first - 1, 0), ex])
    c3, c2, c1, c0, li = c3[ex], c2[ex], c1[ex], c0[ex], li[ex]
    s = np.sign(vals[first, ex])                       # the bound crossed: +lim or −lim
    x[idx[ex]] = _exit_point((s * c3, s * c2, s * c1, s * c0 - li), lo, hi)
    return x


def _exit_point(coef, lo, hi):
    """Root of the cubic g = coef (g(t) = ((c₃t + c₂)t + c₁)t + c₀, each (S,)),
    increasing on [lo, hi] with g(lo) ≤ 0 < g(hi), vectorised: Illinois regula
    falsi, every fourth step a bisection; returns the bracket's feasible end
    (g ≤ 0) once the bracket is a few ulps wide.
    """
    out = lo.copy()
    act = np.arange(lo.size)
    glo, ghi = _poly(*coef, lo), _poly(*coef, hi)
    last = np.zeros(lo.size, dtype=bool)               # hi moved in the previous step
    first = True
    for it in range(_ITER_MAX):
        x = (lo * ghi - hi * glo) / (ghi - glo)
        x = np.where((x > lo) & (x < hi) & (it % 4 != 3), x, 0.5 * (lo + hi))
        gx = _poly(*coef, x)
        right = gx > 0
        if not first:                                   # Illinois: an end kept twice, halve its g
            glo = np.where(right & last, 0.5 * glo, glo)
            ghi = np.where(~right & ~last, 0.5 * ghi, ghi)
        first = False
        hi, ghi = np.where(right, x, hi), np.where(right, gx, ghi)
        lo, glo = np.where(right, lo, x), np.where(right, glo, gx)
        last = right
        done = (hi - lo <= 4.0 * np.finfo(float).eps * hi) | (gx == 0)
        if np.any(done):
            out[act[done]] = lo[done]
            keep = ~done
            if not np.any(keep):
                return out
            act, lo, hi, glo, ghi, last = (a[keep] for a in (act, lo, hi, glo, ghi, last))
            coef = tuple(c[keep] for c in coef)
    out[act] = lo
    return out


def drive_terms(model, q, qd, qdd, friction=False, qddd=None, dt=None) -> DriveTerms:
    """The coefficients of the scaling law along a sampled trajectory.

    q, qd, qdd, qddd, dt, friction : as :func:`drive_report` (qddd: Ȧ, Ḃ, Ċ by
    directional differences, three inverse-dynamics evaluations per sample;
    else dt: changes over one sample; neither: L di/dt left out).
    friction True: two more inverse-dynamics evaluations with friction per
    sample for :attr:`DriveTerms.friction_bound`.
    Returns :class:`DriveTerms` of N samples.
    """
    q, qd, qdd, qddd, dt = _inputs(q, qd, qdd, qddd, dt)
    mo, dr = model.motor, model.drive
    to_i = dr.K_a / mo.torque_constant               # [A per N of motor-side force], (82), (94)
    n = q.shape[0]
    if qddd is not None:
        h = drives.FD_STEP
        Q = np.concatenate((q, q + h * qd, q - h * qd))
        QD = np.concatenate((qd, qd + h * qdd, qd - h * qdd))
        QDD = np.concatenate((qdd, qdd + h * qddd, qdd - h * qddd))
    else:
        Q, QD, QDD = q, qd, qdd
    res = dyn.inverse_dynamics(model, Q, QD, QDD, friction=False, terms=True)
    Cf = res.terms['gravity']                                            # (81)
    Bf = res.terms['damping']                                            # V_a l̇ / K_a
    Af = res.motor_torques / dr.K_a - Bf - Cf                            # inertia + Coriolis
    A, B, C = Af * to_i, Bf * to_i, Cf * to_i
    if qddd is not None:
        dA, dB, dC = ((X[n:2 * n] - X[2 * n:]) / (2.0 * h) for X in (A, B, C))
        A, B, C = A[:n], B[:n], C[:n]
    elif dt is not None:
        dA, dB, dC = (_backward_rate(X, dt) for X in (A, B, C))
    else:
        dA = dB = dC = np.zeros_like(A)
    W = drives.back_emf(model, res.ld[:n])                               # (95), (96)
    fb = np.zeros_like(A)
    if friction:
        # friction current at k = 1, and at the static reactions with the same
        # sliding directions (q̇, q̈ scaled towards 0 along the path)
        tau1 = dyn.inverse_dynamics(model, q, qd, qdd, friction=True, terms=False).motor_torques
        f1 = np.abs(tau1 / mo.torque_constant - (A + B + C))
        e = _SLOW
        # ω_ε far below the slowed joint speeds: full Coulomb friction (the bound)
        r0 = dyn.inverse_dynamics(model, q, e * qd, e * e * qdd, friction=True, terms=False,
                                  omega_eps=_SLOW_OMEGA_EPS * e)
        r0n = dyn.inverse_dynamics(model, q, e * qd, e * e * qdd, friction=False, terms=False)
        f0 = np.abs(r0.motor_torques - r0n.motor_torques) / mo.torque_constant
        fb = np.fmax(f1, f0)
    return DriveTerms(A=A, B=B, C=C, W=W, dA=dA, dB=dB, dC=dC, friction_bound=fb,
                      resistance=float(mo.resistance), inductance=float(mo.inductance),
                      current_limit=float(mo.current_limit), voltage_limit=float(mo.voltage_limit))


def time_scaling(model, q, qd, qdd, friction=False, margin=0.9, qddd=None, dt=None):
    """Per-sample local time-stretch factor that keeps the drives within margin.

    Parameters
    ----------
    model : HexapodModel
        The machine (its drive, motor and limits).
    q, qd, qdd : (N, 6) pose [X, Y, Z, φ, θ, ψ] in W [m, rad] and its time
        derivatives along the planned timing.
    friction : bool
        As :func:`drive_report` (bounded, see the module docstring).
    margin : float
        In (0, 1]: use at most margin × current_limit and × voltage_limit.
    qddd, dt : (N, 6) or None, float or None
        The L di/dt term, as :func:`drive_terms` (neither: left out).

    Returns
    -------
    k : (N,) ≥ 1.  Traversing the path near sample n k[n] times slower
    (q̇ → q̇/k, q̈ → q̈/k²) keeps |i| and |v| of every strut within margin ×
    limit there, and so does any slower traversal; k[n] is the smallest such
    factor (1 where the given timing already holds).  inf where the limits fail
    at rest (gravity alone, or gravity plus the friction bound), or at a
    singular pose.

    """
    margin = _margin(margin)                                 # before the inverse dynamics
    return drive_terms(model, q, qd, qdd, friction=friction, qddd=qddd, dt=dt).scaling(margin)
