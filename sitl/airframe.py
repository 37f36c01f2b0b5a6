"""The Crazyflie 2.1 + AI-deck airframe: JSBSim rigid body, four rotors, drag, feet.

``Airframe`` owns one ``jsbsim.FGFDMExec`` loaded with ``sitl/data/crazyflie``. Inputs are
the four motor PWMs; outputs are ground truth in ``world`` (z up) and ``body`` (FLU), SI
units (docs/design.md "Frames and units"). All JSBSim units and frames go through
``sitl.units``.

Forces and moments on the body:
- thrust of M1..M4 (``sitl.motors``) along body z, at the motor positions, so that roll
  and pitch torques come from JSBSim's r x F;
- the rotors' yaw reaction, torque-per-thrust x thrust with the spin signs of
  ``sitl.motors.SPIN_CCW``;
- rotor drag, F = -K · (sum of rotor speeds) · v_body, the model identified in flight by
  Förster 2015 (K_aero = diag(9.1785e-7, 9.1785e-7, 10.311e-7) kg/rad, also used by
  gym-pybullet-drones);
  rotor speeds come from thrust as omega = sqrt(T / kf), kf = 1.28192e-8 N·s² (Förster
  2015 via CrazyS ``crazyflie2.xacro`` ``motor_constant``);
- quadratic body drag, F = -rho/2 · CdA · |v| · v, which takes over when the rotors stop
  (free fall) and at speeds well above Förster's identification range;
- gravity, exactly g0 = 9.80665 m/s² at the floor (a non-rotating spherical planet, see
  the model file);
- four spring-damper feet under the motors, stiffer-damped on rebound so that the drone
  lands without hopping.

Speed: a step writes at most the four thrust magnitudes (only those that changed) and
``inertial()`` reads six values, all through cached property nodes (measured here: node
set 0.07 µs vs fdm["..."] = 0.66 µs; node get 0.09 µs vs fdm["..."] 0.13 µs).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import jsbsim

from scene.rotation import quat_from_euler
from scene.truth import DroneTruth, Inertial, Vec3
from sitl import units
from sitl.motors import MotorParams, Motors

# JSBSim root: the package's own data folder, never the jsbsim wheel's or the CWD.
_DATA_DIR = Path(__file__).resolve().parent / "data"
_MODEL = "crazyflie"
# Fixed so that runs are reproducible should the model ever use JSBSim's random sources
# (it does not today: no bumpy ground, no sensor noise inside JSBSim).
_JSBSIM_SEED = 0


@dataclass(frozen=True, slots=True)
class AirframeParams:
    """Physical description of the vehicle (SI units, ``body`` frame, from the CG)."""

    # Chosen, docs/reference.md §4: 27 g bare (firmware default CF_MASS) + AI-deck (~4.4 g) + Flow
    # deck (~1.6 g; our estimator uses flow and ToF) ≈ 0.033 kg (Bitcraze product pages).
    # Inertia: Förster 2015, about the CG; off-diagonals (~1e-6) neglected.
    mass_kg: float = 0.033
    inertia_kgm2: Vec3 = (1.657e-5, 1.666e-5, 2.926e-5)
    # Centre to motor, X layout: motors at (±arm/√2, ±arm/√2) = (±0.0325, ±0.0325) m.
    arm_m: float = 0.046
    motors: MotorParams = field(default_factory=MotorParams)
    # Rotor thrust coefficient, only used to turn thrust into rotor speed for the drag.
    rotor_kf: float = 1.28192e-8           # N/(rad/s)²  (Förster 2015 / CrazyS)
    rotor_drag_xy: float = 9.1785e-7       # kg/rad      (Förster 2015, K_aero x, y)
    rotor_drag_z: float = 10.311e-7        # kg/rad      (Förster 2015, K_aero z)
    # Cd·A (m²), chosen: Cd ~ 1 times the silhouette of the 92 x 92 x 29 mm frame
    # (Bitcraze spec) with decks and battery: ~12 cm² from the side, ~30 cm² from above.
    # Terminal velocity falling flat is then ~13 m/s.
    body_drag_area_xy_m2: float = 1.2e-3
    body_drag_area_z_m2: float = 3.0e-3
    # Feet: one under each motor, this far below the CG (chosen: the CG is near the PCB,
    # about half of the 29 mm height above the floor).
    foot_depth_m: float = 0.015
    # Per foot, a spring-damper that only pushes. docs/reference.md §7: 20 N/m / 0.5 N·s/m was
    # stable, the F450's gains launch a 30 g model; rule dt < 2m/c and dt·sqrt(k/m) < 1.
    # Chosen: 40 N/m and 0.9 N·s/m while compressing (four feet, 33 g: 2 mm static sag,
    # 11 Hz, damping ratio 0.78; dt·sqrt(k/m) = 0.07), and 4 N·s/m while extending, so
    # that the stored energy is not handed back: a linear damper releases the body
    # while it still moves up, and with thrust near the weight it then hops off the
    # floor (measured: 0.4 m/s touch-downs bounced with one damping for both ways).
    # 2m/c = 4 ms > dt at the stiffer rebound value.
    foot_spring_n_m: float = 40.0
    foot_damping_ns_m: float = 0.9
    foot_rebound_damping_ns_m: float = 4.0
    # Plastic foot on a hard floor (chosen).
    foot_static_friction: float = 0.6
    foot_dynamic_friction: float = 0.5

    def __post_init__(self) -> None:
        ixx, iyy, izz = self.inertia_kgm2
        if self.mass_kg <= 0.0 or min(self.inertia_kgm2) <= 0.0:
            raise ValueError("mass and inertia must be positive")
        # A rigid body's principal moments obey the triangle inequality.
        if ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
            raise ValueError(f"inertia {self.inertia_kgm2} is not physical")
        if self.foot_spring_n_m <= 0.0 or min(self.foot_damping_ns_m,
                                              self.foot_rebound_damping_ns_m) < 0.0:
            raise ValueError("foot spring must be positive and damping non-negative")

    @property
    def motor_positions_m(self) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        """M1 front-right, M2 back-right, M3 back-left, M4 front-left (``body``, m). In the
        CG plane: a rotor's height does not change the moment of a force along body z."""
        d = self.arm_m / math.sqrt(2.0)
        return ((d, -d, 0.0), (-d, -d, 0.0), (-d, d, 0.0), (d, d, 0.0))

    @property
    def rest_height_m(self) -> float:
        """CG height (m) when standing still on the floor: feet minus static sag."""
        sag = self.mass_kg * units.G0_M_S2 / (4.0 * self.foot_spring_n_m)
        return self.foot_depth_m - sag


def _point_masses(mass_kg: float, inertia: Vec3) -> list[tuple[float, Vec3]]:
    """Six equal point masses, a pair on each body axis, with the given total mass and
    diagonal inertia about the CG. A pair of m/3 at ±d on x adds m/3·d² to Iyy and Izz;
    solving the three such equations gives the squared distances."""
    ixx, iyy, izz = inertia
    third = mass_kg / 3.0
    dx = math.sqrt(max(iyy + izz - ixx, 0.0) / 2.0 / third)
    dy = math.sqrt(max(izz + ixx - iyy, 0.0) / 2.0 / third)
    dz = math.sqrt(max(ixx + iyy - izz, 0.0) / 2.0 / third)
    m = mass_kg / 6.0
    return [(m, (dx, 0.0, 0.0)), (m, (-dx, 0.0, 0.0)), (m, (0.0, dy, 0.0)),
            (m, (0.0, -dy, 0.0)), (m, (0.0, 0.0, dz)), (m, (0.0, 0.0, -dz))]


class Airframe:
    """One simulated Crazyflie; ``step`` it at ``dt_s`` with the motor PWMs.

    ``position`` is the initial CG position in ``world`` (m). A height below
    ``params.foot_depth_m`` (the default 0 included) means "standing on the floor": the
    drone is placed at the static equilibrium of its feet, so it starts at rest. ``yaw``
    (rad) is the initial heading, counter-clockwise from world x.
    """

    def __init__(self, params: AirframeParams = AirframeParams(), dt_s: float = 0.001,
                 position: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        if dt_s <= 0.0:
            raise ValueError("dt_s must be positive")
        self.params = params
        self.dt_s = dt_s
        self._dt_ns = round(dt_s * 1e9)
        self._steps = 0
        self._motors = Motors(params.motors, dt_s)

        # JSBSim's message level is a process-wide static; 0 silences its banner and
        # load-time chatter (warnings and errors still reach its logger).
        jsbsim.FGJSBBase().debug_lvl = 0
        fdm = jsbsim.FGFDMExec(str(_DATA_DIR))
        fdm.set_aircraft_path(".")
        if not fdm.load_model(_MODEL):
            raise RuntimeError(f"JSBSim could not load {_DATA_DIR / _MODEL}")
        self._fdm = fdm
        fdm.set_dt(dt_s)
        fdm["simulation/randomseed"] = _JSBSIM_SEED
        fdm["simulation/gravity-model"] = 0  # spherical GM/r², matching the planet
        self._write_params(params)

        self._radius_m = units.ft_to_m(fdm["inertial/sea-level-radius_ft"])
        x, y, z = position
        if z < params.foot_depth_m:
            z = params.rest_height_m
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["ic/lat-gc-rad"] = x / self._radius_m          # north = world x
        fdm["ic/long-gc-rad"] = -y / self._radius_m        # east = -world y
        fdm["ic/h-agl-ft"] = units.m_to_ft(z)
        fdm["ic/psi-true-rad"] = units.euler_world_to_ned(0.0, 0.0, yaw)[2]
        if not fdm.run_ic():
            raise RuntimeError("JSBSim run_ic failed")
        # Specific force = total non-gravitational force / mass; mass is constant.
        self._sf_scale = units.M_PER_FT / fdm["inertia/mass-slugs"]

        node = fdm.get_property_manager().get_node
        self._set_rotor = [node(f"external_reactions/rotor{i}/magnitude").set_double_value
                           for i in range(1, 5)]
        self._applied = [0.0, 0.0, 0.0, 0.0]  # thrust (N) JSBSim currently holds
        self._run = fdm.run
        self._motor_step = self._motors.step

        def get(name: str) -> Callable[[], float]:
            return node(name).get_double_value

        self._p, self._q, self._r = (get("velocities/p-rad_sec"), get("velocities/q-rad_sec"),
                                     get("velocities/r-rad_sec"))
        self._fx, self._fy, self._fz = (get("forces/fbx-total-lbs"),
                                        get("forces/fby-total-lbs"),
                                        get("forces/fbz-total-lbs"))
        self._lat, self._lon, self._h = (get("position/lat-gc-rad"),
                                         get("position/long-gc-rad"),
                                         get("position/h-agl-ft"))
        self._vn, self._ve, self._vd = (get("velocities/v-north-fps"),
                                        get("velocities/v-east-fps"),
                                        get("velocities/v-down-fps"))
        self._phi, self._theta, self._psi = (get("attitude/phi-rad"), get("attitude/theta-rad"),
                                             get("attitude/psi-rad"))
        self._wow = [get(f"contact/unit[{i}]/WOW") for i in range(4)]

    def _write_params(self, p: AirframeParams) -> None:
        """Copy every vehicle number into the model's properties (JSBSim units)."""
        fdm = self._fdm
        for i, (m, pos) in enumerate(_point_masses(p.mass_kg, p.inertia_kgm2)):
            sx, sy, sz = units.flu_to_structural_in(pos)
            fdm[f"inertia/pointmass-weight-lbs[{i}]"] = units.kg_to_jsbsim_lbs(m)
            fdm[f"inertia/pointmass-location-X-inches[{i}]"] = sx
            fdm[f"inertia/pointmass-location-Y-inches[{i}]"] = sy
            fdm[f"inertia/pointmass-location-Z-inches[{i}]"] = sz
        for i, (pos, arm) in enumerate(zip(p.motor_positions_m, self._motors.yaw_arm_m)):
            sx, sy, sz = units.flu_to_structural_in(pos)
            fdm[f"external_reactions/rotor{i + 1}/location-x-in"] = sx
            fdm[f"external_reactions/rotor{i + 1}/location-y-in"] = sy
            fdm[f"external_reactions/rotor{i + 1}/location-z-in"] = sz
            # The model's moment is about body z *down*: flip the sign of the z-up arm.
            fdm[f"statefly/rotor/yaw-arm-{i + 1}-ft"] = -units.m_to_ft(arm)
            fx, fy, fz = units.flu_to_structural_in((pos[0], pos[1], -p.foot_depth_m))
            fdm[f"contact/unit[{i}]/x-position"] = fx
            fdm[f"contact/unit[{i}]/y-position"] = fy
            fdm[f"contact/unit[{i}]/z-position"] = fz
            fdm[f"contact/unit[{i}]/static_friction_coeff"] = p.foot_static_friction
            fdm[f"contact/unit[{i}]/dynamic_friction_coeff"] = p.foot_dynamic_friction
        fdm["statefly/contact/spring-lbs_ft"] = units.n_per_m_to_lbf_per_ft(p.foot_spring_n_m)
        fdm["statefly/contact/damping-lbs_sec_ft"] = units.n_per_m_to_lbf_per_ft(
            p.foot_damping_ns_m)
        fdm["statefly/contact/rebound-damping-lbs_sec_ft"] = units.n_per_m_to_lbf_per_ft(
            p.foot_rebound_damping_ns_m)
        fdm["statefly/rotor/thrust-coeff-lbs_sec2"] = units.n_to_lbf(p.rotor_kf)
        fdm["statefly/rotor/drag-xy-slug"] = units.kg_to_slug(p.rotor_drag_xy)
        fdm["statefly/rotor/drag-z-slug"] = units.kg_to_slug(p.rotor_drag_z)
        fdm["statefly/body/drag-area-xy-ft2"] = units.m2_to_ft2(p.body_drag_area_xy_m2)
        fdm["statefly/body/drag-area-z-ft2"] = units.m2_to_ft2(p.body_drag_area_z_m2)

    def settle_motors(self, pwm: Sequence[int]) -> None:
        """Start with the motors already at the steady state of ``pwm`` (M1..M4), e.g. a
        flight that begins in hover. Only before the first step: the initial state is
        re-run so that JSBSim's first derivatives already include this thrust."""
        if self._steps:
            raise RuntimeError("settle_motors() is only allowed before the first step")
        self._motors.reset(pwm)
        for i, f in enumerate(self._motors.thrust):
            self._applied[i] = f
            self._set_rotor[i](f * units.LBF_PER_N)
        if not self._fdm.run_ic():
            raise RuntimeError("JSBSim run_ic failed")

    @property
    def fdm(self) -> jsbsim.FGFDMExec:
        """The JSBSim executive underneath (for benchmarks and debugging)."""
        return self._fdm

    @property
    def t_ns(self) -> int:
        """Simulated time (ns): steps taken x dt, exact, independent of JSBSim's float clock."""
        return self._steps * self._dt_ns

    def hover_pwm(self) -> int:
        """PWM at which each of the four motors carries a quarter of the weight."""
        return self._motors.pwm_for_thrust(self.params.mass_kg * units.G0_M_S2 / 4.0)

    def step(self, pwm: Sequence[int]) -> None:
        """One physics step of dt with PWM M1..M4 (0..65535) held over the step."""
        f1, f2, f3, f4 = self._motor_step(pwm)
        applied, lbf = self._applied, units.LBF_PER_N
        set1, set2, set3, set4 = self._set_rotor
        # Settled motors cost no property traffic. (Unrolled: this runs at 1 kHz.)
        if f1 != applied[0]:
            applied[0] = f1
            set1(f1 * lbf)
        if f2 != applied[1]:
            applied[1] = f2
            set2(f2 * lbf)
        if f3 != applied[2]:
            applied[2] = f3
            set3(f3 * lbf)
        if f4 != applied[3]:
            applied[3] = f4
            set4(f4 * lbf)
        self._run()
        self._steps += 1

    def inertial(self) -> Inertial:
        """Body rates (rad/s) and specific force (m/s²) in ``body`` (FLU), what an ideal
        IMU at the CG reads: +9.81 m/s² on z standing still or hovering, 0 in free fall."""
        k = self._sf_scale
        # units.frd_to_flu, inlined: this runs at 1 kHz and a call costs more than it does.
        return Inertial((self._p(), -self._q(), -self._r()),
                        (self._fx() * k, -self._fy() * k, -self._fz() * k))

    def truth(self) -> DroneTruth:
        """Full ground truth at ``t_ns``; see ``scene.truth.DroneTruth`` for frames."""
        r, ft, k = self._radius_m, units.M_PER_FT, self._sf_scale
        # The frame conversions of sitl.units, inlined (sign flips: NED and FRD to z up):
        # ned_to_world for position and velocity, euler_ned_to_world, frd_to_flu.
        # Latitude/longitude are exactly 0 at the world origin, so these arcs keep full
        # double precision; the tangent-plane error at 10 m is ~10 µm.
        position = (self._lat() * r, -(self._lon() * r), self._h() * ft)
        velocity = (self._vn() * ft, -(self._ve() * ft), -(self._vd() * ft))
        roll, pitch = self._phi(), -self._theta()
        yaw = math.remainder(-self._psi(), math.tau)  # JSBSim's psi is 0..2π; report -π..π
        w0, w1, w2, w3 = self._wow
        return DroneTruth(
            self._steps * self._dt_ns, position, velocity, quat_from_euler(roll, pitch, yaw),
            (roll, pitch, yaw), (self._p(), -self._q(), -self._r()),
            (self._fx() * k, -(self._fy() * k), -(self._fz() * k)), self._motors.thrust,
            w0() != 0.0 or w1() != 0.0 or w2() != 0.0 or w3() != 0.0)

