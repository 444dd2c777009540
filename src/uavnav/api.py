"""The library face of uavnav: what each ``uavnav`` command does, as functions that return dicts.

    from uavnav import api
    summary = api.train("layered-rqn", "convergence", episodes=200, out="runs/x")      # uavnav train
    summary = api.evaluate(model="runs/x/model", scenario="mixed", episodes=150)      # uavnav evaluate --json
    episode = api.fly_episode("greedy", "mixed", seed=1_000_000)                        # one episode's indicators
    m = api.render_episode("run.gif", policy="vo", scenario="mixed")                    # uavnav render
    summary, body = api.reproduce("smoke", quick=True)                                   # uavnav reproduce
    policy, name, meta = api.load_policy(None, "greedy", make_scenario("mixed"))

The command line (:mod:`uavnav.cli`) is argument parsing, these functions and printing. Layers, lowest first:
sim < envs < agents, planners < eval, deploy < experiments < api < cli (``tests/test_layers.py``); this module
may import any of the others but :mod:`uavnav.cli`, and nothing below it imports it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uavnav.eval.policy import load_policy

__all__ = ["train", "evaluate", "load_policy", "fly_episode", "render_episode", "reproduce"]


def train(algo: str, scenario: str, episodes: int, out: str | Path, *, seed: int = 0, config: str | None = None,
          resume: bool = False, num_envs: int | None = None, checkpoint_every: int = 100, eval_every: int = 0,
          eval_episodes: int = 150, eval_seed: int = 0, tensorboard: bool = False,
          progress: bool = True) -> dict[str, Any]:
    """Train ``algo`` (ours or an SB3 peer) on ``scenario`` until ``episodes`` episodes have ended; the summary
    that ``uavnav train --json`` prints (``interrupted``: Ctrl-C stopped it after a checkpoint).

    Writes ``out/metrics.csv``, ``out/config.toml`` and ``out/model/``; ``resume`` continues ``out/model/``.
    ``eval_every`` K > 0: every K episodes and at the end, ``eval_episodes`` validation episodes (seed
    ``eval_seed``) of the training scenario, a row each of ``out/evals.csv``. See
    :func:`uavnav.agents.launch.train` for the rest.
    """
    from uavnav.agents.launch import train as launch_train
    from uavnav.eval.evaluation import periodic_evaluation

    evaluate_fn = periodic_evaluation(scenario, eval_episodes, eval_seed) if eval_every else None
    return launch_train(algo, scenario, episodes, out, seed=seed, config=config, resume=resume, num_envs=num_envs,
                        checkpoint_every=checkpoint_every, eval_every=eval_every, evaluate=evaluate_fn,
                        tensorboard=tensorboard, progress=progress)


def evaluate(model: str | None = None, policy: str | None = None, scenario: str = "mixed", *,
             mode: str = "validation", obstacles: int | None = None, speed: float | None = None,
             episodes: int = 150, seed: int = 0, num_envs: int | None = None, choice: str = "packed",
             onnx: str | None = None, csv: str | Path | None = None) -> dict[str, Any]:
    """The paper's indicators (SR, CN, MN, PL with 95% CIs, ...) of one evaluation: the summary that
    ``uavnav evaluate --json`` prints.

    Exactly one of ``model`` (a model directory), ``policy`` (a planner name) and ``onnx`` (an exported file).
    ``csv``: also write one row per episode there (the summary's ``csv`` names it). The per-episode dicts:
    :func:`uavnav.eval.evaluation.evaluate`.
    """
    from uavnav.eval.evaluation import evaluate as _evaluate
    from uavnav.eval.evaluation import write_csv

    summary, eps = _evaluate(model, policy, scenario, mode=mode, obstacles=obstacles, speed=speed, episodes=episodes,
                             seed=seed, num_envs=num_envs, choice=choice, onnx=onnx)
    if csv:
        write_csv(csv, eps)
        summary["csv"] = str(csv)
    return summary


def _resolve_policy(policy: Any, scenario: Any) -> tuple[Any, str]:
    """(policy object, name): a Policy as given, a model directory, or a planner name."""
    if not isinstance(policy, (str, Path)):
        return policy, str(getattr(policy, "name", type(policy).__name__))
    if Path(policy).is_dir():
        pol, name, _ = load_policy(str(policy), None, scenario)
    else:
        pol, name, _ = load_policy(None, str(policy), scenario)
    return pol, name


def fly_episode(policy: Any, scenario: str = "mixed", seed: int = 0, *, mode: str = "validation",
                record: bool = True, snapshots: bool = False, **overrides: Any) -> dict[str, Any]:
    """One episode of ``policy`` on ``scenario`` from reset seed ``seed`` (evaluation episodes use seeds from
    1_000_000 on), flown by :func:`uavnav.eval.runner.run_episodes`; its dict (indicators, ``timeout``,
    ``out_of_bounds``; ``record``: ``trajectory``, ``actions``, ``target_pos``; ``snapshots``: the world's
    snapshots) plus ``policy`` (its name).

    ``policy``: a Policy object, a model directory or a planner name. ``overrides``: scenario overrides
    (``num_obstacles=``, ``obstacle_speed=``, ...).
    """
    from uavnav.eval.runner import run_episodes
    from uavnav.sim.scenarios import make_scenario

    scen = make_scenario(scenario, **overrides)
    pol, name = _resolve_policy(policy, scen)
    (episode,) = run_episodes(pol, scenario, mode=mode, seeds=[seed], record=record, snapshots=snapshots,
                              **overrides)
    return dict(episode, policy=name)


def render_episode(out: str | Path = "run.gif", *, model: str | None = None, policy: str | None = None,
                   scenario: str = "mixed", mode: str = "validation", seed: int = 0, obstacles: int | None = None,
                   speed: float | None = None, fps: int = 20, rays: bool = True) -> dict[str, Any]:
    """Fly one episode (the single env, reset seed ``seed``) with a planner (``policy``, default greedy) or a
    trained ``model`` and write it to ``out`` as an animation (GIF, or MP4 with ffmpeg); the episode's
    indicators, what ``uavnav render --json`` prints."""
    from uavnav.eval.runner import fly_rendered, rendered_env
    from uavnav.sim.render import save_animation

    overrides: dict[str, Any] = {}
    if obstacles is not None:
        overrides["num_obstacles"] = obstacles
    if speed is not None:
        overrides["obstacle_speed"] = speed
    env = rendered_env(scenario, mode, show_rays=rays, **overrides)
    scen = env.unwrapped.scenario
    pol, name, _ = load_policy(model, policy or (None if model else "greedy"), scen)
    flown = list(fly_rendered(env, pol, seed))
    path = save_animation([f.image for f in flown], out, fps=fps)
    info = flown[-1].info
    return dict(info["episode_metrics"], timeout=bool(flown[-1].truncated), out_of_bounds=bool(info["out_of_bounds"]),
                policy=name, scenario=scen.name, seed=seed, out=str(path))


def reproduce(name: str, *, executor: str = "local", workers: int = 2, ray_address: str | None = None,
              quick: bool = False, runs: str | Path | None = None, out: str | Path | None = None,
              results: str | Path | None = None, progress: bool = True) -> tuple[dict[str, Any], str]:
    """Run one of the paper's experiments (``configs/experiments/NAME.toml``; "models": train and copy the
    shipped models) and regenerate its figures and RESULTS.md section: (the summary that ``uavnav reproduce
    --json`` prints, the section's body). Jobs already done are reused. See
    :func:`uavnav.experiments.reproduce.reproduce`."""
    from uavnav.experiments.reproduce import reproduce as _reproduce

    return _reproduce(name, executor=executor, workers=workers, ray_address=ray_address, quick=quick, runs=runs,
                      out=out, results=results, progress=progress)
