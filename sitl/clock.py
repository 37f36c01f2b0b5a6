"""The lockstep clock: one integer-nanosecond simulated time driving every task.

Tasks run on the physics grid. Each tick advances time by one physics step; a task runs
at the first tick at or after each of its due times (so a 48 Hz camera, period
20.833 ms, runs at 21, 42, 63, ... ms and keeps its average rate exactly). At one tick,
due tasks run in the order they were added, so the order of events — and hence the log —
depends only on the schedule, never on the machine.

``realtime=True`` paces simulated time to the wall clock (hardware in the loop); it is
the only place in lockstep runs that reads the wall clock.

Speed: most ticks only run the tasks of period one step (physics, the STM32 loop). The
clock keeps the earliest due time of the others and, until it comes, calls just those,
instead of checking every task at every tick.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

NS_PER_S = 1_000_000_000
#: How often (simulated) real-time pacing compares with the wall clock.
PACE_CHECK_NS = 5_000_000
#: Later than any task's due time (ns; about 31 years).
NEVER_NS = 10**18


def period_ns(rate_hz: float) -> int:
    """The period of a rate, in whole ns (rounded to nearest)."""
    if rate_hz <= 0:
        raise ValueError(f"rate must be positive, got {rate_hz} Hz")
    return round(NS_PER_S / rate_hz)


@dataclass
class Task:
    name: str
    period_ns: int
    callback: Callable[[int], None]
    next_ns: int


class LockstepClock:
    def __init__(self, step_ns: int = 1_000_000, start_ns: int = 0) -> None:
        if step_ns <= 0:
            raise ValueError(f"step must be positive, got {step_ns} ns")
        self.step_ns = step_ns
        self.now_ns = start_ns
        self.tasks: list[Task] = []
        # Until this time only the tasks in the every-tick list are due; 0: unknown.
        self._due_ns = 0

    def add_task(self, name: str, period: int, callback: Callable[[int], None],
                 first_ns: int | None = None) -> Task:
        """Run ``callback(now_ns)`` every ``period`` ns, first at ``first_ns`` (default:
        one period from now, so tasks of commensurate rates line up). A task added by a
        task's callback runs from the next tick on."""
        if period < self.step_ns:
            raise ValueError(f"task {name}: period {period} ns is shorter than the "
                             f"physics step {self.step_ns} ns")
        task = Task(name, period, callback, self.now_ns + period if first_ns is None else first_ns)
        self.tasks.append(task)
        self._due_ns = 0
        return task

    def run_until(self, end_ns: int, realtime: bool = False,
                  stop: Callable[[], bool] | None = None) -> None:
        """Tick until ``end_ns`` (or until ``stop()`` is true, checked every tick)."""
        step = self.step_ns
        now = self.now_ns
        wall_origin = time.monotonic_ns() - now if realtime else 0
        next_pace = now + PACE_CHECK_NS
        every_tick: list[Callable[[int], None]] = []
        self._due_ns = 0  # the first tick looks at every task
        try:
            while now + step <= end_ns:
                now += step
                self.now_ns = now
                if now < self._due_ns:
                    for callback in every_tick:
                        callback(now)
                else:
                    every_tick = self._run_due(now)
                if stop is not None and stop():
                    break
                if realtime and now >= next_pace:
                    next_pace = now + PACE_CHECK_NS
                    ahead_ns = now - (time.monotonic_ns() - wall_origin)
                    if ahead_ns > 0:
                        time.sleep(ahead_ns / NS_PER_S)
        finally:
            self.now_ns = now
            for task in self.tasks:  # the every-tick tasks' due times were not kept up
                if task.period_ns == step and task.next_ns <= now:
                    task.next_ns = now + step

    def _run_due(self, now: int) -> list[Callable[[int], None]]:
        """Run every task due at ``now``, in the order they were added; set ``_due_ns`` to
        the earliest due time of the tasks that do not run at every tick, and return the
        callbacks of those that do (due at the next tick, period one step)."""
        step = self.step_ns
        every_tick = []
        self._due_ns = due = NEVER_NS  # add_task() sets it to 0 if a callback adds a task
        for task in tuple(self.tasks):  # a task added by a callback waits for the next tick
            if now >= task.next_ns:
                task.callback(now)
                task.next_ns += task.period_ns
                if task.next_ns <= now:  # a task can never run twice in one tick
                    task.next_ns = now + task.period_ns
            if task.period_ns == step and task.next_ns == now + step:
                every_tick.append(task.callback)
            elif task.next_ns < due:
                due = task.next_ns
        self._due_ns = min(self._due_ns, due)
        return every_tick
