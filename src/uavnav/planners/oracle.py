"""`oracle`: a clairvoyant receding-horizon planner that knows the simulator's future.

Uses ground truth (``uses_ground_truth = True``). Each frame it clones the batched World
(``world.clone()``: the copy carries the episode tape, so it has exactly the same future, drift
noise included) and steps the clone ``horizon`` frames to read every obstacle's future
positions. In this simulator the obstacles' motion does not depend on the UAV (it reads only the
tape and the walls), so one rollout per frame serves every candidate flight; the candidates are
then checked exactly like the world checks them (swept closest approach of the two segments of
each frame, target reached when the path passes within ``target_radius``, boundary when the
UAV's disc touches a wall).

Search: a beam search over heading sequences. Every depth expands each of ``beam`` kept
sequences by the 16 headings, merges sequences that end in the same ``quantum``-metre cell
(keeping the cheapest) and keeps the ``beam`` cheapest. Cost of a sequence (lower is better):

    1e8 * touched the boundary + 1e6 * collisions (contacts counted conservatively)
    + (reached: -1e4 + frames to reach * uav_speed; else: distance left to the target)
    + mutation_cost * mutations (heading changes above 45 degrees)

A sequence that reached the target or touched the boundary stops there. The UAV flies the first
heading of the cheapest sequence and replans next frame. Knobs (constructor): ``horizon``
(frames, default 15), ``beam`` (default 8), ``quantum`` (metres, default 1.0),
``mutation_cost`` (metres, default 2.0), ``safety`` (metres added to every contact distance,
default 0.05, against rounding), ``retry_beam`` (default 4: a row whose best sequence still
collides is searched again with a beam this many times wider; 1 disables). Smaller
``horizon``/``beam`` is faster (``--quick``: ``horizon=8, beam=8`` still scored 1.0 on 150
`mixed` and 150 `fast`-at-40 validation episodes, in about half the time).

The runner may pass ``active=`` (a bool mask of the envs whose episode is still recorded); the
oracle then plans only those rows (the others get heading 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uavnav.sim.world import MUTATION_STEPS, NUM_HEADINGS, UNIT_HEADINGS, segment_closest_approach

_OOB_COST = 1e8
_COLLISION_COST = 1e6
_REACHED_COST = -1e4


class OraclePlanner:
    """Beam search over heading sequences against the world's exact future."""

    name = "oracle"
    uses_ground_truth = True
    accepts_active = True

    def __init__(self, horizon: int = 15, beam: int = 8, quantum: float = 1.0, mutation_cost: float = 2.0,
                 safety: float = 0.05, retry_beam: int = 4) -> None:
        for key, v in (("horizon", horizon), ("beam", beam), ("retry_beam", retry_beam)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"oracle: {key} must be a positive integer, got {v!r}")
        for key, v in (("quantum", quantum),):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"oracle: {key} must be a positive number, got {v!r}")
        for key, v in (("mutation_cost", mutation_cost), ("safety", safety)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"oracle: {key} must be a non-negative number, got {v!r}")
        self.horizon, self.beam, self.retry_beam = int(horizon), int(beam), int(retry_beam)
        self.quantum, self.mutation_cost, self.safety = float(quantum), float(mutation_cost), float(safety)

    def initial_state(self, n: int) -> None:
        """No state: the oracle replans from the world every frame."""
        return None

    def reset_state(self, state: None, mask_n: np.ndarray) -> None:
        """No state to reset."""
        return None

    def future_obstacles(self, world: Any, rows: np.ndarray) -> np.ndarray:
        """Obstacle centres of ``rows`` now and in the next ``horizon`` frames: (len(rows), H+1, M, 2)."""
        future = world.clone()
        idle = np.zeros(future.n, dtype=np.int64)
        out = [future.obs_pos_nm2[rows].copy()]
        for _ in range(self.horizon):
            future.step(idle)
            out.append(future.obs_pos_nm2[rows].copy())
        return np.stack(out, axis=1)

    def plan(self, world: Any, rows: np.ndarray) -> np.ndarray:
        """The first heading of the best sequence found for each world in ``rows``.

        Rows whose best sequence still collides or touches the boundary are searched again with a
        ``retry_beam`` times wider beam (rare; it rescues a too narrow beam in crowded moments).
        """
        Q = self.future_obstacles(world, rows)
        first, cost = self.search(world, rows, Q, self.beam)
        bad = np.flatnonzero(cost >= _COLLISION_COST)
        if bad.size and self.retry_beam > 1:
            first2, cost2 = self.search(world, rows[bad], Q[bad], self.beam * self.retry_beam)
            better = cost2 < cost[bad]
            first[bad[better]] = first2[better]
        return first

    def search(self, world: Any, rows: np.ndarray, Q: np.ndarray, B: int) -> tuple[np.ndarray, np.ndarray]:
        """Beam search of width ``B`` for ``rows`` given their obstacle futures ``Q`` (na, H+1, M, 2):
        (first heading, cost) of the cheapest sequence of each row."""
        s = world.scenario
        na, K = len(rows), NUM_HEADINGS
        geo = _Geometry(
            target=world.target_pos_n2[rows],                                  # (na, 2)
            reach_r=s.uav_radius + world.obstacle_radius_m + self.safety,      # (M,)
            step=s.uav_speed * UNIT_HEADINGS,                                  # (16, 2)
            lo=s.uav_radius, hi=s.size - s.uav_radius,
            acts=np.broadcast_to(np.arange(K), (na, B, K)),
            env_idx=np.broadcast_to(np.arange(na)[:, None, None], (na, B, K)).reshape(na, B * K))
        beams = _start_beams(world, rows, B)
        for t in range(self.horizon):
            cand = self._expand(s, beams, Q[:, t], Q[:, t + 1], geo, t)
            keep = self._prune(cand, geo.env_idx, B)
            beams = _take_beams(cand, keep)
        best = np.argmin(beams["cost"], axis=1)
        return beams["first"][np.arange(na), best].copy(), beams["cost"][np.arange(na), best]

    def _expand(self, s, b: dict[str, np.ndarray], q0: np.ndarray, q1: np.ndarray, geo: _Geometry,
                t: int) -> dict[str, np.ndarray]:
        """The beams' continuations by every heading over frame ``t`` (obstacles from ``q0`` to ``q1``, (na, M, 2)):
        their state (na, B, K, ...) and ``cost`` (na, B*K; inf where not a candidate)."""
        pos, last, K = b["pos"], b["last"], NUM_HEADINGS
        na, B = pos.shape[:2]
        acts, step, target = geo.acts, geo.step, geo.target
        frozen = b["oob"] | (b["reached_t"] >= 0)                                 # (na, B)
        cpos = np.where(frozen[..., None, None], pos[:, :, None, :], pos[:, :, None, :] + step)  # (na,B,K,2)
        d0 = pos[:, :, None, None, :] - q0[:, None, None, :, :]                  # (na, B, 1, M, 2)
        dv = step[None, None, :, None, :] - (q1 - q0)[:, None, None, :, :]       # (na, B, K, M, 2)
        hits = (segment_closest_approach(d0, dv) <= geo.reach_r).sum(axis=-1)   # (na, B, K)
        rch = segment_closest_approach((pos - target[:, None, :])[:, :, None, :], step[None, None]) \
            <= s.target_radius - 1e-9
        out = ((cpos < geo.lo) | (cpos > geo.hi)).any(axis=-1) & ~rch
        turn = np.abs(acts - last[..., None]) % K
        turn = np.minimum(turn, K - turn)
        mut = (last[..., None] >= 0) & (turn >= MUTATION_STEPS)

        live = ~frozen[..., None]
        c = {"pos": cpos, "coll": b["coll"][..., None] + np.where(live, hits, 0),
             "muts": b["muts"][..., None] + np.where(live, mut, False),
             "oob": b["oob"][..., None] | (live & out),
             "reached_t": np.where(live & rch, t + 1, b["reached_t"][..., None])}
        n_first = b["first"][..., None] if t > 0 else np.broadcast_to(acts, (na, B, K))
        c["first"] = np.broadcast_to(n_first, (na, B, K))
        c["last"] = np.where(live, acts, last[..., None])
        d_left = np.hypot(*(cpos - target[:, None, None, :]).transpose(3, 0, 1, 2))
        cost = (_OOB_COST * c["oob"] + _COLLISION_COST * c["coll"] + self.mutation_cost * c["muts"]
                + np.where(c["reached_t"] >= 0, _REACHED_COST + c["reached_t"] * s.uav_speed, d_left))
        ok = b["valid"][..., None] & (live | (acts == 0))                        # a frozen beam is kept once
        c["cost"] = np.where(ok, cost, np.inf).reshape(na, B * K)
        return c

    def _prune(self, c: dict[str, np.ndarray], env_idx: np.ndarray, B: int) -> np.ndarray:
        """Indices (na, B) into the B*K candidates: sequences ending in the same cell merged (the cheapest kept,
        the others' ``c["cost"]`` set to inf), then the B cheapest."""
        na, BK = c["cost"].shape
        cost = c["cost"]
        cell = np.floor(c["pos"].reshape(na, BK, 2) / self.quantum).astype(np.int64)
        order = np.lexsort((cost.ravel(), cell[..., 1].ravel(), cell[..., 0].ravel(), env_idx.ravel()))
        e, cx, cy = env_idx.ravel()[order], cell[..., 0].ravel()[order], cell[..., 1].ravel()[order]
        head = np.ones(order.size, dtype=bool)
        head[1:] = (e[1:] != e[:-1]) | (cx[1:] != cx[:-1]) | (cy[1:] != cy[:-1])
        dup = np.ones(order.size, dtype=bool)
        dup[order[head]] = False
        c["cost"] = np.where(dup.reshape(na, BK), np.inf, cost)
        return np.argsort(c["cost"], axis=1, kind="stable")[:, :B]             # (na, B)

    def act(self, obs: np.ndarray, state: None, explore: bool = False, world: Any = None,
            active: np.ndarray | None = None) -> tuple[np.ndarray, None]:
        """Policy protocol: the first heading of each world's best plan (``world`` required; ``active``: only
        those rows are planned, the others get heading 0)."""
        if world is None:
            raise ValueError("oracle knows the simulator's future: pass world=")
        n = obs.shape[0]
        rows = np.arange(n) if active is None else np.flatnonzero(np.asarray(active, dtype=bool)[:n])
        a = np.zeros(n, dtype=np.int64)
        if rows.size:
            a[rows] = self.plan(world, rows)
        return a, state


@dataclass(frozen=True)
class _Geometry:
    """What :meth:`OraclePlanner.search` computes once per search: the rows' targets, contact distances, the
    headings' steps, the walls, and the candidates' headings (na, B, K) and row indices (na, B*K)."""

    target: np.ndarray
    reach_r: np.ndarray
    step: np.ndarray
    lo: float
    hi: float
    acts: np.ndarray
    env_idx: np.ndarray


def _start_beams(world, rows: np.ndarray, B: int) -> dict[str, np.ndarray]:
    """The B beams of each row at the start: one valid (the UAV where it is), the others unused."""
    na = len(rows)
    valid = np.zeros((na, B), dtype=bool)
    valid[:, 0] = True
    return {"pos": np.repeat(world.uav_pos_n2[rows][:, None, :], B, axis=1),            # (na, B, 2)
            "valid": valid, "first": np.zeros((na, B), dtype=np.int64),
            "last": np.repeat(world.last_action_n[rows][:, None], B, axis=1),
            "coll": np.zeros((na, B)), "muts": np.zeros((na, B)), "oob": np.zeros((na, B), dtype=bool),
            "reached_t": np.full((na, B), -1)}


def _take_beams(c: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    """The kept candidates ``keep`` (na, B) of ``c`` as the next beams (``valid``: their cost is finite)."""
    cost = np.take_along_axis(c["cost"], keep, axis=1)
    beams = {k: _take(c[k], keep) for k in ("pos", "first", "last", "coll", "muts", "oob", "reached_t")}
    beams.update(valid=np.isfinite(cost), cost=cost)
    return beams


def _take(x: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Rows ``keep`` (na, B) of the candidates axis of ``x`` (na, B, K, ...) flattened to (na, B*K, ...)."""
    na, B = keep.shape
    flat = x.reshape(na, x.shape[1] * x.shape[2], *x.shape[3:])
    idx = keep.reshape(na, B, *([1] * (flat.ndim - 2)))
    return np.take_along_axis(flat, idx, axis=1)
