"""The one algorithm registry: every name ``--algo`` takes, what kind it is, and where its code lives.

    from uavnav.agents import registry
    registry.ALGOS                       # ('dqn', 'ddqn', 'dpqn', 'drqn', 'layered-rqn')
    registry.info("drqn").exportable     # True
    registry.config_class("sb3-ppo")     # SB3PPOConfig (imports the module, not SB3)

Everything else (the CLI's choices, ``make_agent``, ``load``, the configs, the experiment specs,
``export``) reads its names from here, and the one training entry point (:func:`uavnav.agents.launch.train`)
its family's training loop (:func:`trainer`). Nothing here imports torch or another uavnav module at import
time: the classes are imported when first asked for.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class AlgoInfo:
    """One algorithm of the registry."""

    name: str
    """The name ``--algo`` takes."""
    family: str
    """``"uavnav"`` (our trainer, checkpoints in safetensors + JSON) or ``"peer"`` (SB3, optional extra)."""
    config: str
    """``module:Class`` of its config dataclass."""
    agent: str
    """``module:Class`` of its agent; for a peer, of the SB3 algorithm (imported by ``peers.sb3_class``)."""
    network: str
    """What it learns with: ``"stack"`` (MLP on a frame stack), ``"lstm"``, ``"layered"`` or ``"sb3"`` (a peer)."""
    exportable: bool
    """Whether ``uavnav export`` writes it as one ONNX step (the peers through ``uavnav.deploy.peer_export``)."""
    summary: str
    """One line for help texts."""
    policy: str = ""
    """A peer's SB3 policy name (``MlpPolicy``, ``MlpLstmPolicy``); empty for ours."""


_C, _P = "uavnav.agents.config", "uavnav.agents.peers"
REGISTRY: dict[str, AlgoInfo] = {a.name: a for a in (
    AlgoInfo("dqn", "uavnav", f"{_C}:DQNConfig", "uavnav.agents.dqn:DQNAgent", "stack", True,
             "DQN on a stack of frames (the paper's baseline)"),
    AlgoInfo("ddqn", "uavnav", f"{_C}:DDQNConfig", "uavnav.agents.ddqn:DDQNAgent", "stack", True,
             "double DQN"),
    AlgoInfo("dpqn", "uavnav", f"{_C}:DPQNConfig", "uavnav.agents.dpqn:DPQNAgent", "stack", True,
             "double DQN with prioritized replay"),
    AlgoInfo("drqn", "uavnav", f"{_C}:DRQNConfig", "uavnav.agents.drqn:DRQNAgent", "lstm", True,
             "LSTM Q-network trained on sequences"),
    AlgoInfo("layered-rqn", "uavnav", f"{_C}:LayeredRQNConfig", "uavnav.agents.layered_rqn:LayeredRQNAgent",
             "layered", True, "the paper's Avoid, Acquire and Packed networks"),
    AlgoInfo("sb3-ppo", "peer", f"{_P}:SB3PPOConfig", "stable_baselines3:PPO", "sb3", True,
             "Stable-Baselines3 PPO, MLP on stacked frames (uavnav[peers])", "MlpPolicy"),
    AlgoInfo("sb3-recurrent-ppo", "peer", f"{_P}:SB3RecurrentPPOConfig", "sb3_contrib:RecurrentPPO", "sb3", True,
             "sb3-contrib RecurrentPPO, LSTM (uavnav[peers])", "MlpLstmPolicy"),
    AlgoInfo("sb3-qrdqn", "peer", f"{_P}:SB3QRDQNConfig", "sb3_contrib:QRDQN", "sb3", True,
             "sb3-contrib QR-DQN on stacked frames (uavnav[peers])", "MlpPolicy"),
)}
"""Algorithm name -> its entry."""

ALGOS: tuple[str, ...] = tuple(n for n, a in REGISTRY.items() if a.family == "uavnav")
"""Our algorithms (their training loop: ``uavnav.agents.train.run``)."""
PEER_ALGOS: tuple[str, ...] = tuple(n for n, a in REGISTRY.items() if a.family == "peer")
"""The peers from the ecosystem (their training loop: ``uavnav.agents.peers.run``, SB3's ``learn``)."""
TRAINERS: dict[str, str] = {"uavnav": "uavnav.agents.train:run", "peer": "uavnav.agents.peers:run"}
"""Family -> ``module:function`` of its training loop; :func:`uavnav.agents.launch.train` calls it with keyword
arguments ``algo``, ``scenario``, ``episodes``, ``seed``, ``out``, ``config``, ``resume``, ``num_envs``,
``checkpoint_every``, ``eval_every``, ``evaluate``, ``tensorboard``, ``progress`` and ``log``."""
EXPORTABLE: tuple[str, ...] = tuple(n for n, a in REGISTRY.items() if a.exportable)
"""The algorithms ``uavnav export`` writes as ONNX."""


def with_network(*networks: str) -> tuple[str, ...]:
    """The names whose ``network`` is one of ``networks``, in registry order."""
    return tuple(n for n, a in REGISTRY.items() if a.network in networks)


def info(name: str, family: str | None = None) -> AlgoInfo:
    """The entry of ``name`` (of ``family`` if given); ValueError naming the allowed names otherwise."""
    allowed = [n for n, a in REGISTRY.items() if family is None or a.family == family]
    if name not in allowed:
        kind = "algorithm" if family in (None, "uavnav") else "peer algorithm"
        raise ValueError(f"unknown {kind} {name!r}; choose one of {', '.join(allowed)}")
    return REGISTRY[name]


def _resolve(target: str) -> Any:
    mod, cls = target.split(":")
    return getattr(importlib.import_module(mod), cls)


def agent_class(name: str) -> type:
    """The agent class of one of our algorithms (imports torch); ValueError for another name."""
    return _resolve(info(name, "uavnav").agent)


def config_class(name: str) -> type:
    """The config class of any registered algorithm; ValueError for an unknown name."""
    return _resolve(info(name).config)


def trainer(name: str) -> Callable[..., dict[str, Any]]:
    """The training loop of ``name``'s family (:data:`TRAINERS`; imports its module, not torch or SB3 yet);
    ValueError for an unknown name. Train through :func:`uavnav.agents.launch.train`, which checks the
    arguments first."""
    return _resolve(TRAINERS[info(name).family])


__all__ = ["AlgoInfo", "REGISTRY", "ALGOS", "PEER_ALGOS", "EXPORTABLE", "TRAINERS", "with_network", "info",
           "agent_class", "config_class", "trainer"]
