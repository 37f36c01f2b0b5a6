"""The estimator by name: the firmware's ``estimator.c`` switch between ``kalman`` (the
EKF, :mod:`flight.estimator.ekf`) and ``complementary`` (here the Mahony filter,
:mod:`flight.estimator.mahony`), with its configuration from a dataclass or a TOML table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from flight.estimator.base import Estimator
from flight.estimator.ekf import KalmanConfig, KalmanEstimator
from flight.estimator.lowpass import ImuFilterConfig
from flight.estimator.mahony import MahonyConfig, MahonyEstimator

#: Names accepted by :func:`make_estimator`.
ESTIMATORS = ("kalman", "mahony")


def make_estimator(name: str, config: Any = None) -> Estimator:
    """The estimator called ``name`` ("kalman" or "mahony").

    ``config`` is that estimator's config dataclass (``KalmanConfig`` / ``MahonyConfig``),
    a mapping of its field names to values (e.g. a TOML table), or None for the firmware
    defaults.
    """
    classes = {"kalman": (KalmanEstimator, KalmanConfig), "mahony": (MahonyEstimator, MahonyConfig)}
    if name not in classes:
        raise ValueError(f"unknown estimator {name!r}; choose one of {', '.join(ESTIMATORS)}")
    estimator_class, config_class = classes[name]
    if config is None:
        config = config_class()
    elif isinstance(config, Mapping):
        known = {f.name for f in fields(config_class)}
        unknown = set(config) - known
        if unknown:
            raise ValueError(f"{name} config: unknown keys {sorted(unknown)}")
        values = dict(config)
        if isinstance(values.get("imu"), Mapping):  # a nested table for the IMU front end
            values["imu"] = ImuFilterConfig(**values["imu"])
        config = config_class(**values)
    elif not isinstance(config, config_class):
        raise TypeError(f"{name} config must be a {config_class.__name__} or a mapping, "
                        f"got {type(config).__name__}")
    return estimator_class(config)
