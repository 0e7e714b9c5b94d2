"""``record``: record topics of a hexapod_control graph to an MCAP file.

    ros2 run hexapod_control record                       # every topic of the contract -> hexapod_<time>.mcap
    ros2 run hexapod_control record -o run.mcap pose_estimate strut_feedback
    ros2 run hexapod_control record --all --duration 30   # + every other topic on the graph
    ros2 run hexapod_control record --ros-args -r __ns:=/cell1 -p use_sim_time:=true

The file is what rosbag2 (Jazzy's default MCAP storage) writes: profile
``ros2``, ``ros2msg`` schemas, CDR messages (see ``_mcap``), so ``ros2 bag
info/play``, Foxglove and ``rosbags`` read it.  Messages are the wire bytes
of raw subscriptions; log and publish time are the recorder's clock at
reception (sim time with ``use_sim_time``, like rosbag2).

Topics: contract keys (``pose_estimate``, ``feedforward_terms`` = all six
term topics) or topic names; relative names resolve in the node's namespace.
Subscriptions use the contract's reliability and durability (so latched
``motion_status`` is caught) with a deep reader queue (``--queue``), so a
burst is buffered rather than dropped.  ``--all`` subscribes to every other
topic seen on the graph too (re-scanned every second), with the offered
reliability/durability of its publishers.

Stops on SIGINT/SIGTERM, after ``--duration`` seconds, or after
``--max-messages``; the file is then closed properly (summary and index
written, every message received so far in it) and the per-topic counts
printed.  Killed (SIGKILL, a crash, the machine's power): the file is a
valid MCAP at every moment (``_mcap``), so rosbags and the mcap readers open
what it holds — every message up to the last finished chunk.  The open chunk
is finished every ``--flush-period`` s (and at ``--chunk-size`` bytes), so a
kill loses at most that long of messages (and what the reader queues held).  ``--stats FILE`` also writes them
as JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from . import _ros

__all__ = ['Recorder', 'main', 'contract_topics', 'FLUSH_PERIOD', 'CHUNK_SIZE']

FLUSH_PERIOD = 0.2          # s, the open chunk finished at least this often
CHUNK_SIZE = 1 << 20        # bytes (uncompressed), a chunk finished at this size


def contract_topics(contract, selection=None):
    """[(name, type_name, qos_key)] for contract keys / names in ``selection``
    (None: all of the contract's topics, the feedforward terms expanded).
    """
    out = []
    wanted = None if not selection else list(selection)
    by_name = {}
    for key, spec in contract.topics.items():
        if '{' in spec.name:
            for term in contract.terms():
                by_name[contract.name(key, term=term)] = (key, spec.type)
        else:
            by_name[spec.name] = (key, spec.type)
    if wanted is None:
        return [(n, t, k) for n, (k, t) in by_name.items()]
    for w in wanted:
        if w in contract.topics:
            spec = contract.topics[w]
            if '{' in spec.name:
                out += [(contract.name(w, term=term), spec.type, w) for term in contract.terms()]
            else:
                out.append((spec.name, spec.type, w))
        elif w in by_name:
            k, t = by_name[w]
            out.append((w, t, k))
        else:
            out.append((w, None, None))          # a foreign topic: type from the graph
    return out


class Recorder:
    """Raw subscriptions of one node -> :class:`_mcap.McapWriter`."""

    def __init__(self, node, path, contract, selection=None, all_topics=False, queue=2000,
                 flush_period=FLUSH_PERIOD, chunk_size=CHUNK_SIZE):
        from rclpy.clock import Clock, ClockType
        from ._mcap import McapWriter
        self.node = node
        self.c = contract
        self.queue = int(queue)
        self.writer = McapWriter(path, chunk_size=int(chunk_size))
        if flush_period > 0:            # what a kill may lose: the open chunk, this long
            node.create_timer(float(flush_period), self.writer.flush,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.path = path
        self.subs = {}
        self.pending = []          # (name, None, None): waiting for a type on the graph
        self.all_topics = all_topics
        for name, type_name, key in contract_topics(contract, selection):
            if type_name is None:
                self.pending.append(name)
            else:
                self._subscribe(name, type_name, self._qos_for(key))
        if self.pending or all_topics:
            self.scan()
            node.create_timer(1.0, self.scan, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _qos_for(self, key):
        from rclpy.qos import HistoryPolicy, QoSProfile
        q = self.c.qos(key)
        return QoSProfile(reliability=q.reliability, durability=q.durability,
                          history=HistoryPolicy.KEEP_LAST, depth=self.queue)

    def _subscribe(self, name, type_name, qos):
        from ._mcap import message_class, split_type
        msg_type = message_class(*split_type(type_name))
        clock = self.node.get_clock()
        writer = self.writer
        holder = {}

        def cb(data):
            t = clock.now().nanoseconds
            writer.write(holder['topic'], data, t)

        sub = self.node.create_subscription(msg_type, name, cb, qos, raw=True)
        topic = sub.topic_name                     # fully resolved (namespace, remaps)
        if topic in self.subs:
            self.node.destroy_subscription(sub)
            return
        holder['topic'] = topic
        writer.add_topic(topic, type_name)
        self.subs[topic] = sub

    def scan(self):
        """Subscribe to graph topics not yet recorded (pending names, or all with --all)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        ns = self.node.get_namespace().rstrip('/')
        graph = dict(self.node.get_topic_names_and_types())
        want = []
        for name in list(self.pending):
            full = name if name.startswith('/') else f'{ns}/{name}'
            if full in graph:
                want.append(full)
                self.pending.remove(name)
        if self.all_topics:
            want += [n for n in graph if n not in self.subs and n not in want]
        for name in want:
            types = graph.get(name) or []
            if len(types) != 1 or name in self.subs:
                continue
            infos = self.node.get_publishers_info_by_topic(name)
            if not infos:
                continue
            # like rosbag2: reliable/transient_local only if every publisher offers it
            rel = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            dur = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(
                reliability=ReliabilityPolicy.RELIABLE if rel else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if dur else DurabilityPolicy.VOLATILE,
                history=HistoryPolicy.KEEP_LAST, depth=self.queue)
            try:
                self._subscribe(name, types[0], qos)
            except Exception as e:  # noqa: BLE001 - an unknown type must not stop the recording
                self.node.get_logger().warning(f'cannot record {name} ({types[0]}): {e}')

    def matched(self) -> bool:
        """Every subscription whose topic has publishers on the graph is matched
        with all of them (the recording misses nothing they publish from now on).
        """
        if self.pending:
            return False
        for topic, sub in self.subs.items():
            n = self.node.count_publishers(topic)
            if sub.get_publisher_count() < n:
                return False
        return True

    @property
    def counts(self):
        return dict(self.writer.counts)

    def close(self):
        self.writer.close()


def make_parser():
    p = argparse.ArgumentParser(prog='record', description='Record hexapod_control topics to MCAP.')
    p.add_argument('topics', nargs='*', help='contract keys or topic names (default: all of the '
                   "package's topics)")
    p.add_argument('-o', '--output', default=None,
                   help='MCAP file (default hexapod_<YYYYmmdd-HHMMSS>.mcap)')
    p.add_argument('--all', action='store_true', help='also record every other topic on the graph')
    p.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    p.add_argument('--max-messages', type=int, default=None, help='stop after this many messages')
    p.add_argument('--queue', type=int, default=2000, help='reader queue depth per topic')
    p.add_argument('--flush-period', type=float, default=FLUSH_PERIOD,
                   help='finish the open chunk at least this often [s] (default '
                        f'{FLUSH_PERIOD:g}): what a kill can lose; 0: only at --chunk-size')
    p.add_argument('--chunk-size', type=int, default=CHUNK_SIZE,
                   help=f'finish a chunk at this many bytes, uncompressed (default {CHUNK_SIZE})')
    p.add_argument('--drain', type=float, default=5.0,
                   help='on stop, keep taking queued messages for up to this long [s] (default 5)')
    p.add_argument('--stats', default=None, help='write the per-topic counts as JSON to this file')
    p.add_argument('--ready-file', default=None,
                   help='write this file once every recorded topic that has publishers is matched '
                        'with all of them (for a supervisor that must not start before)')
    p.add_argument('--require', nargs='*', default=(), metavar='TOPIC',
                   help='with --ready-file: topics (keys or names) that must have a matched '
                        'publisher first')
    p.add_argument('--quiet', '-q', action='store_true')
    return p


def main(argv=None) -> int:
    args, full = _ros.parse_args(make_parser(), argv)
    from ..contract import load_contract
    out = args.output or time.strftime('hexapod_%Y%m%d-%H%M%S.mcap')
    if os.path.isdir(out):
        out = os.path.join(out, time.strftime('hexapod_%Y%m%d-%H%M%S.mcap'))
    with _ros.ToolContext('record', full) as t:
        try:
            if args.flush_period < 0 or args.chunk_size < 1:
                raise ValueError('--flush-period must be >= 0 and --chunk-size >= 1')
            rec = Recorder(t.node, out, load_contract(), args.topics or None, args.all, args.queue,
                           args.flush_period, args.chunk_size)
        except (ValueError, OSError) as e:
            print(f'record: error: {e}', file=sys.stderr)
            return _ros.EXIT_USAGE
        if not args.quiet:
            print(f'record: {out}: {len(rec.subs)} topics' + (' (+ graph)' if args.all else '')
                  + ('; waiting for ' + ', '.join(rec.pending) if rec.pending else ''), flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        required = [name for name, _t, _k in contract_topics(rec.c, args.require)] \
            if args.require else []
        ns = t.node.get_namespace().rstrip('/')
        required = [n if n.startswith('/') else f'{ns}/{n}' for n in required]
        ready = [args.ready_file is None]

        def check_ready():
            if ready[0]:
                return
            if all(n in rec.subs and rec.subs[n].get_publisher_count() > 0 for n in required) \
                    and rec.matched():
                ready[0] = True
                with open(args.ready_file, 'w', encoding='utf-8') as f:
                    json.dump({'topics': sorted(rec.subs)}, f)
        try:
            def done():
                check_ready()
                if args.max_messages is not None and sum(rec.writer.counts.values()) >= args.max_messages:
                    return True
                return t_end is not None and time.monotonic() >= t_end
            t.spin_until(done, step=0.1)
            # drain: take what the reader queues still hold (a stop request
            # must not lose the messages already delivered to this process)
            t.stopped = False
            last, quiet_since = -1, time.monotonic()
            t_drain = time.monotonic() + args.drain
            while time.monotonic() < t_drain and not t.stopped:    # a 2nd signal: close now
                t.spin_once(0.02)
                n = sum(rec.writer.counts.values())
                if n != last:
                    last, quiet_since = n, time.monotonic()
                elif time.monotonic() - quiet_since > 0.3:
                    break
        finally:
            rec.close()
        counts = rec.counts
        if args.stats:
            with open(args.stats, 'w', encoding='utf-8') as f:
                json.dump({'file': out, 'counts': counts}, f, indent=1, sort_keys=True)
        if not args.quiet:
            total = sum(counts.values())
            print(f'record: wrote {total} messages on {len(counts)} topics to {out}')
            for topic in sorted(counts):
                print(f'  {counts[topic]:>8}  {topic}')
        return _ros.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
