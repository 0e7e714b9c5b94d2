"""Loading a machine description: :func:`load_model` and friends (numpy, PyYAML).

Every machine file and mapping goes through here: ``model.parse_model``
checks each entry by itself, then :func:`check_home` checks that the home pose
is one the machine can take (it needs inverse kinematics, which is why it is
not in ``model``: the data class does not validate itself with an algorithm).
A bad description raises :class:`~hexapod_control.model.ModelError` naming the
key and the reason.
"""
from __future__ import annotations

import os
from typing import Any, Mapping

import numpy as np

from . import kinematics as kin
from .model import default_machine_file, HexapodModel, ModelError, parse_model, read_machine_file

__all__ = ['load_model', 'model_from_yaml', 'model_from_dict', 'check_home']

HOME_MIN_AXIS_ANGLE_DEG = 10.0   # a universal axis closer to its strut than this at home is refused


def load_model(path: str | os.PathLike | None = None) -> HexapodModel:
    """The machine of ``path`` (default: the shipped config/hexapod.yaml,
    :func:`~hexapod_control.model.default_machine_file`), validated.
    """
    return model_from_yaml(path or default_machine_file())


def model_from_yaml(path: str | os.PathLike) -> HexapodModel:
    """Load and validate a machine file; raises ModelError (key + reason)."""
    return model_from_dict(read_machine_file(path), source=os.fspath(path))


def model_from_dict(d: Mapping[str, Any], source: str = '<dict>') -> HexapodModel:
    """Build and validate from a mapping with the keys of config/hexapod.yaml;
    raises ModelError (key + reason).
    """
    model = parse_model(d, source=source)
    check_home(model)
    return model


def check_home(model: HexapodModel) -> None:
    """Home must be a sound pose: every strut length inside ``strut.length_range``
    and every universal axis at least HOME_MIN_AXIS_ANGLE_DEG away from its
    strut.  Raises ModelError('strut.length_range' or 'joints.universal_axes', reason).
    """
    ik = kin.inverse_position(model, model.home_pose)
    lo, hi = model.strut.length_range
    bad = np.flatnonzero((ik.l < lo) | (ik.l > hi))
    if bad.size:
        i = int(bad[0])
        raise ModelError('strut.length_range',
                         f'excludes the home pose: strut {i + 1} is {ik.l[i]:.4f} m at home, '
                         f'range is [{lo}, {hi}]')
    if model.joints.universal_axes is not None:
        u = kin.universal_axes_world(model, ik.R)
        cos_un = np.abs(np.einsum('ij,ij->i', u, ik.n))
        i = int(np.argmax(cos_un))
        if cos_un[i] > np.cos(np.radians(HOME_MIN_AXIS_ANGLE_DEG)):
            raise ModelError('joints.universal_axes',
                             f'axis of strut {i + 1} is nearly parallel to the strut at home '
                             f'({np.degrees(np.arccos(min(cos_un[i], 1.0))):.2f} deg apart)')
