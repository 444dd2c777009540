"""`track`: a sensor-only tracking planner (what a UAV engineer would build by hand from the rangefinder).

Uses the observation only (``uses_ground_truth = False``; it runs with ``world=None``). Per env:

1. **Own position.** The UAV dead-reckons its position from the headings it commanded (it flies
   exactly ``uav_speed`` a frame), in a world-fixed frame whose origin is its start. Its absolute
   x (or y) is fixed the first time a wall shows its signature: the sector facing the wall reads the
   perpendicular distance d and every other sector that sees it reads d * (its wall scale), e.g. d /
   cos(11.25 deg) in both neighbours at 16 sectors. Once fixed, readings within ``wall_tol`` of the
   wall's predicted distance are wall readings and are removed.
2. **Detections.** The remaining sectors that read less than the range are grouped: circularly
   adjacent sectors whose distances differ by less than ``group_tol`` are one disc. One sector: the
   centre lies along the sector's centre ray, bearing uniform over the sector (std = width / sqrt(12)).
   Two sectors: the disc straddles their shared edge, so its centre lies within asin(r / D) of that
   edge (a much tighter bearing). The centre's range is the smallest reading plus the obstacle radius.
3. **Tracks.** One constant-velocity Kalman filter per track in the world-fixed frame (state x, y,
   vx, vy; process noise on the velocity of ``speed * drift_std + q_floor`` per frame, the drift's
   turn rate; a prediction that crosses a known wall is mirrored like the world's reflection). A new
   track starts at rest with velocity std ``birth_vel_std``. Association: nearest prediction in
   Mahalanobis distance, greedily, within the gate ``gate`` (chi-square, 2 dof). A track missed in
   more than ``max_misses`` consecutive frames, or predicted beyond the range, is dropped.
4. **Plan.** ``vo``'s search on the tracks instead of the truth: each of the 16 headings is flown
   straight for ``horizon`` frames against every track moving at its estimated velocity, checked by
   the closest approach of the two segments like the world checks a collision, against a clearance
   ``uav_radius + obstacle_radius + margin + min(widen * sigma_t, widen_cap)`` where sigma_t is the
   track's predicted position std at that frame. A heading also fails when its next ``wall_frames``
   steps touch a known wall. The UAV flies the clear heading closest to the (dead-reckoned) target
   bearing, ties to its current heading; with none clear, the one with the smallest worst shortfall.

Options tried and dropped (off by default; docs/reconstruction.md, section 6, lists their measured SR):
``bearing = "interval"`` (a one-sector bearing as a uniform likelihood, the track truncated to the sector),
``speeds`` (also plan against each track moving at every known obstacle speed that fits its measured range
rate), ``fallback`` (with no heading clear, relaxed clearances in turn) and ``boxed`` (with none clear, the
least bad heading under other clearance settings).

The design and its measured results are in docs/reconstruction.md ("The sensor-only tracker").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavnav.planners.greedy import GreedyPlanner
from uavnav.sim.sensors import num_sectors_of, readings
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS, segment_closest_approach


def wall_scale(num_sectors: int) -> np.ndarray:
    """(4, S): distance to wall w seen in sector k = perpendicular distance * scale[w, k] (inf: unseen).

    Walls in the order x = size, y = size, x = 0, y = 0 (outward normals at 0, 90, 180, 270 degrees).
    """
    width = 2.0 * np.pi / num_sectors
    centres = width * np.arange(num_sectors)
    normals = np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi])
    diff = np.abs(np.arctan2(np.sin(normals[:, None] - centres[None]), np.cos(normals[:, None] - centres[None])))
    off = np.maximum(diff - 0.5 * width, 0.0)
    seen = off < 0.5 * np.pi - 1e-9
    return np.where(seen, 1.0 / np.cos(np.where(seen, off, 0.0)), np.inf)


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


@dataclass
class TrackState:
    """Per env: the remembered target offset (N, 2) (greedy's) and each env's tracker."""

    offset: np.ndarray
    envs: list


BEARING_MODELS = ("gaussian", "interval")
"""How a one-sector detection's bearing updates a track: ``gaussian`` = a measurement at the sector's centre with
std width / sqrt(12), every frame; ``interval`` = the bearing is known to lie inside the sector (a uniform
likelihood): the track's predicted bearing is truncated to the sector and the update matches the truncated
normal's mean and variance, so a track sitting off-centre in one sector for many frames is not pulled to the centre."""


def _phi(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def _cdf(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


class TrackPlanner:
    """Sensor-only obstacle tracking (Kalman filters on rangefinder detections) + velocity-obstacle search."""

    name = "track"
    uses_ground_truth = False
    accepts_active = True

    def __init__(self, diagonal: float = 500.0 * np.sqrt(2.0), uav_speed: float = 5.0, uav_radius: float = 3.0,
                 obstacle_radius: float = 1.0, size: float = 500.0, sensor_range: float = 100.0,
                 drift_std: float = 0.05, horizon: int = 5, margin: float = 1.5, widen: float = 2.0,
                 widen_cap: float = 8.0, gate: float = 16.0, birth_vel_std: float = 15.0, q_floor: float = 0.3,
                 range_std: float = 0.3, group_tol: float = 3.0, wall_tol: float = 0.3, max_misses: int = 1,
                 wall_frames: int = 2, bearing: str = "gaussian", speeds: tuple = (), hyp_sigma: float = 2.0,
                 fallback: tuple = (), boxed: tuple = ()) -> None:
        try:
            self.speeds = tuple(float(v) for v in speeds)
        except (TypeError, ValueError):
            raise ValueError(f"track: speeds must be a list of non-negative numbers, got {speeds!r}") from None
        if any(not np.isfinite(v) or v < 0 for v in self.speeds):
            raise ValueError(f"track: speeds must be a list of non-negative numbers, got {speeds!r}")
        try:
            self.fallback = tuple((float(m), float(g), int(h)) for m, g, h in fallback)
        except (TypeError, ValueError):
            raise ValueError(f"track: fallback must be a list of (margin, widen gain, horizon) triples, got "
                             f"{fallback!r}") from None
        try:
            self.boxed: tuple = ()
            if boxed:
                m, g, h, c = boxed
                self.boxed = (float(m), float(g), int(h), float(c))
        except (TypeError, ValueError):
            raise ValueError(f"track: boxed must be () or (margin, widen gain, horizon, widen cap), got "
                             f"{boxed!r}") from None
        if bearing not in BEARING_MODELS:
            raise ValueError(f"track: bearing must be one of {', '.join(BEARING_MODELS)}, got {bearing!r}")
        self.bearing = bearing
        for key, v in (("horizon", horizon), ("max_misses", max_misses), ("wall_frames", wall_frames)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if key == "horizon" else 0):
                raise ValueError(f"track: {key} must be an integer >= {1 if key == 'horizon' else 0}, got {v!r}")
        for key, v in (("margin", margin), ("widen", widen), ("widen_cap", widen_cap), ("gate", gate),
                       ("birth_vel_std", birth_vel_std), ("q_floor", q_floor), ("range_std", range_std),
                       ("group_tol", group_tol), ("wall_tol", wall_tol), ("drift_std", drift_std),
                       ("hyp_sigma", hyp_sigma)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"track: {key} must be a non-negative number, got {v!r}")
        self.target = GreedyPlanner(diagonal=diagonal, uav_speed=uav_speed)
        self.uav_speed, self.uav_radius, self.obstacle_radius = float(uav_speed), float(uav_radius), \
            float(obstacle_radius)
        self.size, self.range, self.drift_std = float(size), float(sensor_range), float(drift_std)
        self.horizon, self.margin, self.widen, self.widen_cap = int(horizon), float(margin), float(widen), \
            float(widen_cap)
        self.hyp_sigma = float(hyp_sigma)
        self.gate, self.birth_vel_std, self.q_floor, self.range_std = float(gate), float(birth_vel_std), \
            float(q_floor), float(range_std)
        self.group_tol, self.wall_tol, self.max_misses, self.wall_frames = float(group_tol), float(wall_tol), \
            int(max_misses), int(wall_frames)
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
            active: np.ndarray | None = None) -> tuple[np.ndarray, TrackState]:
        """Policy protocol from the sensors alone (``world`` is not read; ``active``: only those rows are
        flown, the others get heading 0 and keep their tracks)."""
        x, num_sectors = self._check(obs)
        n = x.shape[0]
        off = self.target.target_offset(obs, state.offset)
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        rows = range(n) if active is None else np.flatnonzero(np.asarray(active, dtype=bool)[:n])
        a = np.zeros(n, dtype=np.int64)
        envs = list(state.envs)
        for i in rows:
            e = envs[i]
            clear = self._assess(e, readings(x[i]) * self.range, num_sectors)
            if self.fallback and not (clear > 0).any():
                clear = self._relaxed(e, clear)
            if self.boxed and not (clear > 0).any():           # known walls (-1e9) stay excluded
                clear = np.where(clear <= -1e8, clear, self.clearance(e, *self.boxed))
            a[i] = self._pick(clear, float(want[i]), e.last)
            self._advance(e, int(a[i]))
        return a, TrackState(off - self.uav_speed * UNIT_HEADINGS[a], envs)

    def clearances(self, obs: np.ndarray, state: TrackState) -> np.ndarray:
        """Take in this frame's readings and return every heading's worst clearance (N, 16), metres.

        Known walls count as -1e9. The tracks are not advanced: call :meth:`advance` with the headings
        actually flown (a teacher for a learner that flies its own headings).
        """
        x, num_sectors = self._check(obs)
        return np.stack([self._assess(e, readings(x[i]) * self.range, num_sectors)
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

    def _assess(self, e: _Env, r: np.ndarray, num_sectors: int) -> np.ndarray:
        self._observe(e, r, num_sectors)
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

    def _observe(self, e: _Env, r: np.ndarray, s: int) -> None:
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
                if self.bearing == "interval" and np.isfinite(spans[di, 0]):
                    zi, ri = self._interval_measurement(e, ti, spans[di])
                    if zi is not None:
                        self._update(e, ti, zi, ri)
                        continue
                self._update(e, ti, z[di], rz[di])
        e.misses = np.where(used_t, 0, e.misses + 1)
        keep = e.misses <= self.max_misses
        if d and (~used_d).any():
            nb = int((~used_d).sum())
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

    def _interval_measurement(self, e: _Env, ti: int, span: np.ndarray):
        """The Cartesian pseudo-measurement (2,), (2, 2) of a one-sector detection under the interval model.

        With the track's bearing N(mu, s^2) (linearised from its position covariance) and the detection's bearing
        uniform on [lo, hi], the posterior bearing is a truncated normal; the pseudo-measurement N(z_b, R_b) gives
        a Kalman update with exactly its mean and variance. None when the prior puts almost no mass in the
        interval (then the caller falls back to the sector-centre measurement).
        """
        lo, hi, dist = float(span[0]), float(span[1]), float(span[2])
        rel = e.x[ti, :2] - e.pos
        mu = math.atan2(rel[1], rel[0])
        d = max(math.hypot(rel[0], rel[1]), 1.0)
        u = np.array([-math.sin(mu), math.cos(mu)])
        s2 = max(float(u @ e.p[ti, :2, :2] @ u) / (d * d), 1e-12)
        s = math.sqrt(s2)
        a = math.remainder(lo - mu, 2.0 * math.pi)
        b = a + (hi - lo)
        al, be = a / s, b / s
        z = _cdf(be) - _cdf(al)
        if z < 1e-9:
            return None, None
        pa, pb = _phi(al), _phi(be)
        m = s * (pa - pb) / z
        v = s2 * max(1.0 + (al * pa - be * pb) / z - ((pa - pb) / z) ** 2, 1e-12)
        if v >= s2 * (1.0 - 1e-9):
            rb = 1e6
            zb = mu
        else:
            rb = s2 * v / (s2 - v)
            zb = mu + m * (s2 + rb) / s2
        c, sn = math.cos(zb), math.sin(zb)
        rot = np.array([[c, -sn], [sn, c]])
        cov = rot @ np.diag([self.range_std ** 2, dist * dist * rb + self.range_std ** 2]) @ rot.T
        return e.pos + dist * np.array([c, sn]), cov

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
        far = np.hypot(x[:, 0] - e.pos[0], x[:, 1] - e.pos[1]) > self.range + 2 * self.obstacle_radius + 25.0
        e.x, e.p, e.misses = x[~far], p[~far], e.misses[~far]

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
        if self.speeds:
            xs, ps = self._hypotheses(e)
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

    def _relaxed(self, e: _Env, clear: np.ndarray) -> np.ndarray:
        """With no heading clear: the clearances under each (margin, widen gain, horizon) of ``fallback`` in turn,
        the first that finds a heading clear (known walls stay excluded); else the original ones."""
        walls = clear <= -1e8
        for margin, gain, horizon in self.fallback:
            c = np.where(walls, clear, self.clearance(e, margin, gain, horizon))
            if (c > 0).any():
                return c
        return clear

    def _hypotheses(self, e: _Env) -> tuple[np.ndarray, np.ndarray]:
        """Tracks (H, 4), covariances (H, 4, 4): each track at its estimate, plus its velocities that have a known
        obstacle speed (``speeds``): the radial component as estimated, the lateral one +-sqrt(s^2 - v_r^2), where
        within ``hyp_sigma`` lateral-velocity stds of the estimate. A fresh track's lateral velocity is almost
        unknown (the bearing is one sector wide) while its range rate is measured; these are the ways it can move."""
        rel = e.x[:, :2] - e.pos[None, :]
        u = rel / np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-9)[:, None]          # (T, 2) line of sight
        w = np.stack([-u[:, 1], u[:, 0]], axis=1)                                   # (T, 2) lateral
        vr = (e.x[:, 2:] * u).sum(1)
        vl = (e.x[:, 2:] * w).sum(1)
        sl = np.sqrt(np.maximum(np.einsum("ti,tij,tj->t", w, e.p[:, 2:, 2:], w), 0.0))
        xs, ps = [e.x], [e.p]
        for sp in self.speeds:
            lat = np.sqrt(np.maximum(sp * sp - vr * vr, 0.0))
            for sign in (1.0, -1.0):
                keep = np.abs(sign * lat - vl) <= self.hyp_sigma * sl
                if keep.any():
                    x = e.x[keep].copy()
                    x[:, 2:] = vr[keep, None] * u[keep] + sign * lat[keep, None] * w[keep]
                    xs.append(x)
                    ps.append(e.p[keep])
        return np.concatenate(xs), np.concatenate(ps)

    @staticmethod
    def _pick(clear: np.ndarray, want: float, last: int) -> int:
        """The clear heading nearest the target bearing (ties: the last heading), else the least bad one."""
        ks = np.arange(NUM_HEADINGS)
        dist = np.abs(want - ks) % NUM_HEADINGS
        dist = np.minimum(dist, NUM_HEADINGS - dist)
        tie = np.where(ks == last, -1e-3, 0.0)
        score = np.where(clear > 0.0, dist + tie, 1e6 - np.minimum(clear, 0.0) + 1e-3 * dist)
        return int(np.argmin(score))
