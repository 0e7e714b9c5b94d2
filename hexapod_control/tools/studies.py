"""studies: the paper's simulation studies §9.1 (terms of the joint force) and
§10.1 (joint friction) on the tilted circle.

    studies [--machine-file FILE] [--out DIR] [--tilt DEG] [--samples N] [--duration S] ...

The platform runs the circle of ``trajectory.circle_path`` (radius 0.40 m,
12 m/min, trapezoidal speed along the arc, orientation constant and
horizontal, in a plane tilted by ``--tilt`` about X from the horizontal X-Z
plane).  For every sample the inverse dynamics gives, per strut, the
contributions to the motor-side joint force (motor torque / K_a, [N]):
rigid-body inertial, actuator inertial, Coriolis/centrifugal, actuator
damping and gravity (the paper's Fig. 8), and the actuator forces with and
without Coulomb friction in the spherical joints, μ = ``--mu`` (Fig. 10).

Writes into ``--out`` (default results/studies):

* ``circle_terms.csv`` — one row per sample; columns ``t`` [s], ``X, Y, Z``
  [m], ``s`` arc length [m]; per strut i = 1..6: ``l_i`` [m], ``ld_i`` [m/s],
  the five terms ``rigid_inertial_i, actuator_inertial_i, coriolis_i,
  damping_i, gravity_i`` [N], ``total_i`` = their sum = ``motor_torque_i`` / K_a
  [N], ``motor_torque_i`` [N·m], ``force_i`` the actuator force (70) [N],
  and (friction study) ``force_friction_i`` [N], ``friction_delta_i`` =
  force_friction − force [N], ``motor_torque_friction_i`` [N·m];
* ``fig8_terms.png``, ``fig10_friction.png`` (six subplots, one per strut);
* ``summary.json`` — parameters and the table printed on stdout.

The friction study needs ``hexapod_control.friction``; if it cannot be
imported, Fig. 10 and its columns are skipped with a note.  matplotlib is
imported lazily (Agg backend) and only when plots are written.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys

import numpy as np

TERMS = ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity')
TERM_LABELS = {'rigid_inertial': 'rigid-body inertial', 'actuator_inertial': 'actuator inertial',
               'coriolis': 'Coriolis/centrifugal', 'damping': 'actuator damping', 'gravity': 'gravity'}
SAMPLE_PERIOD = 0.01          # s, default sample spacing (1278 samples on the full circle)


def build_parser():
    from .. import trajectory as tr
    p = argparse.ArgumentParser(
        prog='studies', description=__doc__.split('\n\n')[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--machine-file', default=None,
                   help='machine YAML (default: the shipped config/hexapod.yaml)')
    p.add_argument('--out', default=os.path.join('results', 'studies'), help='output directory')
    p.add_argument('--tilt', type=float, default=round(math.degrees(tr.CIRCLE_TILT), 9),
                   help='circle plane tilt from the horizontal X-Z plane about X [deg]')
    p.add_argument('--radius', type=float, default=tr.CIRCLE_RADIUS, help='circle radius [m]')
    p.add_argument('--feed', type=float, default=tr.CIRCLE_FEED, help='path speed [m/s] (0.2 = 12 m/min)')
    p.add_argument('--accel', type=float, default=tr.CIRCLE_ACCEL, help='ramp acceleration [m/s^2]')
    p.add_argument('--center', type=float, nargs=3, default=list(tr.CIRCLE_CENTER), metavar=('X', 'Y', 'Z'),
                   help='circle centre in W [m]')
    p.add_argument('--turns', type=float, default=1.0, help='turns of the circle')
    p.add_argument('--mu', type=float, default=0.1, help='joint friction coefficient of the friction study')
    p.add_argument('--duration', type=float, default=None,
                   help='study only [0, DURATION] s of the motion (default: all of it)')
    p.add_argument('--samples', type=int, default=None,
                   help=f'number of samples (default: one every {SAMPLE_PERIOD} s)')
    p.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    return p


def run_study(model, circle, t, mu=0.1, friction=True):
    """The data of both studies at times t (N,) [s] on ``circle``.

    Returns a dict of arrays: t (N,), q (N, 6), s (N,) arc length, l, ld
    (N, 6), terms {key: (N, 6) [N]}, total (N, 6) [N], motor_torque (N, 6)
    [N·m], force (N, 6) [N]; with friction also force_friction,
    motor_torque_friction (N, 6), friction_converged (N,); 'friction_note'
    is a str when the friction study was skipped.
    """
    from .. import dynamics as dyn

    q, qd, qdd = circle.sample(t)
    r = dyn.inverse_dynamics(model, q, qd, qdd, friction=False, terms=True)
    out = {'t': t, 'q': q, 's': circle.profile.sample(t)[0], 'l': _lengths(model, q), 'ld': r.ld,
           'terms': {k: r.terms[k] for k in TERMS}, 'motor_torque': r.motor_torques,
           'force': r.strut_forces, 'friction_note': None}
    out['total'] = sum(out['terms'].values())
    if not friction:
        out['friction_note'] = 'friction study not requested'
        return out
    try:
        from .. import friction as _fr  # noqa: F401  (its presence is what matters)
    except ImportError as e:
        out['friction_note'] = f'friction study skipped: hexapod_control.friction not importable ({e})'
        return out
    mf = dataclasses.replace(model, friction=dataclasses.replace(model.friction, coefficient=float(mu)))
    rf = dyn.inverse_dynamics(mf, q, qd, qdd, friction=True, terms=False)
    out['force_friction'] = rf.strut_forces
    out['motor_torque_friction'] = rf.motor_torques
    out['friction_converged'] = np.asarray(rf.friction_converged, bool)
    return out


def _lengths(model, q):
    from .. import kinematics as kin
    return kin.strut_lengths(model, q)


def summarize(data, K_a):
    """Peak |x| and range (max − min) of every term per strut [N], and the
    friction difference; a JSON-ready dict.
    """
    rows = {}
    for k in TERMS + ('total',):
        x = data['terms'][k] if k in data['terms'] else data['total']
        rows[k] = {'peak': np.max(np.abs(x), 0).tolist(), 'range': np.ptp(x, 0).tolist()}
    s = {'terms': rows}
    if 'force_friction' in data:
        d = data['force_friction'] - data['force']
        i = np.argmax(np.abs(d), 0)
        s['friction'] = {'max_abs_delta': np.max(np.abs(d), 0).tolist(),
                         'at_time': data['t'][i].tolist(),
                         'max_abs_delta_all': float(np.max(np.abs(d))),
                         'unconverged_samples': int(np.sum(~data['friction_converged']))}
    residual = data['total'] - data['motor_torque'] / K_a
    s['term_sum_minus_motor_torque_over_K_a'] = float(np.max(np.abs(residual)))
    return s


def write_csv(path, data):
    cols = ['t', 'X', 'Y', 'Z', 's']
    arrays = [data['t'], data['q'][:, 0], data['q'][:, 1], data['q'][:, 2], data['s']]
    per_strut = [('l', data['l']), ('ld', data['ld'])] + [(k, data['terms'][k]) for k in TERMS] + [
        ('total', data['total']), ('motor_torque', data['motor_torque']), ('force', data['force'])]
    if 'force_friction' in data:
        per_strut += [('force_friction', data['force_friction']),
                      ('friction_delta', data['force_friction'] - data['force']),
                      ('motor_torque_friction', data['motor_torque_friction'])]
    for name, a in per_strut:
        for i in range(6):
            cols.append(f'{name}_{i + 1}')
            arrays.append(a[:, i])
    table = np.column_stack(arrays)
    with open(path, 'w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in table:
            w.writerow([repr(float(x)) for x in row])
    return cols


def _strut_figure(path, title, ylabel, draw):
    """Six panels, one per strut; ``draw(ax, i)`` plots strut i (0-based)."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), sharex=True)
    for i, ax in enumerate(axes.flat):
        ax.set_title(f'strut {i + 1}')
        draw(ax, i)
        ax.grid(True, alpha=0.3)
        ax.set_ylabel(ylabel)
    for ax in axes[-1]:
        ax.set_xlabel('t [s]')
    axes[0, 0].legend(fontsize=8, loc='best')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_terms(path, data, title):
    def draw(ax, i):
        for k in TERMS:
            ax.plot(data['t'], data['terms'][k][:, i] / 1e3, label=TERM_LABELS[k], lw=1.2)
    _strut_figure(path, title, 'force [kN]', draw)


def plot_friction(path, data, title):
    def draw(ax, i):
        ax.plot(data['t'], data['force'][:, i] / 1e3, label='without friction', lw=1.2)
        ax.plot(data['t'], data['force_friction'][:, i] / 1e3, '--', label='with friction', lw=1.2)
        d = np.max(np.abs(data['force_friction'][:, i] - data['force'][:, i]))
        ax.set_title(f'strut {i + 1}: max |Δ| = {d:.1f} N')
    _strut_figure(path, title, 'actuator force [kN]', draw)


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def print_table(summary, file=sys.stdout):
    hdr = 'term'.ljust(22) + ''.join(f'{"strut " + str(i + 1):>17}' for i in range(6))
    print('peak |x| / range (max − min) of each term [N]', file=file)
    print(hdr, file=file)
    for k, r in summary['terms'].items():
        cells = ''.join(f'{p:8.1f}/{g:8.1f}' for p, g in zip(r['peak'], r['range']))
        print(f'{TERM_LABELS.get(k, k):22s}{cells}', file=file)
    if 'friction' in summary:
        f = summary['friction']
        cells = ''.join(f'{d:17.1f}' for d in f['max_abs_delta'])
        print(f'{"friction max |Δf|":22s}{cells}', file=file)
        print(f'maximum friction difference: {f["max_abs_delta_all"]:.1f} N '
              f'({f["unconverged_samples"]} samples with an unconverged friction iteration)', file=file)


def main(argv=None) -> int:
    """Exit status: 0 done, 2 bad arguments or machine file, 130 interrupted (Ctrl-C)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print('studies: interrupted', file=sys.stderr)
        return 130


def _main(argv=None) -> int:
    from .. import trajectory as tr
    from ..model import ModelError, load_model

    args = build_parser().parse_args(argv)
    try:
        model = load_model(args.machine_file)
        circle = tr.circle_path(center=args.center, radius=args.radius, tilt=math.radians(args.tilt),
                                feed=args.feed, accel=args.accel, turns=args.turns)
    except (ModelError, ValueError) as e:
        print(f'studies: {e}', file=sys.stderr)
        return 2
    T = circle.duration if args.duration is None else min(float(args.duration), circle.duration)
    if not T > 0:
        print('studies: --duration must be > 0', file=sys.stderr)
        return 2
    n = args.samples if args.samples is not None else int(round(T / SAMPLE_PERIOD)) + 1
    if n < 2:
        print('studies: --samples must be >= 2', file=sys.stderr)
        return 2
    t = np.linspace(0.0, T, n)
    from .. import kinematics as kin
    q = circle.sample(t)[0]
    ok = kin.reachable(model, q)
    if not np.all(ok):
        print(f'studies: the circle leaves the workspace at t = {t[~ok][0]:.3f} s '
              '(kinematics.reachable); change --center/--radius/--tilt', file=sys.stderr)
        return 2
    data = run_study(model, circle, t, mu=args.mu)
    os.makedirs(args.out, exist_ok=True)
    csv_path = os.path.join(args.out, 'circle_terms.csv')
    write_csv(csv_path, data)
    summary = summarize(data, model.drive.K_a)
    meta = {'machine': model.source, 'tilt_deg': args.tilt, 'radius_m': circle.radius,
            'feed_m_per_s': circle.feed, 'accel_m_per_s2': circle.accel, 'center_m': circle.center.tolist(),
            'orientation_rad': circle.orientation.tolist(), 'turns': circle.turns,
            'circle_duration_s': circle.duration, 'studied_duration_s': T, 'samples': n, 'mu': args.mu,
            'friction_note': data['friction_note'], 'units': 'N (terms, forces), N·m (motor torques)',
            **summary}
    with open(os.path.join(args.out, 'summary.json'), 'w', encoding='utf-8') as f:
        json.dump(meta, f, indent=2)
    title = (f'circle r = {circle.radius} m, tilt {args.tilt:g}°, {circle.feed * 60:g} m/min, '
             f'ramps {circle.accel:g} m/s²')
    written = [csv_path, os.path.join(args.out, 'summary.json')]
    if not args.no_plots:
        p8 = os.path.join(args.out, 'fig8_terms.png')
        plot_terms(p8, data, 'Fig. 8: contributions to the joint force, ' + title)
        written.append(p8)
        if 'force_friction' in data:
            p10 = os.path.join(args.out, 'fig10_friction.png')
            plot_friction(p10, data, f'Fig. 10: actuator forces with/without friction (μ = {args.mu:g}), '
                          + title)
            written.append(p10)
    print(f'{model.name}: {title}; {n} samples over {T:.3f} s of {circle.duration:.3f} s')
    print_table(summary)
    if data['friction_note']:
        print(f'note: {data["friction_note"]}')
    print('wrote ' + ', '.join(written))
    return 0


if __name__ == '__main__':
    sys.exit(main())
