"""The multi-UAV experiment (``uavnav reproduce swarm``): SR and collisions against the number of UAVs in one
airspace, without and with shared echoes, per setting (configs/experiments/swarm.toml, a ``[swarm]`` table).

:func:`validate` checks a :class:`uavnav.experiments.spec.SwarmSpec`, :func:`swarm_jobs` plans one job per
(setting, method, N, share range), :func:`run_swarm_job` flies one (:func:`uavnav.eval.swarm.run_swarm_episodes`)
and :func:`render_swarm` writes the figure, the CSV and the RESULTS.md section.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from uavnav import paths
from uavnav.fileio import write_json_atomic

SETTING_KEYS = ("name", "scenario", "overrides", "models")
"""The keys of a ``[[swarm.scenarios]]`` table."""
LINESTYLES = {None: "-", "inf": ":"}
"""A share range's line style in the figure (metres: dashed)."""


def share_value(v: Any, where: str) -> float | str | None:
    """A share range of the TOML file as a job holds it: None ("none"), metres (a number >= 0) or "inf"."""
    if v == "none":
        return None
    if v == "inf" or (isinstance(v, float) and math.isinf(v) and v > 0):
        return "inf"
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v < 0:
        raise ValueError(f"{where}.share_ranges: {v!r} is not allowed; use \"none\", a number of metres >= 0 or "
                         "\"inf\"")
    return float(v)


def validate(spec: Any, where: str) -> None:
    """ValueError naming the field where ``spec`` (a SwarmSpec) is not a plan that can run."""
    from uavnav.planners import PLANNERS
    from uavnav.sim.scenarios import make_scenario
    from uavnav.swarm.world import check_num_uavs

    if spec.mode not in ("training", "validation"):
        raise ValueError(f"{where}.mode must be 'training' or 'validation', got {spec.mode!r}")
    if spec.episodes < 1 or not spec.uavs or not spec.scenarios:
        raise ValueError(f"{where}: episodes must be >= 1 and uavs and scenarios non-empty")
    for s in spec.share_ranges:
        share_value(s, where)
    for p in spec.policies:
        if p not in PLANNERS and p != "track-shared":
            raise ValueError(f"{where}.policies: unknown planner {p!r}; allowed: {', '.join(PLANNERS)}")
    for table in spec.scenarios:
        if not isinstance(table, dict) or "name" not in table or "scenario" not in table:
            raise ValueError(f"{where}.scenarios: each entry is a table with name and scenario, got {table!r}")
        extra = set(table) - set(SETTING_KEYS)
        if extra:
            raise ValueError(f"{where}.scenarios: unknown key(s) {sorted(extra)}; allowed: {', '.join(SETTING_KEYS)}")
        sc = make_scenario(table["scenario"], **table.get("overrides", {}))
        for n in spec.uavs:
            check_num_uavs(n, sc)
        for method, model in table.get("models", {}).items():
            if not paths.resolve(model).is_dir():
                raise ValueError(f"{where}.scenarios.{table['name']}.models.{method}: {model!r} is not a model "
                                 "directory")


def _uses_shared(policy: str) -> bool:
    from uavnav.planners import PLANNER_CLASSES

    return bool(getattr(PLANNER_CLASSES.get(policy), "uses_shared", False))


def swarm_jobs(spec: Any, trained: list[tuple[str, str, Any]] | None = None,
               train_scenario: str | None = None) -> list[dict]:
    """One job per (setting, method, N, share range): planners registered in this checkout and each setting's
    models; share ranges other than "none" only for policies that use shared echoes and N > 1. ``trained``: the
    models the experiment's train section trains in the swarm, (method, model directory, its training share range),
    flown on the settings of ``train_scenario``, with the share ranges if they were trained sharing."""
    from uavnav.planners import PLANNERS

    shares = [share_value(s, "swarm") for s in spec.share_ranges]
    jobs = []
    for table in spec.scenarios:
        methods = [(p, p, None, p in PLANNERS and _uses_shared(p)) for p in spec.policies if p in PLANNERS]
        methods += [(m, None, str(paths.resolve(d)), False) for m, d in table.get("models", {}).items()]
        if table["scenario"] == train_scenario:
            methods += [(m, None, d, share is not None) for m, d, share in trained or ()]
        for method, policy, model, sharing in methods:
            for n in spec.uavs:
                for share in shares if (sharing and n > 1) else [None]:
                    jobs.append({"kind": "swarm", "method": method, "algo": method, "policy": policy,
                                 "model": model, "setting": table["name"], "scenario": table["scenario"],
                                 "overrides": dict(table.get("overrides", {})), "uavs": int(n), "share_range": share,
                                 "episodes": spec.episodes, "seed": spec.seed, "mode": spec.mode,
                                 "label": f"swarm {table['name']} {method} N={n} R={share}"})
    return jobs


def run_swarm_job(job: dict) -> dict:
    """Fly one swarm job (or read its finished result): ``{"job", "summary", "wall_s"}``."""
    import json

    path = Path(job["result"])
    if path.is_file():
        return json.loads(path.read_text())
    from uavnav.eval.policy import load_policy
    from uavnav.eval.swarm import run_swarm_episodes, summarize_swarm
    from uavnav.sim.scenarios import make_scenario

    sc = make_scenario(job["scenario"], **job["overrides"])
    policy = load_policy(job["model"], job["policy"], sc)[0]
    share = math.inf if job["share_range"] == "inf" else job["share_range"]
    t0 = time.perf_counter()
    eps = run_swarm_episodes(policy, sc, job["uavs"], share_range=share, mode=job["mode"], episodes=job["episodes"],
                             seed=job["seed"])
    result = {"job": {k: v for k, v in job.items() if k != "result"},
              "summary": summarize_swarm(eps, job["uavs"], share), "wall_s": round(time.perf_counter() - t0, 3)}
    write_json_atomic(path, result)
    return result


def _label(method: str, share: Any) -> str:
    return method if share is None else f"{method} R={share if share == 'inf' else f'{share:g}'}"


def _cell(s: dict) -> str:
    lo, hi = s["success_rate_ci"]
    return f"{s['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] / {s['collisions_mean']:.2f} / {s['uav_collisions_mean']:.2f}"


def render_swarm(exp: Any, train: list, evals: list, out: Path) -> str:
    """The figure (SR, obstacle and UAV collisions per UAV-episode against N, one row per setting), swarm.csv and
    the section's Markdown: a table per setting, cells SR [95% CI] / CN / UAV-CN per UAV-episode."""
    from uavnav.experiments import tables

    by: dict[str, dict[tuple, dict[int, dict]]] = defaultdict(lambda: defaultdict(dict))
    for job, res in evals:
        by[job["setting"]][(job["method"], job["share_range"])][job["uavs"]] = res["summary"]
    spec = exp.swarm
    ns = sorted(spec.uavs)
    body, rows = [], []
    for table in spec.scenarios:
        name, lines = table["name"], by.get(table["name"], {})
        body.append(f"**{name}** (`{table['scenario']}`{_overrides(table)}): SR [95% CI] / obstacle collisions / UAV "
                    "collisions, per UAV-episode\n")
        body.append("| method | " + " | ".join(f"N = {n}" for n in ns) + " |")
        body.append("| --- |" + " --- |" * len(ns))
        for (method, share), per_n in sorted(lines.items(), key=lambda kv: _order(kv[0])):
            body.append(f"| {_label(method, share)} | " + " | ".join(_cell(per_n[n]) if n in per_n else "-"
                                                                   for n in ns) + " |")
            rows += [{"setting": name, "method": method, "share_range": share, "uavs": n, "uav_episodes":
                      s["episodes"], "success_rate": s["success_rate"], "collisions_mean": s["collisions_mean"],
                      "uav_collisions_mean": s["uav_collisions_mean"], "timeouts": s["timeouts"]}
                     for n, s in sorted(per_n.items())]
        body.append("")
    tables.write_csv(out / "swarm.csv", rows)
    _figure(out / "swarm.png", by, [t["name"] for t in spec.scenarios], exp.title)
    return ("![swarm](results/swarm.png)\n\n" + "\n".join(body) + _notes(spec))


def _overrides(table: dict) -> str:
    o = table.get("overrides", {})
    return (", " + ", ".join(f"{k} = {v}" for k, v in o.items())) if o else ""


def _order(key: tuple) -> tuple:
    from uavnav.experiments.results import ORDER

    method, share = key
    rank = ORDER.index(method) if method in ORDER else (ORDER.index("track") if method == "track-shared" else 99)
    return rank, method, -1.0 if share is None else math.inf if share == "inf" else float(share)


def _notes(spec: Any) -> str:
    from uavnav.planners import PLANNERS

    missing = [p for p in spec.policies if p not in PLANNERS]
    text = (f"\n{spec.episodes} airspaces per cell (evaluation seed {spec.seed}, {spec.mode} mode), every UAV flying "
            "the method on its own mission; a cell's indicators are over all its UAV-episodes (N x airspaces). A "
            "UAV-UAV contact counts for both UAVs. Sharing (R = share range, metres) only changes what the "
            "policies that read shared echoes see; the others fly without it.\n")
    if missing:
        text += f"\nNot registered in this checkout, left out: {', '.join(missing)}.\n"
    return text


def _figure(path: Path, by: dict, settings: list[str], title: str) -> None:
    from uavnav.experiments.figures import COLOURS, _save, pyplot

    plt = pyplot()
    metrics = [("success_rate", "SR"), ("collisions_mean", "obstacle collisions per UAV-episode"),
               ("uav_collisions_mean", "UAV collisions per UAV-episode")]
    fig, axes = plt.subplots(len(settings), 3, figsize=(12, 3.3 * len(settings)), squeeze=False)
    for row, name in enumerate(settings):
        for col, (key, ylabel) in enumerate(metrics):
            ax = axes[row, col]
            for (method, share), per_n in sorted(by.get(name, {}).items(), key=lambda kv: _order(kv[0])):
                xs = sorted(per_n)
                ax.plot(xs, [per_n[n][key] for n in xs], marker="o", ms=3, lw=1.4, label=_label(method, share),
                        color=COLOURS.get(method, "#9467bd" if method == "track-shared" else None),
                        ls=LINESTYLES.get(share, "--"))
            ax.set_xscale("log", base=2)
            ax.set_xticks(sorted({n for per in by.get(name, {}).values() for n in per}) or [1])
            ax.get_xaxis().set_major_formatter(plt.matplotlib.ticker.ScalarFormatter())
            ax.set_xlabel("UAVs in the airspace")
            ax.set_ylabel(ylabel)
            ax.set_title(name, fontsize=9)
    axes[0, 2].legend(frameon=False, fontsize=7)
    fig.suptitle(title)
    _save(plt, fig, path)
