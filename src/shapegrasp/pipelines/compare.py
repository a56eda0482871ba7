"""Method comparison on identical views: the report of thesis §5.4.2 and §5.5.1.

:func:`run_compare` runs every method through :func:`shapegrasp.pipelines.eval.run_eval` with one
:class:`~shapegrasp.pipelines.eval.EvalConfig` that differs only in ``method`` and ``planner``.
A trial's view (object yaw, settled pose, camera elevation/azimuth/distance jitter, depth noise)
and its planner seed derive from ``(seed, object, yaw, elevation index, trial index)`` alone, so
every method is given exactly the same clouds. Each method writes its own resumable run into
``OUT/<method>/``; the comparison is then built from those files (:func:`collect`) and written by
:func:`write_comparison`:

* ``comparison.json`` / ``comparison.md`` — per method: top-1 success, Table 5.1 statistics,
  per-object min/max (Figure 5.9's error bars), failure reasons, planning time with its stages
  (Table 5.2), grasp diversity (Figure 5.6) and a check that the recorded views are identical;
* ``success.png`` — Figure 5.9: success per method, error bars from the worst to the best object;
* ``kde.png`` — Figure 5.5: kernel density of the per-group success rates;
* ``diversity.png`` — Figure 5.6: translation against rotation diversity per group;
* ``timing.png`` — planning time per method, and its mean per planner stage.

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

Methods that cannot run (an unknown name, a bad planner config, ``hybrid``/``energy`` without a
usable model, an output folder holding a different run) are found before any trial runs: by
default :func:`run_compare` raises the :class:`~shapegrasp.errors.ShapegraspError` (one line;
the CLI exits with code 2); with ``skip_unavailable`` they are listed under ``not_run`` with the
reason and the others are compared.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from shapegrasp.errors import CheckpointError, ConfigError, ShapegraspError
from shapegrasp.pipelines.eval import EvalConfig, read_records, run_eval
from shapegrasp.reports.summary import group_key, summarize

__all__ = [
    "DEFAULT_METHODS",
    "THESIS_SUCCESS",
    "THESIS_TABLE_5_1",
    "method_config",
    "entry_method",
    "check_method",
    "run_compare",
    "collect",
    "pose_diversity",
    "group_diversity",
    "tcp_offsets",
    "view_mismatches",
    "method_report",
    "build_comparison",
    "write_comparison",
    "plot_success",
    "plot_kde",
    "plot_diversity",
    "plot_timing",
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


# ---------------------------------------------------------------------------------------------
# configuration and checks


def entry_method(entry: str) -> str:
    """The planner method of a ``--methods`` entry: ``METHOD`` or ``METHOD@LABEL``.

    A label runs the same method a second time under another name (its own folder
    ``OUT/METHOD@LABEL/`` and its own ``--planner-config``), e.g. ``hybrid@raw`` for the hybrid
    with a model trained on another data-processing scheme.
    """
    method, sep, label = entry.partition("@")
    if not method or (sep and not label) or not all(ch.isalnum() or ch in "-_." for ch in method + label):
        raise ConfigError(f"bad method entry {entry!r}: expected METHOD or METHOD@LABEL (letters, digits, - _ .)")
    return method


def method_config(base: EvalConfig, method: str, planner_config: Any = None) -> EvalConfig:
    """``base`` with only the method and its planner config replaced (same views, same seeds).

    ``planner_config``: an instance of the method's config class, a mapping of options over its
    defaults, or None for the defaults."""
    return replace(base, method=method, planner=planner_config)


def check_method(config: EvalConfig, out_dir: str | Path | None = None) -> None:
    """Raise a one-line :class:`ShapegraspError` if ``config.method`` cannot run.

    Checks the method name, its planner options, the energy model of ``hybrid``/``energy`` (loaded
    once, as the planner will) and, with ``out_dir``, that the folder does not hold another run.
    """
    m = config.method
    try:
        cfg = config.planner
        if hasattr(cfg, "model"):  # the learned methods: is there a model to load?
            import torch

            from shapegrasp.energy.field import load_energy_model
            from shapegrasp.grippers import load_gripper

            load_energy_model(cfg.model, load_gripper(config.gripper).name, torch.device(config.device))
        if out_dir is not None:
            _check_existing_run(config, Path(out_dir))
    except ShapegraspError as e:
        raise _cannot_run(m, e) from None


def _cannot_run(method: str, e: ShapegraspError, hint: bool = False) -> ShapegraspError:
    text = str(e) if str(e).startswith(f"method {method!r} cannot run") else f"method {method!r} cannot run: {e}"
    if hint and isinstance(e, CheckpointError):
        text += f"; in compare: --planner-config {method}=FILE holding `model: PATH`, or --skip-unavailable"
    return type(e)(text)


def _check_existing_run(config: EvalConfig, out: Path) -> None:
    path = out / "run.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text()).get("config", {})
    except (json.JSONDecodeError, OSError, AttributeError):
        return  # run_eval rewrites an unreadable run.json
    ident = config.identity()
    diff = sorted(k for k in set(ident) | set(old) if ident.get(k) != old.get(k))
    if diff:
        raise ConfigError(f"{out} holds results of a different run (differs in: {', '.join(diff)}); use another --out directory")


# ---------------------------------------------------------------------------------------------
# running


def run_compare(
    base: EvalConfig,
    methods: Sequence[str],
    out_dir: str | Path,
    planner_configs: Mapping[str, Any] | None = None,
    workers: int | None = None,
    progress: bool = True,
    skip_unavailable: bool = False,
    save_views: bool = False,
    save_plans: bool = False,
    reference: bool = False,
    diversity_length: float = DIVERSITY_LENGTH,
) -> dict[str, Any]:
    """Run (or resume) every method on identical views and write the comparison into ``out_dir``.

    Args:
        base: the shared settings; its ``method`` and ``planner`` are ignored.
        methods: method names, each run into ``out_dir/<method>/``; ``METHOD@LABEL`` runs a method
            again under a label (see :func:`entry_method`).
        planner_configs: per method, its config (an instance of its config class, or a mapping of
            options over its defaults); methods without an entry use their defaults.
        workers: processes per run (None: all cores).
        progress: tqdm bars on stderr (one over methods, one over a method's trials).
        skip_unavailable: report methods that cannot run as not run instead of raising.
        save_views / save_plans: passed to :func:`run_eval` (``<method>/views``, ``<method>/plans``).
        reference: draw the thesis's reported success rates in ``success.png``.
        diversity_length: ℓ of the rotation-diversity weight, m.

    Returns:
        The comparison (the content of ``comparison.json``).
    """
    from tqdm import tqdm

    methods = list(methods)
    if not methods:
        raise ConfigError("no methods to compare")
    dup = [m for m, c in Counter(methods).items() if c > 1]
    if dup:
        raise ConfigError(f"method listed twice: {', '.join(dup)}")
    planner_configs = dict(planner_configs or {})
    extra = sorted(set(planner_configs) - set(methods))
    if extra:
        raise ConfigError(f"planner config given for {', '.join(extra)}, which is not among the methods {','.join(methods)}")
    out = Path(out_dir)
    configs: dict[str, EvalConfig] = {}
    not_run: dict[str, str] = {}
    for m in methods:  # every check before any trial runs
        try:
            cfg = method_config(base, entry_method(m), planner_configs.get(m))
            check_method(cfg, out / m)
            configs[m] = cfg
        except ShapegraspError as e:
            if not skip_unavailable:
                raise _cannot_run(m, e, hint=True) from None
            not_run[m] = str(_cannot_run(m, e))
    if not configs:
        raise ConfigError("no method can run: " + "; ".join(not_run.values()))
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(list(configs), desc="compare", unit="method", disable=not progress, dynamic_ncols=True, position=0)
    for m in bar:
        bar.set_postfix(method=m)
        run_eval(configs[m], out / m, workers=workers, progress=progress, save_views=save_views, save_plans=save_plans)
    bar.close()
    comparison = build_comparison(collect(out, list(configs)), base, not_run, methods, diversity_length)
    write_comparison(comparison, out, reference=reference)
    return comparison


def collect(out_dir: str | Path, methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per method, its records, summary and settings, read from ``out_dir/<method>/``."""
    out = Path(out_dir)
    runs = {}
    for m in methods:
        d = out / m
        if not (d / "trials.jsonl").is_file():
            raise ConfigError(f"no results for method {m} in {d}")
        records = read_records(d / "trials.jsonl")
        meta = json.loads((d / "summary.json").read_text()).get("meta", {}) if (d / "summary.json").is_file() else {}
        run = json.loads((d / "run.json").read_text()) if (d / "run.json").is_file() else {}
        runs[m] = {"records": records, "summary": summarize(records, meta), "run": run, "dir": m}
    return runs


# ---------------------------------------------------------------------------------------------
# diversity (Figure 5.6)


def tcp_offsets(gripper) -> dict[str, np.ndarray]:
    """Preshape name -> TCP in the flange frame (3,), from a gripper or its name."""
    from shapegrasp.grippers import Gripper, load_gripper

    g = gripper if isinstance(gripper, Gripper) else load_gripper(gripper)
    return {p.name: np.asarray(p.tcp, dtype=np.float64) for p in g.preshapes}


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v (N, 3)`` by unit wxyz quaternions ``q (N, 4)``."""
    w, u = q[:, :1], q[:, 1:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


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
    p = poses[:, :3] if tcp is None else poses[:, :3] + _rotate(q, np.asarray(tcp, dtype=np.float64))  # (n, 3)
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


# ---------------------------------------------------------------------------------------------
# aggregation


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


def build_comparison(
    runs: Mapping[str, Mapping[str, Any]],
    base: EvalConfig,
    not_run: Mapping[str, str] | None = None,
    order: Sequence[str] | None = None,
    diversity_length: float = DIVERSITY_LENGTH,
) -> dict[str, Any]:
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
    return {
        "schema": SCHEMA,
        "settings": {
            **{k: ident[k] for k in ("gripper", "objects", "view", "trials", "yaws", "elevations", "seed", "rescale", "fit_fraction")},
            "elevations": ident["elevations"] if base.view == "partial" else None,
            "device": base.device,
            "n_objects": n_objects,
            "skipped_objects": meta.get("skipped_objects", {}),
            "run_config": ident,
        },
        "methods": [m for m in order if m in runs],
        "not_run": dict(not_run or {}),
        "identical_views": {
            "same_config_except_method": True,
            "checked_fields": list(_VIEW_FIELDS),
            "mismatched_keys": mismatched,
            "ok": not mismatched,
        },
        "diversity_definition": {
            "group": "object x yaw x camera elevation; one executed grasp per trial",
            "position": "TCP = flange pose applied to the preshape's TCP (harness frame)",
            "translation": "sqrt(mean_i ||p_i - mean(p)||^2), m",
            "rotation": "mean over pairs i<j of exp(-||p_i-p_j||^2 / (2 l^2)) * (1 - |q_i . q_j|)",
            "length_m": diversity_length,
            "min_grasps": 2,
        },
        "results": {m: method_report(runs[m], tcp, diversity_length, expected) for m in order if m in runs},
        "thesis_reference": {
            "note": "thesis §5.5.1: 67 GSO/KIT objects, Isaac Gym, Franka, partial views; not our objects or simulator",
            "success": THESIS_SUCCESS,
            "table_5_1": {k: dict(zip(("mean", "std", ">=0.1", ">=0.5", ">=0.9", "closest_here"), v)) for k, v in THESIS_TABLE_5_1.items()},
        },
    }


# ---------------------------------------------------------------------------------------------
# writing


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _f(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}f}"


def _markdown(c: dict[str, Any]) -> str:
    st = c["settings"]
    res = c["results"]
    ms = c["methods"]
    elev = f", camera elevations {st['elevations']}°" if st.get("elevations") else ""
    lines = [
        f"# Method comparison: {st['objects']} objects with {st['gripper']}, {st['view']} views",
        "",
        f"{st['n_objects']} objects, yaws {st['yaws']}°{elev}, {st['trials']} trials per group, seed {st['seed']}, "
        f"rescale {st['rescale']}. Every method planned on the same views (same settings and seeds; "
        + ("recorded cameras and settled poses checked identical)." if c["identical_views"]["ok"] else
           f"**recorded views differ for {len(c['identical_views']['mismatched_keys'])} trials**)."),
        "",
    ]
    for name, why in (st.get("skipped_objects") or {}).items():
        lines.append(f"- skipped object {name}: {why}")
    for m, why in c["not_run"].items():
        lines.append(f"- **not run: {m}** — {why}")
    for m in ms:
        r = res[m]
        if not r["complete"]:
            lines.append(f"- {m}: {r['trials']} of {r['expected_trials']} trials finished (rerun to complete)")
        if r["trials"] and r["failures"].get("planner error") == r["trials"]:
            lines.append(f"- {m}: every trial ended in a planner error: {r['first_planner_error']}")
    if lines[-1] != "":
        lines.append("")
    lines += [
        "## Top-1 success (Figure 5.9)",
        "",
        "| method | trials | success ↑ | worst object | best object |",
        "| --- | ---: | ---: | --- | --- |",
    ]
    for m in ms:
        r = res[m]
        po = r["per_object"]
        lines.append(
            f"| {m} | {r['trials']} | **{_f(r['success_rate'])}** | {_f(po['min'], 2)} ({po['min_object']}) | "
            f"{_f(po['max'], 2)} ({po['max_object']}) |"
        )
    lines += [
        "",
        "![success](success.png)",
        "",
        "## Group statistics (Table 5.1)",
        "",
        "Group = object × yaw × camera elevation; mean and population std of the per-group success rates "
        "and the fraction of groups at or above each threshold.",
        "",
        "| method | groups | mean ↑ | std ↓ | ≥ 0.1 ↑ | ≥ 0.5 ↑ | ≥ 0.9 ↑ |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for m in ms:
        t = res[m]["table_5_1"]
        lines.append(
            f"| {m} | {t['groups']} | {_f(t['mean'])} | {_f(t['std'])} | {_f(t['>=0.1'])} | {_f(t['>=0.5'])} | {_f(t['>=0.9'])} |"
        )
    lines += ["", "![kde](kde.png)", "", "## Failure reasons", ""]
    outcomes = sorted({k for m in ms for k in res[m]["failures"]}, key=lambda k: (k != "success", k))
    lines += ["| outcome | " + " | ".join(ms) + " |", "| --- |" + " ---: |" * len(ms)]
    for o in outcomes:
        lines.append(f"| {o} | " + " | ".join(str(res[m]["failures"].get(o, 0)) for m in ms) + " |")
    lines += [
        "",
        "## Planning time (s)",
        "",
        "| method | median | mean | p90 | mean per stage |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for m in ms:
        p = res[m]["planning_time_s"]
        stages = ", ".join(f"{k} {v:.3f}" for k, v in res[m]["planning_stages_mean_s"].items() if k != "total")
        lines.append(f"| {m} | {_f(p.get('median'))} | {_f(p.get('mean'))} | {_f(p.get('p90'))} | {stages or '-'} |")
    d = c["diversity_definition"]
    lines += [
        "",
        "![timing](timing.png)",
        "",
        "## Grasp diversity (Figure 5.6)",
        "",
        f"Per group with at least two executed grasps: translation diversity D_t = standard deviation of the TCP "
        f"positions, sqrt(mean ||p_i − p̄||²); rotation diversity D_r = mean over pairs of "
        f"exp(−||p_i − p_j||² / 2ℓ²) · (1 − |q_i·q_j|), ℓ = {d['length_m'] * 100:g} cm (rotation differences count "
        "fully between nearby grasps). Medians over groups; \"successful\" uses only the grasps that held.",
        "",
        "| method | groups | D_t attempted (cm) | D_r attempted | groups | D_t successful (cm) | D_r successful |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for m in ms:
        row = [m]
        for which in ("attempted", "successful"):
            s = res[m]["diversity"][which]
            if s["groups"]:
                row += [str(s["groups"]), _f(s["translation_m"]["median"] * 100, 2), _f(s["rotation"]["median"])]
            else:
                row += ["0", "-", "-"]
        lines.append("| " + " | ".join(row) + " |")
    ref = c["thesis_reference"]
    lines += [
        "",
        "![diversity](diversity.png)",
        "",
        "## Thesis, for reference",
        "",
        f"{ref['note'][0].upper()}{ref['note'][1:]}.",
        "",
        "| thesis method | closest here | success / mean | std | ≥ 0.1 | ≥ 0.5 | ≥ 0.9 |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, t in ref["table_5_1"].items():
        lines.append(
            f"| {name} | {t['closest_here'] or '-'} | {t['mean']:.3f} | {t['std']:.3f} | {t['>=0.1']:.3f} | "
            f"{t['>=0.5']:.3f} | {t['>=0.9']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def plot_success(c: dict[str, Any], path: str | Path, reference: bool = False) -> Path:
    """Figure 5.9: top-1 success per method; error bars span the worst to the best object."""
    plt = _plt()
    ms = c["methods"]
    rates = [c["results"][m]["success_rate"] for m in ms]
    lo = [c["results"][m]["per_object"]["min"] for m in ms]
    hi = [c["results"][m]["per_object"]["max"] for m in ms]
    names = list(ms)
    colours = [_COLOURS[i % len(_COLOURS)] for i in range(len(ms))]
    if reference:
        for k, v in THESIS_SUCCESS.items():
            names.append(f"thesis:\n{k}")
            rates.append(v)
            lo.append(None)
            hi.append(None)
            colours.append("0.75")
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(names) + 1.5), 4.0))
    ax.bar(x, rates, color=colours, edgecolor="k", linewidth=0.5)
    for i, (r, a, b) in enumerate(zip(rates, lo, hi)):
        if a is not None and b is not None:
            ax.errorbar(i, r, yerr=[[max(0.0, r - a)], [max(0.0, b - r)]], color="k", capsize=4, lw=1)
        ax.text(i, 0.02, f"{r * 100:.1f}%", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x)
    ax.set_xticklabels(names, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("top-1 success rate")
    st = c["settings"]
    ax.set_title(f"success over {st['n_objects']} objects ({st['gripper']}, {st['view']} views); bars: worst-best object", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _density(rates: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Gaussian KDE (Scott's bandwidth); a fixed 0.05 bandwidth where it is degenerate."""
    from scipy.stats import gaussian_kde

    if len(rates) >= 2 and np.ptp(rates) > 1e-12:
        try:
            return gaussian_kde(rates)(grid)
        except (np.linalg.LinAlgError, ValueError):
            pass
    # one group, or every group at the same rate (e.g. all 0 or all 1): a singular covariance
    bw = 0.05
    z = (grid[:, None] - rates[None, :]) / bw
    return np.exp(-0.5 * z**2).mean(axis=1) / (bw * math.sqrt(2 * math.pi))


def plot_kde(c: dict[str, Any], path: str | Path) -> Path:
    """Figure 5.5: kernel density of the per-group success rates of each method."""
    plt = _plt()
    grid = np.linspace(-0.15, 1.15, 261)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for i, m in enumerate(c["methods"]):
        rates = np.array(list(c["results"][m]["group_success"].values()), dtype=np.float64)
        if len(rates) == 0:
            continue
        ax.plot(grid, _density(rates, grid), color=_COLOURS[i % len(_COLOURS)], lw=1.5, label=f"{m} (mean {rates.mean():.2f}, {len(rates)} groups)")
    for v in (0.0, 1.0):
        ax.axvline(v, color="0.8", lw=0.8, zorder=0)
    ax.set_xlim(grid[0], grid[-1])
    ax.set_ylim(bottom=0)
    ax.set_xlabel("success rate per group (object × yaw × elevation)")
    ax.set_ylabel("density")
    ax.set_title("KDE of per-group success rates", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_diversity(c: dict[str, Any], path: str | Path) -> Path:
    """Figure 5.6: per group, translation (x, up to the 98th percentile) vs rotation diversity."""
    plt = _plt()
    ms = c["methods"]
    cols = min(3, max(1, len(ms)))
    rows = math.ceil(len(ms) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.2 * rows), squeeze=False, sharex=True, sharey=True)
    all_t = [v["attempted"][0] for m in ms for v in c["results"][m]["diversity"]["groups"].values() if v.get("attempted")]
    xmax = float(np.percentile(all_t, 98)) * 100 * 1.05 if all_t else 1.0
    for i, m in enumerate(ms):
        ax = axes[i // cols][i % cols]
        groups = c["results"][m]["diversity"]["groups"].values()
        for which, colour in (("attempted", "tab:blue"), ("successful", "tab:red")):
            pts = np.array([v[which][:2] for v in groups if v.get(which)], dtype=np.float64).reshape(-1, 2)
            ax.scatter(pts[:, 0] * 100, pts[:, 1], s=10, alpha=0.6, color=colour, label=f"{which} ({len(pts)})")
        ax.set_title(m, fontsize=9)
        ax.set_xlim(0, max(xmax, 1e-3))
        ax.legend(fontsize=7, loc="upper right")
        if i % cols == 0:
            ax.set_ylabel("rotation diversity")
        if i + cols >= len(ms):  # no panel below this one
            ax.tick_params(labelbottom=True)
            ax.set_xlabel("translation diversity (cm)")
    for j in range(len(ms), rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].set_ylim(bottom=0)
    fig.suptitle(
        f"grasp diversity per group (ℓ = {c['diversity_definition']['length_m'] * 100:g} cm; x up to the 98th percentile)", fontsize=10
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_timing(c: dict[str, Any], path: str | Path) -> Path:
    """Planning time per method: a box plot per trial (log scale when the spread exceeds 20×) and
    the mean time per planner stage, stacked (Table 5.2's breakdown)."""
    plt = _plt()
    ms = c["methods"]
    data = [c["results"][m]["plan_times_s"] or [float("nan")] for m in ms]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(max(8.0, 2.0 * len(ms) + 3.0), 3.8))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(ms) + 1))
    ax.set_xticklabels(ms, fontsize=8)
    flat = np.array([v for d in data for v in d if math.isfinite(v) and v > 0])
    if len(flat) and flat.max() / flat.min() > 20:
        ax.set_yscale("log")
    ax.set_ylabel("planning time (s)")
    ax.set_title(f"planning time per trial (device {c['settings']['device']})", fontsize=10)
    stages = sorted({k for m in ms for k in c["results"][m]["planning_stages_mean_s"] if k != "total"})
    bottom = np.zeros(len(ms))
    for j, st in enumerate(stages):
        v = np.array([c["results"][m]["planning_stages_mean_s"].get(st, 0.0) for m in ms])
        bx.bar(range(len(ms)), v, bottom=bottom, color=f"C{j % 10}", label=st)
        bottom += v
    bx.set_xticks(range(len(ms)))
    bx.set_xticklabels(ms, fontsize=8)
    bx.set_ylabel("mean time (s)")
    bx.set_title("mean time per planner stage", fontsize=10)
    if stages:
        bx.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_comparison(c: dict[str, Any], out_dir: str | Path, reference: bool = False) -> dict[str, Path]:
    """Write ``comparison.json``, ``comparison.md`` and the four PNGs into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "comparison.json", "md": out / "comparison.md"}
    paths["json"].write_text(json.dumps(_clean(c), indent=1))
    paths["md"].write_text(_markdown(c))
    paths["success"] = plot_success(c, out / "success.png", reference=reference)
    paths["kde"] = plot_kde(c, out / "kde.png")
    paths["diversity"] = plot_diversity(c, out / "diversity.png")
    paths["timing"] = plot_timing(c, out / "timing.png")
    return paths
