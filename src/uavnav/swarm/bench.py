"""Swarm throughput: the batched swarm (E worlds x N UAVs in numpy) against the PettingZoo ParallelEnv stepped one
world at a time (`uavnav bench swarm`). Both fly the same random headings in the same run; a UAV-step is one UAV
flying one frame (UAVs that have left their episode do not count)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from uavnav.envs.bench import machine_line
from uavnav.sim.scenarios import make_scenario
from uavnav.swarm import parallel_env
from uavnav.swarm.core import SwarmAirspace

WARMUP = 5
"""Steps flown (and not timed) before each measurement."""


def _fly_batched(swarm: SwarmAirspace, actions: np.ndarray) -> int:
    """UAV-steps of the batched swarm flying ``actions`` (T, E, N); a world whose UAVs have all left is reset
    (a partial reset) before the next step."""
    uav_steps = 0
    for a in actions:
        uav_steps += int(swarm.world.active_en.sum())
        swarm.step(a)
        done = ~swarm.world.active_en.any(axis=1)
        if done.any():
            swarm.reset(np.flatnonzero(done))
    return uav_steps


def _fly_loop(envs: list, actions: np.ndarray) -> int:
    """UAV-steps of one ParallelEnv per world flying ``actions`` (T, E, N), the worlds stepped one after another,
    each reset when no agent is left."""
    uav_steps = 0
    for a in actions:
        for env, row in zip(envs, a):
            if not env.agents:
                env.reset()
            uav_steps += len(env.agents)
            env.step({agent: int(row[int(agent[4:])]) for agent in env.agents})
    return uav_steps


def _timed(fly, start, actions: np.ndarray) -> float:
    """UAV-steps per second of ``fly(actions)`` after ``start()`` and a warm-up."""
    start()
    fly(actions[:WARMUP])
    start()
    t0 = time.perf_counter()
    uav_steps = fly(actions)
    return uav_steps / (time.perf_counter() - t0)


def bench_swarm(num_envs: int = 64, num_uavs: int = 4, steps: int = 200, scenario: str = "mixed",
                mode: str = "training", seed: int = 0, **overrides: Any) -> dict[str, Any]:
    """Fly ``num_envs`` worlds of ``num_uavs`` UAVs with random headings for ``steps`` frames, batched
    (:class:`SwarmAirspace`) and as ``num_envs`` PettingZoo envs one world at a time, in the same run: the
    UAV-steps/s of both, their ratio and the machine (``overrides``: scenario fields such as ``num_obstacles``)."""
    sc = make_scenario(scenario, **overrides)
    actions = np.random.default_rng(seed).integers(0, 16, size=(steps, num_envs, num_uavs))
    swarm = SwarmAirspace(sc, num_envs, num_uavs, mode)
    envs = [parallel_env(sc, num_uavs=num_uavs, mode=mode) for _ in range(num_envs)]

    def start_batched() -> None:
        swarm.seed(seed)
        swarm.reset(np.arange(num_envs))

    def start_loop() -> None:
        for i, env in enumerate(envs):
            env.reset(seed=seed + i)

    ours = _timed(lambda a: _fly_batched(swarm, a), start_batched, actions)
    loop = _timed(lambda a: _fly_loop(envs, a), start_loop, actions)
    return {
        "ours_uav_steps_per_s": round(ours, 1),
        "loop_uav_steps_per_s": round(loop, 1),
        "ratio": round(ours / loop, 2),
        "num_envs": num_envs,
        "uavs": num_uavs,
        "steps": steps,
        "scenario": sc.name,
        "mode": mode,
        "num_obstacles": sc.num_obstacles,
        "machine": machine_line(),
    }
