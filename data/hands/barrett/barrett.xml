<!--
  Barrett BH-280, kinematic and collision model authored from GraspIt's Barrett
  model and the public BSD URDF numbers (see README.md in this folder).
  Primitive collision geometry only.
  Frame: the root body is the palm; the palm face is the plane z = 0 with the
  outward palm normal +z. F3 is fixed at y = -0.05; F1 (x = +0.025) and F2
  (x = -0.025) spread about the palm normal in opposite senses, their knuckle
  links reaching to flexion axes at y = +0.05.
  Flexion zero as on the real hand (the public URDF's j12/j22/j32 origins,
  GraspIt's DH theta = d + 5 deg, OpenRAVE's barretthand): at inner = 0 the inner
  link lies along the palm plane pointing radially outward (fully open, flat);
  inner = pi/2 stands it along the palm normal, 2.44 (140 deg) is 50 deg past
  that toward the palm centre. Each inner body frame is therefore turned -90 deg
  about its flexion axis (x), so that its link axis (+z of the body) points
  outward at zero.
-->
<mujoco model="barrett_bh280">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" impratio="10"/>

  <default>
    <default class="bh">
      <joint axis="1 0 0" damping="0.1" armature="0.001" frictionloss="0.01"/>
      <geom type="capsule" rgba="0.75 0.75 0.78 1" friction="1 0.005 0.0001" condim="4"
            solimp="0.5 0.99 0.0001" solref="0.005 1"/>
      <default class="spread">
        <joint range="0 3.1416" damping="0.2"/>
        <position kp="5" ctrlrange="0 3.1416" forcerange="-2 2"/>
      </default>
      <default class="inner">
        <joint range="0 2.44"/>
        <position kp="5" ctrlrange="0 2.44" forcerange="-1.8 1.8"/>
      </default>
      <default class="outer">
        <joint range="0 0.84"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="palm" childclass="bh">
      <inertial mass="0.8" pos="0 0 -0.04" diaginertia="0.0011 0.0011 0.0008"/>
      <geom name="palm_body" type="cylinder" size="0.0445 0.04" pos="0 0 -0.04"/>
      <geom name="palm_f3_housing" type="box" size="0.015 0.012 0.04" pos="0 -0.05 -0.04"/>
      <site name="palm_contact" pos="0 0 0" size="0.002"/>

      <body name="f1_knuckle" pos="0.025 0 0">
        <inertial mass="0.05" pos="0 0.025 0" diaginertia="1e-05 1e-05 1e-05"/>
        <joint name="f1_spread" class="spread" axis="0 0 -1"/>
        <geom name="f1_knuckle" size="0.012" fromto="0 0 -0.006 0 0.05 -0.006"/>
        <!-- turned -90 deg about x: the link points along +y (outward) at inner = 0 -->
        <body name="f1_inner" pos="0 0.05 0.006" quat="0.707107 -0.707107 0 0">
          <inertial mass="0.1" pos="0 0 0.035" diaginertia="4e-05 4e-05 5e-06"/>
          <joint name="f1_inner" class="inner"/>
          <geom name="f1_inner" size="0.0125" fromto="0 0 0 0 0 0.07"/>
          <!-- distal link pre-bent 40 deg toward closing (GraspIt's offset) -->
          <body name="f1_outer" pos="0 0 0.07" quat="0.939693 0.342020 0 0">
            <inertial mass="0.06" pos="0 0 0.025" diaginertia="1.5e-05 1.5e-05 3e-06"/>
            <joint name="f1_outer" class="outer"/>
            <geom name="f1_outer" size="0.0105" fromto="0 0 0 0 0 0.045"/>
            <site name="f1_pad" pos="0 -0.0105 0.04" size="0.002"/>
          </body>
        </body>
      </body>

      <body name="f2_knuckle" pos="-0.025 0 0">
        <inertial mass="0.05" pos="0 0.025 0" diaginertia="1e-05 1e-05 1e-05"/>
        <joint name="f2_spread" class="spread" axis="0 0 1"/>
        <geom name="f2_knuckle" size="0.012" fromto="0 0 -0.006 0 0.05 -0.006"/>
        <body name="f2_inner" pos="0 0.05 0.006" quat="0.707107 -0.707107 0 0">
          <inertial mass="0.1" pos="0 0 0.035" diaginertia="4e-05 4e-05 5e-06"/>
          <joint name="f2_inner" class="inner"/>
          <geom name="f2_inner" size="0.0125" fromto="0 0 0 0 0 0.07"/>
          <body name="f2_outer" pos="0 0 0.07" quat="0.939693 0.342020 0 0">
            <inertial mass="0.06" pos="0 0 0.025" diaginertia="1.5e-05 1.5e-05 3e-06"/>
            <joint name="f2_outer" class="outer"/>
            <geom name="f2_outer" size="0.0105" fromto="0 0 0 0 0 0.045"/>
            <site name="f2_pad" pos="0 -0.0105 0.04" size="0.002"/>
          </body>
        </body>
      </body>

      <!-- F3 has no spread joint; its frame is turned 180 deg about z so that it
           flexes toward +y, facing F1 and F2, then -90 deg about its flexion axis
           like F1 and F2 (the link points along -y, outward, at inner = 0). -->
      <body name="f3_inner" pos="0 -0.05 0.006" quat="0 0 -0.707107 0.707107">
        <inertial mass="0.1" pos="0 0 0.035" diaginertia="4e-05 4e-05 5e-06"/>
        <joint name="f3_inner" class="inner"/>
        <geom name="f3_inner" size="0.0125" fromto="0 0 0 0 0 0.07"/>
        <body name="f3_outer" pos="0 0 0.07" quat="0.939693 0.342020 0 0">
          <inertial mass="0.06" pos="0 0 0.025" diaginertia="1.5e-05 1.5e-05 3e-06"/>
          <joint name="f3_outer" class="outer"/>
          <geom name="f3_outer" size="0.0105" fromto="0 0 0 0 0 0.045"/>
          <site name="f3_pad" pos="0 -0.0105 0.04" size="0.002"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="palm" body2="f1_knuckle"/>
    <exclude body1="palm" body2="f2_knuckle"/>
    <exclude body1="palm" body2="f1_inner"/>
    <exclude body1="palm" body2="f2_inner"/>
    <exclude body1="palm" body2="f3_inner"/>
    <exclude body1="f1_knuckle" body2="f1_inner"/>
    <exclude body1="f2_knuckle" body2="f2_inner"/>
  </contact>

  <!-- Couplings of the kinematic model (grasp.yaml): one spread angle for F1 and
       F2, and outer = inner / 3 on every finger. The real hand's clutch
       (TorqueSwitch) is not modelled. -->
  <equality>
    <joint joint1="f2_spread" joint2="f1_spread" polycoef="0 1 0 0 0"/>
    <joint joint1="f1_outer" joint2="f1_inner" polycoef="0 0.333333 0 0 0"/>
    <joint joint1="f2_outer" joint2="f2_inner" polycoef="0 0.333333 0 0 0"/>
    <joint joint1="f3_outer" joint2="f3_inner" polycoef="0 0.333333 0 0 0"/>
  </equality>

  <actuator>
    <position name="A_spread" joint="f1_spread" class="spread"/>
    <position name="A_f1" joint="f1_inner" class="inner"/>
    <position name="A_f2" joint="f2_inner" class="inner"/>
    <position name="A_f3" joint="f3_inner" class="inner"/>
  </actuator>
</mujoco>
