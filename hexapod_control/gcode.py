"""RS274/NGC (G-code) interpreter: program text -> tool-tip moves in M, numpy only.

:func:`parse` reads a whole part program and returns a :class:`Program`: the
blocks of :mod:`hexapod_control.toolpath` (:class:`~toolpath.Line`,
:class:`~toolpath.Arc`, :class:`~toolpath.Dwell`, :class:`~toolpath.Pause`,
:class:`~toolpath.End`) with every position resolved into the machine frame M
in SI units (m, rad, s, m/s), or raises :class:`GCodeError` naming the line,
column, word and reason.  Nothing is executed, so a program is rejected as a
whole before any motion.

Semantics are LinuxCNC's where it defines them (modal groups, order of
execution within a line, G2/G3 centre tolerance, G10 L2, G43/G49, G64 P Q,
G93/G94, G90.1/G91.1); docs/gcode.md lists the supported words, the frames and
what is rejected.  Frames (see :mod:`hexapod_control.toolpath`): programmed
X Y Z are the tool tip in the active work frame Gk, A B C (degrees) the tool
frame's orientation in Gk, so in M::

    p_M   = M_p_Gk + M_R_Gk @ p_work
    M_R_T = M_R_Gk @ rotation_abc(A, B, C)
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import re

import numpy as np

from .toolpath import (abc_from_rotation, Arc, Blend, Dwell, End, EXACT_STOP, Line,
                       Pause, rotation_abc, Setup, Source)

__all__ = ['GCodeError', 'Program', 'parse', 'MM', 'INCH']

#: length units [m] of G21 and G20
MM = 1e-3
INCH = 0.0254

# LinuxCNC's centre-format arc tolerances (interp_internal.hh), in the program's
# units: CENTER_ARC_RADIUS_TOLERANCE_{MM,INCH} = 2 · 0.01 · √2 mm, 2 · 0.001 · √2 in;
# RADIUS_TOLERANCE_INCH = 0.00005 in (also the metric one, converted);
# SPIRAL_RELATIVE_TOLERANCE = 0.001.
_ARC_ABS_TOL = {MM: 2 * 0.01 * math.sqrt(2) * MM, INCH: 2 * 0.001 * math.sqrt(2) * INCH}
_RADIUS_TOL = 0.00005 * INCH
_SPIRAL_REL_TOL = 0.001
#: in-plane distance [m] below which an arc's end is its start (a full circle)
_SAME_POINT = 1e-9
_TWO_PI = 2.0 * math.pi


class GCodeError(ValueError):
    """A program was refused.

    line, col: 1-based position in the program text; word: the offending word
    as written ('' when none); code: a stable reason code (``MALFORMED``,
    ``UNSUPPORTED_WORD``, ``DUPLICATE_WORD``, ``MODAL_CONFLICT``,
    ``NO_MOTION_MODE``, ``MISSING_WORD``, ``UNUSED_WORD``, ``AXIS_CONFLICT``,
    ``BAD_VALUE``, ``MISSING_FEED``, ``UNKNOWN_TOOL``, ``ARC_RADIUS_MISMATCH``,
    ``ARC_INVALID``, ``AFTER_END``); reason: human-readable text.
    ``str(e) == f'{line}:{col}: {reason}'``.
    """

    def __init__(self, line: int, col: int, code: str, reason: str, word: str = ''):
        super().__init__(f'{line}:{col}: {reason}')
        self.line = line
        self.col = col
        self.word = word
        self.code = code
        self.reason = reason

    def __reduce__(self):
        return type(self), (self.line, self.col, self.code, self.reason, self.word)


@dataclass(frozen=True)
class Program:
    """A parsed part program.

    blocks: the moves and events in order, always ending with one
    :class:`~toolpath.End` (M2/M30, or the last line); setup: the cell setup
    after the program's G10 L2 changes; lines: number of lines of ``text``;
    text: the program as given.
    """

    blocks: tuple
    setup: Setup
    lines: int
    text: str


# ------------------------------------------------------------------ lexer --

_NUMBER = re.compile(r'[+-]?(?:\d+\.?\d*|\.\d+)')
_WORD_TEXT = re.compile(r'[^\sA-Za-z();]*')
_SPACES = ' \t\r\f\v'
#: letters with a meaning here (every other letter is refused)
_LETTERS = frozenset('GMNFXYZABCIJKRPQLH')
_UNSUPPORTED_LETTERS = {
    'S': 'spindle speed (S) is not supported',
    'T': 'tool selection (T) is not supported: select a tool offset with G43 H<n>',
    'D': 'cutter compensation (D) is not supported',
    'E': 'the E word is not supported',
    'O': 'O-word subroutines and control flow are not supported',
    'U': 'axis U is not supported', 'V': 'axis V is not supported', 'W': 'axis W is not supported',
}


_SIMPLE_LINE = re.compile(r'(?:[ \t]*[GMNFXYZABCIJKRPQLHgmnfxyzabcijkrpqlh][ \t]*'
                          r'[+-]?(?:\d+\.?\d*|\.\d+)(?![\d.]))*'
                          r'[ \t\r]*')
_SIMPLE_WORD = re.compile(r'([A-Za-z])[ \t]*([+-]?(?:\d+\.?\d*|\.\d+))')


def _lex(line: str, lineno: int):
    """Words of one line: [(letter, value, col, text)], value None for an unsupported
    letter; ``None`` for a '%' line.  Raises GCodeError (MALFORMED) for bad syntax.
    """
    if _SIMPLE_LINE.fullmatch(line):       # only supported words, no comment: the fast path
        out = []
        for m in _SIMPLE_WORD.finditer(line):
            letter, number = m.groups()
            letter = letter.upper()
            out.append((letter, float(number), m.start() + 1, letter + number))
        return out
    words = []
    i, n = 0, len(line)
    while i < n:
        c = line[i]
        if c in _SPACES:
            i += 1
            continue
        if c == '(':
            j = line.find(')', i + 1)
            if j < 0:
                raise GCodeError(lineno, i + 1, 'MALFORMED', "comment '(' is not closed on its line", '(')
            k = line.find('(', i + 1, j)
            if k >= 0:
                raise GCodeError(lineno, k + 1, 'MALFORMED', "nested '(' inside a comment", '(')
            i = j + 1
            continue
        if c == ';':
            break
        if c == ')':
            raise GCodeError(lineno, i + 1, 'MALFORMED', "')' without an opening '('", ')')
        u = c.upper()
        if 'A' <= u <= 'Z':
            if u not in _LETTERS:              # refused in order with the others, by _Interpreter.line
                text = _WORD_TEXT.match(line, i + 1).group()
                words.append((u, None, i + 1, u + text))
                if u == 'O':                    # an O-word line has its own syntax: stop here
                    return words
                i += 1 + len(text)
                continue
            j = i + 1
            while j < n and line[j] in _SPACES:
                j += 1
            m = _NUMBER.match(line, j)
            if m is None:
                if j < n and line[j] in '#[':
                    raise GCodeError(lineno, i + 1, 'UNSUPPORTED_WORD',
                                     f'{u}{line[j]}...: parameters and expressions are not supported',
                                     u + _WORD_TEXT.match(line, j).group())
                raise GCodeError(lineno, i + 1, 'MALFORMED', f'letter {u} without a number', u)
            k = m.end()
            if k < n and (line[k] == '.' or line[k].isdigit()):
                bad = u + _WORD_TEXT.match(line, j).group()
                raise GCodeError(lineno, i + 1, 'MALFORMED', f'bad number in {bad!r}', bad)
            words.append((u, float(m.group()), i + 1, u + m.group()))
            i = k
            continue
        if c in '#[':
            raise GCodeError(lineno, i + 1, 'UNSUPPORTED_WORD',
                             'parameters and expressions are not supported',
                             _WORD_TEXT.match(line, i).group() or c)
        if c == '/' and not words:
            raise GCodeError(lineno, i + 1, 'UNSUPPORTED_WORD', "block delete '/' is not supported", '/')
        if c == '%':
            if words or line[i + 1:].strip(_SPACES):
                raise GCodeError(lineno, i + 1, 'MALFORMED', "'%' must stand alone on its line", '%')
            return None
        if c.isdigit() or c in '+-.':
            bad = _WORD_TEXT.match(line, i).group() or c
            raise GCodeError(lineno, i + 1, 'MALFORMED', f'number {bad!r} without a letter', bad)
        raise GCodeError(lineno, i + 1, 'MALFORMED', f'unexpected character {c!r}', c)
    return words


# ----------------------------------------------------------- the G words --

# G number × 10 -> (modal group, name).  Group names follow LinuxCNC's table.
_G = {
    0: ('motion', 'G0'), 10: ('motion', 'G1'), 20: ('motion', 'G2'), 30: ('motion', 'G3'),
    800: ('motion', 'G80'),
    40: ('nonmodal', 'G4'), 100: ('nonmodal', 'G10'),
    170: ('plane', 'G17'), 180: ('plane', 'G18'), 190: ('plane', 'G19'),
    200: ('units', 'G20'), 210: ('units', 'G21'),
    400: ('cutter', 'G40'),
    430: ('tool', 'G43'), 490: ('tool', 'G49'),
    540: ('coord', 'G54'), 550: ('coord', 'G55'), 560: ('coord', 'G56'),
    570: ('coord', 'G57'), 580: ('coord', 'G58'), 590: ('coord', 'G59'),
    610: ('path', 'G61'), 611: ('path', 'G61.1'), 640: ('path', 'G64'),
    900: ('distance', 'G90'), 910: ('distance', 'G91'),
    901: ('arc_distance', 'G90.1'), 911: ('arc_distance', 'G91.1'),
    930: ('feed_mode', 'G93'), 940: ('feed_mode', 'G94'),
}
_M = {0: 'M0', 1: 'M1', 2: 'M2', 30: 'M30'}
_G_HINT = {
    280: 'G28 (go to predefined position) is not supported', 300: 'G30 is not supported',
    530: 'G53 (machine coordinates) is not supported: program in a work offset',
    410: 'G41 (cutter compensation) is not supported', 420: 'G42 (cutter compensation) is not supported',
    920: 'G92 (coordinate offset) is not supported: use G10 L2 and G54-G59',
}
_M_HINT = {3: 'spindle', 4: 'spindle', 5: 'spindle', 6: 'tool change', 7: 'coolant', 8: 'coolant',
           9: 'coolant', 60: 'pallet change'}

_AXES = 'XYZ'
_ANGLES = 'ABC'
_OFFSET_LETTERS = 'IJK'
# plane -> (first in-plane axis, second, normal): the arc turns from the first
# toward the second, positive about the normal (LinuxCNC: G18 is Z, X about +Y)
_PLANES = {'G17': (0, 1, 2), 'G18': (2, 0, 1), 'G19': (1, 2, 0)}


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _from_frame(R, p, v):
    """Compute p + R v for 3-tuples (R as row tuples): a point of frame (p, R) in its parent."""
    r0, r1, r2 = R
    return (p[0] + r0[0] * v[0] + r0[1] * v[1] + r0[2] * v[2],
            p[1] + r1[0] * v[0] + r1[1] * v[1] + r1[2] * v[2],
            p[2] + r2[0] * v[0] + r2[1] * v[1] + r2[2] * v[2])


def _to_frame(R, p, x):
    """Rᵀ (x − p): a point of the parent in frame (p, R)."""
    d0, d1, d2 = x[0] - p[0], x[1] - p[1], x[2] - p[2]
    return tuple(R[0][i] * d0 + R[1][i] * d1 + R[2][i] * d2 for i in range(3))


def _err(lineno, w, code, reason):
    return GCodeError(lineno, w[2], code, reason, w[3])


class _Interpreter:
    """Modal state of the machine while a program is read (all lengths SI)."""

    def __init__(self, setup: Setup, tip, R, tool: int):
        self.setup = setup
        self.offsets = {k: setup.work_offset(k) for k in range(1, 7)}
        self.offset_abc = {k: np.array(setup.work_offsets.get(k, (None, np.zeros(3)))[1], float)
                           for k in range(1, 7)}
        self.changed_offsets = False
        self.tip = tuple(float(v) for v in tip)   # tool tip in M [m] (floats: the hot path)
        self.R = _frozen(R)                    # M_R_T (read-only, shared by the blocks)
        self.tool = setup.tool_tip(tool) if tool else np.array(setup.no_tool)
        self.tool.setflags(write=False)
        self.motion = None                     # None (G80) | 'G0' | 'G1' | 'G2' | 'G3'
        self.plane = 'G17'
        self.unit = MM
        self.incremental = False
        self.arc_incremental = True            # G91.1
        self.inverse_time = False
        self.feed = None                       # G94 feed [m/s] (None: not set)
        self.feed_number = None                # the F number it came from, for pure rotations
        self.feed_note = ''                    # why no feed is set, for the error
        self.coord = 1
        self.blend = EXACT_STOP
        self._frame_changed()
        self.blocks = []

    # the tip and orientation expressed in the active work frame (the values an
    # omitted axis word keeps), recomputed when the frame or the tool changes
    def _frame_changed(self):
        p, RG = self.offsets[self.coord]
        self.pG, self.RG = tuple(float(v) for v in p), RG
        self.RGr = tuple(tuple(float(v) for v in row) for row in RG)
        self.work = list(_to_frame(self.RGr, self.pG, self.tip))
        self.abc = abc_from_rotation(RG.T @ self.R)

    # -------------------------------------------------------------- a line --
    def line(self, words, lineno: int, text: str):
        gs = {}
        ms = None
        val = {}
        for w in words:
            letter, v = w[0], w[1]
            if v is None:
                raise _err(lineno, w, 'UNSUPPORTED_WORD',
                           f'unsupported word {w[3]!r}: {_UNSUPPORTED_LETTERS.get(letter, "unknown letter")}')
            if letter == 'G':
                code10 = round(v * 10)
                if abs(v * 10 - code10) > 1e-3 or code10 not in _G:
                    hint = _G_HINT.get(code10, f'{w[3]} is not supported')
                    raise _err(lineno, w, 'UNSUPPORTED_WORD', f'unsupported word {w[3]!r}: {hint}')
                group, name = _G[code10]
                if group in gs:
                    raise _err(lineno, w, 'MODAL_CONFLICT',
                               f'{name} and {gs[group][0]} are in the same modal group ({group}) on one line')
                gs[group] = (name, w)
            elif letter == 'M':
                code = round(v)
                if abs(v - code) > 1e-4 or code not in _M:
                    what = _M_HINT.get(code)
                    hint = f'{what} control is not supported' if what else 'not supported'
                    raise _err(lineno, w, 'UNSUPPORTED_WORD', f'unsupported word {w[3]!r}: {hint}')
                if ms is not None:
                    raise _err(lineno, w, 'MODAL_CONFLICT',
                               f'{_M[code]} and {ms[0]} are in the same modal group (stopping) on one line')
                ms = (_M[code], w)
            elif letter == 'N':
                if 'N' in val:
                    raise _err(lineno, w, 'DUPLICATE_WORD', 'two N words on one line')
                if v < 0 or v != int(v):
                    raise _err(lineno, w, 'BAD_VALUE', f'line number {w[3]!r} is not a non-negative integer')
                val['N'] = w
            else:
                if letter in val:
                    raise _err(lineno, w, 'DUPLICATE_WORD', f'two {letter} words on one line '
                               f'({val[letter][3]!r} at column {val[letter][2]})')
                val[letter] = w
        if not gs and ms is None and len(val) <= ('N' in val):
            return False
        return self._execute(gs, ms, val, lineno, text, words[0][2])

    def _execute(self, gs, ms, val, lineno, text, col0):
        """Run one line's words in LinuxCNC's order; True after M2/M30."""
        used = {'N'}
        src = Source(lineno, col0, text)
        if gs:
            self._feed_mode_and_units(gs)
        if 'F' in val:
            w = val['F']
            used.add('F')
            if w[1] <= 0.0:
                raise _err(lineno, w, 'BAD_VALUE', f'feed {w[3]!r} must be > 0')
            if not self.inverse_time:           # G93: F is this line's inverse time
                self.feed = w[1] * self.unit / 60.0
                self.feed_number = w[1]
        # the line's motion: an explicit motion G word, or the modal one with axis words
        axis_words = [val[a] for a in 'XYZABC' if a in val]
        motion = self.motion
        nonmodal = None
        moves = False
        if gs:
            if 'motion' in gs:
                motion = None if gs['motion'][0] == 'G80' else gs['motion'][0]
            nonmodal = gs.get('nonmodal', (None,))[0]
        if nonmodal == 'G10':
            if 'motion' in gs and gs['motion'][0] != 'G80' and axis_words:
                raise _err(lineno, gs['motion'][1], 'AXIS_CONFLICT',
                           f'G10 and {gs["motion"][0]} on one line both take the axis words')
        elif axis_words:
            if motion is None:
                raise _err(lineno, axis_words[0], 'NO_MOTION_MODE',
                           f'axis word {axis_words[0][3]!r} without a motion mode (G0, G1, G2, G3)')
            moves = True
        elif motion in ('G2', 'G3') and 'motion' in gs and any(k in val for k in 'IJKR'):
            moves = True                        # a full circle: offsets and no axis words
        if 'P' in val:                          # at most one command takes P
            p_users = [u for u, on in (('G4', nonmodal == 'G4'), ('G10', nonmodal == 'G10'),
                                       ('G64', gs.get('path', (None,))[0] == 'G64'),
                                       (motion, moves and motion in ('G2', 'G3'))) if on]
            if len(p_users) > 1:
                raise _err(lineno, val['P'], 'MODAL_CONFLICT',
                           f'P word is ambiguous: both {p_users[0]} and {p_users[1]} take P on this line')
        if gs:
            self._modes(gs, nonmodal, val, used, lineno, src)
            if 'motion' in gs:
                self.motion = motion
        if moves:
            self._move(motion, gs, val, used, lineno, src)
        # stop
        end = False
        if ms is not None:
            if ms[0] in ('M0', 'M1'):
                self.blocks.append(Pause(ms[0] == 'M1', src))
            else:
                self.blocks.append(End(src))
                end = True
        if len(used) <= len(val):
            for letter, w in val.items():
                if letter not in used:
                    raise _err(lineno, w, 'UNUSED_WORD',
                               f'word {w[3]!r} is not used by any command on this line')
        return end

    def _feed_mode_and_units(self, gs):
        """G93/G94 and G20/G21, which come before F (a change clears the feed)."""
        if 'feed_mode' in gs:
            inverse = gs['feed_mode'][0] == 'G93'
            if inverse != self.inverse_time:
                self.feed = self.feed_number = None
                self.feed_note = f' again after {gs["feed_mode"][0]} changed the feed mode'
            self.inverse_time = inverse
        if 'units' in gs:
            unit = INCH if gs['units'][0] == 'G20' else MM
            if unit != self.unit and self.feed is not None:
                self.feed = self.feed_number = None
                self.feed_note = f' again after {gs["units"][0]} changed the units'
            self.unit = unit

    def _modes(self, gs, nonmodal, val, used, lineno, src):
        """The G words after F and before the motion: G4, plane, G43/G49, G54-G59,
        G61/G64, G90/G91, G90.1/G91.1, G10 L2.
        """
        unit = self.unit
        # dwell
        if nonmodal == 'G4':
            if 'P' not in val:
                raise _err(lineno, gs['nonmodal'][1], 'MISSING_WORD', 'G4 needs P (seconds)')
            w = val['P']
            if w[1] < 0:
                raise _err(lineno, w, 'BAD_VALUE', f'dwell {w[3]!r} must be >= 0 s')
            used.add('P')
            self.blocks.append(Dwell(w[1], src))
        # plane
        if 'plane' in gs:
            self.plane = gs['plane'][0]
        # tool length offset
        if 'tool' in gs:
            name, gw = gs['tool']
            if name == 'G49':
                self._set_tool(self.setup.no_tool)
            else:
                if 'H' not in val:
                    raise _err(lineno, gw, 'MISSING_WORD',
                               'G43 needs H<tool> (there is no T/M6 tool change to take the tool from)')
                w = val['H']
                h = w[1]
                if h != int(h) or h < 1:
                    raise _err(lineno, w, 'BAD_VALUE',
                               f'{w[3]!r}: H must be a tool number >= 1 (G49: no tool)')
                h = int(h)
                if h not in self.setup.tools:
                    known = ', '.join(str(k) for k in sorted(self.setup.tools)) or 'none'
                    raise _err(lineno, w, 'UNKNOWN_TOOL',
                               f'tool {h} is not in the tool table (known: {known})')
                used.add('H')
                self._set_tool(self.setup.tool_tip(h))
        # work offset
        if 'coord' in gs:
            self.coord = int(gs['coord'][0][1:]) - 53
            self._frame_changed()
        # path control
        if 'path' in gs:
            name, gw = gs['path']
            if name == 'G64':
                p = val.get('P')
                q = val.get('Q')
                if p is None:
                    if q is not None:
                        raise _err(lineno, q, 'MISSING_WORD', 'G64 Q needs P')
                    self.blend = Blend(tolerance=math.inf)
                else:
                    used.add('P')
                    if p[1] < 0:
                        raise _err(lineno, p, 'BAD_VALUE', f'blend tolerance {p[3]!r} must be >= 0')
                    naive = p[1]
                    if q is not None:
                        used.add('Q')
                        if q[1] < 0:
                            raise _err(lineno, q, 'BAD_VALUE', f'naive CAM tolerance {q[3]!r} must be >= 0')
                        naive = q[1]
                    self.blend = Blend(tolerance=p[1] * unit, naive_tolerance=naive * unit)
            else:
                self.blend = EXACT_STOP
        # distance modes
        if 'distance' in gs:
            self.incremental = gs['distance'][0] == 'G91'
        if 'arc_distance' in gs:
            self.arc_incremental = gs['arc_distance'][0] == 'G91.1'
        # G10 L2
        if nonmodal == 'G10':
            self._g10(gs['nonmodal'][1], val, used, lineno)

    def _set_tool(self, tip_P):
        tip_P = np.array(tip_P, float)
        tip_P.setflags(write=False)
        # the platform does not move: the tip of the new tool is elsewhere in M
        self.tip = tuple(float(v) for v in np.asarray(self.tip) + self.R @ (tip_P - self.tool))
        self.tool = tip_P
        self.work = list(_to_frame(self.RGr, self.pG, self.tip))

    def _g10(self, gw, val, used, lineno):
        if 'L' not in val:
            raise _err(lineno, gw, 'MISSING_WORD', 'G10 needs L2 (set a work offset)')
        lw = val['L']
        if lw[1] != 2:
            raise _err(lineno, lw, 'UNSUPPORTED_WORD', f'G10 {lw[3]} is not supported (only G10 L2)')
        if 'P' not in val:
            raise _err(lineno, gw, 'MISSING_WORD', 'G10 L2 needs P<0..6> (0: the active work offset)')
        pw = val['P']
        if pw[1] != int(pw[1]) or not 0 <= pw[1] <= 6:
            raise _err(lineno, pw, 'BAD_VALUE', f'G10 L2 {pw[3]}: P must be 0 (active) or 1..6 (G54..G59)')
        if 'R' in val:
            raise _err(lineno, val['R'], 'UNSUPPORTED_WORD',
                       'G10 L2 R (rotation about Z) is not supported: give the orientation with A B C')
        used.update('LP')
        k = int(pw[1]) or self.coord
        p, _ = self.offsets[k]
        p = p.copy()
        abc = self.offset_abc[k].copy()
        for i, a in enumerate(_AXES):
            if a in val:
                p[i] = val[a][1] * self.unit
                used.add(a)
        for i, a in enumerate(_ANGLES):
            if a in val:
                abc[i] = math.radians(val[a][1])
                used.add(a)
        self.offsets[k] = (p, rotation_abc(abc))
        self.offset_abc[k] = abc
        self.changed_offsets = True
        if k == self.coord:
            self._frame_changed()

    # ---------------------------------------------------------------- moves --
    def _target(self, val, used):
        """End of the move: (tip in M, xyz in the work frame [m], abc [rad] or None if unchanged)."""
        unit = self.unit
        work = list(self.work)
        tip = self.tip                          # exactly unchanged without X Y Z words
        for i, a in enumerate(_AXES):
            if a in val:
                v = val[a][1] * unit
                work[i] = work[i] + v if self.incremental else v
                used.add(a)
                tip = None
        if tip is None:
            tip = _from_frame(self.RGr, self.pG, work)
        abc = None
        if 'A' in val or 'B' in val or 'C' in val:
            abc = self.abc.copy()
            for i, a in enumerate(_ANGLES):
                if a in val:
                    v = math.radians(val[a][1])
                    abc[i] = abc[i] + v if self.incremental else v
                    used.add(a)
        return tip, work, abc

    def _move(self, motion, gs, val, used, lineno, src):
        mw = gs['motion'][1] if 'motion' in gs else next(val[a] for a in 'XYZABCIJKR' if a in val)
        tip_end, work, abc = self._target(val, used)
        R_end = self.R if abc is None else _frozen(self.RG @ rotation_abc(abc))
        feed = duration = None
        if motion != 'G0':
            if self.inverse_time:
                if 'F' not in val:
                    raise _err(lineno, mw, 'MISSING_FEED',
                               f'{motion} in inverse time (G93) needs F on its line')
                duration = 60.0 / val['F'][1]
            elif self.feed is None:
                raise _err(lineno, mw, 'MISSING_FEED',
                           f'{motion} without a feed: program F (units per minute){self.feed_note}')
            elif tip_end == self.tip and motion == 'G1':
                feed = math.radians(self.feed_number) / 60.0    # LinuxCNC: F in degrees per minute
            else:
                feed = self.feed
        if motion in ('G2', 'G3'):
            self.blocks.extend(self._arc(motion, mw, tip_end, work, R_end, feed, duration, val, used,
                                         lineno, src))
        elif tip_end == self.tip and (R_end is self.R or np.array_equal(R_end, self.R)):
            pass                                # no motion at all: nothing to plan
        else:
            self.blocks.append(Line(self.tip, tip_end, self.R, R_end, feed, rapid=motion == 'G0',
                                    duration=duration, tool=self.tool, blend=self.blend, source=src))
        self.tip, self.R, self.work = tip_end, R_end, work
        if abc is not None:
            self.abc = abc

    def _arc(self, motion, mw, tip_end, work, R_end, feed, duration, val, used, lineno, src):
        """The blocks of a G2/G3: [Arc], or [Arc, Line] when the end radius differs (see below)."""
        i1, i2, i3 = _PLANES[self.plane]
        unit = self.unit
        s = self.work
        su, sv, eu, ev = s[i1], s[i2], work[i1], work[i2]
        L1, L2, L3 = _OFFSET_LETTERS[i1], _OFFSET_LETTERS[i2], _OFFSET_LETTERS[i3]
        if L3 in val:
            raise _err(lineno, val[L3], 'UNUSED_WORD', f'{val[L3][3]!r}: {L3} is not an offset in the '
                       f'{self.plane} plane (use {L1} and {L2})')
        ccw = motion == 'G3'
        turns = 1
        if 'P' in val:
            pw = val['P']
            if pw[1] != int(pw[1]) or pw[1] < 1:
                raise _err(lineno, pw, 'BAD_VALUE',
                           f'{pw[3]!r}: the number of turns P must be an integer >= 1')
            turns = int(pw[1])
            used.add('P')
        chord = math.hypot(eu - su, ev - sv)
        has_ijk = L1 in val or L2 in val
        arc_end = None                          # the arc's own end when it is not the programmed one
        if 'R' in val:
            rw = val['R']
            used.add('R')
            if has_ijk:
                raise _err(lineno, rw, 'ARC_INVALID', 'an arc takes either R or I J K offsets, not both')
            r = rw[1] * unit
            ar = abs(r)
            if chord <= _SAME_POINT:
                raise _err(lineno, rw, 'ARC_INVALID',
                           'R-format arc with its end at its start: program a full circle with I J K')
            if ar < _RADIUS_TOL:
                raise _err(lineno, rw, 'ARC_INVALID', f'arc radius {rw[3]!r} is zero')
            half = chord / 2.0
            if half - ar > _RADIUS_TOL:
                raise _err(lineno, rw, 'ARC_INVALID', f'radius {rw[3]!r} is too small to reach the end point '
                           f'(chord {chord / unit:.6g})')
            half = min(half, ar)
            mu, mv = (su + eu) / 2.0, (sv + ev) / 2.0
            theta = math.atan2(ev - sv, eu - su) + (-math.pi / 2 if (not ccw) == (r > 0) else math.pi / 2)
            off = ar * math.cos(math.asin(half / ar))
            cu, cv = mu + off * math.cos(theta), mv + off * math.sin(theta)
        else:
            if not has_ijk:
                raise _err(lineno, mw, 'MISSING_WORD',
                           f'{motion} needs the centre ({L1} {L2}) or the radius (R)')
            if self.arc_incremental:
                cu = su + (val[L1][1] * unit if L1 in val else 0.0)
                cv = sv + (val[L2][1] * unit if L2 in val else 0.0)
            else:
                for L in (L1, L2):
                    if L not in val:
                        raise _err(lineno, mw, 'MISSING_WORD',
                                   f'{motion} in absolute arc centre mode (G90.1) needs both {L1} and {L2}')
                cu, cv = val[L1][1] * unit, val[L2][1] * unit
            used.update(L for L in (L1, L2) if L in val)
            r1 = math.hypot(su - cu, sv - cv)
            r2 = math.hypot(eu - cu, ev - cv)
            if r1 < _RADIUS_TOL or r2 < _RADIUS_TOL:
                raise _err(lineno, mw, 'ARC_INVALID',
                           f'zero-radius arc (r1 = {r1 / unit:.6g}, r2 = {r2 / unit:.6g})')
            abs_tol = _ARC_ABS_TOL[unit]
            err = abs(r1 - r2)
            if err > 100.0 * abs_tol or (err / max(r1, r2) > _SPIRAL_REL_TOL and err > abs_tol):
                raise _err(lineno, mw, 'ARC_RADIUS_MISMATCH',
                           f'radius to the end of the arc differs from the radius to its start: r1 = '
                           f'{r1 / unit:.6g}, r2 = {r2 / unit:.6g} (tolerance {abs_tol / unit:.4g}, or '
                           f'{_SPIRAL_REL_TOL:.1%} of the radius up to {100 * abs_tol / unit:.4g})')
            if chord > _SAME_POINT:
                # centre onto the chord's bisector: the arc then ends exactly at its end
                du, dv = (eu - su) / chord, (ev - sv) / chord
                t = (cu - (su + eu) / 2.0) * du + (cv - (sv + ev) / 2.0) * dv
                shift = abs(t)
                if shift > 100.0 * abs_tol or (shift / max(r1, r2) > _SPIRAL_REL_TOL and shift > abs_tol):
                    # too short a chord to move the centre (the end is off radially): keep the
                    # centre, end the arc at radius r1 and reach the end by a line of |r2 - r1|
                    a_e = math.atan2(ev - cv, eu - cu)
                    arc_end = list(work)
                    arc_end[i1], arc_end[i2] = cu + r1 * math.cos(a_e), cv + r1 * math.sin(a_e)
                else:
                    cu, cv = cu - t * du, cv - t * dv
        if chord <= _SAME_POINT:
            sweep = _TWO_PI
        else:
            a = (math.atan2(ev - cv, eu - cu) - math.atan2(sv - cv, su - cu)) % _TWO_PI
            sweep = a if ccw else (_TWO_PI - a) % _TWO_PI
            if sweep == 0.0:
                sweep = _TWO_PI
        sweep += _TWO_PI * (turns - 1)
        if not ccw:
            sweep = -sweep
        c = list(s)
        c[i1], c[i2] = cu, cv
        center, normal, helix = _from_frame(self.RGr, self.pG, c), self.RG[:, i3], work[i3] - s[i3]
        if arc_end is None:
            return [Arc(self.tip, tip_end, center, normal, sweep, helix, self.R, R_end, feed,
                        duration=duration, tool=self.tool, blend=self.blend, source=src)]
        mid = _from_frame(self.RGr, self.pG, arc_end)
        d_arc = d_line = None
        if duration is not None:                # G93: the time shared in proportion to the lengths
            l_arc, l_line = math.hypot(r1 * sweep, helix), math.dist(mid, tip_end)
            d_arc, d_line = duration * l_arc / (l_arc + l_line), duration * l_line / (l_arc + l_line)
        return [Arc(self.tip, mid, center, normal, sweep, helix, self.R, R_end, feed, duration=d_arc,
                    tool=self.tool, blend=self.blend, source=src),
                Line(mid, tip_end, R_end, R_end, feed, duration=d_line, tool=self.tool, blend=self.blend,
                     source=src)]


def _check_start(setup, start_tip, start_R, start_tool):
    tip = np.asarray(start_tip, dtype=float)
    R = np.asarray(start_R, dtype=float)
    if tip.shape != (3,) or not np.all(np.isfinite(tip)):
        raise ValueError(f'start_tip must be 3 finite numbers [m], got {start_tip!r}')
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) \
            or np.linalg.det(R) < 0:
        raise ValueError('start_R must be a 3x3 rotation matrix (M_R_T)')
    if start_tool != 0 and start_tool not in setup.tools:
        raise ValueError(f'start_tool {start_tool} is not in the tool table')
    return tip, R


def parse(text: str, setup: Setup, start_tip, start_R, start_tool: int = 0) -> Program:
    """Interpret a part program.

    text: the program (RS274/NGC subset, see docs/gcode.md); setup: work
    offsets and tool table (:func:`toolpath.load_setup`); start_tip: (3,) the
    tool tip of ``start_tool`` in M [m] before the first move; start_R: (3, 3)
    M_R_T there; start_tool: the tool whose offset is in force at the start
    (0: none, as G49).  The first move starts there.  Initial modes: G17 G21
    G40 G49 (or the start tool) G54 G61 G80 G90 G91.1 G94, no feed set.

    Returns a :class:`Program` whose blocks are in M, SI; raises
    :class:`GCodeError` (line:col, word, code, reason) for any unsupported
    word or malformed line, and ValueError for bad start arguments.
    """
    tip, R = _check_start(setup, start_tip, start_R, start_tool)
    it = _Interpreter(setup, tip, R, start_tool)
    lines = text.split('\n')
    if lines and lines[-1] == '':
        lines.pop()
    ended = None                 # (line, why) once M2/M30 or a closing '%' was read
    started = False              # a program line (not blank, not only comments) was read
    for lineno, raw in enumerate(lines, 1):
        line = raw[:-1] if raw.endswith('\r') else raw
        words = _lex(line, lineno)
        if words is None:        # '%'
            if started and ended is None:
                ended = (lineno, "the closing '%'")
            started = True
            continue
        if not words:
            continue
        started = True
        if ended is not None:
            raise GCodeError(lineno, words[0][2], 'AFTER_END',
                             f'{words[0][3]!r} after the end of the program ({ended[1]} on line {ended[0]})',
                             words[0][3])
        if it.line(words, lineno, line):
            ended = (lineno, 'M2/M30')
    if ended is None or ended[1] != 'M2/M30':
        it.blocks.append(End(Source(max(len(lines), 1), 1, '')))
    out_setup = setup
    if it.changed_offsets:
        out_setup = Setup(machine_origin=setup.machine_origin,
                          work_offsets={k: (it.offsets[k][0], it.offset_abc[k]) for k in range(1, 7)},
                          tools=setup.tools, no_tool=setup.no_tool)
    return Program(tuple(it.blocks), out_setup, len(lines), text)
