"""The one training entry point: every training run of any algorithm, ours or an SB3 peer, starts here.

    from uavnav.agents.launch import train
    summary = train("layered-rqn", "convergence", 200, "runs/x", seed=0)      # what `uavnav train --json` prints

``uavnav train`` (through :func:`uavnav.api.train`), the experiments' training jobs
(:mod:`uavnav.experiments.jobs`) and :meth:`uavnav.agents.base.Agent.learn` all call :func:`train`. It checks
the algorithm, the scenario and the config before anything is written, then runs the training loop the registry
names for the algorithm's family (:func:`uavnav.agents.registry.trainer`: ``uavnav.agents.train.run`` for ours,
``uavnav.agents.peers.run`` for ``sb3-*``) and returns the run's summary without its per-episode rows.
:func:`summary_line` is that summary in one line of text.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavnav.agents import PEER_ALGOS, registry

DEFAULT_NUM_ENVS = 16
"""Parallel envs of our agents' runs when ``num_envs`` is None (a peer's come from its config)."""


def check_algo(name: str) -> None:
    """A ValueError unless ``name`` is one of our algorithms (ALGOS)."""
    registry.info(name, "uavnav")


def train(algo: str, scenario: Any, episodes: int, out: str | Path | None = None, *, seed: int = 0,
          config: Any = None, resume: bool = False, num_envs: int | None = None, checkpoint_every: int = 100,
          eval_every: int = 0, evaluate: Callable[[Any], dict] | None = None, tensorboard: bool = False,
          progress: bool = False, log: Callable[[str], None] | None = None, agent: Any = None,
          uavs: int | None = None, share_range: float | None = None, learner: str = "auto") -> dict[str, Any]:
    """Train ``algo`` on ``scenario`` until ``episodes`` episodes have ended, into run directory ``out``.

    ``scenario``: a name, a TOML file or a Scenario. ``config``: a TOML file, a dict or a config object
    (None: the algorithm's defaults). ``resume`` continues the checkpoint in ``out/model/`` (not for peers).
    ``num_envs``: parallel envs (None: 16; peers: their config's). ``evaluate(agent)`` is called every
    ``eval_every`` episodes and at the end (not for peers; see :func:`uavnav.eval.evaluation.periodic_evaluation`).
    ``log``: where notes go (default: stderr). ``agent``: an agent of ``algo`` to train on (its own config; ``out``
    None: no files), as :meth:`~uavnav.agents.base.Agent.learn` does. ``out`` None writes nothing. ``uavs`` N (ours
    only): train in the swarm, every UAV of respawning airspaces of N UAVs a row of the batch (``num_envs`` rows, a
    multiple of N), ``share_range`` (metres or inf): sharing their echoes (``uavnav.agents.train.run``).
    ``learner`` (ours only): where the gradient steps run, one of :data:`uavnav.agents.learner.LEARNERS`.
    Returns the summary (``interrupted`` is True after Ctrl-C), JSON-able: no per-episode rows, no model;
    a bad argument is a ValueError raised before anything is written.
    """
    from uavnav.agents import make_config
    from uavnav.sim.scenarios import make_scenario

    family = registry.info(algo).family                  # an unknown algorithm names the allowed ones
    make_scenario(scenario)                              # an unknown scenario fails before anything is written
    cfg = None if config is None else make_config(algo, config)      # so does a bad file or key
    extra: dict[str, Any] = {}
    if agent is not None:
        if getattr(agent, "algo", None) != algo or family != "uavnav":
            raise ValueError(f"agent is a {getattr(agent, 'algo', type(agent).__name__)!r} agent, not one of "
                             f"{algo!r}")
        if cfg is not None or resume:
            raise ValueError("an agent trains on with its own config and state: no config, no resume")
        extra["agent"] = agent
    if family == "uavnav" and num_envs is None:
        num_envs = DEFAULT_NUM_ENVS
    if uavs is not None or share_range is not None:
        if family != "uavnav":
            raise ValueError(f"--uavs trains our algorithms in the swarm; {algo!r} is a peer (choose one of "
                             f"{', '.join(registry.ALGOS)})")
        extra.update(uavs=uavs, share_range=share_range)
    if learner != "auto":
        if family != "uavnav":
            raise ValueError(f"--learner places our algorithms' gradient steps; {algo!r} is a peer, which trains "
                             f"in SB3's own loop")
        extra["learner"] = learner
    run = registry.trainer(algo)
    summary = run(algo=algo, scenario=scenario, episodes=episodes, seed=seed, out=out, config=cfg, resume=resume,
                  num_envs=num_envs, checkpoint_every=checkpoint_every, eval_every=eval_every,
                  evaluate=evaluate if eval_every else None, tensorboard=tensorboard, progress=progress, log=log,
                  **extra)
    return {k: v for k, v in summary.items() if k not in ("rows", "agent", "model")}


def summary_line(summary: dict[str, Any]) -> str:
    """A training summary in one line (what ``uavnav train`` prints without --json)."""
    s = summary
    if s["algo"] in PEER_ALGOS:
        return (f"{s['algo']} on {s['scenario']}: {s['episodes']} episodes, {s['env_steps']} frames, success over "
                f"the last 100 {s['success_last_100']}, {s['steps_per_s']} env-steps/s, {s['wall_s']} s; "
                f"run directory {s['out']}")
    return (f"{s['algo']} on {s['scenario']}: {s['episodes']} episodes, success over the last 100 "
            f"{s['success_last_100']}, {s['steps_per_s']} env-steps/s, {s['wall_s']} s; run directory {s['out']}")
