"""``bringup``: the simulated machine in one command, without ``ros2 launch``.

    bringup                                    # plant_node, ik_node, fk_node, feedforward_node, real time
    bringup --mode lockstep                    # deterministic: the plant publishes /clock
    bringup --namespace /cell1 --rate 500 --friction true --machine-file my_machine.yaml
    bringup --controller                       # without plant_node (controller.launch.py's graph)
    bringup --composed                         # the nodes in one process (the composed executable)

Starts the graph of ``launch/sim.launch.py`` (hexapod_control.tools.graph:
the same nodes, params files and per-mode parameters; ``--mode``,
``--namespace``, ``--machine-file``, ``--rate``, ``--friction`` are its
launch arguments), one process per node — the installed executables, as
``ros2 run hexapod_control <node>`` runs them — or, ``--composed``, all in
one process (``ros2 run hexapod_control composed``).  ik_node starts at the
machine's measured pose (real time, ``--controller``: it waits for fk_node's
pose_estimate) or at its start_pose (the lockstep simulation).  Every line a node prints is
shown prefixed with its name (``[plant_node] ...``) and kept in
``<ROS_LOG_DIR or ~/.ros/log>/bringup-<time>-<pid>/<node>.log``.  Ctrl-C
(or SIGTERM) stops them all, in reverse order; a node that dies stops the
rest.  Exit status: 0 when every node stopped with 0; 1 when one died or
stopped with another status; 2 for a bad argument.

Then, in a second terminal: ``target 20 300 0 mm --wait`` and ``monitor``
(with ``--ros-args -r __ns:=/cell1`` for a namespace; in lockstep also
``-p use_sim_time:=true``).
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import sys
import time

from . import graph

__all__ = ['make_parser', 'main']


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='bringup', description='Start the simulated machine (plant_node, ik_node, fk_node, '
        'feedforward_node), one process per node, as launch/sim.launch.py does; Ctrl-C stops all.')
    graph.add_arguments(p, composed=True)
    p.add_argument('--controller', action='store_true',
                   help='without plant_node (the graph of controller.launch.py)')
    p.add_argument('--log-dir', default=None, help='where the node logs go (default: '
                   '$ROS_LOG_DIR or ~/.ros/log, in bringup-<time>-<pid>/)')
    return p


def _log_dir(arg) -> Path:
    if arg:
        return Path(arg)
    base = os.environ.get('ROS_LOG_DIR') or os.path.join(
        os.environ.get('ROS_HOME') or os.path.expanduser('~/.ros'), 'log')
    return Path(base) / f'bringup-{time.strftime("%Y-%m-%d-%H-%M-%S")}-{os.getpid()}'


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    from ._procs import ChildDied, ProcessGroup, executable
    try:
        specs = graph.nodes(**graph.values_of(args), plant=not args.controller)
    except graph.GraphError as e:
        print(f'bringup: {e}', file=sys.stderr)
        return 2
    composed = args.composed == 'true'
    missing = [e for e in (['composed'] if composed else [s.executable for s in specs])
               if not executable(e).is_file()]
    if missing:
        print(f'bringup: not installed: {", ".join(missing)} (run scripts/setup.sh, or colcon '
              'build and source install/setup.bash)', file=sys.stderr)
        return 1
    log_dir = _log_dir(args.log_dir)
    print(f'[bringup] {args.mode} graph: {", ".join(s.executable for s in specs)}'
          f'{" composed in one process" if composed else ""}'
          f'{" in " + specs[0].namespace if specs[0].namespace else ""}; '
          f'{graph.friction_summary(specs)}; ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}; '
          f'logs in {log_dir}; Ctrl-C stops all', flush=True)

    stop = {'signal': None}

    def on_signal(signum, frame):
        stop['signal'] = signum
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs = ProcessGroup(log_dir, echo=sys.stdout)
    died = None
    try:
        if composed:
            procs.start('composed', [], args=graph.options(graph.values_of(args))
                        + (['--controller'] if args.controller else []))
        else:
            for s in specs:
                procs.start(s.executable, s.ros_args())
        while stop['signal'] is None:
            try:
                procs.check()
            except ChildDied as e:
                died = str(e).split(';')[0]
                break
            time.sleep(0.1)
    finally:
        codes = procs.stop_all()
        for s, h in previous.items():
            signal.signal(s, h)
    text = ', '.join(f'{k} {v}' for k, v in codes.items())
    if died:
        print(f'[bringup] {died}: stopped the others ({text})', file=sys.stderr, flush=True)
        return 1
    bad = {k: v for k, v in codes.items() if v != 0}
    print(f'[bringup] stopped ({text})', file=sys.stderr if bad else sys.stdout, flush=True)
    return 1 if bad else 0


if __name__ == '__main__':
    raise SystemExit(main())
