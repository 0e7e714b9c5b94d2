"""The drives' holding brakes: when they engage and when they may release, numpy only.

plant_node stands for the servo drives and their holding brakes.  The rule
is this module's :class:`DriveBrakes` (one object per machine, stepped by
the node's events); :func:`takes_weight` is its test of a command.

Engaged (the struts stand where they are, at rest; nothing the voltages say
moves them) by

* ``STARTUP`` — before the first valid command that takes the platform's
  weight (``hold_until_commanded``, real time): the machine at power-up.
  Such a command releases; the zero voltage of a controller that has the
  drives stopped (a restarted plant_node joining a controller whose feedback
  watchdog cut the voltage) does not.
* ``DRIVE_DISABLED`` — ``drive_enable`` false from the controller
  (feedforward_node's stop: a following-error stop or no feedback; it sends
  zero voltage meanwhile: IEC 60204-1 stop category 0, power removed, brakes
  hold).
* ``COMMAND_TIMEOUT`` — the drive's own watchdog: no valid command for
  ``command_timeout`` (a crashed controller, a cut link).  The drive stops
  the struts itself, engages the brakes and removes the torque: stop
  category 1 (a controlled stop by the drive, then power removed; the
  simulated brake stops the struts at once).  Real time only: in lockstep the
  plant's time stops with the commands, so nothing moves.

``DRIVE_DISABLED`` and ``COMMAND_TIMEOUT`` are latched: the brakes release
only when both hold:

1. a ``drive_enable`` true arrived after the stop engaged (the controller
   re-enabled: a true kept from before the stop does not count), and
2. a fresh valid command arrives that *takes the platform's weight*
   (:func:`takes_weight`): not the zero voltage of a stopped controller.
   Released, the drives start from the currents that hold the platform at
   rest where it stands, and the command acts from there (a holding command
   keeps it there; what a moving one does is the controller's to supervise:
   its following-error trip).

So a stray ``true`` never drops the platform: while the controller has the
drives stopped it sends zero voltage, which takes no weight, and the brakes
stay; and without commands nothing is released at all.

With a ``release_delay`` (real time), one such command is not enough: the
brakes release once commands that take the weight have arrived steadily for
``release_delay`` s — no two of them more than ``max_gap`` s apart; a longer
gap, or a command that takes no weight, starts the count again.  A drive
that released at the first command of a stream still being set up (a
controller just started, a link just restored) would meet the stream's
first hiccup on its watchdog; one that waits for a steady stream stays on
its brakes through it.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['STARTUP', 'DRIVE_DISABLED', 'COMMAND_TIMEOUT', 'STOP_CATEGORY', 'WEIGHT_FRACTION',
           'takes_weight', 'DriveBrakes']

STARTUP = 'STARTUP'
DRIVE_DISABLED = 'DRIVE_DISABLED'
COMMAND_TIMEOUT = 'COMMAND_TIMEOUT'
STOP_CATEGORY = {DRIVE_DISABLED: 0, COMMAND_TIMEOUT: 1}      # IEC 60204-1 9.2.2

# A command takes the platform's weight when its voltages, as a vector over the
# six struts, are at least this fraction of the holding voltages R i_hold.
WEIGHT_FRACTION = 0.5


def takes_weight(model, i_hold, v, fraction: float = WEIGHT_FRACTION):
    """Whether the voltages v (6,) [V] take the platform's weight from the
    brakes, where the currents that hold it at rest are i_hold (6,) [A]
    (``plant.initial_state``'s): (ok, |v| [V], the threshold [V]).

    At rest there is no back-emf, so v settles the currents at v/R (95):
    the command is finite and |v| ≥ fraction · R |i_hold| (norms over the
    struts; at least 0.1 % of the rail, for a machine that needs almost no
    current to stand).  Zero voltage — a stopped controller's output — never
    is; a holding command (|v| = R |i_hold|) or a moving one is.
    """
    v = np.asarray(v, dtype=float)
    norm = float(np.linalg.norm(v))
    threshold = max(fraction * model.motor.resistance * float(np.linalg.norm(i_hold)),
                    1e-3 * model.motor.voltage_limit)
    return bool(np.all(np.isfinite(v)) and norm >= threshold), norm, threshold


class DriveBrakes:
    """The brake latch of the drives (see the module docstring).

    ``reason``: '' (released) or STARTUP / DRIVE_DISABLED / COMMAND_TIMEOUT;
    ``enabled_since_stop``: a drive_enable true arrived after the latched
    stop engaged.  The event methods return 'engaged', 'released' or None;
    the owner makes the machine stand (engaged) or hands it to the drives
    at the holding currents (released).
    ``hold_at_start``: engaged (STARTUP) until the first command that takes
    the weight;
    ``brake_on_timeout``: :meth:`command_timeout` engages COMMAND_TIMEOUT
    (False: the owner coasts, as a drive without brakes);
    ``release_delay`` [s], ``max_gap`` [s]: a release needs a steady run of
    commands that take the weight this long, none more than ``max_gap``
    apart (0: the first such command releases).
    """

    def __init__(self, hold_at_start: bool = True, brake_on_timeout: bool = True,
                 release_delay: float = 0.0, max_gap: float = math.inf):
        self.reason = STARTUP if hold_at_start else ''
        self.brake_on_timeout = brake_on_timeout
        self.release_delay = float(release_delay)
        self.max_gap = float(max_gap)
        self.enabled_since_stop = False
        self.stops = 0                      # latched stops engaged so far
        self._steady_since = None           # [s] first command of the current steady run
        self._last = None                   # [s] the run's newest command

    @property
    def engaged(self) -> bool:
        return bool(self.reason)

    @property
    def latched(self) -> bool:
        """A latched stop (needs the controller's re-enable)."""
        return self.reason in (DRIVE_DISABLED, COMMAND_TIMEOUT)

    def _engage(self, reason: str):
        was = self.engaged
        self.reason = reason
        self.enabled_since_stop = False
        self._steady_since = None
        self.stops += 1
        return None if was else 'engaged'

    def drive_enable(self, on: bool):
        """drive_enable received: false engages (latched), true marks the re-enable."""
        if not on:
            if self.reason == DRIVE_DISABLED:
                self.enabled_since_stop = False
                return None
            return self._engage(DRIVE_DISABLED)
        if self.latched:
            self.enabled_since_stop = True
        return None

    def command_timeout(self):
        """The command watchdog expired (real time)."""
        if self.brake_on_timeout and not self.engaged:
            return self._engage(COMMAND_TIMEOUT)
        return None

    def wants_weight_check(self) -> bool:
        """Whether a command may release now if it takes the weight (cheap to ask per command)."""
        return self.reason == STARTUP or (self.latched and self.enabled_since_stop)

    def release_rule(self) -> str:
        """What releases the brakes, in words (for logs and diagnostics)."""
        if self.release_delay > 0.0:
            return (f"commands that take the platform's weight for {self.release_delay:g} s, "
                    f'none more than {self.max_gap:g} s apart')
        return "the first command that takes the platform's weight"

    def steady_for(self, t: float) -> float:
        """How long [s] the current steady run of weight-taking commands has
        lasted at time t [s] (0 when there is none).
        """
        return 0.0 if self._steady_since is None else t - self._steady_since

    def command(self, takes: bool = False, t: float | None = None):
        """A valid command arrived at time t [s] (any steady clock; needed
        only with a ``release_delay``); ``takes``: :func:`takes_weight` of it
        (only needed when :meth:`wants_weight_check`).
        """
        if not (self.wants_weight_check() and takes):
            self._steady_since = None
            return None
        if self.release_delay > 0.0 and t is not None:
            if self._steady_since is None or t - self._last > self.max_gap:
                self._steady_since = t
            self._last = t
            if t - self._steady_since < self.release_delay:
                return None
        self.reason = ''
        self.enabled_since_stop = False
        self._steady_since = None
        return 'released'
