"""Gymnasium faces of the simulator: the single Env, the native VectorEnv, and registration."""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "uavnav/Airspace-v0"


def register() -> None:
    """Register `uavnav/Airspace-v0` (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="uavnav.envs.single:AirspaceEnv",
            vector_entry_point="uavnav.envs.vector:AirspaceVectorEnv",
        )


register()
