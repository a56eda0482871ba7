# Barrett BH8 hand, modelled from primitives (barrett_bh8.xml documents the dimensions).
name: barrett
model: shapegrasp:barrett_bh8.xml
root_body: bh_palm
root_pose: [0, 0, 0, 1, 0, 0, 0]
grasp_center: [0, 0, 0.14]
inner_cos: 0.4
inner_max_distance: 0.11
surface_voxel: 0.008
full_voxel: 0.008
sdf_voxel: 0.003
max_opening: 0.076
friction: 1.0
couplings:
  - {joint: spread_2, follows: spread_1, ratio: 1.0}
  - {joint: dist_1, follows: prox_1, ratio: 0.3333}
  - {joint: dist_2, follows: prox_2, ratio: 0.3333}
  - {joint: dist_3, follows: prox_3, ratio: 0.3333}
# Ranking weights fitted for this hand (python scripts/fit_ranking.py --gripper barrett --objective
# pairwise on the five best grasps of 764 AS-ICP and SGD-ICP plans on household-train, every one
# executed in the harness). Against the previous fit (without `offset`, on the "held" objective) on
# 256 household-val partial views per planner: SGD-ICP 144 -> 162, AS-ICP 156 -> 155, hybrid
# 160 -> 160. Without them the planners use the Franka Hand's weights
# (shapegrasp.planners.config.REFERENCE_RANKING); docs/PLANNERS.md, "Ranking".
ranking: {w_rms: -0.344, w_top_down: 0.975, w_com: -0.163, w_points: 0.367, w_shadow: 0.324, w_alignment: 0.023,
          w_touch: 2.133, w_seen_both: -0.083, w_lever: 0.119, w_engagement: -0.024, w_margin: 0.712, w_sweep: 0.349,
          w_offset: -2.688}
# AS-ICP's initial poses per preshape (30 for a hand without this): with 3 preshapes (KG3) or 2
# (Barrett), 30 each gave 90 or 60 particles against the Franka's 300; more grasped better on
# household-val (docs/PLANNERS.md, "Initialisation").
particles: {as-icp: 75}
# Planner options for this hand, under what a planner config sets. The hybrid's SGD steps clipped
# to 2 cm / 15 deg, as SGD-ICP's always are: on household-val 162 -> 184 of 256 views (31 won, 9
# lost; slips on lift 47 -> 16), where the Franka's hybrid lost 4 of 128 with it (docs/PLANNERS.md,
# "Clipped SGD steps for the Barrett's hybrid").
planner: {hybrid: {max_step: 0.02}}
actuation:
  joints: [spread_1, prox_1, prox_2, prox_3]
  closed: {prox_1: 2.44, prox_2: 2.44, prox_3: 2.44}   # spread holds its preshape value
  kp: 8.0                     # N·m/rad
  force_limit: 2.0            # N·m
  damping: 0.0
preshapes:
  # Fingers 1 and 2 side by side against finger 3, all straight: the widest opening (7.6 cm).
  - {name: wrap, joints: {spread_1: 0.0, spread_2: 0.0, prox_1: 0.0, prox_2: 0.0, prox_3: 0.0, dist_1: 0.0, dist_2: 0.0, dist_3: 0.0}}
  # Fingers 1 and 2 spread by 60 degrees each: a tripod around rounder objects.
  - {name: tripod, joints: {spread_1: 1.0472, spread_2: 1.0472, prox_1: 0.0, prox_2: 0.0, prox_3: 0.0, dist_1: 0.0, dist_2: 0.0, dist_3: 0.0}}
