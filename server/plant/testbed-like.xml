<!--
  TREP testbed-like truth (SPEC §14): the shipped trep model with the effects a real
  testbed has turned on, for tests, training and the benchmark.  Run it as the plant
  (`trep serve --plant sim --plant-model testbed-like`, `trep emulator --model
  testbed-like --calibration testbed-like`) while the controllers keep believing `trep`.

  What differs from trep.xml, and why it is plausible:
  - Coulomb friction in the harmonic drives (frictionloss): 0.03 N m at the shoulders,
    0.008 N m at the elbows (1.5 % of the servos' torque limits).
  - The velocity servos' gain kv (their bandwidth): shoulder u1 -12 %, elbow u2 +8 %,
    shoulder l1 +6 %, elbow l2 -10 % (drivers tuned by hand, one per joint).
  - The beam: K_b 293 -> 310 N/m (+5.8 %), D_b 2.12 -> 2.60 N s/m (+23 %): the
    stiffness is known to a few per cent, the damping to tens.
  - The payloads at the tips: upper 0.095 -> 0.110 kg (+16 %), lower 0.095 -> 0.086 kg
    (-9.5 %): a gripper swapped, a sensor added.
  - As weighed, unchanged: the base body (1.51 kg), the links and drives.  Armature
    stays 0: the drives' reflected inertia is already in I1, I2.
  The sensing side (gauge gain and zero, its drift, the D/A gains, the encoders' home
  counts) is in testbed-like.toml, the emulated I/O box's calibration.
-->
<mujoco model="testbed-like">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <!-- 1 kHz physics, one step per 1 kHz control tick (the control period must be a
       whole multiple of this; the sim backend checks).  A MuJoCo step costs ~4 us
       here, so each halving of the timestep costs headless replay speed. -->
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <custom>
    <!-- Encoders: counts per joint revolution (quantum 2 pi / 200000 rad). -->
    <numeric name="encoder_counts_per_rev" data="200000"/>
    <!-- Strain gauge on x_b: white noise sigma (m), first-order amplifier
         filter cut-off (Hz), ADC bits over +/- range (m). -->
    <numeric name="strain_noise_sigma" data="1e-5"/>
    <numeric name="strain_filter_hz" data="100"/>
    <numeric name="strain_adc_bits" data="12"/>
    <numeric name="strain_range" data="0.01"/>
  </custom>

  <default>
    <geom contype="0" conaffinity="0"/>
    <joint type="hinge" axis="0 0 1"/>
    <default class="link">
      <geom type="capsule" size="0.006" rgba="0.75 0.75 0.8 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <!-- The beam, for drawing only: 0.4 m long, its tip at the origin. -->
    <geom name="beam" type="box" pos="0 -0.2 -0.1" size="0.0005 0.2 0.045" rgba="0.6 0.6 0.3 0.4"/>

    <body name="base" pos="0 0 0">
      <joint name="x_b" type="slide" axis="1 0 0" stiffness="310" damping="2.60"/>
      <inertial pos="0 0 0" mass="1.51" diaginertia="1e-3 1e-3 1e-3"/>
      <geom name="base_plate" type="box" size="0.02 0.02 0.06" rgba="0.4 0.4 0.45 1"/>

      <!-- Upper arm, layer z = +0.05 -->
      <body name="u_link1" pos="0 0 0.05">
        <joint name="q_u1" range="-0.40 3.54" frictionloss="0.03"/>
        <inertial pos="0.05 0 0" mass="0.025" diaginertia="1.35e-2 1.35e-2 1.35e-2"/>
        <geom class="link" fromto="0 0 0 0.1 0 0"/>
        <body name="u_elbow_drive" pos="0.1 0 0">
          <inertial pos="0 0 0" mass="0.285" diaginertia="1e-9 1e-9 1e-9"/>
        </body>
        <body name="u_link2" pos="0.1 0 0">
          <joint name="q_u2" range="-3.08 3.08" frictionloss="0.008"/>
          <inertial pos="0.05 0 0" mass="0.025" diaginertia="3.07e-3 3.07e-3 3.07e-3"/>
          <geom class="link" fromto="0 0 0 0.1 0 0"/>
          <body name="u_tip_payload" pos="0.1 0 0">
            <inertial pos="0 0 0" mass="0.110" diaginertia="1e-9 1e-9 1e-9"/>
            <site name="u_tip" size="0.008"/>
          </body>
        </body>
      </body>

      <!-- Lower arm, layer z = -0.05, same structure and conventions -->
      <body name="l_link1" pos="0 0 -0.05">
        <joint name="q_l1" range="-0.40 3.54" frictionloss="0.03"/>
        <inertial pos="0.05 0 0" mass="0.025" diaginertia="1.35e-2 1.35e-2 1.35e-2"/>
        <geom class="link" fromto="0 0 0 0.1 0 0"/>
        <body name="l_elbow_drive" pos="0.1 0 0">
          <inertial pos="0 0 0" mass="0.285" diaginertia="1e-9 1e-9 1e-9"/>
        </body>
        <body name="l_link2" pos="0.1 0 0">
          <joint name="q_l2" range="-3.08 3.08" frictionloss="0.008"/>
          <inertial pos="0.05 0 0" mass="0.025" diaginertia="3.07e-3 3.07e-3 3.07e-3"/>
          <geom class="link" fromto="0 0 0 0.1 0 0"/>
          <body name="l_tip_payload" pos="0.1 0 0">
            <inertial pos="0 0 0" mass="0.086" diaginertia="1e-9 1e-9 1e-9"/>
            <site name="l_tip" size="0.008"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="servo_u1" joint="q_u1" kv="3.296" forcerange="-2.0 2.0"/>
    <velocity name="servo_u2" joint="q_u2" kv="0.692" forcerange="-0.5 0.5"/>
    <velocity name="servo_l1" joint="q_l1" kv="3.971" forcerange="-2.0 2.0"/>
    <velocity name="servo_l2" joint="q_l2" kv="0.577" forcerange="-0.5 0.5"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 1.5707963267948966 0 1.5707963267948966 0"/>
  </keyframe>
</mujoco>
