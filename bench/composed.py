#!/usr/bin/env python3
"""Four processes or one: the loop's CPU per cycle and the lockstep speed.

    source scripts/env.sh && python bench/composed.py               # 10 s per case
    python bench/composed.py --duration 20 --rates 1000 500
    python bench/composed.py --env sync:RMW_FASTRTPS_PUBLICATION_MODE=SYNCHRONOUS

The graph of ``bringup`` (hexapod_control.tools.graph: the shipped params
files) started two ways, one after the other in the same run: the four
installed node executables as four processes, and the ``composed``
executable (the same nodes in one process, one executor).  No monitor node,
no recorder: the measuring process subscribes to nothing on the loop's
critical path.

* real time (``--mode realtime``, ``--rates``, normal scheduling): the machine
  holds its pose after the start-up (the loop's per-cycle work is the same as
  while it moves: every node runs its cycle every period); over the window,
  from plant_node's /diagnostics counters: steps per second, late cycles (%),
  and the CPU of the graph's processes (utime + stime, /proc) per plant step;
* lockstep (``--mode lockstep`` at 1 kHz): the loop runs as fast as its four
  hops allow; simulated seconds per wall second (from /clock; this process
  reads it best effort, one delivery more) and the CPU per tick.

Numbers, not a test: they move with the host's load; compare the two rows of
one run.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
LIB = ROOT / 'install' / 'hexapod_control' / 'lib' / 'hexapod_control'


def cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')   # utime + stime


def start(variant: str, mode: str, rate: int, log_dir: Path, env: dict):
    from hexapod_control.tools import graph
    if variant == 'composed':
        cmds = [('composed', [str(LIB / 'composed'), '--mode', mode, '--rate', str(rate)])]
    else:
        cmds = [(s.executable, [str(LIB / s.executable), '--ros-args', *s.ros_args()])
                for s in graph.nodes(mode, rate=str(rate))]
    procs = []
    for name, argv in cmds:
        log = open(log_dir / f'{variant}-{mode}-{rate}-{name}.log', 'wb')
        procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True,
                                      env={**os.environ, **env}))
    return procs


def stop(procs) -> None:
    import signal
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


class Watch:
    """/clock (sim seconds) and plant_node's /diagnostics values, from one node."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self.rclpy = rclpy
        self.node = rclpy.create_node(f'bench_composed_{os.getpid()}')
        self.sim = None
        self.plant = {}
        self.node.create_subscription(
            Clock, '/clock', self._clock,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._diag, 50)

    def _clock(self, m):
        self.sim = m.clock.sec + m.clock.nanosec * 1e-9

    def _diag(self, m):
        for st in m.status:
            if st.name.endswith('plant_node'):
                self.plant = {kv.key: kv.value for kv in st.values}
                self.plant['_t'] = time.monotonic()

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)

    def fresh_plant(self, timeout: float = 5.0) -> dict:
        t = time.monotonic()
        while self.plant.get('_t', 0.0) <= t and time.monotonic() < t + timeout:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)
        return dict(self.plant)


def measure(watch: Watch, variant: str, mode: str, rate: int, duration: float,
            log_dir: Path, env: dict, label: str) -> str:
    procs = start(variant, mode, rate, log_dir, env)
    variant = f'{variant} {label}'.strip()
    try:
        watch.sim, watch.plant = None, {}
        watch.spin(8.0)                         # start-up, the brakes released
        if any(p.poll() is not None for p in procs):
            return f'{variant:>22}: a process ended at start-up (logs: {log_dir})'
        p0, s0, c0, w0 = watch.fresh_plant(), watch.sim, sum(map(cpu_seconds, (
            p.pid for p in procs))), time.monotonic()
        watch.spin(duration)
        p1, s1, c1, w1 = watch.fresh_plant(), watch.sim, sum(map(cpu_seconds, (
            p.pid for p in procs))), time.monotonic()
    finally:
        stop(procs)
    wall = w1 - w0
    cpu = c1 - c0
    if mode == 'lockstep':
        if s0 is None or s1 is None:
            return f'{variant:>22}: no /clock'
        ticks = (s1 - s0) * rate
        return (f'{variant:>22}  {(s1 - s0) / wall:8.3f}x real time  {ticks / wall:7.0f} ticks/s  '
                f'{1e6 * cpu / max(ticks, 1):7.0f} µs CPU per tick  ({100 * cpu / wall:.0f} % of a core)')
    steps = int(p1.get('steps', 0)) - int(p0.get('steps', 0))
    late = int(p1.get('late_cycles', 0)) - int(p0.get('late_cycles', 0))
    stopped = p1.get('stop', '')
    if steps <= 0:
        return f'{variant:>22}: no plant step in the window (stopped: {stopped or "?"})'
    return (f'{variant:>22}  {steps / wall:8.0f} steps/s  {100 * late / max(steps, 1):6.2f} % late  '
            f'{1e6 * cpu / max(steps, 1):7.0f} µs CPU per cycle  ({100 * cpu / wall:.0f} % of a core)'
            + (f'  STOPPED: {stopped}' if stopped else ''))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='s per case (default 10)')
    ap.add_argument('--rates', type=int, nargs='+', default=[1000, 500],
                    help='real-time servo rates [Hz] (default 1000 500)')
    ap.add_argument('--no-lockstep', action='store_true', help='real time only')
    ap.add_argument('--env', action='append', default=[], metavar='LABEL:NAME=VALUE[,NAME=VALUE]',
                    help='also run both variants with these environment variables (e.g. '
                         "'sync:RMW_FASTRTPS_PUBLICATION_MODE=SYNCHRONOUS'); repeatable")
    args = ap.parse_args(argv)
    envs = [('', {})]
    for text in args.env:
        label, _, pairs = text.partition(':')
        try:
            envs.append((label, dict(kv.split('=', 1) for kv in pairs.split(','))))
        except ValueError:
            ap.error(f'--env {text!r}: LABEL:NAME=VALUE[,NAME=VALUE]')
    for exe in ('composed', 'plant_node'):
        if not (LIB / exe).is_file():
            print(f'bench/composed.py: {LIB / exe} missing: run scripts/setup.sh', file=sys.stderr)
            return 1
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 80))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    log_dir = Path(tempfile.mkdtemp(prefix='hexapod_bench_composed_'))
    os.environ.setdefault('ROS_LOG_DIR', str(log_dir))
    import rclpy
    rclpy.init()
    watch = Watch()
    print(f'four processes or one ({os.cpu_count()} cores, normal scheduling, '
          f'{args.duration:g} s per case, logs: {log_dir})')
    try:
        cases = [('realtime', r) for r in args.rates]
        if not args.no_lockstep:
            cases.append(('lockstep', 1000))
        for mode, rate in cases:
            print(f'\n{mode} {rate} Hz', flush=True)
            for label, env in envs:
                for variant in ('four', 'composed'):
                    print('  ' + measure(watch, variant, mode, rate, args.duration, log_dir,
                                         env, label), flush=True)
    finally:
        watch.node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
