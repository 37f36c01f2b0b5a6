"""The interface every state estimator of the STM32 app offers (the factory that picks one
by name is :mod:`flight.estimator.factory`).

Call pattern of the stabilizer (rates are the firmware's, docs/design.md "Rates"):

- :meth:`Estimator.imu` at 1 kHz with every raw IMU sample (bias calibration and low-pass
  happen inside, ``flight.estimator.lowpass``);
- :meth:`Estimator.predict` at 100 Hz (the EKF's prediction; the Mahony filter runs its
  own 250 Hz attitude update from the IMU samples and its 100 Hz height update here);
- :meth:`Estimator.flow` / :meth:`Estimator.range` whenever a reading arrives;
- :meth:`Estimator.estimate` whenever the controller needs the state.

Nothing is estimated until ``ready`` (the start-up gyro-bias calibration has finished); the
firmware's stabilizer likewise waits for ``sensorsAreCalibrated``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from flight.messages import FlowReading, ImuReading, RangeReading, StateEstimate


class Estimator(ABC):
    """A state estimator fed with sensor readings, all in ``flight.messages`` types."""

    #: Set by the stabilizer from its supervisor: True while the motors run above idle
    #: (the firmware's ``supervisorIsFlying``). The EKF then trusts the accelerometer only
    #: along body z (thrust) and stops pulling the attitude towards level.
    flying: bool = False

    @property
    @abstractmethod
    def ready(self) -> bool:
        """False until the start-up gyro-bias calibration has finished."""

    @abstractmethod
    def imu(self, reading: ImuReading) -> None:
        """One raw IMU sample (1 kHz)."""

    @abstractmethod
    def predict(self, t_ns: int) -> None:
        """Advance the estimate to ``t_ns`` with the IMU samples since the last call (100 Hz)."""

    @abstractmethod
    def flow(self, reading: FlowReading) -> None:
        """One optical-flow reading (raw counts)."""

    @abstractmethod
    def range(self, reading: RangeReading) -> None:
        """One downward ToF reading."""

    @abstractmethod
    def estimate(self) -> StateEstimate:
        """The current state (see ``flight.messages.StateEstimate`` for frames and units)."""

    @abstractmethod
    def diverged(self) -> bool:
        """True when the estimate left its sane bounds; the estimator resets itself."""
