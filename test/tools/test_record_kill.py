"""Nothing lost in the record (issue 15 §4): ``record`` killed with SIGKILL
leaves an MCAP file that the mcap reader and rosbags open, with every
message up to the last finished chunk; SIGINT loses nothing.

The writer (``tools._mcap``) keeps the file a valid MCAP at every moment:
each write of a finished chunk is followed by a tail (DataEnd, a Footer
without summary, the magic) that the next write overwrites; the recorder
finishes the open chunk every ``--flush-period`` (0.2 s).  In-process: a
copy of the file taken after every write reads back with exactly the
messages of the finished chunks.  With the installed ``record``: numbered
strut_feedback messages at 500 Hz from a probe; the file read while the
recorder runs (it is valid then too) holds what was published up to a
flush period ago; SIGKILL leaves a contiguous prefix of the stream, never
less than what was already in the file; SIGINT leaves every message.
"""
from contextlib import contextmanager
from pathlib import Path
import signal
import time

import numpy as np
import pytest

from hexapod_control import conversions as cv
from hexapod_control.tools import _mcap
from hexapod_control.tools.record import FLUSH_PERIOD
from ros_helpers import Launcher, Probe, require_install

NAMES = [f'strut_{i}' for i in range(1, 7)]
RATE = 500.0                 # Hz, the probe's stream
TOPIC = '/strut_feedback'


def read_mcap(path):
    """[(seq, stamp_ns)] of the strut_feedback messages in ``path`` by the mcap
    reader (mcap_ros2's decoder) and by rosbags, each; both must open the file.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    with open(path, 'rb') as f:
        by_mcap = [(int(round(m.position[0] * 1e6)), cv.header_stamp_ns(m))
                   for _s, c, _m, m in make_reader(f, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages() if c.topic == TOPIC]
    with AnyReader([Path(path)]) as r:
        conns = [c for c in r.connections if c.topic == TOPIC]
        by_rosbags = []
        for c, _t, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            by_rosbags.append((int(round(m.position[0] * 1e6)),
                               m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec))
    return by_mcap, by_rosbags


def _feedback(seq, stamp_ns):
    """A strut_feedback message numbered ``seq`` (position[0] = seq µm)."""
    pos = np.full(6, 0.9)
    pos[0] = seq * 1e-6
    return cv.joint_state_to_msg(NAMES, pos, np.zeros(6), np.zeros(6), stamp_ns)


# ----------------------------------------------------------- in-process ----

def test_the_file_is_a_valid_mcap_after_every_write(tmp_path):
    """A copy of the file after every message reads back (both readers) with
    exactly the messages of the chunks finished so far — by size or by
    flush() — in order; after close() the file has its summary and every
    message.
    """
    from rclpy.serialization import serialize_message
    from mcap.reader import make_reader
    path = tmp_path / 'w.mcap'
    w = _mcap.McapWriter(str(path), chunk_size=2000)       # a chunk every ~6 messages
    w.add_topic(TOPIC, 'sensor_msgs/msg/JointState')
    finished = 0                                           # messages in finished chunks
    seen_counts = set()
    for i in range(60):
        w.write(TOPIC, serialize_message(_feedback(i, 1_000_000 * i)), 1_000_000 * i)
        if i % 17 == 16:
            w.flush()
        copy = tmp_path / f'copy{i}.mcap'
        copy.write_bytes(path.read_bytes())                # the file as a kill would leave it
        assert copy.read_bytes().endswith(_mcap.TAIL)
        a, b = read_mcap(copy)
        assert a == b and [s for s, _ in a] == list(range(len(a))), (i, a[-3:], b[-3:])
        assert finished <= len(a) <= i + 1
        finished = len(a)
        seen_counts.add(len(a))
    assert 0 < finished < 60 and len(seen_counts) > 5      # chunks finished along the way
    w.close()
    assert not path.read_bytes().endswith(_mcap.TAIL)      # the writer's own footer
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 60
    a, b = read_mcap(path)
    assert a == b and [s for s, _ in a] == list(range(60))


def test_the_tail_is_a_data_end_and_a_footer_without_summary():
    import struct
    t = _mcap.TAIL
    assert len(t) == 13 + 29 + 8 and t.endswith(b'\x89MCAP0\r\n')
    assert struct.unpack('<BQI', t[:13]) == (0x0F, 4, 0)
    assert struct.unpack('<BQQQI', t[13:42]) == (0x02, 20, 0, 0, 0)


# ------------------------------------------------------ the installed tool ----

class _Stream:
    """A probe publishing numbered strut_feedback messages at RATE."""

    def __init__(self, probe):
        self.probe = probe
        self.pub = probe.pub('strut_feedback')
        self.sent = []                      # (seq, stamp_ns, monotonic)

    def run(self, seconds, stop=lambda: False):
        end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < end and not stop():
            now = time.monotonic()
            if now >= nxt:
                seq = len(self.sent)
                stamp = time.time_ns()
                self.pub.publish(_feedback(seq, stamp))
                self.sent.append((seq, stamp, now))
                nxt += 1.0 / RATE
            self.probe.spin_once(0.0005)


@contextmanager
def _recording(path):
    """The installed ``record`` writing strut_feedback to ``path`` and a probe
    streaming to it, matched: yields (record process, stream); stops both.
    """
    require_install('record')
    la = Launcher()
    probe = Probe('record_kill')
    try:
        rec = la.start('record', argv=['-o', str(path), '-q', 'strut_feedback'])
        stream = _Stream(probe)
        try:
            probe.wait_for(lambda: stream.pub.get_subscription_count() >= 1, 60, 'the recorder')
        except TimeoutError:
            pytest.fail(f'the recorder did not subscribe:\n{rec.output()[-2000:]}')
        yield rec, stream
    finally:
        probe.close()
        la.shutdown()


def _snapshot(path):
    """The messages of a copy of the file taken now, while it is being written
    (both readers read the same bytes): [(seq, stamp_ns)].  A copy taken in
    the middle of a write (one system call, µs) may end inside it: taken again.
    """
    copy = path.with_suffix('.snapshot.mcap')
    for attempt in range(3):
        copy.write_bytes(path.read_bytes())
        try:
            a, b = read_mcap(copy)
            break
        except Exception:  # noqa: BLE001 - a torn copy: the readers' own errors
            if attempt == 2:
                raise
            time.sleep(0.01)
    assert a == b and [s for s, _ in a] == list(range(len(a)))
    return a


def _file_holds(path, n):
    """Whether the file (read while being written) holds at least n messages."""
    return path.exists() and path.stat().st_size > 0 and len(_snapshot(path)) >= n


def test_sigkill_leaves_every_message_up_to_the_last_flushed_chunk(tmp_path):
    """While it runs, the file is readable and fills up a flush period behind
    the stream; killed mid-stream, it keeps a contiguous prefix no shorter
    than what was read from it just before; the loss (published before the
    kill, not in the file) is reported.
    """
    path = tmp_path / 'kill.mcap'
    with _recording(path) as (rec, s):
        # 2 s of stream, then keep streaming until the file holds the first
        # second of it: the periodic flush works (the recorder's pace, not ours)
        s.run(2.0)
        s.run(60.0, stop=lambda: _file_holds(path, int(RATE)))
        s.run(0.3)
        held = len(_snapshot(path))
        s.run(0.7)
        n_before = len(s.sent)
        rec.proc.kill()                                     # SIGKILL, mid-stream
        t_kill = time.monotonic()
        assert rec.wait(10) == -signal.SIGKILL
        s.run(0.2)                                          # the stream goes on: no reader
        a, b = read_mcap(path)
    assert a == b, 'the two readers disagree'
    seqs = [q for q, _ in a]
    assert seqs == list(range(len(seqs))), 'not a contiguous prefix of the stream'
    assert held <= len(seqs) <= n_before
    stamps = {q: st for q, st, _ in s.sent}
    assert all(st == stamps[q] for q, st in a)             # the messages themselves, intact
    sent_at = {q: t for q, _, t in s.sent}
    lost = n_before - len(seqs)
    lost_s = t_kill - sent_at[seqs[-1]]
    print(f'SIGKILL: {len(seqs)} of {n_before} messages in the file, {lost} lost '
          f'({lost_s:.3f} s of the stream at {RATE:g} Hz; flush period {FLUSH_PERIOD} s)')


def test_sigint_loses_nothing(tmp_path):
    path = tmp_path / 'int.mcap'
    with _recording(path) as (rec, s):
        s.run(3.0)
        rec.proc.send_signal(signal.SIGINT)                # right after the last message
        rc = rec.wait(60)
        out = rec.output()
    assert rc == 0, out[-2000:]
    a, b = read_mcap(path)
    assert a == b
    assert [q for q, _ in a] == list(range(len(s.sent))), (len(a), len(s.sent))
    assert [st for _, st in a] == [st for _, st, _ in s.sent]
    assert not path.read_bytes().endswith(_mcap.TAIL)      # closed: the summary is there
