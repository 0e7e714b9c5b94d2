"""timing.PeriodClock: the real-time plant's simulated time keeps the wall
clock's pace whatever the timer's lateness (the rule plant_node steps by);
timing.Watchdog's longest gap between feeds.
"""
import numpy as np
import pytest

from hexapod_control import timing
from hexapod_control.timing import ClockGuard, PeriodClock, Watchdog

P = 4_000_000
S = 1_000_000_000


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
    within half a period of the wall clock and the steps add up to it.
    """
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


# ----------------------------------------------------------- ClockGuard ----

def test_clock_guard_passes_a_regular_clock_and_repeats():
    g = ClockGuard(10 * P)
    assert g.step(5 * P) == 0
    assert [g.step(5 * P + k * P) for k in (1, 2, 2, 3)] == [P, P, 0, P]
    assert g.refused == 0


def test_one_stray_tick_ahead_or_behind_moves_nothing():
    g = ClockGuard(10 * P)
    g.step(100 * P)
    for bogus in (100 * P + 3600 * S, 100 * P - 3600 * S, -S, 0):
        assert g.step(bogus) is None
        assert g.last_ns == 100 * P
    assert g.step(101 * P) == P                    # the genuine clock goes on
    assert g.refused == 4 and g.adopted == 0


def test_a_restarted_clock_is_adopted_after_a_few_consistent_ticks():
    g = ClockGuard(10 * P, adopt_after=5)
    g.step(1000 * P)
    out = [g.step(k * P) for k in range(1, 8)]       # a simulation started again at 0
    assert out[:4] == [None] * 4 and out[4] == 0 and out[5:] == [P, P]
    assert g.adopted == 1


def test_alternating_bogus_ticks_never_form_a_timeline():
    """Stray ticks at random far times, interleaved with the genuine clock,
    never get adopted, and the genuine clock advances by its own steps only.
    """
    rng = np.random.default_rng(11)
    g = ClockGuard(10 * P, adopt_after=5)
    t = 10 * S
    g.step(t)
    total = 0
    for _ in range(2000):
        if rng.random() < 0.5:
            assert g.step(int(rng.integers(-10 * S, 10 ** 6 * S))) is None
        t += P
        dt = g.step(t)
        assert dt is not None
        total += dt
    assert g.adopted == 0 and total == t - 10 * S


def test_watchdog_longest_gap_is_between_feeds_only(monkeypatch):
    """The arming instant is not a feed: the wait for the first command does
    not count; the longest interval between two feeds does, and stays.
    """
    now = [100.0]
    monkeypatch.setattr(timing.time, 'monotonic', lambda: now[0])
    wd = Watchdog(0.1, armed=True)
    now[0] = 105.0
    wd.feed()
    assert wd.longest_gap == 0.0
    for dt in (0.004, 0.004, 0.13, 0.004):
        now[0] += dt
        wd.feed()
    assert wd.longest_gap == pytest.approx(0.13)
    now[0] += 0.2
    assert wd.expired and wd.longest_gap == pytest.approx(0.13)


def test_watchdog_on_a_stopped_clock_never_expires():
    """On a simulation's clock (stopped while nothing is fed) no wall time
    passes for the watchdog: it expires only when that clock moves on.
    """
    sim = [5.0]
    wd = Watchdog(0.5, clock=lambda: sim[0])
    wd.feed()
    assert not wd.expired and wd.age() == 0.0
    sim[0] += 0.4
    assert not wd.expired
    sim[0] += 0.2
    assert wd.expired and wd.age() == pytest.approx(0.6)
