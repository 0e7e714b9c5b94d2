"""Child processes of the demo: started as ``ros2 run`` would, always stopped.

``ProcessGroup.start(exe, ros_args)`` runs ``<prefix>/lib/hexapod_control/<exe>
--ros-args ...`` (the installed console script, exactly what ``ros2 run
hexapod_control <exe>`` executes) in its own session, with stdout and
stderr in ``<log_dir>/<name>.log``.  ``stop_all()`` stops them in reverse
order: SIGINT (rclpy's normal shutdown), then SIGTERM, then SIGKILL of the
child's whole process group after timeouts.  It is idempotent and is also
registered with ``atexit``, so an exception or Ctrl-C in the demo never
leaves a node running.  With ``echo`` (a text stream, e.g. sys.stdout) every
line of every child also goes there, prefixed ``[<name>] `` (bringup).
"""
from __future__ import annotations

import atexit
from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import threading
import time
from typing import List, Optional, Sequence

__all__ = ['package_prefix', 'executable', 'Child', 'ProcessGroup', 'ChildDied']

PKG = 'hexapod_control'


class ChildDied(RuntimeError):
    """A child process ended while it should be running."""


def package_prefix() -> Path:
    """The install prefix of hexapod_control (ament index, as ``ros2 run`` finds it;
    else ``<repo>/install/hexapod_control`` next to this source tree).
    """
    try:
        from ament_index_python.packages import get_package_prefix
        return Path(get_package_prefix(PKG))
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source tree's install/
        here = Path(__file__).resolve().parents[2]
        return here / 'install' / PKG


def executable(exe: str, prefix: Optional[Path] = None) -> Path:
    return Path(prefix or package_prefix()) / 'lib' / PKG / exe


@dataclass
class Child:
    name: str
    args: List[str]
    log_path: Path
    proc: subprocess.Popen
    log: object = field(repr=False, default=None)
    returncode: Optional[int] = None
    copier: Optional[threading.Thread] = field(repr=False, default=None)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.log_path.read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(lines[-n:])


class ProcessGroup:
    """The demo's children; stop_all() on exit, whatever happens."""

    def __init__(self, log_dir: Path, prefix: Optional[Path] = None, env: Optional[dict] = None,
                 echo=None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.prefix = Path(prefix) if prefix else package_prefix()
        self.env = dict(os.environ if env is None else env)
        self.children: List[Child] = []
        self.echo = echo
        self._echo_lock = threading.Lock()
        if echo is not None:
            self.env.setdefault('PYTHONUNBUFFERED', '1')      # print() lines as they come
        atexit.register(self.stop_all)

    def start(self, exe: str, ros_args: Sequence[str] = (), args: Sequence[str] = (),
              name: Optional[str] = None, wrapper: Sequence[str] = ()) -> Child:
        """Start ``exe``; ``wrapper``: a command that runs it and execs it (``ip
        netns exec NS``: on another host, tools/hosts.py), so the pid stays its own.
        """
        path = executable(exe, self.prefix)
        if not path.is_file():
            raise FileNotFoundError(f'{path} is not installed (run scripts/setup.sh, or '
                                    f'colcon build the package)')
        name = name or exe
        argv = [*wrapper, str(path), *args] + (['--ros-args', *ros_args] if ros_args else [])
        log_path = self.log_dir / f'{name}.log'
        log = open(log_path, 'wb')
        out = log if self.echo is None else subprocess.PIPE
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=self.env, start_new_session=True)
        child = Child(name, argv, log_path, proc, log)
        if self.echo is not None:
            child.copier = threading.Thread(target=self._copy, args=(child,), daemon=True,
                                            name=f'echo-{name}')
            child.copier.start()
        self.children.append(child)
        return child

    def _copy(self, child: Child) -> None:
        """echo: each line of the child to its log file and, prefixed, to self.echo."""
        prefix = f'[{child.name}] '
        for line in iter(child.proc.stdout.readline, b''):
            try:
                child.log.write(line)
                child.log.flush()
            except ValueError:                     # closed after a stop that timed out
                pass
            with self._echo_lock:
                try:
                    self.echo.write(prefix + line.decode(errors='replace').rstrip('\n') + '\n')
                    self.echo.flush()
                except (OSError, ValueError):      # the stream went away: keep the log
                    pass
        child.proc.stdout.close()

    def _close_log(self, child: Child) -> None:
        if child.copier is not None:
            child.copier.join(5.0)                 # the pipe ends with the process
        if child.log is not None and not child.log.closed:
            child.log.close()

    def check(self) -> None:
        """Raise ChildDied if a child ended."""
        for c in self.children:
            if c.returncode is None and not c.alive():
                c.returncode = c.proc.returncode
                raise ChildDied(f'{c.name} exited with status {c.returncode}; its log '
                                f'({c.log_path}) ends:\n{c.tail()}')

    def stop(self, child: Child, timeout: float = 5.0) -> int:
        steps = ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0))
        for sig, wait in steps:
            if child.proc.poll() is not None:
                break
            try:
                if sig == signal.SIGKILL:
                    os.killpg(child.proc.pid, sig)        # the child's own session only
                else:
                    child.proc.send_signal(sig)
            except (ProcessLookupError, PermissionError):
                break
            try:
                child.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        child.returncode = child.proc.poll()
        self._close_log(child)
        return child.returncode

    def stop_all(self, timeout: float = 5.0) -> dict:
        """Stop every running child (reverse start order, SIGINT sent to all first)."""
        out = {}
        running = [c for c in reversed(self.children) if c.proc.poll() is None]
        for c in running:
            try:
                c.proc.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass
        t_end = time.monotonic() + timeout
        for c in running:
            try:
                c.proc.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for c in reversed(self.children):
            out[c.name] = self.stop(c, timeout=0.1) if c.proc.poll() is None else c.proc.poll()
            c.returncode = out[c.name]
            self._close_log(c)
        return out
