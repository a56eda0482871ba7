"""Evaluation statistics (thesis §5.5.1, Table 5.1) over trial records.

A trial record is one line of ``trials.jsonl`` (see :mod:`shapegrasp.pipelines.eval`). The statistics:

* overall and per-object success rates (top-1: each trial executes the best-ranked grasp);
* Table 5.1: per-group success rate, with group = object × orientation (× camera elevation when
  it varies), then the mean and standard deviation over groups (population std, ddof = 0) and the
  fraction of groups whose success rate is ≥ 0.1, ≥ 0.5 and ≥ 0.9;
* planning-time statistics (and the mean of each reported planner stage), failure-reason counts,
  simulation wall time.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.jsonsafe import dumps

__all__ = [
    "EvalSummary",
    "FieldMapping",
    "group_key",
    "group_success",
    "table_5_1",
    "summarize",
    "ranking_stats",
    "clutter_stats",
    "write_summary",
]

THRESHOLDS = (0.1, 0.5, 0.9)


class FieldMapping(Mapping):
    """Read-only mapping view of a dataclass's fields, so that a typed summary reads like the JSON
    it is written as (``summary["success_rate"]``, ``summary.get("ranking")``)."""

    def __getitem__(self, key: str) -> Any:
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (what ``summary.json`` holds)."""
        from shapegrasp.jsonsafe import jsonable

        return jsonable(self)


@dataclass(frozen=True)
class EvalSummary(FieldMapping):
    """The statistics of one evaluation run (``summary.json``; see the module docstring)."""

    meta: dict[str, Any]  # the run's configuration and what was skipped
    trials: int
    successes: int
    success_rate: float  # top-1
    lifted_rate: float
    held_rate: float
    table_5_1: dict[str, float]  # groups, mean, std, >=0.1, >=0.5, >=0.9
    groups: dict[str, float]  # group key -> success rate
    per_object: dict[str, dict[str, Any]]
    failures: dict[str, int]  # failure reason (or "success") -> trials
    per_category: dict[str, dict[str, Any]]
    ranking: dict[str, Any] | None  # top-1 vs best of the top K (None unless --execute-top > 1)
    planning_time_s: dict[str, float]
    planning_stages_mean_s: dict[str, float]
    sim_wall_time_s: dict[str, float]
    objects_fit_unscaled: int = field(default=0)
    clutter: dict[str, Any] | None = field(default=None)  # neighbour collisions and moves (None unless a clutter run)
    not_at_rest: dict[str, int] = field(default_factory=dict)  # object -> trials that started with it still moving after the settle


def group_key(rec: dict[str, Any], with_elevation: bool) -> str:
    k = f"{rec['object']}|yaw={rec['yaw']:g}"
    if rec.get("scene") is not None:  # clutter: object x scene x layout
        k = f"scene={rec['scene']}|{k}"
    if with_elevation and rec.get("elevation_index") is not None:
        k += f"|elev={rec['elevation_index']}"
    return k


def group_success(records: list[dict[str, Any]]) -> dict[str, float]:
    """Success rate of each group (object × yaw × elevation when several elevations occur)."""
    elevs = {r.get("elevation_index") for r in records}
    with_elev = len(elevs) > 1
    acc: dict[str, list[bool]] = defaultdict(list)
    for r in records:
        acc[group_key(r, with_elev)].append(bool(r["success"]))
    return {k: float(np.mean(v)) for k, v in sorted(acc.items())}


def table_5_1(rates: Iterable[float]) -> dict[str, float]:
    """Mean, std and fractions of groups at or above 0.1/0.5/0.9 (thesis Table 5.1)."""
    x = np.asarray(list(rates), dtype=np.float64)
    if len(x) == 0:
        return {"groups": 0, "mean": float("nan"), "std": float("nan"), **{f">={t}": float("nan") for t in THRESHOLDS}}
    out = {"groups": int(len(x)), "mean": float(x.mean()), "std": float(x.std())}
    for t in THRESHOLDS:
        out[f">={t}"] = float((x >= t - 1e-12).mean())
    return out


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if len(v) == 0:
        return {"n": 0}
    return {
        "n": int(len(v)),
        "mean": float(v.mean()),
        "std": float(v.std()),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "min": float(v.min()),
        "max": float(v.max()),
        "total": float(v.sum()),
    }


def summarize(records: list[dict[str, Any]], meta: dict[str, Any] | None = None) -> EvalSummary:
    """All statistics of a run."""
    n = len(records)
    succ = [bool(r["success"]) for r in records]
    per_object: dict[str, dict[str, Any]] = {}
    by_obj: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        by_obj[r["object"]].append(r)
    for name, rs in sorted(by_obj.items()):
        per_object[name] = {
            "trials": len(rs),
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "lifted_rate": float(np.mean([r.get("lifted", False) for r in rs])),
            "held_rate": float(np.mean([r.get("held", False) for r in rs])),
            "scale": rs[0].get("scale"),
            "fits_unscaled": rs[0].get("fits_unscaled"),
            "mass_kg": rs[0].get("mass"),
            "split": rs[0].get("split"),
            "failures": dict(Counter(r.get("failure") or "success" for r in rs)),
        }
    groups = group_success(records)
    by_cat: dict[str, list[bool]] = defaultdict(list)
    for r in records:
        by_cat[str(r.get("category") or "-")].append(bool(r["success"]))
    ranking = ranking_stats(records)
    stage_vals: dict[str, list[float]] = defaultdict(list)
    for r in records:
        for k, v in (r.get("plan_timing") or {}).items():
            if isinstance(v, (int, float)):
                stage_vals[k].append(float(v))
    return EvalSummary(
        meta=meta or {},
        trials=n,
        successes=int(sum(succ)),
        success_rate=float(np.mean(succ)) if n else float("nan"),
        lifted_rate=float(np.mean([r.get("lifted", False) for r in records])) if n else float("nan"),
        held_rate=float(np.mean([r.get("held", False) for r in records])) if n else float("nan"),
        table_5_1=table_5_1(groups.values()),
        groups=groups,
        per_object=per_object,
        failures=dict(Counter(r.get("failure") or "success" for r in records)),
        per_category={k: {"trials": len(v), "success_rate": float(np.mean(v))} for k, v in sorted(by_cat.items())},
        ranking=ranking,
        planning_time_s=_stats([r.get("plan_time") for r in records]),
        planning_stages_mean_s={k: float(np.mean(v)) for k, v in sorted(stage_vals.items())},
        sim_wall_time_s=_stats([(r.get("sim") or {}).get("wall_time") for r in records if r.get("sim")]),
        objects_fit_unscaled=int(sum(1 for v in per_object.values() if v["fits_unscaled"])),
        clutter=clutter_stats(records),
        not_at_rest=dict(sorted(Counter(r["object"] for r in records if r.get("settled_at_rest") is False).items())),
    )


def clutter_stats(records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Over the trials of clutter scenes: scenes, collisions with neighbours, neighbours moved
    (> ``TrialConfig.neighbour_push``) and targets not visible; None when no trial was in clutter."""
    rs = [r for r in records if r.get("scene") is not None]
    if not rs:
        return None
    n = len(rs)
    coll = sum(1 for r in rs if r.get("failure") == "collision with neighbour")
    moved = sum(1 for r in rs if r.get("neighbour_moved"))
    return {
        "trials": n,
        "scenes": len({r["scene"] for r in rs}),
        "neighbour_collisions": coll,
        "neighbour_collision_rate": coll / n,
        "neighbour_moved": moved,
        "neighbour_moved_rate": moved / n,
        "target_not_visible": sum(1 for r in rs if r.get("failure") == "target not visible"),
    }


def ranking_stats(records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Top-1 success against the best of the top K, over the trials whose top K were executed
    (``EvalConfig.execute_top``); None when no trial executed more than its top grasp."""
    tk = [r["top_k"] for r in records if r.get("top_k")]
    if not tk:
        return None
    K = max(len(t) for t in tk)
    out: dict[str, Any] = {"trials": len(tk), "k": K, "top1": float(np.mean([t[0]["success"] for t in tk]))}
    for k in range(2, K + 1):
        out[f"best_of_top{k}"] = float(np.mean([any(x["success"] for x in t[:k]) for t in tk]))
    out["rank_success"] = [float(np.mean([t[k]["success"] for t in tk if len(t) > k])) for k in range(K)]
    return out


def write_summary(records: list[dict[str, Any]], out_dir: str | Path, meta: dict[str, Any] | None = None) -> EvalSummary:
    """Write ``summary.json``, ``summary.md`` and ``success_by_object.png`` into ``out_dir``."""
    out = Path(out_dir)
    s = summarize(records, meta)
    from shapegrasp.reports import markdown, plots

    (out / "summary.json").write_text(dumps(s, indent=2))
    (out / "summary.md").write_text(markdown.eval_markdown(s))
    if records:
        plots.plot_object_success(s, out / "success_by_object.png")
    return s
