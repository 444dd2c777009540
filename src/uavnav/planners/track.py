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

``track-shared`` (:class:`TrackSharedPlanner`) is this planner taking in other UAVs' shared echoes of the previous
frame before its own readings (``act(..., shared=)``): they update the tracks they gate to and start new ones, so
that obstacles beyond the UAV's own range are tracked too (docs/swarm.md).

The stages 1-4 run in :class:`uavnav.planners.tracker.Tracker` (one implementation, on every world of a batch at
once); this class holds the settings, the target memory and the choice of heading. Each world keeps at most
``max_tracks`` tracks, the nearest. The design and its measured results are in docs/reconstruction.md ("The
sensor-only tracker").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavnav.planners.greedy import GreedyPlanner
from uavnav.planners.tracker import blank_rows, blank_tracks, put, take
from uavnav.sim.sensors import num_sectors_of
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS

_FLOATS = ("margin", "widen", "widen_cap", "gate", "birth_vel_std", "q_floor", "range_std", "group_tol", "wall_tol",
           "drift_std", "share_std", "share_keep")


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


def pick_heading(clear: np.ndarray, want: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Per row of ``clear`` (N, 16): the clear heading (> 0) nearest the target bearing ``want`` (N,) in heading
    units (ties: the ``last`` heading flown), else the one with the smallest worst shortfall."""
    ks = np.arange(NUM_HEADINGS)
    dist = np.abs(np.asarray(want, dtype=np.float64)[:, None] - ks[None, :]) % NUM_HEADINGS
    dist = np.minimum(dist, NUM_HEADINGS - dist)
    tie = np.where(ks[None, :] == np.asarray(last)[:, None], -1e-3, 0.0)
    score = np.where(clear > 0.0, dist + tie, 1e6 - np.minimum(clear, 0.0) + 1e-3 * dist)
    return np.argmin(score, axis=1).astype(np.int64)


class TrackPlanner:
    """Sensor-only obstacle tracking (Kalman filters on rangefinder detections) + velocity-obstacle search."""

    name = "track"
    uses_ground_truth = False
    uses_shared = False
    """The episode runners hand ``shared=`` only to policies that say they use it (``track-shared``)."""
    accepts_active = True

    def __init__(self, diagonal: float = 500.0 * np.sqrt(2.0), uav_speed: float = 5.0, uav_radius: float = 3.0,
                 obstacle_radius: float = 1.0, size: float = 500.0, sensor_range: float = 100.0,
                 drift_std: float = 0.05, horizon: int = 5, margin: float = 1.5, widen: float = 2.0,
                 widen_cap: float = 8.0, gate: float = 16.0, birth_vel_std: float = 15.0, q_floor: float = 0.3,
                 range_std: float = 0.3, group_tol: float = 3.0, wall_tol: float = 0.3, max_misses: int = 1,
                 wall_frames: int = 2, max_tracks: int = 32, share_std: float = 1.0, share_keep: float = 400.0) -> None:
        for key, v in (("horizon", horizon), ("max_misses", max_misses), ("wall_frames", wall_frames),
                       ("max_tracks", max_tracks)):
            low = 1 if key in ("horizon", "max_tracks") else 0
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"track: {key} must be an integer >= {low}, got {v!r}")
        values = dict(zip(_FLOATS, (margin, widen, widen_cap, gate, birth_vel_std, q_floor, range_std, group_tol,
                                    wall_tol, drift_std, share_std, share_keep)))
        for key, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"track: {key} must be a non-negative number, got {v!r}")
        self.target = GreedyPlanner(diagonal=diagonal, uav_speed=uav_speed)
        self.uav_speed, self.uav_radius, self.obstacle_radius = float(uav_speed), float(uav_radius), \
            float(obstacle_radius)
        self.size, self.range = float(size), float(sensor_range)
        for key, v in values.items():
            setattr(self, key, float(v))
        self.horizon, self.max_misses, self.wall_frames, self.max_tracks = int(horizon), int(max_misses), \
            int(wall_frames), int(max_tracks)
        self._trackers: dict[int, Any] = {}

    def tracker(self, num_sectors: int = 16):
        """The batched :class:`uavnav.planners.tracker.Tracker` with these settings for ``num_sectors`` sectors."""
        if num_sectors not in self._trackers:
            from uavnav.planners.tracker import Tracker

            self._trackers[num_sectors] = Tracker(self, num_sectors=num_sectors, max_tracks=self.max_tracks)
        return self._trackers[num_sectors]

    # ------------------------------------------------------------ policy protocol
    def initial_state(self, n: int) -> dict[str, np.ndarray]:
        """n worlds at an episode start: no target memory (``offset`` NaN), no heading flown (``last`` -1), the
        tracker's episode-start state (``trk_*``, :mod:`uavnav.planners.tracker`)."""
        return {"offset": self.target.initial_state(n), "last": np.full(n, -1, dtype=np.int64),
                **blank_tracks(n, self.max_tracks)}

    def reset_state(self, state: dict[str, np.ndarray], mask_n: np.ndarray) -> dict[str, np.ndarray]:
        """A copy of ``state`` with the worlds where ``mask_n`` is True back at an episode start."""
        return blank_rows(state, mask_n, self.initial_state(len(mask_n)))

    def act(self, obs: np.ndarray, state: dict[str, np.ndarray], explore: bool = False, world: Any = None,
            active: np.ndarray | None = None, shared: Any = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Policy protocol from the sensors alone (``world`` is not read; ``active``: only those rows are
        flown, the others get heading 0 and keep their tracks; ``shared``: other UAVs' echoes of the previous
        frame for these rows, ``.points`` (N, M, 2) relative to each UAV now, ``.spread`` and ``.valid`` (N, M),
        fused into the tracks (:meth:`uavnav.planners.tracker.Tracker.observe`); None: as without other UAVs)."""
        x = self._check(obs)
        n = len(x)
        off = self.target.target_offset(x, state["offset"])
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        rows = np.arange(n) if active is None else np.flatnonzero(np.asarray(active, dtype=bool)[:n])
        a = np.zeros(n, dtype=np.int64)
        nxt = dict(state)
        if len(rows):
            front = self.tracker(num_sectors_of(x))
            every = len(rows) == n                      # then no rows to take out and put back
            if shared is not None and not every:
                shared = _shared_rows(shared, rows)
            clear, mid = front.observe(x if every else x[rows], state if every else take(state, rows), shared=shared)
            a[rows] = pick_heading(clear, want[rows], state["last"][rows])
            tracks = front.predict(mid, a[rows])
            nxt.update(tracks if every else put(state, rows, tracks))
            nxt["last"] = state["last"].copy()
            nxt["last"][rows] = a[rows]
        nxt["offset"] = off - self.uav_speed * UNIT_HEADINGS[a]
        return a, nxt

    def _check(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs)
        if x.ndim != 2 or num_sectors_of(x) < 4:
            raise ValueError(f"track: observations must be (N, num_sectors + 2) with num_sectors >= 4, "
                             f"got shape {x.shape}")
        return x


class TrackSharedPlanner(TrackPlanner):
    """``track`` fusing other UAVs' shared rangefinder echoes into its tracks (``uses_shared = True``: the swarm's
    runners pass ``shared=``). Without ``shared=`` it flies exactly as ``track``. The fusion (a delayed measurement
    of the previous frame's position, births of the echoes no track takes, the far keep rule) is
    :meth:`uavnav.planners.track_graph.TrackFrontEnd.observe_shared_rows`; docs/swarm.md ("track-shared")."""

    name = "track-shared"
    uses_shared = True


def _shared_rows(shared: Any, rows: np.ndarray) -> dict[str, np.ndarray]:
    """The rows ``rows`` of shared echoes (an object with ``.points``, ``.spread``, ``.valid`` and optionally ``.axis``,
    or a mapping)."""
    get = (lambda k: shared.get(k)) if isinstance(shared, dict) else (lambda k: getattr(shared, k, None))
    return {k: np.asarray(get(k))[rows] for k in ("points", "spread", "valid", "axis") if get(k) is not None}
