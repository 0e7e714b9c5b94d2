#!/usr/bin/env python3
"""How long a node takes to start: from the process's start to its ``ready`` line.

    source scripts/env.sh && python bench/startup.py                  # 5 warm starts of each node
    python bench/startup.py --runs 10 --nodes plant_node ik_node

Each of the four installed executables is started alone, as ``ros2 run``
starts it (its shipped params file, real time, a fresh DDS domain with
LOCALHOST discovery, logs in a temp dir), and the time until it logs
``ready`` is taken on the wall clock; then it is stopped with SIGINT.

* warm: the usual case, Python's bytecode caches (``__pycache__``) and the
  page cache filled by the runs before (the first run is not counted);
* cold: no bytecode cache at all — an empty ``PYTHONPYCACHEPREFIX`` for
  every run, so that Python compiles every module it imports (numpy and
  rclpy included: worse than a fresh install, whose pip-installed packages
  come compiled); the files themselves may still be in the page cache
  (dropping that is the machine's business, not a benchmark's).

Numbers, not a test: they depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import random
import selectors
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
LIB = ROOT / 'install' / 'hexapod_control' / 'lib' / 'hexapod_control'
SHARE = ROOT / 'install' / 'hexapod_control' / 'share' / 'hexapod_control'
NODES = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node')


def time_to_ready(exe: str, env: dict, timeout: float = 60.0) -> float:
    """Seconds from the start of ``exe`` to its first log line with ']: ready'."""
    cmd = [str(LIB / exe), '--ros-args', '--params-file', str(SHARE / 'config' / f'{exe}.yaml')]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                         start_new_session=True)
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    buf, t_ready = b'', None
    try:
        while t_ready is None and time.monotonic() - t0 < timeout:
            if not sel.select(timeout=0.5):
                if p.poll() is not None:
                    break
                continue
            chunk = os.read(p.stdout.fileno(), 65536)
            if not chunk:
                break
            buf += chunk
            if b']: ready' in buf:
                t_ready = time.monotonic() - t0
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        sel.close()
        p.stdout.close()
    if t_ready is None:
        raise RuntimeError(f'{exe} not ready within {timeout} s: {buf.decode(errors="replace")[-2000:]}')
    return t_ready


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', type=int, default=5, help='starts per node and kind')
    ap.add_argument('--nodes', nargs='+', default=list(NODES), choices=NODES)
    args = ap.parse_args(argv)
    for n in args.nodes:
        if not (LIB / n).is_file():
            print(f'{LIB / n} missing: run scripts/setup.sh (make setup) first', file=sys.stderr)
            return 1
    tmp = Path(tempfile.mkdtemp(prefix='hexapod_startup_'))
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = os.environ.get('HEXAPOD_BENCH_DOMAIN_ID', str(random.randint(1, 101)))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(tmp / 'ros_log')
    rows = []
    for n in args.nodes:
        time_to_ready(n, env)                                   # fills the caches
        warm = [time_to_ready(n, env) for _ in range(args.runs)]
        cold = []
        for k in range(args.runs):
            cenv = dict(env, PYTHONPYCACHEPREFIX=str(tmp / f'pycache-{n}-{k}'))
            cold.append(time_to_ready(n, cenv))
        rows.append((n, warm, cold))
    print(f'\nstart-up to the "ready" line, {args.runs} starts each, {os.cpu_count()} cores, '
          f'load average {os.getloadavg()[0]:.1f} (logs: {tmp})')
    print(f'{"node":18s} {"warm median / max":>20s} {"cold (no bytecode) median / max":>34s}')
    for n, warm, cold in rows:
        print(f'{n:18s} {np.median(warm):9.2f} / {max(warm):5.2f} s {np.median(cold):21.2f} / '
              f'{max(cold):5.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
