"""composed: the simulated machine's nodes in one process.

    ros2 run hexapod_control composed                       # the four nodes, real time
    ros2 run hexapod_control composed --mode lockstep --rate 500
    ros2 run hexapod_control composed --controller          # ik_node, fk_node, feedforward_node
    ros2 launch hexapod_control sim.launch.py composed:=true
    composed --node plant_node --ros-args -p mode:=lockstep -- --node ik_node --ros-args ...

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
With ``--node NAME [--ros-args ...]`` sections instead (the first argument
``--node``), each node gets exactly its own arguments and nothing from the
graph: what a launcher that sets each node's parameters and remaps gives
(the demo's ``--composed``).
Exit status as each node's: 0; 2 for a bad option or a refused parameter or
machine file; 1 when the executor failed persistently.
"""
from __future__ import annotations

import argparse
import sys
from typing import List, Optional, Sequence, Tuple

from . import graph
from ..nodes.runner import run_nodes

__all__ = ['make_parser', 'split_nodes', 'main']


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


def split_nodes(words: Sequence[str]) -> List[Tuple[str, List[str]]]:
    """``--node NAME [--ros-args ARGS... [--]] --node NAME ...`` -> [(NAME,
    ARGS)]; ValueError for anything before the first ``--node``, an unknown
    or repeated NAME.
    """
    out: List[Tuple[str, List[str]]] = []
    i = 0
    while i < len(words):
        if words[i] != '--node' or i + 1 >= len(words) or words[i + 1] not in graph.SIM_NODES:
            raise ValueError(f'expected --node followed by one of {", ".join(graph.SIM_NODES)} '
                             f'at {" ".join(words[i:i + 2])!r}')
        name, i = words[i + 1], i + 2
        if any(n == name for n, _ in out):
            raise ValueError(f'--node {name} given twice')
        args: List[str] = []
        while i < len(words) and words[i] != '--node':
            if words[i] not in ('--ros-args', '--'):
                args.append(words[i])
            i += 1
        out.append((name, args))
    return out


def main(args: Optional[Sequence[str]] = None) -> int:
    argv: List[str] = list(sys.argv if args is None else args)
    ros: List[str] = []
    if argv[1:2] == ['--node']:
        # each node's own arguments, as a launcher that sets each one's parameters
        # and remaps (the demo) gives them: nothing from the graph
        try:
            nodes = split_nodes(argv[1:])
        except ValueError as e:
            print(f'composed: {e}', file=sys.stderr)
            return 2
    else:
        own = argv[1:]
        if '--ros-args' in own:
            i = own.index('--ros-args')
            own, ros = own[:i], own[i:]
        opts = make_parser().parse_args(own)         # exits 2 on a bad option
        try:
            specs = graph.nodes(**graph.values_of(opts), plant=not opts.controller)
        except graph.GraphError as e:
            print(f'composed: {e}', file=sys.stderr)
            return 2
        # the user's --ros-args go to every node after its own (params file, graph
        # parameters): a node's arguments override the process's global ones, so
        # only there does ``-p name:=value`` win over the params files
        user = [a for a in ros if a not in ('--ros-args', '--')]
        nodes = [(s.executable, [*s.ros_args(), *user]) for s in specs]
    classes = _node_classes()

    def factory(name, node_args):
        def make():
            return classes[name](cli_args=['--ros-args', *node_args])
        make.NODE_NAME = name
        return make
    return run_nodes([factory(n, a) for n, a in nodes], [argv[0], *ros], name='composed')


if __name__ == '__main__':
    raise SystemExit(main())
