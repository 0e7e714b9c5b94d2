"""``run_program``: run a part program (G-code) on the machine, or check it offline.

    ros2 run hexapod_control run_program part.ngc --wait          # send, print progress, wait
    ros2 run hexapod_control run_program part.ngc --dry-run       # no graph: parse, plan, check

Live: the program text goes to ik_node on ``program``; the tool follows the
program's ``motion_status`` (matched by the program id, the first 12 hex
digits of the text's SHA-256) and prints the state, line, % done and the
commanded feed as they change.  Without ``--wait`` it returns once ik_node
accepted (running) or rejected the program; with ``--wait`` once it is done.
``--override F`` publishes a feed override (0–2) first.

``--dry-run`` needs no running graph: the program is parsed, planned and
checked as ik_node would (the same core objects, ik_node's parameters from
``--params-file``, default the installed config/ik_node.yaml), starting at
``--start-pose`` (default: the machine's home pose).  It prints the
duration, peak tool-tip speed, acceleration and jerk, peak strut speed and
acceleration and the drive margins (peak current and voltage per strut
against the motor limits), and writes ``--out``/program.csv (every servo
tick) and ``--out``/program.png (feed along the path, strut limits' usage).

Exit: 0 done (dry run: feasible), 1 rejected or aborted (the reason with
line:col), 2 usage, 3 timeout (no ik_node, or not done in ``--timeout``),
130 interrupted.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from types import SimpleNamespace

import numpy as np

from . import _ros

__all__ = ['main', 'dry_run', 'ik_parameters', 'sample_plan']


def make_parser():
    p = argparse.ArgumentParser(
        prog='run_program', description='Send a part program (G-code) to ik_node and follow it, '
        'or check it offline (--dry-run).',
        epilog='Exit: 0 done, 1 rejected/aborted, 2 usage, 3 timeout, 130 interrupted.')
    p.add_argument('file', help='the program (.ngc); - reads standard input')
    p.add_argument('--wait', action='store_true', help='block until the program is done')
    p.add_argument('--dry-run', action='store_true',
                   help='no graph: parse, plan and check offline, print the figures, write CSV + PNG')
    p.add_argument('--override', type=float, default=None, metavar='F',
                   help='publish this feed override (0.0-2.0) before the program')
    p.add_argument('--timeout', type=float, default=None,
                   help='seconds to wait for ik_node and for the program (default 10 s '
                        'without --wait, 3600 s with --wait)')
    p.add_argument('--params-file', default=None,
                   help='dry run: ik_node parameters (default: the installed config/ik_node.yaml)')
    p.add_argument('--machine-file', default=None, help='dry run: machine file (default: installed)')
    p.add_argument('--start-pose', nargs=6, type=float, default=None,
                   metavar=('X', 'Y', 'Z', 'PHI', 'THETA', 'PSI'),
                   help='dry run: start pose in W [m, rad] (default: home)')
    p.add_argument('--out', default='results/program', help='dry run: output directory')
    p.add_argument('--quiet', '-q', action='store_true', help='print only the outcome')
    return p


def _read(path):
    if path == '-':
        return sys.stdin.read()
    with open(path, encoding='utf-8') as f:
        return f.read()


# ------------------------------------------------------------------ dry run --

def ik_parameters(params_file=None, model=None) -> SimpleNamespace:
    """ik_node's parameter values: the ParamSpec defaults overlaid with a params
    file (``/**`` or ``ik_node`` section), as attributes.
    """
    import yaml
    from ..model import share_file
    from ..nodes.ik_node import IkNode
    values = {}
    for spec in IkNode.PARAMS:
        values[spec.name] = spec.resolved(model).default if model is not None else spec.default
    path = params_file or share_file('config', 'ik_node.yaml')
    with open(path, encoding='utf-8') as f:
        d = yaml.safe_load(f) or {}
    for key in ('/**', 'ik_node', '/ik_node'):
        values.update(((d.get(key) or {}).get('ros__parameters') or {}))
    return SimpleNamespace(**values)


def sample_plan(model, plan, period: float, drive_friction: bool = False) -> SimpleNamespace:
    """A motion.Plan on its servo grid, with what the checks before motion look at.

    Returns a namespace: t (N,) [s] program time at override 1 (0 … duration,
    step ``period``); q, qd, qdd (N, 6) [X, Y, Z, φ, θ, ψ] in W [m, rad] and
    their rates; info: ``plan.sample_info(t)`` (s [m], feed and
    feed_programmed [m/s], line …); tip (N, 3) the tool tip in M [m]
    (``plan.tip``); ld, ldd (N, 6) strut speeds [m/s] and accelerations
    [m/s²]; drive: the ``drivecheck.DriveReport`` of the feedforward along it
    (joint friction as ik_node's ``drive_friction``, L di/dt at ``period``);
    speed_usage, accel_usage (N,): the largest |l̇| / strut_speed and |l̈| /
    strut_acceleration over the six struts (NaN without that limit in the
    machine file); current_usage, voltage_usage (N,): the largest |i| /
    current_limit and |v| / voltage_limit.
    """
    from .. import drivecheck
    from .. import kinematics as kin
    T = float(period)
    t = np.arange(0.0, plan.duration + T / 2, T)
    q, qd, qdd = plan.sample(t)
    ld = kin.strut_rates(model, q, qd)
    ldd = kin.strut_accelerations(model, q, qd, qdd)
    rep = drivecheck.drive_report(model, q, qd, qdd, friction=bool(drive_friction), dt=T)
    lim = model.limits

    def usage(x, limit):
        return np.abs(x).max(axis=-1) / limit if limit else np.full(len(x), math.nan)
    return SimpleNamespace(
        t=t, q=q, qd=qd, qdd=qdd, info=plan.sample_info(t), tip=plan.tip(t)[0], ld=ld, ldd=ldd,
        drive=rep, speed_usage=usage(ld, lim.strut_speed),
        accel_usage=usage(ldd, lim.strut_acceleration),
        current_usage=usage(rep.current, model.motor.current_limit),
        voltage_usage=usage(rep.voltage, model.motor.voltage_limit))


def dry_run(text, params_file=None, machine_file=None, start_pose=None, out=None, say=print,
            name='program'):
    """Plan and check ``text`` offline as ik_node would; returns (exit code, figures dict).
    ``name``: the program's name in the figure's title.
    """
    from .. import kinematics as kin
    from ..executive import REJECTED, Executive, TargetLimits, program_config
    from ..model import load_model
    model = load_model(machine_file)
    p = ik_parameters(params_file, model)
    if machine_file is None and getattr(p, 'machine_file', ''):
        model = load_model(p.machine_file)
    start = np.asarray(start_pose if start_pose is not None else model.home_pose, float)
    setup, limits, check = program_config(model, p)
    ex = Executive(model, start, p.control_period, TargetLimits(), 1, setup, limits, check)
    t0 = time.perf_counter()
    st = ex.submit_program(text)
    t_plan = time.perf_counter() - t0
    if st.state == REJECTED:
        say(f'run_program: REJECTED: {st.reason}: {st.text}')
        return _ros.EXIT_REJECTED, {'reason': st.reason, 'line': st.line, 'col': st.col}
    plan = ex.program.plan
    T = p.control_period
    sp = sample_plan(model, plan, T, bool(p.drive_friction))
    t, q, info, p_tip, ld, ldd, rep = sp.t, sp.q, sp.info, sp.tip, sp.ld, sp.ldd, sp.drive
    v_pk, a_pk, j_pk = _tip_peaks(p_tip, info['tool'], T)
    lim = model.limits
    fig = {
        'lines': int(text.count('\n') + 1), 'plan_time_s': t_plan, 'duration_s': float(plan.duration),
        'length_m': float(plan.length),
        'peak_feed_m_s': v_pk, 'peak_acceleration_m_s2': a_pk, 'peak_jerk_m_s3': j_pk,
        'peak_strut_speed_m_s': float(np.max(np.abs(ld))),
        'peak_strut_acceleration_m_s2': float(np.max(np.abs(ldd))),
        'strut_speed_limit_m_s': float(getattr(lim, 'strut_speed', math.nan) or math.nan),
        'strut_acceleration_limit_m_s2': float(getattr(lim, 'strut_acceleration', math.nan) or math.nan),
        'current_margin': np.asarray(rep.current_margin).tolist(),
        'voltage_margin': np.asarray(rep.voltage_margin).tolist(),
    }
    say(f'run_program: feasible: {fig["lines"]} lines planned in {t_plan:.3f} s')
    say(f'  duration {fig["duration_s"]:.3f} s, path {fig["length_m"] * 1e3:.3f} mm')
    say(f'  peak tool-tip feed {fig["peak_feed_m_s"] * 60e3:.1f} mm/min, acceleration '
        f'{fig["peak_acceleration_m_s2"]:.3f} m/s^2 (limit {limits.acceleration:g}), jerk '
        f'{fig["peak_jerk_m_s3"]:.2f} m/s^3 (limit {limits.jerk:g}' +
        (')' if limits.jerk_limited else ', not applied: trapezoidal)'))
    say(f'  peak strut speed {fig["peak_strut_speed_m_s"]:.4f} m/s (limit '
        f'{fig["strut_speed_limit_m_s"]:g}), acceleration {fig["peak_strut_acceleration_m_s2"]:.4f} '
        f'm/s^2 (limit {fig["strut_acceleration_limit_m_s2"]:g})')
    say('  drive margins (share of the motor limit used at peak, drive_margin '
        f'{p.drive_margin:g}):')
    say('    strut   ' + ' '.join(f'{i + 1:>7d}' for i in range(6)))
    say('    current ' + ' '.join(f'{x:7.3f}' for x in fig['current_margin']))
    say('    voltage ' + ' '.join(f'{x:7.3f}' for x in fig['voltage_margin']))
    if out:
        os.makedirs(out, exist_ok=True)
        feed = np.asarray(info['feed'], float)
        cols = [t, np.asarray(info['line'], float), np.asarray(info['s'], float), feed,
                *p_tip.T, *q.T, *kin.strut_lengths(model, q).T, *ld.T,
                *np.asarray(rep.current).T, *np.asarray(rep.voltage).T]
        head = (['t_s', 'line', 's_m', 'feed_m_s', 'tip_x_m', 'tip_y_m', 'tip_z_m',
                 'X_m', 'Y_m', 'Z_m', 'phi_rad', 'theta_rad', 'psi_rad']
                + [f'l{i}_m' for i in range(1, 7)] + [f'ld{i}_m_s' for i in range(1, 7)]
                + [f'i{i}_A' for i in range(1, 7)] + [f'v{i}_V' for i in range(1, 7)])
        csv = os.path.join(out, 'program.csv')
        np.savetxt(csv, np.column_stack(cols), delimiter=',', header=','.join(head), comments='',
                   fmt='%.9g')
        png = os.path.join(out, 'program.png')
        from ._plots import program_figure
        program_figure(png, sp, model, text, title=f'{os.path.basename(name)}: the plan '
                       f'(dry run, {fig["duration_s"]:.2f} s)')
        say(f'  wrote {csv} and {png}')
        fig['csv'], fig['png'] = csv, png
    return _ros.EXIT_OK, fig


def _tip_peaks(p_tip, tool, T):
    """Peak |v|, |a|, |j| of the tool tip p_tip (N, 3) [m] sampled every T [s], by
    finite differences within each stretch of one tool, tool (N, 3) (the tip
    jumps at a tool change, where the platform is at rest).
    """
    cut = np.flatnonzero(np.any(np.diff(tool, axis=0) != 0, axis=1)) + 1
    v_pk = a_pk = j_pk = 0.0
    for x in np.split(p_tip, cut):
        if len(x) < 2:
            continue
        v = np.gradient(x, T, axis=0)
        a = np.gradient(v, T, axis=0)
        j = np.gradient(a, T, axis=0)
        v_pk = max(v_pk, float(np.max(np.linalg.norm(v, axis=-1))))
        a_pk = max(a_pk, float(np.max(np.linalg.norm(a, axis=-1)[2:-2], initial=0.0)))
        j_pk = max(j_pk, float(np.max(np.linalg.norm(j, axis=-1)[3:-3], initial=0.0)))
    return v_pk, a_pk, j_pk


# --------------------------------------------------------------------- live --

def main(argv=None) -> int:
    parser = make_parser()
    args, full = _ros.parse_args(parser, argv)
    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    try:
        text = _read(args.file)
    except OSError as e:
        print(f'run_program: error: cannot read {args.file}: {e.strerror}', file=sys.stderr)
        return _ros.EXIT_USAGE
    if args.override is not None and not (math.isfinite(args.override) and 0.0 <= args.override <= 2.0):
        print('run_program: error: --override must be within 0.0-2.0', file=sys.stderr)
        return _ros.EXIT_USAGE
    if args.dry_run:
        code, fig = dry_run(text, args.params_file, args.machine_file, args.start_pose, args.out, say,
                            name=args.file)
        if code != _ros.EXIT_OK and args.quiet:
            print(f'run_program: REJECTED: {fig.get("line")}:{fig.get("col")}: {fig.get("reason")}',
                  file=sys.stderr)
        return code
    return _live(text, args, full, say)


def _live(text, args, full, say) -> int:
    from ..contract import load_contract
    from ..executive import program_id
    from .target import MotionStatus
    from std_msgs.msg import Float64, String
    c = load_contract()
    pid = program_id(text)
    timeout = args.timeout if args.timeout is not None else (3600.0 if args.wait else 10.0)
    with _ros.ToolContext('run_program', full) as t:
        node = t.node
        pub = node.create_publisher(c.msg_type('program'), c.name('program'), c.qos('program'))
        statuses = []
        node.create_subscription(c.msg_type('motion_status'), c.name('motion_status'),
                                 lambda m: statuses.append(MotionStatus(m)), c.qos('motion_status'))
        t0 = time.monotonic()
        if not t.spin_until(lambda: pub.get_subscription_count() > 0, timeout=min(timeout, 30.0)):
            if t.interrupted:
                return _ros.EXIT_INTERRUPTED
            print(f'run_program: no subscriber on {pub.topic_name} (is ik_node running in this '
                  'namespace / ROS_DOMAIN_ID?)', file=sys.stderr)
            return _ros.EXIT_TIMEOUT
        if args.override is not None:
            opub = node.create_publisher(c.msg_type('feed_override'), c.name('feed_override'),
                                         c.qos('feed_override'))
            t.spin_until(lambda: opub.get_subscription_count() > 0, timeout=5.0)
            opub.publish(Float64(data=float(args.override)))
        t.spin_for(0.2)                  # the latched statuses of earlier motions first
        seen = len(statuses)
        say(f'run_program: sending {args.file} ({text.count(chr(10)) + 1} lines, program {pid})')
        pub.publish(String(data=text))
        outcome = {}
        last = ['']

        def finished():
            for st in statuses[seen:]:
                if st.values.get('program') != pid:
                    continue
                v = st.values
                line = f'{st.state} line {v.get("line", "?")}, {100 * float(v.get("fraction", 0)):.1f} %, ' \
                       f'feed {float(v.get("feed", 0)) * 60e3:.0f} mm/min'
                if st.state in ('rejected', 'aborted', 'done') or (
                        st.state == 'running' and not args.wait):
                    outcome['status'] = st
                    return True
                if line != last[0]:
                    last[0] = line
                    say(f'run_program: {line}')
            del statuses[seen:]
            return False

        ok = t.spin_until(finished, timeout=max(0.0, timeout - (time.monotonic() - t0)))
        if t.interrupted:
            print('run_program: interrupted (the program goes on: call program/hold or '
                  'program/abort to stop it)', file=sys.stderr)
            return _ros.EXIT_INTERRUPTED
        if not ok:
            print(f'run_program: no outcome for program {pid} within {timeout:g} s', file=sys.stderr)
            return _ros.EXIT_TIMEOUT
        st = outcome['status']
        if st.state == 'rejected':
            v = st.values
            print(f'run_program: REJECTED at {v.get("line", 0)}:{v.get("col", 0)}: '
                  f'{st.reason}: {st.message}', file=sys.stderr)
            return _ros.EXIT_REJECTED
        if st.state == 'aborted':
            print(f'run_program: ABORTED at line {st.values.get("line", "?")}', file=sys.stderr)
            return _ros.EXIT_REJECTED
        say(f'run_program: {st.state}: {st.message}')
        return _ros.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
