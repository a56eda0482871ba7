"""The markdown pages of a run: ``summary.md`` of an evaluation, ``comparison.md`` of a comparison."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["eval_markdown", "comparison_markdown"]


def eval_markdown(s) -> str:
    """``summary.md`` of an evaluation summary."""
    m = s.get("meta", {})
    lines = [f"# Evaluation: {m.get('method', '?')} on {m.get('objects', '?')} with {m.get('gripper', '?')}", ""]
    if m:
        lines.append(
            f"view {m.get('view')}, {m.get('trials')} trials per group, yaws {m.get('yaws')}, "
            f"elevations {m.get('elevations')}, seed {m.get('seed')}, rescale {m.get('rescale')}"
        )
        lines.append("")
        for name, why in (m.get("skipped_objects") or {}).items():
            lines.append(f"- skipped {name}: {why}")
        if m.get("skipped_objects"):
            lines.append("")
    t = s["table_5_1"]
    lines += [
        f"**Top-1 success: {s['successes']}/{s['trials']} = {s['success_rate']:.3f}** "
        f"(lifted {s['lifted_rate']:.3f}, held 5 s {s['held_rate']:.3f})",
        "",
    ]
    moving = s.get("not_at_rest") or {}
    if moving:
        n = sum(moving.values())
        lines += [
            f"**{n} trial{'s' if n != 1 else ''} started with the object still moving** (not at rest after the damped settle; "
            "their outcomes say little about the grasp): " + ", ".join(f"{k} ({v})" for k, v in moving.items()),
            "",
        ]
    cl = s.get("clutter")
    if cl:
        lines += [
            f"Cluttered tables ({cl['scenes']} scenes, sensor {m.get('sensor', '?')}): "
            f"collisions with a neighbour {cl['neighbour_collisions']}/{cl['trials']} = {cl['neighbour_collision_rate']:.3f}, "
            f"neighbours pushed {cl['neighbour_moved']}/{cl['trials']} = {cl['neighbour_moved_rate']:.3f}, "
            f"target not visible {cl['target_not_visible']}",
            "",
        ]
    lines += [
        "## Group statistics (thesis Table 5.1)",
        "",
        "| groups | mean ↑ | std ↓ | ≥ 0.1 ↑ | ≥ 0.5 ↑ | ≥ 0.9 ↑ |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
        f"| {t['groups']} | {t['mean']:.3f} | {t['std']:.3f} | {t['>=0.1']:.3f} | {t['>=0.5']:.3f} | {t['>=0.9']:.3f} |",
        "",
        "## Failure reasons",
        "",
        "| outcome | trials |",
        "| --- | ---: |",
    ]
    for k, v in sorted(s["failures"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| {k} | {v} |")
    if len(s.get("per_category", {})) > 1:
        lines += ["", "## Per category", "", "| category | trials | success |", "| --- | ---: | ---: |"]
        for k, v in s["per_category"].items():
            lines.append(f"| {k} | {v['trials']} | {v['success_rate']:.3f} |")
    rk = s.get("ranking")
    if rk:
        lines += [
            "",
            f"## Ranking (the top {rk['k']} grasps of {rk['trials']} plans executed)",
            "",
            "| top-1 | " + " | ".join(f"best of top {k}" for k in range(2, rk["k"] + 1)) + " |",
            "| ---: | " + " | ".join("---:" for _ in range(2, rk["k"] + 1)) + " |",
            f"| {rk['top1']:.3f} | " + " | ".join(f"{rk[f'best_of_top{k}']:.3f}" for k in range(2, rk["k"] + 1)) + " |",
            "",
            "Success by rank: " + ", ".join(f"{i + 1}: {v:.3f}" for i, v in enumerate(rk["rank_success"])),
        ]
    p = s["planning_time_s"]
    lines += ["", "## Planning time (s)", ""]
    if p.get("n"):
        lines += [
            "| mean | std | median | p90 | max |",
            "| ---: | ---: | ---: | ---: | ---: |",
            f"| {p['mean']:.3f} | {p['std']:.3f} | {p['median']:.3f} | {p['p90']:.3f} | {p['max']:.3f} |",
        ]
        if s["planning_stages_mean_s"]:
            lines += ["", "Mean per stage: " + ", ".join(f"{k} {v:.3f}" for k, v in s["planning_stages_mean_s"].items())]
    lines += [
        "",
        "## Per object",
        "",
        "| object | trials | success | lifted | scale | fits unscaled |",
        "| --- | ---: | ---: | ---: | ---: | :---: |",
    ]
    for name, o in s["per_object"].items():
        sc = o["scale"]
        lines.append(
            f"| {name} | {o['trials']} | {o['success_rate']:.2f} | {o['lifted_rate']:.2f} | "
            f"{sc:.3f} | {'yes' if o['fits_unscaled'] else 'no'} |"
            if sc is not None
            else f"| {name} | {o['trials']} | {o['success_rate']:.2f} | {o['lifted_rate']:.2f} | - | - |"
        )
    return "\n".join(lines) + "\n"


def _f(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}f}"


def comparison_markdown(c) -> str:
    """``comparison.md`` of a comparison."""
    st = c["settings"]
    res = c["results"]
    ms = c["methods"]
    elev = f", camera elevations {st['elevations']}°" if st.get("elevations") else ""
    lines = [
        f"# Method comparison: {st['objects']} objects with {st['gripper']}, {st['view']} views",
        "",
        f"{st['n_objects']} objects, yaws {st['yaws']}°{elev}, {st['trials']} trials per group, seed {st['seed']}, "
        f"rescale {st['rescale']}. Every method planned on the same views (same settings and seeds; "
        + (
            "recorded cameras and settled poses checked identical)."
            if c["identical_views"]["ok"]
            else f"**recorded views differ for {len(c['identical_views']['mismatched_keys'])} trials**)."
        ),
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
        lines.append(f"| {m} | {t['groups']} | {_f(t['mean'])} | {_f(t['std'])} | {_f(t['>=0.1'])} | {_f(t['>=0.5'])} | {_f(t['>=0.9'])} |")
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
        'fully between nearby grasps). Medians over groups; "successful" uses only the grasps that held.',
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
