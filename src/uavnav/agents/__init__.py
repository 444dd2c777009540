"""Learning agents: Layered-RQN (the paper) and its baselines DQN, DDQN, DPQN, DRQN.

    from uavnav import agents
    from uavnav.agents.launch import train
    summary = train("layered-rqn", "convergence", 200, "runs/x")     # the one training entry point (uavnav train)
    agent = agents.make_agent("layered-rqn", "convergence")          # env spec from a scenario name
    summary = agent.learn(200, num_envs=16)                           # 200 more episodes, through the same entry
    agent.save("runs/x/model")
    agent = agents.load("runs/x")                                     # a run dir or a model dir
    state = agent.reset_state(agent.initial_state(n), np.ones(n, bool))
    actions, state = agent.act(obs, state)                            # the Policy protocol

Every agent implements the Policy protocol of ``uavnav.planners.base`` (``uses_ground_truth`` is
False: it sees the ``num_sectors + 2`` sensor numbers only, 18 with the paper's 16 sectors). Torch is imported
when an agent is built or loaded.

The names (``ALGOS``, ``PEER_ALGOS``) and classes come from the one registry, ``uavnav.agents.registry``.
Every training run, ours or a peer's, starts at :func:`uavnav.agents.launch.train` (``uavnav train``,
``uavnav.api.train``, the experiments' training jobs and :meth:`Agent.learn <uavnav.agents.base.Agent.learn>`),
which checks the arguments and runs the family's loop from the registry (``train.run``, ``peers.run``).
The peers from the ecosystem (``PEER_ALGOS``: Stable-Baselines3 PPO, sb3-contrib RecurrentPPO and
QR-DQN, the optional extra ``peers``) train with SB3's own ``learn``; :func:`load` returns
a peer model directory as a ``peers.PeerPolicy`` (that runs SB3's loader, which unpickles).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uavnav.agents import registry
from uavnav.agents.registry import ALGOS, PEER_ALGOS, agent_class


def make_config(algo: str, config: Any = None) -> Any:
    """A validated config of ``algo`` (ours or a peer's) from None (defaults), a config object, a dict, or a TOML
    path; a ValueError naming the field for a bad value or an unknown key."""
    from uavnav.agents import config as C

    if registry.info(algo).family == "peer":
        from uavnav.agents import peers

        return peers.make_config(algo, config)
    cls = C.config_class(algo)
    if config is None:
        return C.validate(cls())
    if isinstance(config, C.CommonConfig):
        if not isinstance(config, cls):
            raise ValueError(f"config is a {type(config).__name__}, {algo} needs a {cls.__name__}")
        return C.validate(config)
    if isinstance(config, dict):
        return C.from_mapping(algo, config)
    if isinstance(config, (str, Path)):
        return C.load_toml(algo, config)
    raise ValueError(f"config must be None, a {cls.__name__}, a dict or a TOML path, got {type(config).__name__}")


def make_agent(algo: str, scenario: Any = None, config: Any = None, seed: int = 0) -> Any:
    """A fresh agent of algorithm ``algo`` (one of ``ALGOS``; a peer is built by SB3 when it trains).

    ``scenario``: what it will fly: a scenario name / TOML path / Scenario, an env, an
    :class:`~uavnav.agents.features.EnvSpec`, or None (the ``convergence`` scenario); ``config``: see
    :func:`make_config`; ``seed`` seeds the network initialisation and the agent's own random generator.
    """
    from uavnav.agents.features import EnvSpec

    cls = agent_class(algo)
    cfg = make_config(algo, config)
    return cls(EnvSpec.coerce(scenario), cfg, seed=seed)


def load(path: str | Path, algo: str | None = None, scenario: Any = None) -> Any:
    """Load an agent from a model directory (or a run directory holding ``model/``).

    Reads only JSON and safetensors (never unpickles), checks every file against the sha256 in
    ``meta.json``, and raises ValueError for a missing or corrupted file, an unknown format, or an
    ``algo`` other than the one requested. A relative ``models/NAME`` missing from the current directory is
    the shipped model (:func:`uavnav.paths.resolve`). ``scenario`` (a name, TOML path, Scenario or env; optional):
    the env it will fly; a ValueError naming ``num_sectors`` if its observation width differs from the
    one the model was trained with (``env_spec.obs_dim`` in config.json). The agent has ``metadata``
    (algo, scenario, seed, episodes, ...). Training state (targets, optimizer, replay) is not loaded: see ``train.run``.

    A peer model directory (``PEER_ALGOS``) is loaded by ``uavnav.agents.peers.load`` instead: SB3's
    loader, which unpickles parts of its zip.
    """
    from uavnav.agents import checkpoint as ckpt
    from uavnav.agents import peers
    from uavnav.paths import resolve

    path = resolve(path)                # models/NAME: the shipped model, from any directory
    if peers.is_peer_dir(path):
        return peers.load(path, algo=algo, scenario=scenario)
    d, meta, files = ckpt.read_model_dir(path)
    return load_files(d, meta, files, algo=algo, scenario=scenario)


def load_files(directory: str | Path, meta: dict[str, Any], files: dict[str, Any], algo: str | None = None,
               scenario: Any = None) -> Any:
    """The agent of a model directory whose files are already read and checked
    (``uavnav.agents.checkpoint.read_model_dir``: ``meta`` its meta.json, ``files`` name -> content, at least
    the weights and config.json), as :func:`load` returns it; resuming a run reads its training files in the
    same pass. ``algo`` and ``scenario``: as for :func:`load`."""
    from uavnav.agents import config as C

    d = Path(directory)
    name, cfg, spec = _saved_config(d, meta, files, algo)
    if scenario is not None:
        _check_scenario_width(d, spec, scenario)
    agent = _agent_from_weights(d, name, spec, cfg, meta, files)
    agent.episodes = int(meta.get("episodes", 0))
    agent.env_steps = int(meta.get("env_steps", 0))
    agent.updates = int(meta.get("updates", 0))
    agent.metadata = {k: meta[k] for k in ("algo", "scenario", "seed", "episodes", "env_steps", "updates",
                                           "parameters", "git_commit", "versions", "saved_at", "uavs",
                                           "share_range") if k in meta}
    agent.metadata["path"] = str(d)
    agent.metadata["config"] = C.to_dict(cfg)
    return agent


def _saved_config(d: Path, meta: dict[str, Any], files: dict[str, Any], algo: str | None) -> tuple[str, Any, Any]:
    """(algorithm, config, EnvSpec) of a model directory's meta.json and config.json, checked against ``algo``."""
    from uavnav.agents import config as C
    from uavnav.agents.features import EnvSpec

    name = meta.get("algo")
    if name not in ALGOS:
        raise ValueError(f"{str(d)!r}: unknown algorithm {name!r} in meta.json")
    if algo is not None and algo != name:
        raise ValueError(f"{str(d)!r} holds a {name!r} model, not {algo!r}")
    cj = files["config.json"]
    if not isinstance(cj, dict) or cj.get("algo") != name:
        raise ValueError(f"{str(d)!r}: config.json does not belong to a {name!r} model")
    try:
        cfg = C.saved_config(name, cj["config"])
        spec = EnvSpec.coerce(cj["env_spec"])
    except (KeyError, TypeError) as e:
        raise ValueError(f"{str(d)!r}: config.json is incomplete ({e})") from None
    return name, cfg, spec


def _check_scenario_width(d: Path, spec: Any, scenario: Any) -> None:
    """ValueError naming ``num_sectors`` if ``scenario``'s observation width is not the model's."""
    from uavnav.agents.features import check_obs_width, env_obs_width
    from uavnav.sim.scenarios import make_scenario

    width = env_obs_width(scenario)
    try:
        check_obs_width(spec, width if width is not None else env_obs_width(make_scenario(scenario)),
                        "the scenario")
    except ValueError as e:
        raise ValueError(f"{str(d)!r}: {e}") from None


def _agent_from_weights(d: Path, name: str, spec: Any, cfg: Any, meta: dict[str, Any], files: dict[str, Any]):
    """A non-training agent of ``name`` with the checkpoint's weights (its targets copies of them), in eval mode."""
    import torch

    from uavnav.agents import checkpoint as ckpt
    from uavnav.agents.base import torch_threads

    threads = torch.get_num_threads()
    agent = agent_class(name)(spec, cfg, seed=int(meta.get("seed", 0)), training=False)
    torch_threads(threads)
    for net_name, net in agent.networks().items():
        ckpt.load_module(net_name, net, files[ckpt.WEIGHTS], str(d))
    for net_name, net in agent.training_networks().items():   # until training state is loaded
        src = agent.networks().get(net_name.removesuffix("_target"))
        if src is not None:
            net.load_state_dict(src.state_dict())
    for net in list(agent.networks().values()) + list(agent.training_networks().values()):
        net.eval()
    return agent


__all__ = ["ALGOS", "PEER_ALGOS", "make_agent", "make_config", "load", "load_files", "agent_class"]
