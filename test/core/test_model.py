"""Machine description: loading, immutability and every rejection (key + reason)."""
import dataclasses

import numpy as np
import pytest
import yaml

from hexapod_control.model import HexapodModel, ModelError, load_model
from _helpers import MACHINE_FILE, machine_dict


def test_shipped_file_loads(model):
    assert model.layout == 'US'
    assert model.platform_points.shape == (6, 3) and model.base_points.shape == (6, 3)
    np.testing.assert_allclose(np.linalg.norm(model.joints.universal_axes, axis=1), 1.0, rtol=1e-12)
    assert set(model.poses) >= {'home', 'paper_example', 'paper_fk_guess'}
    assert model.source == MACHINE_FILE
    assert load_model().source.endswith('hexapod.yaml')


def test_model_is_immutable(model):
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.gravity = np.zeros(3)
    with pytest.raises(ValueError):
        model.platform_points[0, 0] = 1.0
    with pytest.raises(ValueError):
        model.poses['home'][0] = 1.0


def test_drive_constants(model):
    d = model.drive
    n, p = d.gear_ratio, d.screw_pitch
    assert d.K_a == pytest.approx(p / (2 * np.pi * n))
    assert d.M_a == pytest.approx(2 * np.pi / (n * p) * (d.screw_inertia + n * n * d.motor_inertia))
    assert d.motor_rate_per_strut_rate * d.K_a == pytest.approx(1.0)


def _set(d, path, value):
    keys = path.split('.')
    for k in keys[:-1]:
        d = d[k]
    if value is KeyError:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value


def _mat(a):
    return np.asarray(a, float).tolist()


# (key path to change, new value (KeyError = delete), key named in the error, words of the reason)
BAD = [
    ('gravity', KeyError, 'gravity', 'missing key'),
    ('strut.moving_part.mass', KeyError, 'strut.moving_part.mass', 'missing key'),
    ('base_points', [[0, 0, 0]] * 5, 'base_points', 'wrong shape'),
    ('platform_points', [[0.2, 0, 0]] * 6, 'platform_points', 'coincident'),
    ('home_pose', [0, 0.3, 0, 0, float('nan'), 0], 'home_pose', 'non-finite'),
    ('platform.center_of_mass', [0, float('inf'), 0], 'platform.center_of_mass', 'non-finite'),
    ('platform.mass', -5.0, 'platform.mass', 'must be > 0'),
    ('strut.fixed_part.com_distance', 0.0, 'strut.fixed_part.com_distance', 'must be > 0'),
    ('strut.moving_part.inertia_normal', -1.0, 'strut.moving_part.inertia_normal', 'must be > 0'),
    ('drive.screw_pitch', 0.0, 'drive.screw_pitch', 'must be > 0'),
    ('motor.resistance', 'abc', 'motor.resistance', 'numeric'),
    ('platform.inertia', _mat([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]), 'platform.inertia', 'not symmetric'),
    ('platform.inertia', _mat([[1, 0, 0], [0, -1, 0], [0, 0, 1]]), 'platform.inertia', 'not positive definite'),
    ('strut.length_range', [3.4, 4.0], 'strut.length_range', 'excludes the home pose'),
    ('strut.length_range', [4.0, 3.0], 'strut.length_range', 'min < max'),
    ('joints.base', 'ball', 'joints.base', 'must be one of'),
    ('joints.universal_axes', KeyError, 'joints.universal_axes', 'missing key'),
    ('friction.coefficient', -0.1, 'friction.coefficient', '>= 0'),
]


@pytest.mark.parametrize('path, value, key, words', BAD, ids=[f'{b[0]}-{b[3]}' for b in BAD])
def test_bad_machine_rejected(path, value, key, words):
    d = machine_dict()
    _set(d, path, value)
    with pytest.raises(ModelError) as e:
        HexapodModel.from_dict(d)
    assert e.value.key == key
    assert words in str(e.value)
    assert str(e.value).startswith(key + ':')


def test_universal_axis_parallel_to_strut_rejected(model):
    from hexapod_control import kinematics as kin
    d = machine_dict()
    axes = np.array(d['joints']['universal_axes'])
    axes[3] = kin.inverse_position(model, model.home_pose).n[3]
    d['joints']['universal_axes'] = axes.tolist()
    with pytest.raises(ModelError) as e:
        HexapodModel.from_dict(d)
    assert e.value.key == 'joints.universal_axes' and 'strut 4' in str(e.value)
    assert 'nearly parallel' in str(e.value)


def test_bad_files(tmp_path):
    p = tmp_path / 'broken.yaml'
    p.write_text('gravity: [0, -9.81\n')
    with pytest.raises(ModelError, match='not valid YAML'):
        HexapodModel.from_yaml(p)
    with pytest.raises(ModelError, match='cannot read'):
        HexapodModel.from_yaml(tmp_path / 'missing.yaml')
    p.write_text('- just a list\n')
    with pytest.raises(ModelError, match='mapping'):
        HexapodModel.from_yaml(p)


def test_written_file_round_trip(tmp_path):
    """An external machine file in the same schema (spherical joints both ends)."""
    d = machine_dict()
    d['joints'] = {'base': 'spherical', 'platform': 'spherical'}
    p = tmp_path / 'ss.yaml'
    p.write_text(yaml.safe_dump(d))
    m = HexapodModel.from_yaml(p)
    assert m.layout == 'SS' and m.joints.universal_axes is None
