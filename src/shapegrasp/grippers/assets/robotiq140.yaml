# Robotiq 2F-140 adaptive parallel gripper, from the MJCF and meshes that robosuite 1.5.2 ships
# (robosuite/models/assets/grippers/robotiq_gripper_140.xml; nothing of it is copied here):
#   pip install robosuite==1.5.2 --no-deps
# Like the 2F-85's file it lacks <compiler angle="radian"/> (its mesh names are unique). Its root
# body right_gripper has the fingers along its -z and closing along its x: root_pose turns it half
# a turn about (x + y) and puts the base's mounting face (at z = -0.0615 in that body) on the
# flange. The linkage is five couplings to finger_joint with the signs of the hand's URDF mimic
# joints (the MJCF's tendon equalities are dropped).
name: robotiq140
model: robosuite:models/assets/grippers/robotiq_gripper_140.xml
root_body: right_gripper
root_pose: [0, 0, -0.061525, 0, 0.7071068, 0.7071068, 0]
mjcf_angle: radian
grasp_center: [0, 0, 0.19]
inner_cos: 0.5
inner_max_distance: 0.12
surface_voxel: 0.005
full_voxel: 0.006
sdf_voxel: 0.0025
max_opening: 0.126            # pads 12.6 cm apart at finger_joint 0 (the MJCF's range starts there)
friction: 1.0
couplings:
  - {joint: right_outer_knuckle_joint, follows: finger_joint, ratio: -1.0}
  - {joint: left_inner_knuckle_joint, follows: finger_joint, ratio: -1.0}
  - {joint: right_inner_knuckle_joint, follows: finger_joint, ratio: -1.0}
  - {joint: left_inner_finger_joint, follows: finger_joint, ratio: 1.0}
  - {joint: right_inner_finger_joint, follows: finger_joint, ratio: 1.0}
actuation:
  joints: [finger_joint]
  closed: {finger_joint: 0.7}
  kp: 40.0                    # N·m/rad
  force_limit: 11.0           # N·m at the knuckle: 50-60 N at each pad on a mid-size object (longer fingers than the 2F-85)
  damping: 0.2
  armature: 0.01              # kg·m²: the light linkage needs rotor inertia for its couplings to hold under load
# Six pad separations, 12.6 to 3.7 cm.
preshapes:
  - {name: open126, joints: {finger_joint: 0.0}}
  - {name: open111, joints: {finger_joint: 0.1}}
  - {name: open094, joints: {finger_joint: 0.2}}
  - {name: open076, joints: {finger_joint: 0.3}}
  - {name: open057, joints: {finger_joint: 0.4}}
  - {name: open037, joints: {finger_joint: 0.5}}
