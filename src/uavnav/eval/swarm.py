"""The swarm episode runner: airspaces of N UAVs flown by one policy on the batched swarm, one result per UAV.

:func:`run_swarm_episodes` flies ``episodes`` airspaces, ``num_envs`` at a time, on one
:class:`uavnav.swarm.core.SwarmAirspace`; every UAV is one row of the policy's batch (E * N rows, UAV u of airspace
i at row i * N + u), so a single-UAV policy (greedy, track, a trained model) flies each UAV unchanged. Airspace k of
an evaluation with seed S is reset with :func:`uavnav.eval.runner.eval_seed` (S, k), as episode k of the single
runner, so one UAV (``num_uavs=1``) flies exactly the single runner's episodes. Each batch starts with a fresh
policy state for all its rows and runs until every UAV has left; the rows of UAVs that left keep being passed
(their actions are ignored by the swarm), and a policy with ``accepts_active = True`` gets ``active=`` (the flat
mask of the UAVs still flying) to skip them.

What a policy is given besides the observations (the Policy protocol, :mod:`uavnav.planners.base`):

- ``uses_shared = True``: ``shared=``, the :class:`uavnav.swarm.sharing.SharedEchoes` delivered this frame, one row
  per UAV (points (R, M, 2), spread (R, M), valid (R, M)); none on an airspace's first frame or without
  ``share_range``.
- ``uses_ground_truth = True`` (``vo``, ``oracle``): ``world=``, a :class:`SwarmView` of the airspaces as rows (every
  UAV's position and the obstacles of its airspace, and the other UAVs as ``peer_*`` arrays, which ``vo`` avoids as
  moving bodies with the reciprocal rule). Other policies get ``world=None``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from uavnav.eval.metrics import summarize
from uavnav.eval.runner import MAX_BATCH, SEEDS_PER_EVAL, _check_int, eval_seed
from uavnav.sim.scenarios import MODES, Scenario, check_choice, make_scenario
from uavnav.swarm.core import METRIC_KEYS, SwarmAirspace, metrics_of
from uavnav.swarm.sharing import SharedEchoes, check_share_range, no_echoes, others


class SwarmView:
    """A ground-truth view of E airspaces of N UAVs as E * N rows (row i * N + u: UAV u of airspace i), with the
    names the single World's readers use (``uav_pos_n2``, ``obs_pos_nm2``, ...), and the other UAVs of each row's
    airspace (``peer_pos_nk2``, ``peer_active_nk``: (R, N - 1, ...), in index order, the row's own UAV skipped).

    ``peer_reciprocal`` is True: every UAV of the airspace flies the same policy. :meth:`clone` and :meth:`step`
    advance a copy's obstacles (what a planner that looks ahead, the oracle, reads); the UAVs do not move there.
    """

    peer_reciprocal = True

    def __init__(self, world: Any) -> None:
        self.world = world
        self.scenario = world.scenario
        self.num_uavs = world.n
        self.n = world.e * world.n
        self.m = world.m
        self.obstacle_radius_m = world.obstacle_radius_m
        self.obstacle_speed_m = world.obstacle_speed_m
        self._others = others(world.n)

    def _rows(self, x: np.ndarray) -> np.ndarray:
        """(E, N, ...) as (E * N, ...)."""
        return x.reshape(self.n, *x.shape[2:])

    def _per_row(self, x: np.ndarray) -> np.ndarray:
        """A per-airspace (E, ...) array repeated for each of its UAVs: (E * N, ...)."""
        return np.repeat(x, self.num_uavs, axis=0)

    @property
    def uav_pos_n2(self) -> np.ndarray:
        return self._rows(self.world.uav_pos_en2)

    @property
    def target_pos_n2(self) -> np.ndarray:
        return self._rows(self.world.target_pos_en2)

    @property
    def last_action_n(self) -> np.ndarray:
        return self._rows(self.world.last_action_en)

    @property
    def obs_pos_nm2(self) -> np.ndarray:
        return self._per_row(self.world.obs_pos_em2)

    @property
    def obs_vel_nm2(self) -> np.ndarray:
        return self._per_row(self.world.obs_vel_em2)

    @property
    def peer_pos_nk2(self) -> np.ndarray:
        return self._rows(self.world.uav_pos_en2[:, self._others])

    @property
    def peer_active_nk(self) -> np.ndarray:
        return self._rows(self.world.active_en[:, self._others])

    def clone(self) -> SwarmView:
        """An independent copy (same future: the episode tapes are copied too)."""
        return SwarmView(copy.deepcopy(self.world))

    def step(self, actions_n: np.ndarray | None = None) -> None:
        """Advance the obstacles one frame (the UAVs stay; ``actions_n`` is not read)."""
        w = self.world
        w.obs_pos_em2, w.obs_vel_em2, heading = w._move_obstacles()
        w.obs_heading_em = np.arctan2(np.sin(heading), np.cos(heading))
        w.frame_e = w.frame_e + 1


def run_swarm_episodes(policy: Any, scenario: str | Scenario = "mixed", num_uavs: int = 4,
                       share_range: float | None = None, mode: str = "validation", episodes: int = 150,
                       seed: int = 0, num_envs: int | None = None, record: bool = False, snapshots: bool = False,
                       seeds: Sequence[int] | None = None, **overrides: Any) -> list[dict]:
    """Fly ``episodes`` airspaces of ``num_uavs`` UAVs with ``policy`` and return one dict per UAV-episode, by
    airspace then UAV: ``episode`` (k), ``seed`` (its reset seed), ``uav`` (u), the swarm's metrics
    (:data:`uavnav.swarm.core.METRIC_KEYS`: ``collisions`` with obstacles, ``uav_collisions``, ``path_length``,
    ``mutations``, ``reached``, ``success``, ``frames``), ``timeout`` and ``out_of_bounds``.

    ``share_range`` (None, metres or inf) shares the UAVs' echoes (:mod:`uavnav.swarm.sharing`); ``num_envs``:
    airspaces flown at once (default all, at most ``MAX_BATCH // num_uavs``; the results do not depend on it);
    ``record``: also ``trajectory`` ((frames + 1, 2) centres, start first), ``actions`` and ``target_pos``;
    ``snapshots``: also ``snapshots``, the airspace's ground truth before the first and after every frame (one list
    shared by its UAVs); ``seeds``: explicit reset seeds, one airspace each; ``overrides``: scenario fields.
    """
    check_choice("mode", mode, MODES)
    seed = _check_int("seed", seed, 0)
    sc = make_scenario(scenario, **overrides)
    share = check_share_range(share_range)
    if seeds is not None:
        seed_list = [_check_int("seeds[k]", v, 0) for v in seeds]
        if not seed_list:
            raise ValueError("seeds must not be empty")
    else:
        seed_list = [eval_seed(seed, k) for k in range(_check_int("episodes", episodes, 1, SEEDS_PER_EVAL))]
    probe = SwarmAirspace(sc, 1, num_uavs, mode)                   # checks num_uavs against the scenario
    default = max(1, MAX_BATCH // probe.num_uavs)
    batch = min(len(seed_list), default if num_envs is None else _check_int("num_envs", num_envs, 1))
    out: list[dict] = []
    for start in range(0, len(seed_list), batch):
        ks = list(range(start, min(start + batch, len(seed_list))))
        swarm = SwarmAirspace(sc, len(ks), probe.num_uavs, mode, share_range=share)
        out.extend(_fly_batch(swarm, policy, [seed_list[k] for k in ks], ks, record, snapshots))
    return out


class _Log:
    """What one batch records: each UAV's trail and headings (``record``), each airspace's snapshots
    (``snapshots``), and the UAV-episode dicts as the UAVs end."""

    def __init__(self, world: Any, seeds: list[int], ks: list[int], record: bool, snapshots: bool) -> None:
        e, n = world.e, world.n
        self.world, self.seeds, self.ks, self.record = world, seeds, ks, record
        self.trails = [[[world.uav_pos_en2[i, u].copy()] for u in range(n)] for i in range(e)] if record else None
        self.acts: list[list[list[int]]] = [[[] for _ in range(n)] for _ in range(e)]
        self.snaps = [[world.snapshot(i)] for i in range(e)] if snapshots else None
        self.targets = world.target_pos_en2.copy()
        self.results: dict[tuple[int, int], dict] = {}

    def frame(self, actions: np.ndarray, acted: np.ndarray) -> None:
        """After a step: the flown UAVs' new positions and headings, the flown airspaces' snapshots."""
        if self.record:
            for i, u in zip(*np.nonzero(acted)):
                self.acts[i][u].append(int(actions[i, u]))
                self.trails[i][u].append(self.world.uav_pos_en2[i, u].copy())
        if self.snaps is not None:
            for i in np.flatnonzero(acted.any(axis=1)):
                self.snaps[i].append(self.world.snapshot(i))

    def ended(self, swarm: SwarmAirspace, term: np.ndarray, trunc: np.ndarray, info: dict) -> None:
        """The dicts of the UAVs whose episode ended in this step."""
        metrics = swarm.episode_metrics()
        for i, u in zip(*np.nonzero(term | trunc)):
            ep = {"episode": self.ks[i], "seed": self.seeds[i], "uav": int(u), **metrics_of(metrics, i, u),
                  "timeout": bool(trunc[i, u]), "out_of_bounds": bool(info["out_of_bounds"][i, u])}
            if self.record:
                ep.update(trajectory=np.array(self.trails[i][u]), target_pos=self.targets[i, u].copy(),
                          actions=np.array(self.acts[i][u], dtype=np.int64))
            if self.snaps is not None:
                ep["snapshots"] = self.snaps[i]
            self.results[(int(i), int(u))] = ep

    def episodes(self) -> list[dict]:
        """The UAV-episode dicts, by airspace then UAV."""
        return [self.results[key] for key in sorted(self.results)]


def _fly_batch(swarm: SwarmAirspace, policy: Any, seeds: list[int], ks: list[int], record: bool,
               snapshots: bool) -> list[dict]:
    """Fly one airspace per seed on ``swarm`` until every UAV has left; the UAV-episode dicts, by airspace and UAV."""
    e, n, w = swarm.num_envs, swarm.num_uavs, swarm.world
    swarm.seed(seeds)
    obs = swarm.reset(np.arange(e))
    rows = e * n
    state = policy.reset_state(policy.initial_state(rows), np.ones(rows, dtype=bool))
    shared = no_echoes(e, n, swarm.scenario.num_sectors).flat()
    wants_active = bool(getattr(policy, "accepts_active", False))
    wants_shared = bool(getattr(policy, "uses_shared", False))
    view = SwarmView(w) if getattr(policy, "uses_ground_truth", False) else None
    log = _Log(w, seeds, ks, record, snapshots)
    while w.active_en.any():
        kw: dict[str, Any] = {}
        if wants_active:
            kw["active"] = w.active_en.reshape(-1).copy()
        if wants_shared:
            kw["shared"] = shared
        a, state = policy.act(obs.reshape(rows, -1), state, explore=False, world=view, **kw)
        a = np.asarray(a, dtype=np.int64).reshape(e, n)
        obs, _, term, trunc, info = swarm.step(a)
        if swarm.share_range is not None:
            shared = SharedEchoes(info["shared_points"], info["shared_spread"], info["shared_valid"]).flat()
        log.frame(a, info["acted"])
        if (term | trunc).any():
            log.ended(swarm, term, trunc, info)
    return log.episodes()


def share_range_label(share_range: float | None) -> float | str | None:
    """``share_range`` as JSON holds it: None, a number of metres, or the string ``"inf"``."""
    if share_range is None:
        return None
    return "inf" if math.isinf(share_range) else float(share_range)


def summarize_swarm(episodes: Sequence[dict], num_uavs: int, share_range: float | None = None) -> dict[str, Any]:
    """:func:`uavnav.eval.metrics.summarize` of the UAV-episodes (SR, collisions with obstacles, UAV collisions,
    PL, MN, timeouts, with their intervals), with ``uavs``, ``share_range`` (:func:`share_range_label`) and
    ``airspaces`` (the airspaces flown; ``episodes`` counts the UAV-episodes)."""
    out = summarize(episodes)
    out.update(uavs=int(num_uavs), share_range=share_range_label(share_range),
               airspaces=len({(e["episode"], e["seed"]) for e in episodes}))
    return out


def render_swarm(policy: Any, scenario: Scenario, num_uavs: int, seed: int, share_range: float | None = None,
                 mode: str = "validation", fps: int = 20, out: str | Any = "run.gif") -> dict[str, Any]:
    """Fly one airspace of ``num_uavs`` UAVs (reset seed ``seed``) and write it to ``out`` as an animation, every
    UAV's trail in its own colour (:func:`uavnav.sim.render.draw_swarm`); ``uav_metrics`` (one dict per UAV), the
    totals (``reached``, ``success``, ``collisions``, ``uav_collisions``), ``frames`` and ``out``."""
    from uavnav.sim.render import draw_swarm, save_animation, to_array

    eps = run_swarm_episodes(policy, scenario, num_uavs, share_range=share_range, mode=mode, seeds=[seed],
                             record=True, snapshots=True)
    snaps, cover = eps[0]["snapshots"], scenario.cover_target_from
    frames = []
    for t, snap in enumerate(snaps):
        trails = [e["trajectory"][: min(t, e["frames"]) + 1] for e in eps]
        covered = cover >= 0 and snap["frame"] >= cover
        frames.append(to_array(draw_swarm(snap, trails, covered=covered, caption=str(getattr(policy, "name", "")))))
    path = save_animation(frames, out, fps=fps)
    per_uav = [{k: e[k] for k in ("uav", *METRIC_KEYS, "timeout", "out_of_bounds")} for e in eps]
    return {"uavs": len(eps), "share_range": share_range_label(check_share_range(share_range)),
            "uav_metrics": per_uav, **{k: int(sum(m[k] for m in per_uav)) for k in
                                       ("reached", "success", "collisions", "uav_collisions")},
            "frames": len(snaps) - 1, "out": str(path)}
