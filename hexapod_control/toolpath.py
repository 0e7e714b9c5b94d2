"""Canonical tool-path moves and the machine setup, numpy only.

What the G-code interpreter (:mod:`hexapod_control.gcode`) produces and the
motion planner (:mod:`hexapod_control.motion`) consumes: moves of the TOOL
TIP, every one resolved into the machine frame M, in SI units.

Frames
------
W   the machine's world frame (fixed to the base, Y up, gravity along −Y).
M   the G-code machine frame, Z up: ``W_R_M = Rx(−π/2)``, i.e. X_M = X_W,
    Y_M = −Z_W, Z_M = Y_W; its origin is ``Setup.machine_origin`` in W.
    With the platform at home (θ = −π/2) the platform frame P is aligned
    with M: x_P = X_M, y_P = Y_M, z_P = Z_M (up).
Gk  work frame k (G54 … G59 = 1 … 6): a full 6-DOF pose of the part in M,
    ``M_p_Gk`` (m) and ``M_R_Gk = rotation_abc(a, b, c)``.
T   the tool frame: P translated to the tool tip ``Setup.tools[n]`` (a point
    in P, m); T has P's orientation.  Programmed X Y Z are the tool tip in
    the active work frame; A B C (degrees in G-code, radians here) its
    orientation in that frame, ``Gk_R_T = rotation_abc(A, B, C)``; at
    A = B = C = 0 in an unrotated work frame the tool frame is aligned with
    M, which is the platform's home orientation.

Rotation convention of A B C (as LinuxCNC's genhexkins): roll-pitch-yaw about
the FIXED axes X, then Y, then Z: ``R = Rz(C) · Ry(B) · Rx(A)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from typing import Mapping, Union

import numpy as np

__all__ = [
    'W_R_M', 'rotation_abc', 'abc_from_rotation', 'Source', 'Blend', 'EXACT_STOP',
    'Line', 'Arc', 'Dwell', 'Pause', 'End', 'Move', 'Block', 'Setup', 'SetupError',
    'load_setup', 'default_setup_file',
]

#: W_R_M: columns are M's axes in W (X_M = X_W, Y_M = −Z_W, Z_M = Y_W).
W_R_M = np.array([[1.0, 0.0, 0.0],
                  [0.0, 0.0, 1.0],
                  [0.0, -1.0, 0.0]])
W_R_M.setflags(write=False)


def rotation_abc(abc):
    """R = Rz(C)·Ry(B)·Rx(A): abc (..., 3) [A, B, C] rad -> (..., 3, 3)."""
    abc = np.asarray(abc, dtype=float)
    ca, cb, cc = np.cos(abc[..., 0]), np.cos(abc[..., 1]), np.cos(abc[..., 2])
    sa, sb, sc = np.sin(abc[..., 0]), np.sin(abc[..., 1]), np.sin(abc[..., 2])
    R = np.empty(abc.shape[:-1] + (3, 3))
    R[..., 0, 0] = cc * cb
    R[..., 0, 1] = cc * sb * sa - sc * ca
    R[..., 0, 2] = cc * sb * ca + sc * sa
    R[..., 1, 0] = sc * cb
    R[..., 1, 1] = sc * sb * sa + cc * ca
    R[..., 1, 2] = sc * sb * ca - cc * sa
    R[..., 2, 0] = -sb
    R[..., 2, 1] = cb * sa
    R[..., 2, 2] = cb * ca
    return R


def abc_from_rotation(R):
    """Inverse of :func:`rotation_abc`: R (..., 3, 3) -> (..., 3) [A, B, C] rad,
    B ∈ [−π/2, π/2] (at B = ±π/2 only A ∓ C is defined: A = 0 is taken).
    """
    R = np.asarray(R, dtype=float)
    sb = np.clip(-R[..., 2, 0], -1.0, 1.0)
    b = np.arcsin(sb)
    cb = np.hypot(R[..., 0, 0], R[..., 1, 0])
    sing = cb < 1e-12
    a = np.where(sing, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    c = np.where(sing, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack((a, b, c), -1)


def _ro(a) -> np.ndarray:
    if isinstance(a, np.ndarray) and a.dtype == np.float64 and not a.flags.writeable and a.base is None:
        return a                # already a read-only array of its own: share it
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------ moves --

@dataclass(frozen=True)
class Source:
    """Where a move came from: 1-based line and column of the program text."""

    line: int
    col: int = 1
    text: str = ''

    def __str__(self) -> str:
        return f'{self.line}:{self.col}'


@dataclass(frozen=True)
class Blend:
    """Corner mode at the END of a move (G61 / G64 P Q).

    tolerance: None or ≤ 0.0 = exact stop (G61, G61.1, G64 P0); ``math.inf``
    = G64 without P: blend as much as the planner's own limits allow
    (LinuxCNC: "best possible speed"); else the largest deviation [m] of the
    blended tool-tip path from the programmed corner (G64 P).
    naive_tolerance: G64 Q [m] (collinearity tolerance for merging tiny
    segments); with G64 P but no Q it is P (as LinuxCNC); None without P.
    """

    tolerance: float | None = None
    naive_tolerance: float | None = None

    @property
    def exact(self) -> bool:
        return self.tolerance is None or self.tolerance <= 0.0


EXACT_STOP = Blend()


@dataclass(frozen=True)
class Line:
    """Straight move of the tool tip (G0 / G1), orientation slerped along it.

    start, end: (3,) tool tip in M [m].  R_start, R_end: (3, 3) M_R_T.
    feed: tool-tip speed [m/s] (G94), None for a rapid (G0: the machine's
    limits only) or inverse time; for a G1 that only turns the tool
    (start == end) the angular speed [rad/s] of the orientation instead
    (LinuxCNC reads F as degrees per minute there).  duration: G93 block
    time [s], else None.
    tool: (3,) tool tip in P [m] in force for this move.  blend: corner mode
    at its end.  source: program position.
    """

    start: np.ndarray
    end: np.ndarray
    R_start: np.ndarray
    R_end: np.ndarray
    feed: float | None
    rapid: bool = False
    duration: float | None = None
    tool: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))
    blend: Blend = EXACT_STOP
    source: Source = Source(0)

    def __post_init__(self):
        for k in ('start', 'end', 'R_start', 'R_end', 'tool'):
            object.__setattr__(self, k, _ro(getattr(self, k)))

    @property
    def length(self) -> float:
        """Tool-tip path length [m]."""
        return float(np.linalg.norm(self.end - self.start))


@dataclass(frozen=True)
class Arc:
    """Circular or helical move of the tool tip (G2 / G3) in M.

    center: (3,) a point of the arc's axis [m] (in the start's plane).
    normal: (3,) unit axis; sweep: signed angle [rad] about ``normal``
    (right-handed: > 0 counterclockwise seen from +normal; G2 gives < 0 about
    the plane's normal, G3 > 0); |sweep| may exceed 2π (full turns, P word).
    start, end: (3,) [m]; end = rotate(start about the axis by sweep) +
    helix · normal, helix [m] the displacement along the axis.
    Orientation, feed, duration, tool, blend, source as for :class:`Line`.
    """

    start: np.ndarray
    end: np.ndarray
    center: np.ndarray
    normal: np.ndarray
    sweep: float
    helix: float
    R_start: np.ndarray
    R_end: np.ndarray
    feed: float | None
    duration: float | None = None
    tool: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))
    blend: Blend = EXACT_STOP
    source: Source = Source(0)

    def __post_init__(self):
        for k in ('start', 'end', 'center', 'normal', 'R_start', 'R_end', 'tool'):
            object.__setattr__(self, k, _ro(getattr(self, k)))

    @property
    def radius(self) -> float:
        """Distance of ``start`` from the axis [m]."""
        d = self.start - self.center
        d = d - np.dot(d, self.normal) * self.normal
        return float(np.linalg.norm(d))

    @property
    def length(self) -> float:
        """Tool-tip path length [m] (helix included)."""
        return float(math.hypot(self.radius * abs(self.sweep), self.helix))


@dataclass(frozen=True)
class Dwell:
    """G4: stand still for ``seconds`` [s]."""

    seconds: float
    source: Source = Source(0)


@dataclass(frozen=True)
class Pause:
    """M0 (``optional`` False) / M1 (True): a program pause = a hold at rest
    until ``resume``.
    """

    optional: bool = False
    source: Source = Source(0)


@dataclass(frozen=True)
class End:
    """M2 / M30: end of program."""

    source: Source = Source(0)


Move = Union[Line, Arc]
Block = Union[Line, Arc, Dwell, Pause, End]


# ------------------------------------------------------------------ setup --

class SetupError(ValueError):
    """A setup file was refused: ``key`` (dotted path) and ``reason``."""

    def __init__(self, key: str, reason: str):
        super().__init__(f'setup: {key}: {reason}')
        self.key = key
        self.reason = reason


@dataclass(frozen=True)
class Setup:
    """Work offsets and tool table of a machine cell.

    machine_origin: (3,) origin of M in W [m].
    work_offsets: {1..6: (position (3,) in M [m], abc (3,) [rad])} for
    G54 … G59; missing ones are the identity.
    tools: {tool number: (3,) tool tip in P [m]}; tool 0 (no tool, G49) is
    the point ``no_tool`` in P (default pₒ).
    """

    machine_origin: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))
    work_offsets: Mapping[int, tuple] = field(default_factory=dict)
    tools: Mapping[int, np.ndarray] = field(default_factory=dict)
    no_tool: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))

    def __post_init__(self):
        object.__setattr__(self, 'machine_origin', _ro(self.machine_origin))
        object.__setattr__(self, 'no_tool', _ro(self.no_tool))
        object.__setattr__(self, 'work_offsets',
                           {int(k): (_ro(p), _ro(abc)) for k, (p, abc) in self.work_offsets.items()})
        object.__setattr__(self, 'tools', {int(k): _ro(v) for k, v in self.tools.items()})

    def work_offset(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(M_p_Gk (3,) [m], M_R_Gk (3, 3)) of work frame k (1 = G54 … 6 = G59)."""
        p, abc = self.work_offsets.get(k, (np.zeros(3), np.zeros(3)))
        return np.array(p), rotation_abc(abc)

    def tool_tip(self, n: int) -> np.ndarray:
        """(3,) tool tip of tool n in P [m] (0: ``no_tool``)."""
        if n == 0:
            return np.array(self.no_tool)
        return np.array(self.tools[n])

    def tip_to_platform(self, p_tip_M, R_M_T, tool):
        """Platform position pₒ (..., 3) in W [m] and W_R_P (..., 3, 3) of a tool-tip
        pose in M: p_tip_M (..., 3) [m], R_M_T (..., 3, 3), tool (3,) or (..., 3)
        tip in P [m].
        """
        R_W_P = W_R_M @ np.asarray(R_M_T, float)
        p_tip_W = self.machine_origin + np.einsum('ij,...j->...i', W_R_M, np.asarray(p_tip_M, float))
        return p_tip_W - np.einsum('...ij,...j->...i', R_W_P, np.asarray(tool, float)), R_W_P

    def platform_to_tip(self, p_o_W, R_W_P, tool):
        """Inverse of :meth:`tip_to_platform`: (p_tip_M (..., 3), R_M_T (..., 3, 3));
        tool (3,) or (..., 3) tip in P [m].
        """
        R_W_P = np.asarray(R_W_P, float)
        p_tip_W = np.asarray(p_o_W, float) + np.einsum('...ij,...j->...i', R_W_P, np.asarray(tool, float))
        p_tip_M = np.einsum('ji,...j->...i', W_R_M, p_tip_W - self.machine_origin)
        return p_tip_M, W_R_M.T @ R_W_P


def _vec3(d: Mapping, key: str, path: str, default=None) -> np.ndarray:
    if key not in d:
        if default is not None:
            return np.array(default, float)
        raise SetupError(f'{path}.{key}' if path else key, 'missing')
    v = d[key]
    where = f'{path}.{key}' if path else key
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise SetupError(where, f'expected 3 numbers, got {v!r}') from None
    if a.shape != (3,):
        raise SetupError(where, f'expected 3 numbers, got {v!r}')
    if not np.all(np.isfinite(a)):
        raise SetupError(where, f'must be finite, got {v!r}')
    return a


def setup_from_dict(d: Mapping) -> Setup:
    """A :class:`Setup` from a parsed setup YAML (see config/setup.yaml);
    raises :class:`SetupError` naming the key.
    """
    if not isinstance(d, Mapping):
        raise SetupError('(top)', f'expected a mapping, got {type(d).__name__}')
    known = {'machine_origin', 'work_offsets', 'tools', 'no_tool'}
    for k in d:
        if k not in known:
            raise SetupError(str(k), f'unknown key (known: {", ".join(sorted(known))})')
    origin = _vec3(d, 'machine_origin', '', default=(0.0, 0.0, 0.0))
    no_tool = _vec3(d, 'no_tool', '', default=(0.0, 0.0, 0.0))
    offsets = {}
    names = {f'G{53 + k}': k for k in range(1, 7)}
    wo = d.get('work_offsets') or {}
    if not isinstance(wo, Mapping):
        raise SetupError('work_offsets', 'expected a mapping of G54 ... G59')
    for name, entry in wo.items():
        if str(name) not in names:
            raise SetupError(f'work_offsets.{name}', 'expected one of G54 ... G59')
        path = f'work_offsets.{name}'
        if not isinstance(entry, Mapping):
            raise SetupError(path, 'expected {position: [x, y, z], rotation_deg: [a, b, c]}')
        for k in entry:
            if k not in ('position', 'rotation_deg'):
                raise SetupError(f'{path}.{k}', 'unknown key (known: position, rotation_deg)')
        p = _vec3(entry, 'position', path, default=(0.0, 0.0, 0.0))
        abc = np.radians(_vec3(entry, 'rotation_deg', path, default=(0.0, 0.0, 0.0)))
        offsets[names[str(name)]] = (p, abc)
    tools = {}
    tt = d.get('tools') or {}
    if not isinstance(tt, Mapping):
        raise SetupError('tools', 'expected a mapping {number: {tip: [x, y, z]}}')
    for n, entry in tt.items():
        path = f'tools.{n}'
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise SetupError(path, 'a tool number must be an integer >= 1')
        if not isinstance(entry, Mapping):
            raise SetupError(path, 'expected {tip: [x, y, z]}')
        for k in entry:
            if k not in ('tip', 'description'):
                raise SetupError(f'{path}.{k}', 'unknown key (known: tip, description)')
        tools[n] = _vec3(entry, 'tip', path)
    return Setup(machine_origin=origin, work_offsets=offsets, tools=tools, no_tool=no_tool)


def default_setup_file() -> str:
    """config/setup.yaml of the installed package (or of the source tree)."""
    from .model import share_file
    return share_file('config', 'setup.yaml')


def load_setup(path: str | os.PathLike | None = None) -> Setup:
    """Load and validate a setup YAML (default: :func:`default_setup_file`)."""
    import yaml
    path = os.fspath(path) if path is not None else default_setup_file()
    try:
        with open(path, encoding='utf-8') as f:
            d = yaml.safe_load(f) or {}
    except OSError as e:
        raise SetupError('(file)', f'cannot read {path}: {e.strerror}') from None
    except yaml.YAMLError as e:
        raise SetupError('(file)', f'{path} is not valid YAML: {e}') from None
    return setup_from_dict(d)
