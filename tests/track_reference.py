"""A per-world numpy reference of the `track` front end: the definitions, written plainly, that the batched
:class:`uavnav.planners.tracker.Tracker` (the product's one implementation) is tested against.

Each world is an object with its own track list; every stage is the textbook operation on it (a Python walk round
the sectors for the grouping, ``np.linalg.inv`` for the Kalman gain, a sort of every pair's Mahalanobis cost for
the greedy association, the world's own ``segment_closest_approach`` for the clearance). Slow and obviously right:
``tests/test_track_graph.py`` compares the two frame by frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavnav.planners.greedy import GreedyPlanner
from uavnav.planners.track import wall_scale
from uavnav.sim.sensors import num_sectors_of, readings
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS, segment_closest_approach


@dataclass
class _Env:
    """One env's tracker: dead-reckoned position, absolute offset per axis, tracks."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    origin: list = field(default_factory=lambda: [None, None])   # absolute coordinate of the start, per axis
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))      # (T, 4) track means
    p: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))   # (T, 4, 4) covariances
    misses: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    last: int = -1
    clear: np.ndarray | None = None      # the last frame's worst clearance per heading (m)
    heard: bool = False                  # shared echoes came this frame (the tracks are kept out to share_keep)


@dataclass
class TrackState:
    """Per env: the remembered target offset (N, 2) (greedy's) and each env's tracker."""

    offset: np.ndarray
    envs: list


class ReferenceTracker:
    """The `track` front end of each world on its own (``clearances`` then ``advance`` each frame; ``pack`` gives
    the batched tracker's state arrays)."""

    def __init__(self, diagonal: float = 500.0 * np.sqrt(2.0), uav_speed: float = 5.0, uav_radius: float = 3.0,
                 obstacle_radius: float = 1.0, size: float = 500.0, sensor_range: float = 100.0,
                 drift_std: float = 0.05, horizon: int = 5, margin: float = 1.5, widen: float = 2.0,
                 widen_cap: float = 8.0, gate: float = 16.0, birth_vel_std: float = 15.0, q_floor: float = 0.3,
                 range_std: float = 0.3, group_tol: float = 3.0, wall_tol: float = 0.3, max_misses: int = 1,
                 wall_frames: int = 2, share_std: float = 1.0, share_keep: float = 400.0, max_tracks: int = 32) -> None:
        self.target = GreedyPlanner(diagonal=diagonal, uav_speed=uav_speed)
        self.uav_speed, self.uav_radius, self.obstacle_radius = float(uav_speed), float(uav_radius), \
            float(obstacle_radius)
        self.size, self.range, self.drift_std = float(size), float(sensor_range), float(drift_std)
        self.horizon, self.margin, self.widen, self.widen_cap = int(horizon), float(margin), float(widen), \
            float(widen_cap)
        self.gate, self.birth_vel_std, self.q_floor, self.range_std = float(gate), float(birth_vel_std), \
            float(q_floor), float(range_std)
        self.group_tol, self.wall_tol, self.max_misses, self.wall_frames = float(group_tol), float(wall_tol), \
            int(max_misses), int(wall_frames)
        self.share_std, self.share_keep, self.max_tracks = float(share_std), float(share_keep), int(max_tracks)
        self._tables: dict[int, tuple] = {}

    # ------------------------------------------------------------ policy protocol
    def initial_state(self, n: int) -> TrackState:
        """n envs at an episode start: no target memory, no tracks, no walls fixed."""
        return TrackState(self.target.initial_state(n), [_Env() for _ in range(n)])

    def reset_state(self, state: TrackState, mask_n: np.ndarray) -> TrackState:
        """``state`` with the envs where ``mask_n`` is True back at an episode start."""
        mask = np.asarray(mask_n, dtype=bool)
        envs = [(_Env() if mask[i] else e) for i, e in enumerate(state.envs)]
        return TrackState(self.target.reset_state(state.offset, mask), envs)

    def act(self, obs: np.ndarray, state: TrackState, explore: bool = False, world: Any = None,
            active: np.ndarray | None = None, shared: Any = None) -> tuple[np.ndarray, TrackState]:
        """Policy protocol from the sensors alone (``world`` is not read; ``active``: only those rows are
        flown, the others get heading 0 and keep their tracks; ``shared``: other UAVs' echoes, as
        :meth:`clearances` takes them)."""
        x, num_sectors = self._check(obs)
        n = x.shape[0]
        off = self.target.target_offset(obs, state.offset)
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        rows = range(n) if active is None else np.flatnonzero(np.asarray(active, dtype=bool)[:n])
        a = np.zeros(n, dtype=np.int64)
        envs = list(state.envs)
        for i in rows:
            e = envs[i]
            clear = self._assess(e, readings(x[i]) * self.range, num_sectors, _row(shared, i, num_sectors))
            a[i] = self._pick(clear, float(want[i]), e.last)
            self._advance(e, int(a[i]))
        return a, TrackState(off - self.uav_speed * UNIT_HEADINGS[a], envs)

    def clearances(self, obs: np.ndarray, state: TrackState, shared: Any = None) -> np.ndarray:
        """Take in this frame's readings and return every heading's worst clearance (N, 16), metres.

        Known walls count as -1e9. The tracks are not advanced: call :meth:`advance` with the headings
        actually flown (a teacher for a learner that flies its own headings). ``shared``: other UAVs' echoes of the
        previous frame (``.points`` (N, M, 2) relative to the UAV now, ``.spread``, ``.valid`` (N, M)), taken in
        before the readings (:meth:`_share`).
        """
        x, num_sectors = self._check(obs)
        return np.stack([self._assess(e, readings(x[i]) * self.range, num_sectors, _row(shared, i, num_sectors))
                         for i, e in enumerate(state.envs)])

    def advance(self, obs: np.ndarray, state: TrackState, actions_n: np.ndarray) -> TrackState:
        """Dead-reckon the flown headings and predict every track one frame (after :meth:`clearances`)."""
        actions_n = np.asarray(actions_n, dtype=np.int64)
        off = self.target.target_offset(obs, state.offset)
        for e, a in zip(state.envs, actions_n):
            self._advance(e, int(a))
        return TrackState(off - self.uav_speed * UNIT_HEADINGS[actions_n], list(state.envs))

    def _check(self, obs: np.ndarray) -> tuple[np.ndarray, int]:
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or num_sectors_of(x) < 4:
            raise ValueError(f"track: observations must be (N, num_sectors + 2) with num_sectors >= 4, "
                             f"got shape {x.shape}")
        return x, num_sectors_of(x)

    def _assess(self, e: _Env, r: np.ndarray, num_sectors: int, shared: tuple | None = None) -> np.ndarray:
        seen = None if shared is None else self._share(e, *shared)
        self._observe(e, r, num_sectors, seen)
        clear = self.clearance(e)
        if self.wall_frames > 0:
            ahead = e.pos[None, :] + self.wall_frames * self.uav_speed * UNIT_HEADINGS     # (16, 2)
            for axis in (0, 1):
                if e.origin[axis] is None:
                    continue
                a = ahead[:, axis] + e.origin[axis]
                clear = np.where((a >= self.uav_radius) & (a <= self.size - self.uav_radius), clear, -1e9)
        e.clear = clear
        return clear

    def _advance(self, e: _Env, a: int) -> None:
        e.last = a
        e.pos = e.pos + self.uav_speed * UNIT_HEADINGS[a]
        self._predict(e)

    # ------------------------------------------------------------ checkpoints
    @staticmethod
    def pack(state: TrackState, max_tracks: int) -> dict[str, np.ndarray]:
        """The state as fixed-size arrays with one row per env (at most ``max_tracks`` tracks each, the nearest
        kept, in their order): an agent's acting state or a checkpoint. Empty track slots have ``misses`` = -1;
        with ``max_tracks`` >= every env's track count, :meth:`unpack` gives the state back exactly."""
        n, t = len(state.envs), int(max_tracks)
        x, p = np.zeros((n, t, 4)), np.zeros((n, t, 4, 4))
        misses = np.full((n, t), -1, dtype=np.int64)
        for i, e in enumerate(state.envs):
            keep = np.arange(e.x.shape[0])
            if len(keep) > t:
                keep = np.sort(np.argsort(np.hypot(e.x[:, 0] - e.pos[0], e.x[:, 1] - e.pos[1]), kind="stable")[:t])
            k = len(keep)
            x[i, :k], p[i, :k], misses[i, :k] = e.x[keep], e.p[keep], e.misses[keep]
        return {"trk_offset": np.asarray(state.offset, dtype=np.float64).copy(),
                "trk_pos": np.array([e.pos for e in state.envs], dtype=np.float64).reshape(n, 2),
                "trk_origin": np.array([[np.nan if o is None else o for o in e.origin] for e in state.envs],
                                       dtype=np.float64).reshape(n, 2),
                "trk_last": np.array([e.last for e in state.envs], dtype=np.int64), "trk_x": x, "trk_p": p,
                "trk_misses": misses}

    @staticmethod
    def unpack(arrays: dict[str, np.ndarray]) -> TrackState:
        """Inverse of :meth:`pack` (new objects: the arrays are never changed)."""
        envs = []
        for i in range(len(arrays["trk_last"])):
            used = arrays["trk_misses"][i] >= 0
            envs.append(_Env(pos=np.array(arrays["trk_pos"][i], dtype=np.float64),
                             origin=[None if np.isnan(v) else float(v) for v in arrays["trk_origin"][i]],
                             x=np.array(arrays["trk_x"][i][used]), p=np.array(arrays["trk_p"][i][used]),
                             misses=np.array(arrays["trk_misses"][i][used]), last=int(arrays["trk_last"][i])))
        return TrackState(np.array(arrays["trk_offset"], dtype=np.float64), envs)

    # ------------------------------------------------------------ geometry tables
    def _table(self, s: int) -> tuple:
        if s not in self._tables:
            width = 2.0 * np.pi / s
            centres = width * np.arange(s)
            self._tables[s] = (width, centres, wall_scale(s))
        return self._tables[s]

    # ------------------------------------------------------------ sensing and tracking
    def _fix_walls(self, e: _Env, r: np.ndarray, scale: np.ndarray) -> None:
        """Fix an unknown absolute axis from a wall's signature in the readings."""
        for w in range(4):
            axis = w % 2
            if e.origin[axis] is not None:
                continue
            k = int(np.argmin(scale[w]))
            if r[k] >= self.range - 1e-6:
                continue
            d = r[k] / scale[w, k]
            pred = np.where(np.isfinite(scale[w]), d * np.where(np.isfinite(scale[w]), scale[w], 0.0), np.inf)
            seen = pred < self.range - 0.5
            matches = seen & (np.abs(r - pred) < self.wall_tol)
            if matches.sum() < 2 or np.any(r[seen] > pred[seen] + self.wall_tol):
                continue
            absolute = self.size - d if w < 2 else d
            e.origin[axis] = absolute - e.pos[axis]

    def _wall_pred(self, e: _Env, scale: np.ndarray) -> np.ndarray:
        """Predicted wall distance per sector (inf where the wall's axis is not yet fixed)."""
        out = np.full(scale.shape[1], np.inf)
        for w in range(4):
            axis = w % 2
            if e.origin[axis] is None:
                continue
            a = e.origin[axis] + e.pos[axis]
            perp = max(self.size - a, 0.0) if w < 2 else max(a, 0.0)
            out = np.minimum(out, np.where(np.isfinite(scale[w]), perp * np.where(np.isfinite(scale[w]), scale[w], 0.0),
                                           np.inf))
        return out

    def _detections(self, r: np.ndarray, obstacle: np.ndarray, s: int, width: float):
        """Centres (D, 2) relative to the UAV, their covariances (D, 2, 2) and bearing spans (D, 3) from the
        obstacle sectors: (lo, hi, range) of a one-sector detection's bearing interval, NaN bounds otherwise."""
        ks = np.flatnonzero(obstacle)
        if ks.size == 0:
            return np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 3))
        groups: list[list[int]] = []
        if ks.size == s:
            groups = [[int(k)] for k in ks]
        else:
            start = int(np.flatnonzero(~obstacle)[0])               # walk the circle from a free sector
            cur: list[int] = []
            for j in range(1, s + 1):
                k = (start + j) % s
                if obstacle[k] and cur and abs(r[k] - r[cur[-1]]) < self.group_tol:
                    cur.append(k)
                elif obstacle[k]:
                    if cur:
                        groups.append(cur)
                    cur = [k]
                else:
                    if cur:
                        groups.append(cur)
                    cur = []
            if cur:
                groups.append(cur)
        zs, rs, spans = [], [], []
        for g in groups:
            near = min(g, key=lambda k: r[k])
            dist = r[near] + self.obstacle_radius
            half = math.asin(min(self.obstacle_radius / max(dist, 1e-9), 1.0))     # the disc's angular radius
            if len(g) == 2:
                k0, k1 = g
                # shared edge between consecutive sectors k0 and k1 (k1 = k0 + 1 mod s)
                bearing = (k0 + 0.5) * width if (k0 + 1) % s == k1 else (k1 + 0.5) * width
                sb = max(half, 1e-3) / math.sqrt(3.0)
                spans.append([np.nan, np.nan, dist])
            else:
                bearing = near * width
                sb = width / math.sqrt(12.0)
                spans.append([bearing - 0.5 * width - half, bearing + 0.5 * width + half, dist])
            c, sn = math.cos(bearing), math.sin(bearing)
            rot = np.array([[c, -sn], [sn, c]])
            cov = rot @ np.diag([self.range_std ** 2, (dist * sb) ** 2 + self.range_std ** 2]) @ rot.T
            zs.append([dist * c, dist * sn])
            rs.append(cov)
        return np.array(zs), np.array(rs), np.array(spans)

    def _observe(self, e: _Env, r: np.ndarray, s: int, seen: np.ndarray | None = None) -> None:
        width, _, scale = self._table(s)
        self._fix_walls(e, r, scale)
        wall = self._wall_pred(e, scale)
        obstacle = (r < self.range - 1e-6) & (r < wall - self.wall_tol)
        z_rel, rz, spans = self._detections(r, obstacle, s, width)
        z = z_rel + e.pos[None, :]
        t, d = e.x.shape[0], z.shape[0]
        used_t = np.zeros(t, dtype=bool)
        used_d = np.zeros(d, dtype=bool)
        if t and d:
            nu = z[None, :, :] - e.x[:, None, :2]                                  # (T, D, 2)
            sm = e.p[:, None, :2, :2] + rz[None]                                   # (T, D, 2, 2)
            cost = np.einsum("tdi,tdij,tdj->td", nu, np.linalg.inv(sm), nu)
            order = np.argsort(cost, axis=None)
            for flat in order:
                ti, di = divmod(int(flat), d)
                if cost[ti, di] > self.gate:
                    break
                if used_t[ti] or used_d[di]:
                    continue
                used_t[ti] = used_d[di] = True
                self._update(e, ti, z[di], rz[di])
        e.misses = np.where(used_t if seen is None else used_t | seen, 0, e.misses + 1)
        keep = e.misses <= self.max_misses
        nb = int((~used_d).sum()) if d else 0
        if d and (~used_d).any():
            xb = np.zeros((nb, 4))
            xb[:, :2] = z[~used_d]
            pb = np.zeros((nb, 4, 4))
            pb[:, :2, :2] = rz[~used_d]
            pb[:, 2, 2] = pb[:, 3, 3] = self.birth_vel_std ** 2
            e.x = np.concatenate([e.x[keep], xb])
            e.p = np.concatenate([e.p[keep], pb])
            e.misses = np.concatenate([e.misses[keep], np.zeros(nb, dtype=np.int64)])
        else:
            e.x, e.p, e.misses = e.x[keep], e.p[keep], e.misses[keep]

    @staticmethod
    def _update(e: _Env, ti: int, z: np.ndarray, rz: np.ndarray) -> None:
        x, p = e.x[ti], e.p[ti]
        s = p[:2, :2] + rz
        k = p[:, :2] @ np.linalg.inv(s)                                            # (4, 2)
        e.x[ti] = x + k @ (z - x[:2])
        p = p - k @ p[:2, :]
        e.p[ti] = 0.5 * (p + p.T)

    def _predict(self, e: _Env) -> None:
        """Advance every track one frame (constant velocity, drift noise, mirrored at known walls)."""
        if e.x.shape[0] == 0:
            return
        f = np.eye(4)
        f[0, 2] = f[1, 3] = 1.0
        x = e.x @ f.T
        p = f[None] @ e.p @ f.T[None]
        speed = np.hypot(x[:, 2], x[:, 3])
        qv = (speed * self.drift_std + self.q_floor) ** 2
        p[:, 2, 2] += qv
        p[:, 3, 3] += qv
        lo, hi = self.obstacle_radius, self.size - self.obstacle_radius
        for axis in (0, 1):
            if e.origin[axis] is None:
                continue
            a = x[:, axis] + e.origin[axis]
            over, under = a > hi, a < lo
            flip = over | under
            if flip.any():
                a = np.where(over, 2 * hi - a, np.where(under, 2 * lo - a, a))
                x[:, axis] = a - e.origin[axis]
                x[flip, 2 + axis] *= -1.0
        dist = np.hypot(x[:, 0] - e.pos[0], x[:, 1] - e.pos[1])
        far = dist > self.range + 2 * self.obstacle_radius + 25.0
        if e.heard:                       # shared echoes came this frame: every track kept out to share_keep
            far &= ~(dist <= max(self.share_keep, self.range + 2 * self.obstacle_radius + 25.0))
            e.heard = False
        e.x, e.p, e.misses = x[~far], p[~far], e.misses[~far]

    # ------------------------------------------------------------ shared echoes
    def _drift(self, v: np.ndarray) -> np.ndarray:
        """The prediction's drift noise Q (4, 4) of a track moving at ``v``."""
        q = np.zeros((4, 4))
        q[2, 2] = q[3, 3] = (np.hypot(v[0], v[1]) * self.drift_std + self.q_floor) ** 2
        return q

    @staticmethod
    def _update0(x: np.ndarray, p: np.ndarray, z: np.ndarray, rz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The textbook Kalman update of a position measurement ``z`` with covariance ``rz``."""
        k = p[:, :2] @ np.linalg.inv(p[:2, :2] + rz)
        p = p - k @ p[:2, :]
        return x + k @ (z - x[:2]), 0.5 * (p + p.T)

    def _share(self, e: _Env, points: np.ndarray, spread: np.ndarray, valid: np.ndarray, axis: np.ndarray
               ) -> np.ndarray:
        """Take in other UAVs' echoes of the previous frame before this frame's readings; returns which tracks they
        updated (seen: no miss this frame); with any echo, the prediction keeps every track out to share_keep
        metres (:meth:`_predict`). Each point is a measurement of where its obstacle's centre was one frame
        ago: z = pos + point + obstacle_radius along the sender's ray ``axis`` (unit, or 0: not known), covariance
        range_std^2 + share_std^2 along the ray, spread^2 / 3 + share_std^2 across it. Every track is retrodicted one
        frame (the last prediction undone: F^-1 x, F^-1 (P - Q) F^-T), each point takes its cheapest track within
        the gate (many points may take one), the tracks are updated there point by point and predicted again; the
        free points are grouped (a point's leader: the first free point within the gate of it) and each group born
        as a track at rest one frame ago (velocity std birth_vel_std), predicted to now. At most 2 max_tracks tracks
        after it (the births in point order)."""
        ok = np.asarray(valid, dtype=bool) & np.isfinite(points).all(1) & np.isfinite(spread) & np.isfinite(axis).all(1)
        e.heard = bool(ok.any())
        ax = np.asarray(axis, dtype=np.float64)[ok]
        z = e.pos[None, :] + np.asarray(points, dtype=np.float64)[ok] + self.obstacle_radius * ax
        lat = np.maximum(np.asarray(spread, dtype=np.float64)[ok] ** 2 / 3.0 + self.share_std ** 2, 1e-6)
        along = max(self.range_std ** 2 + self.share_std ** 2, 1e-6)
        rz = [la * np.eye(2) + (along - la) * np.outer(a, a) for la, a in zip(lat, ax)]
        f = np.eye(4)
        f[0, 2] = f[1, 3] = 1.0
        fi = np.linalg.inv(f)
        qs = [self._drift(x[2:]) for x in e.x]
        xr = [fi @ x for x in e.x]
        pr = [fi @ (p - q) @ fi.T for p, q in zip(e.p, qs)]
        taken = np.full(len(z), -1)
        for j in range(len(z)):
            cost = [float((z[j] - x[:2]) @ np.linalg.inv(p[:2, :2] + rz[j]) @ (z[j] - x[:2])) for x, p in zip(xr, pr)]
            live = [c if c <= self.gate else np.inf for c in cost]
            if live and np.isfinite(min(live)):
                taken[j] = int(np.argmin(live))
        seen = np.zeros(len(e.x), dtype=bool)
        for j in np.flatnonzero(taken >= 0):
            t = taken[j]
            xr[t], pr[t] = self._update0(xr[t], pr[t], z[j], rz[j])
            seen[t] = True
        for t in np.flatnonzero(seen):
            e.x[t], e.p[t] = f @ xr[t], f @ pr[t] @ f.T + qs[t]
        free = np.flatnonzero(taken < 0)
        self._share_births(e, z[free], [rz[j] for j in free], f)
        return np.concatenate([seen, np.ones(len(e.x) - len(seen), dtype=bool)])

    def _share_births(self, e: _Env, z: np.ndarray, rz: list, f: np.ndarray) -> None:
        """The free shared points' births (see :meth:`_share`), appended to the tracks, cut to 2 max_tracks."""
        leader = [next(k for k in range(len(z)) if (z[j] - z[k]) @ np.linalg.inv(rz[j] + rz[k]) @ (z[j] - z[k])
                       <= self.gate) for j in range(len(z))]
        xs, ps = [], []
        for b in range(len(z)):
            if leader[b] != b:
                continue
            x, p = np.array([z[b][0], z[b][1], 0.0, 0.0]), np.zeros((4, 4))
            p[:2, :2] = rz[b]
            p[2, 2] = p[3, 3] = self.birth_vel_std ** 2
            for j in range(b + 1, len(z)):
                if leader[j] == b:
                    x, p = self._update0(x, p, z[j], rz[j])
            xs.append(f @ x)
            ps.append(f @ p @ f.T + self._drift(np.zeros(2)))
        if xs:
            cap = 2 * self.max_tracks
            e.x = np.concatenate([e.x, np.array(xs)])[:cap]
            e.p = np.concatenate([e.p, np.array(ps)])[:cap]
            e.misses = np.concatenate([e.misses, np.zeros(len(xs), dtype=np.int64)])[:cap]

    # ------------------------------------------------------------ planning
    def clearance(self, e: _Env, margin: float | None = None, widen_gain: float | None = None,
                  horizon: int | None = None, cap: float | None = None) -> np.ndarray:
        """Worst clearance (metres, negative = predicted contact) of each of the 16 headings over the tracks
        (``margin``, ``widen_gain``, ``horizon``, ``cap``: the planner's settings unless given)."""
        margin = self.margin if margin is None else margin
        widen_gain = self.widen if widen_gain is None else widen_gain
        horizon = self.horizon if horizon is None else horizon
        cap = self.widen_cap if cap is None else cap
        t = e.x.shape[0]
        if t == 0:
            return np.full(NUM_HEADINGS, np.inf)
        xs, ps = e.x, e.p
        step = self.uav_speed * UNIT_HEADINGS                                       # (16, 2)
        d0 = e.pos[None, None, :] - xs[None, :, :2]                                 # (1, T, 2)
        dv = step[:, None, :] - xs[None, :, 2:]                                     # (16, T, 2)
        reach = self.uav_radius + self.obstacle_radius + margin
        worst = np.full(NUM_HEADINGS, np.inf)
        pv, pc, vv = ps[:, 0, 0] + ps[:, 1, 1], ps[:, 0, 2] + ps[:, 1, 3], ps[:, 2, 2] + ps[:, 3, 3]
        for k in range(horizon):
            var = pv + 2 * (k + 1) * pc + (k + 1) ** 2 * vv
            sigma = np.sqrt(np.maximum(0.5 * var, 0.0))
            widen = np.minimum(widen_gain * sigma, cap)                            # (T,)
            ca = segment_closest_approach(d0 + k * dv, dv)                          # frame k+1's segments
            worst = np.minimum(worst, (ca - reach - widen[None, :]).min(axis=1))
        return worst

    @staticmethod
    def _pick(clear: np.ndarray, want: float, last: int) -> int:
        """The clear heading nearest the target bearing (ties: the last heading), else the least bad one."""
        ks = np.arange(NUM_HEADINGS)
        dist = np.abs(want - ks) % NUM_HEADINGS
        dist = np.minimum(dist, NUM_HEADINGS - dist)
        tie = np.where(ks == last, -1e-3, 0.0)
        score = np.where(clear > 0.0, dist + tie, 1e6 - np.minimum(clear, 0.0) + 1e-3 * dist)
        return int(np.argmin(score))


def _row(shared: Any, i: int, num_sectors: int) -> tuple | None:
    """Row i of shared echoes (``.points``, ``.spread``, ``.valid`` and optionally ``.axis``, or a mapping of them):
    (points, spread, valid, axis), the axis by the layout of ``uavnav.swarm.sharing`` (slot j: sector j mod S) where
    not given; None for none."""
    if shared is None:
        return None
    get = (lambda k: shared.get(k)) if isinstance(shared, dict) else (lambda k: getattr(shared, k, None))
    points, spread, valid = (np.asarray(get(k))[i] for k in ("points", "spread", "valid"))
    axis = get("axis")
    if axis is None:
        c = 2 * np.pi * (np.arange(len(points)) % num_sectors) / num_sectors
        return points, spread, valid, np.stack([np.cos(c), np.sin(c)], -1)
    return points, spread, valid, np.asarray(axis)[i]
