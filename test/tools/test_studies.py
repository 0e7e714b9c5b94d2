"""The studies tool (§9.1, §10.1) on a shortened circle."""
import csv
import json

import numpy as np
from numpy.testing import assert_allclose
import pytest

from _helpers import MACHINE_FILE
from hexapod_control.tools import studies

TERMS = ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity')


def read_csv(path):
    with open(path, newline='', encoding='utf-8') as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.fixture(scope='module')
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp('studies')
    rc = studies.main(['--machine-file', MACHINE_FILE, '--out', str(out), '--duration', '1.0',
                       '--samples', '41', '--tilt', '30'])
    return rc, out


def test_files_and_columns(study, model):
    rc, out = study
    assert rc == 0
    for name in ('circle_terms.csv', 'summary.json', 'fig8_terms.png', 'fig10_friction.png'):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    header, data = read_csv(out / 'circle_terms.csv')
    columns = ('l', 'ld', *TERMS, 'total', 'motor_torque', 'force', 'force_friction', 'friction_delta',
               'motor_torque_friction')
    expected = ['t', 'X', 'Y', 'Z', 's'] + [f'{k}_{i}' for k in columns for i in range(1, 7)]
    assert header == expected
    assert data.shape == (41, len(expected))
    assert_allclose(data[:, 0], np.linspace(0, 1.0, 41), atol=1e-15)


def test_term_sum_is_motor_torque_over_K_a(study, model):
    _, out = study
    header, data = read_csv(out / 'circle_terms.csv')
    col = {h: data[:, j] for j, h in enumerate(header)}
    for i in range(1, 7):
        s = sum(col[f'{k}_{i}'] for k in TERMS)
        assert_allclose(s, col[f'total_{i}'], rtol=1e-12, atol=1e-9)
        assert_allclose(s, col[f'motor_torque_{i}'] / model.drive.K_a, rtol=1e-10, atol=1e-8)
        assert_allclose(col[f'friction_delta_{i}'], col[f'force_friction_{i}'] - col[f'force_{i}'], atol=1e-9)
    # the motion is there: the ramp, then 0.2 m/s along the arc
    assert_allclose(col['s'][-1], 0.5 * 1.0 * 0.2 ** 2 + 0.2 * (1.0 - 0.2), rtol=1e-12)
    # at t = 0 the platform is at rest: no damping term; it is there once moving
    assert np.all(np.abs(col['damping_1'][0]) < 1e-9)
    assert np.abs(col['damping_1'][-1]) > 1.0


def test_summary(study):
    _, out = study
    s = json.loads((out / 'summary.json').read_text())
    assert s['samples'] == 41 and s['studied_duration_s'] == 1.0 and s['tilt_deg'] == 30.0
    assert set(s['terms']) == set(TERMS) | {'total'}
    assert len(s['terms']['gravity']['peak']) == 6
    assert s['term_sum_minus_motor_torque_over_K_a'] < 1e-8
    assert 0.0 < s['friction']['max_abs_delta_all'] < 1e3
    assert s['friction']['unconverged_samples'] == 0


def test_rejects_unreachable_circle_and_bad_file(tmp_path, capsys):
    assert studies.main(['--out', str(tmp_path), '--center', '0', '2.5', '0', '--samples', '5',
                         '--no-plots']) == 2
    assert 'workspace' in capsys.readouterr().err
    assert studies.main(['--machine-file', str(tmp_path / 'missing.yaml'), '--out', str(tmp_path)]) == 2
    assert not (tmp_path / 'circle_terms.csv').exists()
