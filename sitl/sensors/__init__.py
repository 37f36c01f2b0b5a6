"""Simulated sensors of the Crazyflie 2.1 + Flow deck v2: ground truth in, what the STM32
reads out. IMU (BMI088, 1 kHz), optical flow (PMW3901, 100 Hz), ToF range (VL53L1x,
40 Hz). Each takes its own ``numpy.random.Generator`` (docs/design.md, Randomness)."""

from flight.messages import FlowReading, RangeReading
from sitl.sensors.flow import Flow, FlowConfig
from sitl.sensors.imu import Imu, ImuConfig, ImuSample
from sitl.sensors.range import Range, RangeConfig

# The flow and range readings are the firmware's own types (flight.messages), re-exported
# here as what these sensors produce; the log's FlowSample and RangeSample (log.messages)
# are what the world logs of them.
__all__ = ["Flow", "FlowConfig", "FlowReading", "Imu", "ImuConfig", "ImuSample",
           "Range", "RangeConfig", "RangeReading"]
