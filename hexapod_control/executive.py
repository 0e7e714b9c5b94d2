"""The motion executive: pose targets and part programs -> one setpoint per servo tick.

numpy only (no rclpy): ik_node forwards messages to an :class:`Executive` and
publishes what it returns, so every rule here is unit-tested without a
process.

Two kinds of motion, never at the same time:

* a pose **target** (q in W) becomes a ``trajectory.LinearMove``
  (trapezoidal, linear and angular speed and acceleration limits) from the
  current setpoint — or, while a target move runs, from that move's end: it
  is queued (one slot, the newest wins).  Checked before anything moves: the
  step bound, the end pose (``kinematics.check_pose``), the whole path
  sampled in one batched ``kinematics.reachable`` call.
* a **part program** (G-code text) is parsed (:mod:`hexapod_control.gcode`)
  and planned whole (:mod:`hexapod_control.motion`) before any motion, with
  the tool tip starting where the current setpoint puts it; the whole
  sampled trajectory is checked for reachability and the drives (the
  planner lowers the feed where the drives need it, and rejects a program
  infeasible even then).  Run with feed override, hold, resume, abort.

A program is refused while any motion runs (``BUSY``), a target while a
program is loaded and not finished (``PROGRAM_ACTIVE``), both before the
executive has started (``NOT_STARTED``).  A refusal leaves the current
motion untouched.

Where it starts: at a given pose (``start_pose``, simulations), or — as a
CNC initialises its commanded position from the machine's feedback — at the
machine's measured pose: an executive built with ``wait_for_start=True``
publishes nothing (:meth:`Executive.advance` returns None) until
:meth:`Executive.start_at` gives it the pose that a :class:`StartGate`
accepted (a converged, finite, reachable and fresh estimate), and begins
there, at rest.

Times: the motion advances by the clock increments given to
:meth:`Executive.advance` and is sampled on the grid of the control period.
"""
from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import dataclass, replace

import numpy as np

from . import kinematics as kin
from .timing import ClockGuard
from .trajectory import LinearMove

__all__ = [
    'TargetLimits', 'Status', 'Executive', 'StartGate', 'program_id', 'program_config',
    'IDLE', 'MOVING', 'QUEUED', 'DONE', 'REJECTED', 'RUNNING', 'HOLDING', 'HELD', 'ABORTED',
    'WAITING', 'TARGET_STEP_TOO_LARGE', 'PLAN_FAILED', 'PATH_PREFIX', 'BUSY', 'PROGRAM_ACTIVE',
    'NO_PROGRAM', 'BAD_OVERRIDE', 'NOT_STARTED', 'ESTIMATE_NON_FINITE', 'ESTIMATE_STALE',
    'ESTIMATE_AHEAD', 'ESTIMATE_PREFIX', 'START_TIMEOUT', 'BackgroundPlanner',
    'INTERNAL_PLANNING_ERROR', 'PLANNING_SWITCH_INTERVAL', 'START_FROM', 'waits_for_estimate',
    'ServoTicks', 'ADVANCE', 'REPEAT', 'REFUSED',
]

IDLE, MOVING, QUEUED, DONE, REJECTED = 'idle', 'moving', 'queued', 'done', 'rejected'
RUNNING, HOLDING, HELD, ABORTED = 'running', 'holding', 'held', 'aborted'
WAITING = 'waiting'                 # for the machine's pose, before the first setpoint

TARGET_STEP_TOO_LARGE = 'TARGET_STEP_TOO_LARGE'
PLAN_FAILED = 'PLAN_FAILED'
PATH_PREFIX = 'PATH_'
BUSY = 'BUSY'
PROGRAM_ACTIVE = 'PROGRAM_ACTIVE'
NO_PROGRAM = 'NO_PROGRAM'
BAD_OVERRIDE = 'BAD_OVERRIDE'
NOT_STARTED = 'NOT_STARTED'
# StartGate: why an estimate is not the start (a pose violation: ESTIMATE_ + its code)
ESTIMATE_NON_FINITE = 'ESTIMATE_NON_FINITE'
ESTIMATE_STALE = 'ESTIMATE_STALE'
ESTIMATE_AHEAD = 'ESTIMATE_AHEAD'
ESTIMATE_PREFIX = 'ESTIMATE_'
START_TIMEOUT = 'START_TIMEOUT'
OVERRIDE_RANGE = (0.0, 2.0)


def program_id(text: str) -> str:
    """Identifier of a program text (12 hex digits of its SHA-256): what
    ``motion_status`` reports, so a sender matches the status to its program."""
    return hashlib.sha256(text.encode('utf-8')).hexdigest()[:12]


def program_config(model, p):
    """(setup, motion limits, drive check) for programs from ik_node's parameters.

    p: any object with the attributes setup_file ('' = the installed
    config/setup.yaml), feed_max [m/s], path_acceleration [m/s²], path_jerk
    [m/s³], path_angular_speed [rad/s], path_angular_acceleration [rad/s²],
    path_angular_jerk [rad/s³], blend_tolerance [m], jerk_limited (bool),
    drive_margin (0–1] and drive_friction (bool).  Raises
    ``toolpath.SetupError`` for a bad setup file.
    """
    from . import drivecheck, motion
    from .toolpath import load_setup
    setup = load_setup(p.setup_file or None)
    limits = motion.MotionLimits(
        feed_max=p.feed_max, acceleration=p.path_acceleration, jerk=p.path_jerk,
        angular_speed=p.path_angular_speed, angular_acceleration=p.path_angular_acceleration,
        angular_jerk=p.path_angular_jerk, blend_tolerance=p.blend_tolerance,
        jerk_limited=p.jerk_limited)
    margin, friction = float(p.drive_margin), bool(p.drive_friction)

    def drive_check(q, qd, qdd):
        return drivecheck.time_scaling(model, q, qd, qdd, friction=friction, margin=margin)
    return setup, limits, drive_check


@dataclass(frozen=True)
class TargetLimits:
    """Limits of a pose-target move (a trapezoidal ``LinearMove``).

    linear_speed [m/s], linear_acceleration [m/s²], angular_speed [rad/s],
    angular_acceleration [rad/s²] (> 0); max_target_distance [m] and
    max_target_rotation [rad]: the step bound from the start of the move;
    path_samples: poses of the path checked for reachability (≥ 2).
    """
    linear_speed: float = 0.2
    linear_acceleration: float = 1.0
    angular_speed: float = 0.5
    angular_acceleration: float = 2.0
    max_target_distance: float = 0.5
    max_target_rotation: float = 1.0
    path_samples: int = 200

    @classmethod
    def from_params(cls, p) -> TargetLimits:
        """From ik_node's parameters: p, any object with these attributes."""
        return cls(p.linear_speed, p.linear_acceleration, p.angular_speed,
                   p.angular_acceleration, p.max_target_distance, p.max_target_rotation,
                   p.path_samples)


@dataclass(frozen=True)
class Status:
    """The executive's last event, as ``motion_status`` reports it.

    state: idle | moving | queued (targets), running | holding | held
    (programs), done | rejected | aborted.  reason: a code, empty unless
    rejected (or a refused request).  stamp_ns / seq: the target's header
    stamp and the count of requests (targets and programs) received.
    kind: 'target' or 'program'; program: :func:`program_id` of the program
    text; line / col: the program position (the current line while
    running, the offending one when rejected; 0 for targets); fraction
    [0, 1] of the path done; remaining [s]; feed: the commanded tool-tip
    speed [m/s]; override: the feed override in force.
    """
    state: str = IDLE
    reason: str = ''
    stamp_ns: int = 0
    seq: int = 0
    text: str = 'at the start pose'
    kind: str = 'target'
    program: str = ''
    line: int = 0
    col: int = 0
    fraction: float = 0.0
    remaining: float = 0.0
    feed: float = 0.0
    override: float = 1.0

    @property
    def level_warn(self) -> bool:
        return self.state in (REJECTED, ABORTED)

    def values(self) -> dict:
        """Key/value pairs for a DiagnosticStatus (units in the contract)."""
        return {'state': self.state, 'reason': self.reason, 'kind': self.kind,
                'target_stamp': f'{self.stamp_ns * 1e-9:.9f}', 'target_seq': self.seq,
                'program': self.program, 'line': self.line, 'col': self.col,
                'fraction': f'{self.fraction:.6f}', 'remaining': f'{self.remaining:.6f}',
                'feed': f'{self.feed:.6f}', 'override': f'{self.override:.3f}'}


class _TargetMotion:
    """An accepted target move: the trajectory, its target's stamp and sequence
    number, and the current block of sampled setpoints."""

    def __init__(self, move: LinearMove, stamp_ns: int, seq: int, goal):
        self.move = move
        self.stamp_ns = stamp_ns
        self.seq = seq
        self.goal = np.asarray(goal, dtype=float)
        self.elapsed_ns = 0
        self.block_k0 = None
        self.block = None


@dataclass
class _ProgramRun:
    execution: object                 # motion.Execution
    plan: object                      # motion.Plan
    pid: str
    seq: int
    stamp_ns: int
    lines: int = 0
    last_state: str = RUNNING
    last_line: int = 0



INTERNAL_PLANNING_ERROR = 'INTERNAL_PLANNING_ERROR'
# while a plan is made beside the servo loop, the interpreter hands the GIL
# over this often (s) instead of every 5 ms, so a tick waits at most that long
PLANNING_SWITCH_INTERVAL = 0.0005


class BackgroundPlanner:
    """Real time: an :class:`Executive`'s planning on one thread beside the
    servo loop — a program (:meth:`Executive.prepare_program`) or a target
    (:meth:`Executive.target_job` → :meth:`Executive.plan_target`), never both
    at once — with the results put in place between ticks by :meth:`poll`.

    While anything is being planned the interpreter's switch interval is
    ``switch_interval`` [s] (the servo thread waits at most that long for the
    GIL), and the previous one is restored when nothing is.  A planner that
    raises (a bug) gives an ``INTERNAL_PLANNING_ERROR`` rejection of what it
    planned, and the exception is handed to the caller to report.
    """

    def __init__(self, executive: Executive, switch_interval: float = PLANNING_SWITCH_INTERVAL):
        self.exec = executive
        self.switch_interval = float(switch_interval)
        self._restore = sys.getswitchinterval()
        self._pool = None
        self.program = None                     # the future of a program's plan
        self.target = None                      # (job, future) of a target's plan

    def _submit(self, fn, arg):
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(1, thread_name_prefix='ik_planner')
        if self.program is None and self.target is None:
            self._restore = sys.getswitchinterval()
            sys.setswitchinterval(self.switch_interval)
        return self._pool.submit(fn, arg)

    def _idle(self):
        if self.program is None and self.target is None:
            sys.setswitchinterval(self._restore)

    def submit_program(self, text: str) -> None:
        """Plan the program that :meth:`Executive.begin_program` accepted."""
        self.program = self._submit(self.exec.prepare_program, text)

    def poll(self) -> list:
        """After a tick: start (or reject) a program whose plan is ready,
        install a target plan that is ready, and submit the target job the
        executive says is due.  Returns [(topic, Status, exception or None)]
        ('program' or 'pose_target') for the caller to publish and report."""
        out = []
        fut = self.program
        if fut is not None and fut.done():
            self.program = None
            self._idle()
            err = fut.exception()
            result = (('rejected', INTERNAL_PLANNING_ERROR, f'{type(err).__name__}: {err}', 0, 0)
                      if err is not None else fut.result())
            out.append(('program', self.exec.finish_program(result), err))
        if self.target is not None:
            job, fut = self.target
            if not fut.done():
                return out
            self.target = None
            self._idle()
            err = fut.exception()
            result = ((None, INTERNAL_PLANNING_ERROR, f'{type(err).__name__}: {err}')
                      if err is not None else fut.result())
            st = self.exec.install_target(job, result)
            if st is not None or err is not None:
                out.append(('pose_target', st, err))
        job = self.exec.target_job()
        if job is not None:
            self.target = (job, self._submit(self.exec.plan_target, job))
        return out

    def close(self) -> None:
        """Stop the thread (a plan under way is abandoned) and restore the
        switch interval."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self.program = self.target = None
        sys.setswitchinterval(self._restore)

START_FROM = ('auto', 'estimate', 'start_pose')


def waits_for_estimate(start_from: str, sim_time: bool) -> bool:
    """Whether the executive waits for the machine's pose (a :class:`StartGate`)
    before its first setpoint: ``start_from`` 'estimate', or 'auto' in real
    time; 'start_pose', or 'auto' on sim time (the lockstep simulation,
    whose plant starts at the same pose: deterministic), starts at the given
    pose."""
    if start_from not in START_FROM:
        raise ValueError(f'start_from must be one of {START_FROM} (got {start_from!r})')
    return start_from == 'estimate' or (start_from == 'auto' and not sim_time)


class StartGate:
    """Which pose estimate an executive may start from, and how long the wait
    may take: the rule by which ik_node initialises its commanded position
    from the machine (as a CNC does from its feedback) before its first
    setpoint.

    model: the machine; timeout [s]: a wait longer than this is a fault
    (:meth:`timed_out`: the node reports it as an ERROR) — the wait goes on,
    and the first acceptable estimate still starts the executive (at the
    machine's pose, at rest: nothing moves); max_age / max_lead [s]: how far
    an estimate's stamp may be behind / ahead of the node's clock (fresh: the
    machine's pose now, not one of a recording, of a node that died or of
    another clock); t0 [s]: when the wait began, on the clock later calls use
    (any monotonic one).

    :meth:`offer` takes one estimate q (6,) [X, Y, Z, φ, θ, ψ] in W [m, rad]
    with its stamp [ns] and the node's clock [ns].  fk_node publishes
    converged solutions only, so every pose_estimate is one; the gate accepts
    it when it is also finite, reachable (``kinematics.check_pose``: inside
    the stroke, away from the singularities) and fresh.  The first accepted
    estimate is :attr:`pose`, and the gate stays open.
    """

    def __init__(self, model, timeout: float, max_age: float, max_lead: float, t0: float):
        self.model = model
        self.timeout = float(timeout)
        self.max_age_ns = int(round(float(max_age) * 1e9))
        self.max_lead_ns = int(round(float(max_lead) * 1e9))
        self.t0 = float(t0)
        self.pose: np.ndarray | None = None
        self.offered = 0
        self.refused = 0
        self.last_refusal: tuple[str, str] = ('', '')      # (code, reason)
        self._reported = ''                 # the waiting state last reported as timed out

    @property
    def open(self) -> bool:
        """An estimate was accepted: :attr:`pose` is the start."""
        return self.pose is not None

    def offer(self, q, stamp_ns: int, now_ns: int) -> tuple[str, str] | None:
        """None when the estimate q is accepted (or the gate was open already),
        else (code, reason) of its refusal."""
        if self.pose is not None:
            return None
        self.offered += 1
        refusal = self._check(q, int(stamp_ns), int(now_ns))
        if refusal is None:
            self.pose = np.array(q, dtype=float)
        else:
            self.refused += 1
            self.last_refusal = refusal
        return refusal

    def _check(self, q, stamp_ns: int, now_ns: int) -> tuple[str, str] | None:
        q = np.asarray(q, dtype=float)
        if q.shape != (6,):
            return ESTIMATE_NON_FINITE, f'an estimate of shape {q.shape}, not (6,)'
        age = now_ns - stamp_ns
        if age > self.max_age_ns:
            return ESTIMATE_STALE, (f'the estimate is stamped {age * 1e-9:.3f} s before the node\'s '
                                    f'clock (at most {self.max_age_ns * 1e-9:g} s)')
        if -age > self.max_lead_ns:
            return ESTIMATE_AHEAD, (f'the estimate is stamped {-age * 1e-9:.3f} s after the node\'s '
                                    f'clock (at most {self.max_lead_ns * 1e-9:g} s)')
        v = kin.check_pose(self.model, q)
        if v:
            return ESTIMATE_PREFIX + v[0].code, ('the estimated pose is not a pose to start from: '
                                                 + '; '.join(x.message for x in v[:3]))
        return None

    def timed_out(self, t: float) -> bool:
        """Still waiting at time t [s] (the clock of t0) after the timeout."""
        return self.pose is None and t - self.t0 > self.timeout

    def timeout_report(self, t: float) -> str | None:
        """The fault to report (log) at time t [s]: :meth:`message` when the wait
        has timed out and this is its first report, or the last refusal's code
        changed since the last one (nothing received counts as one reason);
        else None — one report per reason, not one per call."""
        if not self.timed_out(t):
            return None
        key = self.last_refusal[0] or 'none'
        if key == self._reported:
            return None
        self._reported = key
        return self.message(t)

    def message(self, t: float) -> str:
        """Why nothing moves yet at time t [s]: what was received, what refused."""
        if self.pose is not None:
            return f'started at the measured pose {np.round(self.pose, 6).tolist()}'
        waited = f'{t - self.t0:.1f} s'
        if self.offered == 0:
            why = f'no pose_estimate received in {waited} (fk_node running? strut_feedback flowing?)'
        else:
            code, reason = self.last_refusal
            why = (f'{self.refused} pose_estimate(s) refused in {waited}, the last {code}: {reason}')
        timeout = (f'{START_TIMEOUT} (start_timeout {self.timeout:g} s): ' if self.timed_out(t)
                   else '')
        return (f'{timeout}waiting for the machine\'s pose: {why}; no setpoint is published until '
                'an estimate is accepted, targets and programs are refused (NOT_STARTED)')


ADVANCE, REPEAT, REFUSED = 'advance', 'repeat', 'refused'


class ServoTicks:
    """The servo ticks of an executive's clock: how far each moves the motion.

    period [s]: the control period; sim_time: the ticks are ``/clock``
    messages (the lockstep loop) rather than a timer's.  A tick moves the
    motion on by at most 10 periods on sim time (each /clock is one period;
    anyone on the domain can publish /clock), by at most a second in real
    time (a stalled timer's catch-up): ``timing.ClockGuard``, :attr:`guard`.

    :meth:`step` of a tick at t_ns [ns] says ``ADVANCE`` (the motion moves on
    by :attr:`dt_ns`; :attr:`count` counts these ticks, :attr:`last_ns` is
    this one), ``REPEAT`` (the time of the last advancing tick again: a
    re-published clock; its setpoint goes out again so late joiners catch up,
    nothing moves) or ``REFUSED`` (a stray or bogus tick: nothing moves,
    nothing is sent; ``guard.reason`` says why, ``backwards`` whether it was
    before the last accepted tick).
    """

    def __init__(self, period: float, sim_time: bool):
        self.guard = ClockGuard(int(round((10 * float(period) if sim_time else 1.0) * 1e9)))
        self.dt_ns = 0
        self.count = 0
        self.last_ns: int | None = None
        self.backwards = False

    def step(self, t_ns: int, repeatable: bool = True) -> str:
        """The tick at t_ns [ns]; ``repeatable``: the last advancing tick's
        setpoint is at hand to send again (otherwise a repeated time advances
        by 0 as a new tick)."""
        dt = self.guard.step(t_ns)
        if dt is None:
            self.backwards = t_ns < self.guard.last_ns
            return REFUSED
        if dt == 0 and repeatable and t_ns == self.last_ns:
            return REPEAT
        self.dt_ns = dt
        self.last_ns = t_ns
        self.count += 1
        return ADVANCE

    def pose_due(self, decimation: int) -> bool:
        """Whether the last advancing tick publishes the decimated pose: the
        first, then every ``decimation``-th."""
        return (self.count - 1) % decimation == 0


class Executive:
    """Targets and programs in, one setpoint per servo tick out.

    model: the machine; start (6,) [X, Y, Z, φ, θ, ψ] in W, the setpoint
    before any motion (must be reachable) — with ``wait_for_start``, only the
    reference of the Euler angles of targets until :meth:`start_at` gives
    the machine's pose (no setpoint before it); period [s] the control period;
    limits: :class:`TargetLimits`; sample_block: target setpoints sampled per
    vectorised call; setup (toolpath.Setup), motion_limits
    (motion.MotionLimits) and drive_check (callable(q, qd, qdd) -> k, see
    ``motion.plan_program``) for programs (None: programs refused).

    Every request returns the :class:`Status` it produced; ``events`` collects
    the statuses produced inside :meth:`advance` (done, the next queued move,
    the program's line changes) for the caller to publish.
    """

    def __init__(self, model, start, period: float, limits: TargetLimits = TargetLimits(),
                 sample_block: int = 256, setup=None, motion_limits=None, drive_check=None,
                 wait_for_start: bool = False):
        start = np.array(start, dtype=float)
        self.model = model
        self.period = float(period)
        self.period_ns = int(round(self.period * 1e9))
        self.limits = limits
        self.sample_block = int(sample_block)
        self.setup = setup
        self.motion_limits = motion_limits
        self.drive_check = drive_check
        self.active: _TargetMotion | None = None
        self.queued: _TargetMotion | None = None
        self.program: _ProgramRun | None = None
        self.pending = None               # a program being planned (begin_program)
        self.inbox = None                 # real time: the newest target not yet planned
        self.planning_job = None          # real time: the target being planned (target_job)
        self._replaced_during = None      # seq of the running move a queued target was replanned in
        self.seq = 0
        self.override = 1.0
        self.status = Status()
        self.events: list[Status] = []
        self.rejected = 0
        self.started = not wait_for_start
        if wait_for_start:
            self.status = Status(WAITING, text='waiting for the machine\'s pose')
        self._set_hold(start)

    def start_at(self, q) -> Status:
        """Begin at the machine's pose q (6,) [X, Y, Z, φ, θ, ψ] in W [m, rad],
        at rest (the pose a :class:`StartGate` accepted): the hold, and the
        first setpoint.  ValueError when started already or q is not reachable."""
        if self.started:
            raise ValueError('the executive has started already')
        q = np.array(q, dtype=float)
        v = kin.check_pose(self.model, q) if q.shape == (6,) else ['shape']
        if v:
            raise ValueError(f'cannot start at {q.tolist()}: not a reachable pose')
        self._set_hold(q)
        self.started = True
        return self._emit(Status(IDLE, '', 0, self.seq,
                                 f'started at the measured pose {np.round(q, 6).tolist()}',
                                 override=self.override))

    def _not_started(self, stamp_ns: int, **kw) -> Status:
        return self._reject(NOT_STARTED, 'not started: waiting for the machine\'s pose '
                            '(pose_estimate) before the first setpoint', stamp_ns, **kw)

    # ------------------------------------------------------------ state --
    @property
    def busy(self) -> bool:
        """Whether a target move or a program is under way (held programs and
        one being planned too)."""
        return (self.active is not None or self.program is not None or self.pending is not None
                or self.inbox is not None or self.planning_job is not None)

    def goal(self) -> np.ndarray:
        """(6,) where the machine is going (the running target's goal, else the hold)."""
        return self.active.goal if self.active is not None else self.hold

    def remaining(self) -> float:
        """Time left of the running motion (target and queued target, or program) [s]."""
        if self.program is not None:
            return float(self.program.execution.remaining)
        m = self.active
        if m is None:
            return 0.0
        rest = max(0.0, m.move.duration - m.elapsed_ns * 1e-9)
        if self.queued is not None:
            rest += self.queued.move.duration
        return rest

    def _emit(self, status: Status) -> Status:
        self.status = status
        self.events.append(status)
        return status

    def take_events(self) -> list[Status]:
        ev, self.events = self.events, []
        return ev

    def _reject(self, code: str, text: str, stamp_ns: int = 0, kind: str = 'target',
                seq: int | None = None, **kw) -> Status:
        self.rejected += 1
        return self._emit(Status(REJECTED, code, stamp_ns, self.seq if seq is None else seq, text,
                                 kind=kind, override=self.override, **kw))

    # ---------------------------------------------------------- targets --
    def submit_target(self, goal, stamp_ns: int) -> Status:
        """A pose target (6,) [X, Y, Z, φ, θ, ψ] in W, planned now: accepted
        (moving), queued behind the running target, or rejected with a code."""
        self.seq += 1
        if not self.started:
            return self._not_started(stamp_ns)
        if self.program is not None or self.pending is not None:
            return self._refuse_target_for_program(stamp_ns)
        job = (self.queue_start(), np.asarray(goal, dtype=float), stamp_ns, self.seq)
        return self._install_target(job, self.plan_target(job))

    def _refuse_target_for_program(self, stamp_ns: int, seq: int | None = None) -> Status:
        return self._reject(PROGRAM_ACTIVE, 'a program is loaded (running or held): abort it '
                            'or let it finish before sending targets', stamp_ns, seq=seq)

    # Real time: targets planned outside the servo tick, coalesced.  A target
    # costs a plan (the path's reachability and its first block of setpoints,
    # milliseconds); a client sending them faster than the machine moves must
    # not make the controller plan each one, nor plan in the servo tick.  So
    # offer_target only takes the newest target (newest wins, as the queue
    # slot does); target_job hands the caller one plan to run elsewhere when
    # one is due — at once when idle or nothing is queued, otherwise only as
    # the running move nears its end (a newer target would replace the queued
    # one anyway), and then once only — and install_target puts the result
    # in place.

    #: a target offered while one is queued is planned this long [s] before the running move ends
    PLAN_LEAD = 0.25

    def offer_target(self, goal, stamp_ns: int) -> Status:
        """Real time: take a pose target (6,) [X, Y, Z, φ, θ, ψ] in W for
        planning by :meth:`target_job` (newest wins): QUEUED, or rejected
        (a program is loaded)."""
        self.seq += 1
        if self.program is not None or self.pending is not None:
            return self._refuse_target_for_program(stamp_ns)
        self.inbox = (np.asarray(goal, dtype=float), stamp_ns, self.seq)
        return self._emit(Status(QUEUED, '', stamp_ns, self.seq, 'target received, planning',
                                 override=self.override, remaining=self.remaining()))

    def target_job(self):
        """The plan to run now for the offered target, or None (none offered,
        one being planned, or not due yet): a job for :meth:`plan_target`
        (thread-safe) and then :meth:`install_target`."""
        if self.inbox is None or self.planning_job is not None:
            return None
        m = self.active
        if m is not None and self.queued is not None:
            # a newer target replaces the queued one: planned once per running
            # move, as it nears its end (targets still coming would replace it)
            if m.move.duration - m.elapsed_ns * 1e-9 > self.PLAN_LEAD or (
                    self._replaced_during == m.seq):
                return None
            self._replaced_during = m.seq
        goal, stamp_ns, seq = self.inbox
        self.inbox = None
        self.planning_job = (self.queue_start(), goal, stamp_ns, seq)
        return self.planning_job

    def plan_target(self, job):
        """Plan a target job (start, goal, stamp_ns, seq): (motion, '', '') or
        (None, code, reason).  Changes no state: safe in another thread."""
        start, goal, stamp_ns, seq = job
        return self._plan_target(start, goal, stamp_ns, seq)

    def install_target(self, job, result) -> Status | None:
        """Put a planned target job in place: its status (moving, queued or
        rejected), or None when the machine's queue moved on while it was
        planned (it is offered again, unless a newer target is waiting)."""
        self.planning_job = None
        if np.max(np.abs(job[0] - self.queue_start())) > 0.0:
            if self.inbox is None:
                self.inbox = job[1:]
            return None
        return self._install_target(job, result)

    def _install_target(self, job, result) -> Status:
        motion, code, text = result
        _start, _goal, stamp_ns, seq = job
        if motion is None:
            return self._reject(code, text, stamp_ns, seq=seq)
        if self.program is not None or self.pending is not None:
            return self._refuse_target_for_program(stamp_ns, seq)
        if self.active is None:
            self.active = motion
            return self._emit(self._moving_status(motion))
        self.queued = motion
        return self._emit(Status(QUEUED, '', stamp_ns, motion.seq,
                                 f'queued after target {self.active.seq}', override=self.override,
                                 remaining=self.remaining()))

    def _moving_status(self, m: _TargetMotion) -> Status:
        return Status(MOVING, '', m.stamp_ns, m.seq,
                      f'moving to {np.round(m.goal, 6).tolist()} in {m.move.duration:.3f} s',
                      override=self.override, remaining=self.remaining())

    def queue_start(self) -> np.ndarray:
        """Where a new target move starts: the end of the running move, else the hold pose."""
        return self.active.move.q_end if self.active is not None else self.hold

    def _plan_target(self, start, goal, stamp_ns, seq):
        """(motion, '', '') or (None, code, reason): step bound, end pose, whole path."""
        p = self.limits
        try:
            move = LinearMove(start, goal, p.linear_speed, p.linear_acceleration,
                              p.angular_speed, p.angular_acceleration)
        except ValueError as e:
            return None, PLAN_FAILED, str(e)
        if move.distance > p.max_target_distance or move.angle > p.max_target_rotation:
            return None, TARGET_STEP_TOO_LARGE, (
                f'target is {move.distance:.4f} m / {move.angle:.4f} rad from the start of its move '
                f'(bounds {p.max_target_distance} m / {p.max_target_rotation} rad)')
        violations = kin.check_pose(self.model, goal)
        if violations:
            return None, violations[0].code, 'target: ' + '; '.join(v.message for v in violations[:3])
        t = np.linspace(0.0, move.duration, p.path_samples)
        Q = move.sample(t)[0]
        ok = kin.reachable(self.model, Q)                      # one batched call
        if not np.all(ok):
            k = int(np.argmin(ok))
            v = kin.check_pose(self.model, Q[k])
            code = v[0].code if v else 'UNREACHABLE'
            return None, PATH_PREFIX + code, (
                f'path leaves the workspace at t = {t[k]:.3f} s of {move.duration:.3f} s: '
                + '; '.join(x.message for x in v[:3]))
        motion = _TargetMotion(move, stamp_ns, seq, goal)
        self._sample(motion, 0)          # the first block now, not in a servo tick
        return motion, '', ''

    def _sample(self, m: _TargetMotion, k0: int) -> None:
        """Setpoints of ticks k0 … k0 + sample_block − 1 of a target move, in one
        vectorised call: (q, q̇, q̈) and the strut setpoints l (8), l̇ (15), l̈ (23)."""
        T = self.period
        ks = k0 + np.arange(self.sample_block)
        ks = ks[ks * T < m.move.duration + T]
        q, qd, qdd = m.move.sample(ks * T)
        model = self.model
        m.block_k0 = k0
        m.block = (q, qd, qdd, kin.strut_lengths(model, q), kin.strut_rates(model, q, qd),
                   kin.strut_accelerations(model, q, qd, qdd))

    def prefetch(self) -> None:
        """Before a real-time tick takes its stamp: sample the next block of the
        target move when the coming tick leaves the current one, so the
        vectorised call never sits between a tick's stamp and its publication."""
        m = self.active
        if m is None or m.block is None:
            return
        k = int(round(m.elapsed_ns / self.period_ns)) + 1
        end = m.block_k0 + len(m.block[0])
        if k >= end and k * self.period < m.move.duration:
            self._sample(m, k)

    # --------------------------------------------------------- programs --
    def start_tip(self):
        """(p_tip (3,) in M [m], M_R_T (3, 3)) of the hold pose with no tool (G49)."""
        s = self.setup
        return s.platform_to_tip(self.hold[:3], kin.rotation_zxz(self.hold[3:]), s.tool_tip(0))

    def submit_program(self, text: str, stamp_ns: int = 0) -> Status:
        """A part program (G-code text): parsed, planned and checked whole; then
        running, or rejected naming line, column and reason.  The same as
        :meth:`begin_program`, :meth:`prepare_program` and :meth:`finish_program`
        in a row (a caller with a servo loop to keep runs the middle one, which
        changes no state, in another thread)."""
        refused = self.begin_program(text, stamp_ns)
        if refused is not None:
            return refused
        return self.finish_program(self.prepare_program(text))

    def refuse_program(self, text: str, code: str, reason: str) -> Status:
        """Refuse a program before it is read (e.g. too large): counted like any request."""
        self.seq += 1
        return self._reject(code, reason, kind='program', program=program_id(text))

    def begin_program(self, text: str, stamp_ns: int = 0) -> Status | None:
        """Accept a program for planning (None) or refuse it (its status): not
        configured, or anything under way (targets are refused while it plans)."""
        self.seq += 1
        pid = program_id(text)
        kw = dict(kind='program', program=pid)
        if not self.started:
            return self._not_started(stamp_ns, **kw)
        if self.setup is None or self.motion_limits is None:
            return self._reject(PLAN_FAILED, 'programs are not configured on this node',
                                stamp_ns, **kw)
        if self.busy:
            what = ('a program' if self.program is not None or self.pending is not None
                    else 'a target move')
            return self._reject(BUSY, f'{what} is under way: a program is accepted only at rest',
                                stamp_ns, **kw)
        self.pending = (pid, self.seq, stamp_ns, self.start_tip(), self.setup,
                        self.motion_limits, self.drive_check)
        return None

    def prepare_program(self, text: str):
        """Parse, plan and check the program of :meth:`begin_program` (no state
        changes: safe in another thread): ('ok', lines, motion.Execution) or
        ('rejected', code, reason, line, col)."""
        from . import gcode, motion
        _pid, _seq, _stamp, (p_tip, R_tip), setup, limits, check = self.pending
        try:
            prog = gcode.parse(text, setup, p_tip, R_tip, 0)
        except gcode.GCodeError as e:
            return ('rejected', e.code, str(e), e.line, e.col)
        try:
            plan = motion.plan_program(self.model, prog.setup, prog.blocks, limits, self.period,
                                       drive_check=check)
        except motion.PlanError as e:
            src = e.source
            return ('rejected', str(e.code).upper(), str(e), getattr(src, 'line', 0),
                    getattr(src, 'col', 0))
        bad = self._check_plan(plan)
        if bad is not None:
            code, reason, line = bad
            return ('rejected', code, reason, line, 0)
        # its tables are built here too, not in the servo tick that starts it
        return ('ok', prog.lines, motion.Execution(plan, self.period))

    WARM_UP_PROGRAM = 'G91 G1 X0.01 F600\nG1 X-0.01\nM2\n'

    def warm_up(self) -> None:
        """Parse and plan :attr:`WARM_UP_PROGRAM` (a 10 mm move there and back)
        on a scratch Executive of the same machine and settings at the hold
        pose — this one is not touched — so that the planner's imports and
        first calls are paid now (real time: before the servo loop starts),
        not beside the servo timer when the first program comes."""
        scratch = Executive(self.model, self.hold, self.period, self.limits, 1, self.setup,
                            self.motion_limits, self.drive_check)
        scratch.submit_program(self.WARM_UP_PROGRAM)

    def finish_program(self, result) -> Status:
        """Start the prepared program (running) or report its rejection."""
        pid, seq, stamp_ns = self.pending[:3]
        self.pending = None
        kw = dict(kind='program', program=pid)
        if result[0] != 'ok':
            _, code, reason, line, col = result
            return self._reject(code, reason, stamp_ns, line=line, col=col, **kw)
        _, lines, ex = result
        plan = ex.plan
        ex.set_override(self.override)
        self.program = _ProgramRun(ex, plan, pid, seq, stamp_ns, lines)
        return self._emit(self._program_status(RUNNING, f'running program {pid} '
                                               f'({lines} lines, {plan.duration:.3f} s)'))

    def _check_plan(self, plan):
        """Reachability of the whole planned trajectory, one batched call at the
        servo period: None, or (code, reason, line) of the first bad sample."""
        n = max(2, int(math.ceil(plan.duration / self.period)) + 1)
        t = np.linspace(0.0, plan.duration, n)
        q = plan.sample(t)[0]
        ok = kin.reachable(self.model, q)
        if np.all(ok):
            return None
        k = int(np.argmin(ok))
        v = kin.check_pose(self.model, q[k])
        code = PATH_PREFIX + (v[0].code if v else 'UNREACHABLE')
        info = plan.sample_info(t[k:k + 1])
        line = int(np.asarray(info['line'])[0])
        return code, (f'{line}: the path leaves the workspace at t = {t[k]:.3f} s of '
                      f'{plan.duration:.3f} s: ' + '; '.join(x.message for x in v[:3])), line

    def _program_status(self, state: str, text: str, reason: str = '') -> Status:
        r = self.program
        ex = r.execution
        return Status(state, reason, r.stamp_ns, r.seq, text, kind='program', program=r.pid,
                      line=int(ex.line), fraction=float(ex.fraction), remaining=float(ex.remaining),
                      feed=float(ex.feed), override=self.override)

    def _need_program(self, what: str):
        if self.program is None:
            return False, f'no program to {what}'
        return True, ''

    def hold_program(self) -> tuple[bool, str]:
        """Operator hold: a jerk-limited stop on the path (program/hold)."""
        ok, why = self._need_program('hold')
        if not ok:
            return False, why
        self.program.execution.hold()
        self._emit(self._program_status(HOLDING, 'holding: stopping on the path'))
        return True, 'holding: stopping on the path'

    def resume_program(self) -> tuple[bool, str]:
        """Continue a held (or pausing) program from where it stopped (program/resume)."""
        ok, why = self._need_program('resume')
        if not ok:
            return False, why
        self.program.execution.resume()
        self._emit(self._program_status(RUNNING, 'resumed'))
        return True, 'resumed'

    def abort_program(self) -> tuple[bool, str]:
        """Stop on the path (jerk-limited), then idle: the program is dropped (program/abort)."""
        ok, why = self._need_program('abort')
        if not ok:
            return False, why
        self.program.execution.abort()
        self._emit(self._program_status(HOLDING, 'aborting: stopping on the path'))
        return True, 'aborting: stopping on the path'

    def set_override(self, f: float) -> Status | None:
        """Feed override in [0, 2] (NaN, inf or out of range: refused, unchanged).
        Returns the refusal's status, or None when accepted."""
        f = float(f)
        if not (math.isfinite(f) and OVERRIDE_RANGE[0] <= f <= OVERRIDE_RANGE[1]):
            self.rejected += 1
            return Status(REJECTED, BAD_OVERRIDE, 0, self.seq,
                          f'feed override {f} outside [{OVERRIDE_RANGE[0]}, {OVERRIDE_RANGE[1]}]',
                          kind='program', override=self.override)
        self.override = f
        if self.program is not None:
            self.program.execution.set_override(f)
        return None

    # ------------------------------------------------------------ ticks --
    def advance(self, dt_ns: int):
        """Setpoint after the motion time advanced by dt_ns ≥ 0:
        (q, q̇, q̈) (6,) each in W [m, rad, /s, /s²] and the strut setpoints
        (l, l̇, l̈) (6,) each [m, m/s, m/s²]; None before :meth:`start_at`
        (``wait_for_start``: no setpoint yet)."""
        if not self.started:
            return None
        if self.program is not None:
            return self._advance_program(dt_ns)
        m = self.active
        if m is None:
            return self.hold_setpoint
        m.elapsed_ns += dt_ns
        k = int(round(m.elapsed_ns / self.period_ns))
        if k * self.period >= m.move.duration:                            # done
            self._set_hold(m.move.q_end)
            self.active = None
            self._emit(Status(DONE, '', m.stamp_ns, m.seq, f'reached {np.round(self.hold, 6).tolist()}',
                              override=self.override))
            if self.queued is not None:
                self.active, self.queued = self.queued, None
                self._emit(self._moving_status(self.active))
                return self.advance(0)
            return self.hold_setpoint
        if m.block is None or not m.block_k0 <= k < m.block_k0 + len(m.block[0]):
            self._sample(m, k)
        j = k - m.block_k0
        return tuple(a[j] for a in m.block)

    def _advance_program(self, dt_ns: int):
        r = self.program
        ex = r.execution
        q, qd, qdd = ex.step(dt_ns * 1e-9)
        q = np.asarray(q, float)
        qd = np.asarray(qd, float)
        qdd = np.asarray(qdd, float)
        state = ex.state
        model = self.model
        sp = (q, qd, qdd, *kin.strut_setpoints(model, q, qd, qdd))
        if state in (DONE, ABORTED):
            self._set_hold(q)
            st = self._program_status(state, 'program done' if state == DONE else 'program aborted')
            self.program = None
            self._emit(st)
            return self.hold_setpoint
        if state != r.last_state:
            text = {HELD: f'held at line {ex.line}' + (' (program pause)'
                                                      if getattr(ex, 'paused_at_line', None) else ''),
                    HOLDING: 'holding: stopping on the path', RUNNING: 'running'}.get(state, state)
            r.last_state = state
            self._emit(self._program_status(state, text))
        elif ex.line != r.last_line:
            r.last_line = ex.line
            self._emit(self._program_status(state, f'line {ex.line}'))
        return sp

    def refresh(self) -> Status:
        """The current status with fresh progress values (for a periodic report)."""
        if self.program is not None:
            st = self._program_status(self.program.last_state, self.status.text)
            self.status = st
            return st
        if self.active is not None and self.status.seq == self.active.seq:
            self.status = replace(self.status, remaining=self.remaining())
        return self.status

    def _set_hold(self, q) -> None:
        self.hold = np.array(q, dtype=float)
        z = np.zeros(6)
        self.hold_setpoint = (self.hold, z, z, kin.strut_lengths(self.model, self.hold), z, z)
