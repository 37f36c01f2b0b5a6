"""The lockstep clock: rates, ordering, determinism, pacing."""

import time

import pytest

from sitl.clock import LockstepClock, period_ns


def test_multirate_tasks_run_at_their_rates_in_registration_order():
    clock = LockstepClock(step_ns=1_000_000)
    events = []
    for name, hz in (("physics", 1000), ("inner", 500), ("outer", 100), ("range", 40)):
        clock.add_task(name, period_ns(hz), lambda t, n=name: events.append((t, n)))
    clock.run_until(1_000_000_000)
    counts = {n: sum(1 for _, m in events if m == n) for n in ("physics", "inner", "outer", "range")}
    assert counts == {"physics": 1000, "inner": 500, "outer": 100, "range": 40}
    # 50 ms is a multiple of every period: all four run, in the order they were added.
    at_50ms = [n for t, n in events if t == 50_000_000]
    assert at_50ms == ["physics", "inner", "outer", "range"]
    assert [t for t, _ in events] == sorted(t for t, _ in events)


def test_a_period_off_the_grid_runs_at_the_next_tick_and_keeps_its_average_rate():
    clock = LockstepClock(step_ns=1_000_000)
    times = []
    clock.add_task("camera", period_ns(48), times.append, first_ns=period_ns(48))
    clock.run_until(1_000_000_000)
    assert times[:3] == [21_000_000, 42_000_000, 63_000_000]
    assert len(times) == 48


def test_run_until_resumes_where_it_stopped():
    clock = LockstepClock()
    ticks = []
    clock.add_task("t", 1_000_000, ticks.append)
    clock.run_until(5_000_000)
    clock.run_until(10_000_000)
    assert ticks == [i * 1_000_000 for i in range(1, 11)]


def test_stop_predicate_ends_the_run():
    clock = LockstepClock()
    clock.add_task("t", 1_000_000, lambda t: None)
    clock.run_until(10**9, stop=lambda: clock.now_ns >= 7_000_000)
    assert clock.now_ns == 7_000_000


def test_realtime_paces_to_the_wall_clock():
    clock = LockstepClock()
    clock.add_task("t", 1_000_000, lambda t: None)
    start = time.monotonic()
    clock.run_until(200_000_000, realtime=True)
    assert time.monotonic() - start >= 0.19


@pytest.mark.parametrize("bad", [0, -1])
def test_bad_steps_and_rates(bad):
    with pytest.raises(ValueError):
        LockstepClock(step_ns=bad)
    with pytest.raises(ValueError):
        period_ns(bad)
    with pytest.raises(ValueError):
        LockstepClock().add_task("fast", 500_000, lambda t: None)


def _reference_schedule(step_ns, specs, end_ns):
    """The clock's rule written plainly: at every tick, every task whose due time has come
    runs, in the order added; then its due time moves on by its period (at least past now)."""
    due = [first for _, _, first in specs]
    events = []
    now = 0
    while now + step_ns <= end_ns:
        now += step_ns
        for i, (name, period, _) in enumerate(specs):
            if now >= due[i]:
                events.append((now, name))
                due[i] += period
                if due[i] <= now:
                    due[i] = now + period
    return events


def test_mixed_schedules_match_the_plain_rule():
    # Every-tick tasks before, between and after slower ones, one starting late, periods
    # off the grid, a one-shot task: the fast path for every-tick tasks must not change
    # which tasks run at a tick or their order.
    step = 1_000_000
    specs = [("slow", period_ns(48), period_ns(48)), ("physics", step, step),
             ("late", step, 7_300_000), ("mid", period_ns(100), 4_000_000),
             ("once", 10**18, 12_000_000), ("odd", 3_700_000, 500_000), ("last", step, step)]
    clock = LockstepClock(step)
    events = []
    for name, period, first in specs:
        clock.add_task(name, period, lambda t, n=name: events.append((t, n)), first_ns=first)
    clock.run_until(60_000_000)
    clock.run_until(60_000_000)  # no tick: nothing runs
    clock.run_until(150_000_000)
    assert events == _reference_schedule(step, specs, 150_000_000)
    # After the run every task knows its next due time: the every-tick ones the next tick.
    assert {t.name: t.next_ns for t in clock.tasks}["physics"] == 151_000_000


def test_a_task_added_by_a_callback_runs_from_the_next_tick():
    clock = LockstepClock(1_000_000)
    ticks = []

    def add_once(t):
        if t == 3_000_000:
            clock.add_task("added", 1_000_000, ticks.append, first_ns=t)

    clock.add_task("physics", 1_000_000, add_once)
    clock.run_until(6_000_000)
    assert ticks == [4_000_000, 5_000_000, 6_000_000]
