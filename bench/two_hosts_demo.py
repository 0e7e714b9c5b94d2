#!/usr/bin/env python3
"""The lockstep demo on one host and across two hosts: the same summary.

    source scripts/env.sh && python bench/two_hosts_demo.py      # as root (network namespaces)
    python bench/two_hosts_demo.py --circle-fraction 0.25 --runs feedforward

Runs ``python -m hexapod_control.tools.demo`` twice in the lockstep mode
(the quarter circle by default, ``--quick``): every node on this host, then
plant_node on the ``drives`` host and ik_node, fk_node, feedforward_node on
the ``controller`` host (hexapod_control.tools.hosts: network namespaces
joined by a veth link, DDS over UDPv4 only; the demo and its recorder in the
root namespace, on a leg to each), with ``--exec-prefix``.  Prints the
contour and tracking errors of each run side by side and whether they are
identical: the lockstep loop is deterministic whatever carries its
messages.  test/nodes/test_two_hosts.py checks the same on a shorter arc
(the quarter circle takes ~150 s for both runs on a 2-core machine).
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import random
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hexapod_control.tools import hosts as hostlib  # noqa: E402

KEYS = ('contour_error_um', 'tracking_error_um', 'orientation_error_arcsec')


def run_demo(out: Path, fraction: float, runs: str, prefix=()) -> tuple:
    # one host: this environment as it is (shared memory between the nodes); two: hosts.ENV
    env = {**os.environ, **(hostlib.ENV if prefix else {}), 'MPLCONFIGDIR': str(out / 'mpl')}
    t = time.monotonic()
    r = subprocess.run([sys.executable, '-m', 'hexapod_control.tools.demo', '--circle-fraction',
                        str(fraction), '--runs', runs, '--no-plots', '--no-setup', '-q', '--out',
                        str(out), *prefix], env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f'demo failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}')
    return json.loads((out / 'summary.json').read_text()), time.monotonic() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--circle-fraction', type=float, default=0.25)
    ap.add_argument('--runs', default='feedforward', help="the demo's --runs")
    args = ap.parse_args(argv)
    why = hostlib.unavailable()
    if why:
        print(f'two hosts: {why}', file=sys.stderr)
        return 1
    os.environ.setdefault('ROS_DOMAIN_ID', os.environ.get('HEXAPOD_BENCH_DOMAIN_ID',
                                                          str(random.randint(1, 101))))
    tmp = Path(tempfile.mkdtemp(prefix='hexapod_two_hosts_'))
    with hostlib.Hosts('m') as h:
        one, t_one = run_demo(tmp / 'one', args.circle_fraction, args.runs)
        two, t_two = run_demo(tmp / 'two', args.circle_fraction, args.runs, h.demo_args())
    print(f'lockstep demo, circle fraction {args.circle_fraction:g}, {os.cpu_count()} cores '
          f'(results: {tmp}); one host {t_one:.0f} s, two hosts {t_two:.0f} s')
    same = True
    for run in args.runs.split(','):
        for k in KEYS:
            a, b = one['runs'][run][k], two['runs'][run][k]
            same &= a == b
            print(f'  {run:12s} {k:26s} RMS / max  one host {a["rms"]:.6g} / {a["max"]:.6g}   '
                  f'two hosts {b["rms"]:.6g} / {b["max"]:.6g}   {"identical" if a == b else "DIFFER"}')
    print('identical' if same else 'DIFFERENT')
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
