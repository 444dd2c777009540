"""Many UAVs in one airspace: a PettingZoo ParallelEnv and the batched swarm it runs on (optional extra ``swarm``).

- :func:`parallel_env` — ``uavnav.swarm.parallel_env(scenario="mixed", num_uavs=4, mode="training",
  share_range=None, **overrides)``: a ``pettingzoo.ParallelEnv`` with agents ``uav_0`` ... ``uav_{N-1}``
  (:mod:`uavnav.swarm.parallel`; needs ``pip install 'uavnav[swarm]'``).
- :func:`vector_swarm` — ``num_envs`` worlds of ``num_uavs`` UAVs stepped together with (E, N) arrays
  (:class:`uavnav.swarm.core.SwarmAirspace`; numpy only).
- :mod:`uavnav.swarm.sharing` — shared sensing: the echoes each UAV sensed, sent to the UAVs within
  ``share_range`` and delivered one frame late (:func:`shared_echoes`, :class:`SharedEchoes`).
- :mod:`uavnav.swarm.world` — the batched dynamics, placement, swept contacts and sensing (E worlds x N UAVs).
- :mod:`uavnav.swarm.bench` — ``uavnav bench swarm``: the batched swarm against the ParallelEnv one world at a time.

See docs/swarm.md.
"""

from __future__ import annotations

from typing import Any

from uavnav.sim.scenarios import MODES, Scenario, check_choice, make_scenario
from uavnav.swarm.core import SwarmAirspace
from uavnav.swarm.sharing import SharedEchoes, shared_echoes
from uavnav.swarm.world import max_uavs, separation


def parallel_env(scenario: str | Scenario = "mixed", num_uavs: int = 4, mode: str = "training",
                 share_range: float | None = None, **overrides: Any):
    """A PettingZoo ParallelEnv of ``num_uavs`` UAVs in one airspace of ``scenario`` (see docs/swarm.md).

    ``mode`` as the single env's; ``share_range`` (None = no sharing, metres >= 0, or inf = all): each agent's info
    also holds the other UAVs' echoes of the previous frame (:mod:`uavnav.swarm.sharing`); ``overrides``: Scenario
    fields, validated.
    """
    try:
        from uavnav.swarm.parallel import SwarmParallelEnv
    except ModuleNotFoundError as e:
        if e.name != "pettingzoo":
            raise
        raise ValueError(f"the multi-UAV env needs PettingZoo (pip install 'uavnav[swarm]'): {e}") from None
    return SwarmParallelEnv(scenario, num_uavs=num_uavs, mode=mode, share_range=share_range, **overrides)


def vector_swarm(num_envs: int = 1, scenario: str | Scenario = "mixed", num_uavs: int = 4, mode: str = "training",
                 share_range: float | None = None, **overrides: Any) -> SwarmAirspace:
    """``num_envs`` worlds of ``num_uavs`` UAVs each, stepped together (a :class:`SwarmAirspace`; seed it with
    ``seed(s)``, world i gets ``s + i``, then ``reset(range(num_envs))``); ``share_range`` as
    :func:`parallel_env`'s (the shared echoes are (E, N, ...) arrays of the step's info)."""
    check_choice("mode", mode, MODES)
    return SwarmAirspace(make_scenario(scenario, **overrides), num_envs, num_uavs, mode, share_range=share_range)


__all__ = ["SharedEchoes", "SwarmAirspace", "max_uavs", "parallel_env", "separation", "shared_echoes", "vector_swarm"]
