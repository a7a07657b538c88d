<!--
  TREP testbed: two planar 2-link arms at the tip of a flexible beam (SPEC §2).

  Conventions (SPEC §2.1)
  - Everything moves in the horizontal x-y plane; gravity is along -z, normal to
    the plane, so it does no work on any joint.
  - x is the beam's low-stiffness (bending) direction: the beam tip (the "base")
    translates along x only, on the slide joint `x_b` (spring K_b, damper D_b).
  - Both shoulders sit at the base point; the arms move in different layers
    (z = +/-0.05 m) and never touch (contacts are disabled).
  - Joint 1 is measured from +x, joint 2 relative to link 1, both counter-clockwise
    about +z, for both arms.  MuJoCo's qpos are exactly the paper's angles.
  - Home posture (key "home"): theta = [pi/2, 0] for both arms, stretched along +y:
    a kinematic singularity (det J = l1 l2 sin(theta2) = 0).

  Parameters (paper Tables 1, 2; SPEC §2.2)
  - l1 = l2 = 0.1 m; lg1 = lg2 = 0.05 m (joint to link centre of mass)
  - m1 = 0.025 kg link 1;  m2 = 0.285 kg elbow drive, a point mass at the elbow;
    m3 = 0.025 kg link 2;  m4 = 0.095 kg tip payload, a point mass at the tip.
    One arm: 0.43 kg.
  - I1 = 1.35e-2, I2 = 3.07e-3 kg m^2 about z at the link's centre of mass
    (reflected drive inertia included).  Ixx, Iyy are set equal to Izz only so that
    the inertia is physical; no motion here excites them.
  - H_b = 2.37 kg is the composite translating mass *including both arms*, so the
    base body alone is 2.37 - 2 * 0.43 = 1.51 kg.
  - K_b = 293 N/m, D_b = 2.12 N s/m.

  To try other parameters, edit the numbers here: the controllers keep their own
  analytic model (server/control/model.py, ArmParams), and the test suite checks
  the two against each other.  trep-redundant.xml (model `redundant`) adds a third
  link to the upper arm, nested the same way: a body with a hinge joint, an
  inertial and a velocity actuator; the controllers build their model of a 3-link
  arm from the file and check it against MuJoCo at start.

  Actuators (SPEC §2.4): the harmonic-drive motor drivers close a velocity loop;
  the controller sends joint velocities (rad/s).  They are MuJoCo velocity servos
  (torque = kv (command - velocity)), saturated at `forcerange`.  kv is set for a
  25 Hz velocity-loop bandwidth at home: kv = 2 pi 25 M_ii(home), with
  M_11 = 0.02385 and M_22 = 0.00408 kg m^2 -> kv1 = 3.746, kv2 = 0.641 N m s/rad.
  The implicitfast integrator treats these stiff velocity gains implicitly.

  Joint ranges here are the mechanical stops, a little beyond the soft limits the
  command shaper enforces (theta1 in [-20, 200] deg, theta2 in [-175, 175] deg).

  Sensor models (SPEC §2.4) are read from the <custom> numerics below by
  server/plant/sensors.py.
-->
<mujoco model="trep">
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

      <!-- Upper arm, layer z = +0.05 -->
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
          <body name="u_tip_payload" pos="0.1 0 0">
            <inertial pos="0 0 0" mass="0.095" diaginertia="1e-9 1e-9 1e-9"/>
            <site name="u_tip" size="0.008"/>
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
    <velocity name="servo_u1" joint="q_u1" kv="3.746" forcerange="-2.0 2.0"/>
    <velocity name="servo_u2" joint="q_u2" kv="0.641" forcerange="-0.5 0.5"/>
    <velocity name="servo_l1" joint="q_l1" kv="3.746" forcerange="-2.0 2.0"/>
    <velocity name="servo_l2" joint="q_l2" kv="0.641" forcerange="-0.5 0.5"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 1.5707963267948966 0 1.5707963267948966 0"/>
  </keyframe>
</mujoco>
