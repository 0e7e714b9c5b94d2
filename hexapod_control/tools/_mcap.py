"""MCAP writing for ROS 2 messages without rosbag2 (private to the tools).

The file layout is the one rosbag2's MCAP storage plugin writes in Jazzy, so
``ros2 bag info/play``, Foxglove and ``rosbags`` read it:

* profile ``ros2``, library ``hexapod_control``;
* one schema per message type, named ``pkg/msg/Type``, encoding ``ros2msg``:
  the type's ``.msg`` text followed by every nested type's text, each after
  a line of 80 ``=`` and a ``MSG: pkg/Type`` line (the ros2msg convention);
* one channel per topic (fully resolved name), message encoding ``cdr``;
* messages are the wire bytes taken by a raw subscription (never
  ``serialize_message`` output, which may carry trailing junk, ROS_NOTES).

A file being written is a valid MCAP at every moment, so a recorder killed
with SIGKILL (or on a crash) leaves one that ``rosbags`` and the mcap readers
open: every write of the mcap writer (the header, a finished chunk, its
message indexes) goes to the file in one system call followed by a tail —
DataEnd, a Footer without summary (readers then scan the data section, as
for a stream) and the closing magic — which the next write overwrites.
:meth:`McapWriter.close` writes the real summary and drops the last tail.
Messages sit in the open chunk until it is finished (``chunk_size``) or
:meth:`McapWriter.flush` finishes it (the recorder does every
``flush_period``): a kill loses those, at most one flush period of messages,
or the file's end when it lands inside the one system call of a write (tens
of µs in a period).

The ``.msg`` files come from ``share/<pkg>/msg/`` of an ament prefix: every
entry of ``AMENT_PREFIX_PATH``, then the prefix that holds the message's
Python package (a venv with the PyPI wheels is such a prefix even when
nothing says so).
"""
from __future__ import annotations

import importlib
import os
import re
import sys
import threading
from typing import Dict, Iterable, List, Optional

__all__ = ['message_definition', 'McapWriter', 'read_back', 'split_type', 'message_class', 'SEPARATOR',
           'TAIL']

SEPARATOR = '=' * 80
_SEQ_RE = re.compile(r'^sequence<([^,>]+)(?:,\s*\d+)?>$')
_ARR_RE = re.compile(r'^(.+)\[\d*\]$')


def split_type(type_name: str):
    """'pkg/msg/Type' or 'pkg/Type' -> ('pkg', 'Type')."""
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f'not a message type name: {type_name!r} (expected pkg/msg/Type)')


def message_class(pkg: str, name: str):
    """The Python class of message ``pkg/msg/name`` (imports ``pkg.msg``)."""
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def _prefixes(pkg: str) -> List[str]:
    out = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    try:
        mod = importlib.import_module(pkg)
        # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py -> <prefix>
        d = os.path.dirname(os.path.abspath(mod.__file__))
        out.append(os.path.abspath(os.path.join(d, '..', '..', '..', '..')))
    except (ImportError, TypeError):
        pass
    out.append(sys.prefix)
    return out


def _msg_text(pkg: str, name: str) -> str:
    for prefix in _prefixes(pkg):
        path = os.path.join(prefix, 'share', pkg, 'msg', name + '.msg')
        if os.path.isfile(path):
            with open(path, encoding='utf-8') as f:
                return f.read()
    raise FileNotFoundError(f'no {pkg}/msg/{name}.msg under share/ of any ament prefix '
                            f'(AMENT_PREFIX_PATH, {sys.prefix})')


def _nested_types(pkg: str, name: str) -> List[str]:
    """'pkg/Type' of each non-primitive field of pkg/msg/name, in field order."""
    out = []
    for t in message_class(pkg, name).get_fields_and_field_types().values():
        m = _SEQ_RE.match(t)
        if m:
            t = m.group(1)
        m = _ARR_RE.match(t)
        if m:
            t = m.group(1)
        if '/' in t:
            out.append(t)
    return out


def message_definition(type_name: str) -> str:
    """The ros2msg schema text of ``type_name`` ('pkg/msg/Type').

    The root's ``.msg`` text, then each nested type once (depth-first, in
    field order), as rosbag2 writes it.
    """
    pkg, name = split_type(type_name)
    parts = [_msg_text(pkg, name).rstrip('\n')]
    seen = set()
    stack = list(reversed(_nested_types(pkg, name)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        dpkg, dname = split_type(dep)
        parts.append(f'{SEPARATOR}\nMSG: {dpkg}/{dname}\n{_msg_text(dpkg, dname).rstrip(chr(10))}')
        stack.extend(reversed(_nested_types(dpkg, dname)))
    return '\n'.join(parts) + '\n'


def _tail() -> bytes:
    """The DataEnd (crc 0) + Footer (no summary: summary_start = summary_offset_start
    = 0, crc 0) + the closing magic: what makes the data written so far a
    complete MCAP file.
    """
    import struct
    data_end = struct.pack('<BQI', 0x0F, 4, 0)
    footer = struct.pack('<BQQQI', 0x02, 20, 0, 0, 0)
    return data_end + footer + b'\x89MCAP0\r\n'


TAIL = _tail()


class _TailedFile:
    """The mcap writer's output stream: each write goes to the file at once
    (one ``os.pwrite``), followed by :data:`TAIL`, which the next write
    overwrites; ``tell`` is the position without the tail.  ``close`` cuts
    the last tail off (the writer's own footer ends the file then).
    """

    def __init__(self, path: str):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        data = bytes(data)
        if data:
            os.pwrite(self._fd, data + TAIL, self._pos)
            self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd is None:
            return
        try:
            os.ftruncate(self._fd, self._pos)
        finally:
            os.close(self._fd)
            self._fd = None


class McapWriter:
    """Thread-safe MCAP writer of CDR messages on ROS 2 topics.

    ``add_topic(topic, type_name)`` registers a channel (and its schema once
    per type); ``write(topic, data, log_time_ns, publish_time_ns)`` appends
    one message; ``counts`` holds the number written per topic; ``flush()``
    finishes the open chunk (its messages are then in the file: a kill no
    longer loses them); ``close()`` finishes the file (summary, indexes) and
    is idempotent.  ``chunk_size`` [bytes, uncompressed]: a chunk is
    finished when it holds this much.  The file is a valid MCAP throughout
    (see the module docstring).
    """

    def __init__(self, path: str, chunk_size: int = 1 << 20):
        from mcap.writer import CompressionType, Writer
        d = os.path.dirname(os.path.abspath(path))
        os.makedirs(d, exist_ok=True)
        self.path = path
        self._file = _TailedFile(path)
        try:
            compression = CompressionType.ZSTD
            import zstandard  # noqa: F401 - only to know it is there
        except ImportError:
            compression = CompressionType.NONE
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile='ros2', library='hexapod_control')
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._seq: Dict[str, int] = {}
        self.counts: Dict[str, int] = {}
        self.types: Dict[str, str] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.unflushed = 0                  # messages in the open chunk

    def add_topic(self, topic: str, type_name: str, metadata: Optional[Dict[str, str]] = None):
        with self._lock:
            if topic in self._channels:
                return
            pkg, name = split_type(type_name)
            full = f'{pkg}/msg/{name}'
            if full not in self._schemas:
                self._schemas[full] = self._writer.register_schema(
                    name=full, encoding='ros2msg', data=message_definition(full).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self._schemas[full],
                metadata=dict(metadata or {}))
            self._seq[topic] = 0
            self.counts[topic] = 0
            self.types[topic] = full

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: Optional[int] = None):
        with self._lock:
            if self._closed:
                return
            self._writer.add_message(
                channel_id=self._channels[topic], log_time=int(log_time_ns), data=bytes(data),
                publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                sequence=self._seq[topic])
            self._seq[topic] += 1
            self.counts[topic] += 1
            self.unflushed += 1

    def flush(self):
        """Finish the open chunk: every message written so far is in the file."""
        with self._lock:
            if self._closed or not self.unflushed:
                return
            self._writer.flush()
            self.unflushed = 0

    def close(self):
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_back(path: str, topics: Optional[Iterable[str]] = None):
    """Read an MCAP file with ``rosbags`` (AnyReader): {topic: (msgtype, [deserialised messages])}.

    Only ``topics`` when given.  This is the independent check that what the
    recorder wrote is a valid ROS 2 bag.
    """
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    out = {}
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in set(topics)]
        for c in conns:
            out.setdefault(c.topic, (c.msgtype, []))
        for conn, _t, raw in reader.messages(connections=conns):
            out[conn.topic][1].append(reader.deserialize(raw, conn.msgtype))
    return out
