<!--
  TREP with a redundant upper arm (SPEC §2.6): the model `redundant`.

  Everything as in trep.xml (read its header for the conventions, the parameters,
  the sensors and the servos), except the upper arm, which has three links:
  - joint 3 (q_u3) is relative to link 2, counter-clockwise positive about +z;
  - link 3 is a copy of link 2: l3 = 0.1 m, lg3 = 0.05 m, 0.025 kg, I3 = I2;
  - joint 3's drive is a point mass m2 = 0.285 kg at the end of link 2 (as the
    elbow drive sits at the end of link 1); the tip payload m4 = 0.095 kg is at the
    end of link 3.  Upper arm 0.74 kg, lower arm 0.43 kg as before.
  - The base body stays 1.51 kg, so H_b = 1.51 + 0.43 + 0.74 = 2.68 kg; K_b, D_b
    unchanged.
  - Home (key "home"): theta_u = [pi/2, 0, 0], theta_l = [pi/2, 0]: both stretched,
    kinematically singular.

  Servos: the same 25 Hz velocity-loop bandwidth at home, kv = 2 pi 25 M_ii(home),
  with M_11 = 0.04463, M_22 = 0.01342, M_33 = 0.00408 kg m^2 for the upper arm.
  The torque limits keep the 2-link arm's margin over M_ii * ddq_max (about 3x):
  4.0, 1.5 and 0.5 N m.  The lower arm's servos are those of trep.xml.

  The controllers build their analytic model of each arm from this file
  (server/control/modelcheck.py: link lengths from the body positions, first moments
  from the masses) and check it against MuJoCo's kinematics and mass matrix at start.
-->
<mujoco model="trep-redundant">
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
      <joint name="x_b" type="slide" axis="1 0 0" stiffness="293" damping="2.12"/>
      <inertial pos="0 0 0" mass="1.51" diaginertia="1e-3 1e-3 1e-3"/>
      <geom name="base_plate" type="box" size="0.02 0.02 0.06" rgba="0.4 0.4 0.45 1"/>

      <!-- Upper arm (3 links), layer z = +0.05 -->
      <body name="u_link1" pos="0 0 0.05">
        <joint name="q_u1" range="-0.40 3.54"/>
        <inertial pos="0.05 0 0" mass="0.025" diaginertia="1.35e-2 1.35e-2 1.35e-2"/>
        <geom class="link" fromto="0 0 0 0.1 0 0"/>
        <body name="u_elbow_drive" pos="0.1 0 0">
          <inertial pos="0 0 0" mass="0.285" diaginertia="1e-9 1e-9 1e-9"/>
        </body>
        <body name="u_link2" pos="0.1 0 0">
          <joint name="q_u2" range="-3.08 3.08"/>
          <inertial pos="0.05 0 0" mass="0.025" diaginertia="3.07e-3 3.07e-3 3.07e-3"/>
          <geom class="link" fromto="0 0 0 0.1 0 0"/>
          <body name="u_wrist_drive" pos="0.1 0 0">
            <inertial pos="0 0 0" mass="0.285" diaginertia="1e-9 1e-9 1e-9"/>
          </body>
          <body name="u_link3" pos="0.1 0 0">
            <joint name="q_u3" range="-3.08 3.08"/>
            <inertial pos="0.05 0 0" mass="0.025" diaginertia="3.07e-3 3.07e-3 3.07e-3"/>
            <geom class="link" fromto="0 0 0 0.1 0 0"/>
            <body name="u_tip_payload" pos="0.1 0 0">
              <inertial pos="0 0 0" mass="0.095" diaginertia="1e-9 1e-9 1e-9"/>
              <site name="u_tip" size="0.008"/>
            </body>
          </body>
        </body>
      </body>

      <!-- Lower arm, layer z = -0.05, same structure and conventions -->
      <body name="l_link1" pos="0 0 -0.05">
        <joint name="q_l1" range="-0.40 3.54"/>
        <inertial pos="0.05 0 0" mass="0.025" diaginertia="1.35e-2 1.35e-2 1.35e-2"/>
        <geom class="link" fromto="0 0 0 0.1 0 0"/>
        <body name="l_elbow_drive" pos="0.1 0 0">
          <inertial pos="0 0 0" mass="0.285" diaginertia="1e-9 1e-9 1e-9"/>
        </body>
        <body name="l_link2" pos="0.1 0 0">
          <joint name="q_l2" range="-3.08 3.08"/>
          <inertial pos="0.05 0 0" mass="0.025" diaginertia="3.07e-3 3.07e-3 3.07e-3"/>
          <geom class="link" fromto="0 0 0 0.1 0 0"/>
          <body name="l_tip_payload" pos="0.1 0 0">
            <inertial pos="0 0 0" mass="0.095" diaginertia="1e-9 1e-9 1e-9"/>
            <site name="l_tip" size="0.008"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="servo_u1" joint="q_u1" kv="7.010" forcerange="-4.0 4.0"/>
    <velocity name="servo_u2" joint="q_u2" kv="2.107" forcerange="-1.5 1.5"/>
    <velocity name="servo_u3" joint="q_u3" kv="0.641" forcerange="-0.5 0.5"/>
    <velocity name="servo_l1" joint="q_l1" kv="3.746" forcerange="-2.0 2.0"/>
    <velocity name="servo_l2" joint="q_l2" kv="0.641" forcerange="-0.5 0.5"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 1.5707963267948966 0 0 1.5707963267948966 0"/>
  </keyframe>
</mujoco>
