"""hexapod_control.process.ExitDeadline: a stopping process ends in time.

Each case runs a small Python process (no ROS) and looks at how it ended:
its status and what it wrote.  The deadlines are short and the hangs long,
and the stack dump's grace (the fallback) long where the thread must win,
so that a slow host only delays the ending, never changes it.
"""
from pathlib import Path
import subprocess
import sys
import textwrap

import pytest

HANG = 60.0          # s: how long the child would otherwise hang
ROOT = Path(__file__).resolve().parents[2]


def _child(body: str, timeout: float = 50.0):
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from hexapod_control.process import ExitDeadline
    """) + textwrap.dedent(body)
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=timeout)


def test_a_hang_after_the_stop_ends_with_the_status_and_the_line():
    r = _child(f"""
        ExitDeadline(0.3, 0, '[WARN] cleanup did not finish', grace=20.0).arm()
        print('stopping', flush=True)
        time.sleep({HANG})            # a cleanup call that never returns
        print('not reached', flush=True)
    """)
    assert r.returncode == 0, r
    assert r.stdout.strip() == 'stopping'
    assert r.stderr.strip() == '[WARN] cleanup did not finish'


def test_the_status_is_the_one_given():
    r = _child(f"""
        ExitDeadline(0.2, 3, grace=20.0).arm()
        time.sleep({HANG})
    """)
    assert r.returncode == 3 and r.stderr == '', r


def test_a_process_that_exits_in_time_is_not_touched():
    r = _child("""
        ExitDeadline(5.0, 7, 'must not appear').arm().arm()      # arming twice: one deadline
        print('done', flush=True)
        sys.exit(0)
    """)
    assert r.returncode == 0 and r.stdout.strip() == 'done' and r.stderr == '', r


def test_a_hang_that_holds_the_interpreter_dumps_the_stacks_and_exits():
    """A loop that never gives up the interpreter lock for long (the deadline's
    thread is starved): faulthandler's own thread dumps the stacks and exits 1
    after the grace.
    """
    r = _child(f"""
        sys.setswitchinterval(1000.0)     # the main thread keeps the lock: the thread never runs
        ExitDeadline(0.2, 0, 'thread line', grace=0.3).arm()
        end = time.monotonic() + {HANG}
        while time.monotonic() < end:
            pass
    """)
    assert r.returncode == 1, r
    assert 'Timeout' in r.stderr and 'most recent call first' in r.stderr, r.stderr
    assert 'thread line' not in r.stderr


@pytest.mark.parametrize('seconds', [0.0, 0.05])
def test_a_zero_or_tiny_deadline_still_ends_the_process(seconds):
    r = _child(f"""
        ExitDeadline({seconds}, 0, grace=20.0).arm()
        time.sleep({HANG})
    """)
    assert r.returncode == 0, r
