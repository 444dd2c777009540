"""The episode runner: N evaluation episodes of one policy, batched on the native vector env.

Episode k of an evaluation with seed S is seeded ``EVAL_SEED_BASE + S * SEEDS_PER_EVAL + k``
(``1_000_000 + S*10_000 + k``); training uses seeds below ``EVAL_SEED_BASE``, so an evaluation
never replays a training episode. Episodes run ``num_envs`` at a time (default: all of them, at
most ``MAX_BATCH``); each env of a batch runs exactly one recorded episode from its own seed, so
the results do not depend on the batching. An env whose episode ended is autoreset by the vector
env (``next_step``) and keeps flying an ignored episode until the whole batch is done; the
policy's state is reset for it too. A policy with ``accepts_active = True`` also gets
``active=`` (bool mask of the envs whose recorded episode is still running) so that it can skip
the others (the oracle does).

:func:`fly_rendered` flies one episode on the single env instead, drawing every frame (animations, figures).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

import uavnav.envs  # noqa: F401  (registers the env id)
from uavnav.envs import ENV_ID
from uavnav.envs.core import METRIC_KEYS
from uavnav.sim.scenarios import MODES, Scenario, check_choice

EVAL_SEED_BASE = 1_000_000
SEEDS_PER_EVAL = 10_000
MAX_BATCH = 256


def eval_seed(seed: int, k: int) -> int:
    """The reset seed of evaluation episode ``k`` of an evaluation with seed ``seed``."""
    return EVAL_SEED_BASE + seed * SEEDS_PER_EVAL + k


def _check_int(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        allowed = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise ValueError(f"{name} must be an integer {allowed}, got {v!r}")
    return int(v)


def run_episodes(policy: Any, scenario: str | Scenario = "mixed", mode: str = "validation", episodes: int = 150,
                 seed: int = 0, num_envs: int | None = None, record: bool = False, snapshots: bool = False,
                 seeds: Sequence[int] | None = None, actions: bool = False, **overrides: Any) -> list[dict]:
    """Run ``episodes`` episodes of ``policy`` and return one dict per episode, in episode order.

    Each dict: ``episode`` (k), ``seed`` (its reset seed), the env's episode metrics
    (``collisions``, ``path_length``, ``mutations``, ``reached``, ``success``, ``frames``),
    ``timeout`` (truncated at the frame limit) and ``out_of_bounds``. With ``record=True`` also
    ``trajectory`` ((frames+1, 2) UAV centres, start first), ``actions`` ((frames,) headings),
    ``target_pos`` (2,); with ``snapshots=True`` also ``snapshots`` (the world's ground-truth
    snapshot before the first and after every frame); with ``actions=True`` (implied by ``record``) ``actions``
    alone: the headings flown, which fly the same episode again from its seed (:class:`uavnav.eval.policy.Recorded`).
    ``overrides`` are scenario overrides
    (``num_obstacles=``, ``obstacle_speed=``, ...), validated by the env. ``seeds`` (explicit reset
    seeds, one per episode, e.g. training seeds for tuning) replaces the evaluation seeds.
    """
    check_choice("mode", mode, MODES)
    seed = _check_int("seed", seed, 0)
    if seeds is not None:
        seed_list = [_check_int("seeds[k]", v, 0) for v in seeds]
        if not seed_list:
            raise ValueError("seeds must not be empty")
        episodes = len(seed_list)
    else:
        episodes = _check_int("episodes", episodes, 1, SEEDS_PER_EVAL)
        seed_list = [eval_seed(seed, k) for k in range(episodes)]
    batch = min(episodes, MAX_BATCH) if num_envs is None else _check_int("num_envs", num_envs, 1)
    batch = min(batch, episodes)
    results: list[dict] = []
    env = None
    try:
        for start in range(0, episodes, batch):
            ks = list(range(start, min(start + batch, episodes)))
            if env is None or env.num_envs != len(ks):
                if env is not None:
                    env.close()
                env = gym.make_vec(ENV_ID, num_envs=len(ks), vectorization_mode="vector_entry_point",
                                   scenario=scenario, mode=mode, **overrides)
            results.extend(_run_batch(env, policy, [seed_list[k] for k in ks], ks, record, snapshots, actions))
    finally:
        if env is not None:
            env.close()
    return results


def _run_batch(env, policy, seeds: list[int], ks: list[int], record: bool, snapshots: bool,
               keep_actions: bool = False) -> list[dict]:
    n = env.num_envs
    world = env.unwrapped.world if hasattr(env, "unwrapped") else env.world
    obs, _ = env.reset(seed=seeds)
    state = policy.reset_state(policy.initial_state(n), np.ones(n, dtype=bool))
    done = np.zeros(n, dtype=bool)
    out: list[dict | None] = [None] * n
    wants_active = bool(getattr(policy, "accepts_active", False))
    trails = [[world.uav_pos_n2[i].copy()] for i in range(n)] if record else None
    flown = np.zeros((world.max_frames + 1, n), dtype=np.int64) if record or keep_actions else None  # [t, env]
    t = 0
    snaps = [[world.snapshot(i)] for i in range(n)] if snapshots else None
    targets = [world.target_pos_n2[i].copy() for i in range(n)]
    just_ended = np.zeros(n, dtype=bool)
    speeds = [float(v) for v in world.obstacle_speed_m]
    hits_nm = np.zeros((n, world.m), dtype=np.int64)       # collision events per obstacle, per episode
    while not done.all():
        kw = {"active": ~done} if wants_active else {}
        actions, state = policy.act(obs, state, explore=False, world=world, **kw)
        actions = np.asarray(actions)
        if flown is not None:
            flown[min(t, world.max_frames)] = actions.reshape(-1)
        t += 1
        obs, _, terminated, truncated, info = env.step(actions)
        if just_ended.any():      # those envs were autoreset in this step: their policy state restarts
            state = policy.reset_state(state, just_ended)
        running = ~done & ~just_ended
        hits_nm += world.last_hit_nm & running[:, None]
        for i in np.flatnonzero(running) if record or snapshots else ():
            if record:
                trails[i].append(world.uav_pos_n2[i].copy())
            if snapshots:
                snaps[i].append(world.snapshot(i))
        ended = np.asarray(info.get("_episode_metrics", np.zeros(n, dtype=bool))) & running
        em = info.get("episode_metrics", {})
        for i in np.flatnonzero(ended):
            ep = _ended(ks[i], seeds[i], em, i, hits_nm[i], speeds)
            ep["timeout"] = bool(truncated[i])
            ep["out_of_bounds"] = bool(info["out_of_bounds"][i])
            if flown is not None:
                ep["actions"] = flown[:t, i].copy()       # the recorded episode ran from the batch's first step
            if record:
                ep["trajectory"] = np.array(trails[i])
                ep["target_pos"] = targets[i]
            if snapshots:
                ep["snapshots"] = snaps[i]
            out[i] = ep
        done |= ended
        just_ended = (np.asarray(terminated) | np.asarray(truncated)) & ~just_ended
    return [ep for ep in out if ep is not None]


def _ended(k: int, seed: int, metrics: dict, i: int, hits_m: np.ndarray, speeds: list[float]) -> dict:
    """Episode ``k``'s dict from the env's episode metrics of env ``i`` and its collisions per obstacle."""
    ep: dict[str, Any] = {"episode": k, "seed": seed}
    for key in METRIC_KEYS:
        v = metrics[key][i]
        ep[key] = bool(v) if key in ("reached", "success") else (float(v) if key == "path_length" else int(v))
    by_speed: dict[str, int] = {}
    for j in np.flatnonzero(hits_m):
        name = f"{speeds[j]:g}"
        by_speed[name] = by_speed.get(name, 0) + int(hits_m[j])
    ep["collisions_by_speed"] = by_speed
    return ep


class RenderedFrame(NamedTuple):
    """One frame of :func:`fly_rendered`: the drawing, the step's info and how the episode stands."""

    image: np.ndarray | None
    """(H, W, 3) uint8, ``env.render()``; None for the frames before ``draw_from``."""
    info: dict
    """The step's info ({} after the reset)."""
    terminated: bool
    truncated: bool


def rendered_env(scenario: str | Scenario = "mixed", mode: str = "validation", *, show_rays: bool = True,
                 **overrides: Any) -> gym.Env:
    """The single env (``ENV_ID``) drawing into arrays (``render_mode="rgb_array"``)."""
    return gym.make(ENV_ID, scenario=scenario, mode=mode, render_mode="rgb_array", show_rays=show_rays,
                    **overrides)


def fly_rendered(env: gym.Env, policy: Any, seed: int, draw_from: int = 0) -> Iterator[RenderedFrame]:
    """Fly one episode of ``policy`` on ``env`` (a :func:`rendered_env`) from reset seed ``seed``: yield the
    frame after the reset, then one after every step until the episode ends (stop early by breaking off).
    Frames before number ``draw_from`` (0: the reset's) are not drawn (``image`` None): drawing costs more than
    flying, so a figure that needs the end of an episode flies it once to find the frames, then draws only those.

    While a frame is yielded the env stands at it (``env.unwrapped.snapshot()`` is that frame's truth).
    """
    obs, _ = env.reset(seed=seed)
    state = policy.reset_state(policy.initial_state(1), np.ones(1, dtype=bool))
    yield RenderedFrame(env.render() if draw_from <= 0 else None, {}, False, False)
    t = 0
    while True:
        a, state = policy.act(obs[None], state, explore=False, world=env.unwrapped.world)
        obs, _, terminated, truncated, info = env.step(int(np.asarray(a).reshape(-1)[0]))
        t += 1
        yield RenderedFrame(env.render() if t >= draw_from else None, info, terminated, truncated)
        if terminated or truncated:
            return
