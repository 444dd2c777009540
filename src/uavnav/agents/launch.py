"""One training run of any algorithm, ours or an SB3 peer: what ``uavnav train`` and the experiments' training
jobs do.

:func:`train` checks the algorithm, the scenario and the config file before anything is written, then runs
:func:`uavnav.agents.train.run` (our agents) or :func:`uavnav.agents.peers.train` (``sb3-*``) and returns the
run's summary without its per-episode rows. :func:`summary_line` is that summary in one line of text.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavnav.agents import PEER_ALGOS, registry


def check_algo(name: str) -> None:
    """A ValueError unless ``name`` is one of our algorithms (ALGOS)."""
    registry.info(name, "uavnav")


def train(algo: str, scenario: str, episodes: int, out: str | Path, *, seed: int = 0, config: str | None = None,
          resume: bool = False, num_envs: int | None = None, checkpoint_every: int = 100, eval_every: int = 0,
          evaluate: Callable[[Any], dict] | None = None, tensorboard: bool = False, progress: bool = False,
          log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train ``algo`` on ``scenario`` until ``episodes`` episodes have ended, into run directory ``out``.

    ``config``: a TOML file of hyper-parameters (None: the algorithm's defaults). ``resume`` continues the
    checkpoint in ``out/model/`` (not for peers). ``num_envs``: parallel envs (None: 16; peers: their config's).
    ``evaluate(agent)`` is called every ``eval_every`` episodes and at the end (not for peers; see
    :func:`uavnav.eval.evaluation.periodic_evaluation`). ``log``: where notes go (default: stderr).
    Returns the summary (``interrupted`` is True after Ctrl-C); a bad argument is a ValueError raised before
    anything is written.
    """
    from uavnav.sim.scenarios import make_scenario

    if algo in PEER_ALGOS:
        return _train_peer(algo, scenario, episodes, out, seed=seed, config=config, resume=resume,
                           num_envs=num_envs, checkpoint_every=checkpoint_every, eval_every=eval_every,
                           tensorboard=tensorboard, progress=progress, log=log)
    check_algo(algo)
    make_scenario(scenario)                          # an unknown scenario fails before anything is written
    from uavnav.agents.train import run

    cfg = None
    if config is not None:
        from uavnav.agents import make_config

        cfg = make_config(algo, config)              # a bad file or key fails before anything is written
    summary = run(algo=algo, scenario=scenario, episodes=episodes, seed=seed, out=out, config=cfg, resume=resume,
                  num_envs=num_envs or 16, checkpoint_every=checkpoint_every, tensorboard=tensorboard,
                  progress=progress, evaluate=evaluate if eval_every else None, eval_every=eval_every, log=log)
    return {k: v for k, v in summary.items() if k not in ("rows", "agent")}


def _train_peer(algo: str, scenario: str, episodes: int, out: str | Path, *, seed: int, config: str | None,
                resume: bool, num_envs: int | None, checkpoint_every: int, eval_every: int, tensorboard: bool,
                progress: bool, log: Callable[[str], None] | None) -> dict[str, Any]:
    """A peer from the ecosystem (uavnav.agents.peers)."""
    from uavnav.agents import peers
    from uavnav.sim.scenarios import make_scenario

    if resume:
        raise ValueError(f"--resume is not supported for {algo} (SB3 peers train in one go)")
    if eval_every:
        raise ValueError(f"--eval-every is not supported for {algo} (SB3 trains it; evaluate its model after)")
    make_scenario(scenario)                          # an unknown scenario fails before anything is written
    cfg = peers.make_config(algo, config)            # so does a bad file or key (None: the defaults)
    peers.sb3_class(algo)                            # and a missing extra
    summary = peers.train(algo, scenario, episodes=episodes, seed=seed, out=out, config=cfg, num_envs=num_envs,
                          checkpoint_every=checkpoint_every, tensorboard=tensorboard, progress=progress, log=log)
    return {k: v for k, v in summary.items() if k not in ("rows", "model")}


def summary_line(summary: dict[str, Any]) -> str:
    """A training summary in one line (what ``uavnav train`` prints without --json)."""
    s = summary
    if s["algo"] in PEER_ALGOS:
        return (f"{s['algo']} on {s['scenario']}: {s['episodes']} episodes, {s['env_steps']} frames, success over "
                f"the last 100 {s['success_last_100']}, {s['steps_per_s']} env-steps/s, {s['wall_s']} s; "
                f"run directory {s['out']}")
    return (f"{s['algo']} on {s['scenario']}: {s['episodes']} episodes, success over the last 100 "
            f"{s['success_last_100']}, {s['steps_per_s']} env-steps/s, {s['wall_s']} s; run directory {s['out']}")
