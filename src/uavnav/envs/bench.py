"""Env throughput: the native batched env against Gymnasium's SyncVectorEnv over single envs (`uavnav bench env`)."""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import gymnasium as gym
import numpy as np

from uavnav.envs import ENV_ID


def bench_env(num_envs: int = 256, steps: int = 200, scenario: str = "mixed", mode: str = "training",
              seed: int = 0, **overrides: Any) -> dict[str, Any]:
    """Step ``num_envs`` worlds with random headings ``steps`` times in the native VectorEnv and in
    SyncVectorEnv, in the same run; env-steps/s of both, their ratio and the machine (``overrides``: scenario
    overrides such as ``num_obstacles``)."""
    n = num_envs
    kw = dict(scenario=scenario, mode=mode, **overrides)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 16, size=(steps, n))

    def timed(env: gym.vector.VectorEnv) -> float:
        env.reset(seed=seed)
        for t in range(min(5, steps)):  # warm-up
            env.step(actions[t])
        env.reset(seed=seed)
        t0 = time.perf_counter()
        for t in range(steps):
            env.step(actions[t])
        dt = time.perf_counter() - t0
        env.close()
        return n * steps / dt

    batched = timed(gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw))
    sync = timed(gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **kw))
    return {
        "batched_steps_per_s": round(batched, 1),
        "sync_vector_steps_per_s": round(sync, 1),
        "ratio": round(batched / sync, 2),
        "num_envs": n,
        "steps": steps,
        "scenario": scenario,
        "num_obstacles": gym.make(ENV_ID, **kw).unwrapped.scenario.num_obstacles,
        "machine": machine_line(),
    }


def machine_line() -> str:
    """The benchmarks' machine: architecture, CPU count, Python and numpy versions."""
    return (f"{platform.machine()} {os.cpu_count()} cpu, {platform.python_implementation()} "
            f"{platform.python_version()}, numpy {np.__version__}")
