"""Figures and RESULTS.md sections from finished jobs (one renderer per experiment).

Every renderer gets the experiment, its (job, result) pairs and an output folder, writes its
figures/CSV there and returns the Markdown of its section. Sections live in RESULTS.md between
``<!-- BEGIN name -->`` and ``<!-- END name -->`` and are replaced in place on rerun.
"""

from __future__ import annotations

import csv
import math
import os
import platform
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.eval.stats import bootstrap_mean_ci, wilson_interval
from uavnav.experiments.spec import Experiment

PAPER_TABLE3 = {"layered-rqn": {"success_rate": 0.88, "collisions_mean": 0.1}}
"""What the paper's text states of Table 3 (the table itself did not survive extraction)."""
PAPER_FIG8_40 = {"layered-rqn": 0.8, "drqn": 0.6, "ddqn": 0.2}
"""Success rates the paper states at 40 m/frame (8x the UAV's speed), Fig. 8."""
PAPER_CONVERGENCE = {"layered-rqn": 4500, "drqn": 4000, "ddqn": 5000, "dpqn": 5000, "dqn": 5000}
"""Episodes to convergence stated in Section 4.2 (DQN/DPQN: 'around 4500-5000')."""
ORDER = ("layered-rqn", "layered-rqn-paper", "drqn", "drqn-paper", "ddqn", "ddqn-paper", "dpqn", "dpqn-paper",
         "dqn", "dqn-paper", "sb3-recurrent-ppo", "sb3-ppo", "sb3-qrdqn", "oracle", "vo", "track", "apf", "greedy")
COLOURS = {"layered-rqn": "#d62728", "layered-rqn-paper": "#ff9896", "drqn": "#1f77b4", "drqn-paper": "#aec7e8",
           "ddqn": "#2ca02c", "ddqn-paper": "#98df8a", "dpqn": "#9467bd", "dpqn-paper": "#c5b0d5",
           "dqn": "#8c564b", "dqn-paper": "#c49c94",
           "sb3-recurrent-ppo": "#ff7f0e", "sb3-ppo": "#ffbb78", "sb3-qrdqn": "#dbdb8d",
           "oracle": "#000000", "vo": "#7f7f7f", "track": "#e377c2", "apf": "#bcbd22", "greedy": "#17becf"}


def machine() -> str:
    """One line naming the machine the results came from."""
    return (f"{platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 10,
                         "axes.spines.top": False, "axes.spines.right": False})
    return plt


def _order(names) -> list[str]:
    return sorted(set(names), key=lambda n: (ORDER.index(n) if n in ORDER else 99, n))


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    """A training run's metrics.csv as a list of float rows."""
    p = Path(run_dir) / "metrics.csv"
    if not p.is_file():
        raise ValueError(f"{p} does not exist (training did not finish?)")
    return _rows(p)


def _rows(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _num(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (shorter windows at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def _mean_ci_rows(arr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and a 95% t-interval over axis 0 (seeds)."""
    m = arr.mean(axis=0)
    k = arr.shape[0]
    if k < 2:
        return m, m, m
    t = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776}.get(k, 1.96)
    h = t * arr.std(axis=0, ddof=1) / math.sqrt(k)
    return m, m - h, m + h


def _fmt(x: Any, nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def _ci(lo_hi) -> str:
    if lo_hi is None or lo_hi[0] is None:
        return ""
    return f" [{lo_hi[0]:.2f}, {lo_hi[1]:.2f}]"


# ----------------------------------------------------------------------------- training curves
def _curves(train: list[tuple[dict, dict]]) -> dict[str, list[dict]]:
    by: dict[str, list[dict]] = defaultdict(list)
    for job, _ in train:
        rows = read_metrics(job["dir"])
        by[job["algo"]].append({"seed": job["seed"], "rows": rows})
    return by


def render_fig5(exp: Experiment, train, evals, out: Path) -> str:
    plt = _plt()
    by = _curves(train)
    episodes = exp.train.episodes
    window = max(1, min(100, episodes // 10))
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    lines = ["| algorithm | seeds | final return (last 10%, mean [95% CI over seeds]) | best smoothed return |",
             "| --- | --- | --- | --- |"]
    csv_rows = []
    for algo in _order(by):
        runs = by[algo]
        n = min(len(r["rows"]) for r in runs)
        arr = np.stack([smooth([row["return"] for row in r["rows"][:n]], window) for r in runs])
        m, lo, hi = _mean_ci_rows(arr)
        if len(runs) < 3:          # a t-interval over 2 seeds is ~13 standard errors wide: show the range
            lo, hi = arr.min(axis=0), arr.max(axis=0)
        x = np.arange(1, n + 1)
        ax.plot(x, m, color=COLOURS.get(algo), label=algo, lw=1.6)
        ax.fill_between(x, lo, hi, color=COLOURS.get(algo), alpha=0.18, lw=0)
        tail = max(1, n // 10)
        finals = np.array([np.mean([row["return"] for row in r["rows"][n - tail:n]]) for r in runs])
        fm, flo, fhi = _mean_ci_rows(finals[:, None])
        lines.append(f"| {algo} | {len(runs)} | {fm[0]:.1f} [{flo[0]:.1f}, {fhi[0]:.1f}] | {m.max():.1f} |")
        for i in range(n):
            csv_rows.append({"algo": algo, "episode": i + 1, "mean": m[i], "lo": lo[i], "hi": hi[i]})
    ax.set_xlabel("episode")
    ax.set_ylabel(f"accumulated reward per episode (moving average of {window})")
    band = "95% CI" if len(exp.train.seeds) >= 3 else "range"
    ax.set_title(f"Fig. 5: convergence on '{exp.train.scenario}' (mean and {band} over {len(exp.train.seeds)} seeds)")
    ax.legend(frameon=False, ncol=3)
    fig.tight_layout()
    fig.savefig(out / "fig5.png")
    plt.close(fig)
    _write_csv(out / "fig5.csv", csv_rows)
    return ("![Fig. 5](results/fig5.png)\n\n" + "\n".join(lines) + "\n\nPaper: Layered-RQN converges at about "
            "4500 episodes to the highest accumulated reward; DRQN at about 4000; DDQN, DPQN and DQN at "
            "4500-5000 to lower rewards.\n")


def convergence_episode(returns: np.ndarray, window: int) -> int:
    """First episode whose smoothed return reaches 95% of the way from the start to the final plateau."""
    s = smooth(returns, window)
    n = len(s)
    final = s[-max(1, n // 10):].mean()
    start = s[: max(1, window)].mean()
    level = start + 0.95 * (final - start)
    hit = np.flatnonzero(s >= level) if final >= start else np.flatnonzero(s <= level)
    return int(hit[0]) + 1 if hit.size else n


def render_table2(exp: Experiment, train, evals, out: Path) -> str:
    by = _curves(train)
    window = max(1, min(100, exp.train.episodes // 10))
    lines = ["| algorithm | seeds | episodes to convergence (ours) | wall time to convergence, s | "
             "total training time, s | time per 1000 episodes, s | paper's convergence point |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    csv_rows = []
    for algo in _order(by):
        eps, walls, totals = [], [], []
        for r in by[algo]:
            rows = r["rows"]
            ret = np.array([row["return"] for row in rows])
            wall = np.array([row.get("wall_time", float("nan")) for row in rows])
            k = convergence_episode(ret, window)
            eps.append(k)
            walls.append(wall[k - 1])
            totals.append(wall[-1])
        per1000 = 1000 * np.mean(totals) / len(by[algo][0]["rows"])
        lines.append(f"| {algo} | {len(eps)} | {np.mean(eps):.0f} | {np.mean(walls):.0f} | {np.mean(totals):.0f} | "
                     f"{per1000:.0f} | {PAPER_CONVERGENCE.get(algo, '-')} |")
        csv_rows.append({"algo": algo, "episodes_to_convergence": np.mean(eps), "wall_to_convergence_s":
                         np.mean(walls), "total_s": np.mean(totals), "per_1000_episodes_s": per1000})
    _write_csv(out / "table2.csv", csv_rows)
    return ("\n".join(lines) + "\n\nAll runs of this table trained on the same machine in one `reproduce` "
            f"invocation ({exp.train.episodes} episodes each, jobs sharing the cores). Convergence point: the "
            "first episode whose moving-average return gets 95% of the way from its start to its final plateau "
            "(mean of the last 10% of episodes). Paper (Table 2): Layered-RQN needs more episodes than DRQN but "
            "less wall time, DDQN is the fastest.\n")


# ----------------------------------------------------------------------------- evaluations
def _group_evals(evals) -> dict[tuple, dict[str, list[dict]]]:
    """{setting: {method: [result per training seed (or one for planners)]}}."""
    out: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for job, res in evals:
        key = tuple(sorted(job["overrides"].items()))
        out[key][job["algo"]].append(res)
    return out


def _pooled(results: list[dict]) -> dict[str, Any]:
    """Indicators over all episodes of all seeds, with the per-seed spread of SR."""
    eps = [e for r in results for e in r["episodes"]]
    n = len(eps)
    succ = sum(bool(e["success"]) for e in eps)
    coll = np.array([e["collisions"] for e in eps], dtype=float)
    mut = np.array([e["mutations"] for e in eps], dtype=float)
    pl = np.array([e["path_length"] for e in eps if e["success"]], dtype=float)
    sr_seeds = [r["summary"]["success_rate"] for r in results]
    return {"episodes": n, "seeds": len(results), "success_rate": succ / n,
            "success_rate_ci": wilson_interval(succ, n),
            "collisions_total": int(coll.sum()), "collisions_mean": float(coll.mean()),
            "collisions_mean_ci": bootstrap_mean_ci(coll), "mutations_mean": float(mut.mean()),
            "path_length_mean": float(pl.mean()) if pl.size else float("nan"),
            "timeouts": int(sum(bool(e["timeout"]) for e in eps)),
            "sr_seed_min": min(sr_seeds), "sr_seed_max": max(sr_seeds)}


def render_table3(exp: Experiment, train, evals, out: Path) -> str:
    groups = _group_evals(evals)
    (setting, methods), = groups.items()
    rows = {m: _pooled(rs) for m, rs in methods.items()}
    oracle_sr = rows.get("oracle", {}).get("success_rate")
    lines = ["| method | seeds | episodes | SR [95% CI] | SR range over seeds | CN total | CN per episode [95% CI] "
             "| MN per episode | PL (successful), m | timeouts | gap to oracle (SR) | paper |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    csv_rows = []
    for m in _order(rows):
        r = rows[m]
        gap = "-" if oracle_sr is None or m == "oracle" else f"{oracle_sr - r['success_rate']:+.2f}"
        paper = PAPER_TABLE3.get(m)
        ptxt = f"SR {paper['success_rate']}, CN/ep {paper['collisions_mean']}" if paper else "-"
        rng_txt = "-" if r["seeds"] < 2 else f"{r['sr_seed_min']:.2f}-{r['sr_seed_max']:.2f}"
        lines.append(f"| {m} | {r['seeds']} | {r['episodes']} | "
                     f"{r['success_rate']:.2f}{_ci(r['success_rate_ci'])} | {rng_txt} | {r['collisions_total']} | "
                     f"{r['collisions_mean']:.2f}{_ci(r['collisions_mean_ci'])} | "
                     f"{r['mutations_mean']:.2f} | {_fmt(r['path_length_mean'], 0)} | {r['timeouts']} | "
                     f"{gap} | {ptxt} |")
        csv_rows.append({"method": m, **{k: v for k, v in r.items() if not k.endswith("_ci")}})
    _write_csv(out / "table3.csv", csv_rows)
    ev = exp.evaluate
    gallery = render_failures(methods, out)
    protocol = (f"\n\nProtocol: `{ev.scenario}`, {ev.mode} mode (collisions counted, the episode goes on; target "
                f"covered from frame 100), {ev.episodes} episodes per model and seed, evaluation seed {ev.seed}. "
                "Learned methods pool every training seed's episodes. Paper (Table 3): Layered-RQN SR 0.88 with "
                "0.1 collisions per episode; the other rows of the paper's table did not survive the text "
                "extraction.\n")
    if gallery:
        protocol += (f"\nFailure gallery (the worst episodes of {gallery[1]}, zoomed on the UAV around its first "
                     f"collision or its last frame): ![failures](results/{gallery[0].name})\n")
    return "\n".join(lines) + protocol + training_budget(train) + render_eval_curves(train, out / "table3_curve.png")


def training_budget(train) -> str:
    """One line: every learner's training episodes and frames per run (mean over its seeds)."""
    frames: dict[str, list[float]] = defaultdict(list)
    episodes: dict[str, int] = {}
    for job, res in train:
        rows = read_metrics(res.get("dir", job.get("dir", "")))
        if rows:
            frames[job["algo"]].append(sum(r["frames"] for r in rows))
            episodes[job["algo"]] = len(rows)
    if not frames:
        return ""
    parts = [f"{m} {episodes[m]} episodes, {np.mean(frames[m]) / 1e3:.0f}k frames" for m in _order(frames)]
    return ("\nTraining budget per run (frames: mean over its seeds; every learner, peers included, stops after the "
            "same number of training episodes): " + "; ".join(parts) + ".\n")


def read_evals(run_dir: str | Path) -> list[dict[str, float]]:
    """A training run's evals.csv (periodic evaluations during training) as float rows; [] if it has none."""
    p = Path(run_dir) / "evals.csv"
    return _rows(p) if p.is_file() else []


def first_reaching(rows: list[dict[str, float]], sr: float) -> dict[str, float] | None:
    """The first periodic evaluation with SR >= ``sr`` (its ``train_wall_time`` excludes evaluations); None if none."""
    return next((r for r in rows if r["success_rate"] >= sr), None)


def render_eval_curves(train, path: Path, mark: float = 0.8) -> str:
    """SR of the periodic evaluations during training against training wall time, one line per run."""
    runs: dict[str, list[tuple[int, list[dict]]]] = defaultdict(list)
    for job, res in train:
        rows = read_evals(res.get("dir", job.get("dir", "")))
        if rows:
            runs[job["algo"]].append((job["seed"], rows))
    if not runs:
        return ""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    lines = [f"| method | seed | wall time to SR >= {mark} (training only, s) | episodes then | SR of the last "
             "evaluation | evaluations |", "| --- | --- | --- | --- | --- | --- |"]
    for m in _order(runs):
        for i, (seed, rows) in enumerate(sorted(runs[m])):
            t = [r["train_wall_time"] / 60 for r in rows]
            ax.plot(t, [r["success_rate"] for r in rows], "o-", ms=3, color=COLOURS.get(m), alpha=0.85,
                    label=m if i == 0 else None)
            hit = first_reaching(rows, mark)
            when = "not reached | -" if hit is None else f"{hit['train_wall_time']:.0f} | {int(hit['episode'])}"
            lines.append(f"| {m} | {seed} | {when} | {rows[-1]['success_rate']:.2f} | {len(rows)} |")
    ax.axhline(mark, color="k", lw=0.8, ls="--")
    ax.set_xlabel("training wall time on this machine, evaluations excluded (min)")
    ax.set_ylabel("SR, Table 3 protocol")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return (f"\nDuring training (`train.eval_every`): every run was evaluated on the same protocol at fixed episode "
            f"counts; the evaluations choose nothing (the last model is the one reported above). Machine: {machine()}."
            f"\n\n![curves](results/{path.name})\n\n" + "\n".join(lines) + "\n")


def render_failures(methods: dict[str, list[dict]], out: Path, worst: int = 3) -> tuple[Path, str] | None:
    """Re-fly the worst episodes of the best-ranked learned method (else any) and draw them.

    Worst = not successful, most collisions first. For each: three frames, 4 and 1 frames before the
    first collision (or the last frame) and at it, with rangefinder rays; plus a GIF of the worst one.
    """
    import gymnasium as gym

    from uavnav.eval.policy import load_policy
    from uavnav.planners import make_planner
    from uavnav.sim.render import save_animation

    plt = _plt()
    names = [m for m in _order(methods) if m not in ("oracle", "vo", "apf")] or _order(methods)
    name = names[0]
    res = sorted(methods[name], key=lambda r: r["job"].get("train_seed") or 0)[0]
    bad = sorted([e for e in res["episodes"] if not e["success"]], key=lambda e: (-e["collisions"], e["episode"]))
    if not bad:
        return None
    job = res["job"]
    picked = bad[:worst]
    fig, axes = plt.subplots(len(picked), 3, figsize=(9, 3 * len(picked)), squeeze=False)
    worst_frames: list[np.ndarray] = []
    for row, e in enumerate(picked):
        env = gym.make("uavnav/Airspace-v0", scenario=job["scenario"], mode=job["mode"], render_mode="rgb_array",
                       show_rays=True, **job["overrides"])
        scen = env.unwrapped.scenario
        policy = (make_planner(job["policy"], scen, **job.get("planner_args", {})) if job["policy"]
                  else load_policy(job["model"], None, scen)[0])
        obs, _ = env.reset(seed=e["seed"])
        state = policy.reset_state(policy.initial_state(1), np.ones(1, bool))
        frames, hit = [env.render()], None
        centres = [env.unwrapped.snapshot()["uav_pos"]]
        for t in range(scen.max_frames(job["mode"])):
            a, state = policy.act(obs[None], state, explore=False, world=env.unwrapped.world)
            obs, _, te, tr, info = env.step(int(np.asarray(a).reshape(-1)[0]))
            frames.append(env.render())
            centres.append(env.unwrapped.snapshot()["uav_pos"])
            if info["collision"] and hit is None:
                hit = t + 1
            if te or tr or (hit is not None and t + 1 >= hit + 3):
                break
        k = hit if hit is not None else len(frames) - 1
        if row == 0:
            worst_frames = frames
        for col, f in enumerate((max(k - 4, 0), max(k - 1, 0), k)):
            cx, cy = int(centres[k][0]), int(scen.size - centres[k][1])     # zoom on the UAV at the event
            half = 90
            x0 = min(max(cx - half, 0), frames[f].shape[1] - 2 * half)
            y0 = min(max(cy - half, 0), frames[f].shape[0] - 2 * half)
            axes[row, col].imshow(frames[f][y0:y0 + 2 * half, x0:x0 + 2 * half], interpolation="nearest")
            axes[row, col].set_axis_off()
            axes[row, col].set_title(f"episode {e['episode']} (CN {e['collisions']}), frame {f}", fontsize=8)
    fig.suptitle(f"Failure gallery: {name}, worst episodes", fontsize=10)
    fig.tight_layout()
    path = out / "table3_failures.png"
    fig.savefig(path)
    plt.close(fig)
    save_animation(worst_frames, out / "table3_worst.gif", fps=10)
    return path, name


def render_fig7(exp: Experiment, train, evals, out: Path) -> str:
    plt = _plt()
    groups = _group_evals(evals)
    (_, methods), = groups.items()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    lines = ["| method | CN over the episodes (mean over seeds) | MN per episode |", "| --- | --- | --- |"]
    for m in _order(methods):
        curves = [np.cumsum([e["collisions"] for e in r["episodes"]]) for r in methods[m]]
        n = min(len(c) for c in curves)
        cm = np.mean([c[:n] for c in curves], axis=0)
        a1.plot(np.arange(1, n + 1), cm, color=COLOURS.get(m), label=m, lw=1.6)
        muts = [e["mutations"] for r in methods[m] for e in r["episodes"]]
        lines.append(f"| {m} | {cm[-1]:.1f} | {np.mean(muts):.2f} |")
    names = _order(methods)
    data = [[e["mutations"] for r in methods[m] for e in r["episodes"]] for m in names]
    a2.boxplot(data, showfliers=False)
    a2.set_xticks(range(1, len(names) + 1), names, rotation=30)
    a1.set_xlabel("episode")
    a1.set_ylabel("cumulative collisions (CN)")
    a1.set_title("Fig. 7(a): cumulative collisions")
    a1.legend(frameon=False, fontsize=8)
    a2.set_ylabel("mutations per episode (MN, turns > 45°)")
    a2.set_title("Fig. 7(b): mutation numbers")
    fig.tight_layout()
    fig.savefig(out / "fig7.png")
    plt.close(fig)
    return ("![Fig. 7](results/fig7.png)\n\n" + "\n".join(lines) + "\n\nPaper: Layered-RQN finishes 50 episodes "
            "with only 4 collisions; DDQN, DPQN and DQN show many sudden heading changes, DRQN and Layered-RQN are "
            "smoother.\n")


def render_fig6(exp: Experiment, train, evals, out: Path) -> str:
    plt = _plt()
    from uavnav.sim.render import speed_colour

    groups = _group_evals(evals)
    (_, methods), = groups.items()
    fig, ax = plt.subplots(figsize=(6.2, 6.2))
    first = None
    lines = ["| method | reached | collisions | mutations | path, m |", "| --- | --- | --- | --- | --- |"]
    for m in _order(methods):
        res = sorted(methods[m], key=lambda r: r["job"].get("train_seed") or 0)[0]
        rec = res["recordings"][0]
        first = first or rec
        tr = np.array(rec["trajectory"])
        ax.plot(tr[:, 0], tr[:, 1], color=COLOURS.get(m), lw=1.6, label=m)
        e = res["episodes"][0]
        lines.append(f"| {m} | {e['reached']} | {e['collisions']} | {e['mutations']} | {e['path_length']:.0f} |")
    if first is not None and "obstacles" in first:
        obs = np.array(first["obstacles"])                  # (T, M, 2)
        for j in range(obs.shape[1]):
            c = np.array(speed_colour(first["obstacle_speed"][j])) / 255
            ax.plot(obs[:, j, 0], obs[:, j, 1], color=c, lw=0.6, alpha=0.45)
            ax.scatter(obs[0, j, 0], obs[0, j, 1], color=c, s=14)
        tr = np.array(first["trajectory"])
        ax.scatter(*tr[0], marker="s", color="k", s=30, zorder=5, label="start")
        ax.scatter(*first["target_pos"], marker="*", color="g", s=120, zorder=5, label="target")
        if len(tr) > 100:
            ax.scatter(*tr[100], marker="x", color="k", s=30, zorder=5, label="target covered (frame 100)")
    ax.set_xlim(0, 500)
    ax.set_ylim(0, 500)
    ax.set_aspect("equal")
    ax.set_xlabel("x, m")
    ax.set_ylabel("y, m")
    ax.set_title("Fig. 6: one mixed episode flown by every method")
    ax.legend(frameon=False, fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "fig6.png")
    plt.close(fig)
    gif = _fig6_gif(exp, methods, out)
    return ("![Fig. 6](results/fig6.png)\n\n" + "\n".join(lines) + (f"\n\nAnimation: [{gif.name}](results/{gif.name})"
            if gif else "") + "\n\nObstacle tracks are coloured by speed (red 25, orange 15, yellow 5 m/frame).\n")


def _fig6_gif(exp: Experiment, methods: dict, out: Path) -> Path | None:
    """Render the Layered-RQN (else first learned, else first) episode as a GIF with the env's renderer."""
    import gymnasium as gym

    from uavnav.eval.policy import load_policy
    from uavnav.planners import make_planner
    from uavnav.sim.render import save_animation

    name = next((m for m in _order(methods) if m not in ("oracle", "vo", "track", "apf", "greedy")), _order(methods)[0])
    res = sorted(methods[name], key=lambda r: r["job"].get("train_seed") or 0)[0]
    job = res["job"]
    env = gym.make("uavnav/Airspace-v0", scenario=job["scenario"], mode=job["mode"], render_mode="rgb_array",
                   **job["overrides"])
    scen = env.unwrapped.scenario
    policy = (make_planner(job["policy"], scen, **job.get("planner_args", {})) if job["policy"]
              else load_policy(job["model"], None, scen)[0])
    obs, _ = env.reset(seed=res["episodes"][0]["seed"])
    state = policy.reset_state(policy.initial_state(1), np.ones(1, bool))
    frames = [env.render()]
    for _ in range(scen.max_frames(job["mode"])):
        a, state = policy.act(obs[None], state, explore=False, world=env.unwrapped.world)
        obs, _, te, tr, _ = env.step(int(np.asarray(a).reshape(-1)[0]))
        frames.append(env.render())
        if te or tr:
            break
    return save_animation(frames[::2], out / "fig6.gif", fps=15)


def render_fig8(exp: Experiment, train, evals, out: Path) -> str:
    plt = _plt()
    groups = _group_evals(evals)
    base = exp.evaluate
    speed_pts: dict[str, list] = defaultdict(list)
    dens_pts: dict[str, list] = defaultdict(list)
    for setting, methods in groups.items():
        s = dict(setting)
        for m, rs in methods.items():
            r = _pooled(rs)
            if "obstacle_speed" in s and "num_obstacles" not in s:
                speed_pts[m].append((s["obstacle_speed"], r))
            elif "num_obstacles" in s:
                dens_pts[m].append((s["num_obstacles"], r))
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    metrics = [("collisions_mean", "CN per episode"), ("path_length_mean", "PL of successful episodes, m"),
               ("success_rate", "SR")]
    for row, (pts, xlabel) in enumerate([(speed_pts, "obstacle speed, m/frame (12 obstacles)"),
                                         (dens_pts, "number of obstacles (25 m/frame)")]):
        for col, (key, ylabel) in enumerate(metrics):
            ax = axes[row, col]
            for m in _order(pts):
                xs = sorted(pts[m], key=lambda t: t[0])
                ax.plot([x for x, _ in xs], [r[key] for _, r in xs], marker="o", ms=3, color=COLOURS.get(m),
                        label=m, lw=1.4, ls="--" if m in ("oracle", "vo", "track", "apf", "greedy") else "-")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
    axes[0, 2].legend(frameon=False, fontsize=7)
    fig.suptitle(f"Fig. 8: trained on '{exp.train.scenario if exp.train else '-'}', tested on denser and faster "
                 "airspace (dashed: planners)")
    fig.tight_layout()
    fig.savefig(out / "fig8.png")
    plt.close(fig)
    lines = ["| method | SR at 40 m/frame [95% CI] | CN per episode at 40 m/frame | SR at 30 obstacles "
             "| paper SR at 40 m/frame |",
             "| --- | --- | --- | --- | --- |"]
    csv_rows = []
    for m in _order(set(speed_pts) | set(dens_pts)):
        fast = dict(speed_pts.get(m, [])).get(40.0)
        dense = dict(dens_pts.get(m, [])).get(30)
        lines.append(f"| {m} | {_fmt(fast and fast['success_rate'])}{_ci(fast and fast['success_rate_ci'])} | "
                     f"{_fmt(fast and fast['collisions_mean'])} | {_fmt(dense and dense['success_rate'])} | "
                     f"{PAPER_FIG8_40.get(m, '-')} |")
        for x, r in speed_pts.get(m, []):
            csv_rows.append({"method": m, "sweep": "speed", "x": x, **{k: r[k] for k, _ in metrics}})
        for x, r in dens_pts.get(m, []):
            csv_rows.append({"method": m, "sweep": "obstacles", "x": x, **{k: r[k] for k, _ in metrics}})
    _write_csv(out / "fig8.csv", csv_rows)
    return ("![Fig. 8](results/fig8.png)\n\n" + "\n".join(lines) + f"\n\n{base.episodes} episodes per point and "
            "training seed, validation mode. Paper: at 40 m/frame Layered-RQN succeeds in nearly 80% of episodes, "
            "DRQN 60%, DDQN 20%.\n")


def render_smoke(exp: Experiment, train, evals, out: Path) -> str:
    lines = ["| job | result |", "| --- | --- |"]
    for job, _ in train:
        rows = read_metrics(job["dir"])
        lines.append(f"| {job['label']} | {len(rows)} episodes, last return {rows[-1]['return']:.1f} |")
    for job, res in evals:
        s = res["summary"]
        lines.append(f"| {job['label']} | SR {s['success_rate']:.2f}, CN/ep {s['collisions_mean']:.2f} |")
    _write_csv(out / "smoke.csv", [{"label": j["label"], **({"success_rate": r["summary"]["success_rate"]}
                                                           if j["kind"] == "eval" else {})}
                                   for j, r in list(train) + list(evals)])
    return "\n".join(lines) + "\n"


RENDERERS = {"fig5": render_fig5, "table2": render_table2, "fig6": render_fig6, "fig7": render_fig7,
             "table3": render_table3, "fig8": render_fig8, "smoke": render_smoke}


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def update_results_md(path: Path, name: str, title: str, body: str, command: str) -> None:
    """Replace (or append) the section ``name`` of RESULTS.md."""
    head = "# Results\n\nEvery section below is regenerated by the command it names; numbers are what that command " \
           "printed on the machine it names.\n"
    text = path.read_text() if path.is_file() else head
    stamp = time.strftime("%Y-%m-%d")
    section = (f"<!-- BEGIN {name} -->\n## {title or name}\n\n`{command}` — {stamp}, {machine()}\n\n{body}"
               f"<!-- END {name} -->\n")
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    if begin in text and end in text:
        i, j = text.index(begin), text.index(end) + len(end)
        text = text[:i] + section.rstrip("\n") + text[j:]
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
