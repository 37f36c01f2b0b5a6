"""The SITL world: airframe, sensors, room and subject, stepped by the lockstep clock and
logged to MCAP.

One :class:`World` is one flight. Its tasks, in the order they run within a tick:

======================  ==========  ====================================================
task                    rate        does
======================  ==========  ====================================================
physics                 1 kHz       JSBSim step with the current PWM; IMU sample
control                 500 Hz      the pilot turns the state into motor PWM
mission                 100 Hz      the mission's setpoint and its events
flow                    100 Hz      optical-flow sample
range                   40 Hz       ToF sample
truth log               100 Hz      /truth/*, /tf (world→drone), /control/*
scene log               10 Hz       /scene and world→subject when the person moved
                                    (else once a second)
======================  ==========  ====================================================

The pilot is :class:`sitl.testpilot.TestPilot` (truth-fed scaffolding) until ``flight/``
lands. Without a pilot (``pilot=None``) there are no control and mission tasks: the motors
hold the hover PWM, settled, so a drone started in the air hovers open-loop — what the
benchmark uses to time physics, sensors and logging alone.

Randomness: one run seed; each component draws its own generator from
``SeedSequence(seed).spawn(...)`` in the fixed order of :data:`RNG_STREAMS`, so adding a
component at the end never changes the noise of the others.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from flight.commander import Event
from flight.follow import FollowConfig
from link.endpoint import Endpoint
from link.ids import GAP8_COMPONENT, SYSTEM_ID
from link.wire import SimWire
from perception.channel import NodeConfig
from sitl import schemas
from sitl.airframe import Airframe, AirframeParams
from sitl.clock import LockstepClock, period_ns
from sitl.flightlog import FlightLogWriter
from sitl.gap8 import Gap8Bridge, NodeFailed, NodeProcess
from sitl.linklog import TappedEnd, write_raw, write_stats
from sitl.oracle import OracleGap8
from sitl.rotation import tilt, yaw_quat
from sitl.scenario import Scenario
from sitl.scene.camera import DEFAULT_CAMERA, CameraModel, camera_pose, window
from sitl.scene.render import render
from sitl.scene.snapshot import scene_at, scene_update
from sitl.scene.subject import builtin_subject, head_pose
from sitl.scene.target import base_pose
from sitl.sensors import Flow, Imu, Range
from sitl.stm32 import SIM_EPOCH_UNIX_NS, Stm32, log_event, log_pose
from sitl.testpilot import TestPilot
from sitl.truth import DroneTruth, Vec3

#: Generator streams spawned from the run seed, in this order (append only).
RNG_STREAMS = ("imu", "flow", "range", "wire", "perception")
#: The AI-deck camera sits on the front of the drone, looking forward (docs/reference.md §3).
CAMERA_OFFSET_M: Vec3 = DEFAULT_CAMERA.mount_position_m
#: Tilt beyond this (from upright) is a crash: the firmware's supervisor cuts at 60°.
CRASH_TILT_RAD = math.radians(60.0)
#: Collisions: the Crazyflie within its propeller tips (92 mm motor to motor, 45 mm
#: propellers), and the person as a cylinder around the head's vertical line up to the
#: top of the head (a torso half-width; the head centre is ~0.12 m below its top).
DRONE_RADIUS_M = 0.08
PERSON_RADIUS_M = 0.2
HEAD_TOP_M = 0.12
#: The paper's follow distance: 1.3 m in front of the subject (docs/reference.md §5), as the
#: flight stack flies it; written to the log's metadata for the analysis tools.
FOLLOW_DISTANCE_M = FollowConfig().distance_m
IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
#: Camera frames: the GAP8 runs at 48 frames/s, limited by its 20.8 ms inference.
CAMERA_RATE_HZ = 48.0
#: Period of a task that runs once.
NEVER_AGAIN_NS = 10**18
#: /link/raw and /link/stats.
LINK_LOG_HZ = 10.0
#: /scene is sent when the person moves, and at least this often (ns).
SCENE_REFRESH_NS = 1_000_000_000


@contextlib.contextmanager
def _interrupts_between_ticks(received: list[int]):
    """While a flight runs, Ctrl-C and SIGTERM (where they would raise KeyboardInterrupt,
    Python's default) only note the signal in ``received``; the clock stops after the tick
    in progress and the log is closed whole, footer and all. Raised at a random bytecode,
    the KeyboardInterrupt could land inside a log write, which leaves the chunk in progress
    untrustworthy and the file without a footer (one Ctrl-C in five did; two in quick
    succession, most of the time). A handler that is not the default (a campaign worker
    ignores Ctrl-C) is left alone, and so is any thread but the main one."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(signum) is signal.default_int_handler:
            previous[signum] = signal.signal(signum, lambda n, frame: received.append(n))
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@dataclass
class FlightSummary:
    """One flight's outcome. ``mae``: mean absolute error of the predictions the STM32
    received against the truth at their capture time (x, y, z in m; phi in rad, wrapped),
    None without predictions; ``final_*_error_m``: the drone's distance from the follow
    target (1.3 m in front of the subject's head, at eye level; truth) at the end, None
    without a follow mission; ``link_errors``: frames lost or rejected on the wire, both
    directions (CRC errors, sequence gaps, signature rejects, unknown ids)."""

    scenario: str
    seed: int
    model: str
    duration_s: float
    wall_s: float
    realtime_factor: float
    messages: int
    log: str | None
    final_position_m: Vec3
    crashed: bool
    mae: dict[str, float] | None = None
    final_horizontal_error_m: float | None = None
    final_vertical_error_m: float | None = None
    frames: int = 0
    frames_dropped: int = 0
    link_errors: int = 0
    perception_failure: str | None = None


class World:
    """One flight. ``perception``: the CNN node's configuration for a follow mission flown
    by the flight stack (None: the truth-fed oracle GAP8); ``node``: a running node process
    to use (kept open afterwards), else the world starts one and closes it at the end."""

    def __init__(self, scenario: Scenario, log_path: str | Path | None = None,
                 metadata: dict | None = None, pilot: str | None = "scenario",
                 perception: NodeConfig | None = None, node: NodeProcess | None = None) -> None:
        self.scenario = scenario
        rngs = dict(zip(RNG_STREAMS, (np.random.default_rng(s) for s in
                                      np.random.SeedSequence(scenario.seed).spawn(len(RNG_STREAMS)))))
        step_ns = period_ns(scenario.physics_rate_hz)
        self.clock = LockstepClock(step_ns)
        self.params = AirframeParams()
        self.airframe = Airframe(self.params, dt_s=step_ns / 1e9,
                                 position=scenario.drone.position_m, yaw=scenario.drone.yaw_rad)
        self.imu = Imu(scenario.sensors.imu, rngs["imu"])
        self.flow = Flow(scenario.sensors.flow, rngs["flow"])
        self.range = Range(scenario.sensors.range, rngs["range"])
        self.subject = builtin_subject(scenario.subject.id)
        self.behaviour = scenario.behaviour()
        pilot = scenario.flight.pilot if pilot == "scenario" else pilot
        self.pilot = TestPilot(self.params) if pilot == "test" else None
        self.wire = SimWire(scenario.link.baud, scenario.link.faults(), seed=int(
            rngs["wire"].integers(2**63)))
        logging = log_path is not None
        self.stm32 = Stm32(scenario, self.wire, tap_link=logging) if pilot == "flight" else None
        if self.stm32 is not None:
            self.stm32.on_event = self._commander_event
            self.stm32.on_pose = self._pose_received
        self.gap8_rx = TappedEnd(self.wire.b, keep=logging)
        self.gap8 = Endpoint(self.gap8_rx, system_id=SYSTEM_ID, component_id=GAP8_COMPONENT,
                             clock=lambda: self.wire.now_ns,
                             unix_time_ns=lambda: SIM_EPOCH_UNIX_NS + self.wire.now_ns)
        follow = self.stm32 is not None and scenario.mission.kind == "follow"
        self.bridge: Gap8Bridge | None = None
        self._own_node = False
        self._node_failure_logged = False
        if follow and perception is not None:
            self._own_node = node is None
            self._node = NodeProcess() if node is None else node
        self._perception = perception if follow else None
        self.oracle = OracleGap8(self.gap8) if follow and perception is None else None
        self.camera = CameraModel(DEFAULT_CAMERA)
        self._camera_rng = rngs["perception"]
        self._frame_seq = 0
        self._truth_at_capture: dict[int, tuple[float, float, float, float]] = {}
        self._abs_error_sum = [0.0, 0.0, 0.0, 0.0]  # |error| of x, y, z, phi
        self._predictions_matched = 0
        self.pwm: tuple[int, int, int, int] = (0, 0, 0, 0)
        if pilot is None:
            hover = self.airframe.hover_pwm()
            self.pwm = (hover, hover, hover, hover)
            self.airframe.settle_motors(self.pwm)
        self.crashed = False
        self._motors_cut = False
        #: Extra consumers of every sensor sample: ``tap(kind, sample)`` with kind "imu",
        #: "flow" or "range" (e.g. estimators riding along on a flight for evaluation).
        self.taps: list[Callable[[str, object], None]] = []
        self._truth: DroneTruth | None = None
        self._imu_batch: list = []
        self._imu_batch_size = scenario.log.imu_batch
        self._head_t_ns = -1  # the tick that _head_pose describes
        self._head_pose: tuple[Vec3, float] = ((0.0, 0.0, 0.0), 0.0)
        self._mission_phase = "idle"  # the test pilot's
        #: The mission's phase as logged on /mission/phase (None: no mission, or not begun).
        self.phase: str | None = None
        self._room_logged = False
        self._scene_pose = None
        self._scene_refresh_ns = 0
        self._waypoint = -1
        self.log: FlightLogWriter | None = None
        if log_path is not None:
            meta = {"scenario": scenario.to_dict(), "subject": scenario.subject.id,
                    "model": self.model_name,
                    "seed": scenario.seed, "follow_distance_m": FOLLOW_DISTANCE_M,
                    **(metadata or {})}
            self.log = FlightLogWriter(log_path, meta)
        if self._perception is not None:
            # Last, so a world that failed to build leaves the node idle: it loads its
            # model while the world finishes; the answer is read at run().
            self._node.reset(self._perception)
        self._add_tasks()

    # -- schedule ---------------------------------------------------------------------------

    def _add_tasks(self) -> None:
        s = self.scenario
        add = self.clock.add_task
        add("physics", self.clock.step_ns, self._physics)
        if self.stm32 is not None:
            add("stm32", self.clock.step_ns, self._stm32)
            add("gap8 link", period_ns(100), self._gap8_link)
            add("crash check", period_ns(100), self._crash_check)
            if self.oracle is not None or self._perception is not None:
                # Tasks fire on the physics grid: 48 Hz frames would come 20 or 21 ms
                # apart and the 20 ms ones find the GAP8 still busy (20.8 ms). So the
                # period is rounded up to the grid: 21 ms at 1 kHz, 47.6 frames/s.
                step = self.clock.step_ns
                camera_ns = -(-period_ns(CAMERA_RATE_HZ) // step) * step
                add("camera", camera_ns,
                    self._camera if self.oracle is not None else self._camera_frame)
        if self.pilot is not None:
            add("control", period_ns(500), self._control)
            add("mission", period_ns(100), self._mission)
        add("flow", period_ns(s.sensors.flow.rate_hz), self._flow)
        add("range", period_ns(s.sensors.range.rate_hz), self._range)
        if self.log is not None:
            add("truth log", period_ns(s.log.truth_rate_hz), self._log_truth)
            add("scene log", period_ns(s.log.scene_rate_hz), self._log_scene,
                first_ns=self.clock.step_ns)
            if self.stm32 is not None:
                add("link log", period_ns(LINK_LOG_HZ), self._log_link)

    @property
    def model_name(self) -> str:
        """What plays the GAP8: the node's model (as asked for), "oracle", or "none"."""
        if self._perception is not None:
            return self._perception.model
        return "oracle" if self.oracle is not None else "none"

    def truth(self) -> DroneTruth:
        """The drone's truth at the current tick (computed once per tick: the physics task
        runs first in every tick, so the airframe is always at the clock's time)."""
        truth = self._truth
        if truth is None or truth.t_ns != self.clock.now_ns:
            truth = self._truth = self.airframe.truth()
        return truth

    def _head(self, t_ns: int) -> tuple[Vec3, float]:
        """The subject's head centre (world, m) and facing yaw (rad) at ``t_ns``, computed
        once per tick: the collision check, the truth log and the oracle's camera ask for
        it at the same ticks."""
        if t_ns != self._head_t_ns:
            self._head_t_ns = t_ns
            self._head_pose = head_pose(self.subject, self.behaviour.at(self.t_rel_s(t_ns)))
        return self._head_pose

    def t_rel_s(self, t_ns: int) -> float:
        """Seconds since the CNN output was enabled (the behaviours' anchor)."""
        return t_ns / 1e9 - self.scenario.mission.cnn_enable_s

    # -- tasks ------------------------------------------------------------------------------

    def _physics(self, t_ns: int) -> None:
        self.airframe.step(self.pwm)
        sample = self.imu.sample(t_ns, self.airframe.inertial())
        if self.stm32 is not None:
            self.stm32.imu(sample)
        for tap in self.taps:
            tap("imu", sample)
        if self.log is not None:
            batch = self._imu_batch
            batch.append(sample)
            if len(batch) >= self._imu_batch_size:
                self.log.write("/sensors/imu", t_ns, {
                    "t_ns": [b.t_ns for b in batch], "gyro": [b.gyro for b in batch],
                    "accel": [b.accel for b in batch]})
                batch.clear()

    def _stm32(self, t_ns: int) -> None:
        self.wire.advance_to(t_ns)
        bridge = self.bridge
        if bridge is not None:
            # The node's answers are taken even after a crash: left in its pipe, they
            # would fill it, and node and world would block on each other for good.
            for data in bridge.due_writes(t_ns):
                self.gap8_rx.write(data)
            if bridge.failure is not None and not self._node_failure_logged:
                self._node_failure_logged = True   # the GAP8 is silent from now on
                self._event(t_ns, schemas.LogLevel.ERROR,
                            f"perception node stopped: {bridge.failure}")
        if self._motors_cut:
            self.pwm = (0, 0, 0, 0)
            return
        self.pwm = self.stm32.tick(t_ns)

    def _gap8_link(self, t_ns: int) -> None:
        """The GAP8 side reads what arrived (STATE frames) and says it is alive: the node
        itself, or the oracle."""
        data = self.gap8_rx.read()
        self.gap8.receive(data)
        if self.bridge is not None:
            self.bridge.link(data)
        elif t_ns % 1_000_000_000 == 0:
            self.gap8.send_heartbeat()

    def _camera_frame(self, t_ns: int) -> None:
        """A camera frame to the node, after the link bytes that arrived before it."""
        self._gap8_link(t_ns)
        truth = self.truth()
        scene = scene_at(self.scenario.room, self.subject, self.behaviour, self.t_rel_s(t_ns))
        frame = self.camera.capture(render(scene, camera_pose(truth.position, truth.quaternion)),
                                    self._camera_rng)
        self.bridge.frame(t_ns, self._frame_seq, frame)
        self._frame_seq += 1
        self._record_capture(t_ns, base_pose(truth, CAMERA_OFFSET_M, scene.head_position,
                                             scene.head_yaw))
        if self.log is not None:
            self.log.write("/camera/image", t_ns,
                           schemas.raw_image_mono8(t_ns, "camera", window(frame)))

    def _record_capture(self, t_ns: int, pose: tuple[float, float, float, float]) -> None:
        """The true base pose at a frame's capture: kept for the summary's MAE, logged on
        /perception/truth."""
        self._truth_at_capture[t_ns] = pose
        if self.log is not None:
            x, y, z, phi = pose
            self.log.write("/perception/truth", t_ns, {"x": x, "y": y, "z": z, "phi": phi,
                                                       "capture_time_ns": t_ns})

    def _commander_event(self, event: Event) -> None:
        t_ns = self.clock.now_ns
        if self.log is not None:
            log_event(self.log, t_ns, event)
        if event.phase is not None:
            self._enter_phase(event.t_ns, event.phase, event.message, "stm32")

    def _pose_received(self, frame: dict) -> None:
        """A SUBJECT_POSE frame the STM32 received: logged, and scored if valid."""
        if self.log is not None:
            log_pose(self.log, self.clock.now_ns, frame)
        if frame["valid"]:
            self._score(frame["capture_time_usec"] * 1000, frame["x"], frame["y"], frame["z"],
                        frame["phi"])

    def _score(self, capture_ns: int, x: float, y: float, z: float, phi: float) -> None:
        truth = self._truth_at_capture.pop(capture_ns, None)
        if truth is None or not all(map(math.isfinite, (x, y, z, phi))):
            return
        tx, ty, tz, tphi = truth
        sums = self._abs_error_sum
        sums[0] += abs(x - tx)
        sums[1] += abs(y - ty)
        sums[2] += abs(z - tz)
        sums[3] += abs(math.remainder(abs(phi - tphi), math.tau))
        self._predictions_matched += 1

    def _camera(self, t_ns: int) -> None:
        head, yaw = self._head(t_ns)
        self._record_capture(t_ns, self.oracle.frame(t_ns, self.truth(), CAMERA_OFFSET_M,
                                                     head, yaw))

    def _crash_check(self, t_ns: int) -> None:
        if self.crashed:
            return
        truth = self.truth()
        if tilt(truth.quaternion) > CRASH_TILT_RAD:
            self._crash(t_ns, "world: the drone tipped over")
            return
        obstacle = self._collision(truth.position, t_ns)
        if obstacle is not None:
            # An impact stops the propellers: the world cuts the motors for good.
            self._motors_cut = True
            self._crash(t_ns, f"world: the drone hit {obstacle}")

    def _crash(self, t_ns: int, message: str) -> None:
        self.crashed = True
        self._event(t_ns, schemas.LogLevel.ERROR, message)
        self._enter_phase(t_ns, "crashed", message, "sitl")

    def _collision(self, position: Vec3, t_ns: int) -> str | None:
        """What the drone (a sphere of DRONE_RADIUS_M) touches: the room's walls or ceiling,
        or the person (a vertical cylinder of PERSON_RADIUS_M up to the top of the head)."""
        x, y, z = position
        room, r = self.scenario.room, DRONE_RADIUS_M
        if z + r > room.height_m:
            return "the ceiling"
        if not (room.origin_x_m + r < x < room.origin_x_m + room.size_x_m - r
                and room.origin_y_m + r < y < room.origin_y_m + room.size_y_m - r):
            return "a wall"
        (hx, hy, hz), _ = self._head(t_ns)
        if math.hypot(x - hx, y - hy) < PERSON_RADIUS_M + r and z - r < hz + HEAD_TOP_M:
            return "the person"
        return None

    def _log_link(self, t_ns: int) -> None:
        write_raw(self.log, t_ns, "stm32_to_gap8", self.gap8_rx)
        write_raw(self.log, t_ns, "gap8_to_stm32", self.stm32.rx)
        write_stats(self.log, t_ns, self.stm32.endpoint, self.gap8,
                    self.stm32.app.poses_rejected)

    def _control(self, t_ns: int) -> None:
        truth = self.truth()
        if not self.crashed and tilt(truth.quaternion) > CRASH_TILT_RAD:
            self.pilot.armed = False
            self._crash(t_ns, "crash: tilt beyond 60°, motors cut")
        self.pwm = self.pilot.command(truth)

    def _mission(self, t_ns: int) -> None:
        m = self.scenario.mission
        t = t_ns / 1e9
        start = self.scenario.drone.position_m
        hover = (start[0], start[1], start[2] + m.takeoff_height_m)
        if self.crashed:
            return
        if m.land_s and t >= m.land_s:
            if self._mission_phase != "land":
                self._phase(t_ns, "land", "landing")
            x, y, _ = self.truth().position
            self.pilot.target = (x, y, start[2] - 0.05)
            if self.truth().on_ground:
                self.pilot.armed = False
            return
        if t < m.takeoff_s:
            return
        if self._mission_phase == "idle":
            self.pilot.armed = True
            self.pilot.target = hover
            self.pilot.target_yaw = self.scenario.drone.yaw_rad
            self._phase(t_ns, "takeoff", f"take-off to {m.takeoff_height_m:.2f} m")
        if m.kind == "waypoints" and t >= m.cnn_enable_s:
            index = min(int((t - m.cnn_enable_s) / m.waypoint_period_s), len(m.waypoints_m) - 1)
            if index != self._waypoint:
                if self._waypoint < 0:
                    self._enter_phase(t_ns, "waypoints", "waypoints started", "sitl")
                self._waypoint = index
                self.pilot.target = m.waypoints_m[index]
                self._event(t_ns, schemas.LogLevel.INFO, f"waypoint {index}: {m.waypoints_m[index]}")
        elif m.kind == "follow" and t >= m.cnn_enable_s:
            if self._mission_phase != "follow":
                self._phase(t_ns, "follow", "follow enabled (CNN output enabled)")
            self.pilot.target, self.pilot.target_yaw = self._follow_target(t_ns)

    def _follow_target(self, t_ns: int) -> tuple[Vec3, float]:
        """1.3 m in front of the subject's head at eye level, facing it (truth-fed)."""
        (hx, hy, hz), yaw = self._head(t_ns)
        target = (hx + FOLLOW_DISTANCE_M * math.cos(yaw), hy + FOLLOW_DISTANCE_M * math.sin(yaw), hz)
        return target, math.atan2(hy - target[1], hx - target[0])

    def _flow(self, t_ns: int) -> None:
        truth = self.truth()
        sample = self.flow.sample(t_ns, truth, truth.position[2], 1.0 / self.scenario.sensors.flow.rate_hz)
        if sample is not None:
            if self.stm32 is not None:
                self.stm32.flow(sample)
            for tap in self.taps:
                tap("flow", sample)
        if sample is not None and self.log is not None:
            self.log.write("/sensors/flow", t_ns, {"t_ns": t_ns, "dpixel_x": sample.dpixel_x,
                                                    "dpixel_y": sample.dpixel_y, "dt_s": sample.dt_s})

    def _range(self, t_ns: int) -> None:
        truth = self.truth()
        sample = self.range.sample(t_ns, truth, truth.position[2])
        if sample is not None:
            if self.stm32 is not None:
                self.stm32.range(sample)
            for tap in self.taps:
                tap("range", sample)
        if self.log is not None:
            self.log.write("/sensors/range", t_ns, {
                "t_ns": t_ns, "distance_m": None if sample is None else sample.distance_m})

    def _log_truth(self, t_ns: int) -> None:
        log = self.log
        truth = self.truth()
        log.write("/truth/drone", t_ns, schemas.pose_in_frame(t_ns, "world", truth.position,
                                                              truth.quaternion))
        log.write("/truth/state", t_ns, {
            "velocity": truth.velocity, "body_rates": truth.body_rates, "euler": truth.euler,
            "specific_force": truth.specific_force, "on_ground": truth.on_ground})
        log.write("/tf", t_ns, schemas.frame_transform(t_ns, "world", "drone", truth.position,
                                                       truth.quaternion))
        head, yaw = self._head(t_ns)
        log.write("/truth/subject", t_ns, schemas.pose_in_frame(t_ns, "world", head, yaw_quat(yaw)))
        if self.stm32 is not None:
            self.stm32.log(log, t_ns, truth.motor_thrust)
            return
        log.write("/control/motors", t_ns, {"pwm": self.pwm, "thrust_n": truth.motor_thrust})
        pilot = self.pilot
        if pilot is not None:
            log.write("/control/setpoint", t_ns, {"mode": "position" if pilot.armed else "idle",
                                                  "position": pilot.target, "velocity": None,
                                                  "yaw": pilot.target_yaw, "yaw_rate": None})

    def _log_scene(self, t_ns: int) -> None:
        # Entities persist until replaced: the person is re-sent when it moved, and once a
        # second anyway so that a viewer opening the log mid-way soon has it.
        pose = self.behaviour.at(self.t_rel_s(t_ns))
        if pose == self._scene_pose and t_ns < self._scene_refresh_ns:
            return
        self._scene_pose = pose
        self._scene_refresh_ns = t_ns + SCENE_REFRESH_NS
        scene = scene_at(self.scenario.room, self.subject, self.behaviour, self.t_rel_s(t_ns))
        first = not self._room_logged
        self._room_logged = True
        self.log.write("/scene", t_ns, scene_update(scene, t_ns, room=first))
        x, y, _ = scene.head_position
        self.log.write("/tf", t_ns, schemas.frame_transform(t_ns, "world", "subject",
                                                            (x, y, 0.0), yaw_quat(scene.head_yaw)))

    def close_log(self) -> None:
        """Close the flight log of a world that will not fly (again): ``run`` closes it
        itself; closing twice is harmless."""
        if self.log is not None:
            self.log.close()

    def kill_node_at(self, t_s: float) -> None:
        """Fault injection: SIGKILL the perception node at simulated ``t_s`` (the flight
        side must see a link loss and its failsafe act)."""
        if self._perception is None:
            raise ValueError("no perception node in this flight")
        t_ns = self.clock.step_ns * max(1, round(t_s * 1e9 / self.clock.step_ns))

        def kill(now_ns: int) -> None:
            if now_ns == t_ns:
                self._node.kill()
                self._event(now_ns, schemas.LogLevel.WARNING, "fault: perception node killed")
        self.clock.add_task("kill node", NEVER_AGAIN_NS, kill, first_ns=t_ns)

    # -- events -----------------------------------------------------------------------------

    def _phase(self, t_ns: int, phase: str, message: str) -> None:
        """The test pilot's mission enters ``phase``."""
        self._mission_phase = phase
        self._event(t_ns, schemas.LogLevel.INFO, message)
        self._enter_phase(t_ns, phase, message, "sitl")

    def _enter_phase(self, t_ns: int, phase: str, detail: str, source: str) -> None:
        """The mission is in ``phase`` from ``t_ns`` on: logged once per change on
        /mission/phase (at the current tick). A crash is for good: what the commander
        decides after the world saw one (landing, say) is not a phase of the mission."""
        if phase == self.phase or self.phase == "crashed":
            return
        self.phase = phase
        if self.log is not None:
            self.log.write("/mission/phase", self.clock.now_ns, {
                "t_ns": t_ns, "phase": phase, "detail": detail, "source": source})

    def _event(self, t_ns: int, level: schemas.LogLevel, message: str) -> None:
        if self.log is not None:
            self.log.write("/events", t_ns, schemas.log_line(t_ns, level, message, "sitl"))

    # -- running ----------------------------------------------------------------------------

    def run(self, duration_s: float | None = None, realtime: bool = False,
            progress: bool = False, stop: Callable[[], bool] | None = None) -> FlightSummary:
        """Fly the scenario (or ``duration_s`` of it) and close the log, even on Ctrl-C.
        ``progress`` shows a bar of simulated seconds (on a terminal only). ``stop``, if
        given, is asked after every tick; when it is true the flight ends there, the log
        is closed whole and KeyboardInterrupt is raised, as for Ctrl-C."""
        duration_s = self.scenario.duration_s if duration_s is None else duration_s
        bar = tqdm(total=round(duration_s), unit="sim s", disable=not progress or None, leave=False)
        if not bar.disable:
            self.clock.add_task("progress", period_ns(1), lambda t: bar.update(1))
        start = time.perf_counter()
        interrupts: list[int] = []
        try:
            with _interrupts_between_ticks(interrupts):
                if self._perception is not None:
                    self.bridge = Gap8Bridge(self._node, self._node.ready())
                if self.log is not None:
                    t0 = self.clock.now_ns
                    self.log.write("/tf", t0, schemas.frame_transform(
                        t0, "drone", "camera", CAMERA_OFFSET_M, IDENTITY_Q))
                if self.pilot is not None or self.stm32 is not None:
                    self._enter_phase(self.clock.now_ns, "idle", "on the ground, before take-off",
                                      "sitl")
                self.clock.run_until(
                    self.clock.now_ns + round(duration_s * 1e9), realtime=realtime,
                    stop=lambda: bool(interrupts) or (stop is not None and stop()))
        finally:
            bar.close()
            self._stop_node()
            if self.log is not None:
                self.log.close()
        if interrupts or (stop is not None and stop()):
            raise KeyboardInterrupt
        wall = time.perf_counter() - start
        truth = self.truth()
        bridge = self.bridge
        summary = FlightSummary(
            scenario=self.scenario.name, seed=self.scenario.seed, model=self.model_name,
            duration_s=duration_s,
            wall_s=wall, realtime_factor=duration_s / wall if wall > 0 else math.inf,
            messages=self.log.messages_written if self.log is not None else 0,
            log=str(self.log.path) if self.log is not None else None,
            final_position_m=truth.position, crashed=self.crashed,
            frames=bridge.frames if bridge else (self.oracle.sent if self.oracle else 0),
            frames_dropped=bridge.frames_dropped if bridge else 0,
            link_errors=self._link_errors(),
            perception_failure=bridge.failure if bridge else None)
        if self._predictions_matched:
            summary.mae = {axis: total / self._predictions_matched for axis, total in
                           zip(("x", "y", "z", "phi"), self._abs_error_sum)}
        if self.scenario.mission.kind == "follow" and self.stm32 is not None:
            target, _ = self._follow_target(self.clock.now_ns)
            summary.final_horizontal_error_m = math.dist(truth.position[:2], target[:2])
            summary.final_vertical_error_m = truth.position[2] - target[2]
        return summary

    def _stop_node(self) -> None:
        """Leave the node idle for another flight, or end it if this world started it."""
        if self.bridge is not None:
            self.bridge.finish()
        if self._own_node:
            self._node.close()

    def _link_errors(self) -> int:
        if self.stm32 is None:
            return 0
        total = 0
        for stats in (self.stm32.endpoint.stats, self.gap8.stats):
            d = stats.as_dict()
            total += d["crc_errors"] + d["seq_gaps"] + d["signature_rejects"] + d["unknown_ids"]
        return total
