#!/usr/bin/env python3
"""Benchmarks of the numpy core: per-call µs and batch throughput.

    make bench                    # everything below
    python bench/run.py kinematics dynamics plant control gcode drivecheck motion   # chosen sections

Numbers, not tests: they depend on the machine (2 cores here) and its load.
Each figure is the best of several repeats (the least disturbed run).
The ROS closed-loop benchmark is bench/ros_loop.py (started by make bench).
"""
from __future__ import annotations

import os
import sys
import time
import timeit

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hexapod_control import kinematics as kin  # noqa: E402
from hexapod_control.model import load_model  # noqa: E402

ROWS = []


def per_call(label, fn, target_us=None, number=None):
    """Best-of-5 mean time of fn() in µs."""
    fn()
    if number is None:
        t = timeit.timeit(fn, number=10)
        number = max(10, int(0.2 / max(t / 10, 1e-7)))
    us = min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6
    ROWS.append((label, f'{us:10.2f} µs/call', target_us and f'≤ {target_us} µs',
                 None if target_us is None else us <= target_us))


def throughput(label, fn, n, target=None, repeat=3):
    """Best-of-repeat items per second of fn() processing n items."""
    fn()
    best = min(_timed(fn) for _ in range(repeat))
    rate = n / best
    ROWS.append((label, f'{rate:10.3g} /s ({n} in {best * 1e3:.1f} ms)',
                 target and f'≥ {target:.0e} /s', None if target is None else rate >= target))


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def poses(model, n, seed=0):
    rng = np.random.default_rng(seed)
    q = model.home_pose + rng.uniform(-1, 1, (n, 6)) * np.array([0.2] * 3 + [0.2] * 3)
    return q


def bench_kinematics(model):
    q = model.poses['paper_example']
    l = kin.strut_lengths(model, q)
    step = np.array([2e-4, -1e-4, 1e-4, 1e-4, -2e-4, 1e-4])   # one 1 kHz servo cycle at 0.2 m/s
    per_call('strut_lengths (one pose)', lambda: kin.strut_lengths(model, q), 10)
    per_call('inverse_jacobian (one pose)', lambda: kin.inverse_jacobian(model, q), 15)
    per_call('forward_kinematics, warm start (previous servo cycle)',
             lambda: kin.forward_kinematics(model, l, q + step), 40)
    per_call("forward_kinematics from the paper's guess (Table III)",
             lambda: kin.forward_kinematics(model, l, model.poses['paper_fk_guess']))
    per_call('strut_motion (one state)',
             lambda: kin.strut_motion(model, q, np.full(6, 0.1), np.full(6, 0.5)))
    Q = poses(model, 100_000)
    L = kin.strut_lengths(model, Q)
    throughput('strut_lengths batch', lambda: kin.strut_lengths(model, Q), len(Q), 3e6)
    throughput('inverse_jacobian batch', lambda: kin.inverse_jacobian(model, Q), len(Q))
    throughput('forward_kinematics batch (warm, 1e-3 off)',
               lambda: kin.forward_kinematics(model, L, Q + 1e-3), len(Q), 1e5)


def bench_dynamics(model):
    from hexapod_control import dynamics as dyn
    q = model.poses['paper_example']
    qd, qdd = np.full(6, 0.05), np.full(6, 0.3)
    frictionless = dyn.inverse_dynamics.__module__ and model
    per_call('inverse_dynamics (one state, friction off)',
             lambda: dyn.inverse_dynamics(model, q, qd, qdd, friction=False), 100)
    per_call('inverse_dynamics (one state, friction on)',
             lambda: dyn.inverse_dynamics(model, q, qd, qdd, friction=True))
    per_call('mass_matrix (one pose)', lambda: dyn.mass_matrix(model, q))
    n = 20_000
    Q = poses(model, n, seed=1)
    rng = np.random.default_rng(2)
    Qd, Qdd = rng.uniform(-0.1, 0.1, (n, 6)), rng.uniform(-1, 1, (n, 6))
    throughput('inverse_dynamics batch (friction off)',
               lambda: dyn.inverse_dynamics(frictionless, Q, Qd, Qdd, friction=False), n, 2e5)
    throughput('inverse_dynamics batch (friction on)',
               lambda: dyn.inverse_dynamics(model, Q, Qd, Qdd, friction=True), n)
    throughput('mass_matrix batch', lambda: dyn.mass_matrix(model, Q), n)


def bench_plant(model):
    from hexapod_control import plant
    q = model.home_pose
    tau = np.zeros(6)
    per_call('forward_dynamics (one state)', lambda: plant.forward_dynamics(model, q, np.zeros(6), tau))
    s = plant.PlantState(t=0.0, q=q.copy(), qd=np.zeros(6), i=np.zeros(6))
    v = np.full(6, 1.0)
    number = 2000
    us = min(timeit.repeat(lambda: plant.step(model, s, v, 1e-3), number=number, repeat=5)) / number * 1e6
    ROWS.append(('plant step (RK4 reference, dt = 1 ms)', f'{us:10.2f} µs/call', None, None))
    ROWS.append(('plant real-time factor at 1 kHz (RK4)', f'{1000.0 / us:10.1f} ×', None, None))
    # the fast plant (plant_node's default integrator) stepping along the circle at
    # 0.2 m/s under its feedforward held per step: the mean over 2000 steps, window
    # refreshes (coefficients, exponential) included
    from hexapod_control import drives
    from hexapod_control import trajectory as tr
    c, dt = tr.circle_path(), 1e-3
    tk = np.arange(1.0, 3.0, dt)
    V = list(drives.trajectory_feedforward(model, c, tk + dt / 2, friction=False)[0])
    q0, qd0, _ = c.sample(1.0)
    s0 = plant.PlantState(1.0, q0, qd0, drives.trajectory_feedforward(model, c, 1.0, friction=False)[1])
    fp = plant.FrozenPlant(model, s0, dt)

    def along_circle():
        fp.reset(s0)
        for vk in V:
            fp.step(vk)

    us = min(timeit.repeat(along_circle, number=1, repeat=5)) / len(V) * 1e6
    ROWS.append((f'plant step (FrozenPlant, {fp.refresh * dt * 1e3:g} ms window, dt = 1 ms, circle)',
                 f'{us:10.2f} µs/call', '≤ 50 µs (20× real time at 1 kHz)', us <= 50))
    ROWS.append(('plant real-time factor at 1 kHz (FrozenPlant)', f'{1000.0 / us:10.1f} ×', '≥ 20 ×',
                 1000.0 / us >= 20))
    n = 20_000
    Q = poses(model, n, seed=3)
    throughput('forward_dynamics batch',
               lambda: plant.forward_dynamics(model, Q, np.zeros((n, 6)), np.zeros((n, 6))), n)


def bench_control(model):
    """The servo law of feedforward_node's cycle (after the inverse dynamics)."""
    from hexapod_control import control
    gains = (1.7e7, 3.4e4, 3.4e8, 2000.0)
    servo = control.JointServo(model, *gains, 1e-3)
    rng = np.random.default_rng(4)
    l = 3.0 + 0.05 * rng.standard_normal(6)
    ff, ls, lds, ld = (rng.standard_normal(6) * 1e3, l + 1e-5, rng.standard_normal(6) * 0.1,
                       rng.standard_normal(6) * 0.1)
    per_call('JointServo.step (six struts, PD+I -> voltages)',
             lambda: servo.step(ff, ls, lds, l, ld), 20)
    n = 20_000
    F, LS, LDS, L, LD = (np.broadcast_to(a, (n, 6)).copy() for a in (ff, ls, lds, l, ld))
    integ = np.zeros((n, 6))
    throughput('servo_voltages batch (independent loops)',
               lambda: control.servo_voltages(model, gains, 1e-3, F, LS, LDS, L, LD, integ), n)


def bench_gcode(model):
    """The G-code interpreter on 10,000-line programs (short lines, small arcs)."""
    from hexapod_control import gcode, toolpath
    setup = toolpath.load_setup()
    n = 10_000
    lines = '\n'.join(f'X{i * 0.01:.3f} Y{(i % 7) * 0.1:.3f}' for i in range(1, n + 1))
    lines = f'G21 G90 G64 P0.01 G1 F1200\n{lines}\nM2\n'
    arcs = '\n'.join(f'G3 X{2 * i + 2:d} Y0 I1 J0' if i % 2 == 0 else f'G2 X{2 * i + 2:d} Y0 R1'
                     for i in range(n))
    arcs = f'G21 G90 G1 F1200 X0 Y0 Z0\n{arcs}\nM2\n'
    start = (np.zeros(3), np.eye(3))
    throughput('gcode.parse, 10,000 G1 lines (lines/s)',
               lambda: gcode.parse(lines, setup, *start), n, 2e4, repeat=5)
    throughput('gcode.parse, 10,000 G2/G3 lines, I J and R (lines/s)',
               lambda: gcode.parse(arcs, setup, *start), n, repeat=5)


def bench_drivecheck(model):
    """The drive check of a 60 s program sampled at 1 kHz (issue 13 §4)."""
    from hexapod_control import drivecheck as dc
    from hexapod_control import trajectory as tr
    dt, T = 1e-3, 60.0
    c = tr.circle_path(turns=T * tr.CIRCLE_FEED / (2 * np.pi * tr.CIRCLE_RADIUS))
    t = np.arange(0.0, T, dt)
    q, qd, qdd = c.sample(t)
    n = len(t)
    throughput('time_scaling, 60 s circle at 1 kHz (dt: L di/dt)',
               lambda: dc.time_scaling(model, q, qd, qdd, dt=dt), n, n / 1.0)
    # three times the feed: most samples need stretching (the root search runs)
    f = 3.0
    throughput('time_scaling, the same at 3x feed (88 % of samples stretched)',
               lambda: dc.time_scaling(model, q, f * qd, f * f * qdd, dt=dt / f), n, n / 1.0)
    terms = dc.drive_terms(model, q, f * qd, f * f * qdd, dt=dt / f)
    throughput('  of which the scaling law solve (DriveTerms.scaling)', lambda: terms.scaling(0.9), n)
    throughput('drive_report, 60 s circle at 1 kHz (dt)',
               lambda: dc.drive_report(model, q, qd, qdd, dt=dt), n)
    m = 6000
    throughput('time_scaling with friction (6 s of it)',
               lambda: dc.time_scaling(model, q[:m], qd[:m], qdd[:m], dt=dt, friction=True), m)


def _contour_program(n):
    """Program of n small G1 segments (≈ 0.05 mm) along a 7-lobed contour of ≈ 30 mm
    radius, G64 P0.01 mm: a CAM-like part program.
    """
    from hexapod_control.toolpath import Blend, Line, Source
    ph = np.linspace(0.0, 2 * np.pi * n / 4000.0, n + 1)
    r = 0.03 + 0.005 * np.sin(7 * ph)
    P = np.stack((r * np.cos(ph), r * np.sin(ph), 0.002 * np.sin(3 * ph)), -1)
    eye = np.eye(3)
    return [Line(P[i], P[i + 1], eye, eye, 0.1, blend=Blend(1e-5), source=Source(i + 1))
            for i in range(n)]


def bench_motion(model):
    """The motion planner: a 10,000-line program, and one servo tick."""
    from hexapod_control import motion as mo
    from hexapod_control.toolpath import load_setup
    setup = load_setup()
    blocks = _contour_program(10_000)
    lim = mo.MotionLimits()
    wall, cpu = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = mo.plan_program(model, setup, blocks, lim, 1e-3)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    ROWS.append(('plan_program, 10,000 G1 lines (wall)', f'{min(wall):10.2f} s', '≤ 2 s', min(wall) <= 2.0))
    ROWS.append(('plan_program, 10,000 G1 lines (CPU)', f'{min(cpu):10.2f} s', None, None))
    ROWS.append(('  that plan: duration / length / judge rounds',
                 f'{plan.duration:.1f} s / {plan.length * 1e3:.0f} mm / {plan.iterations}', None, None))
    ex = mo.Execution(plan, 1e-3)
    n = min(20_000, int(plan.duration / 1e-3) - 10)
    per = []
    for _ in range(n):
        t0 = time.perf_counter()
        ex.step(1e-3)
        per.append(time.perf_counter() - t0)
    per = np.array(per) * 1e6
    ROWS.append(('Execution.step (one 1 ms servo tick), median', f'{np.median(per):10.2f} µs/call', '≤ 50 µs',
                 float(np.median(per)) <= 50))
    ROWS.append(('Execution.step, 99th percentile / max',
                 f'{np.percentile(per, 99):.1f} / {per.max():.0f} µs', None, None))


SECTIONS = {'kinematics': bench_kinematics, 'dynamics': bench_dynamics, 'plant': bench_plant,
            'control': bench_control, 'gcode': bench_gcode, 'drivecheck': bench_drivecheck,
            'motion': bench_motion}


def main(argv=None):
    names = (argv if argv is not None else sys.argv[1:]) or list(SECTIONS)
    model = load_model()
    for name in names:
        try:
            SECTIONS[name](model)
        except ImportError as e:
            ROWS.append((f'{name}: not available ({e})', '', None, None))
    w = max(len(r[0]) for r in ROWS)
    print(f'{"benchmark":{w}s}  {"result":>36s}  target')
    for label, res, target, ok in ROWS:
        mark = '' if ok is None else ('  ok' if ok else '  MISSED')
        print(f'{label:{w}s}  {res:>36s}  {target or ""}{mark}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
