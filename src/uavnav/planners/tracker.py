"""The `track` front end of N worlds at once: :class:`uavnav.planners.track_graph.TrackFrontEnd` run by onnxruntime.

The tracker's stages (wall fix, detections, association, Kalman update, prediction, clearance) are written once, as
the torch module :class:`~uavnav.planners.track_graph.TrackFrontEnd`. :class:`Tracker` exports it once per geometry
and setting (two graphs with a dynamic batch axis, kept for the process) and runs them with onnxruntime on every
row of a batch at once: the ``track`` planner, every agent's front end in training and acting, and the
Layered-RQN teacher all call it; ``uavnav export`` traces the same module into the policy's graph.

A frame is two calls::

    clear, mid = tracker.observe(obs, state)     # take in the frame: clearances (N, 16), the tracks after it
    state = tracker.predict(mid, actions)        # dead-reckon the flown headings, predict the tracks one frame

The carried ``state`` is a dict of numpy arrays, one row per world (T = ``max_tracks`` slots, used slots first):

=============  ===============  ========  ==============================================================
key            shape            dtype     meaning
=============  ===============  ========  ==============================================================
``trk_pos``    (N, 2)           float64   position dead-reckoned from the start, metres
``trk_origin`` (N, 2)           float64   absolute coordinate of the start per axis (NaN: not yet fixed)
``trk_x``      (N, T, 4)        float64   track means (x, y, vx, vy) in the start-fixed frame
``trk_p``      (N, T, 4, 4)     float64   track covariances
``trk_misses`` (N, T)           int64     consecutive misses; -1 = an empty slot
=============  ===============  ========  ==============================================================

Every row is computed on its own (the graph's only cross-row quantity is how many slots the batch uses, and an
empty slot changes no row's result), so a world flies the same whether it is batched with others or alone.
Batching is what makes it fast: most of a call's cost is per call, not per world (README.md, "Speed").
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

STATE_KEYS = ("trk_pos", "trk_origin", "trk_x", "trk_p", "trk_misses")
"""The carried state's arrays (see the module docstring)."""

_SESSIONS: dict[tuple, tuple[Any, Any]] = {}
"""(observe, predict) onnxruntime sessions per geometry and setting, built once a process."""


@dataclass(frozen=True)
class Mid:
    """The tracks after taking in a frame, before the flown heading is known (``observe`` to ``predict``)."""

    pos: np.ndarray
    """(N, 2) the dead-reckoned position (as carried)."""
    origin: np.ndarray
    """(N, 2) the start's absolute coordinates, with the walls seen this frame fixed."""
    rows: np.ndarray
    """(N, K, 21) the tracks as rows (x, p row by row, misses + 1; 0 = an empty slot), K <= T + S slots; after shared
    echoes (N, K, 22), K <= 2 T + S, the 22nd column 1 in the worlds that heard a shared echo this frame."""
    slots: np.ndarray
    """(1,) int64: K."""
    shared: bool = False
    """Whether shared echoes were taken in (then :meth:`Tracker.predict` keeps the tracks of the worlds that heard
    one out to ``share_keep`` metres)."""


def _settings(planner: Any) -> tuple:
    keys = ("uav_speed", "uav_radius", "obstacle_radius", "size", "range", "drift_std", "horizon", "margin", "widen",
            "widen_cap", "gate", "birth_vel_std", "q_floor", "range_std", "group_tol", "wall_tol", "max_misses",
            "wall_frames", "share_std", "share_keep")
    return tuple(float(getattr(planner, k)) for k in keys)


def _export(module: Any, args: tuple, inputs: list[str], outputs: list[str], dynamic: dict) -> bytes:
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, buf, opset_version=20, dynamo=False, input_names=inputs,
                          output_names=outputs, dynamic_axes=dynamic)
    return buf.getvalue()


def cache_dir() -> Path:
    """Where the exported tracker graphs are kept between processes: ``$UAVNAV_CACHE``, else
    ``$XDG_CACHE_HOME/uavnav``, else ``~/.cache/uavnav``."""
    if os.environ.get("UAVNAV_CACHE"):
        return Path(os.environ["UAVNAV_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "uavnav"


def _graphs(planner: Any, num_sectors: int, max_tracks: int, shared: bool = False) -> tuple[bytes, bytes]:
    """The two graphs' bytes (``shared``: those taking in shared echoes, :func:`_export_shared_graphs`): from the
    cache, named by a hash of the settings and of the graph's source (so a changed tracker is exported again), else
    exported now and written there (atomically; an unwritable cache only costs the export in the next process)."""
    source = (Path(__file__).parent / "track_graph.py").read_bytes() + Path(__file__).read_bytes()
    key = hashlib.sha256(json.dumps([_settings(planner), num_sectors, max_tracks]).encode() + source).hexdigest()[:20]
    parts = ("observe_shared", "predict_shared") if shared else ("observe", "predict")
    files = [cache_dir() / f"tracker-{key}-{part}.onnx" for part in parts]
    try:
        return files[0].read_bytes(), files[1].read_bytes()
    except OSError:
        pass
    graphs = (_export_shared_graphs if shared else _export_graphs)(planner, num_sectors, max_tracks)
    try:
        files[0].parent.mkdir(parents=True, exist_ok=True)
        for f, g in zip(files, graphs):
            tmp = f.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(g)
            os.replace(tmp, f)
    except OSError:
        pass
    return graphs


def _build(planner: Any, num_sectors: int, max_tracks: int, shared: bool = False) -> tuple[Any, Any]:
    """The two graphs for these settings as onnxruntime sessions (one thread each); ``shared``: the pair that takes
    in shared echoes."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.enable_mem_reuse = False     # each tensor its own place in the planned block: observe 3-4% faster at 6 worlds
    so.log_severity_level = 3
    return tuple(ort.InferenceSession(g, so, providers=["CPUExecutionProvider"])
                 for g in _graphs(planner, num_sectors, max_tracks, shared))


def _export_graphs(planner: Any, num_sectors: int, max_tracks: int) -> tuple[bytes, bytes]:
    """``TrackFrontEnd``'s two graphs (observe, predict) for these settings, exported with a dynamic batch axis."""
    import torch

    from uavnav.planners.track_graph import TrackFrontEnd

    fe = TrackFrontEnd(planner, num_sectors=num_sectors, max_tracks=max_tracks)

    class Observe(torch.nn.Module):
        def forward(self, obs, pos, origin, rows):
            clear, mid = fe.observe_rows(obs, pos, origin, rows)
            return clear, mid[1], mid[2], mid[5]

    class Predict(torch.nn.Module):
        def forward(self, pos, origin, rows, slots, actions):
            pos, _, out = fe.predict((pos, origin, rows, origin, None, slots), actions, as_rows=True)
            return pos, out

    n = 2
    pos, origin, x, p, misses = fe.initial_state(n)
    rows = fe.rows(x, p, misses, max_tracks)
    obs = torch.zeros(n, num_sectors + 2, dtype=torch.float32)
    batch = {0: "n"}
    g_obs = _export(Observe(), (obs, pos, origin, rows), ["obs", "pos", "origin", "rows"],
                    ["clear", "origin_out", "mid", "slots"],
                    {"obs": batch, "pos": batch, "origin": batch, "rows": batch, "clear": batch, "origin_out": batch,
                     "mid": {0: "n", 1: "k"}})
    mid = torch.zeros(n, 3, rows.shape[2], dtype=torch.float64)
    g_pred = _export(Predict(), (pos, origin, mid, torch.tensor([3]), torch.zeros(n, dtype=torch.int64)),
                     ["pos", "origin", "mid", "slots", "actions"], ["pos_out", "rows_out"],
                     {"pos": batch, "origin": batch, "mid": {0: "n", 1: "k"}, "actions": batch, "pos_out": batch,
                      "rows_out": batch})
    return g_obs, g_pred


def _export_shared_graphs(planner: Any, num_sectors: int, max_tracks: int) -> tuple[bytes, bytes]:
    """``TrackFrontEnd``'s graphs with shared echoes (observe_shared: ``observe_shared_rows``, with a dynamic points
    axis M; predict_shared: ``predict`` keeping tracks out to ``share_keep``), dynamic batch and slot axes."""
    import torch

    from uavnav.planners.track_graph import TrackFrontEnd

    fe = TrackFrontEnd(planner, num_sectors=num_sectors, max_tracks=max_tracks)

    class Observe(torch.nn.Module):
        def forward(self, obs, pos, origin, rows, points, spread, valid, axis):
            clear, mid = fe.observe_shared_rows(obs, pos, origin, rows, points, spread, valid, axis)
            return clear, mid[1], mid[2], mid[5]

    class Predict(torch.nn.Module):
        def forward(self, pos, origin, rows, slots, actions):
            pos, _, out = fe.predict((pos, origin, rows, origin, None, slots), actions, as_rows=True, shared=True)
            return pos, out

    n, m = 2, 3
    pos, origin, x, p, misses = fe.initial_state(n)
    rows = fe.rows(x, p, misses, max_tracks)
    obs = torch.zeros(n, num_sectors + 2, dtype=torch.float32)
    points, spread = torch.zeros(n, m, 2, dtype=torch.float64), torch.zeros(n, m, dtype=torch.float64)
    batch, per_point = {0: "n"}, {0: "n", 1: "m"}
    g_obs = _export(Observe(), (obs, pos, origin, rows, points, spread, torch.zeros(n, m, dtype=torch.bool),
                                points.clone()),
                    ["obs", "pos", "origin", "rows", "points", "spread", "valid", "axis"],
                    ["clear", "origin_out", "mid", "slots"],
                    {"obs": batch, "pos": batch, "origin": batch, "rows": batch, "points": per_point,
                     "spread": per_point, "valid": per_point, "axis": per_point, "clear": batch, "origin_out": batch,
                     "mid": {0: "n", 1: "k"}})
    mid = torch.zeros(n, 3, rows.shape[2] + 1, dtype=torch.float64)
    g_pred = _export(Predict(), (pos, origin, mid, torch.tensor([3]), torch.zeros(n, dtype=torch.int64)),
                     ["pos", "origin", "mid", "slots", "actions"], ["pos_out", "rows_out"],
                     {"pos": batch, "origin": batch, "mid": {0: "n", 1: "k"}, "actions": batch, "pos_out": batch,
                      "rows_out": batch})
    return g_obs, g_pred


def shared_arrays(shared: Any, n: int, num_sectors: int) -> dict[str, np.ndarray]:
    """The graph's inputs ``points`` (n, M, 2) float64, ``spread`` (n, M) float64, ``valid`` (n, M) bool and ``axis``
    (n, M, 2) float64 of ``shared`` (an object with ``.points``, ``.spread``, ``.valid`` and optionally ``.axis``, or
    a mapping with those keys), M >= 1 (no points: one invalid slot). ``axis`` is each point's sender ray (its
    sector's centre direction); without it, the layout of :class:`uavnav.swarm.sharing.SharedEchoes`: the senders'
    sectors in order, slot j in sector j mod S (M a multiple of S). ValueError naming the field that is not so."""
    get = (lambda k: shared.get(k)) if isinstance(shared, dict) else (lambda k: getattr(shared, k, None))
    pts, spr, val = (np.asarray(get(k)) for k in ("points", "spread", "valid"))
    if pts.ndim != 3 or pts.shape[0] != n or pts.shape[2] != 2:
        raise ValueError(f"track: shared.points must be ({n}, M, 2), got shape {pts.shape}")
    m = pts.shape[1]
    for name, a in (("spread", spr), ("valid", val)):
        if a.shape != (n, m):
            raise ValueError(f"track: shared.{name} must be ({n}, {m}) like shared.points, got {a.shape}")
    if val.dtype != bool:
        raise ValueError(f"track: shared.valid must be bool, got {val.dtype}")
    axis = get("axis")
    if axis is not None:
        axis = np.asarray(axis, dtype=np.float64)
        if axis.shape != pts.shape:
            raise ValueError(f"track: shared.axis must be ({n}, {m}, 2) like shared.points, got {axis.shape}")
    elif m % num_sectors:
        raise ValueError(f"track: shared.points has {m} slots, not a multiple of the {num_sectors} sectors; "
                         "give shared.axis (each point's sender ray)")
    else:
        from uavnav.sim.sensors import sector_units

        axis = np.broadcast_to(sector_units(num_sectors)[np.arange(m) % num_sectors], (n, m, 2))
    if m == 0:
        return {"points": np.zeros((n, 1, 2)), "spread": np.zeros((n, 1)), "valid": np.zeros((n, 1), dtype=bool),
                "axis": np.zeros((n, 1, 2))}
    return {"points": np.ascontiguousarray(pts, dtype=np.float64), "spread": np.ascontiguousarray(spr, np.float64),
            "valid": np.ascontiguousarray(val), "axis": np.ascontiguousarray(axis)}


class Tracker:
    """The ``track`` front end of a batch of worlds (see the module docstring); ``planner``: a
    :class:`uavnav.planners.track.TrackPlanner` holding the settings."""

    def __init__(self, planner: Any, num_sectors: int = 16, max_tracks: int = 32) -> None:
        s, t = int(num_sectors), int(max_tracks)
        if s < 4 or t < 1:
            raise ValueError(f"track: num_sectors must be >= 4 and max_tracks >= 1, got {s} and {t}")
        self.num_sectors, self.max_tracks = s, t
        self.planner = planner
        """The :class:`uavnav.planners.track.TrackPlanner` whose settings these are (``uavnav export`` traces
        :class:`~uavnav.planners.track_graph.TrackFrontEnd` from it)."""
        self._key = (_settings(planner), s, t)
        if self._key not in _SESSIONS:
            _SESSIONS[self._key] = _build(planner, s, t)
        self._observe, self._predict = _SESSIONS[self._key]

    def _shared(self) -> tuple[Any, Any]:
        """The (observe_shared, predict_shared) sessions, built the first time shared echoes come."""
        key = (*self._key, "shared")
        if key not in _SESSIONS:
            _SESSIONS[key] = _build(self.planner, self.num_sectors, self.max_tracks, shared=True)
        return _SESSIONS[key]

    def __deepcopy__(self, memo: dict) -> Tracker:
        return self                     # it holds no state of its own: settings and sessions that never change

    def __reduce__(self):
        return (Tracker, (self.planner, self.num_sectors, self.max_tracks))    # a pickle builds it again

    def initial_state(self, n: int) -> dict[str, np.ndarray]:
        """The episode-start state of n worlds: at the start, no axis fixed, no tracks."""
        return blank_tracks(n, self.max_tracks)

    def reset(self, state: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
        """A copy of ``state`` with the rows where ``mask`` (N,) is True at the episode start."""
        blank = blank_tracks(len(mask), self.max_tracks)
        return blank_rows({k: state[k] for k in STATE_KEYS}, mask, blank)

    def observe(self, obs: np.ndarray, state: dict[str, np.ndarray], shared: Any = None) -> tuple[np.ndarray, Mid]:
        """(clear (N, 16), mid): every heading's worst predicted clearance in metres after taking in the frame
        (``inf`` with no track, ``-1e9`` where the next ``wall_frames`` steps leave the airspace on a fixed axis),
        and the tracks after it. ``obs``: (N, num_sectors + 2) observations. ``shared``: other UAVs' echoes of the
        previous frame (``.points`` (N, M, 2) relative to each UAV's position now, ``.spread`` (N, M), ``.valid``
        (N, M), optionally ``.axis`` (N, M, 2); see :func:`shared_arrays`), fused before the readings
        (``TrackFrontEnd.observe_shared_rows``); None: the graph without sharing."""
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.num_sectors + 2:
            raise ValueError(f"track: observations must be (N, {self.num_sectors + 2}), got shape {x.shape}")
        n, t = len(x), self.max_tracks
        rows = np.concatenate([state["trk_x"], state["trk_p"].reshape(n, t, 16),
                               (state["trk_misses"] + 1).astype(np.float64)[:, :, None]], axis=2)
        pos = np.ascontiguousarray(state["trk_pos"], dtype=np.float64)
        feed = {"obs": x, "pos": pos, "origin": np.ascontiguousarray(state["trk_origin"], dtype=np.float64),
                "rows": rows}
        if shared is not None:
            feed.update(shared_arrays(shared, n, self.num_sectors))
            clear, origin, mid, slots = self._shared()[0].run(None, feed)
            return clear, Mid(pos, origin, mid, slots, shared=True)
        clear, origin, mid, slots = self._observe.run(None, feed)
        return clear, Mid(pos, origin, mid, slots)

    def predict(self, mid: Mid, actions: np.ndarray) -> dict[str, np.ndarray]:
        """The next carried state after flying ``actions`` (N,): dead reckoning, every track predicted one frame
        (constant velocity, drift noise, mirrored at fixed walls, far tracks dropped: beyond the sensor's range plus
        27 m, or ``share_keep`` after shared echoes), the T nearest kept."""
        a = np.asarray(actions, dtype=np.int64).reshape(-1)
        if len(a) != len(mid.pos):
            raise ValueError(f"track: {len(a)} actions for {len(mid.pos)} worlds")
        session = self._shared()[1] if mid.shared else self._predict
        pos, rows = session.run(None, {"pos": mid.pos, "origin": mid.origin, "mid": mid.rows, "slots": mid.slots,
                                       "actions": a})
        n, t = len(a), self.max_tracks
        return {"trk_pos": pos, "trk_origin": mid.origin, "trk_x": rows[:, :, :4].copy(),
                "trk_p": rows[:, :, 4:20].reshape(n, t, 4, 4), "trk_misses": rows[:, :, 20].astype(np.int64) - 1}


def blank_tracks(n: int, max_tracks: int) -> dict[str, np.ndarray]:
    """The tracker state of n worlds at an episode start (at the start, no axis fixed, no tracks)."""
    t = int(max_tracks)
    return {"trk_pos": np.zeros((n, 2)), "trk_origin": np.full((n, 2), np.nan), "trk_x": np.zeros((n, t, 4)),
            "trk_p": np.zeros((n, t, 4, 4)), "trk_misses": np.full((n, t), -1, dtype=np.int64)}


def blank_rows(state: dict[str, np.ndarray], mask: np.ndarray, blank: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A copy of ``state`` (arrays with one row per world) with ``blank``'s rows where ``mask`` (N,) is True."""
    mask = np.asarray(mask, dtype=bool)
    return {k: np.where(mask.reshape((-1,) + (1,) * (v.ndim - 1)), blank[k], v) for k, v in state.items()}


def take(state: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    """The tracker state of the worlds ``rows`` (an index or a mask)."""
    return {k: state[k][rows] for k in STATE_KEYS}


def put(state: dict[str, np.ndarray], rows: np.ndarray, part: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A copy of ``state`` with the worlds ``rows`` replaced by ``part``'s."""
    out = {k: state[k].copy() for k in STATE_KEYS}
    for k in STATE_KEYS:
        out[k][rows] = part[k]
    return out
