"""composed: the simulated machine's nodes in one process.

    ros2 run hexapod_control composed                       # the four nodes, real time
    ros2 run hexapod_control composed --mode lockstep --rate 500
    ros2 run hexapod_control composed --controller          # ik_node, fk_node, feedforward_node
    ros2 launch hexapod_control sim.launch.py composed:=true

The graph of :mod:`hexapod_control.tools.graph` (``--mode``,
``--namespace``, ``--machine-file``, ``--rate``, ``--friction`` as
sim.launch.py's arguments; ``--controller``: without plant_node): the same
nodes with the same names, params files and parameters, connected by the
same topics, built in one rclpy context and spun by one EventsExecutor
(:func:`hexapod_control.nodes.runner.run_nodes`).  What it saves is the
per-process cost of the loop: wake-ups of four processes and their DDS
threads per cycle; what it costs is one interpreter for all the loop's
Python, so a cycle's callbacks run one after the other on one core.  Ctrl-C
or SIGTERM stops every node between two callbacks (each logs ``stopping``).
``--ros-args`` after the options apply to every node, after its params file
(``-p name:=value`` sets it in each node that has that parameter,
``--log-level``); the scheduling parameters (``realtime_priority``,
``cpu_affinity``) are the process's.
Exit status as each node's: 0; 2 for a bad option or a refused parameter or
machine file; 1 when the executor failed persistently.
"""
from __future__ import annotations

import argparse
import sys
from typing import List, Optional, Sequence

from . import graph
from ..nodes.runner import run_nodes

__all__ = ['make_parser', 'main']


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='composed', description='The simulated machine (plant_node, ik_node, fk_node, '
        'feedforward_node) in one process: the graph of sim.launch.py, one executor.')
    graph.add_arguments(p)
    p.add_argument('--controller', action='store_true',
                   help='without plant_node (the graph of controller.launch.py)')
    return p


def _node_classes():
    from ..nodes.feedforward_node import FeedforwardNode
    from ..nodes.fk_node import FkNode
    from ..nodes.ik_node import IkNode
    from ..nodes.plant_node import PlantNode
    return {c.NODE_NAME: c for c in (PlantNode, IkNode, FkNode, FeedforwardNode)}


def main(args: Optional[Sequence[str]] = None) -> int:
    argv: List[str] = list(sys.argv if args is None else args)
    own, ros = argv[1:], []
    if '--ros-args' in own:
        i = own.index('--ros-args')
        own, ros = own[:i], own[i:]
    opts = make_parser().parse_args(own)         # exits 2 on a bad option
    try:
        specs = graph.nodes(opts.mode, opts.namespace, opts.machine_file, opts.rate,
                            opts.friction, plant=not opts.controller)
    except graph.GraphError as e:
        print(f'composed: {e}', file=sys.stderr)
        return 2
    classes = _node_classes()
    # the user's --ros-args go to every node after its own (params file, graph
    # parameters): a node's arguments override the process's global ones, so
    # only there does ``-p name:=value`` win over the params files
    user = [a for a in ros if a not in ('--ros-args', '--')]

    def factory(spec):
        def make():
            return classes[spec.executable](cli_args=['--ros-args', *spec.ros_args(), *user])
        make.NODE_NAME = spec.executable
        return make
    return run_nodes([factory(s) for s in specs], [argv[0], *ros], name='composed')


if __name__ == '__main__':
    raise SystemExit(main())
