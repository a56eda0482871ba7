# A user gripper: a description file that points at a model and lists preshapes.
name: box_jaw
model: box_jaw.xml            # URDF or MJCF, relative to this file
root_body: palm               # the model body that is the hand's root
root_pose: [0, 0, 0, 1, 0, 0, 0]   # where that body sits in the gripper frame (x y z qw qx qy qz)
grasp_center: [0, 0, 0.08]    # a point between the fingers, gripper frame, metres
surface_voxel: 0.005
sdf_voxel: 0.0025
max_opening: 0.10
couplings:                    # the right finger mirrors the left
  - {joint: right_slide, follows: left_slide, ratio: 1.0}
actuation:
  joints: [left_slide]
  closed: {left_slide: 0.0}
  kp: 500.0
  force_limit: 30.0
preshapes:
  - {name: wide, joints: {left_slide: 0.030, right_slide: 0.030}}
  - {name: mid, joints: {left_slide: 0.020, right_slide: 0.020}}
  - {name: narrow, joints: {left_slide: 0.010, right_slide: 0.010}}
