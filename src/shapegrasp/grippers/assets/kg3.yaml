# Kinova KG3 three-finger hand: MJCF and meshes from dm_control/third_party/kinova.
# In jaco_hand.xml the fingers point along the hand body's -z; turning the body half a turn about
# y makes the approach +z and keeps finger 1 on +y, fingers 2 and 3 on -y (closing along y).
name: kg3
model: dm_control:third_party/kinova/jaco_hand.xml
root_body: hand
root_pose: [0, 0, 0, 0, 0, 1, 0]
grasp_center: [0, 0, 0.17]
inner_cos: 0.4
inner_max_distance: 0.10
surface_voxel: 0.006
full_voxel: 0.007
sdf_voxel: 0.0025
max_opening: 0.10
friction: 1.0
# Ranking weights fitted for this hand (python scripts/fit_ranking.py --gripper kg3 on the five best
# grasps of 765 AS-ICP and SGD-ICP plans on household-train, every one executed in the harness; w_touch,
# 1 for every executed grasp, keeps the reference weight). Against the Franka Hand's weights on
# household-val partial views (256 views per planner): AS-ICP 60.2 -> 63.3 %, SGD-ICP 64.1 -> 69.1 %,
# hybrid 71.5 -> 72.7 % for the first fit; refitted with `offset` (the harness of this release, the
# same 256 views): AS-ICP 172 -> 178, SGD-ICP 182 -> 187, hybrid 189 -> 192 (docs/PLANNERS.md, "Ranking").
ranking: {w_rms: -0.604, w_top_down: 5.752, w_com: -0.168, w_points: 0.243, w_shadow: -0.057, w_alignment: 2.421,
          w_touch: 1.700, w_seen_both: -0.567, w_lever: -0.150, w_engagement: 0.227, w_margin: 0.666, w_sweep: -0.401,
          w_offset: -1.173}
# AS-ICP's initial poses per preshape (30 for a hand without this): with 3 preshapes (KG3) or 2
# (Barrett), 30 each gave 90 or 60 particles against the Franka's 300; more grasped better on
# household-val (docs/PLANNERS.md, "Initialisation").
particles: {as-icp: 50}
# The learned hold predictor that orders the planners' five best grasps on single views
# (shapegrasp.planners.hold; trained by scripts/fit_hold_model.py on the executed top five of
# 766 AS-ICP and SGD-ICP plans on household-train; docs/PLANNERS.md, "The hold model").
hold_model: shapegrasp:kg3_hold.safetensors
actuation:
  joints: [finger_1, finger_2, finger_3]
  closed: {finger_1: 1.35, finger_2: 1.35, finger_3: 1.35}
  kp: 10.0                    # N·m/rad
  force_limit: 1.5            # N·m
  damping: 0.0
preshapes:
  - {name: open,  joints: {finger_1: 0.25, finger_2: 0.25, finger_3: 0.25}}
  - {name: half,  joints: {finger_1: 0.55, finger_2: 0.55, finger_3: 0.55}}
  - {name: narrow, joints: {finger_1: 0.85, finger_2: 0.85, finger_3: 0.85}}
