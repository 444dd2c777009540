"""Figures and RESULTS.md sections from finished jobs (one renderer per experiment).

Every renderer gets the experiment, its (job, result) pairs and an output folder, writes its
figures/CSV there and returns the Markdown of its section. Sections live in RESULTS.md between
``<!-- BEGIN name -->`` and ``<!-- END name -->`` and are replaced in place on rerun.

The renderers put together what the other modules do: :mod:`~uavnav.experiments.results` reads and pools
the results, :mod:`~uavnav.experiments.figures` draws, :mod:`~uavnav.experiments.tables` writes Markdown and
CSV, and :func:`uavnav.eval.runner.fly_rendered` re-flies the episodes that figures show frame by frame.
"""

from __future__ import annotations

import json
from collections import defaultdict, deque
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.eval.stats import mean_t_interval
from uavnav.experiments import figures, tables
from uavnav.experiments.figures import COLOURS
from uavnav.experiments.jobs import FLOWN_KEPT
from uavnav.experiments.results import (
    ORDER,
    convergence_episode,
    curves,
    first_reaching,
    first_seed,
    group_evals,
    order,
    pooled,
    read_evals,
    read_metrics,
    showcase,
    smooth,
    sweeps,
)
from uavnav.experiments.spec import Experiment
from uavnav.experiments.swarm import render_swarm
from uavnav.experiments.tables import PAPER_CONVERGENCE, PAPER_FIG8_40, PAPER_TABLE3, machine, update_results_md

__all__ = ["RENDERERS", "render_fig5", "render_table2", "render_table3", "render_fig6", "render_fig7",
           "render_fig8", "render_smoke", "render_swarm", "render_eval_curves", "render_failures", "fly_failures",
           "figure_jobs", "figure_job", "finish_figure", "training_budget",
           "update_results_md", "convergence_episode", "smooth", "read_metrics", "read_evals", "first_reaching",
           "machine", "ORDER", "COLOURS", "PAPER_TABLE3", "PAPER_FIG8_40", "PAPER_CONVERGENCE"]


def _window(episodes: int) -> int:
    return max(1, min(100, episodes // 10))


# ----------------------------------------------------------------------------- training curves
def render_fig5(exp: Experiment, train, evals, out: Path) -> str:
    by = curves(train)
    window = _window(exp.train.episodes)
    lines = ["| algorithm | seeds | final return (last 10%, mean [95% CI over seeds]) | best smoothed return |",
             "| --- | --- | --- | --- |"]
    bands, csv_rows = {}, []
    for algo in order(by):
        runs = by[algo]
        n = min(len(r["rows"]) for r in runs)
        arr = np.stack([smooth([row["return"] for row in r["rows"][:n]], window) for r in runs])
        m, lo, hi = mean_t_interval(arr)
        if len(runs) < 3:          # a t-interval over 2 seeds is ~13 standard errors wide: show the range
            lo, hi = arr.min(axis=0), arr.max(axis=0)
        bands[algo] = (m, lo, hi)
        tail = max(1, n // 10)
        finals = np.array([np.mean([row["return"] for row in r["rows"][n - tail:n]]) for r in runs])
        fm, flo, fhi = mean_t_interval(finals[:, None])
        lines.append(f"| {algo} | {len(runs)} | {fm[0]:.1f} [{flo[0]:.1f}, {fhi[0]:.1f}] | {m.max():.1f} |")
        csv_rows += [{"algo": algo, "episode": i + 1, "mean": m[i], "lo": lo[i], "hi": hi[i]} for i in range(n)]
    band = "95% CI" if len(exp.train.seeds) >= 3 else "range"
    figures.fig5(out / "fig5.png", bands, window, f"Fig. 5: convergence on '{exp.train.scenario}' (mean and "
                 f"{band} over {len(exp.train.seeds)} seeds)")
    tables.write_csv(out / "fig5.csv", csv_rows)
    return ("![Fig. 5](results/fig5.png)\n\n" + "\n".join(lines) + "\n\nPaper: Layered-RQN converges at about "
            "4500 episodes to the highest accumulated reward; DRQN at about 4000; DDQN, DPQN and DQN at "
            "4500-5000 to lower rewards.\n")


def render_table2(exp: Experiment, train, evals, out: Path) -> str:
    by = curves(train)
    window = _window(exp.train.episodes)
    lines = ["| algorithm | seeds | episodes to convergence (ours) | wall time to convergence, s | "
             "total training time, s | time per 1000 episodes, s | paper's convergence point |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    csv_rows = []
    for algo in order(by):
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
    tables.write_csv(out / "table2.csv", csv_rows)
    return ("\n".join(lines) + "\n\nAll runs of this table trained on the same machine in one `reproduce` "
            f"invocation ({exp.train.episodes} episodes each, jobs sharing the cores). Convergence point: the "
            "first episode whose moving-average return gets 95% of the way from its start to its final plateau "
            "(mean of the last 10% of episodes). Paper (Table 2): Layered-RQN needs more episodes than DRQN but "
            "less wall time, DDQN is the fastest.\n")


# ----------------------------------------------------------------------------- evaluations
def render_table3(exp: Experiment, train, evals, out: Path, drawn: dict[str, Any] | None = None) -> str:
    """Table 3's section; ``drawn``: what :func:`figure_jobs`' jobs drew already ({"failures": the failure
    gallery's (path, method) or None}), else the gallery is drawn here."""
    (setting, methods), = group_evals(evals).items()
    rows = {m: pooled(rs) for m, rs in methods.items()}
    oracle_sr = rows.get("oracle", {}).get("success_rate")
    lines = ["| method | seeds | episodes | SR [95% CI] | SR range over seeds | CN total | CN per episode [95% CI] "
             "| MN per episode | PL (successful), m | timeouts | gap to oracle (SR) | paper |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [tables.table3_row(m, rows[m], oracle_sr) for m in order(rows)]
    tables.write_csv(out / "table3.csv", [{"method": m, **{k: v for k, v in rows[m].items() if not k.endswith("_ci")}}
                                          for m in order(rows)])
    ev = exp.evaluate
    gallery = drawn["failures"] if drawn and "failures" in drawn else render_failures(methods, out)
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
    return tables.training_budget(frames, episodes)


def render_eval_curves(train, path: Path, mark: float = 0.8) -> str:
    """SR of the periodic evaluations during training against training wall time, one line per run."""
    runs: dict[str, list[tuple[int, list[dict]]]] = defaultdict(list)
    for job, res in train:
        rows = read_evals(res.get("dir", job.get("dir", "")))
        if rows:
            runs[job["algo"]].append((job["seed"], rows))
    if not runs:
        return ""
    figures.eval_curves(path, runs, mark)
    lines = [f"| method | seed | wall time to SR >= {mark} (training only, s) | episodes then | SR of the last "
             "evaluation | evaluations |", "| --- | --- | --- | --- | --- | --- |"]
    for m in order(runs):
        for seed, rows in sorted(runs[m]):
            hit = first_reaching(rows, mark)
            when = "not reached | -" if hit is None else f"{hit['train_wall_time']:.0f} | {int(hit['episode'])}"
            lines.append(f"| {m} | {seed} | {when} | {rows[-1]['success_rate']:.2f} | {len(rows)} |")
    return (f"\nDuring training (`train.eval_every`): every run was evaluated on the same protocol at fixed episode "
            f"counts; the evaluations choose nothing (the last model is the one reported above). Machine: {machine()}."
            f"\n\n![curves](results/{path.name})\n\n" + "\n".join(lines) + "\n")


def _refly(res: dict, seed: int, stop_after_hit: int | None = None, draw_from: int = 0, keep_last: int = 0) -> dict:
    """Re-fly episode ``seed`` of an evaluation result's job (with the headings the result kept, ``flown``, where it
    has them; else with the job's policy), drawn with its rangefinder rays: {"frames" (None
    before ``draw_from``), "centres" (the UAV's, per frame), "hit" (the first collision's frame, or None), "size"
    (the airspace's), "sketches" ({frame: a call that draws it (the env's ``sketch``)} for the last ``keep_last``
    frames)}. ``stop_after_hit``: stop that many frames after the first collision."""
    from uavnav.eval.policy import Recorded
    from uavnav.eval.runner import fly_rendered, rendered_env

    job = res["job"]
    env = rendered_env(job["scenario"], job["mode"], show_rays=True, **job["overrides"])
    scen = env.unwrapped.scenario
    flown = {e["seed"]: e["actions"] for e in res.get("flown", ())}     # a result written before it kept them:
    policy = Recorded(flown[seed]) if seed in flown else _policy_of(job, scen)     # the policy flies it again
    frames, centres, hit = [], [], None
    kept: deque = deque(maxlen=keep_last)
    for t, step in enumerate(fly_rendered(env, policy, seed, draw_from=draw_from)):
        frames.append(step.image)
        centres.append(env.unwrapped.snapshot()["uav_pos"])
        if keep_last:
            kept.append((t, env.unwrapped.sketch()))
        if step.info.get("collision") and hit is None:
            hit = t
        if stop_after_hit is not None and hit is not None and t >= hit + stop_after_hit:
            break
    return {"frames": frames, "centres": centres, "hit": hit, "size": scen.size, "sketches": dict(kept)}


_POLICIES: dict[str, Any] = {}


def _policy_of(job: dict, scen: Any) -> Any:
    """The job's policy, loaded once per figure run (the gallery re-flies one model several times)."""
    from uavnav.experiments.jobs import job_policy

    key = json.dumps(job, sort_keys=True, default=str)
    if key not in _POLICIES:
        _POLICIES.clear()
        _POLICIES[key] = job_policy(job, scen)
    return _POLICIES[key]


def render_failures(methods: dict[str, list[dict]], out: Path, worst: int = FLOWN_KEPT) -> tuple[Path, str] | None:
    """Re-fly the worst episodes of the best-ranked learned method (else a planner on the sensors, else any) and
    draw them (:func:`fly_failures`); (the gallery's path, the method), or None where no episode failed."""
    name = showcase(methods)
    flown = fly_failures(name, first_seed(methods[name]), out, worst)
    if flown is None:
        return None
    figures.draw_tiles(out / GALLERY, *flown)
    return out / GALLERY, name


GALLERY = "table3_failures.png"
"""The failure gallery's file name (and ``table3_worst.gif``, the worst episode's animation)."""


def fly_failures(name: str, res: dict, out: Path, worst: int = FLOWN_KEPT) -> tuple[list, str] | None:
    """Re-fly the worst episodes of evaluation result ``res`` (method ``name``), write the worst one's GIF into
    ``out`` and return the gallery's tiles and title (:func:`uavnav.experiments.figures.draw_tiles` draws them),
    or None where no episode failed.

    Worst = not successful, most collisions first. For each: three frames, 4 and 1 frames before the
    first collision (or the last frame) and at it, with rangefinder rays; plus a GIF of the worst one.
    """
    from uavnav.eval.metrics import worst_failures
    from uavnav.sim.render import save_animation

    bad = worst_failures(res["episodes"], worst)
    if not bad:
        return None
    panels = []
    after = 3                                     # frames flown after the first collision
    for i, e in enumerate(bad):                   # the first is drawn whole (the GIF); of the others, the panels
        flown = _refly(res, e["seed"], stop_after_hit=after, draw_from=0 if i == 0 else 10**9,
                       keep_last=0 if i == 0 else after + max(figures.GALLERY_OFFSETS) + 1)
        event = flown["hit"] if flown["hit"] is not None else len(flown["frames"]) - 1
        for f in sorted({max(event - o, 0) for o in figures.GALLERY_OFFSETS}):
            if flown["frames"][f] is None:        # within the last frames kept: the event is at most `after` back
                flown["frames"][f] = flown["sketches"][f]()
        panels.append(dict(flown, episode=e, event=event))
    save_animation(panels[0]["frames"], out / "table3_worst.gif", fps=10)
    return figures.gallery_tiles(panels), f"Failure gallery: {name}, worst episodes"


def figure_jobs(exp: Experiment, evals: list[dict], out: Path) -> list[tuple[dict, list[int]]]:
    """The figures of ``exp`` that a pool worker can fly beside its other evaluations, as jobs (kind "figure", run
    by :func:`figure_job`, finished by :func:`finish_figure`), each with the indices in ``evals`` of the evaluation
    jobs it reads: Table 3's failure gallery (the evaluation :func:`render_failures` would re-fly); none for the
    other experiments."""
    if exp.name != "table3":
        return []
    settings = group_evals((j, {"job": j}) for j in evals)      # as render_table3 groups their results
    if len(settings) != 1:
        return []
    (_, methods), = settings.items()
    name = showcase(methods)
    chosen = first_seed(methods[name])["job"]
    i = next(k for k, j in enumerate(evals) if j is chosen)
    return [({"kind": "figure", "figure": "failures", "eval": chosen["result"], "method": name, "out": str(out),
              "label": f"failure gallery of {name}"}, [i])]


def figure_job(job: dict) -> dict[str, Any]:
    """A :func:`figure_jobs` job's work in a pool worker (the re-flights, the GIF): {"figure", "method", "path"
    (None: nothing to draw), "tiles", "title"} for :func:`finish_figure`."""
    if job["figure"] != "failures":
        raise ValueError(f"figure={job['figure']!r} is not allowed; choose failures")
    res = json.loads(Path(job["eval"]).read_text())
    flown = fly_failures(job["method"], res, Path(job["out"]))
    out = {"figure": "failures", "method": job["method"], "path": None}
    if flown is not None:
        out.update(path=str(Path(job["out"]) / GALLERY), tiles=flown[0], title=flown[1])
    return out


def finish_figure(res: dict[str, Any]) -> tuple[Path, str] | None:
    """Draw what a figure job returned (in the process that runs the report): the
    figure's (path, method) as the renderer takes it (``drawn``), or None where there was nothing to draw."""
    if res["path"] is None:
        return None
    figures.draw_tiles(Path(res["path"]), res["tiles"], res["title"])
    return Path(res["path"]), res["method"]


def render_fig7(exp: Experiment, train, evals, out: Path) -> str:
    (_, methods), = group_evals(evals).items()
    lines = ["| method | CN over the episodes (mean over seeds) | MN per episode |", "| --- | --- | --- |"]
    cumulative, mutations = {}, {}
    for m in order(methods):
        cs = [np.cumsum([e["collisions"] for e in r["episodes"]]) for r in methods[m]]
        n = min(len(c) for c in cs)
        cumulative[m] = np.mean([c[:n] for c in cs], axis=0)
        mutations[m] = [e["mutations"] for r in methods[m] for e in r["episodes"]]
        lines.append(f"| {m} | {cumulative[m][-1]:.1f} | {np.mean(mutations[m]):.2f} |")
    figures.fig7(out / "fig7.png", cumulative, mutations)
    return ("![Fig. 7](results/fig7.png)\n\n" + "\n".join(lines) + "\n\nPaper: Layered-RQN finishes 50 episodes "
            "with only 4 collisions; DDQN, DPQN and DQN show many sudden heading changes, DRQN and Layered-RQN are "
            "smoother.\n")


def render_fig6(exp: Experiment, train, evals, out: Path) -> str:
    (_, methods), = group_evals(evals).items()
    first = None
    trajectories = {}
    lines = ["| method | reached | collisions | mutations | path, m |", "| --- | --- | --- | --- | --- |"]
    for m in order(methods):
        res = first_seed(methods[m])
        rec = res["recordings"][0]
        first = first or rec
        trajectories[m] = np.array(rec["trajectory"])
        e = res["episodes"][0]
        lines.append(f"| {m} | {e['reached']} | {e['collisions']} | {e['mutations']} | {e['path_length']:.0f} |")
    figures.fig6(out / "fig6.png", trajectories, first)
    gif = _fig6_gif(methods, out)
    return ("![Fig. 6](results/fig6.png)\n\n" + "\n".join(lines) + (f"\n\nAnimation: [{gif.name}](results/{gif.name})"
            if gif else "") + "\n\nObstacle tracks are coloured by speed (red 25, orange 15, yellow 5 m/frame).\n")


def _fig6_gif(methods: dict, out: Path) -> Path | None:
    """Render the Layered-RQN (else first learned, else a planner on the sensors) episode as a GIF."""
    from uavnav.sim.render import save_animation

    res = first_seed(methods[showcase(methods)])
    frames = _refly(res, res["episodes"][0]["seed"])["frames"]
    return save_animation(frames[::2], out / "fig6.gif", fps=15)


def render_fig8(exp: Experiment, train, evals, out: Path) -> str:
    speed_pts, dens_pts = sweeps(group_evals(evals))
    metrics = [("collisions_mean", "CN per episode"), ("path_length_mean", "PL of successful episodes, m"),
               ("success_rate", "SR")]
    figures.fig8(out / "fig8.png", [(speed_pts, "obstacle speed, m/frame (12 obstacles)"),
                                    (dens_pts, "number of obstacles (25 m/frame)")], metrics,
                 f"Fig. 8: trained on '{exp.train.scenario if exp.train else '-'}', tested on denser and faster "
                 "airspace (dashed: planners)")
    lines = ["| method | SR at 40 m/frame [95% CI] | CN per episode at 40 m/frame | SR at 30 obstacles "
             "| paper SR at 40 m/frame |",
             "| --- | --- | --- | --- | --- |"]
    csv_rows = []
    for m in order(set(speed_pts) | set(dens_pts)):
        lines.append(tables.fig8_row(m, dict(speed_pts.get(m, [])).get(40.0), dict(dens_pts.get(m, [])).get(30)))
        for sweep, pts in (("speed", speed_pts), ("obstacles", dens_pts)):
            csv_rows += [{"method": m, "sweep": sweep, "x": x, **{k: r[k] for k, _ in metrics}}
                         for x, r in pts.get(m, [])]
    tables.write_csv(out / "fig8.csv", csv_rows)
    return ("![Fig. 8](results/fig8.png)\n\n" + "\n".join(lines) + f"\n\n{exp.evaluate.episodes} episodes per point "
            "and training seed, validation mode. Paper: at 40 m/frame Layered-RQN succeeds in nearly 80% of "
            "episodes, DRQN 60%, DDQN 20%.\n" + training_budget(train))


def render_smoke(exp: Experiment, train, evals, out: Path) -> str:
    lines = ["| job | result |", "| --- | --- |"]
    for job, _ in train:
        rows = read_metrics(job["dir"])
        lines.append(f"| {job['label']} | {len(rows)} episodes, last return {rows[-1]['return']:.1f} |")
    for job, res in evals:
        s = res["summary"]
        lines.append(f"| {job['label']} | SR {s['success_rate']:.2f}, CN/ep {s['collisions_mean']:.2f} |")
    tables.write_csv(out / "smoke.csv", [{"label": j["label"], **({"success_rate": r["summary"]["success_rate"]}
                                                                 if j["kind"] == "eval" else {})}
                                         for j, r in list(train) + list(evals)])
    return "\n".join(lines) + "\n"


RENDERERS = {"fig5": render_fig5, "table2": render_table2, "fig6": render_fig6, "fig7": render_fig7,
             "table3": render_table3, "fig8": render_fig8, "smoke": render_smoke, "swarm": render_swarm}
