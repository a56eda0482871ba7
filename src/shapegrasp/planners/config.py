"""Planner configurations: frozen dataclasses with the thesis's defaults (Table 4.1, §3.4.1).

Each field says its meaning and unit. Configurations load from and save to plain dicts/YAML, and
every result file records the exact configuration that produced it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

import dacite
import yaml

from shapegrasp.errors import ConfigError

__all__ = [
    "InitConfig",
    "RankingConfig",
    "WarmConfig",
    "RANKING_FEATURES",
    "RANKING_WEIGHTS",
    "REFERENCE_RANKING",
    "SGDICPConfig",
    "ASICPConfig",
    "AntipodalConfig",
    "RandomConfig",
    "HybridConfig",
    "EnergyConfig",
    "TopDownConfig",
    "SplitPSOConfig",
    "RefinedConfig",
    "parse_config",
    "config_from_dict",
    "config_to_dict",
    "load_config",
    "read_config",
]


DEFAULT_PER_PRESHAPE = 30  # AS-ICP's initial poses per preshape when neither its config nor the gripper says (Table 4.1)


@dataclass(frozen=True)
class InitConfig:
    """Initial particles (thesis §4.4.1, Figure 4.3)."""

    method: str = "fibonacci"  # "fibonacci" (quarter sphere + top-down) or "gmm" (Gaussian mixture)
    # initial poses per preshape; Table 4.1: (100 - 6) / 4 + 6 ≈ 30 (None: the gripper's, problem.effective_init)
    per_preshape: int | None = 30
    top_down: int = 6  # of which straight top-down poses (Table 4.1)
    surface: int = 0  # of which anchored on the object's walls, rims and handles (sampling.surface_init)
    clearance: float = 0.04  # TCP starts this far outside the object's bounding sphere, m
    min_elevation_deg: float = 10.0  # lowest approach elevation above the table, degrees
    facing: tuple[float, float, float] | None = None  # robot direction in the planning frame; None: towards the viewpoint, else -x
    gmm_means: tuple[
        tuple[float, ...], ...
    ] = ()  # mixture means, flange poses (x y z qw qx qy qz) in the planning frame; () = the thesis's 4 heuristic means
    gmm_std_translation: float = 0.02  # m
    gmm_std_rotation_deg: float = 15.0  # degrees


# The ranking's features (planners.select.ranking_features), each with its unit, and the weights
# fitted for the Franka Hand (the reference for hands without weights of their own).
RANKING_FEATURES = {
    "rms": "rms matching error of S to R, cm, divided by the hand's size relative to the Franka's",
    "top_down": "cos of the angle between the approach and straight down",
    "com": "distance from the TCP to the CoM estimate, cm",
    "points": "ln(1 + observed object points between the fingers)",
    "shadow": "ln(1 + occlusion-shadow points between the fingers)",
    "alignment": "cos between the closing axis and the contact normals (worst side)",
    "touch": "1 when both finger sides have material in front of them",
    "seen_both": "1 when both finger sides first touch observed points",
    "lever": "distance from the CoM estimate to the closing axis, cm",
    "engagement": "how far the material reaches in from the fingertips, cm",
    "margin": "opening minus the width squeezed, cm (relative hand size)",
    "sweep": "lowest point of the closing hand above the table, cm, clipped to [-1, 2]",
    "offset": "middle of the material between the fingers from the middle of the opening, along the closing axis, cm (relative hand size)",
}
RANKING_WEIGHTS = tuple(f"w_{k}" for k in RANKING_FEATURES)
REFERENCE_RANKING = {
    "w_rms": -1.1,
    "w_top_down": 2.0,
    "w_com": -0.1,
    "w_points": 0.35,
    "w_shadow": 0.0,
    "w_alignment": 0.35,
    "w_touch": 1.7,
    "w_seen_both": 0.0,
    "w_lever": 0.0,
    "w_engagement": 0.0,
    "w_margin": 0.0,
    "w_sweep": 0.0,
    "w_offset": 0.0,
}


@dataclass(frozen=True)
class RankingConfig:
    """How the collision-free candidates are ordered (docs/PLANNERS.md, "Ranking").

    ``loss`` is the thesis's rule (argmin of the matching loss). ``contacts`` scores what the
    fingers will close on (:mod:`shapegrasp.planners.contact`) as a linear function of the
    features in :data:`RANKING_FEATURES`, ``score = Σ w_f · f``, and demotes, below every grasp
    that passes, those that will close on air: fewer than ``min_region_points`` observed points
    between the fingers, fewer than ``min_seen_sides`` finger sides whose first contact is an
    observed point (the rest is occlusion shadow), a match worse than ``max_rms``, fingers that
    would reach ``max_sweep_depth`` into the table while closing, or, for fingers that curl, fewer
    than ``min_closing_sides`` sides whose links meet material on their way closed. A weight left at None comes from
    the gripper description's ``ranking`` section (weights fitted for that hand from the harness's
    outcomes on household-train, ``scripts/fit_ranking.py``), else from
    :data:`REFERENCE_RANKING` (the Franka Hand's).
    """

    method: str = "contacts"  # "contacts" or "loss"
    w_rms: float | None = None  # per unit of each feature of RANKING_FEATURES; None: the gripper's, else the reference
    w_top_down: float | None = None
    w_com: float | None = None
    w_points: float | None = None
    w_shadow: float | None = None
    w_alignment: float | None = None
    w_touch: float | None = None
    w_seen_both: float | None = None
    w_lever: float | None = None
    w_engagement: float | None = None
    w_margin: float | None = None
    w_sweep: float | None = None
    w_offset: float | None = None
    max_rms: float = 0.03  # m (at the reference hand size): a match worse than this is demoted
    min_region_points: int = 4  # observed object points between the fingers, fewer: demoted
    min_seen_sides: int = 1  # finger sides whose first contact is an observed point, fewer: demoted
    max_sweep_depth: float = 0.003  # m: a hand whose fingers, closing, would reach deeper into the table is demoted
    min_closing_sides: int = 2  # sides whose curling fingers meet material on their way closed, fewer: demoted (0: off)
    advance: float = 0.0  # m: push the best candidates in along their approach up to this far while free (0: off)
    advance_step: float = 0.003  # m per step of that push
    advance_table: float = 0.0005  # m: fingertips stop this far above the table
    advance_candidates: int = 48  # how many of the best candidates are pushed in
    roll_candidates: int = 32  # the best candidates also tried turned about their approach onto the normals they face (0: off)
    roll_min_angle: float = 3.0  # deg: a smaller turn adds no candidate
    hold_candidates: int = 5  # single views: the best this many free grasps are ordered by the gripper's hold model (0: off; planners.hold)

    def weights(self, gripper_weights: dict[str, float] | None = None) -> dict[str, float]:
        """The effective weights: this config's, then the gripper's, then the reference."""
        unknown = set(gripper_weights or {}) - set(RANKING_WEIGHTS)
        if unknown:
            raise ConfigError(
                f"unknown ranking weight(s) {sorted(unknown)} in the gripper description; known: {', '.join(RANKING_WEIGHTS)}"
            )
        out = dict(REFERENCE_RANKING)
        out.update(gripper_weights or {})
        out.update({k: getattr(self, k) for k in RANKING_WEIGHTS if getattr(self, k) is not None})
        return out


@dataclass(frozen=True)
class WarmConfig:
    """Re-planning from the previous result (``plan(..., warm_start=...)``, :mod:`shapegrasp.planners.warm`)."""

    particles: int = 64  # the best previous particles kept (returned grasps first, then by score; any preshape)
    sgd_iterations: int = 4  # SGD-ICP iterations with the whole inner surface
    max_grasps: int = 20  # ranked grasps returned (the exact test stops once this many are free)
    motion_iterations: int = 20  # ICP iterations estimating the object's apparent motion between the clouds
    motion_trim: float = 0.01  # m: pairs farther apart than this are left out of the motion estimate
    min_overlap: float = 0.5  # share of the previous object points that must find a new one after the alignment; fewer: plan from scratch
    max_motion: float = 0.15  # m: a larger displacement of the object (its centroid) plans from scratch
    keep_previous: bool = True  # the moved previous particles are ranked beside their refined versions
    roll_candidates: int = 0  # the update's ranking.roll_candidates (the previous plan's turned copies are among its particles already)


@dataclass(frozen=True)
class SGDICPConfig:
    """Batched SGD-ICP shape matching (Algorithm 3.1, §3.4.1)."""

    iterations: int = 50  # k_max
    lr_translation: float = 1.0  # step size η on translation (§3.4.1: 1)
    lr_rotation: float = 1.0  # step size on rotation, times the preconditioner A (eq. 2.26)
    w_com: float = 0.03  # weight of L_com (eq. 3.2)
    w_ct: float = 0.97  # weight of L_ct (eq. 3.2)
    batch_ramp: int = 20  # mini-batch m = min(k, ramp) / ramp · N (§3.4.1)
    convergence: float = 0.01  # ρ threshold on the relative loss change
    table_clearance: float = (
        0.0015  # hand lower than this above the table is lifted, m (Alg. 3.1 l.19: 5 mm; lower lets fingertips pinch thin objects)
    )
    table_step: float = 0.001  # lift per iteration, m (Alg. 3.1 l.20)
    collision_points: int = 256  # points of C drawn afresh each iteration for the in-loop collision test (all are used at the end)
    collision_margin: float = 0.0  # SDF below this counts as collision, m
    standoff: float = 0.003  # the matched inner surface sits this far in front of the real one, m
    max_inner_points: int = 128  # inner-surface points per preshape (farthest-point subsample of S)
    max_grasps: int = 50  # ranked grasps returned (0: every collision-free particle)
    clearance_margin: float = 0.0  # cloud clearance required at the grasp and along the approach, m
    occlusion_depth: float = 0.02  # single views: assume material this far behind each seen point along its camera ray, m (0: off)
    com_radius: float | None = 0.04  # m: L_com saturates beyond this (None: the thesis's quadratic everywhere)
    max_step: float | None = 0.02  # m: longest translation step per iteration, 15° of rotation with it (None: unclipped)
    occluded_weight: float = 1.0  # single views: weight of matching pairs that lie behind the visible surface (1: the thesis)
    occlusion_along: str = "ray"  # the occlusion shadow continues each seen point along its camera "ray" or into the surface ("normal")
    ranking: RankingConfig = field(default_factory=RankingConfig)
    init: InitConfig = field(default_factory=lambda: InitConfig(per_preshape=16, top_down=4, surface=6))
    warm: WarmConfig = field(default_factory=WarmConfig)


@dataclass(frozen=True)
class ASICPConfig:
    """Annealed Stein ICP (Algorithm 4.1, Table 4.1)."""

    svgd_iterations: int = 15  # k_stein (Table 4.1)
    sgd_iterations: int = 25  # SGD-ICP refinement iterations after SVGD (Table 4.1)
    lr_translation: float = 1.0  # SGD step size (Table 4.1: 1)
    lr_rotation: float = 1.0  # SGD rotation step, times the preconditioner A
    w_com: float = 0.1  # weight of L_com (eq. 4.2 has 1; 0.1 on household objects, docs/PLANNERS.md)
    w_ct: float = 1.0  # weight of L_ct (eq. 4.2)
    batch_fraction: float = 2.0 / 3.0  # mini-batch N · min(k, f·k_max) / (f·k_max) (Table 4.1)
    convergence: float = 0.0002  # 0.02 % (Table 4.1)
    anneal_cycles: int = 5  # C in eq. 4.6; Table 4.1: period k_max / 5
    anneal_power: float = 2.0  # p in eq. 4.6
    temperature: float = 0.02  # τ: likelihood exp(-N L / τ), m²; sets attraction against repulsion
    temperature_rotation: float = 0.1  # τ for the rotation block (quaternion units)
    svgd_step: float = 0.5  # η: θ += η τ φ
    prior_sigma: float = 0.15  # Gaussian prior on the TCP position around the CoM, m
    prior_kappa: float = 1.0  # von Mises concentration around each particle's initial rotation
    bandwidth_translation: float | None = None  # RBF h, m²; None: median heuristic
    bandwidth_rotation: float | None = None  # rotation kernel h on 1 - |q·q'|; None: median heuristic
    table_clearance: float = 0.0015  # as SGD-ICP
    table_step: float = 0.001
    collision_points: int = 256  # points of C drawn afresh each iteration for the in-loop collision test
    collision_margin: float = 0.0
    standoff: float = 0.003  # the matched inner surface sits this far in front of the real one, m
    max_inner_points: int = 128  # inner-surface points per preshape (farthest-point subsample of S)
    max_grasps: int = 50  # ranked grasps returned (0: every collision-free particle)
    clearance_margin: float = 0.0  # cloud clearance required at the grasp and along the approach, m
    occlusion_depth: float = 0.02  # single views: assume material this far behind each seen point along its camera ray, m (0: off)
    com_radius: float | None = 0.04  # m: L_com saturates beyond this (None: the thesis's quadratic everywhere)
    max_step: float | None = None  # m: longest SGD translation step per iteration, 15° of rotation with it (None: unclipped)
    occluded_weight: float = 1.0  # single views: weight of matching pairs that lie behind the visible surface (1: the thesis)
    occlusion_along: str = "ray"  # the occlusion shadow continues each seen point along its camera "ray" or into the surface ("normal")
    ranking: RankingConfig = field(default_factory=RankingConfig)
    # per_preshape None: the gripper description's `particles` for the method, else 30 (Table 4.1)
    init: InitConfig = field(default_factory=lambda: InitConfig(per_preshape=None, top_down=6, surface=10))
    warm: WarmConfig = field(default_factory=WarmConfig)

    @property
    def iterations(self) -> int:
        return self.svgd_iterations + self.sgd_iterations


@dataclass(frozen=True)
class AntipodalConfig:
    """GPD-style antipodal sampling baseline (ten Pas et al. 2017; docs/BASELINES.md).

    Candidates = ``surface_points × approach_rotations``, twice that when the closing axis is
    also tried reversed (``closing_flips``).
    """

    surface_points: int = 60  # surface points of R drawn (seeded) as grasp seeds
    approach_rotations: int = 8  # approach directions per seed: rotations about the closing axis, evenly spaced
    closing_flips: str = (
        "auto"  # also try +y = -n: "auto" (for hands not symmetric under a half turn about +z: kg3, barrett), "always", "never"
    )
    normal_neighbours: int = 12  # k of the k-nearest-neighbour PCA normal estimate
    partner_radius: float = 0.004  # radius of the cylinder cast along -n to find the antipodal partner point, m
    width_margin: float = 0.01  # the chosen preshape opens at least this much wider than the local width, m (both sides)
    scan_margin: float = 0.003  # the approach stops this far before the hand's (inflated) front surface touches a point, m
    table_clearance: float = 0.003  # the approach stops this far above the table, m
    friction: float = 0.5  # μ: contacts count as antipodal within the friction cone, half-angle atan(μ)
    contact_band: float = (
        0.004  # closing-region points within this of a finger's extreme form its contact patch, m (alignment: the patch's median)
    )
    min_region_points: int = 6  # candidates with fewer object points between the fingers are dropped
    occluded_alignment: float = (
        1.0  # single views: a finger side facing away from the sensor gets this × the seen side's alignment (0: off)
    )
    w_force_closure: float = 1.0  # score bonus for a candidate inside both friction cones
    w_points: float = 0.2  # score weight of the normalised number of points between the fingers
    w_com: float = 1.0  # score penalty per metre of TCP-to-CoM distance, 1/m
    pregrasp_above_table: bool = True  # also reject a hand below the table at the pre-grasp waypoint (0.15 m back)
    max_inner_points: int = 128  # inner-surface points for the reported matching error (as the ICP planners)
    max_grasps: int = 50  # ranked grasps returned (0: every collision-free candidate)

    def validate(self) -> None:
        _positive(self, "surface_points", "approach_rotations", "normal_neighbours")
        _positive(self, "partner_radius", "friction", "contact_band")
        _non_negative(self, "width_margin", "scan_margin", "table_clearance", "min_region_points", "occluded_alignment")
        _non_negative(self, "w_force_closure", "w_points", "w_com", "max_inner_points", "max_grasps")
        if self.closing_flips not in ("auto", "always", "never"):
            raise ConfigError(f"antipodal.closing_flips must be auto, always or never, got {self.closing_flips!r}")
        if self.normal_neighbours < 3:
            raise ConfigError("antipodal.normal_neighbours must be at least 3 (a plane needs three points)")


@dataclass(frozen=True)
class RandomConfig:
    """Random-pose floor: uniform rotations, TCP near a random object point, collision-filtered."""

    samples: int = 500  # random poses drawn (seeded) before the collision filter
    position_noise: float = 0.03  # std of the Gaussian offset of the TCP from a random object point, m
    pregrasp_above_table: bool = True  # also reject a hand below the table at the pre-grasp waypoint (as antipodal)
    max_inner_points: int = 128  # inner-surface points for the reported matching error (as the ICP planners)
    max_grasps: int = 50  # ranked grasps returned (0: every collision-free sample)

    def validate(self) -> None:
        _positive(self, "samples")
        _non_negative(self, "position_noise", "max_inner_points", "max_grasps")


@dataclass(frozen=True)
class HybridConfig(ASICPConfig):
    """Stein energy-based grasp (Algorithm 5.1) on Annealed Stein ICP's matching.

    Every AS-ICP option applies (particles of every preshape, Stein phase, SGD refinement, the
    contact ranking); the learned energy joins the Stein drive and the final ranking
    (docs/ENERGY.md, "Hybrid planner").
    """

    model: str | None = None  # checkpoint folder; None: the model shipped for the gripper
    energy_weight: float = 1.0  # β: the Stein posterior gains β·log σ(−E), the energy's probability that the grasp holds (0: off)
    energy_iterations: int | None = 5  # the last this many Stein iterations feel the energy (None: all)
    energy_ratio: float | None = 0.25  # the energy's pull is at most this multiple of the matching pull, per particle (None: unbounded)
    select_energy: float = 1.0  # weight of −E (a log-odds) in the final score
    select_matching: float = 1.0  # weight of the contact ranking's score (also a log-odds) in the final score
    rerank_candidates: int = 64  # the best free candidates by the contact ranking that the energy re-ranks

    def validate(self) -> None:
        _non_negative(self, "energy_weight", "select_energy", "select_matching", "rerank_candidates")
        if self.energy_ratio is not None and not self.energy_ratio >= 0:
            raise ConfigError(f"energy_ratio must be >= 0 or null, got {self.energy_ratio!r}")
        if self.energy_iterations is not None and self.energy_iterations < 0:
            raise ConfigError(f"energy_iterations must be >= 0 or null, got {self.energy_iterations!r}")


@dataclass(frozen=True)
class EnergyConfig:
    """SVGD on the learned energy alone (the ``energy`` method: the ablation of §5.4)."""

    model: str | None = None  # checkpoint folder; None: the model shipped for the gripper
    iterations: int = 40  # K
    lr: float = 0.01  # Adam learning rate on the SVGD direction (§5.3.4)
    bandwidth_translation: float = 0.0025  # RBF bandwidth h on the TCP position, m² (fixed, §5.3.4)
    bandwidth_rotation: float | None = None  # None: median heuristic (eq. 5.8)
    anneal_cycles: int = 5  # γ(k) of eq. 4.6
    anneal_power: float = 2.0
    w_com: float = 1.0  # weights of the matching error reported for each grasp (eq. 4.2)
    w_ct: float = 1.0
    batch_fraction: float = 2.0 / 3.0  # mini-batch ramp of the collision test
    table_clearance: float = 0.005
    table_step: float = 0.001
    collision_points: int = 256
    collision_margin: float = 0.0
    standoff: float = 0.003
    max_inner_points: int = 128
    max_grasps: int = 50
    clearance_margin: float = 0.0  # cloud clearance required at the grasp and along the approach, m
    occlusion_depth: float = 0.02  # single views: assume material this far behind each seen point along its camera ray, m (0: off)
    init: InitConfig = field(default_factory=lambda: InitConfig(per_preshape=100, top_down=6))


@dataclass(frozen=True)
class SplitPSOConfig:
    """SplitPSO baseline (Kiatos et al. 2021; thesis Tables 3.2, 3.3, 4.3): palm pose and finger
    joints optimised separately by particle swarms on the ICP planners' matching loss
    (:mod:`shapegrasp.planners.splitpso`, docs/BASELINES.md)."""

    swarm_size: int = 20  # particles per swarm; one swarm per initial pose (init.per_preshape swarms)
    palm_iterations: int = 60  # stage 1: palm pose, fingers open
    refine_iterations: int = 20  # stage 3: palm pose again, with the preshape chosen in stage 2
    inertia: float = 0.7298  # PSO inertia weight (Clerc's constriction)
    cognitive: float = 1.49618  # pull towards the particle's own best
    social: float = 1.49618  # pull towards its swarm's best
    init_translation: float = 0.02  # m: std of the particles' initial TCP offset about their swarm's pose
    init_rotation_deg: float = 20.0  # degrees: std of their initial rotation offset
    max_velocity_translation: float = 0.02  # m per iteration
    max_velocity_rotation_deg: float = 15.0  # degrees per iteration
    collision_penalty: float = 0.01  # m²: added to a colliding pose's loss (x (1 + depth / 1 cm)); 0.01 = a 10 cm rms match
    w_com: float = 0.1  # as AS-ICP
    w_ct: float = 1.0
    com_radius: float | None = 0.04  # m: L_com saturates beyond this (as AS-ICP)
    collision_points: int = 256  # points of C drawn afresh for each fitness evaluation
    collision_margin: float = 0.0
    standoff: float = 0.003  # m, as the ICP planners
    max_inner_points: int = 128
    max_grasps: int = 50  # ranked grasps returned (0: every collision-free particle)
    clearance_margin: float = 0.0
    occlusion_depth: float = 0.02  # single views: occlusion shadow, m (as the ICP planners)
    occluded_weight: float = 1.0
    occlusion_along: str = "ray"
    # the baseline ranks with the contact ranking alone: no learned hold model re-orders its best grasps
    ranking: RankingConfig = field(default_factory=lambda: RankingConfig(hold_candidates=0))
    init: InitConfig = field(default_factory=lambda: InitConfig(per_preshape=16, top_down=4, surface=4))

    @property
    def iterations(self) -> int:
        return self.palm_iterations + self.refine_iterations

    def validate(self) -> None:
        _positive(self, "swarm_size", "palm_iterations", "init_translation", "max_velocity_translation", "max_velocity_rotation_deg")
        _non_negative(self, "refine_iterations", "inertia", "cognitive", "social", "init_rotation_deg", "collision_penalty")
        _non_negative(self, "w_com", "w_ct", "standoff", "max_inner_points", "max_grasps", "occlusion_depth")
        if self.swarm_size < 2:
            raise ConfigError("swarm_size must be at least 2")


@dataclass(frozen=True)
class RefinedConfig:
    """Another planner's grasps refined by shape matching (the ``refined`` method; thesis Table 4.2
    "AnyGrasp + Ours", and Table 5.1's "Hybrid metrics": a learned planner's grasps post-processed
    by ICP). The source plans, its best ``seeds`` grasps start one particle each, and the refiner's
    SGD-ICP iterations move them (:mod:`shapegrasp.planners.refine`: none comes back worse)."""

    source: str = "antipodal"  # planner whose grasps seed the matching
    seeds: int = 10  # its best this many grasps (Table 4.2: ten AnyGrasp grasps)
    refiner: str = "as-icp"  # sgd-icp or as-icp (its sgd_iterations, ranking and options)
    source_config: dict[str, Any] = field(default_factory=dict)  # options of the source (as for its own --config)
    refiner_config: dict[str, Any] = field(default_factory=dict)  # options of the refiner

    def validate(self) -> None:
        from shapegrasp.planners.registry import REGISTRY

        if self.source == "refined" or self.source not in REGISTRY:
            raise ConfigError(f"refined.source must be a planner method other than refined, got {self.source!r}")
        if self.refiner not in ("sgd-icp", "as-icp"):
            raise ConfigError(f"refined.refiner must be sgd-icp or as-icp, got {self.refiner!r}")
        if self.seeds < 1:
            raise ConfigError(f"refined.seeds must be at least 1, got {self.seeds}")
        # the effective options, defaults included, are what a run records
        object.__setattr__(self, "source_config", config_to_dict(REGISTRY.get(self.source).config(dict(self.source_config))))
        object.__setattr__(self, "refiner_config", config_to_dict(REGISTRY.get(self.refiner).config(dict(self.refiner_config))))


@dataclass(frozen=True)
class TopDownConfig:
    """The harness's top-down heuristic (``sim-topdown``, :mod:`shapegrasp.planners.topdown`)."""

    preshape: int | None = None  # preshape index (None: the first, the widest of the built-in hands)
    tip_clearance: float = 0.012  # m: fingertips this far above the table

    def validate(self) -> None:
        _non_negative(self, "tip_clearance")
        if self.preshape is not None and self.preshape < 0:
            raise ConfigError(f"preshape must be a preshape index >= 0, got {self.preshape}")


def _positive(cfg: Any, *names: str) -> None:
    for n in names:
        if not getattr(cfg, n) > 0:
            raise ConfigError(f"{n} must be positive (got {getattr(cfg, n)!r})")


def _non_negative(cfg: Any, *names: str) -> None:
    for n in names:
        if not getattr(cfg, n) >= 0:
            raise ConfigError(f"{n} must not be negative (got {getattr(cfg, n)!r})")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-data form of a config (nested dataclasses become dicts, tuples lists)."""

    def plain(x):
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in fields(x)}
        if isinstance(x, (tuple, list)):
            return [plain(v) for v in x]
        return x

    return plain(cfg)


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"expected a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise TypeError(f"must be finite, got {v!r}")
    return float(v)


def _integer(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer():
        raise TypeError(f"expected an integer, got {v!r}")
    return int(v)


_DACITE = dacite.Config(strict=True, cast=[tuple], type_hooks={float: _number, int: _integer})


def parse_config(cls: type, data: dict[str, Any] | None, where: str = "") -> Any:
    """An instance of the config dataclass ``cls`` from a (partial) mapping, missing fields at their
    defaults, with nested configs, unions with None and tuples typed by dacite; every mistake is a
    one-line :class:`ConfigError` naming the field."""
    where = where or cls.__name__
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of options, got {type(data).__name__}")
    try:
        cfg = dacite.from_dict(cls, data, config=_DACITE)
    except dacite.UnexpectedDataError as e:
        known = sorted(f.name for f in fields(cls))
        raise ConfigError(f"{where}: unknown option(s) {sorted(e.keys)}; known: {known}") from None
    except dacite.WrongTypeError as e:
        raise ConfigError(f"{where}.{e.field_path}: expected {_type_name(e.field_type)}, got {e.value!r}") from None
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None
    except dacite.DaciteError as e:
        raise ConfigError(f"{where}: {e}") from None
    _validate(cfg)
    return cfg


def _type_name(t: Any) -> str:
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(t, str(t).replace("typing.", ""))


def config_from_dict(method: str, data: dict[str, Any] | None) -> Any:
    """Config of planner ``method`` from a (partial) mapping; missing fields keep their defaults."""
    from shapegrasp.planners.registry import REGISTRY

    return parse_config(REGISTRY.get(method).config_class, data, method)


def load_config(method: str, path: str) -> Any:
    """The config of planner ``method`` from a YAML file of its options (or of several methods',
    keyed by method name), missing fields at the class defaults."""
    return config_from_dict(method, read_config(method, path))


def read_config(method: str, path: str) -> dict[str, Any]:
    """The options of planner ``method`` in a YAML file, as a mapping, checked: what the CLI hands
    to a run, which lays them over the gripper description's own options for the method."""
    try:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"cannot parse config {path}: {str(e).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config {path} must be a mapping of options (YAML), got {type(data).__name__}")
    data = data.get(method, data)
    if not isinstance(data, dict):
        raise ConfigError(f"config {path}: the options of {method} must be a mapping, got {type(data).__name__}")
    config_from_dict(method, data)  # every mistake found here, before a run starts
    return data


def _validate(cfg: Any) -> None:
    if hasattr(cfg, "validate"):
        cfg.validate()
    if not hasattr(cfg, "init"):  # configs without initial particles (the baselines) check themselves
        return
    init = cfg.init
    if init.method not in ("fibonacci", "gmm"):
        raise ConfigError(f"init.method must be 'fibonacci' or 'gmm', got {init.method!r}")
    per = DEFAULT_PER_PRESHAPE if init.per_preshape is None else init.per_preshape
    if per < 1 or init.top_down < 0 or init.surface < 0 or init.top_down + init.surface > per:
        raise ConfigError("init.per_preshape must be >= 1 and init.top_down + init.surface between 0 and per_preshape")
    for m in init.gmm_means:
        if len(m) != 7:
            raise ConfigError("each init.gmm_means entry needs 7 numbers (x y z qw qx qy qz)")
    rk = getattr(cfg, "ranking", None)
    if rk is not None:
        if rk.method not in ("contacts", "loss"):
            raise ConfigError(f"ranking.method must be 'contacts' or 'loss', got {rk.method!r}")
        _non_negative(rk, "max_rms", "min_region_points", "min_seen_sides", "min_closing_sides")
        _non_negative(rk, "advance", "advance_table", "advance_candidates", "max_sweep_depth", "roll_candidates", "roll_min_angle")
        if not rk.advance_step > 0:
            raise ConfigError(f"ranking.advance_step must be positive, got {rk.advance_step!r}")
    if getattr(cfg, "occlusion_along", "ray") not in ("ray", "normal"):
        raise ConfigError(f"occlusion_along must be 'ray' or 'normal', got {cfg.occlusion_along!r}")
    if not 0.0 <= getattr(cfg, "occluded_weight", 1.0) <= 1.0:
        raise ConfigError(f"occluded_weight must be between 0 and 1, got {cfg.occluded_weight!r}")
    if getattr(cfg, "max_step", None) is not None and not cfg.max_step > 0:
        raise ConfigError(f"max_step must be positive or null, got {cfg.max_step!r}")
    if getattr(cfg, "com_radius", None) is not None and not cfg.com_radius > 0:
        raise ConfigError(f"com_radius must be positive or null, got {cfg.com_radius!r}")
    wc = getattr(cfg, "warm", None)
    if wc is not None:
        if wc.particles < 1 or wc.motion_iterations < 1 or wc.max_grasps < 1:
            raise ConfigError("warm.particles, warm.max_grasps and warm.motion_iterations must be at least 1")
        _non_negative(wc, "sgd_iterations")
        if not (wc.motion_trim > 0 and wc.max_motion > 0 and 0.0 <= wc.min_overlap <= 1.0):
            raise ConfigError("warm.motion_trim and warm.max_motion must be positive, warm.min_overlap within [0, 1]")
    iters = getattr(cfg, "iterations", 0)
    if iters < 1:
        raise ConfigError("the number of iterations must be at least 1")
