<?xml version="1.0"?>
<!--
  Crazyflie 2.1 + AI-deck for JSBSim, loaded by sitl/airframe.py (never on its own).

  This file holds the *structure* of the model only. Every number that describes the
  vehicle (mass, inertia, motor and foot positions, thrust and drag coefficients, contact
  gains) lives in sitl.airframe.AirframeParams and is written into the properties below,
  converted by sitl/units.py, before run_ic(). The values in this file are placeholders
  that only keep the model well-formed until then (a non-zero mass, non-zero kf).

  Frames (JSBSim's): body x forward, y right, z down; structural frame x aft, y right,
  z up, in inches, with the CG at its origin. Units: lbf, ft, slug, s.

  Per step, Python writes only external_reactions/rotorN/magnitude (lbf, rotor M1..M4 in
  firmware numbering); rotor drag and the yaw reaction moment are computed here from
  those magnitudes, so that they cost no Python<->JSBSim traffic.
-->
<fdm_config name="crazyflie" version="2.0" release="BETA">

  <fileheader>
    <author>StateFly</author>
    <description>Crazyflie 2.1 nano quadrotor with AI-deck; four thrust forces, rotor
      drag after Foerster 2015, quadratic body drag, four compliant feet.</description>
    <reference refID="Foerster2015" author="J. Foerster"
      title="System Identification of the Crazyflie 2.0 Nano Quadrocopter" date="2015"/>
  </fileheader>

  <!-- No aerodynamic surfaces: the reference areas only satisfy the loader. -->
  <metrics>
    <wingarea unit="FT2"> 1.0 </wingarea>
    <wingspan unit="FT"> 1.0 </wingspan>
    <chord unit="FT"> 1.0 </chord>
    <htailarea unit="FT2"> 0.0 </htailarea>
    <htailarm unit="FT"> 0.0 </htailarm>
    <vtailarea unit="FT2"> 0.0 </vtailarea>
    <vtailarm unit="FT"> 0.0 </vtailarm>
    <!-- Drag acts at the CG, which sits at the structural origin. -->
    <location name="AERORP" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <!--
    All mass is in six point masses, three symmetric pairs on the body axes, so that
    Python can set any mass and diagonal inertia at run time through
    inertia/pointmass-weight-lbs[i] and inertia/pointmass-location-*-inches[i]
    (JSBSim has no writable inertia property). Order: +x, -x, +y, -y, +z, -z.
  -->
  <mass_balance>
    <emptywt unit="LBS"> 0 </emptywt>
    <location name="CG" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <pointmass name="px"> <weight unit="LBS"> 0.01 </weight>
      <location unit="IN"> <x> 1 </x> <y> 0 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="nx"> <weight unit="LBS"> 0.01 </weight>
      <location unit="IN"> <x> -1 </x> <y> 0 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="py"> <weight unit="LBS"> 0.01 </weight>
      <location unit="IN"> <x> 0 </x> <y> 1 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="ny"> <weight unit="LBS"> 0.01 </weight>
      <location unit="IN"> <x> 0 </x> <y> -1 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="pz"> <weight unit="LBS"> 0.01 </weight>
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 1 </z> </location> </pointmass>
    <pointmass name="nz"> <weight unit="LBS"> 0.01 </weight>
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> -1 </z> </location> </pointmass>
  </mass_balance>

  <!--
    Four feet under the motors (positions set from Python). STRUCTURE contacts have the
    same friction in every direction, as a plastic foot has. The vertical force on each
    foot is k*x + c*v while compressing (v > 0) and k*x + c_rebound*v while extending,
    written as k*x + c_rebound*v + (c - c_rebound)*max(v, 0); JSBSim clips it so that a
    foot only pushes.
  -->
  <ground_reactions>
    <property value="0"> statefly/contact/spring-lbs_ft </property>
    <property value="0"> statefly/contact/damping-lbs_sec_ft </property>
    <property value="0"> statefly/contact/rebound-damping-lbs_sec_ft </property>
    <contact type="STRUCTURE" name="foot1">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <static_friction> 0 </static_friction>
      <dynamic_friction> 0 </dynamic_friction>
      <strut_force><function><product><value> -1 </value><sum>
        <product><property> statefly/contact/spring-lbs_ft </property>
          <property> contact/unit[0]/compression-ft </property></product>
        <product><property> statefly/contact/rebound-damping-lbs_sec_ft </property>
          <property> contact/unit[0]/compression-velocity-fps </property></product>
        <product><difference><property> statefly/contact/damping-lbs_sec_ft </property>
            <property> statefly/contact/rebound-damping-lbs_sec_ft </property></difference>
          <max><value> 0 </value>
            <property> contact/unit[0]/compression-velocity-fps </property></max></product>
      </sum></product></function></strut_force>
    </contact>
    <contact type="STRUCTURE" name="foot2">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <static_friction> 0 </static_friction>
      <dynamic_friction> 0 </dynamic_friction>
      <strut_force><function><product><value> -1 </value><sum>
        <product><property> statefly/contact/spring-lbs_ft </property>
          <property> contact/unit[1]/compression-ft </property></product>
        <product><property> statefly/contact/rebound-damping-lbs_sec_ft </property>
          <property> contact/unit[1]/compression-velocity-fps </property></product>
        <product><difference><property> statefly/contact/damping-lbs_sec_ft </property>
            <property> statefly/contact/rebound-damping-lbs_sec_ft </property></difference>
          <max><value> 0 </value>
            <property> contact/unit[1]/compression-velocity-fps </property></max></product>
      </sum></product></function></strut_force>
    </contact>
    <contact type="STRUCTURE" name="foot3">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <static_friction> 0 </static_friction>
      <dynamic_friction> 0 </dynamic_friction>
      <strut_force><function><product><value> -1 </value><sum>
        <product><property> statefly/contact/spring-lbs_ft </property>
          <property> contact/unit[2]/compression-ft </property></product>
        <product><property> statefly/contact/rebound-damping-lbs_sec_ft </property>
          <property> contact/unit[2]/compression-velocity-fps </property></product>
        <product><difference><property> statefly/contact/damping-lbs_sec_ft </property>
            <property> statefly/contact/rebound-damping-lbs_sec_ft </property></difference>
          <max><value> 0 </value>
            <property> contact/unit[2]/compression-velocity-fps </property></max></product>
      </sum></product></function></strut_force>
    </contact>
    <contact type="STRUCTURE" name="foot4">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <static_friction> 0 </static_friction>
      <dynamic_friction> 0 </dynamic_friction>
      <strut_force><function><product><value> -1 </value><sum>
        <product><property> statefly/contact/spring-lbs_ft </property>
          <property> contact/unit[3]/compression-ft </property></product>
        <product><property> statefly/contact/rebound-damping-lbs_sec_ft </property>
          <property> contact/unit[3]/compression-velocity-fps </property></product>
        <product><difference><property> statefly/contact/damping-lbs_sec_ft </property>
            <property> statefly/contact/rebound-damping-lbs_sec_ft </property></difference>
          <max><value> 0 </value>
            <property> contact/unit[3]/compression-velocity-fps </property></max></product>
      </sum></product></function></strut_force>
    </contact>
  </ground_reactions>

  <!--
    Sum of the four rotor speeds (rad/s), omega_i = sqrt(T_i / kf), which Foerster's
    drag model multiplies. Computed from the thrust magnitudes Python set this step.
  -->
  <system name="rotor-speed">
    <property value="1"> statefly/rotor/thrust-coeff-lbs_sec2 </property>
    <channel name="rotor-speed">
      <fcs_function name="statefly/rotor/speed-sum-rad_sec">
        <function><sum>
          <pow><quotient><property> external_reactions/rotor1/magnitude </property>
            <property> statefly/rotor/thrust-coeff-lbs_sec2 </property></quotient>
            <value> 0.5 </value></pow>
          <pow><quotient><property> external_reactions/rotor2/magnitude </property>
            <property> statefly/rotor/thrust-coeff-lbs_sec2 </property></quotient>
            <value> 0.5 </value></pow>
          <pow><quotient><property> external_reactions/rotor3/magnitude </property>
            <property> statefly/rotor/thrust-coeff-lbs_sec2 </property></quotient>
            <value> 0.5 </value></pow>
          <pow><quotient><property> external_reactions/rotor4/magnitude </property>
            <property> statefly/rotor/thrust-coeff-lbs_sec2 </property></quotient>
            <value> 0.5 </value></pow>
        </sum></function>
      </fcs_function>
    </channel>
  </system>

  <!--
    Thrust: four forces along body -z (up) at the rotor hubs; magnitudes in lbf from
    Python. Yaw reaction: sum of yaw-arm_i * T_i about body z (down), where yaw-arm_i is
    the signed torque-per-thrust of rotor i (ft), set from sitl.motors.
  -->
  <external_reactions>
    <property value="0"> statefly/rotor/yaw-arm-1-ft </property>
    <property value="0"> statefly/rotor/yaw-arm-2-ft </property>
    <property value="0"> statefly/rotor/yaw-arm-3-ft </property>
    <property value="0"> statefly/rotor/yaw-arm-4-ft </property>
    <force name="rotor1" frame="BODY">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor2" frame="BODY">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor3" frame="BODY">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor4" frame="BODY">
      <location unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <moment name="rotor-yaw" frame="BODY">
      <function><sum>
        <product><property> statefly/rotor/yaw-arm-1-ft </property>
          <property> external_reactions/rotor1/magnitude </property></product>
        <product><property> statefly/rotor/yaw-arm-2-ft </property>
          <property> external_reactions/rotor2/magnitude </property></product>
        <product><property> statefly/rotor/yaw-arm-3-ft </property>
          <property> external_reactions/rotor3/magnitude </property></product>
        <product><property> statefly/rotor/yaw-arm-4-ft </property>
          <property> external_reactions/rotor4/magnitude </property></product>
      </sum></function>
      <direction> <x> 0 </x> <y> 0 </y> <z> 1 </z> </direction>
    </moment>
  </external_reactions>

  <!--
    Drag in body axes (X forward, Y right, Z down), relative to the air, at the CG:
      rotor drag (Foerster 2015): F = -K * sum(omega_i) * v      K in slug/rad
      body drag:                  F = -rho/2 * CdA * |v| * v     CdA in ft2
  -->
  <aerodynamics>
    <property value="0"> statefly/rotor/drag-xy-slug </property>
    <property value="0"> statefly/rotor/drag-z-slug </property>
    <property value="0"> statefly/body/drag-area-xy-ft2 </property>
    <property value="0"> statefly/body/drag-area-z-ft2 </property>
    <!-- No aerodynamic moments; declaring the body moment axes keeps JSBSim from
         logging that it chose them by default. -->
    <axis name="ROLL"/>
    <axis name="X">
      <function name="aero/force/x-drag-lbs">
        <product>
          <value> -1 </value>
          <property> velocities/u-aero-fps </property>
          <sum>
            <product><property> statefly/rotor/drag-xy-slug </property>
              <property> statefly/rotor/speed-sum-rad_sec </property></product>
            <product><value> 0.5 </value><property> atmosphere/rho-slugs_ft3 </property>
              <property> statefly/body/drag-area-xy-ft2 </property>
              <property> velocities/vt-fps </property></product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="Y">
      <function name="aero/force/y-drag-lbs">
        <product>
          <value> -1 </value>
          <property> velocities/v-aero-fps </property>
          <sum>
            <product><property> statefly/rotor/drag-xy-slug </property>
              <property> statefly/rotor/speed-sum-rad_sec </property></product>
            <product><value> 0.5 </value><property> atmosphere/rho-slugs_ft3 </property>
              <property> statefly/body/drag-area-xy-ft2 </property>
              <property> velocities/vt-fps </property></product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="Z">
      <function name="aero/force/z-drag-lbs">
        <product>
          <value> -1 </value>
          <property> velocities/w-aero-fps </property>
          <sum>
            <product><property> statefly/rotor/drag-z-slug </property>
              <property> statefly/rotor/speed-sum-rad_sec </property></product>
            <product><value> 0.5 </value><property> atmosphere/rho-slugs_ft3 </property>
              <property> statefly/body/drag-area-z-ft2 </property>
              <property> velocities/vt-fps </property></product>
          </sum>
        </product>
      </function>
    </axis>
  </aerodynamics>

  <!--
    A room-sized world: a non-rotating sphere with the WGS84 equatorial radius and
    GM = g0 * a^2, so gravity at the floor is exactly g0 = 9.80665 m/s^2 (32.174049 ft/s^2),
    points along local down, and there are no Coriolis or centrifugal terms. Airframe
    also selects the spherical gravity model (simulation/gravity-model = 0).
  -->
  <planet name="statefly-room">
    <semimajor_axis unit="FT"> 20925646.32546 </semimajor_axis>
    <semiminor_axis unit="FT"> 20925646.32546 </semiminor_axis>
    <rotation_rate unit="RAD/SEC"> 0 </rotation_rate>
    <GM unit="FT3/SEC2"> 1.4088458419743268e16 </GM>
    <J2> 0 </J2>
  </planet>

</fdm_config>
