<!--
  Shadow Hand Lite (right hand), kinematic and collision model authored from the
  public numbers of the Shadow Dexterous Hand E series (see README.md in this
  folder for every number's source). Primitive collision geometry only.
  Frame: the root body is the palm; fingers extend along +z, the palmar side
  faces -y, the first finger is on the +x side.
-->
<mujoco model="shadow_lite">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" impratio="10"/>

  <default>
    <default class="shadow">
      <joint axis="1 0 0" damping="0.05" armature="0.0002" frictionloss="0.01"/>
      <geom type="capsule" rgba="0.2 0.2 0.2 1" friction="1 0.005 0.0001"
            solimp="0.5 0.99 0.0001" solref="0.005 1" condim="4"/>
      <position kp="1" forcerange="-1 1"/>
      <default class="knuckle">
        <joint axis="0 -1 0" range="-0.349 0.349"/>
        <position ctrlrange="-0.349 0.349"/>
      </default>
      <default class="proximal">
        <joint range="-0.262 1.571"/>
        <position ctrlrange="-0.262 1.571"/>
      </default>
      <default class="middle_distal">
        <joint range="0 1.571"/>
        <position kp="0.5" ctrlrange="0 3.1416"/>
      </default>
      <default class="thbase">
        <joint axis="0 0 -1" range="-1.047 1.047"/>
        <position kp="0.4" ctrlrange="-1.047 1.047" forcerange="-3 3"/>
      </default>
      <default class="thproximal">
        <joint range="0 1.222"/>
        <position ctrlrange="0 1.222" forcerange="-2 2"/>
      </default>
      <default class="thmiddle">
        <joint axis="0 -1 0" range="-0.698 0.698"/>
        <position kp="1.5" ctrlrange="-0.698 0.698"/>
      </default>
      <default class="thdistal">
        <joint axis="0 -1 0" range="-0.262 1.571"/>
        <position ctrlrange="-0.262 1.571"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="palm" childclass="shadow">
      <inertial mass="0.3" pos="0.004 0 0.045" diaginertia="0.00053 0.00036 0.00019"/>
      <geom name="palm_main" type="box" size="0.031 0.0085 0.045" pos="0.004 0 0.045"/>
      <geom name="palm_thumb_root" type="box" size="0.011 0.0085 0.014" pos="0.026 -0.004 0.016"/>
      <site name="palm_contact" pos="0.004 -0.0085 0.05" size="0.002"/>

      <body name="ffknuckle" pos="0.033 0 0.095">
        <inertial mass="0.008" pos="0 0 0" diaginertia="3.2e-07 2.6e-07 2.6e-07"/>
        <joint name="FFJ4" class="knuckle"/>
        <body name="ffproximal">
          <inertial mass="0.03" pos="0 0 0.0225" diaginertia="1e-05 9.8e-06 1.8e-06"/>
          <joint name="FFJ3" class="proximal"/>
          <geom name="ffproximal" size="0.009" fromto="0 0 0.0 0 0 0.045"/>
          <body name="ffmiddle" pos="0 0 0.045">
            <inertial mass="0.017" pos="0 0 0.0125" diaginertia="2.7e-06 2.6e-06 8.7e-07"/>
            <joint name="FFJ2" class="middle_distal"/>
            <geom name="ffmiddle" size="0.009" fromto="0 0 0.0 0 0 0.025"/>
            <body name="ffdistal" pos="0 0 0.025">
              <inertial mass="0.013" pos="0 0 0.013" diaginertia="1.28e-06 1.12e-06 5.3e-07"/>
              <joint name="FFJ1" class="middle_distal"/>
              <geom name="ffdistal" size="0.009" fromto="0 0 0.0 0 0 0.017"/>
              <site name="ffpad" pos="0 -0.009 0.014" size="0.002"/>
            </body>
          </body>
        </body>
      </body>

      <body name="mfknuckle" pos="0.011 0 0.099">
        <inertial mass="0.008" pos="0 0 0" diaginertia="3.2e-07 2.6e-07 2.6e-07"/>
        <joint name="MFJ4" class="knuckle"/>
        <body name="mfproximal">
          <inertial mass="0.03" pos="0 0 0.0225" diaginertia="1e-05 9.8e-06 1.8e-06"/>
          <joint name="MFJ3" class="proximal"/>
          <geom name="mfproximal" size="0.009" fromto="0 0 0.0 0 0 0.045"/>
          <body name="mfmiddle" pos="0 0 0.045">
            <inertial mass="0.017" pos="0 0 0.0125" diaginertia="2.7e-06 2.6e-06 8.7e-07"/>
            <joint name="MFJ2" class="middle_distal"/>
            <geom name="mfmiddle" size="0.009" fromto="0 0 0.0 0 0 0.025"/>
            <body name="mfdistal" pos="0 0 0.025">
              <inertial mass="0.013" pos="0 0 0.013" diaginertia="1.28e-06 1.12e-06 5.3e-07"/>
              <joint name="MFJ1" class="middle_distal"/>
              <geom name="mfdistal" size="0.009" fromto="0 0 0.0 0 0 0.017"/>
              <site name="mfpad" pos="0 -0.009 0.014" size="0.002"/>
            </body>
          </body>
        </body>
      </body>

      <body name="rfknuckle" pos="-0.011 0 0.095">
        <inertial mass="0.008" pos="0 0 0" diaginertia="3.2e-07 2.6e-07 2.6e-07"/>
        <joint name="RFJ4" class="knuckle" axis="0 1 0"/>
        <body name="rfproximal">
          <inertial mass="0.03" pos="0 0 0.0225" diaginertia="1e-05 9.8e-06 1.8e-06"/>
          <joint name="RFJ3" class="proximal"/>
          <geom name="rfproximal" size="0.009" fromto="0 0 0.0 0 0 0.045"/>
          <body name="rfmiddle" pos="0 0 0.045">
            <inertial mass="0.017" pos="0 0 0.0125" diaginertia="2.7e-06 2.6e-06 8.7e-07"/>
            <joint name="RFJ2" class="middle_distal"/>
            <geom name="rfmiddle" size="0.009" fromto="0 0 0.0 0 0 0.025"/>
            <body name="rfdistal" pos="0 0 0.025">
              <inertial mass="0.013" pos="0 0 0.013" diaginertia="1.28e-06 1.12e-06 5.3e-07"/>
              <joint name="RFJ1" class="middle_distal"/>
              <geom name="rfdistal" size="0.009" fromto="0 0 0.0 0 0 0.017"/>
              <site name="rfpad" pos="0 -0.009 0.014" size="0.002"/>
            </body>
          </body>
        </body>
      </body>

      <!-- Thumb base rotated 45 deg about y. The Lite has no THJ3 hub joint:
           the middle phalanx hangs directly off the proximal one. -->
      <body name="thbase" pos="0.034 -0.00858 0.029" quat="0.92388 0 0.382683 0">
        <inertial mass="0.01" pos="0 0 0" diaginertia="1.6e-07 1.6e-07 1.6e-07"/>
        <joint name="THJ5" class="thbase"/>
        <body name="thproximal">
          <inertial mass="0.04" pos="0 0 0.019" diaginertia="1.36e-05 1.36e-05 3.13e-06"/>
          <joint name="THJ4" class="thproximal"/>
          <geom name="thproximal" size="0.0105" fromto="0 0 0.004 0 0 0.038"/>
          <body name="thmiddle" pos="0 0 0.038">
            <inertial mass="0.02" pos="0 0 0.016" diaginertia="5.1e-06 5.1e-06 1.21e-06"/>
            <joint name="THJ2" class="thmiddle"/>
            <geom name="thmiddle" size="0.009" fromto="0 0 0.0 0 0 0.032"/>
            <body name="thdistal" pos="0 0 0.032">
              <inertial mass="0.017" pos="0 0 0.0145" diaginertia="2.38e-06 2.28e-06 1e-06"/>
              <joint name="THJ1" class="thdistal"/>
              <geom name="thdistal" size="0.009" fromto="0 0 0.0 0 0 0.021"/>
              <site name="thpad" pos="-0.009 0 0.018" size="0.002"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="palm" body2="ffproximal"/>
    <exclude body1="palm" body2="mfproximal"/>
    <exclude body1="palm" body2="rfproximal"/>
    <exclude body1="palm" body2="thproximal"/>
    <exclude body1="thproximal" body2="thmiddle"/>
  </contact>

  <!-- J1 and J2 of each finger are driven by one actuator through their sum
       (the real hand's J0 tendon); the equality gives the fixed 1:1 ratio used
       by the kinematic model (grasp.yaml couplings). -->
  <tendon>
    <fixed name="FFJ0"><joint joint="FFJ2" coef="1"/><joint joint="FFJ1" coef="1"/></fixed>
    <fixed name="MFJ0"><joint joint="MFJ2" coef="1"/><joint joint="MFJ1" coef="1"/></fixed>
    <fixed name="RFJ0"><joint joint="RFJ2" coef="1"/><joint joint="RFJ1" coef="1"/></fixed>
  </tendon>

  <equality>
    <joint joint1="FFJ1" joint2="FFJ2" polycoef="0 1 0 0 0"/>
    <joint joint1="MFJ1" joint2="MFJ2" polycoef="0 1 0 0 0"/>
    <joint joint1="RFJ1" joint2="RFJ2" polycoef="0 1 0 0 0"/>
  </equality>

  <actuator>
    <position name="A_FFJ4" joint="FFJ4" class="knuckle"/>
    <position name="A_FFJ3" joint="FFJ3" class="proximal"/>
    <position name="A_FFJ0" tendon="FFJ0" class="middle_distal"/>
    <position name="A_MFJ4" joint="MFJ4" class="knuckle"/>
    <position name="A_MFJ3" joint="MFJ3" class="proximal"/>
    <position name="A_MFJ0" tendon="MFJ0" class="middle_distal"/>
    <position name="A_RFJ4" joint="RFJ4" class="knuckle"/>
    <position name="A_RFJ3" joint="RFJ3" class="proximal"/>
    <position name="A_RFJ0" tendon="RFJ0" class="middle_distal"/>
    <position name="A_THJ5" joint="THJ5" class="thbase"/>
    <position name="A_THJ4" joint="THJ4" class="thproximal"/>
    <position name="A_THJ2" joint="THJ2" class="thmiddle"/>
    <position name="A_THJ1" joint="THJ1" class="thdistal"/>
  </actuator>
</mujoco>
