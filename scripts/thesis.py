"""Run the thesis's experiments (chapters 3-5) on our objects, and print their tables.

Every experiment is a list of ordinary ``shapegrasp`` commands (``compare``, ``datagen``,
``train``, ``energy-map``) writing under ``runs/thesis/``; docs/THESIS.md shows each command.
``compare`` runs resume where they stopped (and refuse to resume a different run), ``train``
steps are skipped when their model exists, so ``run`` can be stopped and started again::

    python scripts/thesis.py list
    python scripts/thesis.py run t3_1 t4_2          # some experiments
    python scripts/thesis.py run all --workers 2    # every one of them, in order
    python scripts/thesis.py report t4_2            # its table (markdown) from the finished runs
    python scripts/thesis.py commands t3_1          # the commands, without running them

The object sets follow docs/THESIS.md: household-test for the comparisons (reported, never used to
choose anything), household-val for the sensitivity studies that choose a parameter (Figure 5.2).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path("runs/thesis")
TEST = "household-test"
VAL = "household-val"
PROTOCOL = ["--trials", "1", "--yaws", "0,90", "--elevations", "45", "--no-rescale"]  # as docs/RESULTS.md
# seen objects for §5.5.1: every third household-train object (64 of 192), the energy model's training objects
SEEN = "seen"
SCHEMES = ("raw", "balanced", "localized", "group")
EVERY_FOURTH_TEST = "every-fourth-test"  # 16 household-test objects, one of each category

# planner options of the labelled entries (METHOD@LABEL), written to runs/thesis/configs/
CONFIGS: dict[str, str] = {
    "loss": "ranking:\n  method: loss\n",  # the thesis's rule: the least matching error first
    "gmm": "init:\n  method: gmm\n",
    "hybrid_metrics": "source: energy\nrefiner: sgd-icp\n",
    "antipodal_as_icp": "source: antipodal\nrefiner: as-icp\n",
    **{f"fib{n}": f"init:\n  per_preshape: {n}\n  top_down: {max(n // 5, 1)}\n  surface: {n // 3}\n" for n in (4, 10, 30)},
    **{f"gmm{n}": f"init:\n  method: gmm\n  per_preshape: {n}\n  top_down: 0\n  surface: 0\n" for n in (4, 10, 30)},
    **{f"bt{v}": f"bandwidth_translation: {v}\n" for v in ("0.0001", "0.001", "0.01")},
    **{f"br{v}": f"bandwidth_rotation: {v}\n" for v in ("0.05", "0.5")},
    **{f"w{w}": f"model: {ROOT / f'w{w}'}\n" for w in (256, 512)},
    **{f"full_{v}": f"model: {ROOT / f'full_{v}'}\n" for v in ("posed", "w512")},
    **{v: f"model: {ROOT / v}\n" for v in ("new_data", "new_data_tuned")},
}
# the shipped model's data and training recipe (docs/RESULTS.md, "The energy model and the hybrid")
HOUSEHOLD_TRAIN_H5 = "runs/household_train.h5"
HOUSEHOLD_VAL_H5 = "runs/household_val.h5"
TRAIN_DATAGEN = (
    "datagen --gripper franka --objects household-train --no-rescale --grasps-per-view 62 --yaws 0 120 240 --elevations 20 50 --out"
)
VAL_DATAGEN = "datagen --gripper franka --objects household-val --no-rescale --grasps-per-view 62 --yaws 0 90 --elevations 45 --out"
FULL_RECIPE = "--epochs 6 --threads 1 --scheme group --hard-negatives 1.0"
# Dataset 2 (Table 5.1, "new data"): the hybrid's own grasps and their perturbations, on views the
# shipped model never saw (other yaws, the compare protocol's elevation, another seed)
NEW_DATA_H5 = "runs/household_train_d2.h5"
NEW_DATAGEN = (
    "datagen --gripper franka --objects household-train --no-rescale --grasps-per-view 62 "
    "--sources hybrid:0.5,perturb:0.5 --yaws 60 180 300 --elevations 45 --seed 1 --out"
)
FINE_TUNE_RECIPE = "--init pretrained --epochs 3 --lr 3e-4 --threads 1 --scheme group --hard-negatives 1.0"


@dataclass
class Experiment:
    name: str
    title: str
    steps: list[list[str]] = field(default_factory=list)
    runs: list[str] = field(default_factory=list)  # compare output folders the report reads


def _compare(
    out: str,
    gripper: str,
    methods: list[str],
    objects: str = TEST,
    view: str = "partial",
    extra: list[str] | None = None,
    protocol: list[str] = PROTOCOL,
) -> list[str]:
    cmd = ["compare", "--gripper", gripper, "--objects", objects, "--methods", ",".join(methods), "--view", view, *protocol]
    for m in methods:
        if "@" in m:
            cmd += ["--planner-config", f"{m}={ROOT / 'configs' / (m.split('@', 1)[1] + '.yaml')}"]
    return cmd + list(extra or []) + ["--out", str(ROOT / out)]


def _repeated_plans(methods: list[str]) -> list[str]:
    """Five plans of each of 16 household-test objects (one per category) from one view: the
    diversity runs (Figures 4.7 and 5.6 share them)."""
    protocol = ["--trials", "5", "--yaws", "0", "--elevations", "45", "--no-rescale"]
    return _compare("f4_7", "franka", methods, objects=EVERY_FOURTH_TEST, protocol=protocol)


def experiments() -> dict[str, Experiment]:
    ex = [
        Experiment(
            "t3_1",
            "Table 3.1: SGD-ICP with the Franka, KG3 and Barrett hands, full clouds",
            [_compare(f"t3_1_{g}", g, ["sgd-icp"], view="full") for g in ("franka", "kg3", "barrett")],
            [f"t3_1_{g}" for g in ("franka", "kg3", "barrett")],
        ),
        Experiment(
            "t3_2",
            "Table 3.2: Barrett, SGD-ICP's least-error pose (a) against every converged pose of one plan (b), full clouds",
            [_compare("t3_2", "barrett", ["sgd-icp@loss"], view="full", extra=["--execute-top", "5"])],
            ["t3_2"],
        ),
        Experiment(
            "t4_3",
            "Tables 3.3 and 4.3: SplitPSO against SGD-ICP and AS-ICP, Barrett, full clouds",
            [_compare("t4_3", "barrett", ["splitpso", "sgd-icp", "as-icp"], view="full")],
            ["t4_3"],
        ),
        Experiment(
            "t4_2",
            "Table 4.2: a baseline alone, AS-ICP alone, the baseline's best 10 grasps refined by AS-ICP, Franka, full clouds",
            [_compare("t4_2", "franka", ["antipodal", "as-icp", "refined@antipodal_as_icp"], view="full")],
            ["t4_2"],
        ),
        Experiment(
            "f4_4",
            "Figure 4.4: Gaussian-mixture against Fibonacci initial poses, success and time against their number, AS-ICP, Franka, partial views",
            [_compare("f4_4", "franka", [f"as-icp@{k}{n}" for k in ("fib", "gmm") for n in (4, 10, 30)], extra=["--yaws", "0"])],
            ["f4_4"],
        ),
        Experiment(
            "f4_7",
            "Figure 4.7: diversity of the best grasps over repeated plans, SGD-ICP against AS-ICP, Franka, partial views",
            [_repeated_plans(["sgd-icp", "as-icp"])],
            ["f4_7"],
        ),
        Experiment(
            "f5_6",
            "Figure 5.6: diversity of every method's grasps over repeated plans (Figure 4.7's views, three more methods)",
            [_repeated_plans(["sgd-icp", "as-icp", "hybrid", "energy", "antipodal"])],
            ["f4_7"],
        ),
        Experiment(
            "f5_2",
            "Figure 5.2: kernel bandwidth of the Stein updates (hybrid), household-val, partial views",
            [
                _compare(
                    "f5_2",
                    "franka",
                    ["hybrid", "hybrid@bt0.0001", "hybrid@bt0.001", "hybrid@bt0.01", "hybrid@br0.05", "hybrid@br0.5"],
                    objects=VAL,
                )
            ],
            ["f5_2"],
        ),
        Experiment(
            "f5_3",
            "Figure 5.3: energy maps of models trained under each data scheme, with and without the gripper cloud",
            [
                [
                    "datagen",
                    "--gripper",
                    "franka",
                    "--objects",
                    SEEN,
                    "--no-rescale",
                    "--grasps-per-view",
                    "40",
                    "--yaws",
                    "0",
                    "--elevations",
                    "45",
                    "--out",
                    str(ROOT / "f5_3" / "data.h5"),
                ],
                *[
                    [
                        "train",
                        "--data",
                        str(ROOT / "f5_3" / "data.h5"),
                        "--out",
                        str(ROOT / "f5_3" / f"{s}{tag}"),
                        "--scheme",
                        s,
                        "--epochs",
                        "8",
                        "--threads",
                        "1",
                        *flag,
                    ]
                    for s in SCHEMES
                    for tag, flag in (("", []), ("_nogripper", ["--no-gripper-cloud"]))
                ],
                *[
                    ["energy-map", "--model", str(ROOT / "f5_3" / f"{s}{tag}"), "--png", str(ROOT / "f5_3" / f"{s}{tag}.png")]
                    for s in SCHEMES
                    for tag in ("", "_nogripper")
                ],
            ],  # fmt: skip
        ),
        Experiment(
            "t5_1",
            "Table 5.1 and Figure 5.9: the hybrid, AS-ICP, SGD-ICP and the GPD-style baseline, Franka, partial views",
            [_compare("t5_1", "franka", ["hybrid", "as-icp", "sgd-icp", "antipodal"])],
            ["t5_1"],
        ),
        Experiment(
            "t5_1_ladder",
            "Table 5.1, the slow rows: energy only and hybrid metrics, on the yaw-0 views of Table 5.1 (the same views)",
            [_compare("t5_1_ladder", "franka", ["energy", "refined@hybrid_metrics"], extra=["--yaws", "0"])],
            ["t5_1_ladder"],
        ),
        Experiment(
            "t5_1_width",
            "Table 5.1, Ours 256 against Ours 512: the encoder width at a small data scale (Figure 5.3's data), household-val",
            [
                *[
                    [
                        "train",
                        "--data",
                        str(ROOT / "f5_3" / "data.h5"),
                        "--out",
                        str(ROOT / f"w{w}"),
                        "--scheme",
                        "group",
                        "--epochs",
                        "8",
                        "--threads",
                        "1",
                        "--encoder-width",
                        str(w),
                        "--eval-data",
                        "tests/energy/data/household_val_sample.h5",
                    ]
                    for w in (256, 512)
                ],
                _compare("f5_2", "franka", ["hybrid@w256", "hybrid@w512"], objects=VAL),
            ],  # fmt: skip
            ["f5_2"],
        ),
        Experiment(
            "t5_1_full",
            "Table 5.1, Ours 512 and the thesis's posed EBM at full scale (the shipped model's data and recipe), household-val",
            [
                [*TRAIN_DATAGEN.split(), HOUSEHOLD_TRAIN_H5],
                [*VAL_DATAGEN.split(), HOUSEHOLD_VAL_H5],
                *[
                    [
                        "train",
                        "--data",
                        HOUSEHOLD_TRAIN_H5,
                        "--eval-data",
                        HOUSEHOLD_VAL_H5,
                        *FULL_RECIPE.split(),
                        *flags,
                        "--out",
                        str(ROOT / f"full_{v}"),
                    ]
                    for v, flags in (("posed", ["--variant", "posed"]), ("w512", ["--variant", "local", "--encoder-width", "512"]))
                ],
                _compare("t5_1_full", "franka", ["hybrid", "hybrid@full_posed", "hybrid@full_w512"], objects=VAL),
            ],
            ["t5_1_full"],
        ),
        Experiment(
            "t5_1_new_data",
            "Table 5.1, Ours new data: Dataset 2 from the hybrid's own grasps; a model trained on it alone and the shipped "
            "model fine-tuned on it, household-val",
            [
                [*NEW_DATAGEN.split(), NEW_DATA_H5],
                ["train", "--data", NEW_DATA_H5, *FULL_RECIPE.split(), "--out", str(ROOT / "new_data")],
                ["train", "--data", NEW_DATA_H5, *FINE_TUNE_RECIPE.split(), "--out", str(ROOT / "new_data_tuned")],
                _compare("t5_1_new_data", "franka", ["hybrid", "hybrid@new_data", "hybrid@new_data_tuned"], objects=VAL),
            ],
            ["t5_1_new_data"],
        ),
        *[
            Experiment(
                name,
                title,
                [
                    _compare(
                        name,
                        "franka",
                        ["hybrid", "as-icp", "antipodal"],
                        protocol=["--trials", trials, "--yaws", "0,90,180,270", "--elevations", "20,50", "--no-rescale"],
                    )
                ],
                [name],
            )
            for name, trials, title in (
                ("f5_9", "1", "Figure 5.9 under the thesis's protocol: 4 yaws x 2 camera elevations (20 and 50 degrees) per object"),
                ("f5_9_full", "10", "Figure 5.9 in full: 4 yaws x 2 camera elevations x 10 trials per object (5 120 grasps per method)"),
            )
        ],
        Experiment(
            "s5_5",
            "§5.5.1: seen (training) against unseen objects, hybrid and AS-ICP, Franka, partial views",
            [_compare("s5_5_seen", "franka", ["hybrid", "as-icp"], objects=SEEN)],
            ["s5_5_seen", "t5_1"],  # unseen: the household-test runs of Table 5.1
        ),
        Experiment(
            "s5_5_2",
            "§5.5.2: the hybrid with the KG3 and Barrett hands (their own energy models), partial views",
            [_compare(f"s5_5_2_{g}", g, ["hybrid", "as-icp"]) for g in ("kg3", "barrett")],
            [f"s5_5_2_{g}" for g in ("kg3", "barrett")],
        ),
    ]
    return {e.name: e for e in ex}


def _seen_objects() -> str:
    from shapegrasp.data.household import household_names

    return ",".join(household_names("household-train")[::3])


def _every_fourth_test() -> str:
    from shapegrasp.data.household import household_names

    return ",".join(household_names(TEST)[::4])


def _expand(cmd: list[str]) -> list[str]:
    named = {SEEN: _seen_objects, EVERY_FOURTH_TEST: _every_fourth_test}
    return [(named[a]() if a in named else a) for a in cmd]


def _write_configs() -> None:
    d = ROOT / "configs"
    d.mkdir(parents=True, exist_ok=True)
    for name, text in CONFIGS.items():
        p = d / f"{name}.yaml"
        if not p.exists() or p.read_text() != text:
            p.write_text(text)


def _shown(cmd: list[str]) -> str:
    named = {SEEN: "<every third household-train object>", EVERY_FOURTH_TEST: "<every fourth household-test object>"}
    return "shapegrasp " + " ".join(named.get(a, shlex.quote(a)) for a in cmd)


def _done(cmd: list[str]) -> bool:
    """A train step whose model exists, an energy map whose picture exists (compare and datagen
    resume by themselves)."""
    if cmd[0] == "train":
        return (Path(cmd[cmd.index("--out") + 1]) / "model.safetensors").exists()
    if cmd[0] == "energy-map":
        return Path(cmd[cmd.index("--png") + 1]).exists()
    return False


def tile_energy_maps(out: Path) -> Path | None:
    """Figure 5.3's panel: the energy maps of the schemes (columns), with the gripper cloud (top
    row) and without (bottom row), in one picture."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = [[out / f"{s}{tag}.png" for s in SCHEMES] for tag in ("", "_nogripper")]
    if not all(p.exists() for row in paths for p in row):
        return None
    fig, axes = plt.subplots(2, len(SCHEMES), figsize=(4 * len(SCHEMES), 8))
    for r, row in enumerate(paths):
        for c, p in enumerate(row):
            ax = axes[r][c]
            ax.imshow(plt.imread(p))
            ax.set_axis_off()
            ax.set_title(f"{SCHEMES[c]}, {'with' if r == 0 else 'without'} the gripper cloud", fontsize=10)
    fig.tight_layout()
    dst = out / "energy_maps.png"
    fig.savefig(dst, dpi=64)
    plt.close(fig)
    return dst


def plot_initialisations(out: Path) -> Path | None:
    """Figure 4.4: success and planning time against the number of initial poses per preshape,
    Gaussian mixture against Fibonacci."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = {}
    for kind in ("fib", "gmm"):
        for n in (4, 10, 30):
            p = out / f"as-icp@{kind}{n}" / "summary.json"
            if not p.exists():
                return None
            sm = json.loads(p.read_text())
            rows.setdefault(kind, []).append((n, sm["success_rate"], sm["planning_time_s"]["median"]))
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    for kind, label in (("gmm", "Gaussian mixture"), ("fib", "Fibonacci")):
        n, rate, t = zip(*rows[kind])
        a.plot(n, [100 * r for r in rate], "o-", label=label)
        b.plot(n, t, "o-", label=label)
    a.set(xlabel="initial poses per preshape", ylabel="top-1 success (%)", title="success")
    b.set(xlabel="initial poses per preshape", ylabel="plan time, median (s)", title="time (1 thread)")
    a.legend()
    fig.tight_layout()
    dst = out / "initialisations.png"
    fig.savefig(dst, dpi=110)
    plt.close(fig)
    return dst


def run(names: list[str], workers: int | None) -> int:
    _write_configs()
    for name in names:
        e = experiments()[name]
        print(f"== {e.name}: {e.title}", flush=True)
        for cmd in e.steps:
            full = _expand(cmd)
            if _done(full):
                print(f"(done) {_shown(cmd)}", flush=True)
                continue
            if workers and full[0] in ("compare", "datagen"):
                full += ["--workers", str(workers)]
            print(_shown(cmd), flush=True)
            rc = subprocess.call([sys.executable, "-m", "shapegrasp.cli.main", *full])
            if rc != 0:
                print(f"{e.name}: step failed with exit code {rc}", file=sys.stderr)
                return rc
    return 0


# ---------------------------------------------------------------------------------------------
# tables


def _summaries(run_dir: Path) -> dict[str, dict]:
    out = {}
    for p in sorted(run_dir.glob("*/summary.json")):
        out[p.parent.name] = json.loads(p.read_text())
    return out


def _all_ranks(summary_dir: Path) -> float | None:
    """Success over every executed rank of every plan (``--execute-top``): "all converged poses"."""
    ok = []
    path = summary_dir / "trials.jsonl"
    for line in path.read_text().splitlines():
        r = json.loads(line)
        ok += [bool(x["success"]) for x in r.get("top_k") or []]
    return float(np.mean(ok)) if ok else None


def per_object_stats(trials_path: Path) -> dict[str, float]:
    """Table 5.1's group statistics with the object as the group (all its views pooled): with one
    trial per view, a view-level group is a single 0 or 1."""
    by: dict[str, list[bool]] = {}
    for line in trials_path.read_text().splitlines():
        r = json.loads(line)
        by.setdefault(r["object"], []).append(bool(r["success"]))
    rates = np.array([np.mean(v) for v in by.values()])
    return {
        "objects": len(rates),
        "mean": float(rates.mean()),
        "std": float(rates.std()),
        **{f">={t}": float((rates >= t).mean()) for t in (0.1, 0.5, 0.9)},
    }


def report(name: str) -> str:
    e = experiments()[name]
    if name == "f4_4":
        plot_initialisations(ROOT / "f4_4")
    if name == "f5_3":
        dst = tile_energy_maps(ROOT / "f5_3")
        return f"### {e.title}\n\n" + (f"![energy maps]({dst})" if dst else "(not run yet)")
    lines = [
        f"### {e.title}",
        "",
        "| run | method | trials | success | groups ≥ 0.5 | plan p50 (s) | plan p90 (s) | extra |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for run_name in e.runs:
        d = ROOT / run_name
        comparison = json.loads((d / "comparison.json").read_text()) if (d / "comparison.json").exists() else {"results": {}}
        for method, s in _summaries(d).items():
            div = (comparison["results"].get(method) or {}).get("diversity", {}).get("attempted", {})
            div_text = (
                f"diversity of the attempted grasps ({div['groups']} groups): translation mean {div['translation_m']['mean'] * 100:.2f} cm, "
                f"median {div['translation_m']['median'] * 100:.2f} cm; rotation mean {div['rotation']['mean']:.3f}, median {div['rotation']['median']:.3f}"
                if div.get("groups")
                else ""
            )
            t = s["planning_time_s"]
            extra = []
            if s.get("ranking"):
                rk = s["ranking"]
                k = rk["k"]
                extra.append(f"best of top {k}: {rk[f'best_of_top{k}']:.3f}")
                allr = _all_ranks(d / method)
                if allr is not None:
                    extra.append(f"all executed ranks: {allr:.3f}")
            if div_text:
                extra.append(div_text)
            po = per_object_stats(d / method / "trials.jsonl")
            extra.append(
                f"per object ({po['objects']}): mean {po['mean']:.3f}, std {po['std']:.3f}, "
                f"≥0.1 {po['>=0.1']:.3f}, ≥0.5 {po['>=0.5']:.3f}, ≥0.9 {po['>=0.9']:.3f}"
            )
            fails = {k: v for k, v in (s.get("failures") or {}).items() if k != "success" and v}
            if fails:
                extra.append(", ".join(f"{k} {v}" for k, v in sorted(fails.items(), key=lambda kv: -kv[1])[:3]))
            lines.append(
                f"| {run_name} | {method} | {s['trials']} | {s['success_rate'] * 100:.1f} % | {s['table_5_1']['>=0.5']:.3f} | "
                f"{t['median']:.3f} | {t['p90']:.3f} | {'; '.join(extra)} |"
            )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("list", "run", "report", "commands"))
    ap.add_argument("names", nargs="*", help="experiments (default / 'all': every one)")
    ap.add_argument("--workers", type=int, help="processes per compare/datagen (default: all cores)")
    args = ap.parse_args()
    known = experiments()
    names = list(known) if not args.names or args.names == ["all"] else args.names
    unknown = [n for n in names if n not in known]
    if unknown:
        print(f"unknown experiment(s) {unknown}; known: {', '.join(known)}", file=sys.stderr)
        return 2
    if args.action == "list":
        for n in names:
            print(f"{n:8s} {known[n].title}")
        return 0
    if args.action == "commands":
        for n in names:
            for cmd in known[n].steps:
                print(_shown(cmd))
        return 0
    if args.action == "run":
        return run(names, args.workers)
    for n in names:
        print(report(n) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
