"""Figures of merit of a demo run, from arrays (numpy only).

Contour error: the distance of the true platform position from the
commanded *geometric* path (for the circle: the circle itself, wherever
along it the platform is), which is what a machined part shows.  Tracking
error: the distance from the setpoint of the same instant, which also
counts a lag along the path.  Both are in metres here; the report prints µm.
"""
from __future__ import annotations

import numpy as np

__all__ = ['circle_distance', 'segment_distance', 'path_distance', 'skipped_ticks', 'stats', 'unique_last',
           'match_stamps', 'nearest_index', 'rotation_angle', 'peak_abs', 'TERM_ORDER', 'TERM_LABEL']

# the feedforward terms in the order the report and the figures show them, with their labels
TERM_ORDER = ('gravity', 'damping', 'rigid_inertial', 'actuator_inertial', 'coriolis', 'friction')
TERM_LABEL = {'gravity': 'gravity', 'damping': 'damping', 'rigid_inertial': 'inertial (rigid body)',
              'actuator_inertial': 'inertial (actuator)', 'coriolis': 'Coriolis/centripetal',
              'friction': 'friction'}


def circle_distance(p, center, normal, radius):
    """Distance (...,) [m] of points p (..., 3) from the circle (center (3,),
    unit normal (3,), radius): √(h² + (ρ − r)²), h the height above the
    circle's plane and ρ the distance from its axis.
    """
    d = np.asarray(p, dtype=float) - np.asarray(center, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    h = d @ n
    rho = np.linalg.norm(d - h[..., None] * n, axis=-1)
    return np.hypot(h, rho - float(radius))


def segment_distance(p, a, b):
    """Distance (...,) [m] of points p (..., 3) from the segment a-b."""
    p = np.asarray(p, dtype=float)
    a = np.asarray(a, dtype=float)
    ab = np.asarray(b, dtype=float) - a
    L2 = float(ab @ ab)
    s = np.zeros(p.shape[:-1]) if L2 == 0 else np.clip((p - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def path_distance(p, t, path, t_path, window: float, chunk: int = 2048):
    """Distance (N,) [m] of points p (N, 3) at times t (N,) [s] from a path
    sampled as the polyline ``path`` (M, 3) at increasing times t_path (M,)
    [s], each point against the segments that start within ±window [s] of
    its time (a path that comes back near itself elsewhere is not taken for
    it; window must cover the point's lag along the path).
    """
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    t = np.asarray(t, dtype=float).reshape(-1)
    A = np.asarray(path, dtype=float)
    tp = np.asarray(t_path, dtype=float)
    if len(A) < 2:
        return np.linalg.norm(p - A[0], axis=-1) if len(A) else np.full(len(p), np.nan)
    d = A[1:] - A[:-1]
    dd = np.maximum(np.einsum('ij,ij->i', d, d), 1e-300)
    nseg = len(d)
    lo = np.clip(np.searchsorted(tp, t - window), 0, nseg - 1)
    hi = np.clip(np.searchsorted(tp, t + window, side='right'), lo + 1, nseg)
    width = int(np.max(hi - lo)) if len(p) else 0
    out = np.empty(len(p))
    k = np.arange(width)
    for a in range(0, len(p), chunk):
        b = min(a + chunk, len(p))
        j = lo[a:b, None] + k[None]                            # (n, width)
        ok = j < hi[a:b, None]
        j = np.minimum(j, nseg - 1)
        X = p[a:b, None, :] - A[j]
        s = np.clip(np.einsum('nki,nki->nk', X, d[j]) / dd[j], 0.0, 1.0)
        dist = np.linalg.norm(X - s[..., None] * d[j], axis=-1)
        out[a:b] = np.where(ok, dist, np.inf).min(axis=1)
    return out


def skipped_ticks(stamps, period_ns: int) -> int:
    """Ticks missing from a stream stamped once per tick (int ns stamps (N,),
    any order, repeats allowed): the periods between consecutive distinct
    stamps beyond one each.
    """
    u = np.unique(np.asarray(stamps, dtype=np.int64))
    if len(u) < 2:
        return 0
    gaps = np.rint(np.diff(u) / float(period_ns)).astype(np.int64)
    return int(np.sum(np.maximum(gaps - 1, 0)))


def stats(x):
    """{'rms', 'max', 'mean', 'n'} of |x| (x (N,) or (N, k) rows as vectors norms)."""
    x = np.asarray(x, dtype=float)
    if x.ndim > 1:
        x = np.linalg.norm(x, axis=-1)
    if x.size == 0:
        return {'rms': None, 'max': None, 'mean': None, 'n': 0}
    a = np.abs(x)
    return {'rms': float(np.sqrt(np.mean(a * a))), 'max': float(a.max()), 'mean': float(a.mean()),
            'n': int(a.size)}


def unique_last(t):
    """(sorted unique stamps, index of the last sample of each) of int ns stamps t (N,)."""
    t = np.asarray(t, dtype=np.int64)
    u, i = np.unique(t[::-1], return_index=True)
    return u, len(t) - 1 - i


def match_stamps(ta, tb):
    """Indices (ia, ib) of the samples with equal stamps in ta, tb (int ns arrays,
    each strictly increasing or with repeats: the last of a repeat wins).
    """
    ua, ia = unique_last(ta)
    ub, ib = unique_last(tb)
    _, ja, jb = np.intersect1d(ua, ub, assume_unique=True, return_indices=True)
    return ia[ja], ib[jb]


def nearest_index(ref, x):
    """Index into the sorted, non-empty ``ref`` (N,) of the element nearest each x (M,)."""
    ref = np.asarray(ref)
    k = np.searchsorted(ref, x)
    lo = np.clip(k - 1, 0, len(ref) - 1)
    hi = np.clip(k, 0, len(ref) - 1)
    return np.where(np.abs(ref[lo] - x) <= np.abs(ref[hi] - x), lo, hi)


def rotation_angle(Ra, Rb):
    """Angle (...,) [rad] of Ra Rbᵀ for rotation matrices (..., 3, 3)."""
    R = np.einsum('...ij,...kj->...ik', Ra, Rb)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def peak_abs(x, axis=0):
    """Largest |x| along ``axis`` (list), or None for no samples."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return None
    return np.max(np.abs(x), axis=axis).tolist()
