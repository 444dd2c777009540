"""The library face of uavnav: what each ``uavnav`` command does, as functions that return dicts.

    from uavnav import api
    summary = api.train("layered-rqn", "convergence", episodes=200, out="runs/x")    # uavnav train --json
    summary = api.evaluate(model="runs/x/model", scenario="mixed", episodes=150)    # uavnav evaluate --json
    episode = api.fly_episode("greedy", "mixed", seed=1_000_000)                      # one episode's indicators
    m = api.render_episode("run.gif", policy="vo", scenario="mixed")                  # uavnav render --json
    summary = api.export("runs/x/model", "policy.onnx")                               # uavnav export --json
    summary = api.reproduce("smoke", quick=True)                                       # uavnav reproduce --json

Every function returns one JSON-able dict: what the command's ``--json`` prints. The names are the same
everywhere: ``algo`` (a name of :mod:`uavnav.agents.registry`), ``scenario`` (a name, a TOML file or a
Scenario), ``model`` (a model directory, or a run directory holding ``model/``), ``policy`` (a planner name),
``onnx`` (an exported file), ``out`` (what is written), ``seed``, ``episodes``, and the scenario overrides by
their scenario field names: ``num_obstacles``, ``obstacle_speed`` (the command line's ``--obstacles`` and
``--speed``) and any other field as a keyword argument (an unknown one is a ValueError naming the allowed keys).

Objects that act (the Policy protocol of :mod:`uavnav.planners.base`) are not dicts and do not come from here:
:func:`uavnav.agents.load` (a trained model), :func:`uavnav.agents.make_agent` (a fresh one),
:func:`uavnav.planners.make_planner` (a planner) and :class:`uavnav.deploy.policy.OnnxPolicy` (an exported file);
:func:`fly_episode` flies any of them.

The command line (:mod:`uavnav.cli`) is argument parsing, these functions and printing. Layers, lowest first:
sim < envs < agents, planners < eval, deploy < experiments < api < cli (``tests/test_layers.py``); this module
may import any of the others but :mod:`uavnav.cli`, and nothing below it imports it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uavnav.deploy import OPSET

__all__ = ["train", "evaluate", "fly_episode", "render_episode", "export", "reproduce"]


def train(algo: str, scenario: str, episodes: int, out: str | Path, *, seed: int = 0, config: str | None = None,
          resume: bool = False, num_envs: int | None = None, checkpoint_every: int = 100, eval_every: int = 0,
          eval_episodes: int = 150, eval_seed: int = 0, tensorboard: bool = False,
          progress: bool = True, uavs: int | None = None, share_range: float | None = None,
          learner: str = "auto") -> dict[str, Any]:
    """Train ``algo`` (ours or an SB3 peer) on ``scenario`` until ``episodes`` episodes have ended; the summary
    that ``uavnav train --json`` prints (``interrupted``: Ctrl-C stopped it after a checkpoint).

    Writes ``out/metrics.csv``, ``out/config.toml`` and ``out/model/``; ``resume`` continues ``out/model/``.
    ``config``: a TOML file of hyper-parameters (None: the algorithm's defaults). ``num_envs``: parallel envs
    (None: 16; a peer: its config's). ``eval_every`` K > 0: every K episodes and at the end, ``eval_episodes``
    validation episodes (seed ``eval_seed``) of the training scenario, a row each of ``out/evals.csv``. Runs
    :func:`uavnav.agents.launch.train`, the one training entry point. ``uavs`` N: train in the swarm, every UAV of
    respawning airspaces of N UAVs a row of the batch (``share_range``, metres or inf: sharing their echoes); the
    periodic evaluations still fly the single-UAV protocol. ``learner`` (ours): where the gradient steps run,
    "inline", "process" (a learner process beside the loop) or "auto" (:mod:`uavnav.agents.learner`; the same run
    bit for bit).
    """
    from uavnav.agents.launch import train as launch_train
    from uavnav.eval.evaluation import periodic_evaluation

    evaluate_fn = periodic_evaluation(scenario, eval_episodes, eval_seed) if eval_every else None
    return launch_train(algo, scenario, episodes, out, seed=seed, config=config, resume=resume, num_envs=num_envs,
                        checkpoint_every=checkpoint_every, eval_every=eval_every, evaluate=evaluate_fn,
                        tensorboard=tensorboard, progress=progress, uavs=uavs, share_range=share_range,
                        learner=learner)


def evaluate(model: str | Path | None = None, policy: str | None = None, scenario: str = "mixed", *,
             onnx: str | Path | None = None, mode: str = "validation", num_obstacles: int | None = None,
             obstacle_speed: float | None = None, episodes: int = 150, seed: int = 0, num_envs: int | None = None,
             choice: str = "packed", csv: str | Path | None = None, uavs: int | None = None,
             share_range: float | None = None, fuse_echoes: bool = False, **overrides: Any) -> dict[str, Any]:
    """The paper's indicators (SR, CN, MN, PL with 95% CIs, ...) of one evaluation: the summary that
    ``uavnav evaluate --json`` prints.

    Exactly one of ``model`` (a model directory), ``policy`` (a planner name) and ``onnx`` (an exported file).
    ``num_obstacles``, ``obstacle_speed`` and ``overrides`` (other scenario fields) override the scenario.
    ``seed``: the evaluation seed (episode k is reset with ``1_000_000 + 10_000 * seed + k``). ``choice``
    (Layered-RQN models): ``packed``, ``avoid`` or ``acquire``. ``csv``: also write one row per episode there
    (the summary's ``csv`` names it). The per-episode dicts: :func:`uavnav.eval.evaluation.evaluate`.
    ``uavs``: airspaces of that many UAVs, one result per UAV-episode (adds ``uavs``, ``share_range``,
    ``uav_collisions_total``, ``uav_collisions_mean``); ``share_range`` (metres or inf): the UAVs share their
    echoes (docs/swarm.md); ``fuse_echoes``: a model's ``track`` front end fuses them even if it was trained alone.
    """
    from uavnav.eval.evaluation import evaluate as _evaluate
    from uavnav.eval.evaluation import write_csv

    summary, eps = _evaluate(None if model is None else str(model), policy, scenario, mode=mode,
                             num_obstacles=num_obstacles, obstacle_speed=obstacle_speed, episodes=episodes,
                             seed=seed, num_envs=num_envs, choice=choice, onnx=None if onnx is None else str(onnx),
                             uavs=uavs, share_range=share_range, fuse_echoes=fuse_echoes, **overrides)
    if csv:
        write_csv(csv, eps)
        summary["csv"] = str(csv)
    return summary


def _resolve_policy(policy: Any, scenario: Any) -> tuple[Any, str]:
    """(policy object, name): a Policy as given, a model directory, an exported .onnx file, or a planner name."""
    from uavnav.eval.policy import load_policy

    if not isinstance(policy, (str, Path)):
        return policy, str(getattr(policy, "name", type(policy).__name__))
    if Path(policy).is_dir():
        pol, name, _ = load_policy(str(policy), None, scenario)
    elif str(policy).endswith(".onnx"):
        pol, name, _ = load_policy(None, None, scenario, onnx=str(policy))
    else:
        pol, name, _ = load_policy(None, str(policy), scenario)
    return pol, name


def fly_episode(policy: Any, scenario: str = "mixed", seed: int = 0, *, mode: str = "validation",
                num_obstacles: int | None = None, obstacle_speed: float | None = None, record: bool = True,
                snapshots: bool = False, **overrides: Any) -> dict[str, Any]:
    """One episode of ``policy`` on ``scenario`` from reset seed ``seed`` (evaluation episodes use seeds from
    1_000_000 on), flown by :func:`uavnav.eval.runner.run_episodes`; its dict (indicators, ``timeout``,
    ``out_of_bounds``; ``record``: ``trajectory``, ``actions``, ``target_pos``; ``snapshots``: the world's
    snapshots) plus ``policy`` (its name). Arrays stay numpy arrays (``record=False`` leaves only JSON-able values).

    ``policy``: a Policy object, a model directory, an exported ``.onnx`` file or a planner name.
    ``num_obstacles``, ``obstacle_speed`` and ``overrides`` (other scenario fields) override the scenario.
    """
    from uavnav.eval.evaluation import scenario_overrides
    from uavnav.eval.runner import run_episodes
    from uavnav.sim.scenarios import make_scenario

    overrides = scenario_overrides(num_obstacles, obstacle_speed, **overrides)
    scen = make_scenario(scenario, **overrides)
    pol, name = _resolve_policy(policy, scen)
    (episode,) = run_episodes(pol, scenario, mode=mode, seeds=[seed], record=record, snapshots=snapshots,
                              **overrides)
    return dict(episode, policy=name)


def render_episode(out: str | Path = "run.gif", *, model: str | Path | None = None, policy: str | None = None,
                   scenario: str = "mixed", mode: str = "validation", seed: int = 0,
                   num_obstacles: int | None = None, obstacle_speed: float | None = None, fps: int = 20,
                   rays: bool = True, uavs: int | None = None, share_range: float | None = None,
                   **overrides: Any) -> dict[str, Any]:
    """Fly one episode (the single env, reset seed ``seed``) with a planner (``policy``, default greedy) or a
    trained ``model`` and write it to ``out`` as an animation (GIF, or MP4 with ffmpeg); the episode's
    indicators, what ``uavnav render --json`` prints. ``num_obstacles``, ``obstacle_speed`` and ``overrides``
    (other scenario fields) override the scenario. ``uavs``: an airspace of that many UAVs (reset seed ``seed``),
    every UAV's trail in its own colour (``share_range``: they share their echoes); the indicators are then
    ``uav_metrics`` (one dict per UAV) and their totals."""
    from uavnav.eval.evaluation import scenario_overrides
    from uavnav.eval.policy import load_policy
    from uavnav.eval.runner import fly_rendered, rendered_env
    from uavnav.sim.render import save_animation

    if share_range is not None and uavs is None:
        raise ValueError("--share-range needs --uavs N: echoes are shared among the UAVs of one airspace")
    if uavs is not None:
        from uavnav.eval.swarm import render_swarm
        from uavnav.sim.scenarios import make_scenario

        scen = make_scenario(scenario, **scenario_overrides(num_obstacles, obstacle_speed, **overrides))
        pol, name, _ = load_policy(None if model is None else str(model), policy or (None if model else "greedy"),
                                   scen)
        out_m = render_swarm(pol, scen, uavs, seed, share_range=share_range, mode=mode, fps=fps, out=out)
        return dict(out_m, policy=name, scenario=scen.name, seed=seed)

    env = rendered_env(scenario, mode, show_rays=rays,
                       **scenario_overrides(num_obstacles, obstacle_speed, **overrides))
    scen = env.unwrapped.scenario
    pol, name, _ = load_policy(None if model is None else str(model), policy or (None if model else "greedy"), scen)
    flown = list(fly_rendered(env, pol, seed))
    path = save_animation([f.image for f in flown], out, fps=fps)
    info = flown[-1].info
    return dict(info["episode_metrics"], timeout=bool(flown[-1].truncated), out_of_bounds=bool(info["out_of_bounds"]),
                policy=name, scenario=scen.name, seed=seed, out=str(path))


def export(model: str | Path, out: str | Path, *, opset: int = OPSET, check: bool = True) -> dict[str, Any]:
    """Export the trained ``model`` (a model or run directory; an SB3 peer's too) as one ONNX file ``out``: the
    summary that ``uavnav export --json`` prints (``out``, ``bytes``, ``opset``, ``inputs``, ``outputs``,
    ``check``, ...). ``opset`` >= 17. ``check``: run the file in onnxruntime beside the agent first (a
    RuntimeError if they differ). The file flies with ``evaluate(onnx=out)`` or ``examples/fly_onnx.py``.
    Needs the ``deploy`` extra (onnx, onnxruntime)."""
    from uavnav.deploy.export import export_onnx

    if isinstance(opset, bool) or not isinstance(opset, int) or opset < 17:
        raise ValueError(f"opset {opset!r} is not allowed; use 17 or later (default {OPSET})")
    return export_onnx(str(model), str(out), opset=opset, check=check)


def reproduce(name: str, *, executor: str = "local", workers: int = 2, ray_address: str | None = None,
              quick: bool = False, runs: str | Path | None = None, out: str | Path | None = None,
              results: str | Path | None = None, progress: bool = True) -> dict[str, Any]:
    """Run one of the paper's experiments (``configs/experiments/NAME.toml``; "models": train and copy the
    shipped models) and regenerate its figures and RESULTS.md section: the summary that ``uavnav reproduce
    --json`` prints, its ``section`` the section's Markdown body (for "models": the directories written, one a
    line). Jobs already done are reused. See :func:`uavnav.experiments.reproduce.reproduce`."""
    from uavnav.experiments.reproduce import reproduce as _reproduce

    return _reproduce(name, executor=executor, workers=workers, ray_address=ray_address, quick=quick, runs=runs,
                      out=out, results=results, progress=progress)
