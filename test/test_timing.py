"""timing.PeriodClock: the real-time plant's simulated time keeps the wall
clock's pace whatever the timer's lateness (the rule plant_node steps by)."""
import numpy as np
import pytest

from hexapod_control.timing import PeriodClock

P = 4_000_000


def test_on_time_ticks_step_one_period_each():
    c = PeriodClock(P, 10 * P, 25)
    assert [c.advance(10 * P + k * P) for k in range(1, 6)] == [1] * 5
    assert c.t_ns == 15 * P and c.caught_up == 0 and c.lost_ns == 0


def test_a_late_tick_steps_the_periods_it_missed():
    c = PeriodClock(P, 0, 25)
    assert c.advance(P) == 1
    assert c.advance(5 * P + P // 3) == 4           # 3 periods late (+ jitter < P/2)
    assert c.t_ns == 5 * P and c.caught_up == 3
    assert c.advance(6 * P) == 1                    # back on the grid


def test_an_early_tick_still_steps_once():
    c = PeriodClock(P, 0, 25)
    assert c.advance(P // 4) == 1
    assert c.t_ns == P


def test_a_gap_beyond_the_cap_is_not_simulated_but_the_clock_resyncs():
    c = PeriodClock(P, 0, 25)
    now = 1000 * P + 123
    assert c.advance(now) == 25
    assert c.t_ns == now and c.lost_ns == now - 25 * P
    assert c.advance(now + P) == 1


def test_simulated_time_follows_the_wall_clock_under_random_lateness():
    """However the ticks are late (within the cap), the simulated time stays
    within half a period of the wall clock and the steps add up to it."""
    rng = np.random.default_rng(7)
    c = PeriodClock(P, 0, 25)
    now, steps = 0, 0
    for _ in range(5000):
        now += P + int(rng.exponential(0.4 * P)) * int(rng.random() < 0.3)
        steps += c.advance(now)
        assert abs(c.t_ns - now) <= P // 2
    assert steps * P == c.t_ns and c.lost_ns == 0


def test_resync_moves_the_grid_without_stepping():
    c = PeriodClock(P, 0, 25)
    c.resync(77 * P + 5)
    assert c.advance(78 * P + 5) == 1 and c.t_ns == 78 * P + 5


@pytest.mark.parametrize('args', [(0, 0, 1), (P, 0, 0)])
def test_bad_arguments_are_refused(args):
    with pytest.raises(ValueError):
        PeriodClock(*args)
