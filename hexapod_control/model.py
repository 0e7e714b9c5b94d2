"""Machine description: one immutable :class:`HexapodModel` built from YAML.

The model is loaded and validated once (``hexapod_control.loader.load_model``:
:func:`parse_model` checks each entry, the loader adds the home pose) and never
mutated: every algorithm of the core takes it as its first argument
(``strut_lengths(model, q)``).  Arrays held by the model are read-only.

Frames: ``platform_points`` and the platform's centre of mass / inertia are in
P, ``base_points`` and ``gravity`` in W (Y up).  SI units throughout.

A bad machine file raises :class:`ModelError` (a ``ValueError``) whose message
starts with the key path, e.g. ``strut.moving_part.mass: must be > 0 (got -1)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from typing import Any, Mapping

import numpy as np

__all__ = [
    'ModelError', 'RigidPart', 'Platform', 'Strut', 'Joints', 'Drive',
    'Motor', 'Friction', 'Limits', 'HexapodModel', 'default_machine_file', 'share_file',
    'read_machine_file', 'parse_model',
]

JOINT_TYPES = ('universal', 'spherical')


class ModelError(ValueError):
    """A machine description was rejected; ``key`` names the offending entry."""

    def __init__(self, key: str, reason: str):
        super().__init__(f'{key}: {reason}')
        self.key = key
        self.reason = reason


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# --- small validators: each raises ModelError naming the key ----------------

def _get(d: Mapping, key: str, path: str):
    if not isinstance(d, Mapping):
        raise ModelError(path, f'must be a mapping (got {type(d).__name__})')
    if key not in d:
        raise ModelError(f'{path}.{key}' if path else key, 'missing key')
    return d[key]


def _array(value, path: str, shape: tuple) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(path, f'must be numeric with shape {shape} (got {value!r})') from None
    if a.shape != shape:
        raise ModelError(path, f'wrong shape: expected {shape}, got {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ModelError(path, 'non-finite value')
    return a


def _scalar(d: Mapping, key: str, path: str, positive=True, nonneg=False) -> float:
    p = f'{path}.{key}' if path else key
    v = _get(d, key, path)
    if isinstance(v, bool):
        raise ModelError(p, f'must be a number (got {v!r})')
    x = float(_array(v, p, ()))
    if positive and not x > 0:
        raise ModelError(p, f'must be > 0 (got {x})')
    if nonneg and not x >= 0:
        raise ModelError(p, f'must be >= 0 (got {x})')
    return x


# --- the model ----------------------------------------------------------------

@dataclass(frozen=True)
class RigidPart:
    """One axisymmetric part of a strut (docs/equations.md §6).

    mass [kg]; com_distance [m] (l₁ from the platform joint for the moving
    part, l₂ from the base joint for the fixed part); inertia_axial /
    inertia_normal [kg·m²] about the part's centre of mass (Ī_aa, Ī_nn).
    """

    mass: float
    com_distance: float
    inertia_axial: float
    inertia_normal: float


@dataclass(frozen=True)
class Platform:
    """Moving platform: mass [kg], center_of_mass (3,) in P [m], inertia (3, 3) about the COM in P [kg·m²]."""

    mass: float
    center_of_mass: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Strut:
    """Identical struts: moving part 1, fixed part 2, length_range (2,) [m]."""

    moving_part: RigidPart
    fixed_part: RigidPart
    length_range: np.ndarray


@dataclass(frozen=True)
class Joints:
    """Joint layout.  ``universal_axes`` (6, 3), unit: uᵢ in W when the
    universal joint is at the base, in P when at the platform; None when both
    ends are spherical.
    """

    base: str
    platform: str
    universal_axes: np.ndarray | None

    @property
    def layout(self) -> str:
        """'US' (universal base, spherical platform), 'SU' or 'SS'."""
        return self.base[0].upper() + self.platform[0].upper()


@dataclass(frozen=True)
class Drive:
    """Ballscrew drive (82)–(85): pitch p [m/rev], gear ratio n (motor turns per
    screw turn), screw/motor inertia J_s, J_m [kg·m²], viscous damping b_s, b_m
    [N·m·s/rad].
    """

    screw_pitch: float
    gear_ratio: float
    screw_inertia: float
    motor_inertia: float
    screw_damping: float
    motor_damping: float

    @property
    def M_a(self) -> float:
        """(83) actuator inertia element [N·m per m/s²] = 2π/(n p)·(J_s + n² J_m)."""
        n, p = self.gear_ratio, self.screw_pitch
        return 2 * np.pi / (n * p) * (self.screw_inertia + n * n * self.motor_inertia)

    @property
    def V_a(self) -> float:
        """(84) actuator damping element [N·m per m/s] = 2π/(n p)·(b_s + n² b_m)."""
        n, p = self.gear_ratio, self.screw_pitch
        return 2 * np.pi / (n * p) * (self.screw_damping + n * n * self.motor_damping)

    @property
    def K_a(self) -> float:
        """(85) force-to-motor-torque ratio [N·m/N] = p / (2π n)."""
        return self.screw_pitch / (2 * np.pi * self.gear_ratio)

    @property
    def motor_rate_per_strut_rate(self) -> float:
        """(96) θ̇_m / l̇ = 2π n / p [rad/m]."""
        return 2 * np.pi * self.gear_ratio / self.screw_pitch


@dataclass(frozen=True)
class Motor:
    """Brush DC motor (94)–(95): K_t [N·m/A], K_b [V·s/rad], R [Ω], L [H],
    voltage_limit [V], current_limit [A].
    """

    torque_constant: float
    back_emf_constant: float
    resistance: float
    inductance: float
    voltage_limit: float
    current_limit: float


@dataclass(frozen=True)
class Friction:
    """Coulomb friction in the spherical joints (97)–(111): μ [-], ball radius r [m].
    ``coefficient == 0`` switches friction off.
    """

    coefficient: float
    ball_radius: float

    @property
    def enabled(self) -> bool:
        return self.coefficient > 0.0


@dataclass(frozen=True)
class Limits:
    """Reachability margins used by ``kinematics.check_pose``.

    min_sin_theta: smallest |sin θ| (Euler formulation singularity);
    max_condition: largest 2-norm condition number of J₁⁻¹;
    min_universal_margin: smallest |cᵢ·nᵢ| of a universal joint;
    base_joint_angle_max / platform_joint_angle_max [rad]: largest angle of a
    strut from its home direction at that joint (None: unchecked).
    strut_speed [m/s] / strut_acceleration [m/s²]: largest |l̇ᵢ| / |l̈ᵢ| the
    motion planner (``motion.plan_program``) allows (None: unlimited).
    """

    min_sin_theta: float = 0.05
    max_condition: float = 1000.0
    min_universal_margin: float = 0.1
    base_joint_angle_max: float | None = None
    platform_joint_angle_max: float | None = None
    strut_speed: float | None = None
    strut_acceleration: float | None = None


def share_file(*parts: str) -> str:
    """Path of a file the package ships (e.g. ``config``, ``hexapod.yaml``):
    the installed ``<prefix>/share/hexapod_control/<parts>`` when the package is
    installed with ament, else the source tree's copy.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        p = os.path.join(get_package_share_directory('hexapod_control'), *parts)
        if os.path.isfile(p):
            return p
    except Exception:  # noqa: BLE001 - ament index absent or package not installed
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.join(os.path.dirname(here), *parts)


def default_machine_file() -> str:
    """Path of the shipped ``config/hexapod.yaml`` (see :func:`share_file`)."""
    return share_file('config', 'hexapod.yaml')


@dataclass(frozen=True, eq=False)   # identity hash: usable as a cache key
class HexapodModel:
    """Immutable machine description.

    Attributes
    ----------
    gravity : (3,) in W [m/s²] (the paper: (0, −g, 0), Y up).
    home_pose : (6,) [X, Y, Z, φ, θ, ψ] in W [m, rad].
    platform_points : (6, 3) ᴾaᵢ in P [m] (Table I).
    base_points : (6, 3) bᵢ in W [m] (Table II).
    joints, platform, strut, drive, motor, friction, limits : sub-records.
    poses : mapping name -> (6,) named poses (always contains 'home').
    name : free text; source : the file it came from (or '<dict>').

    """

    gravity: np.ndarray
    home_pose: np.ndarray
    platform_points: np.ndarray
    base_points: np.ndarray
    joints: Joints
    platform: Platform
    strut: Strut
    drive: Drive
    motor: Motor
    friction: Friction
    limits: Limits = field(default_factory=Limits)
    poses: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = 'hexapod'
    source: str = '<dict>'

    # ---- derived --------------------------------------------------------------
    @property
    def layout(self) -> str:
        """'US', 'SU' or 'SS' (base joint, platform joint)."""
        return self.joints.layout


def read_machine_file(path: str | os.PathLike) -> Any:
    """The YAML document of a machine file; raises ModelError('<file>', reason)
    when it cannot be read or is not YAML.
    """
    import yaml  # local: the core stays importable with numpy alone
    try:
        with open(path, encoding='utf-8') as f:
            return yaml.safe_load(f)
    except OSError as e:
        raise ModelError('<file>', f'cannot read {path}: {e.strerror}') from None
    except yaml.YAMLError as e:
        raise ModelError('<file>', f'not valid YAML: {e}') from None


def parse_model(d: Mapping[str, Any], source: str = '<dict>') -> HexapodModel:
    """Build a :class:`HexapodModel` from a mapping with the keys of
    config/hexapod.yaml, checking each entry by itself (presence, shape, sign,
    range, symmetry); raises ModelError (key + reason).

    Whether the home pose is sound (strut lengths, universal joint margins)
    needs kinematics: ``hexapod_control.loader``, which every machine file goes
    through, adds that check.
    """
    if not isinstance(d, Mapping):
        raise ModelError('<root>', f'must be a mapping (got {type(d).__name__})')
    gravity = _array(_get(d, 'gravity', ''), 'gravity', (3,))
    home = _array(_get(d, 'home_pose', ''), 'home_pose', (6,))
    pa = _array(_get(d, 'platform_points', ''), 'platform_points', (6, 3))
    b = _array(_get(d, 'base_points', ''), 'base_points', (6, 3))
    for key, pts in (('platform_points', pa), ('base_points', b)):
        dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(6)
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        if dist[i, j] < 1e-6:
            raise ModelError(key, f'coincident attachment points {i + 1} and {j + 1}')

    jd = _get(d, 'joints', '')
    base_j, plat_j = _get(jd, 'base', 'joints'), _get(jd, 'platform', 'joints')
    for k, v in (('base', base_j), ('platform', plat_j)):
        if v not in JOINT_TYPES:
            raise ModelError(f'joints.{k}', f'must be one of {JOINT_TYPES} (got {v!r})')
    if base_j == 'universal' and plat_j == 'universal':
        raise ModelError('joints', 'universal joints at both ends leave the platform '
                         'over-constrained; one end must be spherical')
    axes = None
    if 'universal' in (base_j, plat_j):
        axes = _array(_get(jd, 'universal_axes', 'joints'), 'joints.universal_axes', (6, 3))
        norms = np.linalg.norm(axes, axis=1)
        if np.any(norms < 1e-9):
            raise ModelError('joints.universal_axes', f'zero axis for strut {int(np.argmin(norms)) + 1}')
        axes = axes / norms[:, None]

    pd = _get(d, 'platform', '')
    platform = Platform(
        mass=_scalar(pd, 'mass', 'platform'),
        center_of_mass=_frozen(_array(_get(pd, 'center_of_mass', 'platform'),
                                      'platform.center_of_mass', (3,))),
        inertia=_frozen(_spd(_array(_get(pd, 'inertia', 'platform'), 'platform.inertia', (3, 3)),
                             'platform.inertia')))

    sd = _get(d, 'strut', '')
    parts = {}
    for k in ('moving_part', 'fixed_part'):
        p = _get(sd, k, 'strut')
        path = f'strut.{k}'
        parts[k] = RigidPart(mass=_scalar(p, 'mass', path),
                             com_distance=_scalar(p, 'com_distance', path),
                             inertia_axial=_scalar(p, 'inertia_axial', path, positive=False, nonneg=True),
                             inertia_normal=_scalar(p, 'inertia_normal', path))
    lr = _array(_get(sd, 'length_range', 'strut'), 'strut.length_range', (2,))
    if not 0 < lr[0] < lr[1]:
        raise ModelError('strut.length_range', f'must be 0 < min < max (got {lr.tolist()})')
    strut = Strut(parts['moving_part'], parts['fixed_part'], _frozen(lr))

    dd = _get(d, 'drive', '')
    drive = Drive(*(_scalar(dd, k, 'drive', positive=k in ('screw_pitch', 'gear_ratio'),
                            nonneg=True)
                    for k in ('screw_pitch', 'gear_ratio', 'screw_inertia', 'motor_inertia',
                              'screw_damping', 'motor_damping')))
    md = _get(d, 'motor', '')
    motor = Motor(*(_scalar(md, k, 'motor')
                    for k in ('torque_constant', 'back_emf_constant', 'resistance',
                              'inductance', 'voltage_limit', 'current_limit')))
    fd = _get(d, 'friction', '')
    friction = Friction(coefficient=_scalar(fd, 'coefficient', 'friction', positive=False, nonneg=True),
                        ball_radius=_scalar(fd, 'ball_radius', 'friction'))

    ld = d.get('limits', {}) or {}
    lim_kw = {}
    for k in ('min_sin_theta', 'max_condition', 'min_universal_margin',
              'base_joint_angle_max', 'platform_joint_angle_max', 'strut_speed',
              'strut_acceleration'):
        if k in ld and ld[k] is not None:
            lim_kw[k] = _scalar(ld, k, 'limits')
    limits = Limits(**lim_kw)

    poses = {'home': home}
    for k, v in (d.get('poses', {}) or {}).items():
        poses[str(k)] = _array(v, f'poses.{k}', (6,))
    poses = {k: _frozen(v) for k, v in poses.items()}

    return HexapodModel(gravity=_frozen(gravity), home_pose=_frozen(home),
                        platform_points=_frozen(pa), base_points=_frozen(b),
                        joints=Joints(base_j, plat_j, None if axes is None else _frozen(axes)),
                        platform=platform, strut=strut, drive=drive, motor=motor,
                        friction=friction, limits=limits, poses=poses,
                        name=str(d.get('name', 'hexapod')), source=source)


def _spd(a: np.ndarray, path: str) -> np.ndarray:
    if not np.allclose(a, a.T, rtol=1e-9, atol=1e-12):
        raise ModelError(path, 'inertia is not symmetric')
    w = np.linalg.eigvalsh(a)
    if w[0] <= 0:
        raise ModelError(path, f'inertia is not positive definite (eigenvalues {w.tolist()})')
    return a
