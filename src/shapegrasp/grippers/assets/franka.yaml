# Franka Hand (Franka Emika): collision meshes from pybullet_data/franka_panda (Apache-2.0).
# panda_hand's frame is already the gripper frame: origin at the flange, +z approach, fingers
# sliding along +y / -y. panda_finger_joint2 mimics joint1 in the URDF; MuJoCo keeps that as a
# joint equality, so only joint1 is driven.
name: franka
model: pybullet_data:franka_panda/panda.urdf
root_body: panda_hand
root_pose: [0, 0, 0, 1, 0, 0, 0]
grasp_center: [0, 0, 0.095]
inner_cos: 0.5
inner_max_distance: 0.08
surface_voxel: 0.005          # Table 4.1
full_voxel: 0.006
sdf_voxel: 0.0025
max_opening: 0.08
friction: 1.0
# The learned hold predictors that order the planners' five best grasps, one for single views and
# one for full clouds (shapegrasp.planners.hold; trained by scripts/fit_hold_model.py on the
# executed top five of 768 AS-ICP and SGD-ICP plans on household-train each; docs/PLANNERS.md,
# "The hold model").
hold_model: [shapegrasp:franka_hold.safetensors, shapegrasp:franka_hold_full.safetensors]
actuation:
  joints: [panda_finger_joint1]
  closed: {panda_finger_joint1: -0.03}   # past the 0 limit: a nearly constant 40-60 N squeeze at any width
  kp: 1000.0                  # N/m
  force_limit: 70.0           # N, the hand's continuous grasp force
  damping: 5.0
# Ten finger separations (thesis §4.4.1 uses ten); the value is each finger's travel from the
# centre, so the opening is twice it.
preshapes:
  - {name: open080, joints: {panda_finger_joint1: 0.040, panda_finger_joint2: 0.040}}
  - {name: open070, joints: {panda_finger_joint1: 0.035, panda_finger_joint2: 0.035}}
  - {name: open060, joints: {panda_finger_joint1: 0.030, panda_finger_joint2: 0.030}}
  - {name: open052, joints: {panda_finger_joint1: 0.026, panda_finger_joint2: 0.026}}
  - {name: open044, joints: {panda_finger_joint1: 0.022, panda_finger_joint2: 0.022}}
  - {name: open038, joints: {panda_finger_joint1: 0.019, panda_finger_joint2: 0.019}}
  - {name: open032, joints: {panda_finger_joint1: 0.016, panda_finger_joint2: 0.016}}
  - {name: open026, joints: {panda_finger_joint1: 0.013, panda_finger_joint2: 0.013}}
  - {name: open020, joints: {panda_finger_joint1: 0.010, panda_finger_joint2: 0.010}}
  - {name: open014, joints: {panda_finger_joint1: 0.007, panda_finger_joint2: 0.007}}
