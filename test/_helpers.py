"""Plain helpers of the tests (no fixtures): the shipped machine file, the
machine with another joint layout, seeded random poses and states.
"""
import copy
import os

import numpy as np
import yaml

from hexapod_control import kinematics as kin
from hexapod_control.model import HexapodModel

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MACHINE_FILE = os.path.join(REPO, 'config', 'hexapod.yaml')


def machine_dict():
    """The shipped machine file as a fresh, mutable dict."""
    with open(MACHINE_FILE, encoding='utf-8') as f:
        return yaml.safe_load(f)


def make_model(layout='US', **overrides):
    """The shipped machine with joint layout 'US', 'SU' or 'SS'.

    For 'SU' the platform universal axes are the shipped base axes expressed
    in P at home (so each is still perpendicular to its strut at home).
    ``overrides`` replace top-level sections (deep-merged one level).
    """
    d = machine_dict()
    if layout == 'SU':
        base = HexapodModel.from_dict(machine_dict())
        R_home = kin.rotation_zxz(base.home_pose[3:])
        d['joints'] = {'base': 'spherical', 'platform': 'universal',
                       'universal_axes': (base.joints.universal_axes @ R_home).tolist()}
    elif layout == 'SS':
        d['joints'] = {'base': 'spherical', 'platform': 'spherical'}
    for k, v in overrides.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**copy.deepcopy(d[k]), **v}
        else:
            d[k] = v
    return HexapodModel.from_dict(d)


def random_poses(model, n, seed=0, dx=0.25, da=0.25):
    """Draw n seeded random poses around home that pass ``kinematics.reachable``: (n, 6)."""
    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o) for o in out) < n:
        q = model.home_pose + rng.uniform(-1, 1, (4 * n, 6)) * np.array([dx] * 3 + [da] * 3)
        out.append(q[kin.reachable(model, q)])
    return np.concatenate(out)[:n]


def random_states(model, n, seed=0, vmax=0.3, amax=2.0):
    """(q, q̇, q̈) with q reachable: three (n, 6) arrays."""
    rng = np.random.default_rng(seed + 1000)
    q = random_poses(model, n, seed)
    qd = rng.uniform(-vmax, vmax, (n, 6))
    qdd = rng.uniform(-amax, amax, (n, 6))
    return q, qd, qdd
