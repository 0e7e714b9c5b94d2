"""The simulated machine behind plant_node: drives, brakes, encoders, numpy only.

:class:`SimulatedMachine` is what plant_node stands for — the plant of
:mod:`hexapod_control.plant` integrated over one control period per
:meth:`~SimulatedMachine.step`, the servo drives that take the voltage
commands (the rail, the held command, the watchdog's stop or coast), their
holding brakes (the rule of :mod:`hexapod_control.brakes`) and the strut
encoders (:class:`Encoder`) whose readings are the feedback.  The node
forwards its messages and timer ticks to it and publishes what it returns;
every rule here is unit-tested without a process.

Integrators: ``frozen`` — :class:`plant.FrozenPlant` (coefficients frozen
per window, each step solved exactly; the real-time one), ``rk4`` —
:func:`plant.step` (the reference).  Joint friction has only the RK4 path:
with friction on, the machine uses ``rk4``.

Standing (:attr:`SimulatedMachine.braked`): the brakes hold the struts
where they are, at rest; a :meth:`~SimulatedMachine.step` moves nothing.
When they engage or release, the machine restarts at rest where it stands
with the currents that hold it (``plant.initial_state``): the drives take
over from the holding currents.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import brakes as br
from . import kinematics as kin
from . import plant

__all__ = ['INTEGRATORS', 'EFFORTS', 'Encoder', 'Command', 'SimulatedMachine', 'substeps']

INTEGRATORS = ('frozen', 'rk4')
EFFORTS = ('actuator', 'motor')


def substeps(period: float, step: float) -> int:
    """Integration steps of ``step`` [s] in one control ``period`` [s]; ValueError
    unless the period is a whole multiple (≥ 1) of the step.
    """
    n = period / step
    if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
        raise ValueError(f'control_period ({period} s) must be a whole multiple of '
                         f'integration_step ({step} s)')
    return int(round(n))


class Encoder:
    """The strut encoders: what the feedback says of the true strut motion.

    resolution [m]: the position quantum (0: ideal); noise [m]: standard
    deviation of a Gaussian position noise, added before the rounding;
    velocity_noise [m/s]: of a Gaussian velocity noise.  seed: of the one
    random generator both draw from (position first), so a run is
    reproducible.  The three may be changed between readings.
    """

    def __init__(self, resolution: float = 0.0, noise: float = 0.0,
                 velocity_noise: float = 0.0, seed: int = 0):
        self.resolution = float(resolution)
        self.noise = float(noise)
        self.velocity_noise = float(velocity_noise)
        self.rng = np.random.default_rng(seed)

    def measure(self, l, ld):
        """Readings (l, l̇) (..., 6) [m, m/s] of the true strut lengths l and rates
        l̇ (..., 6).
        """
        if self.noise > 0:
            l = l + self.rng.normal(0.0, self.noise, np.shape(l))
        if self.resolution > 0:
            l = np.round(l / self.resolution) * self.resolution
        if self.velocity_noise > 0:
            ld = ld + self.rng.normal(0.0, self.velocity_noise, np.shape(ld))
        return l, ld


class Command(NamedTuple):
    """What :meth:`SimulatedMachine.command` made of a voltage command: v (6,)
    [V] as applied (clamped to the rail), clamped (it was beyond the rail) and
    released (the reason of the stop the command released the brakes from, a
    ``brakes`` reason; '' when it released nothing).
    """

    v: np.ndarray
    clamped: bool
    released: str


class SimulatedMachine:
    """The simulated machine (see the module docstring).

    model: the machine; q0 (6,) [X, Y, Z, φ, θ, ψ] in W [m, rad]: the start,
    at rest with the currents that hold it; dt [s]: the integration step;
    n_substeps: integration steps per control period (:func:`substeps`);
    integrator: ``frozen`` or ``rk4`` (``rk4`` whenever friction is on);
    friction: simulate the machine's joint friction (only when the machine
    file has any: ``model.friction.enabled``); encoder: :class:`Encoder`
    (default ideal); effort: what :meth:`feedback` reports as force —
    ``actuator`` (the screw on the nut (82)) or ``motor`` (K_t i / K_a);
    hold_at_start, brake_on_timeout, release_delay, max_gap: of the
    :class:`brakes.DriveBrakes`;
    coasting: at start, no command yet (the drive holds zero voltage).

    State: :attr:`state` (``plant.PlantState``), :attr:`v` the held command
    [V]; counts ``steps`` (control periods simulated), ``commands``,
    ``clamped``, ``repeated`` (real-time periods stepped on the command of
    the period before: none arrived in between).
    """

    def __init__(self, model, q0, dt: float, n_substeps: int = 1, integrator: str = 'frozen',
                 friction: bool = False, encoder: Encoder | None = None,
                 effort: str = 'actuator', hold_at_start: bool = True,
                 brake_on_timeout: bool = True, coasting: bool = False,
                 release_delay: float = 0.0, max_gap: float = math.inf):
        if integrator not in INTEGRATORS:
            raise ValueError(f'integrator must be one of {INTEGRATORS} (got {integrator!r})')
        if effort not in EFFORTS:
            raise ValueError(f'effort must be one of {EFFORTS} (got {effort!r})')
        if int(n_substeps) < 1:
            raise ValueError(f'n_substeps must be >= 1 (got {n_substeps})')
        self.model = model
        self.dt = float(dt)
        self.n_substeps = int(n_substeps)
        self.friction = bool(friction and model.friction.enabled)
        self.integrator = 'rk4' if self.friction else integrator
        self.encoder = Encoder() if encoder is None else encoder
        self.effort = effort
        self._motor_force = model.motor.torque_constant * (1.0 / model.drive.K_a)
        self.brakes = br.DriveBrakes(hold_at_start=hold_at_start,
                                     brake_on_timeout=brake_on_timeout,
                                     release_delay=release_delay, max_gap=max_gap)
        self.v = np.zeros(6)
        self.coasting = bool(coasting)
        self.fresh = False              # a command arrived since the last real-time tick
        self.steps = 0
        self.commands = 0
        self.clamped = 0
        self.repeated = 0
        self.set_rest(q0)

    def set_rest(self, q) -> None:
        """The machine at rest at q (6,), with the currents that hold it (and
        the FrozenPlant integrator started there).
        """
        self.state = plant.initial_state(self.model, np.asarray(q, dtype=float))
        self.fast = (plant.FrozenPlant(self.model, self.state, self.dt)
                     if self.integrator == 'frozen' else None)

    @property
    def braked(self) -> bool:
        """Standing on the brakes (a stop, or in real time no command yet)."""
        return self.brakes.engaged

    # ------------------------------------------------------------ the drives --
    def command(self, v, t: float | None = None) -> Command:
        """A valid voltage command v (6,) [V] (finite), arrived at t [s] (a
        steady clock; for the brakes' ``release_delay``): clamped to the rail,
        held as :attr:`v`; it releases the brakes when they may release and it
        takes the platform's weight (``brakes.takes_weight``) — with a
        ``release_delay``, once such commands came steadily that long — the
        machine then at rest where it stands with the holding currents.
        """
        lim = self.model.motor.voltage_limit
        clamped = bool(np.any(np.abs(v) > lim))
        if clamped:
            self.clamped += 1
            v = np.clip(v, -lim, lim)
        self.v = v
        self.commands += 1
        self.fresh = True
        self.coasting = False
        released = ''
        b = self.brakes
        if b.engaged:
            takes = br.takes_weight(self.model, self.state.i, v)[0] if b.wants_weight_check() else False
            reason = b.reason
            if b.command(takes, t) == 'released':
                self.set_rest(self.state.q)
                released = reason
        return Command(v, clamped, released)

    def drive_enable(self, on: bool) -> str | None:
        """The controller's drive_enable: false engages the brakes (latched
        ``DRIVE_DISABLED``; returns 'engaged' when they were off), true marks the
        re-enable (they release at the next command that takes the weight, or
        the next steady run of them with a ``release_delay``).
        """
        event = self.brakes.drive_enable(bool(on))
        if event == 'engaged':
            self.set_rest(self.state.q)
        return event

    def tick(self, expired: bool) -> str | None:
        """A real-time servo tick, before its periods are stepped; ``expired``:
        no valid command for the command timeout.  Returns 'engaged' (the drive
        watchdog's stop: brakes, latched ``COMMAND_TIMEOUT``), 'coasting' (it
        began coasting: zero voltage held, without brakes) or None.  Unless
        braked, the held command is counted in ``repeated`` when it is not
        fresh.
        """
        event = None
        if expired and self.brakes.command_timeout() == 'engaged':
            self.set_rest(self.state.q)
            event = 'engaged'
        if self.braked:
            return event
        if expired:
            if not self.coasting:
                self.coasting = True
                event = 'coasting'
            self.v = np.zeros(6)
        elif not self.fresh:
            self.repeated += 1
        self.fresh = False
        return event

    # ------------------------------------------------------------- the plant --
    def step(self, v):
        """One control period (n_substeps integration steps) under the voltages
        v (6,) [V] held over it (counted in ``steps``); while braked nothing
        moves and nothing is counted.  Returns the state.
        """
        if self.braked:
            return self.state
        if self.fast is not None:
            fast = self.fast
            for _ in range(self.n_substeps):
                s = fast.step(v)
        else:
            s, model, dt, friction = self.state, self.model, self.dt, self.friction
            for _ in range(self.n_substeps):
                s = plant.step(model, s, v, dt, friction=friction)
        self.state = s
        self.steps += 1
        return s

    def feedback(self):
        """The strut feedback of the current state: (l, l̇, f) (6,) each — the
        encoders' lengths [m] and rates [m/s] (:class:`Encoder`) and the force
        [N] of ``effort``.  FloatingPointError when the state is not finite.
        """
        s, model = self.state, self.model
        if not math.isfinite(s.q.sum() + s.qd.sum()):
            raise FloatingPointError('plant state is not finite')
        l = kin.strut_lengths(model, s.q)
        ld = kin.inverse_jacobian(model, s.q) @ s.qd                                  # (15)
        l, ld = self.encoder.measure(l, ld)
        return l, ld, self.actuator_force()

    def actuator_force(self):
        """The force (6,) [N] of ``effort`` at the current state: ``motor`` K_t i /
        K_a; ``actuator`` the screw on the nut (82) — FrozenPlant's window model
        (no extra dynamics call) or ``plant.actuator_forces``.
        """
        s = self.state
        if self.effort == 'motor':
            return self._motor_force * s.i
        if self.fast is not None:
            return self.fast.actuator_forces()
        return plant.actuator_forces(self.model, s.q, s.qd, s.i, self.friction)
