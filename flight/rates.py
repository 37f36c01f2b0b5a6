"""The STM32's loop rates, one table, as the Crazyflie firmware keeps them in
``stabilizer_types.h`` (``RATE_MAIN_LOOP``, ``ATTITUDE_RATE``, ``POSITION_RATE``;
docs/reference.md §5). Everything that runs on the flight stack's clock reads its rate
here: the app's schedule (`flight.app`), the cascade's default gains
(`flight.controller.gains`) and the world's tasks that stand beside the STM32
(`sitl.world`: the GAP8's link polling, the crash check, the test pilot).

Rates are in Hz; :func:`period_ns` gives the integer period the schedules use. Every
rate divides the 1 kHz main loop, so each task falls on a whole tick.
"""

from __future__ import annotations

MAIN_LOOP_HZ = 1000      # stabilizer task: IMU read, the tick (RATE_MAIN_LOOP)
ATTITUDE_HZ = 500        # attitude and rate PID, power distribution (ATTITUDE_RATE)
POSITION_HZ = 100        # position and velocity PID (POSITION_RATE)
# Commander, follow, link frames in and STATEFLY_STATE out, and the EKF's prediction (the
# firmware's kalman task predicts at 100 Hz): one slot in the app's schedule.
COMMANDER_HZ = 100

NS_PER_S = 1_000_000_000


def period_ns(rate_hz: int) -> int:
    """The period (ns) of a rate (Hz) that divides one second exactly."""
    period, remainder = divmod(NS_PER_S, rate_hz)
    if remainder:
        raise ValueError(f"{rate_hz} Hz does not divide one second into whole ns")
    return period
