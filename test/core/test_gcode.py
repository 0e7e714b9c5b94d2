"""The G-code interpreter (hexapod_control.gcode): words, modes, frames, rejections.

Expected values are computed by hand in the tests (LinuxCNC's documented
semantics), not by the interpreter's own helpers.
"""
import math

import numpy as np
import pytest

from hexapod_control import gcode, toolpath
from hexapod_control.gcode import GCodeError, parse
from hexapod_control.toolpath import Arc, Dwell, End, Line, Pause, Setup

MM = 1e-3
S2 = math.sqrt(0.5)


def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


SETUP = Setup(
    machine_origin=(0.0, 0.3, 0.0),
    work_offsets={
        1: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        2: ((0.1, 0.0, 0.05), (0.0, 0.0, math.radians(90))),     # G55: shifted, turned 90° about Z
        3: ((0.0, 0.0, 0.0), (math.radians(30), 0.0, 0.0)),      # G56: tilted 30° about X
    },
    tools={1: (0.0, 0.0, -0.35), 2: (0.01, 0.0, -0.4)},
)


def run(text, tip=(0.0, 0.0, 0.0), R=None, tool=0, setup=SETUP):
    return parse(text, setup, np.array(tip, float), np.eye(3) if R is None else R, tool)


def moves(text, **kw):
    return [b for b in run(text, **kw).blocks if isinstance(b, (Line, Arc))]


def rejected(text, **kw):
    with pytest.raises(GCodeError) as ei:
        run(text, **kw)
    return ei.value


def arc_point(a: Arc, frac):
    """Point at fraction ``frac`` of an Arc, by Rodrigues' rotation (independent of the parser)."""
    n = a.normal
    d = a.start - a.center
    d_par = np.dot(d, n) * n
    d_perp = d - d_par
    t = a.sweep * frac
    rot = d_perp * math.cos(t) + np.cross(n, d_perp) * math.sin(t)
    return a.center + d_par + rot + a.helix * frac * n


# ----------------------------------------------------------- single words --

@pytest.mark.parametrize('text, end_mm, feed, rapid', [
    ('G0 X10', (10, 0, 0), None, True),
    ('G0 X10 Y-2.5 Z.5', (10, -2.5, 0.5), None, True),
    ('G1 X10 F600', (10, 0, 0), 600 * MM / 60, False),
    ('g1 x10 f600', (10, 0, 0), 600 * MM / 60, False),                  # lower case
    ('G01 X 10 F600', (10, 0, 0), 600 * MM / 60, False),                # G01, space before a number
    ('N10 G1 X+10. F600', (10, 0, 0), 600 * MM / 60, False),            # line number, sign, point
    ('G21 G1 X10 F600', (10, 0, 0), 600 * MM / 60, False),
    ('G20 G1 X1 F10', (25.4, 0, 0), 10 * 0.0254 / 60, False),
    ('G1X10Y5F600', (10, 5, 0), 600 * MM / 60, False),                  # no spaces
])
def test_linear_moves(text, end_mm, feed, rapid):
    (m,) = moves(text)
    assert isinstance(m, Line)
    np.testing.assert_allclose(m.start, 0.0)
    np.testing.assert_allclose(m.end, np.array(end_mm) * MM, atol=1e-15)
    assert m.rapid is rapid
    assert m.feed == (None if feed is None else pytest.approx(feed, rel=1e-12))
    assert m.duration is None
    np.testing.assert_array_equal(m.R_start, np.eye(3))
    np.testing.assert_array_equal(m.R_end, np.eye(3))


@pytest.mark.parametrize('text, block', [
    ('G4 P1.5', Dwell(1.5)),
    ('G4 P0', Dwell(0.0)),
    ('M0', Pause(False)),
    ('M1', Pause(True)),
])
def test_events(text, block):
    blocks = run(text).blocks
    assert type(blocks[0]) is type(block)
    assert blocks[0].__dict__.keys() == block.__dict__.keys()
    for k in block.__dict__:
        if k != 'source':
            assert getattr(blocks[0], k) == getattr(block, k)
    assert blocks[0].source.line == 1
    assert isinstance(blocks[-1], End) and len(blocks) == 2


@pytest.mark.parametrize('end_word', ['M2', 'M30', 'M02'])
def test_program_end_word(end_word):
    p = run(f'G0 X1\n{end_word}\n\n(after the end: only comments)\n%\n')
    assert [type(b) for b in p.blocks] == [Line, End]
    assert p.blocks[-1].source.line == 2
    assert p.lines == 5


def test_program_without_end_ends_at_its_last_line():
    p = run('G0 X1\nG0 X2\n')
    assert [type(b) for b in p.blocks] == [Line, Line, End]
    assert p.blocks[-1].source.line == 2 and p.lines == 2


def test_percent_delimited_program():
    p = run('%\nG0 X1\n%\n')
    assert [type(b) for b in p.blocks] == [Line, End]


def test_dwell_comes_before_the_motion_of_its_line_and_pause_after():
    # LinuxCNC's order of execution: dwell (14) before motion (24) before stop (25)
    blocks = run('G1 F100 X1 G4 P2 M0').blocks
    assert [type(b) for b in blocks] == [Dwell, Line, Pause, End]


@pytest.mark.parametrize('text, tol, naive', [
    ('G61', None, None),
    ('G61.1', None, None),
    ('G64', math.inf, None),
    ('G64 P0.1', 0.1 * MM, 0.1 * MM),             # Q defaults to P (LinuxCNC)
    ('G64 P0.1 Q0.05', 0.1 * MM, 0.05 * MM),
    ('G20 G64 P0.001', 0.001 * 0.0254, 0.001 * 0.0254),
    ('G64 P0', 0.0, 0.0),
])
def test_blend_modes(text, tol, naive):
    (m,) = moves(text + '\nG1 X1 F100')
    assert m.blend.tolerance == (tol if tol is None or math.isinf(tol) else pytest.approx(tol))
    assert m.blend.naive_tolerance == (naive if naive is None else pytest.approx(naive))
    assert m.blend.exact is (tol is None or tol == 0.0)


def test_default_blend_is_exact_stop_and_blend_mode_persists():
    m = moves('G1 X1 F100\nG64 P0.02\nX2\nY3\nG61\nX0')
    assert m[0].blend.exact
    assert m[1].blend.tolerance == pytest.approx(0.02 * MM)
    assert m[2].blend.tolerance == pytest.approx(0.02 * MM)
    assert m[3].blend.exact


@pytest.mark.parametrize('text', ['G40', 'G80', 'G17 G21 G40 G49 G80 G90 G94 G91.1 G54 G61'])
def test_preamble_words_are_accepted(text):
    assert [type(b) for b in run(text).blocks] == [End]


# ------------------------------------------------------------------ modes --

def test_modal_carry_over():
    m = moves('G21 G90 G1 X10 F600\nY5\nG0 Z2\nX0\nG1 Y0\nG20\nG1 X1 F10\nY1')
    ends = [tuple(np.round(x.end / MM, 9)) for x in m]
    assert ends == [(10, 0, 0), (10, 5, 0), (10, 5, 2), (0, 5, 2), (0, 0, 2), (25.4, 0, 2), (25.4, 25.4, 2)]
    assert [x.rapid for x in m] == [False, False, True, True, False, False, False]
    assert m[1].feed == pytest.approx(0.01) and m[4].feed == pytest.approx(0.01)    # F persists past G0
    assert m[6].feed == pytest.approx(10 * 0.0254 / 60)
    for a, b in zip(m, m[1:]):
        np.testing.assert_array_equal(a.end, b.start)                             # a connected path


def test_incremental_lines():
    m = moves('G91 G1 X1 Y2 F100\nX1\nZ-3\nG90 X0')
    np.testing.assert_allclose([x.end / MM for x in m], [[1, 2, 0], [2, 2, 0], [2, 2, -3], [0, 2, -3]],
                               atol=1e-12)


def test_motion_starts_at_the_start_pose():
    tip = (0.01, -0.02, 0.03)
    R = Rx(0.1) @ Rz(-0.2)
    (m,) = moves('G1 Z5 F100', tip=tip, R=R)
    np.testing.assert_allclose(m.start, tip, atol=1e-15)
    np.testing.assert_allclose(m.end, (0.01, -0.02, 0.005), atol=1e-15)      # X Y omitted: kept
    np.testing.assert_allclose(m.R_start, R, atol=1e-15)
    np.testing.assert_allclose(m.R_end, R, atol=1e-15)                       # A B C omitted: kept


def test_a_line_without_motion_is_no_block():
    assert [type(b) for b in run('G1 X0 F100').blocks] == [End]       # already there
    assert [type(b) for b in run('G1 X0 A0 B0 C0 F100').blocks] == [End]
    assert [type(b) for b in run('G1 F100\nG0\nF200').blocks] == [End]


# ---------------------------------------------------------------- arcs --

def _quarter(text):
    """Arcs of a program that first goes to X10 (start of the arcs)."""
    return [b for b in moves('G1 F100 X10\n' + text) if isinstance(b, Arc)]


@pytest.mark.parametrize('text, sweep, mid_mm', [
    # XY (G17): from (10, 0) to (0, 10) about the origin; G3 counterclockwise from +Z
    ('G3 X0 Y10 I-10 J0', math.pi / 2, (10 * S2, 10 * S2, 0)),
    ('G2 X0 Y10 I-10 J0', -3 * math.pi / 2, (-10 * S2, -10 * S2, 0)),
    ('G3 X0 Y10 I-10', math.pi / 2, (10 * S2, 10 * S2, 0)),                 # J omitted: 0 (G91.1)
    ('G90.1 G3 X0 Y10 I0 J0', math.pi / 2, (10 * S2, 10 * S2, 0)),          # absolute centre
    ('G91 G3 X-10 Y10 I-10 J0', math.pi / 2, (10 * S2, 10 * S2, 0)),        # incremental end
    ('G91 G2 X-10 Y10 R10', -math.pi / 2, (10 - 10 * S2, 10 - 10 * S2, 0)),  # incremental, R format
    ('G91 G90.1 G3 X-10 Y10 I0 J0', math.pi / 2, (10 * S2, 10 * S2, 0)),    # G90.1 ignores G91
    # R format: R > 0 the short arc, R < 0 the long one
    ('G2 X0 Y10 R10', -math.pi / 2, (10 - 10 * S2, 10 - 10 * S2, 0)),       # centre (10, 10)
    ('G2 X0 Y10 R-10', -3 * math.pi / 2, (-10 * S2, -10 * S2, 0)),          # centre (0, 0)
    ('G3 X0 Y10 R10', math.pi / 2, (10 * S2, 10 * S2, 0)),                  # centre (0, 0)
    ('G3 X0 Y10 R-10', 3 * math.pi / 2, (10 + 10 * S2, 10 + 10 * S2, 0)),   # centre (10, 10)
    # XZ (G18): LinuxCNC turns from Z toward X, G2 clockwise seen from +Y:
    # from +X to +Z is a quarter turn clockwise about +Y
    ('G18 G2 X0 Z10 I-10 K0', -math.pi / 2, (10 * S2, 0, 10 * S2)),
    ('G18 G3 X0 Z10 I-10 K0', 3 * math.pi / 2, (-10 * S2, 0, -10 * S2)),
    ('G18 G2 X0 Z10 R10', -math.pi / 2, (10 * S2, 0, 10 * S2)),             # the short one: centre 0
    ('G18 G3 X0 Z10 R10', math.pi / 2, (10 - 10 * S2, 0, 10 - 10 * S2)),    # centre (10, 0, 10)
])
def test_arc_sense_and_midpoint(text, sweep, mid_mm):
    (a,) = _quarter(text)
    assert a.sweep == pytest.approx(sweep, abs=1e-12)
    np.testing.assert_allclose(arc_point(a, 0.5), np.array(mid_mm) * MM, atol=1e-12)
    np.testing.assert_allclose(arc_point(a, 1.0), a.end, atol=1e-12)
    np.testing.assert_allclose(a.start, (0.01, 0, 0), atol=1e-15)
    assert a.helix == 0.0
    assert a.feed == pytest.approx(100 * MM / 60)


def test_arc_normals_of_the_planes():
    assert tuple(_quarter('G17 G3 X0 Y10 I-10')[0].normal) == (0, 0, 1)
    assert tuple(_quarter('G18 G3 X0 Z10 I-10')[0].normal) == (0, 1, 0)
    a = moves('G1 F100 Y10\nG19 G3 Y0 Z10 J-10 K0')[1]    # YZ: from Y toward Z about +X
    assert tuple(a.normal) == (1, 0, 0)
    assert a.sweep == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(arc_point(a, 0.5), np.array((0, 10 * S2, 10 * S2)) * MM, atol=1e-12)


@pytest.mark.parametrize('text, sweep', [
    ('G2 I-10', -2 * math.pi),
    ('G3 I-10 J0', 2 * math.pi),
    ('G2 X10 Y0 I-10', -2 * math.pi),       # end = start
    ('G2 I-10 P3', -6 * math.pi),           # P: full turns
    ('G3 X0 Y10 I-10 P2', 2 * math.pi + math.pi / 2),
])
def test_full_circles_and_turns(text, sweep):
    (a,) = _quarter(text)
    assert a.sweep == pytest.approx(sweep)
    assert a.radius == pytest.approx(0.01)
    assert a.length == pytest.approx(0.01 * abs(sweep))
    np.testing.assert_allclose(arc_point(a, 1.0), a.end, atol=1e-12)


@pytest.mark.parametrize('text, sweep, helix_mm', [
    ('G3 X0 Y10 Z-5 I-10', math.pi / 2, -5),
    ('G2 Z-1 I-10', -2 * math.pi, -1),                  # a full helical turn
    ('G2 Z-3 I-10 P3', -6 * math.pi, -3),
    ('G18 G2 X0 Z10 Y4 I-10', -math.pi / 2, 4),         # helix along Y in G18
])
def test_helix(text, sweep, helix_mm):
    (a,) = _quarter(text)
    assert a.sweep == pytest.approx(sweep)
    assert a.helix == pytest.approx(helix_mm * MM)
    np.testing.assert_allclose(arc_point(a, 1.0), a.end, atol=1e-12)
    assert a.length == pytest.approx(math.hypot(0.01 * abs(sweep), helix_mm * MM))


def test_arc_within_linuxcnc_tolerance_is_accepted_and_exact():
    # end radius 10.01 against 10: 0.01 mm < 2·0.01·√2 mm
    (a,) = _quarter('G3 X0 Y10.01 I-10')
    np.testing.assert_allclose(a.end, (0, 0.01001, 0), atol=1e-15)             # the programmed end
    d_end = a.end - a.center
    assert np.linalg.norm(d_end) == pytest.approx(a.radius, abs=1e-12)       # on the (corrected) circle
    np.testing.assert_allclose(arc_point(a, 1.0), a.end, atol=1e-12)
    assert np.linalg.norm(a.center) < 0.01 * MM                              # centre moved < 0.01 mm


@pytest.mark.parametrize('text, sweep, end_mm', [
    ('G3 X10.02 Y0 I-10', 2 * math.pi, (10.02, 0, 0)),          # radially off, same angle: a full circle
    ('G2 X10.02 Y0 I-10', -2 * math.pi, (10.02, 0, 0)),
    ('G3 X10.02 Y0.001 I-10', 0.001 / 10.02, (10.02, 0.001, 0)),  # a hair ahead: a hair of an arc
])
def test_arc_ending_off_radially_gets_a_short_line_to_its_end(text, sweep, end_mm):
    # a chord too short to move the centre onto its bisector: the arc keeps the programmed
    # centre and its start radius, a line of r2 - r1 = 0.02 mm reaches the programmed end
    a, line = moves('G1 F100 X10\n' + text)[1:]
    assert isinstance(a, Arc) and isinstance(line, Line)
    np.testing.assert_allclose(a.center, 0.0, atol=1e-15)
    assert a.sweep == pytest.approx(sweep, rel=1e-6)
    assert np.linalg.norm(a.end - a.center) == pytest.approx(0.01, abs=1e-15)
    np.testing.assert_allclose(arc_point(a, 1.0), a.end, atol=1e-12)
    np.testing.assert_array_equal(line.start, a.end)
    np.testing.assert_allclose(line.end, np.array(end_mm) * MM, atol=1e-15)
    assert line.length == pytest.approx(0.02 * MM, rel=1e-3)
    assert line.feed == a.feed == pytest.approx(100 * MM / 60)


def test_arc_ending_off_radially_in_inverse_time_shares_the_time():
    a, line = moves('G1 F100 X10\nG93 G3 X10.02 Y0 I-10 F1')[1:]
    assert a.duration + line.duration == pytest.approx(60.0)
    assert line.duration / a.duration == pytest.approx(0.02 / (2 * math.pi * 10))


def test_a_big_arc_may_miss_by_its_relative_tolerance():
    # radius 1000 mm, end 0.5 mm off: 0.05 % of the radius and < 100 · 0.028 mm: LinuxCNC accepts
    (a,) = moves('G1 F100 X1000\nG3 X0 Y1000.5 I-1000')[1:]
    assert a.sweep == pytest.approx(math.pi / 2, rel=1e-3)


def test_arc_in_a_rotated_work_frame():
    # G56 is tilted 30° about X: a G17 arc turns about the frame's z axis
    (a,) = [b for b in moves('G56 G1 F100 X10 Y0 Z0\nG3 X0 Y10 I-10') if isinstance(b, Arc)]
    R = Rx(math.radians(30))
    np.testing.assert_allclose(a.normal, R[:, 2], atol=1e-15)
    np.testing.assert_allclose(a.end, R @ (0, 0.01, 0), atol=1e-15)
    np.testing.assert_allclose(arc_point(a, 0.5), R @ (0.01 * S2, 0.01 * S2, 0), atol=1e-12)


# ---------------------------------------------------------------- feeds --

def test_inverse_time_feed():
    m = moves('G93 G1 X10 F2\nG2 X0 Y10 I-10 F0.5\nG0 X0 Y0\nG94 G1 X5 F300')
    assert [x.duration for x in m] == [30.0, 120.0, None, None]
    assert [x.feed for x in m[:3]] == [None, None, None]
    assert m[3].feed == pytest.approx(300 * MM / 60)


@pytest.mark.parametrize('text, line, col', [
    ('G1 X1', 1, 1),
    ('X1 G1', 1, 4),
    ('G0 X1\nG1 X2', 2, 1),
    ('G93 G1 X1 F1\nX2', 2, 1),                      # F on every G93 motion line
    ('G93 G1 X1 F1\nG94 G1 X2', 2, 5),               # G94 needs a new F
    ('G1 X1 F100\nG20\nX2', 3, 1),                   # so do new units
    ('G2 X10 Y0 R5', 1, 1),
])
def test_missing_feed(text, line, col):
    e = rejected(text)
    assert (e.code, e.line, e.col) == ('MISSING_FEED', line, col)


def test_pure_rotation_feed_is_degrees_per_minute():
    (m,) = moves('G1 A10 F600')
    np.testing.assert_array_equal(m.start, m.end)
    assert m.feed == pytest.approx(math.radians(600) / 60)          # 10 °/s
    np.testing.assert_allclose(m.R_end, Rx(math.radians(10)), atol=1e-15)


# ---------------------------------------------------------- orientation --

@pytest.mark.parametrize('text, R', [
    ('G1 F100 A10', Rx(math.radians(10))),
    ('G1 F100 B-20', Ry(math.radians(-20))),
    ('G1 F100 C45', Rz(math.radians(45))),
    ('G1 F100 A10 B20 C30', Rz(math.radians(30)) @ Ry(math.radians(20)) @ Rx(math.radians(10))),
    ('G1 F100 A10\nB20', Ry(math.radians(20)) @ Rx(math.radians(10))),        # A kept
    ('G91 G1 F100 A10\nA10', Rx(math.radians(20))),                           # incremental
    ('G56 G1 F100 A0', Rx(math.radians(30))),                                 # in the tilted frame
    ('G56 G1 F100 A-30', np.eye(3)),
])
def test_orientation(text, R):
    m = moves(text)
    np.testing.assert_allclose(m[-1].R_end, R, atol=1e-12)
    np.testing.assert_array_equal(m[0].R_start, np.eye(3))


# --------------------------------------------------------------- frames --

def test_rotated_work_offset_with_tool_lands_the_tip_by_hand():
    # G55: origin (0.1, 0, 0.05) m in M, turned +90° about Z; tool 1 tip (0, 0, -0.35) in P.
    # X10 Y0 Z5 mm in G55 is (0.1 + 0, 0 + 0.01, 0.05 + 0.005) in M.
    p = run('G55 G43 H1\nG0 X10 Y0 Z5\nG1 F100 Y-20')
    a, b = [x for x in p.blocks if isinstance(x, Line)]
    np.testing.assert_allclose(a.end, (0.1, 0.01, 0.055), atol=1e-15)
    np.testing.assert_allclose(b.end, (0.1 + 0.02, 0.01, 0.055), atol=1e-15)   # work -Y is M +X
    np.testing.assert_array_equal(a.tool, (0, 0, -0.35))
    # the machine's start: tip of no tool at the M origin; with tool 1 the tip is 0.35 m lower
    np.testing.assert_allclose(a.start, (0, 0, -0.35), atol=1e-15)
    # the platform pose: p_o in W = origin + W_R_M tip - W_R_P tool, W_R_M: (x, y, z)_M -> (x, z, -y)_W
    p_o, R_W_P = SETUP.tip_to_platform(a.end, a.R_end, a.tool)
    np.testing.assert_allclose(p_o, (0.1, 0.3 + 0.055 + 0.35, -0.01), atol=1e-15)


def test_tilted_work_offset_with_orientation():
    # G56: tilted 30° about X.  Y10 in G56 is (0, 10 cos30, 10 sin30) mm in M; B90 turns the
    # tool about the frame's Y: M_R_T = Rx(30°) Ry(90°)
    (m,) = moves('G56 G1 F100 X0 Y10 Z0 A0 B90 C0')
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(m.end, (0, 0.01 * c, 0.01 * s), atol=1e-15)
    np.testing.assert_allclose(m.R_end, [[0, 0, 1], [s, c, 0], [-c, s, 0]], atol=1e-15)
    # A omitted keeps the tool's A in G56, which is -30° (the tool is level in M at the start)
    (m,) = moves('G56 G1 F100 B90')
    np.testing.assert_allclose(m.R_end, Rx(math.radians(30)) @ Ry(math.radians(90)) @ Rx(math.radians(-30)),
                               atol=1e-15)


def test_tool_change_moves_the_tip_not_the_platform():
    m = moves('G1 F100 X10\nG43 H2\nX20\nG49\nX30', R=Rz(math.radians(90)))
    # R = Rz(90°): tool 2's tip (0.01, 0, -0.4) in P is (0, 0.01, -0.4) from p_o in M
    np.testing.assert_allclose(m[1].start, (0.01, 0.01, -0.4), atol=1e-15)
    np.testing.assert_allclose(m[1].end, (0.02, 0.01, -0.4), atol=1e-15)      # X20 of the new tip
    np.testing.assert_allclose(m[2].start, (0.02, 0.0, 0.0), atol=1e-15)      # G49: back to no_tool
    for before, after in zip(m, m[1:]):                                       # the platform did not move
        np.testing.assert_allclose(SETUP.tip_to_platform(before.end, before.R_end, before.tool)[0],
                                   SETUP.tip_to_platform(after.start, after.R_start, after.tool)[0],
                                   atol=1e-15)


_C30, _S30 = math.cos(math.radians(30)), math.sin(math.radians(30))


@pytest.mark.parametrize('text, R, start, end', [
    # G43 on the motion's line takes effect before the motion (LinuxCNC's order)
    ('G43 H1 G1 F100 X10', np.eye(3), (0, 0, -0.35), (0.01, 0, -0.35)),
    # the tool tilted 30° about X: tool 2's tip (0.01, 0, -0.4) in P is
    # (0.01, 0.4 sin30, -0.4 cos30) from pₒ in M; Y and Z omitted keep the NEW tip's
    ('G1 F100 X10\nG43 H2\nX30', Rx(math.radians(30)), (0.02, 0.4 * _S30, -0.4 * _C30),
     (0.03, 0.4 * _S30, -0.4 * _C30)),
    # one tool to another, no G49 between: the tip moves by the difference (0.01, 0, -0.05)
    ('G43 H1\nG1 F100 X10\nG43 H2\nY10', np.eye(3), (0.02, 0, -0.4), (0.02, 0.01, -0.4)),
    # incremental: the next move counts from the new tool's tip
    ('G91 G1 F100 X10\nG43 H1\nX10', np.eye(3), (0.01, 0, -0.35), (0.02, 0, -0.35)),
])
def test_mid_program_tool_change_starts_the_next_move_at_the_new_tip(text, R, start, end):
    m = moves(text, R=R)
    np.testing.assert_allclose(m[-1].start, start, atol=1e-15)
    np.testing.assert_allclose(m[-1].end, end, atol=1e-15)
    np.testing.assert_array_equal(m[-1].R_start, R)
    for before, after in zip(m, m[1:]):                # the platform stands where it stood
        np.testing.assert_allclose(SETUP.tip_to_platform(before.end, before.R_end, before.tool)[0],
                                   SETUP.tip_to_platform(after.start, after.R_start, after.tool)[0],
                                   atol=1e-15)


def test_start_tool():
    (m,) = moves('G1 F100 Z-400', tool=1, tip=(0, 0, -0.35))
    np.testing.assert_array_equal(m.tool, (0, 0, -0.35))
    np.testing.assert_allclose(m.end, (0, 0, -0.4), atol=1e-15)


def test_g10_l2_then_g55():
    # set G55 to (100, 0, 0) mm turned 90° about Z (ABC in degrees), then use it
    p = run('G10 L2 P2 X100 Y0 Z0 A0 B0 C90\nG55 G0 X10 Y0 Z0\nM2')
    (m,) = [b for b in p.blocks if isinstance(b, Line)]
    np.testing.assert_allclose(m.end, (0.1, 0.01, 0.0), atol=1e-15)
    pos, R = p.setup.work_offset(2)
    np.testing.assert_allclose(pos, (0.1, 0, 0), atol=1e-15)
    np.testing.assert_allclose(R, Rz(math.radians(90)), atol=1e-15)
    np.testing.assert_allclose(SETUP.work_offset(2)[0], (0.1, 0, 0.05))       # the input is untouched
    assert run('G0 X1').setup is SETUP                                         # no G10: the same setup


@pytest.mark.parametrize('k, g', [(1, 'G54'), (2, 'G55'), (3, 'G56'), (4, 'G57'), (5, 'G58'), (6, 'G59')])
def test_each_work_offset_is_selected(k, g):
    # give frame k a distinct origin, select it, move to its origin
    (m,) = moves(f'G10 L2 P{k} X{k} Y{-k} Z{2 * k} A0 B0 C0\n{g} G0 X0 Y0 Z0')
    np.testing.assert_allclose(m.end, np.array((k, -k, 2 * k)) * MM, atol=1e-15)


def test_motion_on_the_end_line_runs_before_the_end():
    p = run('G1 F100 X1 M2')
    assert [type(b) for b in p.blocks] == [Line, End]


def test_g10_l2_keeps_omitted_values_ignores_g91_and_reads_units():
    p = run('G91 G20 G10 L2 P2 X1')
    pos, R = p.setup.work_offset(2)
    np.testing.assert_allclose(pos, (0.0254, 0, 0.05), atol=1e-15)           # Y Z kept, absolute
    np.testing.assert_allclose(R, Rz(math.radians(90)), atol=1e-15)           # C kept


def test_g10_l2_on_the_active_frame_keeps_the_machine_position():
    # P0 = the active frame; the tip does not move, so an omitted X keeps its place in M
    m = moves('G1 F100 X10 Y10\nG10 L2 P0 X5\nG1 Y0\nX0')
    np.testing.assert_allclose(m[1].start, (0.01, 0.01, 0), atol=1e-15)
    np.testing.assert_allclose(m[1].end, (0.01, 0.0, 0), atol=1e-15)
    np.testing.assert_allclose(m[2].end, (0.005, 0.0, 0), atol=1e-15)         # X0 of the new frame


def test_work_offset_switch_keeps_the_machine_position():
    m = moves('G1 F100 X10\nG55\nY0\nG54 X0')
    np.testing.assert_allclose(m[1].start, (0.01, 0, 0), atol=1e-15)
    # in G55 the tip (0.01, 0, 0) M is work ((0 - 0), -(0.01 - 0.1), -0.05) = (0, 0.09, -0.05);
    # Y0 -> x_M = 0.1
    np.testing.assert_allclose(m[1].end, (0.1, 0, 0), atol=1e-15)
    np.testing.assert_allclose(m[2].end, (0.0, 0, 0), atol=1e-15)


# -------------------------------------------------------------- comments --

@pytest.mark.parametrize('text', [
    '(start) G1 X1 F100 (mid) ; the rest (is a comment',
    'G1 (x) X1 F100;',
    '; only a comment\nG1 X1 F100\n()\n\n   \n',
    'G1 X1 F100 (nested-looking ; is fine)',
    'G1 X1 F100\r\n',
])
def test_comments(text):
    (m,) = moves(text)
    np.testing.assert_allclose(m.end, (0.001, 0, 0))


def test_source_points_at_the_line():
    m = moves('(header)\n  N5 G1 X1 F100\nX2')
    assert (m[0].source.line, m[0].source.col, m[0].source.text) == (2, 3, '  N5 G1 X1 F100')
    assert (m[1].source.line, m[1].source.col) == (3, 1)


# ------------------------------------------------------------- rejections --

@pytest.mark.parametrize('text, line, col, code, word', [
    ('G1 X1 F100 T1', 1, 12, 'UNSUPPORTED_WORD', 'T1'),
    ('S1000 M3', 1, 1, 'UNSUPPORTED_WORD', 'S1000'),
    ('G1 X1 F100\nM3', 2, 1, 'UNSUPPORTED_WORD', 'M3'),
    ('M6', 1, 1, 'UNSUPPORTED_WORD', 'M6'),
    ('M8', 1, 1, 'UNSUPPORTED_WORD', 'M8'),
    ('G28', 1, 1, 'UNSUPPORTED_WORD', 'G28'),
    ('G0 X0\n G41 D1', 2, 2, 'UNSUPPORTED_WORD', 'G41'),
    ('G81 X1 Y1 Z-1 R1', 1, 1, 'UNSUPPORTED_WORD', 'G81'),
    ('G53 G0 X0', 1, 1, 'UNSUPPORTED_WORD', 'G53'),
    ('G92 X0', 1, 1, 'UNSUPPORTED_WORD', 'G92'),
    ('G18.1', 1, 1, 'UNSUPPORTED_WORD', 'G18.1'),
    ('G1 E5', 1, 4, 'UNSUPPORTED_WORD', 'E5'),
    ('G0 U1', 1, 4, 'UNSUPPORTED_WORD', 'U1'),
    ('O100 sub', 1, 1, 'UNSUPPORTED_WORD', 'O100'),
    ('#1 = 5', 1, 1, 'UNSUPPORTED_WORD', '#1'),
    ('G1 X#1 F100', 1, 4, 'UNSUPPORTED_WORD', 'X#1'),
    ('G1 X[1+2] F100', 1, 4, 'UNSUPPORTED_WORD', 'X[1+2]'),
    ('/G1 X1 F100', 1, 1, 'UNSUPPORTED_WORD', '/'),
    ('G10 L1 P1 Z1', 1, 5, 'UNSUPPORTED_WORD', 'L1'),
    ('G10 L2 P1 R30', 1, 11, 'UNSUPPORTED_WORD', 'R30'),
    ('G1 X1.2.3 F100', 1, 4, 'MALFORMED', 'X1.2.3'),
    ('G1 X F100', 1, 4, 'MALFORMED', 'X'),
    ('G1 X- 1 F100', 1, 4, 'MALFORMED', 'X'),
    ('G1 X1 F100 (unclosed', 1, 12, 'MALFORMED', '('),
    ('G1 X1 F100)', 1, 11, 'MALFORMED', ')'),
    ('G1 X1 (a (b) c) F100', 1, 10, 'MALFORMED', '('),
    ('G1 X1 F100 * 2', 1, 12, 'MALFORMED', '*'),
    ('1.5', 1, 1, 'MALFORMED', '1.5'),
    ('G1 X1 F100 %', 1, 12, 'MALFORMED', '%'),
    ('G1 X1 X2 F100', 1, 7, 'DUPLICATE_WORD', 'X2'),
    ('G1 F100 F200 X1', 1, 9, 'DUPLICATE_WORD', 'F200'),
    ('G0 G1 X1', 1, 4, 'MODAL_CONFLICT', 'G1'),
    ('G20 G21', 1, 5, 'MODAL_CONFLICT', 'G21'),
    ('G17 G18', 1, 5, 'MODAL_CONFLICT', 'G18'),
    ('G54 G55', 1, 5, 'MODAL_CONFLICT', 'G55'),
    ('G43 H1 G49', 1, 8, 'MODAL_CONFLICT', 'G49'),
    ('G61 G64', 1, 5, 'MODAL_CONFLICT', 'G64'),
    ('G90 G91', 1, 5, 'MODAL_CONFLICT', 'G91'),
    ('G93 G94', 1, 5, 'MODAL_CONFLICT', 'G94'),
    ('G90.1 G91.1', 1, 7, 'MODAL_CONFLICT', 'G91.1'),
    ('G4 P1 G10 L2 P1', 1, 7, 'MODAL_CONFLICT', 'G10'),
    ('M0 M2', 1, 4, 'MODAL_CONFLICT', 'M2'),
    ('G4 G64 P1', 1, 8, 'MODAL_CONFLICT', 'P1'),             # two commands would take P
    ('X1', 1, 1, 'NO_MOTION_MODE', 'X1'),
    ('G1 X1 F100\nG80\nY1', 3, 1, 'NO_MOTION_MODE', 'Y1'),
    ('G1 F100 X1 I1', 1, 12, 'UNUSED_WORD', 'I1'),
    ('G1 F100 X1 P2', 1, 12, 'UNUSED_WORD', 'P2'),
    ('G0 X1 H1', 1, 7, 'UNUSED_WORD', 'H1'),
    ('G64 P0.1 L2', 1, 10, 'UNUSED_WORD', 'L2'),
    ('G1 X1 F100 Q1', 1, 12, 'UNUSED_WORD', 'Q1'),
    ('G17 G2 X1 Y1 K1 I1 F100', 1, 14, 'UNUSED_WORD', 'K1'),
    ('G18 G2 X1 Z1 J1 I1 F100', 1, 14, 'UNUSED_WORD', 'J1'),
    ('G19 G2 Y1 Z1 I1 J1 F100', 1, 14, 'UNUSED_WORD', 'I1'),
    ('G10 L2 P1 X1 G1 Y1', 1, 14, 'AXIS_CONFLICT', 'G1'),
    ('G4', 1, 1, 'MISSING_WORD', 'G4'),
    ('G43', 1, 1, 'MISSING_WORD', 'G43'),
    ('G10 P1 X1', 1, 1, 'MISSING_WORD', 'G10'),
    ('G10 L2 X1', 1, 1, 'MISSING_WORD', 'G10'),
    ('G64 Q0.1', 1, 5, 'MISSING_WORD', 'Q0.1'),
    ('G1 F100 X10\nG2 X0 Y10', 2, 1, 'MISSING_WORD', 'G2'),
    ('G1 F100 X10\nG90.1 G2 X0 Y10 I0', 2, 7, 'MISSING_WORD', 'G2'),
    ('G4 P-1', 1, 4, 'BAD_VALUE', 'P-1'),
    ('G1 F-5 X1', 1, 4, 'BAD_VALUE', 'F-5'),
    ('G1 F0 X1', 1, 4, 'BAD_VALUE', 'F0'),
    ('G43 H1.5', 1, 5, 'BAD_VALUE', 'H1.5'),
    ('G43 H0', 1, 5, 'BAD_VALUE', 'H0'),
    ('G10 L2 P7 X1', 1, 8, 'BAD_VALUE', 'P7'),
    ('G64 P-1', 1, 5, 'BAD_VALUE', 'P-1'),
    ('N1.5 G0 X1', 1, 1, 'BAD_VALUE', 'N1.5'),
    ('G1 F100 X10\nG2 X0 Y10 I-10 P1.5', 2, 16, 'BAD_VALUE', 'P1.5'),
    ('G1 F100 X10\nG2 X0 Y10 I-10 P0', 2, 16, 'BAD_VALUE', 'P0'),
    ('G43 H9', 1, 5, 'UNKNOWN_TOOL', 'H9'),
    ('G1 F100 X10\nG3 X0 Y10.1 I-10', 2, 1, 'ARC_RADIUS_MISMATCH', 'G3'),
    ('G1 F100 X10\nG3 X0 Y13 I-10', 2, 1, 'ARC_RADIUS_MISMATCH', 'G3'),
    ('G1 F100 X10\nG2 X0 Y10 R5', 2, 11, 'ARC_INVALID', 'R5'),               # too small
    ('G1 F100 X10\nG2 X10 Y0 R5', 2, 11, 'ARC_INVALID', 'R5'),               # end = start
    ('G1 F100 X10\nG2 X0 Y10 R10 I-10', 2, 11, 'ARC_INVALID', 'R10'),
    ('G1 F100 X10\nG2 X0 Y0 I-10', 2, 1, 'ARC_INVALID', 'G2'),               # zero radius at the end
    ('G1 X1 F100\nM2\nG0 X0', 3, 1, 'AFTER_END', 'G0'),
    ('%\nG0 X1\n%\nG0 X2', 4, 1, 'AFTER_END', 'G0'),
])
def test_rejections(text, line, col, code, word):
    e = rejected(text)
    assert (e.line, e.col, e.code, e.word) == (line, col, code, word), str(e)
    assert str(e) == f'{line}:{col}: {e.reason}'
    assert isinstance(e, ValueError)


def test_gcode_error_pickles():
    import pickle
    e = pickle.loads(pickle.dumps(rejected('G0 X1\nG1 X1 T3')))
    assert (e.line, e.col, e.code, e.word, str(e)) == (2, 7, 'UNSUPPORTED_WORD', 'T3', f'2:7: {e.reason}')


def test_rejection_reason_says_what_is_wrong():
    e = rejected('G1 F100 X10\nG3 X0 Y10.1 I-10')
    assert 'r1 = 10' in e.reason and 'r2 = 10.1' in e.reason
    e = rejected('G1 X1 F100\nG20\nX2')
    assert 'G20' in e.reason
    e = rejected('G43 H9')
    assert 'known: 1, 2' in e.reason


@pytest.mark.parametrize('kwargs', [
    {'tip': (0, 0)}, {'tip': (0, 0, math.nan)}, {'R': np.ones((3, 3))}, {'R': -np.eye(3)}, {'tool': 7},
])
def test_bad_start_arguments(kwargs):
    with pytest.raises(ValueError):
        run('G0 X1', **kwargs)


# ---------------------------------------------------------- a long program --

def test_ten_thousand_lines():
    lines = ['G21 G90 G64 P0.01 G1 F1200'] + [f'X{i * 0.01:.3f} Y{(i % 7) * 0.1:.3f}'
                                              for i in range(1, 10001)]
    p = run('\n'.join(lines) + '\nM30\n')
    assert len(p.blocks) == 10001 and isinstance(p.blocks[-1], End)
    assert p.blocks[-2].source.line == 10001
    np.testing.assert_allclose(p.blocks[-2].end, (0.1, 0.4e-3, 0), atol=1e-12)   # X100 Y0.4


def test_default_setup_file_parses_the_papers_circle_frame():
    # config/setup.yaml: G54 is the horizontal plane tilted 30° about X
    st = toolpath.load_setup()
    (a,) = [b for b in parse('G1 F12000 X400 Y0 Z0\nG3 I-400', st, np.zeros(3), np.eye(3)).blocks
            if isinstance(b, Arc)]
    np.testing.assert_allclose(a.normal, Rx(math.radians(30))[:, 2], atol=1e-15)
    assert a.radius == pytest.approx(0.4) and a.sweep == pytest.approx(2 * math.pi)
    assert a.feed == pytest.approx(0.2)


def test_module_constants():
    assert gcode.MM == 1e-3 and gcode.INCH == 0.0254


# ------------------------------------------------------- random programs --

_TOKENS = ['G0', 'G1', 'G2', 'G3', 'G4', 'G10', 'L2', 'P0', 'P1', 'P2', 'P-1', 'G17', 'G18', 'G19', 'G20',
           'G21', 'G90', 'G91', 'G90.1', 'G91.1', 'G93', 'G94', 'G43', 'H1', 'H2', 'H3', 'G49', 'G54', 'G55',
           'G56', 'G61', 'G64', 'Q0.1', 'F100', 'F0', 'F1', 'X0', 'X10', 'Y10', 'Z-5', 'A30', 'B-20', 'C90',
           'I-10', 'J5', 'K3', 'R10', 'R-10', 'M0', 'M1', 'M2', 'N5', '(c)', ';x', '(', '%', '#1', 'X', '1.5',
           'S1', 'G80', 'G40', 'x.5']


def test_random_programs_give_a_program_or_a_gcode_error():
    """Seeded random token soup: never another exception; a parsed program is a connected
    path of true circles (tool changes excepted), every feed move timed one way.
    """
    rng = np.random.default_rng(0)
    parsed = 0
    for _ in range(800):
        text = '\n'.join(' '.join(rng.choice(_TOKENS, rng.integers(0, 6))) for _ in range(rng.integers(1, 6)))
        try:
            p = run(text)
        except GCodeError as e:
            assert e.line >= 1 and e.col >= 1 and str(e).startswith(f'{e.line}:{e.col}: ')
            continue
        parsed += 1
        ms = [b for b in p.blocks if isinstance(b, (Line, Arc))]
        assert isinstance(p.blocks[-1], End)
        for b in ms:
            assert np.all(np.isfinite(b.end)) and np.all(np.isfinite(b.R_end))
            assert (b.feed is None) != (b.duration is None) or getattr(b, 'rapid', False), text
            if isinstance(b, Arc):
                np.testing.assert_allclose(arc_point(b, 1.0), b.end, atol=1e-12, err_msg=text)
        for a, b in zip(ms, ms[1:]):
            np.testing.assert_array_equal(a.R_end, b.R_start, err_msg=text)
            if np.array_equal(a.tool, b.tool):
                np.testing.assert_allclose(a.end, b.start, atol=1e-15, err_msg=text)
    assert parsed > 40                  # 67 of the 800 with this seed
