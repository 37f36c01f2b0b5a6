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
