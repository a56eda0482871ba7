<!-- A minimal parallel-jaw gripper made of primitives: a box palm and two capsule fingers on
     slide joints. Used by docs/GRIPPERS.md as the worked example and by the SDF tests, because
     its signed distance field is known in closed form. Frame: flange at the origin, +z approach,
     fingers closing along y. -->
<mujoco model="box_jaw">
  <compiler angle="radian"/>
  <worldbody>
    <body name="palm">
      <geom name="palm" type="box" size="0.04 0.06 0.02" pos="0 0 0.02" mass="0.5"/>
      <body name="left" pos="0 0.03 0.04">
        <joint name="left_slide" type="slide" axis="0 1 0" range="0 0.03"/>
        <geom name="left_pad" type="capsule" fromto="0 0 0.01 0 0 0.06" size="0.008" mass="0.05"/>
      </body>
      <body name="right" pos="0 -0.03 0.04">
        <joint name="right_slide" type="slide" axis="0 -1 0" range="0 0.03"/>
        <geom name="right_pad" type="capsule" fromto="0 0 0.01 0 0 0.06" size="0.008" mass="0.05"/>
      </body>
    </body>
  </worldbody>
</mujoco>
