"""The method comparison of thesis §5.4.2/§5.5.1 from eval runs: per-method reports, grasp
diversity (Figure 5.6), the identical-views check, and the files (``comparison.json``,
``comparison.md``, ``success.png``, ``kde.png``, ``diversity.png``, ``timing.png``).

**Diversity** (thesis §5.4.2: "the mean pairwise distance between each successful grasp pose, using
standard deviation for translation and dot product for rotation; the rotation term is weighted by
translation distance"). For the ``n >= 2`` grasps a method executed in one group (object × yaw ×
camera elevation: one chosen grasp per trial), with TCP positions ``p_i`` (flange pose composed
with the preshape's TCP, harness frame) and unit quaternions ``q_i``:

* translation diversity ``D_t = sqrt(1/n Σ_i ||p_i − p̄||²) = sqrt(1/(2n²) Σ_i Σ_j ||p_i − p_j||²)``,
  metres — the standard deviation of the positions (root of the covariance trace);
* rotation diversity ``D_r = 2/(n(n−1)) Σ_{i<j} w_ij (1 − |q_i · q_j|)`` with
  ``w_ij = exp(−||p_i − p_j||² / (2 ℓ²))``, ``ℓ = 0.02 m`` by default — the mean pairwise
  quaternion dot-product distance (0 for equal rotations, 1 for a half turn; sign-invariant),
  each pair weighted by how close the grasps are, so different approach angles at the same place
  count fully and a pair on opposite sides of the object barely counts.

Both are computed twice per group: over all executed grasps ("attempted") and over the
successful ones only.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.errors import ShapegraspError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.jsonsafe import dumps
from shapegrasp.reports.summary import FieldMapping, group_key

__all__ = [
    "Comparison",
    "SCHEMA",
    "THESIS_SUCCESS",
    "THESIS_TABLE_5_1",
    "DIVERSITY_LENGTH",
    "tcp_offsets",
    "pose_diversity",
    "group_diversity",
    "view_mismatches",
    "method_report",
    "build_comparison",
    "write_comparison",
]

SCHEMA = "shapegrasp.compare/1"
DEFAULT_METHODS = ("random", "antipodal", "sgd-icp", "as-icp", "hybrid")
DIVERSITY_LENGTH = 0.02  # m, ℓ of the rotation-diversity weight exp(-d² / 2ℓ²)

# Thesis numbers (§5.5.1, Figure 5.9 and Table 5.1): 67 Google Scanned Objects / KIT objects in
# Isaac Gym, partial views, Franka. Not our objects or simulator: a reference, not a target.
THESIS_SUCCESS = {"AnyGrasp": 0.311, "GPD": 0.484, "AS-ICP": 0.566, "hybrid": 0.609}
THESIS_TABLE_5_1 = {  # method: (mean, std, >=0.1, >=0.5, >=0.9, closest method here)
    "Energy only": (0.439, 0.318, 0.756, 0.381, 0.056, "energy"),
    "AS-ICP": (0.566, 0.367, 0.784, 0.567, 0.192, "as-icp"),
    "AnyGrasp": (0.311, 0.440, 0.347, 0.306, 0.254, None),
    "GPD": (0.484, 0.259, 0.873, 0.424, 0.022, "antipodal"),
    "Ours new data (hybrid)": (0.609, 0.270, 0.920, 0.623, 0.095, "hybrid"),
}

_VIEW_FIELDS = ("elevation", "azimuth", "distance", "settled_pose", "n_points", "n_object_points", "scale")


def tcp_offsets(gripper) -> dict[str, np.ndarray]:
    """Preshape name -> TCP in the flange frame (3,), from a gripper or its name."""
    from shapegrasp.grippers import Gripper, load_gripper

    g = gripper if isinstance(gripper, Gripper) else load_gripper(gripper)
    return {p.name: np.asarray(p.tcp, dtype=np.float64) for p in g.preshapes}


def pose_diversity(poses: np.ndarray, tcp: np.ndarray | None = None, length: float = DIVERSITY_LENGTH) -> tuple[float, float]:
    """Translation and rotation diversity of one set of grasps (module docstring).

    Args:
        poses: ``(n, 7)`` flange poses ``(x, y, z, qw, qx, qy, qz)``, n >= 2.
        tcp: ``(n, 3)`` TCP of each grasp's preshape in the flange frame (None: the flange origin).
        length: ℓ of the weight ``exp(-||p_i - p_j||² / 2ℓ²)``, m.

    Returns:
        ``(D_t in m, D_r in [0, 1])``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if n < 2:
        raise ValueError("diversity needs at least two grasps")
    q = poses[:, 3:7] / np.linalg.norm(poses[:, 3:7], axis=1, keepdims=True)  # (n, 4)
    p = poses[:, :3] if tcp is None else poses[:, :3] + quat.rotate(q, np.asarray(tcp, dtype=np.float64))  # (n, 3)
    d_t = float(np.sqrt(((p - p.mean(axis=0)) ** 2).sum(axis=1).mean()))
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)  # (n, n) squared pair distances
    rot = 1.0 - np.abs(q @ q.T).clip(max=1.0)  # (n, n) dot-product rotation distance
    w = np.exp(-d2 / (2.0 * length**2))
    iu = np.triu_indices(n, k=1)
    d_r = float((w[iu] * rot[iu]).mean())
    return d_t, d_r


def group_diversity(
    records: list[dict[str, Any]], tcp: Mapping[str, np.ndarray] | None = None, length: float = DIVERSITY_LENGTH
) -> dict[str, dict[str, Any]]:
    """Per group (object × yaw × elevation), diversity of the executed and of the successful grasps.

    Returns:
        ``{group: {"attempted": [D_t, D_r, n] | None, "successful": [D_t, D_r, n] | None}}``;
        None where fewer than two grasps.
    """
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        if r.get("grasp") and r["grasp"].get("pose"):
            groups[group_key(r, True)].append(r)
    out: dict[str, dict[str, Any]] = {}
    for k, rs in sorted(groups.items()):
        entry: dict[str, Any] = {}
        for name, sel in (("attempted", rs), ("successful", [r for r in rs if r.get("success")])):
            if len(sel) < 2:
                entry[name] = None
                continue
            poses = np.array([r["grasp"]["pose"] for r in sel], dtype=np.float64)
            offs = None
            if tcp is not None:
                offs = np.array([tcp.get(r["grasp"].get("preshape"), np.zeros(3)) for r in sel], dtype=np.float64)
            d_t, d_r = pose_diversity(poses, offs, length)
            entry[name] = [d_t, d_r, len(sel)]
        out[k] = entry
    return out


def _diversity_stats(groups: dict[str, dict[str, Any]], which: str) -> dict[str, Any]:
    vals = [v[which] for v in groups.values() if v.get(which)]
    if not vals:
        return {"groups": 0}
    t = np.array([v[0] for v in vals])
    r = np.array([v[1] for v in vals])
    return {
        "groups": len(vals),
        "translation_m": {"mean": float(t.mean()), "median": float(np.median(t)), "p98": float(np.percentile(t, 98))},
        "rotation": {"mean": float(r.mean()), "median": float(np.median(r)), "p98": float(np.percentile(r, 98))},
    }


def view_mismatches(runs: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Trial keys whose recorded view (camera, settled pose, point counts, scale) differs between methods."""
    by_key: dict[str, dict[str, tuple]] = defaultdict(dict)
    for m, run in runs.items():
        for r in run["records"]:
            by_key[r["key"]][m] = tuple(json.dumps(r.get(f)) for f in _VIEW_FIELDS)
    return sorted(k for k, per in by_key.items() if len(set(per.values())) > 1)


def _overrides(method: str | None, options: dict | None) -> dict | None:
    """The options of a run that differ from its method's defaults (None: all defaults)."""
    if not method or not options:
        return None
    from shapegrasp.planners.config import config_to_dict
    from shapegrasp.planners.registry import REGISTRY

    if method not in REGISTRY:
        return None

    def diff(a: dict, b: dict) -> dict:
        out = {}
        for k, v in a.items():
            if isinstance(v, dict) and isinstance(b.get(k), dict):
                d = diff(v, b[k])
                if d:
                    out[k] = d
            elif b.get(k) != v:
                out[k] = v
        return out

    d = diff(options, config_to_dict(REGISTRY.get(method).config()))
    return d or None


def method_report(run: Mapping[str, Any], tcp: Mapping[str, np.ndarray] | None, length: float, expected: int | None) -> dict[str, Any]:
    """One method's entry of ``comparison.json``."""
    s = run["summary"]
    records = run["records"]
    rates = {k: v["success_rate"] for k, v in s["per_object"].items()}
    lo = min(rates, key=lambda k: (rates[k], k)) if rates else None
    hi = max(rates, key=lambda k: (rates[k], k)) if rates else None
    rc = (run.get("run") or {}).get("config", {})
    planner = rc.get("planner")
    p = s["planning_time_s"]
    div = group_diversity(records, tcp, length)
    planner_errors = [r for r in records if r.get("failure") == "planner error"]
    return {
        "dir": run["dir"],
        "planner": planner,
        "planner_overrides": _overrides(rc.get("method"), planner),
        "trials": s["trials"],
        "expected_trials": expected,
        "complete": expected is None or s["trials"] == expected,
        "successes": s["successes"],
        "success_rate": s["success_rate"],
        "lifted_rate": s["lifted_rate"],
        "held_rate": s["held_rate"],
        "table_5_1": s["table_5_1"],
        "per_object": {
            "min": rates[lo] if lo else None,
            "max": rates[hi] if hi else None,
            "min_object": lo,
            "max_object": hi,
            "rates": rates,
        },
        "failures": s["failures"],
        "first_planner_error": planner_errors[0].get("detail") if planner_errors else None,
        "planning_time_s": {k: p.get(k) for k in ("n", "median", "mean", "p90", "std", "min", "max")},
        "planning_stages_mean_s": s["planning_stages_mean_s"],
        "plan_times_s": [float(r["plan_time"]) for r in records if isinstance(r.get("plan_time"), (int, float))],
        "group_success": s["groups"],
        "diversity": {
            "attempted": _diversity_stats(div, "attempted"),
            "successful": _diversity_stats(div, "successful"),
            "groups": div,
        },
    }


@dataclass(frozen=True)
class Comparison(FieldMapping):
    """The comparison of several methods on the same trials (``comparison.json``)."""

    schema: str
    settings: dict[str, Any]  # the shared run configuration
    methods: list[str]  # in report order
    not_run: dict[str, str]  # method -> why it did not run
    identical_views: dict[str, Any]  # the check that every method saw the same clouds
    diversity_definition: dict[str, Any]
    results: dict[str, dict[str, Any]]  # method -> its report (success, Table 5.1, diversity, timing)
    thesis_reference: dict[str, Any]


def build_comparison(
    runs: Mapping[str, Mapping[str, Any]],
    base,
    not_run: Mapping[str, str] | None = None,
    order: Sequence[str] | None = None,
    diversity_length: float = DIVERSITY_LENGTH,
) -> Comparison:
    """The comparison document from :func:`collect`'s runs."""
    try:
        tcp = tcp_offsets(base.gripper)
    except ShapegraspError:
        tcp = None
    first = next(iter(runs.values()))
    meta = first["summary"].get("meta", {})
    n_objects = meta.get("n_objects")
    n_groups_per_object = len(base.yaws) * len(base.group_elevations)
    expected = n_objects * n_groups_per_object * base.trials if isinstance(n_objects, int) else None
    ident = base.identity()
    for k in ("method", "planner"):
        ident.pop(k, None)
    mismatched = view_mismatches(runs)
    order = [m for m in (order or list(runs)) if m in runs or m in (not_run or {})]
    return Comparison(
        schema=SCHEMA,
        settings={
            **{k: ident[k] for k in ("gripper", "objects", "view", "trials", "yaws", "elevations", "seed", "rescale", "fit_fraction")},
            "elevations": ident["elevations"] if base.view == "partial" else None,
            "device": base.device,
            "n_objects": n_objects,
            "skipped_objects": meta.get("skipped_objects", {}),
            "run_config": ident,
        },
        methods=[m for m in order if m in runs],
        not_run=dict(not_run or {}),
        identical_views={
            "same_config_except_method": True,
            "checked_fields": list(_VIEW_FIELDS),
            "mismatched_keys": mismatched,
            "ok": not mismatched,
        },
        diversity_definition={
            "group": "object x yaw x camera elevation; one executed grasp per trial",
            "position": "TCP = flange pose applied to the preshape's TCP (harness frame)",
            "translation": "sqrt(mean_i ||p_i - mean(p)||^2), m",
            "rotation": "mean over pairs i<j of exp(-||p_i-p_j||^2 / (2 l^2)) * (1 - |q_i . q_j|)",
            "length_m": diversity_length,
            "min_grasps": 2,
        },
        results={m: method_report(runs[m], tcp, diversity_length, expected) for m in order if m in runs},
        thesis_reference={
            "note": "thesis §5.5.1: 67 GSO/KIT objects, Isaac Gym, Franka, partial views; not our objects or simulator",
            "success": THESIS_SUCCESS,
            "table_5_1": {k: dict(zip(("mean", "std", ">=0.1", ">=0.5", ">=0.9", "closest_here"), v)) for k, v in THESIS_TABLE_5_1.items()},
        },
    )


def write_comparison(c: Comparison, out_dir: str | Path, reference: bool = False) -> dict[str, Path]:
    """Write ``comparison.json``, ``comparison.md`` and the four PNGs into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "comparison.json", "md": out / "comparison.md"}
    from shapegrasp.reports import markdown, plots

    paths["json"].write_text(dumps(c, indent=1))
    paths["md"].write_text(markdown.comparison_markdown(c))
    paths["success"] = plots.plot_success(c, out / "success.png", reference=reference)
    paths["kde"] = plots.plot_kde(c, out / "kde.png")
    paths["diversity"] = plots.plot_diversity(c, out / "diversity.png")
    paths["timing"] = plots.plot_timing(c, out / "timing.png")
    return paths
