"""Simulated sensors of the Crazyflie 2.1 + Flow deck v2: ground truth in, what the STM32
reads out. IMU (BMI088, 1 kHz), optical flow (PMW3901, 100 Hz), ToF range (VL53L1x,
40 Hz). Each takes its own ``numpy.random.Generator`` (docs/design.md, Randomness)."""

from sitl.sensors.flow import Flow, FlowConfig, FlowSample
from sitl.sensors.imu import Imu, ImuConfig, ImuSample
from sitl.sensors.range import Range, RangeConfig, RangeSample

__all__ = ["Flow", "FlowConfig", "FlowSample", "Imu", "ImuConfig", "ImuSample",
           "Range", "RangeConfig", "RangeSample"]
