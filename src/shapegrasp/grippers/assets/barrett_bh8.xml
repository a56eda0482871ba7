<!--
  Barrett BH8 hand modelled from primitives with the published BH8-series dimensions
  (no mesh source is available offline). Frame: origin at the wrist flange, +z approach.

  Dimensions (metres), after the BH8 kinematics (Barrett Technology, BH8-series manual):
    Dw = 0.084  flange to palm surface
    Aw = 0.025  spread axes of fingers 1 and 2 off the palm centre (along x)
    A1 = 0.050  spread axis to proximal joint
    A2 = 0.070  proximal link
    A3 = 0.050  distal link (fingertip at about 0.058)
  Finger 3 is fixed on -y; fingers 1 and 2 sit on +y and spread symmetrically about their axes
  (one motor, so finger 2's spread is coupled to finger 1's). Each finger's distal joint follows
  its proximal joint at one third of its rate (the TorqueSwitch coupling, without breakaway).
-->
<mujoco model="barrett_bh8">
  <compiler angle="radian"/>
  <default>
    <geom rgba="0.75 0.75 0.78 1" condim="4" friction="1 0.02 0.001"/>
    <joint type="hinge" limited="true" armature="0.002" damping="0.2"/>
    <default class="proximal">
      <geom type="capsule" size="0.012" fromto="0 0 0 0 0 0.070" mass="0.06"/>
    </default>
    <default class="distal">
      <geom type="capsule" size="0.010" fromto="0 0 0 0 0 0.050" mass="0.04"/>
    </default>
    <default class="knuckle">
      <geom type="box" size="0.012 0.028 0.008" pos="0 0.022 0.008" mass="0.05"/>
    </default>
  </default>
  <worldbody>
    <body name="bh_palm">
      <geom name="palm" type="cylinder" size="0.045 0.042" pos="0 0 0.042" mass="0.80" rgba="0.25 0.25 0.28 1"/>
      <!-- finger 1: spread axis at (+Aw, 0) -->
      <body name="f1_knuckle" pos="0.025 0 0.084">
        <joint name="spread_1" axis="0 0 -1" range="0 3.1416"/>
        <geom class="knuckle"/>
        <body name="f1_proximal" pos="0 0.050 0.010">
          <joint name="prox_1" axis="1 0 0" range="0 2.44"/>
          <geom name="f1_prox" class="proximal"/>
          <body name="f1_distal" pos="0 0 0.070">
            <joint name="dist_1" axis="1 0 0" range="0 0.84"/>
            <geom name="f1_dist" class="distal"/>
          </body>
        </body>
      </body>
      <!-- finger 2: spread axis at (-Aw, 0), mirrored -->
      <body name="f2_knuckle" pos="-0.025 0 0.084">
        <joint name="spread_2" axis="0 0 1" range="0 3.1416"/>
        <geom class="knuckle"/>
        <body name="f2_proximal" pos="0 0.050 0.010">
          <joint name="prox_2" axis="1 0 0" range="0 2.44"/>
          <geom name="f2_prox" class="proximal"/>
          <body name="f2_distal" pos="0 0 0.070">
            <joint name="dist_2" axis="1 0 0" range="0 0.84"/>
            <geom name="f2_dist" class="distal"/>
          </body>
        </body>
      </body>
      <!-- finger 3: fixed on -y, closes towards +y -->
      <body name="f3_knuckle" pos="0 -0.050 0.084">
        <geom type="box" size="0.012 0.012 0.008" pos="0 0 0.008" mass="0.05"/>
        <body name="f3_proximal" pos="0 0 0.010">
          <joint name="prox_3" axis="-1 0 0" range="0 2.44"/>
          <geom name="f3_prox" class="proximal"/>
          <body name="f3_distal" pos="0 0 0.070">
            <joint name="dist_3" axis="-1 0 0" range="0 0.84"/>
            <geom name="f3_dist" class="distal"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="bh_palm" body2="f1_knuckle"/>
    <exclude body1="bh_palm" body2="f2_knuckle"/>
    <exclude body1="bh_palm" body2="f3_knuckle"/>
    <exclude body1="f1_knuckle" body2="f1_proximal"/>
    <exclude body1="f2_knuckle" body2="f2_proximal"/>
    <exclude body1="f3_knuckle" body2="f3_proximal"/>
    <exclude body1="f1_proximal" body2="f1_distal"/>
    <exclude body1="f2_proximal" body2="f2_distal"/>
    <exclude body1="f3_proximal" body2="f3_distal"/>
  </contact>
</mujoco>
