"""Motion planner: tool-path blocks -> jerk-limited platform setpoints, numpy only.

Input: the blocks of :mod:`hexapod_control.toolpath` (tool tip in the machine
frame M, orientation M_R_T, SI units) and the cell :class:`toolpath.Setup`.
Output: platform setpoints q, q̇, q̈ (6,) = [X, Y, Z, φ, θ, ψ] in W (pₒ [m],
z-x-z Euler angles [rad]) at any time, offline (:class:`Plan`) and one servo
tick at a time (:class:`Execution`, with feed override, hold, resume, abort).

How (docs/motion.md has the full account):

1. Geometry.  Each move is a piece parametrised by the tool-tip arc length s
   (a move with no tool-tip motion, a pure reorientation, by ``ROT_LENGTH`` m
   per rad).  A corner in G64 mode gets a quintic blend that matches position,
   tangent and curvature of both neighbours (G2, so the jerk stays finite),
   deviates at most the tolerance from the programmed path, and blends the
   orientation over the same stretch.  Exact stops (G61, dwell, pause, end,
   reversals, pure reorientations, tool changes) end a *section*.  Moves
   join where their platform poses do (each tip with its own tool): at a
   tool change (G43 H / G49) the tip jumps and the platform stands still.
2. Limit curve.  On a grid in s: speed limit v_lim(s) from F, feed_max, the
   path's curvature and its derivative, the angular rates per metre and the
   strut rates per metre (through the inverse kinematics), and a tangential
   acceleration bound a_t(s).
3. Profile.  Forward/backward passes (acceleration-limited) under v_lim give
   a raw profile; it is resampled on a uniform time grid (step h) and its
   acceleration is filtered by a moving average of length T_f: the result has
   piecewise-linear acceleration (constant jerk per step, |s⃛| ≤ 2 a_t / T_f),
   is monotone in s and comes to rest EXACTLY at every section end.
4. Judge.  The profile is sampled at every step and the exact tool-tip
   velocity, acceleration and jerk vectors, angular rates and strut speeds
   and accelerations (and the optional ``drive_check``) are compared with the
   limits; where one is exceeded, v_lim and a_t are lowered there and the
   profile is rebuilt, until none is.
5. Online.  :class:`Execution` advances plan time τ at a rate r (dτ/dt) that
   follows the override (or 0 for hold) with bounded ṙ and r̈; the plan keeps
   ``ONLINE_RESERVE`` of the acceleration and jerk limits free for that, so the
   limits hold during override changes and stops, and the path is unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from ._linalg import cross as _cross
from .kinematics import euler_zxz_from_rotation, so3_exp
from .toolpath import Arc, Dwell, End, Line, Pause, Source, W_R_M
from .trajectory import euler_derivatives, so3_log

__all__ = ['MotionLimits', 'PlanError', 'Plan', 'plan_program', 'Execution',
           'ROT_LENGTH', 'ONLINE_RESERVE']

#: Path length [m] given to one radian of a pure reorientation (no tool-tip motion).
ROT_LENGTH = 0.05
#: Fraction of the acceleration and jerk limits the offline plan leaves free for
#: the online override / hold time scaling.
ONLINE_RESERVE = 0.2
#: Sharpest corner [rad of turning] that is blended; sharper ones stop exactly.
MAX_BLEND_TURN = math.radians(160.0)
_GRID_DS = 0.002            # m: largest grid step of the limit curve along a piece
_EPS_LEN = 1e-9             # m: a move shorter than this has no tool-tip motion
_MAX_ITER = 14
_TOL_USE = 0.9             # part of a blend tolerance used (the rest covers the sampled check)
_MIN_FEED_FACTOR = 1e-3    # slowest the judge may make a place, relative to its first limit curve
_MAX_KNOTS = 20_000_000    # a plan longer than this many periods is refused
_ACCEPT = 1.02              # residual excess over the planning targets accepted after 3 rounds


@dataclass(frozen=True)
class MotionLimits:
    """Cartesian limits of the planner (SI).  Strut limits come from the machine
    file (``model.limits.strut_speed`` / ``strut_acceleration``).

    feed_max [m/s]: tool-tip speed cap (G0 rapids run at it), default 0.25;
    acceleration [m/s²]: |tool-tip acceleration vector| (tangential and
    normal), default 2.0; jerk [m/s³]: |tool-tip jerk vector|, default 40;
    angular_speed [rad/s] 0.5, angular_acceleration [rad/s²] 2.0,
    angular_jerk [rad/s³] 40: of the tool orientation (= the platform's);
    blend_tolerance [m]: corner tolerance of G64 without P
    (``Blend(tolerance=inf)``), default 1e-4; the orientation tolerance of a
    blend is ``tolerance / ROT_LENGTH`` rad; jerk_limited: False gives
    trapezoidal speed profiles (no jerk limit, the paper's study).
    """

    feed_max: float = 0.25
    acceleration: float = 2.0
    jerk: float = 40.0
    angular_speed: float = 0.5
    angular_acceleration: float = 2.0
    angular_jerk: float = 40.0
    blend_tolerance: float = 1e-4
    jerk_limited: bool = True

    def __post_init__(self):
        for k in ('feed_max', 'acceleration', 'jerk', 'angular_speed', 'angular_acceleration',
                  'angular_jerk', 'blend_tolerance'):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f'MotionLimits.{k} must be finite and > 0 (got {v!r})')


class PlanError(ValueError):
    """A program the planner refuses: ``code`` (stable: 'bad_block',
    'discontinuous', 'unreachable', 'limits', 'drive'), ``source``
    (toolpath.Source: line, col) and ``reason``; str() = 'line:col: reason'.
    """

    def __init__(self, code: str, source: Source | None, reason: str):
        self.code = code
        self.source = source if source is not None else Source(0)
        self.reason = reason
        super().__init__(f'{self.source.line}:{self.source.col}: {reason}')


# ---------------------------------------------------------------- helpers --

def _norm(a):
    return np.sqrt(np.einsum('...k,...k->...', a, a))


def _mv(A, x):
    return np.einsum('...ij,...j->...i', A, x)


def _sliding_min(x, lo, hi):
    """y[i] = min(x[max(0, i-lo) : i+hi+1]) for a 1-D array (van Herk / Gil-Werman)."""
    n = len(x)
    w = lo + hi + 1
    if n == 0 or w <= 1:
        return x.copy()
    pad = np.concatenate((np.full(lo, np.inf), x, np.full(hi + (-(n + w - 1)) % w, np.inf)))
    b = pad.reshape(-1, w)
    pre = np.minimum.accumulate(b, axis=1).ravel()
    suf = np.minimum.accumulate(b[:, ::-1], axis=1)[:, ::-1].ravel()
    i = np.arange(n)
    return np.minimum(suf[i], pre[i + w - 1])


def _range_min(x, lo, hi):
    """y[i] = min(x[lo[i] : hi[i] + 1]) for index arrays lo ≤ hi (sparse table)."""
    n = len(x)
    levels = [x]
    k = 1
    while 2 * k <= n:
        prev = levels[-1]
        levels.append(np.minimum(prev[:-k], prev[k:]))
        k *= 2
    span = hi - lo + 1
    lev = np.floor(np.log2(np.maximum(span, 1))).astype(int)
    out = np.empty(len(lo))
    for j in np.unique(lev):
        m = lev == j
        t = levels[j]
        out[m] = np.minimum(t[lo[m]], t[hi[m] - (1 << j) + 1])
    return out


# Gauss-Legendre nodes on [0, 1] for the blend arc-length tables
_GL_X, _GL_W = np.polynomial.legendre.leggauss(3)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W
_BT = 32                    # arc-length table intervals per blend


def _poly_eval(C, u, order):
    """Quintic C (..., 6, 3) at u (...): list of B, B', B'', B''' (..., 3) up to ``order``."""
    u = u[..., None]
    out = []
    c = C
    for d in range(order + 1):
        # Horner on the d-th derivative coefficients
        n = c.shape[-2]
        acc = c[..., n - 1, :]
        for i in range(n - 2, -1, -1):
            acc = acc * u + c[..., i, :]
        out.append(acc)
        if d < order:
            k = np.arange(1, n, dtype=float)[:, None]
            c = c[..., 1:, :] * k
    return out


def _hermite5(P0, V0, A0, P1, V1, A1):
    """Power-basis coefficients (..., 6, 3) of the quintic with B, B', B'' given at u = 0, 1."""
    c0, c1, c2 = P0, V0, 0.5 * A0
    R0 = P1 - (c0 + c1 + c2)
    R1 = V1 - (c1 + 2 * c2)
    R2 = A1 - 2 * c2
    c3 = 10 * R0 - 4 * R1 + 0.5 * R2
    c4 = -15 * R0 + 7 * R1 - R2
    c5 = 6 * R0 - 3 * R1 + 0.5 * R2
    return np.stack((c0, c1, c2, c3, c4, c5), -2)


def _arc_tables(C):
    """Cumulative arc length (..., _BT+1) of quintics C (..., 6, 3) at u = k/_BT."""
    k = np.arange(_BT)[:, None]
    u = (k + _GL_X[None, :]) / _BT                         # (_BT, 5)
    d1 = _poly_eval(C[..., None, None, :, :], np.broadcast_to(u, C.shape[:-2] + u.shape), 1)[1]
    seg = (_norm(d1) * _GL_W).sum(-1) / _BT
    return np.concatenate((np.zeros(C.shape[:-2] + (1,)), np.cumsum(seg, -1)), -1)


# ------------------------------------------------------------------ moves --

_LINE, _ARC, _BLEND = 0, 1, 2


class _Move:
    """One programmed move as a piece of the path (tool tip in M)."""

    def __init__(self, blk, feed_max):
        self.blk = blk
        self.src = blk.source
        self.tool = np.array(blk.tool, float)
        self.R0 = np.array(blk.R_start, float)
        self.R1 = np.array(blk.R_end, float)
        self.rotvec = (np.zeros(3) if np.array_equal(self.R0, self.R1)
                       else so3_log(self.R1 @ self.R0.T))     # in M
        self.angle = float(np.linalg.norm(self.rotvec))
        if isinstance(blk, Line):
            self.kind = _LINE
            self.P0 = np.array(blk.start, float)
            d = np.array(blk.end, float) - self.P0
            tl = math.sqrt(float(d @ d))
            self.tip_len = tl
            self.D = d / tl if tl > _EPS_LEN else np.zeros(3)
        else:
            self.kind = _ARC
            n = np.array(blk.normal, float)
            n = n / np.linalg.norm(n)
            st = np.array(blk.start, float)
            c = np.array(blk.center, float)
            rv = st - c
            c = c + np.dot(rv, n) * n                          # centre in the start's plane
            rv = st - c
            r = float(np.linalg.norm(rv))
            if not r > 1e-9:
                raise PlanError('bad_block', self.src, 'arc of zero radius')
            self.c, self.n, self.r = c, n, r
            self.e1 = rv / r
            self.e2 = np.cross(n, self.e1)
            self.th, self.h = float(blk.sweep), float(blk.helix)
            self.tip_len = math.hypot(r * abs(self.th), self.h)
            end = self.pos(self.tip_len) if self.tip_len > 0 else st
            if np.linalg.norm(end - np.array(blk.end, float)) > 1e-6:
                raise PlanError('bad_block', self.src,
                                'arc end is not on the arc (start rotated by sweep plus helix)')
        self.pure_rot = self.tip_len <= _EPS_LEN
        self.L = self.angle * ROT_LENGTH if self.pure_rot else self.tip_len
        self.W = self.rotvec / self.L if self.L > 0 else np.zeros(3)   # rad per metre of s
        if blk.duration is not None:
            self.feed = self.L / blk.duration if blk.duration > 0 else feed_max
        elif blk.feed is None:
            self.feed = feed_max
        else:
            self.feed = float(blk.feed)
        if not (math.isfinite(self.feed) and self.feed > 0):
            raise PlanError('bad_block', self.src, f'feed must be > 0 (got {blk.feed!r})')
        if self.pure_rot:
            self.feed = math.inf                  # the angular limits govern a reorientation
        else:
            self.feed = min(self.feed, feed_max)

    def pos(self, sig):
        """Tool tip (3,) at path position sig [m] along this move."""
        if self.kind == _LINE:
            return self.P0 + self.D * min(sig, self.tip_len)
        f = sig / self.tip_len
        ph = self.th * f
        return self.c + self.r * (math.cos(ph) * self.e1 + math.sin(ph) * self.e2) + self.h * f * self.n

    def derivs(self, sig):
        """(p, p', p'') (3,) each at sig: arc-length derivatives (zero for pure rotations)."""
        if self.pure_rot:
            p = self.P0 if self.kind == _LINE else np.array(self.blk.start, float)
            return p, np.zeros(3), np.zeros(3)
        if self.kind == _LINE:
            return self.P0 + self.D * sig, self.D.copy(), np.zeros(3)
        L = self.tip_len
        ph = self.th * sig / L
        cph, sph = math.cos(ph), math.sin(ph)
        rad = cph * self.e1 + sph * self.e2
        tan = -sph * self.e1 + cph * self.e2
        p = self.c + self.r * rad + self.h * sig / L * self.n
        return (p, (self.r * self.th / L) * tan + (self.h / L) * self.n,
                -(self.r * self.th ** 2 / L ** 2) * rad)

    def R(self, sig):
        return so3_exp(self.W * sig) @ self.R0 if self.angle > 0 else self.R0

    def ends(self):
        """(t_end, K_end, t_start, K_start): unit tangents and curvature vectors at both ends."""
        e = getattr(self, '_ends', None)
        if e is None and self.kind == _LINE:
            z = np.zeros(3)
            e = self._ends = (self.D, z, self.D, z)
        if e is None:
            _, t1, k1 = self.derivs(self.L)
            _, t0, k0 = self.derivs(0.0)
            e = self._ends = (t1, k1, t0, k0)
        return e


# ------------------------------------------------------------------- path --

class _Path:
    """All pieces of a program in one coordinate s [m] (sections concatenated).

    Piece arrays (length P): kind, s0, L, line, feed, tool (P, 3), R0 (P, 3, 3),
    W (P, 3); lines: P0, D; arcs: c, e1, e2, n, r, th, h; blends: index into
    C (B, 6, 3), tab (B, _BT+1), Lb, Rb0, w1, w2, k1, k2.
    """

    def __init__(self):
        self.rows = []
        self.blends = []

    def add_move(self, mv, sig0, sig1):
        """The part [sig0, sig1] of a move as a piece."""
        if sig1 - sig0 <= 0:
            return
        self.rows.append({'kind': mv.kind, 'L': sig1 - sig0, 'src': mv.src, 'feed': mv.feed,
                          'tool': mv.tool, 'mv': mv, 'sig0': sig0})

    def add_blend(self, C, Rb0, w1, w2, d1, d2, feed, tool, src):
        """A blend piece (its length is computed in :meth:`finish`)."""
        self.rows.append({'kind': _BLEND, 'L': 0.0, 'src': src, 'feed': feed, 'tool': tool,
                          'b': len(self.blends)})
        self.blends.append((C, Rb0, w1, w2, d1, d2))

    def finish(self):
        n = len(self.rows)
        self.n = n
        nb = len(self.blends)
        self.C = np.array([b[0] for b in self.blends]).reshape(nb, 6, 3)
        self.tab = np.concatenate([_arc_tables(self.C[i:i + 4096]) for i in range(0, nb, 4096)]) \
            if nb else np.zeros((0, _BT + 1))
        Lb = self.tab[:, -1]
        for r in self.rows:
            if r['kind'] == _BLEND:
                r['L'] = float(Lb[r['b']])
        self.kind = np.array([r['kind'] for r in self.rows], int)
        self.L = np.array([r['L'] for r in self.rows], float)
        self.s0 = np.concatenate(([0.0], np.cumsum(self.L)))[:-1]
        self.total = float(self.s0[-1] + self.L[-1]) if n else 0.0
        self.line = np.array([r['src'].line for r in self.rows], int)
        self.srcs = [r['src'] for r in self.rows]
        self.feed = np.array([r['feed'] for r in self.rows], float)
        self.tool = np.array([r['tool'] for r in self.rows], float).reshape(n, 3)
        I3 = np.eye(3)
        self.P0 = np.zeros((n, 3))
        self.D = np.zeros((n, 3))
        self.c = np.zeros((n, 3))
        self.e1 = np.zeros((n, 3))
        self.e2 = np.zeros((n, 3))
        self.nrm = np.zeros((n, 3))
        self.r = np.ones(n)
        self.th = np.zeros(n)
        self.h = np.zeros(n)
        self.tl = np.ones(n)          # move tip length (arc formula)
        self.sig0 = np.zeros(n)       # offset of the piece in its move
        self.R0 = np.broadcast_to(I3, (n, 3, 3)).copy()
        self.W = np.zeros((n, 3))
        self.bi = np.zeros(n, int)
        for i, r in enumerate(self.rows):
            if r['kind'] == _BLEND:
                self.bi[i] = r['b']
                continue
            mv = r['mv']
            self.sig0[i] = r['sig0']
            self.R0[i] = mv.R(r['sig0']) if mv.angle > 0 else mv.R0
            self.W[i] = mv.W
            if mv.kind == _LINE:
                self.P0[i] = mv.P0 + mv.D * r['sig0']
                self.D[i] = mv.D
            else:
                if mv.pure_rot:
                    self.kind[i] = _LINE
                    self.P0[i] = np.array(mv.blk.start, float)
                    continue
                self.c[i], self.e1[i], self.e2[i], self.nrm[i] = mv.c, mv.e1, mv.e2, mv.n
                self.r[i], self.th[i], self.h[i], self.tl[i] = mv.r, mv.th, mv.h, mv.tip_len
        self.Rb0 = np.array([b[1] for b in self.blends]).reshape(nb, 3, 3)
        self.w1 = np.array([b[2] for b in self.blends]).reshape(nb, 3)
        self.w2 = np.array([b[3] for b in self.blends]).reshape(nb, 3)
        self.k1 = np.array([b[4] for b in self.blends], float).reshape(nb) / np.maximum(Lb, 1e-300) - 0.5
        self.k2 = np.array([b[5] for b in self.blends], float).reshape(nb) / np.maximum(Lb, 1e-300) - 0.5
        # u(s) tables: du/ds = 1/|B'(u)| at the table nodes (cubic Hermite inversion)
        uj = np.broadcast_to(np.arange(_BT + 1) / _BT, (nb, _BT + 1))
        self.dud = 1.0 / _norm(_poly_eval(self.C[:, None], uj, 1)[1]) if nb else np.zeros((0, _BT + 1))
        del self.rows

    # ---- evaluation ---------------------------------------------------------
    def piece(self, s):
        return np.clip(np.searchsorted(self.s0, s, 'right') - 1, 0, self.n - 1)

    def evaluate(self, s, order=3, idx=None):
        """Path at s (T,): dict p, dp, ddp, dddp (T, 3) arc-length derivatives of
        the tool tip in M; R (T, 3, 3) M_R_T; w, dw, ddw (T, 3) angular
        velocity per metre of s and its derivatives in M; tool (T, 3); idx (T,).
        """
        s = np.asarray(s, float)
        T = s.shape[0]
        if idx is None:
            idx = self.piece(s)
        sig = np.clip(s - self.s0[idx], 0.0, self.L[idx])
        kd = self.kind[idx]
        p = np.empty((T, 3))
        dp = np.zeros((T, 3))
        ddp = np.zeros((T, 3))
        dddp = np.zeros((T, 3))
        R = np.empty((T, 3, 3))
        w = np.empty((T, 3))
        dw = np.zeros((T, 3))
        ddw = np.zeros((T, 3))
        m = kd == _LINE
        if m.any():
            i = idx[m]
            sg = sig[m][:, None]
            p[m] = self.P0[i] + self.D[i] * sg
            dp[m] = self.D[i]
        m = kd == _ARC
        if m.any():
            i = idx[m]
            L = self.tl[i]
            f = (self.sig0[i] + sig[m]) / L
            ph = self.th[i] * f
            cph, sph = np.cos(ph)[:, None], np.sin(ph)[:, None]
            rad = cph * self.e1[i] + sph * self.e2[i]
            tan = -sph * self.e1[i] + cph * self.e2[i]
            r, thL = self.r[i][:, None], (self.th[i] / L)[:, None]
            p[m] = self.c[i] + r * rad + (self.h[i] * f)[:, None] * self.nrm[i]
            dp[m] = r * thL * tan + (self.h[i] / L)[:, None] * self.nrm[i]
            ddp[m] = -r * thL ** 2 * rad
            dddp[m] = -r * thL ** 3 * tan
        m0 = kd != _BLEND
        if m0.any():
            i = idx[m0]
            rot = np.any(self.W[i] != 0, -1)
            Rm = self.R0[i].copy()
            if rot.any():
                Rm[rot] = so3_exp(self.W[i][rot] * sig[m0][rot][:, None]) @ Rm[rot]
            R[m0] = Rm
            w[m0] = self.W[i]
        m = ~m0
        if m.any():
            b = self.bi[idx[m]]
            sg = sig[m]
            u = self._u_of_s(b, sg)
            Bs = _poly_eval(self.C[b], u, 3)
            sp = _norm(Bs[1])
            spp = np.einsum('ij,ij->i', Bs[1], Bs[2]) / sp
            sppp = (np.einsum('ij,ij->i', Bs[2], Bs[2]) + np.einsum('ij,ij->i', Bs[1], Bs[3]) - spp ** 2) / sp
            u1 = 1.0 / sp
            u2 = -spp / sp ** 3
            u3 = (3 * spp ** 2 - sp * sppp) / sp ** 5
            p[m] = Bs[0]
            dp[m] = Bs[1] * u1[:, None]
            ddp[m] = Bs[2] * (u1 ** 2)[:, None] + Bs[1] * u2[:, None]
            dddp[m] = (Bs[3] * (u1 ** 3)[:, None] + Bs[2] * (3 * u1 * u2)[:, None]
                       + Bs[1] * u3[:, None])
            Ro, wo, dwo, ddwo = self._blend_orientation(b, sg, self.L[idx[m]])
            R[m], w[m], dw[m], ddw[m] = Ro, wo, dwo, ddwo
        return {'p': p, 'dp': dp, 'ddp': ddp, 'dddp': dddp, 'R': R, 'w': w, 'dw': dw, 'ddw': ddw,
                'tool': self.tool[idx], 'idx': idx}

    def _u_of_s(self, b, sg):
        """Bézier parameter u at arc length sg along blends b: cubic Hermite
        interpolation of u(s) between the table nodes (du/ds = 1/|B'|).
        """
        tab = self.tab[b]
        x = np.clip(sg, 0.0, tab[:, -1])
        j = np.clip((tab <= x[:, None]).sum(-1) - 1, 0, _BT - 1)
        s_j = np.take_along_axis(tab, j[:, None], 1)[:, 0]
        hs = np.take_along_axis(tab, (j + 1)[:, None], 1)[:, 0] - s_j
        m0 = np.take_along_axis(self.dud[b], j[:, None], 1)[:, 0]
        m1 = np.take_along_axis(self.dud[b], (j + 1)[:, None], 1)[:, 0]
        f = np.where(hs > 0, (x - s_j) / np.where(hs > 0, hs, 1.0), 0.0)
        f2, f3 = f * f, f * f * f
        du = 1.0 / _BT
        u = (j * du + (-2 * f3 + 3 * f2) * du + (f3 - 2 * f2 + f) * hs * m0 + (f3 - f2) * hs * m1)
        return np.clip(u, 0.0, 1.0)

    def _blend_orientation(self, b, sg, Lb):
        u = np.clip(sg / Lb, 0.0, 1.0)
        u2, u3 = u * u, u * u * u
        wq = u3 * (10 - 15 * u + 6 * u2)
        wq1 = 30 * u2 * (1 - u) ** 2
        wq2 = 60 * u - 180 * u2 + 120 * u3
        wq3 = 60 - 360 * u + 360 * u2
        Wq = u2 * u2 * (2.5 - 3 * u + u2)
        k1, k2 = self.k1[b], self.k2[b]
        Bv = Lb * (u - Wq + k1 * wq)
        B1 = 1 - wq + k1 * wq1
        B2 = (-wq1 + k1 * wq2) / Lb
        B3 = (-wq2 + k1 * wq3) / Lb ** 2
        Av = Lb * (Wq + k2 * wq)
        A1 = wq + k2 * wq1
        A2 = (wq1 + k2 * wq2) / Lb
        A3 = (wq2 + k2 * wq3) / Lb ** 2
        w1, w2 = self.w1[b], self.w2[b]
        if not (w1.any() or w2.any()):
            z = np.zeros_like(w1)
            return self.Rb0[b].copy(), z, z.copy(), z.copy()
        Q = so3_exp(Av[:, None] * w2)
        R = Q @ so3_exp(Bv[:, None] * w1) @ self.Rb0[b]
        q1 = _mv(Q, w1)
        a1w2 = A1[:, None] * w2
        x = _cross(a1w2, q1)
        w = a1w2 + B1[:, None] * q1
        dw = A2[:, None] * w2 + B2[:, None] * q1 + B1[:, None] * x
        ddw = (A3[:, None] * w2 + B3[:, None] * q1 + 2 * B2[:, None] * x
               + B1[:, None] * (_cross(A2[:, None] * w2, q1) + _cross(a1w2, x)))
        return R, w, dw, ddw


def _corner_tangent_angle(t1, t2):
    c = float(t1[0] * t2[0] + t1[1] * t2[1] + t1[2] * t2[2])
    return math.acos(min(1.0, max(-1.0, c)))


def _distance_to_polyline(X, Y):
    """Largest distance of points X (n, 3) to the polyline through Y (m, 3)."""
    A, B = Y[:-1], Y[1:]
    d = B - A
    dd = np.maximum(np.einsum('ij,ij->i', d, d), 1e-300)
    t = np.clip(np.einsum('nij,ij->ni', X[:, None, :] - A[None], d) / dd, 0, 1)
    Pn = A[None] + t[..., None] * d[None]
    return float(np.min(_norm(X[:, None, :] - Pn), axis=1).max())


def _make_blend(m1, m2, d1, d2, tol, tol_ang):
    """Quintic G2 blend between the end of move m1 and the start of move m2:
    (C (6, 3), d1, d2) with the cut lengths d1, d2 (along m1's end and m2's
    start) shrunk until the deviation from the programmed path is ≤ tol
    (position) and the orientation blend stays within tol_ang, or None.
    """
    both_lines = m1.kind == _LINE and m2.kind == _LINE
    dW = float(np.linalg.norm(m2.W - m1.W))
    if dW > 0:
        lim = 2.0 * tol_ang / dW
        d1, d2 = min(d1, lim), min(d2, lim)
    for _ in range(12):
        if min(d1, d2) < 1e-9:
            return None
        P0, T0, K0 = m1.derivs(m1.L - d1)
        P1, T1, K1 = m2.derivs(d2)
        lam = 2.5 * math.sqrt(d1 * d2)
        C = _hermite5(P0, lam * T0, lam * lam * K0, P1, lam * T1, lam * lam * K1)
        if both_lines and d1 == d2:
            # symmetric line-line corner: the deviation is (7/64) d sin(turn)
            # at the middle, the curve's speed |B'| stays > 0 below 160°
            th = _corner_tangent_angle(T0, T1)
            dev = 7.0 / 64.0 * d1 * (math.sin(th) if th < math.pi / 2 else 1.0)
            if dev <= tol:
                return C, d1, d2
        else:
            u = np.linspace(0.0, 1.0, 65)
            X, B1 = _poly_eval(C, u, 1)
            Y = np.array([m1.pos(m1.L - d1 + d1 * f) for f in np.linspace(0, 1, 33)]
                         + [m2.pos(d2 * f) for f in np.linspace(0, 1, 33)[1:]])
            dev = _distance_to_polyline(X, Y)
            if dev <= _TOL_USE * tol:
                if np.min(_norm(B1)) < 1e-3 * lam:
                    return None
                return C, d1, d2
        f = max(0.3, min(0.9, 0.95 * _TOL_USE * tol / dev))
        d1, d2 = d1 * f, d2 * f
    return None


def _seg_dist(X, A, B):
    """Distance of points X (n, k, 3) to the segments A-B (n, 3)."""
    d = B - A
    dd = np.maximum(np.einsum('ij,ij->i', d, d), 1e-300)
    t = np.clip(np.einsum('nkj,nj->nk', X - A[:, None], d) / dd[:, None], 0.0, 1.0)
    return _norm(X - (A[:, None] + t[..., None] * d[:, None]))


def _run_corners(run, limits):
    """Blends of the corners of a run of moves: (cuts (n, 2) [m] cut from the
    start / end of each move, per corner None (smooth), 'stop' or (C, d1, d2)).
    Line-line corners in closed form, vectorised; others by _make_blend.
    """
    m = len(run)
    cuts = np.zeros((m, 2))
    data = [None] * (m - 1)
    if m < 2:
        return cuts, data
    e = [mv.ends() for mv in run]
    T1 = np.array([x[0] for x in e[:-1]])
    K1 = np.array([x[1] for x in e[:-1]])
    T2 = np.array([x[2] for x in e[1:]])
    K2 = np.array([x[3] for x in e[1:]])
    W = np.array([mv.W for mv in run])
    L = np.array([mv.L for mv in run])
    tol = np.array([mv.blk.blend.tolerance for mv in run[:-1]], float)
    tol = np.where(np.isfinite(tol) & (tol > 0), tol, limits.blend_tolerance)
    dWv = W[1:] - W[:-1]
    smooth = ((np.abs(T1 - T2).max(1) < 1e-9) & (np.abs(K1 - K2).max(1) < 1e-6)
              & (np.abs(dWv).max(1) < 1e-9))
    th = np.arccos(np.clip(np.einsum('ij,ij->i', T1, T2), -1.0, 1.0))
    tu = _TOL_USE * tol           # line-line corner: deviation (7/64)·d·sin(turn)
    d = np.where(th < math.pi / 2, tu * 64.0 / (7.0 * np.maximum(np.sin(th), 1e-12)), tu * 64.0 / 7.0)
    dW = _norm(dWv)
    with np.errstate(divide='ignore'):
        d = np.where(dW > 0, np.minimum(d, 2.0 * tol / ROT_LENGTH / dW), d)
    d1 = np.minimum(d, 0.5 * L[:-1])            # cut from the end of move k
    d2 = np.minimum(d, 0.5 * L[1:])             # cut from the start of move k + 1
    d = np.minimum(d1, d2)
    kinds = np.array([mv.kind for mv in run])
    lines = (kinds[:-1] == _LINE) & (kinds[1:] == _LINE)
    fast = lines & ~smooth & (d >= 1e-9)
    if fast.any():
        i = np.flatnonzero(fast)
        Cpt = np.array([run[k].blk.end for k in i], float)             # the programmed corners
        e1, e2 = d1[i].copy(), d2[i].copy()
        # a move eaten entirely by the blends at both its ends is a junction of
        # two blends: they share a curvature there (the mean of the two
        # corners' turning per length, normal to the move), so that a chain of
        # tiny segments gets a curve of slowly varying curvature instead of
        # one returning to zero at every segment's middle
        pos = np.full(m - 1, -1)
        pos[i] = np.arange(len(i))
        Kc = (T2[i] - T1[i]) / (e1 + e2)[:, None]
        kk = np.arange(1, m - 1)
        junc = (pos[kk - 1] >= 0) & (pos[kk] >= 0) & (d2[kk - 1] + d1[kk] >= L[kk] * (1 - 1e-9))
        Kj = np.zeros((m, 3))
        jk = kk[junc]
        if jk.size:
            Km = 0.5 * (Kc[pos[jk - 1]] + Kc[pos[jk]])
            Dk = T2[jk - 1]
            Kj[jk] = Km - np.einsum('ij,ij->i', Km, Dk)[:, None] * Dk
        uu = np.linspace(0.0, 1.0, 17)
        for _ in range(2 * m + 8):
            P0 = Cpt - e1[:, None] * T1[i]
            P1 = Cpt + e2[:, None] * T2[i]
            # tangent lengths: 2.5 × the cut puts the Bézier's inner control
            # points on the corner (closed-form deviation); with a shared
            # curvature the chord-like length (e1 + e2) keeps the curve near circular
            cv = (np.abs(Kj[i]).max(1) + np.abs(Kj[i + 1]).max(1) > 0)[:, None]
            l0 = np.where(cv, (e1 + e2)[:, None], 2.5 * e1[:, None])
            l1 = np.where(cv, (e1 + e2)[:, None], 2.5 * e2[:, None])
            A0 = l0 ** 2 * Kj[i]                       # at the end of move k
            A1 = l1 ** 2 * Kj[i + 1]                   # at the start of move k + 1
            C = _hermite5(P0, l0 * T1[i], A0, P1, l1 * T2[i], A1)
            X = _poly_eval(C[:, None], np.broadcast_to(uu, (len(i), len(uu))), 0)[0]   # (n, 17, 3)
            dev = np.minimum(_seg_dist(X, P0, Cpt), _seg_dist(X, Cpt, P1)).max(1)
            bad = dev > _TOL_USE * tol[i]
            if not bad.any():
                break
            curved = bad & (np.abs(Kj[i]).max(1) + np.abs(Kj[i + 1]).max(1) > 0)
            straight = bad & ~curved
            f = np.clip(0.9 * _TOL_USE * tol[i] / np.maximum(dev, 1e-300), 0.3, 0.9)
            e1 = np.where(straight, e1 * f, e1)
            e2 = np.where(straight, e2 * f, e2)
            Kj[i[bad]] = 0.0
            Kj[i[bad] + 1] = 0.0
        for n_, k in enumerate(i):
            if min(e1[n_], e2[n_]) < 1e-9:
                data[k] = 'stop'
                continue
            data[k] = (C[n_], float(e1[n_]), float(e2[n_]))
            cuts[k, 1] = e1[n_]
            cuts[k + 1, 0] = e2[n_]
    for k in np.flatnonzero(~fast & ~smooth):
        res = None
        if d[k] >= 1e-9:
            res = _make_blend(run[k], run[k + 1], float(d1[k]), float(d2[k]), float(tol[k]),
                              float(tol[k]) / ROT_LENGTH)
        if res is None:
            data[k] = 'stop'
            continue
        data[k] = res
        cuts[k, 1] = res[1]
        cuts[k + 1, 0] = res[2]
    return cuts, data


# ------------------------------------------------------------ sections ----

def _build(blocks, limits, feed_max, setup):
    """Parse blocks into moves and waits: returns (path, timeline) where the
    timeline is a list of ('sec', s0, s1, src) / ('dwell', seconds, src) /
    ('pause', optional, src) / ('end', src).
    """
    items = []
    mvs = []
    for blk in blocks:
        if isinstance(blk, (Line, Arc)):
            mv = _Move(blk, feed_max)
            if mv.L <= 0:
                continue                                      # no motion at all
            mv.k = len(mvs)                                   # its index among the moves
            mvs.append(mv)
            items.append(mv)
        elif isinstance(blk, Dwell):
            if not (math.isfinite(blk.seconds) and blk.seconds >= 0):
                raise PlanError('bad_block', blk.source, f'dwell must be >= 0 s (got {blk.seconds})')
            items.append(blk)
        elif isinstance(blk, (Pause, End)):
            items.append(blk)
            if isinstance(blk, End):
                break
        else:
            raise PlanError('bad_block', getattr(blk, 'source', None),
                            f'unknown block {type(blk).__name__}')
    # continuity of the PLATFORM pose between consecutive moves, each move's tip
    # taken with its own tool: a tool change (G43 H / G49) moves the programmed
    # point, not the platform, so the tip may jump there and the platform may not
    tool_change = [False] * len(mvs)          # [k]: the tool changes after move k
    if len(mvs) > 1:
        tl = np.array([m.tool for m in mvs])
        R0 = np.array([m.R0 for m in mvs[1:]])
        R1 = np.array([m.R1 for m in mvs[:-1]])
        po0 = setup.tip_to_platform(np.array([m.blk.start for m in mvs[1:]], float), R0, tl[1:])[0]
        po1 = setup.tip_to_platform(np.array([m.blk.end for m in mvs[:-1]], float), R1, tl[:-1])[0]
        gap = _norm(po0 - po1)
        rgap = np.abs(R0 - R1).max((1, 2))
        tgap = _norm(tl[1:] - tl[:-1])
        tool_change = (tgap > 0).tolist()
        bad = np.flatnonzero((gap > 1e-6) | (rgap > 1e-6))
        if bad.size:
            k = int(bad[0])
            change = f', after a tool change of {tgap[k] * 1e3:.4g} mm' if tgap[k] > 0 else ''
            raise PlanError('discontinuous', mvs[k + 1].src,
                            f'move does not start where the previous one ended ({gap[k] * 1e3:.4g} mm '
                            f'of the platform, orientation {rgap[k]:.3g}{change})')
    path = _Path()
    timeline = []
    i = 0
    n = len(items)
    while i < n:
        it = items[i]
        if not isinstance(it, _Move):
            if isinstance(it, Dwell):
                timeline.append(('dwell', float(it.seconds), it.source))
            elif isinstance(it, Pause):
                timeline.append(('pause', it.optional, it.source))
            else:
                timeline.append(('end', it.source))
            i += 1
            continue
        # a run of moves joined without a stop
        run = [it]
        while i + 1 < n and isinstance(items[i + 1], _Move):
            a, b = run[-1], items[i + 1]
            if a.blk.blend.exact or a.pure_rot or b.pure_rot or tool_change[a.k]:
                break                   # an exact stop; at a tool change the tip jumps
            t1 = a.ends()[0]
            t2 = b.ends()[2]
            if _corner_tangent_angle(t1 / np.linalg.norm(t1), t2 / np.linalg.norm(t2)) > MAX_BLEND_TURN:
                break
            run.append(b)
            i += 1
        i += 1
        cuts, blend_data = _run_corners(run, limits)
        # emit sections, splitting at corners that could not be blended
        sec_pieces_start = len(path.rows)
        for k, mv in enumerate(run):
            path.add_move(mv, cuts[k][0], mv.L - cuts[k][1])
            if k < len(run) - 1:
                bd = blend_data[k]
                if bd == 'stop':
                    timeline.append(['sec', sec_pieces_start, len(path.rows), mv.src])
                    sec_pieces_start = len(path.rows)
                elif bd is not None:
                    C, d1, d2 = bd
                    b = run[k + 1]
                    path.add_blend(C, mv.R(mv.L - d1), mv.W, b.W, d1, d2, min(mv.feed, b.feed),
                                   mv.tool, mv.src)
        timeline.append(['sec', sec_pieces_start, len(path.rows), run[-1].src])
    path.finish()
    ends = np.concatenate((path.s0, [path.total])) if path.n else np.zeros(1)
    for ent in timeline:
        if ent[0] == 'sec':
            ent[1], ent[2] = float(ends[ent[1]]), float(ends[ent[2]])
    return path, [tuple(e) for e in timeline]


# -------------------------------------------------------- machine motion --

class _Machine:
    """What the planner needs of the machine: strut geometry and limits, the
    cell's machine origin, and the planning limits (with the online reserve).
    """

    def __init__(self, model, setup, limits: MotionLimits):
        self.model = model
        self.aP = np.array(model.platform_points, float)
        self.b = np.array(model.base_points, float)
        self.origin = np.array(setup.machine_origin, float)
        lim = model.limits
        self.ld_max = lim.strut_speed if lim.strut_speed is not None else math.inf
        self.ldd_max = lim.strut_acceleration if lim.strut_acceleration is not None else math.inf
        k = 1.0 - ONLINE_RESERVE
        self.lim = limits
        self.A = limits.acceleration * k
        self.Al = self.ldd_max * k
        self.Aw = limits.angular_acceleration * k
        jl = limits.jerk_limited
        self.J = limits.jerk * k if jl else math.inf
        self.Jw = limits.angular_jerk * k if jl else math.inf

    def state(self, ev, sd, sdd, sddd, want_struts=True):
        """Motion at path points ev (``_Path.evaluate``) moved with ṡ, s̈, s⃛ (T,):
        tool tip v, a, j (T, 3) in M; ω, α, ζ (T, 3) in M; platform po, pod, podd
        (T, 3) in W; R_W (T, 3, 3) = W_R_P; ω_W, α_W (T, 3); struts ld, ldd (T, 6).
        """
        sd, sdd, sddd = (np.asarray(x, float)[:, None] for x in (sd, sdd, sddd))
        p, dp, ddp, dddp = ev['p'], ev['dp'], ev['ddp'], ev['dddp']
        v = dp * sd
        a = ddp * sd ** 2 + dp * sdd
        j = dddp * sd ** 3 + 3 * ddp * sd * sdd + dp * sddd
        w, dw, ddw = ev['w'], ev['dw'], ev['ddw']
        om = w * sd
        al = dw * sd ** 2 + w * sdd
        ze = ddw * sd ** 3 + 3 * dw * sd * sdd + w * sddd
        RW = np.matmul(W_R_M, ev['R'])
        omW, alW = om @ W_R_M.T, al @ W_R_M.T
        rt = _mv(RW, ev['tool'])                                   # tool tip from pₒ, in W
        wr = _cross(omW, rt)
        po = self.origin + p @ W_R_M.T - rt
        pod = v @ W_R_M.T - wr
        podd = a @ W_R_M.T - _cross(alW, rt) - _cross(omW, wr)
        out = {'v': v, 'a': a, 'j': j, 'om': om, 'al': al, 'ze': ze, 'po': po, 'pod': pod, 'podd': podd,
               'RW': RW, 'omW': omW, 'alW': alW}
        if want_struts:
            Ra = np.matmul(self.aP[None], np.swapaxes(RW, 1, 2))   # (T, 6, 3)
            L = po[:, None, :] + Ra - self.b[None]
            l = _norm(L)
            n = L / l[..., None]
            wRa = _cross(omW[:, None, :], Ra)
            ad = pod[:, None, :] + wRa
            add = podd[:, None, :] + _cross(alW[:, None, :], Ra) + _cross(omW[:, None, :], wRa)
            ld = np.einsum('tki,tki->tk', n, ad)
            ldd = np.einsum('tki,tki->tk', n, add) + (np.einsum('tki,tki->tk', ad, ad) - ld ** 2) / l
            out['ld'], out['ldd'] = ld, ldd
        return out


def _limit_curve(mach, path, ev, st1):
    """v_lim (G,) [m/s of s] and a_t (G,) [m/s² of s] on the grid from the
    path's derivatives ``ev`` and the motion ``st1`` at ṡ = 1, s̈ = 0.
    """
    lim = mach.lim
    inf = math.inf
    with np.errstate(divide='ignore', invalid='ignore'):
        cp = _norm(ev['dp'])
        k2, k3 = _norm(ev['ddp']), _norm(ev['dddp'])
        w0, w1, w2 = _norm(ev['w']), _norm(ev['dw']), _norm(ev['ddw'])
        l1 = np.abs(st1['ld']).max(-1)
        l2 = np.abs(st1['ldd']).max(-1)
        F = path.feed[ev['idx']]
        v = np.minimum(F, np.where(cp > 0, lim.feed_max / cp, inf))
        v = np.minimum(v, np.sqrt(0.6 * mach.A / k2))
        v = np.minimum(v, np.cbrt(0.25 * mach.J / k3))
        v = np.minimum(v, lim.angular_speed / w0)
        v = np.minimum(v, np.sqrt(0.5 * mach.Aw / w1))
        v = np.minimum(v, np.cbrt(0.25 * mach.Jw / w2))
        v = np.minimum(v, mach.ld_max / l1)
        v = np.minimum(v, np.sqrt(0.5 * mach.Al / l2))
        a = np.minimum(0.8 * mach.A / cp, 0.5 * mach.Aw / w0)
        a = np.minimum(a, 0.5 * mach.Al / l1)
        a = np.minimum(a, 0.25 * mach.J / (3 * k2 * v))
        a = np.minimum(a, 0.25 * mach.Jw / (3 * w1 * v))
        gj = np.maximum(cp / (0.5 * mach.J), w0 / (0.5 * mach.Jw))
    v = np.where(np.isfinite(v), v, lim.feed_max)
    a = np.where(np.isfinite(a), a, lim.acceleration)
    return v, a, gj


def _passes(sg, vlim, at, stop):
    """Acceleration-limited forward/backward passes: speed (G,) on the grid."""
    U = vlim * vlim
    U[stop] = 0.0
    ds = np.diff(sg)
    c = 2.0 * np.minimum(at[:-1], at[1:]) * ds
    C = np.concatenate(([0.0], np.cumsum(c)))
    f = C + np.minimum.accumulate(U - C)
    cr = c[::-1]
    Cr = np.concatenate(([0.0], np.cumsum(cr)))
    b = (Cr + np.minimum.accumulate(U[::-1] - Cr))[::-1]
    return np.sqrt(np.maximum(np.minimum(f, b), 0.0))


class _Profile:
    """s(t) on knots t_k = k·h: S, V, A (K+1,), jerk Jk (K+1,) per step (last 0);
    raw positions Sraw (K+1,); pauses [(k, line, optional)], waits (dwells)
    [(k0, k1, line)].
    """


def _build_profile(sg, v, timeline, gidx, h, Ns):
    """The filtered profile from the grid speeds v (G,) of the passes: per
    section, resample the raw profile on the knots (stretched to a whole
    number of steps, scaled to its exact length), then average its
    acceleration over Ns[section] steps (exact integration: piecewise-linear
    acceleration), followed by the rest that lets the filter come to rest.
    """
    Sl, Vl, Al, Jl, Rl = [], [], [], [], []
    pauses, waits = [], []
    k = 0
    end_s = 0.0
    for ent in timeline:
        kind = ent[0]
        if kind == 'sec':
            s0, s1 = ent[1], ent[2]
            j0, j1 = gidx[id(ent)]
            N = Ns[id(ent)]
            sgs, vs = sg[j0:j1 + 1], v[j0:j1 + 1].copy()
            vs[0] = vs[-1] = 0.0
            ds = np.diff(sgs)
            vsum = vs[:-1] + vs[1:]
            dt = np.where(vsum > 0, 2 * ds / np.where(vsum > 0, vsum, 1.0), 0.0)
            tc = np.concatenate(([0.0], np.cumsum(dt)))
            T = tc[-1]
            L = s1 - s0
            if not T < _MAX_KNOTS * h:
                raise PlanError('limits', ent[3], f'the program would take {T:.3g} s at its limits')
            n = max(2, int(math.ceil(T / h - 1e-9)))
            c = n * h / T
            tk = np.arange(n + 1) * (h / c)
            i = np.clip(np.searchsorted(tc, tk, 'right') - 1, 0, len(dt) - 1)
            acc = np.where(dt[i] > 0, (vs[i + 1] - vs[i]) / np.where(dt[i] > 0, dt[i], 1.0), 0.0)
            vk = (vs[i] + acc * (tk - tc[i])) / c
            vk[0] = vk[-1] = 0.0
            dist = h * 0.5 * (vk[:-1] + vk[1:]).sum()
            vk *= L / dist
            araw = np.diff(vk) / h
            sraw = np.concatenate(([0.0], np.cumsum(h * 0.5 * (vk[:-1] + vk[1:]))))
            a_pad = np.concatenate((araw, np.zeros(N)))
            cs = np.concatenate(([0.0], np.cumsum(a_pad)))
            m = n + N
            kk = np.arange(m + 1)
            af = (cs[kk] - cs[np.maximum(kk - N, 0)]) / N
            jf = np.diff(af) / h
            vf = np.concatenate(([0.0], np.cumsum(0.5 * h * (af[:-1] + af[1:]))))
            sf = np.concatenate(([0.0], np.cumsum(h * vf[:-1] + h * h * (2 * af[:-1] + af[1:]) / 6)))
            g = L / sf[-1]
            Sl.append(s0 + g * sf[:-1])
            Vl.append(g * vf[:-1])
            Al.append(g * af[:-1])
            Jl.append(g * jf)
            Rl.append(s0 + np.concatenate((sraw, np.full(N, L)))[:-1])
            k += m
            end_s = s1
        elif kind == 'dwell':
            m = int(math.ceil(ent[1] / h - 1e-9))
            if m:
                waits.append((k, k + m, ent[2].line))
                for lst, val in ((Sl, end_s), (Vl, 0.0), (Al, 0.0), (Jl, 0.0), (Rl, end_s)):
                    lst.append(np.full(m, val))
                k += m
        elif kind == 'pause':
            pauses.append((k, ent[2].line, ent[1]))
    P = _Profile()
    cat = (lambda lst, last: np.concatenate(lst + [np.array([last])]))
    P.S = cat(Sl, end_s)
    P.V = cat(Vl, 0.0)
    P.A = cat(Al, 0.0)
    P.Jk = np.concatenate(Jl + [np.zeros(1)]) if Jl else np.zeros(1)
    P.Sraw = cat(Rl, end_s)
    P.K = len(P.S) - 1
    P.h = h
    P.pauses = pauses
    P.waits = waits
    return P


def _profile_at(P, t):
    """(s, ṡ, s̈, s⃛) at times t (T,) from a profile (exact piecewise cubic)."""
    t = np.asarray(t, float)
    k = np.clip(np.floor(t / P.h).astype(np.int64), 0, max(P.K - 1, 0))
    tau = np.clip(t - k * P.h, 0.0, P.h)
    after = t >= P.K * P.h
    tau = np.where(after, 0.0, tau)
    k = np.where(after, P.K, k)
    j = np.where(after, 0.0, P.Jk[np.minimum(k, len(P.Jk) - 1)])
    a0, v0, s0 = P.A[k], P.V[k], P.S[k]
    before = t <= 0
    s = s0 + v0 * tau + a0 * tau ** 2 / 2 + j * tau ** 3 / 6
    sd = v0 + a0 * tau + j * tau ** 2 / 2
    sdd = a0 + j * tau
    z = np.where(before, 0.0, 1.0)
    return np.where(before, P.S[0], s), sd * z, sdd * z, j * z


class Plan:
    """An offline-planned program (immutable).

    duration [s] at override 1; length [m] of the tool-tip path; blocks: the
    input blocks; peak_feed [m/s], peak_acceleration [m/s²], peak_jerk [m/s³]
    of the tool tip, peak_strut_speed [m/s], peak_strut_acceleration [m/s²],
    peak_angular_speed [rad/s] (at the plan's knots, override 1); period [s]:
    the knot spacing (the servo period it was planned for); iterations: the
    judge's rounds; drive_factor_max: the largest drive_check factor left (1
    when none or none given).
    """

    def __init__(self, **kw):
        self.__dict__.update(kw)

    def _eval_t(self, t, want_struts=False):
        s, sd, sdd, sddd = _profile_at(self._P, t)
        ev = self._path.evaluate(s)
        st = self._mach.state(ev, sd, sdd, sddd, want_struts=want_struts)
        return s, sd, ev, st

    def _euler(self, s, RW):
        g = np.clip(np.searchsorted(self._sg, s), 0, len(self._sg) - 1)
        return euler_zxz_from_rotation(RW, self._eref[g])

    def _q(self, s, st):
        e = self._euler(s, st['RW'])
        ed, edd, _ = euler_derivatives(e, st['omW'], st['alW'])
        return (np.concatenate((st['po'], e), -1), np.concatenate((st['pod'], ed), -1),
                np.concatenate((st['podd'], edd), -1))

    def sample(self, t):
        """(q, q̇, q̈) at times t (T,) [s]: each (T, 6) [X, Y, Z, φ, θ, ψ] in W
        [m, rad] and their rates (Euler-angle rates).  Before 0 / after
        ``duration``: rest at the start / end.  Pauses take no plan time.
        """
        t = np.atleast_1d(np.asarray(t, float))
        s, _, _, st = self._eval_t(t)
        return self._q(s, st)

    def tip(self, t):
        """The tip of the tool in use at each of the times t (T,) [s] (at a tool
        change, where the platform is at rest, the new tool's), as
        (p_tip (T, 3) in M [m], M_R_T (T, 3, 3)).
        """
        t = np.atleast_1d(np.asarray(t, float))
        s = _profile_at(self._P, t)[0]
        ev = self._path.evaluate(s, order=0)
        return ev['p'], ev['R']

    def sample_info(self, t):
        """Dict of arrays at t (T,): s [m] along the path, feed [m/s] (tool-tip
        speed), line (program line), tool-tip velocity/acceleration/jerk norms
        'accel' [m/s²], 'jerk' [m/s³]: of the tip of the tool in use at each time,
        tool (T, 3) [m] that tool's tip in P, feed_programmed [m/s] (the piece's
        F, or feed_max for G0, capped at feed_max; inf on a pure reorientation,
        which the angular limits govern).
        """
        t = np.atleast_1d(np.asarray(t, float))
        s, sd, ev, st = self._eval_t(t)
        line = self._path.line[ev['idx']].copy()
        k = np.clip(np.floor(t / self.period).astype(int), 0, self._P.K)
        for k0, k1, ln in self._P.waits:
            line[(k >= k0) & (k < k1)] = ln
        return {'s': s, 'feed': _norm(st['v']), 'line': line, 'accel': _norm(st['a']), 'jerk': _norm(st['j']),
                'tool': ev['tool'], 'feed_programmed': self._path.feed[ev['idx']].copy()}

    # knot tables for Execution
    def _knot_tables(self, k0, k1):
        """(q (n, 6), q' (n, 6), q'' (n, 6)) in plan time at knots k0 .. k1-1."""
        t = np.arange(k0, k1) * self.period
        return self.sample(t)


def _ratios(mach, st, feed_ok):
    """Per-sample worst ratio to the limit of each kind: (speed, accel, jerk) (T,)."""
    lim = mach.lim
    with np.errstate(divide='ignore', invalid='ignore'):
        rv = np.maximum(_norm(st['v']) / feed_ok, _norm(st['om']) / lim.angular_speed)
        rv = np.maximum(rv, np.abs(st['ld']).max(-1) / mach.ld_max)
        ra = np.maximum(_norm(st['a']) / mach.A, _norm(st['al']) / mach.Aw)
        ra = np.maximum(ra, np.abs(st['ldd']).max(-1) / mach.Al)
        rj = np.maximum(_norm(st['j']) / mach.J, _norm(st['ze']) / mach.Jw)
    return rv, ra, rj


def _grid(path):
    """Grid in s: (sg (G,), piece index per point)."""
    L = path.L
    n = np.maximum(2, np.ceil(L / _GRID_DS)).astype(int)
    n = np.maximum(n, np.ceil(_norm(path.W) * L / 0.1).astype(int))
    n = np.where(path.kind == _ARC, np.maximum(n, np.ceil(np.abs(path.th) * L / path.tl / 0.2)), n)
    n = np.where(path.kind == _BLEND, np.maximum(n, 6), n).astype(int)
    rep = np.repeat(np.arange(path.n), n)
    start = np.repeat(np.cumsum(n) - n, n)
    f = (np.arange(rep.size) - start) / n[rep]
    sg = np.concatenate((path.s0[rep] + L[rep] * f, [path.total]))
    idx = np.concatenate((rep, [path.n - 1]))
    return sg, idx


def plan_program(model, setup, blocks, limits: MotionLimits | None = None, period: float = 1e-3,
                 drive_check=None) -> Plan:
    """Plan a program: blocks (toolpath Line / Arc / Dwell / Pause / End, tool
    tip in M) for the machine ``model`` in the cell ``setup``, with ``limits``
    (default MotionLimits()), knots every ``period`` [s] (the servo period).

    drive_check: optional callable(q (N, 6), q̇, q̈) -> k (N,) ≥ 1, the factor
    by which time must be stretched at each sample to keep the drives within
    their limits; the planner slows the feed where k > 1 and replans.
    Raises :class:`PlanError` (line, column, reason).
    """
    limits = limits or MotionLimits()
    period = float(period)
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f'period must be > 0 (got {period})')
    mach = _Machine(model, setup, limits)
    path, timeline = _build(list(blocks), limits, limits.feed_max, setup)
    h = period
    if path.n == 0:
        src = next((e[-1] for e in timeline if isinstance(e[-1], Source)), None)
        raise PlanError('bad_block', src, 'the program has no motion')
    sg, gpiece = _grid(path)
    ev = path.evaluate(sg, idx=gpiece)
    st1 = mach.state(ev, np.ones(len(sg)), np.zeros(len(sg)), np.zeros(len(sg)))
    # reference Euler angles along the grid (continuous branch) and reachability
    e = euler_zxz_from_rotation(st1['RW'])
    e[:, 0], e[:, 2] = np.unwrap(e[:, 0]), np.unwrap(e[:, 2])
    qg = np.concatenate((st1['po'], e), -1)
    from .kinematics import reachable
    rot = np.flatnonzero(np.any(path.W[gpiece] != 0, -1))
    sub = np.unique(np.concatenate((np.searchsorted(sg, np.arange(0.0, path.total, 1e-3)), rot,
                                    [len(sg) - 1])))
    sub = np.clip(sub, 0, len(sg) - 1)
    ok = np.ones(len(sg), bool)
    ok[sub] = reachable(model, qg[sub])
    if not ok.all():
        i = int(np.argmin(ok))
        raise PlanError('unreachable', path.srcs[gpiece[i]],
                        f'the path leaves the workspace at tool tip '
                        f'{np.round(ev["p"][i] * 1e3, 3).tolist()} mm '
                        f'(platform pose {np.round(qg[i], 4).tolist()})')
    vlim, at, gj = _limit_curve(mach, path, ev, st1)
    stop = np.zeros(len(sg), bool)
    gidx = {}
    for ent in timeline:
        if ent[0] == 'sec':
            j0 = int(np.searchsorted(sg, ent[1] - 1e-12))
            j1 = int(np.searchsorted(sg, ent[2] - 1e-12))
            j1 = min(j1, len(sg) - 1)
            gidx[id(ent)] = (j0, j1)
            stop[j0] = stop[j1] = True
    # filter length per section: the raw acceleration is capped at √(v_peak·j_s),
    # which balances the raw ramp time against the filter's T_f = a / j_s
    Ns = {}
    v0 = _passes(sg, vlim, at, stop)
    for ent in timeline:
        if ent[0] != 'sec':
            continue
        j0, j1 = gidx[id(ent)]
        if not limits.jerk_limited:
            Ns[id(ent)] = 1
            continue
        sl = slice(j0, j1 + 1)
        gmax = float(np.max(gj[sl]))
        aopt = math.sqrt(max(float(np.max(v0[sl])), 1e-9) / gmax)
        at[sl] = np.minimum(at[sl], aopt)
        Ns[id(ent)] = max(1, int(math.ceil(float(np.max(at[sl] * gj[sl])) / h)))
    N = max(Ns.values()) if Ns else 1
    # the filter averages the raw speed over T_f: lower v_lim to its minimum
    # within ± v·T_f/2 (v from the passes), twice, before the judge's rounds
    if limits.jerk_limited:
        Tg = np.zeros(len(sg))
        for ent in timeline:
            if ent[0] == 'sec':
                j0, j1 = gidx[id(ent)]
                Tg[j0:j1 + 1] = np.maximum(Tg[j0:j1 + 1], Ns[id(ent)] * h)
        for _ in range(1):
            v0 = _passes(sg, vlim, at, stop)
            w = 0.5 * v0 * Tg
            lo = np.searchsorted(sg, sg - w, 'left')
            hi = np.minimum(np.searchsorted(sg, sg + w, 'right') - 1, len(sg) - 1)
            vlim = np.minimum(vlim, _range_min(vlim, lo, np.maximum(hi, lo)))
    feed_lim = np.minimum(path.feed, limits.feed_max)
    ld0 = np.ones(len(sg))
    P = None
    it = 0
    kmax = 1.0
    for it in range(1, _MAX_ITER + 1):
        v = _passes(sg, vlim, at, stop)
        P = _build_profile(sg, v, timeline, gidx, h, Ns)
        t = np.arange(P.K + 1) * h
        s, sd, sdd, sddd = _profile_at(P, t)
        evk = path.evaluate(s)
        st = mach.state(evk, sd, sdd, sddd)
        rv, ra, rj = _ratios(mach, st, feed_lim[evk['idx']])
        fv = np.minimum(np.minimum(1.0 / np.maximum(rv, 1.0), np.maximum(ra, 1.0) ** -0.5),
                        np.maximum(rj, 1.0) ** (-1.0 / 3.0))
        fa = 1.0 / np.maximum(np.maximum(ra, rj), 1.0)
        kk = None
        if drive_check is not None:
            dummy = Plan(_P=P, _path=path, _mach=mach, _sg=sg, _eref=e, period=h)
            q, qd, qdd = dummy._q(s, st)
            kk = np.asarray(drive_check(q, qd, qdd), float).reshape(-1)
            kk = np.where(np.isfinite(kk), np.maximum(kk, 1.0), 1e3)
            kmax = float(kk.max())
            fv = np.minimum(fv, 1.0 / kk)
            fa = np.minimum(fa, 1.0 / kk ** 2)
        bad = (fv < 1.0 - 1e-9) | (fa < 1.0 - 1e-9)
        if it >= 3 and rv.max() <= 1.0 + 1e-6 and max(ra.max(), rj.max()) <= _ACCEPT and kmax <= 1.0 + 1e-3:
            break
        if not bad.any():
            break
        if it == _MAX_ITER or (kk is not None and float(ld0.min()) * float(fv.min()) < _MIN_FEED_FACTOR):
            break
        fv = np.where(bad, fv * 0.97 ** it, 1.0)
        fa = np.where(bad, fa * 0.93 ** it, 1.0)
        kj = np.clip(np.searchsorted(P.Sraw, sg), 0, P.K)
        wide = (N + 2) * min(it, 3)
        gv = _sliding_min(fv, 2 * min(it, 3), wide)[kj]
        ga = _sliding_min(fa, 2 * min(it, 3), wide)[kj]
        vlim = vlim * gv
        at = at * ga
        ld0 = ld0 * gv
    worst = max(float(rv.max()), float(ra.max()) * (1 - ONLINE_RESERVE),
                float(rj.max()) * (1 - ONLINE_RESERVE))
    if kmax > 1.0 + 1e-3 or worst > 1.0 + 1e-3:
        i = int(np.argmax(np.maximum(np.maximum(rv, ra * (1 - ONLINE_RESERVE)), rj * (1 - ONLINE_RESERVE))
                          if kmax <= 1.0 + 1e-3 else kk))
        code = 'drive' if kmax > 1.0 + 1e-3 else 'limits'
        why = (f'the drives need {kmax:.3g}x more time even at {float(ld0.min()):.2g} of the feed'
               if code == 'drive' else 'the limits cannot be met on this path')
        raise PlanError(code, path.srcs[evk['idx'][i]], why)
    # online tables: r-rate bounds and headroom for override > 1
    eps = 1.0 - (1.0 - ONLINE_RESERVE) * max(1.0, float(ra.max()), float(rj.max()))
    lim = limits
    with np.errstate(divide='ignore', invalid='ignore'):
        st1k = mach.state(evk, np.ones_like(sd), np.zeros_like(sd), np.zeros_like(sd))
        cp = _norm(evk['dp'])
        w0, w1 = _norm(evk['w']), _norm(evk['dw'])
        sens_a = np.maximum(np.maximum(cp / lim.acceleration, w0 / lim.angular_acceleration),
                            np.abs(st1k['ld']).max(-1) / (mach.ldd_max))
        rho1 = eps / (sd * sens_a)
        Jr, Jwr = (lim.jerk, lim.angular_jerk) if lim.jerk_limited else (math.inf, math.inf)
        ja = 6.0 * np.maximum((_norm(evk['ddp']) * sd ** 2 + cp * np.abs(sdd)) / Jr,
                              (w1 * sd ** 2 + w0 * np.abs(sdd)) / Jwr)
        rho1 = np.minimum(rho1, 0.5 * eps / ja)
        rho2 = 0.5 * eps / (sd * np.maximum(cp / Jr, w0 / Jwr))
        hv = np.minimum(lim.feed_max / _norm(st['v']), lim.angular_speed / _norm(st['om']))
        hv = np.minimum(hv, mach.ld_max / np.abs(st['ld']).max(-1))
        head = np.minimum(np.minimum(hv, ra ** -0.5), rj ** (-1.0 / 3.0))
    rho1 = np.clip(np.nan_to_num(rho1, nan=50.0, posinf=50.0), 1e-3, 50.0)
    rho2 = np.clip(np.nan_to_num(rho2, nan=5e3, posinf=5e3), 1e-2, 5e3 if lim.jerk_limited else 1e7)
    if drive_check is not None:
        q, qd, qdd = dummy._q(s, st)
        k2 = np.asarray(drive_check(q, 2 * qd, 4 * qdd), float).reshape(-1)
        head = np.minimum(head, 2.0 / np.where(np.isfinite(k2), np.maximum(k2, 1.0), 1e3))
    head = np.clip(np.nan_to_num(head, nan=2.0, posinf=2.0), 1.0, 2.0)
    wk = int(math.ceil(0.1 / h))
    rho1 = _sliding_min(rho1, wk, wk)
    rho2 = _sliding_min(rho2, wk, wk)
    head = _sliding_min(head, wk, int(math.ceil(1.0 / h)))
    line_k = path.line[evk['idx']].copy()
    for k0, k1, ln in P.waits:
        line_k[k0:k1] = ln
    lsd = np.abs(st['ld']).max(-1)
    plan = Plan(
        duration=P.K * h, length=float(np.sum(path.L * (path.kind != _LINE))
                                       + np.sum(path.L * _norm(path.D) * (path.kind == _LINE))),
        blocks=tuple(blocks), period=h, iterations=it, drive_factor_max=kmax,
        peak_feed=float(_norm(st['v']).max()), peak_acceleration=float(_norm(st['a']).max()),
        peak_jerk=float(_norm(st['j']).max()), peak_strut_speed=float(lsd.max()),
        peak_strut_acceleration=float(np.abs(st['ldd']).max()),
        peak_angular_speed=float(_norm(st['om']).max()), filter_time=N * h,
        _P=P, _path=path, _mach=mach, _sg=sg, _eref=e, _rho1=rho1, _rho2=rho2, _head=head,
        _line=line_k, _feed=_norm(st['v']), _s_total=path.total)
    return plan


# -------------------------------------------------------------- execution --

def _quintic_basis(f):
    """Quintic Hermite basis at f ∈ [0, 1]: rows value, d/df, d²/df² (3, 6) for
    the coefficients [y0, y0', y0'', y1, y1', y1''] (derivatives in f).
    """
    f2 = f * f
    f3 = f2 * f
    f4 = f3 * f
    f5 = f4 * f
    return np.array((
        (1 - 10 * f3 + 15 * f4 - 6 * f5, f - 6 * f3 + 8 * f4 - 3 * f5, 0.5 * (f2 - 3 * f3 + 3 * f4 - f5),
         10 * f3 - 15 * f4 + 6 * f5, -4 * f3 + 7 * f4 - 3 * f5, 0.5 * (f3 - 2 * f4 + f5)),
        (-30 * f2 + 60 * f3 - 30 * f4, 1 - 18 * f2 + 32 * f3 - 15 * f4, f - 4.5 * f2 + 6 * f3 - 2.5 * f4,
         30 * f2 - 60 * f3 + 30 * f4, -12 * f2 + 28 * f3 - 15 * f4, 1.5 * f2 - 4 * f3 + 2.5 * f4),
        (-60 * f + 180 * f2 - 120 * f3, -36 * f + 96 * f2 - 60 * f3, 1 - 9 * f + 18 * f2 - 10 * f3,
         60 * f - 180 * f2 + 120 * f3, -24 * f + 84 * f2 - 60 * f3, 3 * f - 12 * f2 + 10 * f3)))


class Execution:
    """A plan being executed, one servo tick at a time (owned by ik_node).

    Plan time τ advances at the rate r = dτ/dt, which follows the feed
    override (or 0 on hold / abort) with |ṙ| and |r̈| bounded by the limits'
    reserve (``ONLINE_RESERVE``), and never exceeds the plan's headroom (so at
    override > 1 feed_max, the acceleration, jerk and strut limits still
    cap).  The path never changes: a hold stops ON it.

    state: 'running' | 'holding' | 'held' | 'done' | 'aborted'; line (current
    program line); fraction (0..1 of the path length); remaining [s] at the
    current override; feed [m/s] commanded tool-tip speed; paused_at_line
    (line of the M0/M1 being waited at, else None); override; time [s] since
    start; plan_time [s] τ.
    """

    _CHUNK = 4096

    def __init__(self, plan: Plan, period: float | None = None):
        self.plan = plan
        self.period = float(period) if period is not None else plan.period
        self._h = plan.period
        self._K = plan._P.K
        self._chunks = {}
        if self._K <= 300_000:
            for c in range(self._K // self._CHUNK + 1):
                self._chunk(c)
        self.tau = 0.0
        self.r = 1.0
        self.rd = 0.0
        self.override = 1.0
        self.time = 0.0
        self.state = 'running'
        self.paused_at_line = None
        self._abort = False
        self._pauses = list(plan._P.pauses)
        self._pi = 0
        self._last = self._eval(0.0)
        self._check_pause()

    # ---- tables --------------------------------------------------------------
    def _chunk(self, c):
        tab = self._chunks.get(c)
        if tab is None:
            k0 = c * self._CHUNK
            k1 = min(self._K + 1, k0 + self._CHUNK + 1)
            q, qd, qdd = self.plan._knot_tables(k0, k1)
            h = self._h
            tab = np.stack((q, qd * h, qdd * h * h), 1)            # (n, 3, 6)
            self._chunks[c] = tab
        return tab

    def _eval(self, tau):
        """(q, q', q'') (6,) each at plan time τ (derivatives in τ)."""
        h = self._h
        x = tau / h
        k = int(x)
        if k >= self._K:
            tab = self._chunk(self._K // self._CHUNK)
            row = tab[self._K - (self._K // self._CHUNK) * self._CHUNK]
            return row[0].copy(), row[1] / h, row[2] / (h * h)
        f = x - k
        c, i = divmod(k, self._CHUNK)
        tab = self._chunk(c)
        Y = np.dot(_quintic_basis(f), tab[i:i + 2].reshape(6, 6))
        return Y[0], Y[1] / h, Y[2] / (h * h)

    # ---- controls ------------------------------------------------------------
    def set_override(self, f):
        """Feed override 0.0 .. 2.0 (clipped); takes effect from the next tick,
        at once before the first (the plan starts at rest: nothing to ramp).
        """
        f = float(f)
        if not math.isfinite(f):
            raise ValueError('override must be finite')
        self.override = min(max(f, 0.0), 2.0)
        if self.time == 0.0 and self.tau == 0.0 and self.state == 'running':
            self.r = min(self.override, float(self.plan._head[0]))
            self.rd = 0.0

    def hold(self):
        """Jerk-limited stop on the path; state 'holding', then 'held'."""
        if self.state in ('running',):
            self.state = 'holding'

    def resume(self):
        """Continue after a hold or a program pause (M0/M1)."""
        if self.state in ('holding', 'held'):
            self.state = 'running'
            if self.paused_at_line is not None:
                self.paused_at_line = None
                self._pi += 1

    def abort(self):
        """The same stop as hold, then state 'aborted' (final)."""
        if self.state in ('running', 'holding', 'held'):
            self._abort = True
            if self.state == 'held' or self.r == 0.0:
                self.state = 'aborted'
            else:
                self.state = 'holding'

    # ---- the tick ------------------------------------------------------------
    def _check_pause(self):
        if self._pi < len(self._pauses):
            kp = self._pauses[self._pi][0]
            if self.tau >= kp * self._h - 1e-12:
                self.tau = kp * self._h
                self.state = 'held'
                self.paused_at_line = self._pauses[self._pi][1]

    def step(self, dt):
        """Advance motion time by dt [s] (≥ 0): (q, q̇, q̈) (6,) each at the new
        time, platform in W [m, rad] and rates.
        """
        dt = float(dt)
        if not (dt >= 0 and math.isfinite(dt)):
            raise ValueError(f'dt must be finite and >= 0 (got {dt})')
        self.time += dt
        st = self.state
        if st in ('done', 'aborted') or (st == 'held'):
            q = self._last[0]
            z = np.zeros(6)
            return q.copy(), z, z.copy()
        k = min(int(self.tau / self._h), self._K)
        p = self.plan
        if st == 'holding' or self._abort:
            target = 0.0
        else:
            target = min(self.override, float(p._head[k]))
        rho1, rho2 = float(p._rho1[k]), float(p._rho2[k])
        r, rd = self.r, self.rd
        e = target - r
        vdes = math.copysign(min(rho1, math.sqrt(2.0 * rho2 * abs(e))), e) if e != 0 else 0.0
        dv = rho2 * dt
        rd_new = rd + min(max(vdes - rd, -dv), dv)
        r_new = r + 0.5 * (rd + rd_new) * dt
        if (e > 0 and r_new >= target) or (e < 0 and r_new <= target) or e == 0:
            if abs(r_new - target) <= max(abs(rd_new) * dt, 1e-12) or e == 0:
                r_new, rd_new = target, 0.0
        r_new = min(max(r_new, 0.0), 2.0)
        self.tau = min(self.tau + 0.5 * (r + r_new) * dt, self._K * self._h)
        self.r, self.rd = r_new, rd_new
        self._check_pause()
        q, q1, q2 = self._eval(self.tau)
        if self.state == 'held':
            q1 = q1 * 0.0
            q2 = q2 * 0.0
            r_new = rd_new = 0.0
        qd = q1 * r_new
        qdd = q2 * (r_new * r_new) + q1 * rd_new
        self._last = (q, qd, qdd)
        if self.state == 'holding' and r_new == 0.0:
            self.state = 'aborted' if self._abort else 'held'
        elif self.state == 'running' and self.tau >= self._K * self._h:
            self.state = 'done'
        return q, qd, qdd

    # ---- status --------------------------------------------------------------
    def _k(self):
        return min(int(self.tau / self._h), self._K)

    @property
    def line(self) -> int:
        """Current program line."""
        return int(self.plan._line[self._k()])

    @property
    def fraction(self) -> float:
        """Part of the tool-tip path done, 0..1 (by path coordinate)."""
        s = float(_profile_at(self.plan._P, np.array([self.tau]))[0][0])
        return min(1.0, s / self.plan._s_total) if self.plan._s_total > 0 else 1.0

    @property
    def remaining(self) -> float:
        """Plan time left [s], at the current override (inf at override 0)."""
        left = max(0.0, self.plan.duration - self.tau)
        f = min(self.override, 2.0)
        return left / f if f > 0 else (math.inf if left > 0 else 0.0)

    @property
    def feed(self) -> float:
        """Commanded tool-tip speed now [m/s]."""
        if self.state in ('held', 'done', 'aborted'):
            return 0.0
        return float(self.plan._feed[self._k()]) * self.r
