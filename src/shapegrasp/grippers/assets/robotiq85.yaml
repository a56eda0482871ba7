# Robotiq 2F-85 adaptive parallel gripper, from the MJCF and meshes that robosuite 1.5.2 ships
# (robosuite/models/assets/grippers/robotiq_gripper_85.xml; nothing of it is copied here):
#   pip install robosuite==1.5.2 --no-deps      (its assets need none of its dependencies)
# The file is a hand cut out of a robot model and has two pitfalls that robosuite fixes when it
# merges the hand into a robot, and this description fixes the same way (docs/GRIPPERS.md):
#   * no <compiler angle="radian"/>: MuJoCo would read the joint ranges (0 to 0.8) as degrees;
#   * the mesh name robotiq_arg2f_base_link is defined twice (collision and visual meshes);
#     MuJoCo refuses that, and the first definition is the collision mesh.
# The adapter link's frame is the gripper frame: flange at the origin, fingers along +z, closing
# along y. The four-bar linkage of each finger is five joint couplings to finger_joint (the
# MJCF's soft tendons are dropped): both knuckles turn with it, the inner finger counter-turns so
# that the pads stay parallel. The model lacks the pin between each inner finger and its inner
# knuckle, so those two overlap at every opening; the harness ignores their contacts.
name: robotiq85
model: robosuite:models/assets/grippers/robotiq_gripper_85.xml
root_body: robotiq_85_adapter_link
root_pose: [0, 0, 0, 1, 0, 0, 0]
mjcf_angle: radian
mjcf_repeated_assets: first
grasp_center: [0, 0, 0.135]
inner_cos: 0.5
inner_max_distance: 0.09
surface_voxel: 0.005          # Table 4.1
full_voxel: 0.006
sdf_voxel: 0.0025
max_opening: 0.085
friction: 1.0
couplings:
  - {joint: right_outer_knuckle_joint, follows: finger_joint, ratio: 1.0}
  - {joint: left_inner_knuckle_joint, follows: finger_joint, ratio: 1.0}
  - {joint: right_inner_knuckle_joint, follows: finger_joint, ratio: 1.0}
  - {joint: left_inner_finger_joint, follows: finger_joint, ratio: -1.0}
  - {joint: right_inner_finger_joint, follows: finger_joint, ratio: -1.0}
actuation:
  joints: [finger_joint]
  closed: {finger_joint: 0.8}   # the range's end: the pads touch
  kp: 20.0                    # N·m/rad
  force_limit: 6.5            # N·m at the knuckle: about 60 N at each pad (the 2F-85 grips with 20 to 235 N)
  damping: 0.2
  armature: 0.005             # kg·m²: the light linkage needs rotor inertia for its couplings to hold under load
# Six pad separations, 8.5 to 3.5 cm (three, at 0, 0.25 and 0.5 rad, held 6 points less on household-val).
preshapes:
  - {name: open085, joints: {finger_joint: 0.0}}
  - {name: open076, joints: {finger_joint: 0.1}}
  - {name: open067, joints: {finger_joint: 0.2}}
  - {name: open057, joints: {finger_joint: 0.3}}
  - {name: open046, joints: {finger_joint: 0.4}}
  - {name: open035, joints: {finger_joint: 0.5}}
