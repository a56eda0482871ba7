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

Grasp diversity is defined in :mod:`shapegrasp.reports.comparison`, which builds the report.

Methods that cannot run (an unknown name, a bad planner config, ``hybrid``/``energy`` without a
usable model, an output folder holding a different run) are found before any trial runs: by
default :func:`run_compare` raises the :class:`~shapegrasp.errors.ShapegraspError` (one line;
the CLI exits with code 2); with ``skip_unavailable`` they are listed under ``not_run`` with the
reason and the others are compared.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from shapegrasp.errors import CheckpointError, ConfigError, ShapegraspError
from shapegrasp.pipelines.eval import EvalConfig, read_records, run_eval
from shapegrasp.reports.comparison import DIVERSITY_LENGTH, build_comparison, write_comparison
from shapegrasp.reports.summary import summarize

__all__ = [
    "DEFAULT_METHODS",
    "method_config",
    "entry_method",
    "check_method",
    "run_compare",
    "collect",
]

DEFAULT_METHODS = ("random", "antipodal", "sgd-icp", "as-icp", "hybrid")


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
