"""The demo's pieces that need no ROS graph: the shipped "true machine" files
(config/true_machines/, the plant's machine file for --true-machine), the
friction modes, the part's figure from a dry-run plan, and the tool-tip
path distance the part's contour error uses.

Every variant file is config/hexapod.yaml with a few values changed; its
header comment names each changed key (``#   platform.mass ...``).  The test
flattens both files and requires the changed keys to be exactly the named
ones, with the documented factors, so a change of config/hexapod.yaml that is
not carried into a variant fails here.
"""
import math
from pathlib import Path
import re

import numpy as np
import pytest
import yaml

from hexapod_control import kinematics as kin
from hexapod_control.model import load_model, share_file
from hexapod_control.tools import _analysis as an

ROOT = Path(__file__).resolve().parents[2]
VARIANTS = ROOT / 'config' / 'true_machines'

# file -> {key: (controller value, plant value)} besides 'name'
EXPECTED = {
    'payload_20.yaml': {
        'platform.mass': lambda a, b: np.isclose(b, 1.2 * a),
        'platform.inertia': lambda a, b: np.allclose(b, 1.2 * np.asarray(a)),
        # 20 mm off the axis and 25 mm lower
        'platform.center_of_mass': lambda a, b: np.allclose(np.subtract(b, a), [0.02, 0.0, -0.025]),
    },
    'damping_30.yaml': {
        'drive.screw_damping': lambda a, b: np.isclose(b, 1.3 * a),
        'drive.motor_damping': lambda a, b: np.isclose(b, 1.3 * a),
    },
}


def _flat(d, prefix=''):
    out = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flat(v, key + '.'))
        else:
            out[key] = v
    return out


def test_the_shipped_variants_are_the_documented_ones():
    assert sorted(p.name for p in VARIANTS.glob('*.yaml')) == sorted(EXPECTED)
    for name in EXPECTED:               # installed beside the other config files
        assert Path(share_file('config', 'true_machines', name)).is_file(), name


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_variant_loads_and_differs_in_exactly_the_documented_keys(name):
    path = VARIANTS / name
    text = path.read_text(encoding='utf-8')
    model = load_model(path)                       # the machine loader validates it
    assert model.name != load_model().name
    base = _flat(yaml.safe_load((ROOT / 'config' / 'hexapod.yaml').read_text()))
    var = _flat(yaml.safe_load(text))
    assert set(base) == set(var)
    changed = {k for k in base if base[k] != var[k]}
    assert changed == set(EXPECTED[name]) | {'name'}
    for key, ok in EXPECTED[name].items():
        assert ok(base[key], var[key]), (key, base[key], var[key])
    # the header names exactly the changed keys, and the command that runs it
    header = text.split('\nname:')[0]
    assert set(re.findall(r'^#   ([a-z_]+(?:\.[a-z_]+)*)\b', header, re.M)) == changed
    assert f'--true-machine config/true_machines/{name}' in header


@pytest.mark.parametrize('setting, option, mode', [
    (False, None, 'off'), (True, None, 'compensated'), ('uncompensated', None, 'uncompensated'),
    (False, 'compensated', 'compensated'), (False, 'uncompensated', 'uncompensated'),
    (True, 'off', 'off'), (None, None, 'off')])
def test_friction_mode(setting, option, mode):
    from hexapod_control.tools.demo import friction_mode
    assert friction_mode(setting, option) == mode


@pytest.mark.parametrize('setting', ['on', 1, 'yes'])
def test_friction_mode_refuses(setting):
    from hexapod_control.tools.demo import friction_mode
    with pytest.raises(ValueError, match='friction'):
        friction_mode(setting)


def test_demo_options():
    from hexapod_control.tools.demo import main
    # --program replaces the circle: --part makes no sense with it (usage, no graph started)
    pocket = str(ROOT / 'config' / 'programs' / 'part_pocket.ngc')
    assert main(['demo', '--program', pocket, '--part', '--no-setup']) == 2
    with pytest.raises(SystemExit) as e:                         # argparse: not a mode
        main(['demo', '--friction', 'sometimes', '--no-setup'])
    assert e.value.code == 2


def test_path_distance_matches_the_circle_distance():
    """A finely sampled circle as the polyline: the windowed distance equals
    the exact distance from the circle (analysis.circle_distance) within the
    chords' sag, for points that lag or lead along it.
    """
    th = np.linspace(0.0, math.pi, 20001)
    path = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], -1)
    rng = np.random.default_rng(0)
    tq = rng.uniform(0.1, 3.0, 500)
    r = 1 + rng.normal(0, 1e-3, 500)
    lag = rng.uniform(-0.005, 0.005, 500)
    p = np.stack([r * np.cos(tq + lag), r * np.sin(tq + lag), rng.normal(0, 1e-3, 500)], -1)
    d = an.path_distance(p, tq, path, th, window=0.01)
    exact = an.circle_distance(p, [0, 0, 0], [0, 0, 1], 1.0)
    sag = (th[1] - th[0]) ** 2 / 8
    np.testing.assert_allclose(d, exact, atol=sag + 1e-12)
    # a window that misses the nearest part of the path gives a larger distance, never a smaller one
    far = an.path_distance(p, tq + 0.5, path, th, window=0.01)
    assert np.all(far >= exact - sag) and np.median(far) > 0.1


@pytest.fixture(scope='module')
def pocket():
    """The demo's part program planned as ik_node plans it (no graph)."""
    from hexapod_control.tools.demo import _plan_offline, part_file
    from hexapod_control.tools.run_program import sample_plan
    model = load_model()
    text = part_file('programs/part_pocket.ngc').read_text()
    plan, setup, p = _plan_offline(text, model, 1e-3, {}, True)
    return model, text, plan, sample_plan(model, plan, 1e-3, p.drive_friction)


def test_sample_plan_usage_is_that_of_the_sampled_struts(pocket):
    """The limits' usage against finite differences of the strut lengths (not
    the planner's own rates): the plan keeps every strut within its limits.
    """
    model, _text, plan, sp = pocket
    T = 1e-3
    L = kin.strut_lengths(model, sp.q)
    v = np.gradient(L, T, axis=0)
    a = np.gradient(v, T, axis=0)
    lim = model.limits
    np.testing.assert_allclose(sp.speed_usage[2:-2], np.abs(v).max(-1)[2:-2] / lim.strut_speed,
                               atol=2e-3)
    assert np.nanmax(sp.speed_usage) <= 1.01 and np.nanmax(sp.accel_usage) <= 1.01
    assert np.max(np.abs(a[3:-3])) / lim.strut_acceleration <= 1.02
    assert np.nanmax(sp.speed_usage) > 0.3            # the rapids use the struts, visibly
    # the drive usage is the drive report's, per sample; the feed never above F
    np.testing.assert_allclose(np.nanmax(sp.current_usage), sp.drive.current_margin.max())
    np.testing.assert_allclose(np.nanmax(sp.voltage_usage), sp.drive.voltage_margin.max())
    assert np.all(sp.info['feed'] <= sp.info['feed_programmed'] * 1.01 + 1e-9)
    assert len(sp.t) == len(sp.q) == len(sp.tip) and sp.t[-1] == pytest.approx(plan.duration, abs=T)


def test_part_figure_from_a_dry_run_plan(pocket, tmp_path):
    from hexapod_control.tools._plots import line_labels, program_figure
    model, text, plan, sp = pocket
    labels = line_labels(text)
    assert 'N30' in labels.values() and 'N160' in labels.values()
    assert labels[1] == 'L1'                                   # a comment line has no N word
    s = np.asarray(sp.info['s'])
    err = np.full(len(s), 1e-7)
    name = program_figure(tmp_path / 'part_feed.png', sp, model, text, 'pocket', override=1.0,
                          reported=(s[::200], sp.info['feed'][::200]),
                          measured=(s, err, 2 * err, s))
    assert name == 'part_feed.png'
    data = (tmp_path / name).read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000


def test_skipped_ticks():
    P = 1_000_000
    t = np.arange(0, 20) * P
    assert an.skipped_ticks(t, P) == 0
    assert an.skipped_ticks(np.r_[t[:5], t[5:], t[7:9]], P) == 0          # repeats
    assert an.skipped_ticks(np.r_[t[:5], t[8:]], P) == 3
    assert an.skipped_ticks(np.r_[t[:5], t[6:10], t[12:]][::-1], P) == 3   # any order
    assert an.skipped_ticks(t[:1], P) == 0
