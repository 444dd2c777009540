"""The ``track`` front end as a torch module: the one implementation of the tracker's stages.

:class:`TrackFrontEnd` computes a frame of the ``track`` front end (take in the readings, then predict after the
flown heading, with ``max_tracks`` tracks a world between frames) on a batch of N worlds, with tensor ops only (no
``.item()``), so that ``torch.onnx.export(..., opset_version=20, dynamo=False)`` turns it into graphs with a
dynamic batch axis that onnxruntime runs on CPU. Everything is float64. :class:`uavnav.planners.tracker.Tracker`
runs it so for the ``track`` planner and every agent's front end; ``uavnav export`` (``deploy/export.py``) traces
it into the policy's one graph. Its settings are a :class:`uavnav.planners.track.TrackPlanner`'s.

Written for onnxruntime at batch 1, where a node costs 0.24-0.66 us before any work (an ``Identity``, by the
box's state) and a ``Where`` 0.55-1.7 us more (``research/bench_op_cost.py``):

- every stage works on track rows (N, K, 21) = x (4), p row by row (16), misses + 1 (0: an empty slot), so
  that keeping, compacting and births are one 0/1 selection product, and the prediction is one constant product
  (x: F x; p: F p F^T, each output a sum of at most four entries; the planner's (F p) F^T sums them in pairs);
- the tracks and detections are cut to the slots in use (the most any row of the batch uses, at least 1;
  used slots come first): a data-dependent size, so the association, the Kalman update, the births, the
  clearance and the prediction cost what the frame holds, not the T + S slots it could hold;
- the detection order is one ``TopK`` of the walk positions; the detection covariances come from per-sector
  tables of the planner's own ``math.cos``/``math.sin`` products;
- the Kalman update runs in the (N, K, ...) layout with constant-shape reshapes (``_reshape0``: ONNX's 0 = keep
  this axis) and three constant maps (``_kalman_maps``); the clearance takes every column it needs, the
  widened half variances included, from one product (``_clear_map``);
- the parts a frame often does not need are scripted (``torch.jit.script``) into ONNX ``If`` nodes, so that
  onnxruntime runs them only where needed: the cost, the association and the Kalman update where some pair can
  exist (``_associate``; no track or no detection: every track misses, every detection is born), inside it one
  track slot with one detection slot as one small update (``_one_pair``) and the association's later rounds
  (``_rounds``: an ``If`` holding the ``Loop``, the first round being plain nodes); the wall-signature fix
  (``_fix_walls``: once every axis is fixed, or where no wall's nearest sector reads anything), the two-sector asin
  (``_spread``), the mirroring (``_mirror``) and the capacity ranking (``_nearest``: only where more than T slots
  are in use). The wall check (``_wall_block``) is plain nodes: it runs in 45-71% of ``bench act``'s frames
  (``research/frame_kinds.py``'s ``near_wall``), and an ``If`` of its own made the step 0-1.5% slower (its test
  costs 4 nodes). An ``If`` around the Kalman update alone costs more than it saves (the update runs in most
  frames); the one around the cost, the association and the update together pays; one around the detections (where
  no sector reads an obstacle) does not: the DQN family's p50 frames all have obstacles, and paid 1-4% for it
  (``research/bench_step_ab.py``). The scripted code reshapes
  through ``torch.ops.uavnav.reshape0`` (one ``Reshape`` with a constant shape, where a scripted
  ``reshape(x.shape[0], ...)`` adds the nodes that compute the shape).

Where the step's batch-1 time goes, node by node, is in docs/deploy.md ("Where the step's time goes");
``research/bench_step_ab.py --paired`` measures a change to this module on the whole exported step, against the
export before it.

State tensors (one row per env; the ``trk_*`` arrays of :mod:`uavnav.planners.tracker`, slot for slot):

=============  =================  ========  ==================================================================
name           shape              dtype     meaning
=============  =================  ========  ==================================================================
``pos``        (N, 2)             float64   ``trk_pos``: dead-reckoned position, metres, from the start
``origin``     (N, 2)             float64   ``trk_origin``: absolute coordinate of the start per axis, NaN =
                                            axis not yet fixed by a wall signature
``x``          (N, K, 4)          float64   ``trk_x``: track means (x, y, vx, vy), world-fixed frame
``p``          (N, K, 4, 4)       float64   ``trk_p``: track covariances
``misses``     (N, K)             int64     ``trk_misses``: consecutive misses, -1 = empty slot
=============  =================  ========  ==================================================================

K is ``max_tracks`` (T) for the carried state (the agent's ``tracker_tracks``, 32), and ``T + S`` for the
state between :meth:`TrackFrontEnd.clearances` and :meth:`TrackFrontEnd.advance` (S = ``num_sectors``:
the kept tracks plus at most S births; inside the graph, :meth:`TrackFrontEnd.observe` hands
:meth:`TrackFrontEnd.predict` only the slots in use, as rows). Used slots come first, in ``pack``'s order:
the tracks kept, in their order, then the births in detection order (the order the planner's sector walk finds them);
empty slots are zeros with ``misses`` = -1. ``trk_offset`` and ``trk_last`` (the target part of the
agent's state) are not inputs: nothing here reads them.

- ``clearances(obs, pos, origin, x, p, misses) -> (clear, pos, origin, x', p', misses')``: ``obs``
  (N, S + 2), any float dtype (the raw observation; only the S readings are used). ``clear`` (N, 16)
  float64 is ``TrackPlanner.clearances``: every heading's worst clearance in metres, ``inf`` with no
  track, ``-1e9`` where the heading's next ``wall_frames`` steps leave the airspace on a fixed axis. The
  state returned is the tracker after taking in the frame (walls fixed, tracks updated, missed ones
  dropped, births appended), with K = T + S slots.
- ``advance(pos, origin, x, p, misses, actions) -> (pos, origin, x, p, misses)``: ``actions`` (N,) int64
  the headings flown. Dead reckoning, every track predicted one frame (constant velocity, drift noise,
  mirrored at fixed walls, far tracks dropped), then ``pack``'s capacity rule: with more than T tracks,
  the T nearest the UAV (stable on equal distances) in their order. Any K in, T out.
- ``forward(obs, pos, origin, x, p, misses, actions)``: both, ``(clear, next state)``; ``observe`` /
  ``predict``: the same two steps with the mid state as ``(pos, origin, rows)`` (what the exported step uses).
- ``initial_state(n)`` and ``reset(state, mask)``: the episode-start state (``pack(initial_state(n), T)``).

- ``state_tensors(arrays)``: (pos, origin, x, p, misses) from ``pack``'s ``trk_*`` arrays.

So the agent's frame ``s = unpack(arrays); clear = clearances(obs, s); arrays = pack(advance(obs, s, a), T)``
is ``clear, *mid = fe.clearances(obs, *state); state = fe.advance(*mid, a)`` with ``state =
state_tensors(arrays)``. Exported, the graph's ``obs`` keeps the dtype it was traced with (float32 for
the agent's observations); onnxruntime has float64 kernels for every op used (asin: see below).

Agreement with the brute-force per-world definition (``tests/track_reference.py``, compared by
``tests/test_track_graph.py``): every discrete decision is the same
arithmetic on the same float64 values (wall signatures, wall-reading removal, grouping, detection
order, births, misses, mirroring, dead reckoning, the wall check), and the bearing's sines and cosines
are the planner's own ``math.cos``/``math.sin`` values, tabulated. What differs by a few ulps is linear
algebra: the 2x2 inverses (closed form here, LAPACK there), the order of the few-term sums inside
numpy's einsum/matmul, ``hypot`` (here ``sqrt(dx^2 + dy^2)``), each horizon frame's closest approach (here
``d0 + clamp(-(d0 . dv) / |dv|^2, k, k + 1) dv``, the planner's ``segment_closest_approach(d0 + k dv, dv)``
in another order) and ``asin`` (here float32 asin refined by one float64 Newton step, via
``asin x = pi/2 - 2 asin sqrt((1 - x) / 2)`` above 0.5: onnxruntime has no float64 Asin; one step takes
float32's ~1e-7 to ~1e-15), and where the relative speed is below 1e-150 m/s (the closest approach's
|dv|^2 is clamped at 1e-300). Measured (``pytest tests/test_track_graph.py -s``): clearances
and tracks within 1.9e-12 of numpy's over the test's 2,720 env frames of ``mixed``, ``fast`` (40 m/s) and
300 obstacles at T = 8 (269 frames cut by the capacity rule), with no discrete difference; within 2e-12
over 16,800 env frames of ``mixed`` and ``fast`` in a longer run of the same comparison.

The one known divergence is an EXACT tie in the association: two (track, detection) pairs with
bit-for-bit equal Mahalanobis costs (mirror-symmetric tracks, e.g. births from a ring of detections
when every sector reads an obstacle). Here the pair first in (track, detection-order) order wins; numpy
takes whichever its unstable ``argsort`` of the flattened costs puts first (on AVX-512 numpy 2.x it is
neither the first nor the last reliably, so numpy on another CPU may choose differently too). Both are
valid greedy associations, but the tracks differ from then on. Seen 3 times in 6,080 env frames with
300 obstacles (not at all with the scenarios' 12). A capacity cut between tracks at exactly equal
distances is handled like ``pack`` (stable: the earlier slot first); near-ties within an ulp of the
gate, of the drop distance or of a cut could in principle go either way; none was seen.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from torch import nn

from uavnav.planners.track import TrackPlanner, wall_scale
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS

_F64 = torch.float64


def _asin(x: torch.Tensor) -> torch.Tensor:
    """asin of x in [0, 1] in float64 (float32 asin, one Newton step; cos >= 0.86 at every step)."""
    high = x > 0.5
    u = torch.where(high, torch.sqrt((1.0 - x) * 0.5), x)                              # u in [0, 0.5]
    y = torch.asin(u.float()).double()
    y = y - (torch.sin(y) - u) / torch.cos(y)                      # one step: float32's 1e-7 -> ~1e-15
    return torch.where(high, math.pi / 2 - 2.0 * y, y)


def _rounds(cost: torch.Tensor, assign: torch.Tensor, blocked: torch.Tensor, live: torch.Tensor) -> torch.Tensor:
    """The association's later rounds (see :func:`_mutual_best`) after the first round's pairs ``assign``, the pairs
    ``blocked`` (N, T, D) by them (their rows and columns) and the ``live`` pairs, scripted: an ONNX ``If`` that
    skips them when the first round left no live pair unblocked (most frames; a bool test, the costs with the
    blocked pairs dropped being made only inside), holding the ``Loop`` of the rounds for the frames that need more.
    A pair is live while its cost is finite, so inside "any live pair" is ``cost.min() < inf``: one ``ReduceMin``."""
    if bool((live & ~blocked).any()):
        cost = torch.where(blocked, math.inf, cost)
        t, d = cost.shape[1], cost.shape[2]
        dets = torch.arange(d).view(1, 1, d)
        tracks = torch.arange(t).view(1, t, 1)
        while bool(cost.min() < math.inf):
            row_first = torch.argmin(cost, dim=2, keepdim=True)  # (N, T, 1): first on ties
            col_first = torch.argmin(cost, dim=1, keepdim=True)  # (N, 1, D): first on ties
            take = (dets == row_first) & (tracks == col_first) & (cost < math.inf)
            assign = assign | take
            cost = torch.where(take.any(2, keepdim=True) | take.any(1, keepdim=True), math.inf, cost)
    return assign


def _mutual_best(cost: torch.Tensor, gate: float, valid: torch.Tensor | None = None,
                 index: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """The planner's greedy gated association on (N, T, D) costs (inf, or not ``valid``: no pair): assign
    (N, T, D) bool.

    Greedy takes the cheapest pair left within the gate (first in (track, detection) order on equal costs),
    drops its track's and detection's other pairs, and again. Every pair that is the first minimum of both its
    row and its column (in that order) is one greedy takes: a pair greedy takes before it is cheaper, or as
    cheap and earlier, so it shares neither its track nor its detection. Taking all of them at once, dropping
    their rows and columns and repeating therefore gives greedy's pairs exactly, in a few rounds instead of
    min(T, D): the first global minimum is always one of them, so each round takes at least one pair and the
    loop ends. Costs beyond the gate (and NaN, which must not hide a row's or column's minimum) are inf from
    the start, so a pair is live while its cost is finite. The first round is plain graph nodes (most frames
    need none after it); the rest are :func:`_rounds`. ``index``: the track and detection numbers (1, T, 1) and
    (1, 1, D) int64, if the caller has them (the front end slices them from constants: no shape nodes).
    """
    if index is None:
        t, d = cost.shape[1], cost.shape[2]
        index = (torch.arange(t).view(1, t, 1), torch.arange(d).view(1, 1, d))
    live = cost <= gate                                      # NaN: False
    return _best_rounds(cost, live if valid is None else live & valid, index[0], index[1])


def _best_rounds(cost: torch.Tensor, live: torch.Tensor, tracks: torch.Tensor, dets: torch.Tensor) -> torch.Tensor:
    """:func:`_mutual_best` on the pairs ``live`` (N, T, D) bool, ``tracks`` (1, T, 1) and ``dets`` (1, 1, D) the
    track and detection numbers."""
    cost = torch.where(live, cost, math.inf)
    row_first = torch.argmin(cost, dim=2, keepdim=True)          # (N, T, 1): first on ties; one ArgMin node
    col_first = torch.argmin(cost, dim=1, keepdim=True)          # (N, 1, D)
    take = (dets == row_first) & (tracks == col_first) & live
    return _rounds(cost, take, take.any(2, keepdim=True) | take.any(1, keepdim=True), live)


with warnings.catch_warnings():     # scripted, not traced: a traced loop would keep the probe's round count
    warnings.simplefilter("ignore", DeprecationWarning)   # torch 2.13 calls torch.jit deprecated; it is pinned
    _rounds = torch.jit.script(_rounds)


DET = 7
"""Width of a detection row: the centre z (2), its covariance R row by row (4), a 1."""

ROW = 21
"""Width of a track row, the layout every stage works on: x (columns 0-3: x, y, vx, vy), p (4-19: the 4 x 4
covariance row by row), m1 (20: misses + 1, so 0 = an empty slot; a float, like the rest)."""


def _pcol(i: int, j: int) -> int:
    """A track row's column of the covariance entry p[i, j] (p row by row in columns 4-19)."""
    return 4 + 4 * i + j


def _sector_tables(s: int, va: float) -> dict[str, list]:
    """Per sector (S, 15): the bearing's (c, sn), the parts of the detection covariance rot diag(va, vb)
    rot^T row by row, so that cov = pvaq + (rr * vb) * ts, and a 1 (the detection row's last column, so that a
    newborn track's row is one product, ``det_row``): ``tab_roll`` (S * S, 15) at a group's nearest sector's
    centre (row k S + j: sector (k + j) % s, j steps on from the group's head k), ``tab_e`` at a two-sector group's
    shared edge (head k). The planner's own ``math.cos``/``math.sin``."""
    width = 2.0 * np.pi / s

    def table(bearings):
        rows = []
        for b in bearings:
            c, sn = math.cos(b), math.sin(b)
            ca, sa = c * va, sn * va
            rows.append([c, sn, ca * c, ca * sn, sa * c, sa * sn, sn, sn, c, c, sn, -c, -sn, c, 1.0])
        return rows
    centre = table([k * width for k in range(s)])
    return {"tab_roll": [centre[(k + j) % s] for k in range(s) for j in range(s)],
            "tab_e": table([(k + 0.5) * width for k in range(s)])}


def _row_maps(birth_var: float) -> dict[str, np.ndarray]:
    """Constant matrices on track rows (row vectors: ``rows @ m``): ``pred_map`` the prediction F x, F p F^T (0/1
    entries; each output a sum of at most four inputs plus exact zeros, so within an ulp or two of the planner's
    pairwise sums), ``det_row`` a detection as a newborn track's row (one input each, the birth row's constants
    from the detection's 1: exact) and the drift noise row."""
    f = _pcol
    left, right = np.zeros((ROW, ROW)), np.zeros((ROW, ROW))
    for a, b in ((0, 0), (2, 0), (1, 1), (3, 1), (2, 2), (3, 3)):      # F = I + (0 <- 2) + (1 <- 3)
        left[a, b] = 1.0                                                # x: F x
        for j in range(4):
            left[f(a, j), f(b, j)] = 1.0                                # p: F p (a row of p: one of F's sums)
            right[f(j, a), f(j, b)] = 1.0                               # then (F p) F^T
    for c in range(4):
        right[c, c] = 1.0
    left[20, 20] = right[20, 20] = 1.0
    det = np.zeros((DET, ROW))              # a detection (z0, z1, r00, r01, r10, r11, 1) as a newborn track's row
    for a, b in ((0, 0), (1, 1), (2, f(0, 0)), (3, f(0, 1)), (4, f(1, 0)), (5, f(1, 1))):
        det[a, b] = 1.0
    birth = np.zeros(ROW)
    birth[f(2, 2)] = birth[f(3, 3)] = birth_var
    birth[20] = 1.0                         # misses 0
    det[DET - 1] = birth                    # the 1's row: no column holds both a detection's entry and birth's
    noise = np.zeros(ROW)
    noise[f(2, 2)] = noise[f(3, 3)] = 1.0
    return {"pred_map": left @ right, "det_row": det, "noise_row": noise}


def _clear_map(horizon: int, gain: float = 1.0) -> np.ndarray:
    """(21, 5 + horizon) on track rows: x, y, vx, vy, m1 (exact: one entry each), then frame k's half position
    variance 0.5 (p00 + p11) + (k + 1) (p02 + p13) + 0.5 (k + 1)^2 (p22 + p33) (the planner's 0.5 var_k) times
    ``gain`` ** 2, so that its square root is the widening gain times sigma (bit for bit for a power-of-two gain,
    like the planner's 2)."""
    f = _pcol
    m = np.zeros((ROW, 5 + horizon))
    for c, col in enumerate((0, 1, 2, 3, 20)):
        m[col, c] = 1.0
    for k in range(horizon):
        g2 = float(gain) ** 2
        m[f(0, 0), 5 + k] = m[f(1, 1), 5 + k] = 0.5 * g2
        m[f(0, 2), 5 + k] = m[f(1, 3), 5 + k] = float(k + 1) * g2
        m[f(2, 2), 5 + k] = m[f(3, 3), 5 + k] = 0.5 * (k + 1) ** 2 * g2
    return m


def _slots(mask: torch.Tensor, numbers: torch.Tensor) -> torch.Tensor:
    """(1, n, 1) int64 slot numbers 1 .. n for :meth:`TrackFrontEnd._pack`, n as in :func:`_used`, taken from
    ``numbers``, a constant (1, M, 1) of 1 .. M (one ``Slice``, no ``Range``)."""
    return _head(numbers, _used(mask), 1)


def _used(mask: torch.Tensor) -> torch.Tensor:
    """n ((1,) int64): the slots the rows of ``mask`` (N, M) bool use, used slots first in every row, n = the most
    any row uses, at least 1 (a data-dependent size: ``_head(x, n, 1)`` is ``x[:, :n]``, and the stages
    after it work on the slots in use, not on all M)."""
    return torch.clamp(_count(mask), min=1)


def _count(mask: torch.Tensor) -> torch.Tensor:
    """(1,) int64: the most set entries any row of ``mask`` (N, M) or (N, M, 1) bool has (0 if none)."""
    return mask.long().sum(list(range(1, mask.dim()))).amax(0, keepdim=True)


def _mirror(pred: torch.Tensor, xy: torch.Tensor, v: torch.Tensor, a: torch.Tensor, org: torch.Tensor,
            over: torch.Tensor, under: torch.Tensor, out: torch.Tensor, valid: torch.Tensor, lo: float, hi: float
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """The planner's mirroring at the known walls: (the predicted rows ``pred`` (N, K, 21), their xy (N, K, 2))
    after it: on an axis where any track flips (is ``out``, ``over`` | ``under``, and ``valid``), every track's
    coordinate becomes its absolute one ``a`` (mirrored if outside) minus ``org``, as the planner computes it;
    flipped velocities change sign.

    Scripted: one ONNX ``If`` on any ``out`` (an empty slot's too: it is rare, and the branch leaves the rows as they
    are where no valid track flips; one ``And`` fewer for every frame), so that the frames where no track crosses
    a known wall (nearly all) skip it, rows and all (the rows are put together again only inside).
    """
    if bool(out.any()):
        flip = out & valid
        a2 = torch.where(out, torch.where(over, 2 * hi, 2 * lo) - a, a)           # mirrored where outside
        xy = torch.where(flip.any(1, keepdim=True), a2 - org, xy)                 # the whole row, per axis
        v = torch.where(flip, -v, v)
        pred = torch.cat([xy, v, pred[:, :, 4:]], 2)
    return pred, xy


def _spread(two: torch.Tensor, dist: torch.Tensor, rad: float, one: float) -> torch.Tensor:
    """The bearing's standard deviation (N, S, 1) of each group: ``max(asin(rad / dist), 1e-3) / sqrt(3)`` for a
    two-sector group (``two``), the sector's ``one`` = width / sqrt(12) for the rest (the planner's ``sb``).

    Scripted: one ONNX ``If``, so that the frames without a two-sector group skip the asin; those get ``one`` as a
    (1, 1, 1) constant (it broadcasts where it is used), so that no node builds the (N, S, 1) tensor of it.
    """
    if bool(two.any()):
        if rad >= 1e-9:                                                          # dist >= rad: ratio <= 1
            ratio = rad / dist
        else:
            ratio = torch.clamp(rad / torch.clamp(dist, min=1e-9), max=1.0)
        return torch.where(two, torch.clamp(_asin(ratio), min=1e-3) / math.sqrt(3.0), one)
    return torch.full([1, 1, 1], one, dtype=dist.dtype)


def _nearest(keep: torch.Tensor, dist: torch.Tensor, t: int, slots: torch.Tensor) -> torch.Tensor:
    """``pack``'s capacity rule on (N, K, 1) kept tracks at ``dist`` (N, K, 1): with more than t, the t nearest
    (stable on equal distances); ``slots`` (1,) int64: K, the slots in use (no more can be kept).

    Scripted: an ONNX ``If`` on K > t holding a second on the count, so that most frames run one ``If`` (no
    count: K <= t), the count runs only where K > t and the (N, K, K) ranking only in the rare frames that have
    more than t tracks (nested: one ``If`` in most frames, where an ``and`` of the two tests makes two).
    """
    if bool(slots > t):
        if bool(keep.long().sum(1).max() > t):
            k2, d2 = keep[:, :, 0], dist[:, :, 0]
            ids = torch.arange(k2.shape[1])
            before = (d2[:, None, :] < d2[:, :, None]) | ((d2[:, None, :] == d2[:, :, None])
                                                          & (ids[None, None, :] < ids[None, :, None]))
            rank = (k2[:, None, :] & before).long().sum(2)                           # among the kept, stable
            keep = (k2 & (rank < t)).unsqueeze(2)
    return keep


def _fix_walls(r: torch.Tensor, pos: torch.Tensor, origin: torch.Tensor, tab: torch.Tensor, wall_ks: torch.Tensor,
               wall_sks: torch.Tensor, scale_fin: torch.Tensor, scale_seen: torch.Tensor, wall_axis: torch.Tensor,
               rng: float, tol: float) -> torch.Tensor:
    """The planner's ``_fix_walls`` on (N, 2) origins: the origin with an unknown axis (NaN) fixed from a wall's
    signature (in wall order; a fix counts at once). ``tab`` (2, 4): each wall's (sign, offset), its fix = sign d +
    offset. An axis is known where the origin returned is finite (a fix is), so that the ``If`` has one output.

    Scripted: one ONNX ``If`` that skips the signature tests once every axis of the batch is fixed (on recorded
    ``mixed`` frames, all but the first few of an episode), holding a second that skips them where no wall on an
    axis still unknown has its nearest sector reading anything (a signature needs that reading): on ``bench act``'s
    frames of dqn-fast an axis is unknown in 54% of the frames, a candidate in 13% (``research/frame_kinds.py``).
    """
    org = origin
    if bool(torch.isnan(origin.sum())):     # an axis not fixed yet (origin: finite or NaN)
        # index_select: one Gather each (a scripted r[:, wall_ks] adds a Slice of the whole of r)
        rk = torch.index_select(r, 1, wall_ks)                                       # (N, 4)
        if bool(((rk < rng - 1e-6) & torch.isnan(torch.index_select(origin, 1, wall_axis))).any()):
            org = _signatures(r, pos, origin, rk, tab, wall_sks, scale_fin, scale_seen, wall_axis, rng, tol)
    return org


def _signatures(r: torch.Tensor, pos: torch.Tensor, org: torch.Tensor, rk: torch.Tensor, tab: torch.Tensor,
                wall_sks: torch.Tensor, scale_fin: torch.Tensor, scale_seen: torch.Tensor, wall_axis: torch.Tensor,
                rng: float, tol: float) -> torch.Tensor:
    """:func:`_fix_walls`' signature tests on the origin ``org`` (NaN: an axis not known), ``rk`` (N, 4) the readings
    of each wall's nearest sector: the origin with the axes they fix."""
    d = rk / wall_sks
    pred = d[:, :, None] * scale_fin                                             # (N, 4, S): each wall at once
    seen = scale_seen & (pred < rng - 0.5)
    r3 = r.unsqueeze(1)
    matches = (seen & (torch.abs(r3 - pred) < tol)).long().sum(2)
    bad = (seen & (r3 > pred + tol)).any(2)
    sign = (rk < rng - 1e-6) & (matches >= 2) & ~bad                             # (N, 4)
    fixed = (d * tab[0] + tab[1]) - torch.index_select(pos, 1, wall_axis)        # (N, 4): each wall's fix
    # walls 0, 1 fix axes 0, 1; walls 2, 3 only what is still unknown
    first, second = sign[:, :2], sign[:, 2:]
    return torch.where(org == org, org, torch.where(first, fixed[:, :2], torch.where(second, fixed[:, 2:], org)))


class _Rows(torch.autograd.Function):
    """``x`` (N, M, C) at the rows ``index`` (N, K) int64 of each batch row: (N, K, C), one ONNX ``GatherND``
    (batch_dims 1; a traced ``torch.gather`` would add the nodes that expand the index)."""

    @staticmethod
    def forward(ctx, x, index):
        return torch.gather(x, 1, index[:, :, None].expand(-1, -1, x.shape[2]))

    @staticmethod
    def symbolic(g, x, index):
        axis = g.op("Constant", value_t=torch.tensor([2], dtype=torch.int64))
        return g.op("GatherND", x, g.op("Unsqueeze", index, axis), batch_dims_i=1)


def _define_op(name: str, schema: str, impl, symbolic) -> None:
    """``torch.ops.uavnav.<name>``: an operator with the eager ``impl`` and the ONNX ``symbolic``. An operator, not
    an autograd ``Function``, so that scripted code (the ``If`` branches) can call it too; defined once (a reloaded
    module finds it there)."""
    try:
        if getattr(torch.ops.uavnav, name) is not None:
            return
    except (AttributeError, RuntimeError):
        pass
    torch.library.define(f"uavnav::{name}", schema)
    torch.library.impl(f"uavnav::{name}", "CompositeExplicitAutograd")(impl)
    torch.onnx.register_custom_op_symbolic(f"uavnav::{name}", symbolic, 17)


def _reshape0_impl(x, shape):
    return x.reshape([x.shape[i] if d == 0 else d for i, d in enumerate(shape)]).clone()


def _reshape0_symbolic(g, x, shape):
    from torch.onnx import symbolic_helper

    dims = symbolic_helper._get_const(shape, "is", "shape")
    return g.op("Reshape", x, g.op("Constant", value_t=torch.tensor(list(dims), dtype=torch.int64)))


def _head_impl(x, n, axis):
    return x.narrow(axis, 0, min(int(n.reshape(-1)[0]), x.shape[axis])).clone()


def _head_symbolic(g, x, n, axis):
    from torch.onnx import symbolic_helper

    dim = symbolic_helper._get_const(axis, "i", "axis")
    return g.op("Slice", x, g.op("Constant", value_t=torch.tensor([0], dtype=torch.int64)), n,
                g.op("Constant", value_t=torch.tensor([int(dim)], dtype=torch.int64)))


# reshape0(x, shape): x reshaped to shape, where a 0 keeps x's size on that axis (ONNX Reshape's rule; one -1 at
# most, and the exporter's shape inference needs one beside a 0), exported as one Reshape with a constant shape,
# where a reshape(x.shape[0], ...) would add the nodes that compute the shape.
_define_op("reshape0", "(Tensor x, int[] shape) -> Tensor", _reshape0_impl, _reshape0_symbolic)
# head(x, n, axis): the first n ((1,) int64, as _used gives it) entries of x along axis, one Slice with n as its
# end (a traced x[:, :n] adds an Unsqueeze of n, a slice to a traced size the Shape nodes that compute it); like
# ONNX Slice, an n beyond the axis takes it whole. Scripted branches call it too, so that only the branch that
# needs a slice runs it.
_define_op("head", "(Tensor x, Tensor n, int axis) -> Tensor", _head_impl, _head_symbolic)


def _sumsq_impl(x, axis):
    return (x * x).sum(axis, keepdim=True)


def _sumsq_symbolic(g, x, axis):
    from torch.onnx import symbolic_helper

    dim = int(symbolic_helper._get_const(axis, "i", "axis"))
    if g.opset < 18:                                                            # axes: an attribute until opset 18
        return g.op("ReduceSumSquare", x, axes_i=[dim], keepdims_i=1)
    return g.op("ReduceSumSquare", x, g.op("Constant", value_t=torch.tensor([dim], dtype=torch.int64)), keepdims_i=1)


# sumsq(x, axis): the sum of squares along axis (kept), one ReduceSumSquare where the exporter writes a Mul and a
# ReduceSum (onnxruntime gives the same float64 sums, bit for bit)
_define_op("sumsq", "(Tensor x, int axis) -> Tensor", _sumsq_impl, _sumsq_symbolic)


def _head(x: torch.Tensor, n: torch.Tensor, axis: int) -> torch.Tensor:
    """``x[:, :n]`` along ``axis`` as one ``Slice`` (see ``head`` above)."""
    return torch.ops.uavnav.head(x, n, axis)


def _reshape0(x: torch.Tensor, shape: list[int]) -> torch.Tensor:
    """``x`` reshaped to ``shape``, 0 = keep this axis (see ``reshape0`` above)."""
    return torch.ops.uavnav.reshape0(x, shape)


def _kalman_maps() -> dict[str, np.ndarray]:
    """The Kalman update's constant 0/1 (and -1) matrices, exact products (one term, or a sum of two):

    ``kal_in`` (28, 26) on [track row (21), detection (7)]: S = P[:2, :2] + R as (a, b) and (d, -c), so that
    det S = a d + b (-c) is one product and one sum (a d - b c to the bit), its adjugate (d, -b, -c, a),
    P[:, :2] (row-major, 8), then [nu | P[:2, :]]^T (5 x 2, row-major: nu = z - x[:2]), so that the 26 columns
    are 13 rows of 2 (:func:`_kalman_terms` takes every term from one reshape and one split);
    ``kal_out`` (20, 20) from the step K [nu | P[:2, :]] (4 x 5, row-major) to the row's x (+ K nu) and
    p (- K P[:2, :]); ``kal_half`` (20, 20): 0.5 (I + the transpose of p), so that the row times it is x and
    0.5 (p + p^T) (0.5 p_ij + 0.5 p_ji rounds once, like 0.5 (p_ij + p_ji); the diagonal's entry is 1)."""
    f = _pcol
    z0 = ROW                                # the detection's columns: z0, z1, r00, r01, r10, r11, 1
    m_in = np.zeros((ROW + DET, 26))
    for c, (src, sign) in enumerate(((0, 1.0), (1, 1.0), (3, 1.0), (2, -1.0))):    # a, b, d, -c
        i, j = divmod(src, 2)
        m_in[f(i, j), c] = m_in[z0 + 2 + src, c] = sign
    for c, (src, sign) in enumerate(((3, 1.0), (1, -1.0), (2, -1.0), (0, 1.0))):   # d, -b, -c, a
        i, j = divmod(src, 2)
        m_in[f(i, j), 4 + c] = m_in[z0 + 2 + src, 4 + c] = sign
    for i in range(4):
        for j in range(2):
            m_in[f(i, j), 8 + 2 * i + j] = 1.0                                      # P[:, :2]
    for a in range(2):
        m_in[z0 + a, 16 + a], m_in[a, 16 + a] = 1.0, -1.0                          # nu_a
        for j in range(4):
            m_in[f(a, j), 18 + 2 * j + a] = 1.0                                     # P[a, j]
    m_out, m_sym = np.zeros((20, 20)), np.zeros((20, 20))
    for i in range(4):
        m_out[5 * i, i] = 1.0                                                       # x_i += (K nu)_i
        m_sym[i, i] = 1.0
        for j in range(4):
            m_out[5 * i + 1 + j, f(i, j)] = -1.0                                    # p_ij -= (K P[:2, :])_ij
            m_sym[f(j, i), f(i, j)] = 1.0
    return {"kal_in": m_in, "kal_out": m_out, "kal_half": 0.5 * (np.eye(20) + m_sym)}


def _kalman_terms(zr: torch.Tensor, rows: torch.Tensor, m_in: torch.Tensor, view: list[int]
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The Kalman update's S^-1 (..., 2, 2), P[:, :2] (..., 4, 2) and [nu | P[:2, :]]^T (..., 5, 2) of the (N, K, 21)
    track rows and their detections ``zr`` (see :func:`_kalman_maps`): every term a block of rows of the product's
    ``view``, (N, K, 13, 2) ([0, -1, 13, 2]) or, for K = 1, (N, 13, 2) ([-1, 13, 2]), so that no term needs a
    reshape of its own."""
    lin = _reshape0(torch.matmul(torch.cat([rows, zr], 2), m_in), view)
    ab, dc, adj, p_c, nu_t = torch.split(lin, [1, 1, 2, 4, 5], dim=-2)
    return adj / (ab * dc).sum(-1, keepdim=True), p_c, nu_t                        # S^-1 = adj S / det S


def _kalman_apply(inv: torch.Tensor, p_c: torch.Tensor, nu_t: torch.Tensor, rows20: torch.Tensor,
                  used: torch.Tensor, m_out: torch.Tensor, m_half: torch.Tensor) -> torch.Tensor:
    """x and p (N, K, 20) after the update from :func:`_kalman_terms`' terms, where ``used`` (the rest as they were)."""
    gain = torch.matmul(p_c, inv)                                                  # K = P[:, :2] S^-1 (..., 4, 2)
    step = torch.matmul(gain, nu_t.transpose(-2, -1))                              # K [nu | P[:2, :]] (..., 4, 5)
    raw = rows20 + torch.matmul(_reshape0(step, [0, -1, 20]), m_out)               # x + K nu, p - K P[:2, :]
    return torch.where(used, torch.matmul(raw, m_half), rows20)                   # x, 0.5 (p + p^T)


def _pair_cost(det: torch.Tensor, rows: torch.Tensor, m_row: torch.Tensor, m_det: torch.Tensor) -> torch.Tensor:
    """The Mahalanobis cost nu^T S^-1 nu (N, T, D) of every (track, detection) pair of the (N, T, 21) track rows
    and the (N, D, 7) detections (the planner's product, as :func:`_one_pair` takes it), from ``kal_in``'s columns of
    S, its adjugate and nu only (``cost_row``, ``cost_det``: 10 of its 26, the track row's and the detection's parts;
    each column holds at most one entry of each, so their sum is the one-rounding sum ``[row, det] @ kal_in``
    gives)."""
    lin = torch.matmul(rows, m_row).unsqueeze(2) + torch.matmul(det, m_det).unsqueeze(1)     # (N, T, D, 10)
    ab, dc, adj, nu_t = torch.split(_reshape0(lin, [0, 0, -1, 5, 2]), [1, 1, 2, 1], dim=3)  # rows of 2
    inv = adj / (ab * dc).sum(4, keepdim=True)                                                 # S^-1 (., 2, 2)
    return _reshape0(torch.matmul(torch.matmul(nu_t, inv), nu_t.transpose(3, 4)), [0, 0, -1])


def _one_pair(det: torch.Tensor, dvalid: torch.Tensor, rows: torch.Tensor, rows20: torch.Tensor, m1: torch.Tensor,
              valid_t: torch.Tensor, kal_in: torch.Tensor, kal_out: torch.Tensor, kal_half: torch.Tensor, gate: float
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_associate` for one track slot and one detection slot ((N, 1, 21) rows, (N, 1, 7) detections): the
    Kalman update's own S^-1 and nu give the pair's cost, nu^T S^-1 nu (the planner's product, as the general path's
    :func:`_pair_cost` gives it), and the pair is taken if it is live, without the association or the product that
    picks each track's detection."""
    inv, p_c, nu_t = _kalman_terms(det, rows, kal_in, [-1, 13, 2])               # K = 1: (N, ., 2) terms
    nu = torch.narrow(nu_t, 1, 0, 1)                                             # nu^T (N, 1, 2)
    cost = torch.matmul(torch.matmul(nu, inv), nu.transpose(1, 2))               # (N, 1, 1), as live's
    live = (cost <= gate) & valid_t & dvalid.unsqueeze(1)                        # (N, 1, 1); NaN: False
    upd = _kalman_apply(inv, p_c, nu_t, rows20, live, kal_out, kal_half)
    # the births (N, D', 1) as live's (N, 1, 1): D' = 1; live implies dvalid, so dvalid and not live is one Xor
    return upd, torch.where(live, 1.0, m1 + 1.0), torch.logical_xor(dvalid.unsqueeze(1), live)


def _associate(go: torch.Tensor, one: torch.Tensor, n_t: torch.Tensor, n_d: torch.Tensor, det: torch.Tensor,
               dvalid: torch.Tensor, rows: torch.Tensor, rows20: torch.Tensor, m1: torch.Tensor, valid_t: torch.Tensor,
               index_t: torch.Tensor, index_d: torch.Tensor, kal_in: torch.Tensor, cost_row: torch.Tensor,
               cost_det: torch.Tensor, kal_out: torch.Tensor, kal_half: torch.Tensor, gate: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The association and the Kalman update: (x and p (N, T', 20), misses + 1 after the frame (N, T', 1), the
    detections not associated (N, D') bool) from the (N, T', 21) track rows (``rows20``, ``m1``: their columns
    0-19 and 20, ``valid_t``: m1 > 0.5, the slots holding a track) and the (N, D', 7) detections, ``n_t`` and
    ``n_d`` ((1,) int64) T' and D', ``index_t`` (1, T, 1) and ``index_d`` (1, 1, D) the track and detection numbers
    (T >= T', D >= D': the general path slices them to T' and D', so that the other frames do not); ``go`` and
    ``one`` ((1,) bool): some env has a track and some env a detection; one track slot and one detection slot (which
    implies ``go``).

    Scripted: an ONNX ``If`` on ``one`` takes :func:`_one_pair` (30% of ``bench act``'s frames of dqn-mixed, 19% of
    dqn-fast's, ``research/frame_kinds.py``), in one ``If`` level; its other side holds a second ``If`` on ``go``, so
    that the frames where no pair can exist (no track or no detection: 32% of dqn-mixed's frames) skip the cost, the
    association and the update: every track then misses, every detection is born. (With the ``If`` on ``go``
    holding the one on one pair instead, the frames with one pair run two ``If`` levels, those with none one. An
    ``If`` costs 1-2 us in the step, ``research/step_costs.py``, and the frames with one pair lie nearer the p50:
    this order, against that one, ``research/bench_step_ab.py --paired`` 0.991 dqn-mixed, 0.993 drqn-mixed, 1.004
    ddqn-mixed, A / A 0.995-1.008.)
    The general path computes every pair's cost (:func:`_pair_cost`), associates, then picks each track's detection
    by a product
    and updates the T' tracks as :func:`_one_pair` updates one. Computing every pair's update terms and picking
    the assigned pairs' updates takes 5 nodes fewer but is slower, as the pairs' 2 x 2 products, batched over T' D'
    pairs, cost more than the nodes (updating the tracks only, against it: ``research/bench_step_ab.py --paired``
    0.987-0.992).
    """
    if bool(one):
        return _one_pair(det, dvalid, rows, rows20, m1, valid_t, kal_in, kal_out, kal_half, gate)
    if bool(go):
        cost = _pair_cost(det, rows, cost_row, cost_det)
        live = (cost <= gate) & valid_t & dvalid.unsqueeze(1)         # nu^T S^-1 nu within the gate (NaN: False)
        tracks, dets = torch.ops.uavnav.head(index_t, n_t, 1), torch.ops.uavnav.head(index_d, n_d, 2)
        assign = _best_rounds(cost, live, tracks, dets)                           # (N, T', D')
        af = assign.to(torch.float64)
        used = af.amax(2, keepdim=True) > 0.5                                    # (N, T', 1)
        # each track's detection (zeros where it has none: its update is computed, finite, and not used), then
        # the update of T' tracks as _one_pair's, not of every pair (its 2 x 2 products batched over T' D')
        inv, p_c, nu_t = _kalman_terms(torch.matmul(af, det), rows, kal_in, [0, -1, 13, 2])
        upd = _kalman_apply(inv, p_c, nu_t, rows20, used, kal_out, kal_half)
        # a detection taken is valid: valid and not taken is one Xor
        return upd, torch.where(used, 1.0, m1 + 1.0), torch.logical_xor(dvalid, assign.any(1)).unsqueeze(2)
    return rows20, m1 + 1.0, dvalid.unsqueeze(2)


def _wall_block(clear: torch.Tensor, pos3: torch.Tensor, org3: torch.Tensor, ahead: torch.Tensor, radius: float,
                size: float) -> torch.Tensor:
    """``clear`` (N, 16) with -1e9 where the heading's steps ``ahead`` (16, 2) leave the airspace on a fixed axis
    (``pos3``: the UAV's position, ``org3``: the origin, NaN where not fixed, both (N, 1, 2)). A comparison with NaN
    (an axis not fixed) is False, so the unknown axes need no mask. Plain nodes: an ``If`` that skipped the check
    where the UAV was far from every fixed wall cost more than it saved (the check runs in 45-71% of
    ``bench act``'s frames, ``research/frame_kinds.py``'s ``near_wall``; ``research/bench_step_ab.py --paired``
    0.985-0.999 without it)."""
    a = (pos3 + ahead) + org3                                       # (N, 16, 2), the planner's sum in its order
    out = (a < radius) | (a > size - radius)                        # the planner's not (a >= r and a <= size - r)
    return torch.where(out.any(2), -1e9, clear)


with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    _associate = torch.jit.script(_associate)
    _nearest = torch.jit.script(_nearest)
    _mirror = torch.jit.script(_mirror)
    _spread = torch.jit.script(_spread)
    _fix_walls = torch.jit.script(_fix_walls)


def _inv4(m: torch.Tensor) -> torch.Tensor:
    """The inverses of 2 x 2 matrices held row by row in the last axis (..., 4)."""
    a, b, c, d = torch.unbind(m, -1)
    det = a * d - b * c
    return torch.stack([d / det, -b / det, -c / det, a / det], -1)


def _mv4(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """m v for 2 x 2 matrices ``m`` (..., 4) row by row and vectors ``v`` (..., 2)."""
    return torch.stack([m[..., 0] * v[..., 0] + m[..., 1] * v[..., 1], m[..., 2] * v[..., 0] + m[..., 3] * v[..., 1]],
                       -1)


def _shared_points(pos: torch.Tensor, points: torch.Tensor, spread: torch.Tensor, valid: torch.Tensor,
                   axis: torch.Tensor, rad: float, lat0: float, along: float
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The shared echoes as measurements of obstacle centres: (z (N, M, 2) in the start-fixed frame: ``pos`` + the
    point + ``rad`` along the sender's ray ``axis`` (N, M, 2), a unit vector or 0 where not known; their covariances
    R (N, M, 4) row by row: ``along`` along the ray, spread^2 / 3 + ``lat0`` across it (both across where the ray is
    not known); ok (N, M): valid and finite). Invalid points read 0 (finite: they pass through products)."""
    ok = valid & torch.isfinite(points).all(2) & torch.isfinite(spread) & torch.isfinite(axis).all(2)
    a = torch.where(ok.unsqueeze(2), axis.to(_F64), 0.0)
    q = torch.where(ok.unsqueeze(2), points.to(_F64), 0.0) + rad * a
    sp = torch.where(ok, spread.to(_F64), 0.0)
    lat = torch.clamp(sp * sp / 3.0 + lat0, min=1e-6)                                     # (N, M)
    dv = along - lat
    a0, a1 = a[..., 0], a[..., 1]
    cross = dv * a0 * a1
    return pos.unsqueeze(1) + q, torch.stack([lat + dv * a0 * a0, cross, cross, lat + dv * a1 * a1], -1), ok


def _delayed_terms(rows: torch.Tensor, drift: float, q_floor: float, e42: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The previous frame's position of each (N, T, 21) track row, as the measurement of a shared echo sees it:
    (y = x[:2] - x[2:] (N, T, 2), its covariance Y = H G (N, T, 4) row by row, G = cov(x, y) = P H^T + [0; Q]
    (N, T, 4, 2)) with H = [I, -I] and Q the drift noise the last prediction added (q_v I on the velocity, from the
    speed, which a prediction and a mirroring leave as it is). ``e42``: (4, 2) ones at (2, 0) and (3, 1)."""
    x = rows[..., :4]
    p = _reshape0(rows[..., 4:20], [0, -1, 4, 4])
    qv = torch.linalg.vector_norm(x[..., 2:4], dim=2) * drift + q_floor                  # (N, T)
    g = p[..., :, 0:2] - p[..., :, 2:4] + (qv * qv)[..., None, None] * e42
    return x[..., 0:2] - x[..., 2:4], _reshape0(g[..., 0:2, :] - g[..., 2:4, :], [0, -1, 4]), g


def _assign_shared(z: torch.Tensor, r: torch.Tensor, ok: torch.Tensor, y: torch.Tensor, yy: torch.Tensor,
                   valid_t: torch.Tensor, gate: float, index_t: torch.Tensor) -> torch.Tensor:
    """(N, T, M) bool: each valid shared point's track, the cheapest (first on ties) of the valid tracks within the
    ``gate`` in Mahalanobis distance nu^T S^-1 nu, nu = z - y, S = Y + R (the previous-frame position's), or
    none. Many points may take one track (several UAVs see one obstacle, one UAV in two sectors)."""
    nu = z.unsqueeze(1) - y.unsqueeze(2)                                                 # (N, T, M, 2)
    cost = (nu * _mv4(_inv4(yy.unsqueeze(2) + r.unsqueeze(1)), nu)).sum(3)
    live = (cost <= gate) & valid_t.unsqueeze(2) & ok.unsqueeze(1)                        # NaN: False
    best = torch.argmin(torch.where(live, cost, math.inf), dim=1, keepdim=True)           # (N, 1, M)
    return (index_t == best) & live


def _fuse(member: torch.Tensor, info: torch.Tensor, iz: torch.Tensor, eye4: torch.Tensor
          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each row's points ``member`` (N, K, M) as one measurement of one position (independent noise): (zbar (N, K, 2),
    its covariance (sum R_j^-1)^-1 (N, K, 4), any (N, K, 1): the row has a point), from the points' R^-1 ``info``
    (N, M, 4) and R^-1 z ``iz`` (N, M, 2); rows without a point read zbar 0 and covariance I."""
    m = member.to(_F64)
    lam = torch.matmul(m, info)                                                          # (N, K, 4)
    any_ = m.amax(2, keepdim=True) > 0.5
    rbar = _inv4(torch.where(any_, lam, eye4))
    return _mv4(rbar, torch.matmul(m, iz)), rbar, any_


def _delayed_update(rows: torch.Tensor, zbar: torch.Tensor, rbar: torch.Tensor, seen: torch.Tensor, y: torch.Tensor,
                    yy: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """The rows (N, T, 21) after the update by the measurements ``zbar`` (covariance ``rbar``) of their previous-frame
    position, where ``seen``: K = G S^-1, x += K (zbar - y), P -= K G^T (then symmetrised), S = Y + rbar; the
    textbook retrodict-update-predict, exactly (the last prediction's F and Q undone, updated, done again)."""
    inv = _reshape0(_inv4(yy + rbar), [0, -1, 2, 2])
    k = torch.matmul(g, inv)                                                             # (N, T, 4, 2)
    x = rows[..., :4] + torch.matmul(k, (zbar - y).unsqueeze(3))[..., 0]
    p = _reshape0(rows[..., 4:20], [0, -1, 4, 4]) - torch.matmul(k, g.transpose(2, 3))
    p = 0.5 * (p + p.transpose(2, 3))
    return torch.where(seen, torch.cat([x, _reshape0(p, [0, -1, 16]), rows[..., 20:]], 2), rows)


def _leaders(z: torch.Tensor, r: torch.Tensor, free: torch.Tensor, gate: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(member (N, b, j) bool, born (N, M) bool) of the ``free`` shared points (valid, no track's): a free point's
    leader is the first free point within the ``gate`` of it, (z_j - z_k)^T (R_j + R_k)^-1 (z_j - z_k) (itself if no
    earlier one); a point that leads itself is born, from the points it leads (``member``). A point whose leader
    leads another is dropped (a chain of three within the gate: rare; it is taken next frame)."""
    idx = torch.cumsum(torch.ones_like(free[:1], dtype=torch.int64), 1) - 1               # (1, M): 0 .. M - 1
    dz = z.unsqueeze(2) - z.unsqueeze(1)                                                 # (N, j, k, 2)
    close = (dz * _mv4(_inv4(r.unsqueeze(2) + r.unsqueeze(1)), dz)).sum(3) <= gate
    leader = torch.argmax((close & free.unsqueeze(1)).to(_F64), dim=2)                   # (N, M): the first
    born = free & (leader == idx)
    return (leader.unsqueeze(1) == idx.unsqueeze(2)) & free.unsqueeze(1) & born.unsqueeze(2), born


def _range_wall(lim: float, tol: float) -> float:
    """A distance w with w - tol == lim in float64 (near lim + tol), so that min(wall, w) - tol is
    min(wall - tol, lim) to the bit (rounding is monotone); ValueError if no float within 8 ulps has it."""
    up = down = lim + tol
    for _ in range(9):
        for c in (up, down):
            if c - tol == lim:
                return c
        up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
    raise ValueError(f"track front end: no float64 w with w - {tol!r} == {lim!r}")


def _maps(s: int, va: float, birth_var: float, horizon: int, widen: float) -> dict[str, np.ndarray]:
    """The front end's constant tables and maps (:func:`_sector_tables`, :func:`_row_maps`, :func:`_kalman_maps`),
    the track-row and detection parts of ``kal_in``'s cost columns (S, its adjugate, nu: ``cost_row``,
    ``cost_det``), ``clear_map``, and ``mid_map``: the mid rows' product for the clearance and the
    prediction at once (the clear_map columns, F x and F p F^T, F x's xy and v again, m1), so that one Split hands
    each stage its columns."""
    out = {**_sector_tables(s, va), **_row_maps(birth_var), **_kalman_maps()}
    kal_in, cost_cols, pm, cm = out["kal_in"], [*range(8), 16, 17], out["pred_map"], _clear_map(horizon, widen)
    out.update(cost_row=kal_in[:ROW, cost_cols], cost_det=kal_in[ROW:, cost_cols], clear_map=cm,
               mid_map=np.concatenate([cm, pm, pm[:, :4], np.eye(ROW)[:, 20:]], 1))
    return out


class TrackFrontEnd(nn.Module):
    """``TrackPlanner``'s tracker and clearances on a batch with fixed shapes (see the module doc)."""

    def __init__(self, planner: TrackPlanner, num_sectors: int = 16, max_tracks: int = 32) -> None:
        super().__init__()
        s, t = int(num_sectors), int(max_tracks)
        if s < 4 or t < 1:
            raise ValueError(f"track front end: num_sectors must be >= 4 and max_tracks >= 1, got {s}, {t}")
        self.num_sectors, self.max_tracks = s, t
        pl = planner
        self.uav_speed, self.uav_radius, self.obstacle_radius = pl.uav_speed, pl.uav_radius, pl.obstacle_radius
        self.size, self.range, self.drift_std = pl.size, pl.range, pl.drift_std
        self.horizon, self.margin, self.widen, self.widen_cap = pl.horizon, pl.margin, pl.widen, pl.widen_cap
        cap2 = float(self.widen_cap) * float(self.widen_cap)
        self.widen_cap2 = cap2 if math.sqrt(cap2) == float(self.widen_cap) else None
        self.gate, self.birth_vel_std, self.q_floor, self.range_std = pl.gate, pl.birth_vel_std, pl.q_floor, \
            pl.range_std
        self.group_tol, self.wall_tol, self.max_misses, self.wall_frames = pl.group_tol, pl.wall_tol, \
            pl.max_misses, pl.wall_frames
        buf = lambda name, a, dtype=_F64: self.register_buffer(name, torch.tensor(np.asarray(a), dtype=dtype))  # noqa: E731

        self.width = 2.0 * np.pi / s                                  # the planner's _table, to the bit
        self._wall_buffers(buf, s)
        buf("ks", np.arange(s), torch.int64)
        buf("nxt", [(k + 1) % s for k in range(s)], torch.int64)
        buf("prv", [(k - 1) % s for k in range(s)], torch.int64)
        buf("roll_t", [[(k + j) % s for j in range(s)] for k in range(s)], torch.int64)     # [k, j] = (k + j) % s
        buf("walk_j", np.arange(s).reshape(1, 1, s), torch.int64)
        buf("ks_s", np.arange(s) * s, torch.int64)
        for name, m in _maps(s, self.range_std ** 2, self.birth_vel_std ** 2, self.horizon, self.widen).items():
            buf(name, m)
        self.mid_split = [5 + self.horizon, ROW, 2, 2, 1]
        buf("slots_t", np.arange(1, t + 1).reshape(1, t, 1), torch.int64)
        buf("slots_all", np.arange(1, t + s + 1).reshape(1, t + s, 1), torch.int64)   # the mid state's slots
        buf("index_t", np.arange(t).reshape(1, t, 1), torch.int64)                   # track and detection numbers
        buf("index_d", np.arange(s).reshape(1, 1, s), torch.int64)
        buf("step", self.uav_speed * UNIT_HEADINGS)
        buf("ahead", self.wall_frames * self.uav_speed * UNIT_HEADINGS)
        buf("step_xy", (self.uav_speed * UNIT_HEADINGS).T.reshape(2, 1, NUM_HEADINGS))      # (x/y, 1, 16)
        buf("inf", math.inf)
        h = self.horizon                                              # the horizon frames as one axis
        buf("hk_lo", np.array([float(k) for k in range(h)]).reshape(h, 1))
        buf("hk_hi", np.array([float(k + 1) for k in range(h)]).reshape(h, 1))
        self._shared_constants(pl, s, t)

    def _shared_constants(self, pl: TrackPlanner, s: int, t: int) -> None:
        """The shared echoes' settings and constants (:meth:`observe_shared_rows`): plain tensors, not buffers, so
        that the module's buffers (and the graphs without sharing) are what they were. After the shared stage a
        world holds at most 2 T tracks (the carried ones, then births in point order), the mid state 2 T + S."""
        extra = float(getattr(pl, "share_std", 1.0)) ** 2
        self.share_lat, self.share_along = extra, max(float(self.range_std) ** 2 + extra, 1e-6)
        self.share_keep = max(float(getattr(pl, "share_keep", 400.0)), self.range + 2 * self.obstacle_radius + 25.0)
        i64 = torch.int64
        self.e42 = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=_F64)
        self.eye4 = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=_F64)
        bmap, brow = np.zeros((6, ROW)), np.zeros(ROW)                       # (zb, rb row by row) -> a birth's row
        for i, col in enumerate((0, 1, _pcol(0, 0), _pcol(0, 1), _pcol(1, 0), _pcol(1, 1))):
            bmap[i, col] = 1.0
        sig2 = float(self.birth_vel_std) ** 2
        brow[_pcol(0, 0)] = brow[_pcol(1, 1)] = sig2                                           # r + sigma^2
        for i, j in ((0, 2), (2, 0), (1, 3), (3, 1)):
            brow[_pcol(i, j)] = sig2
        brow[_pcol(2, 2)] = brow[_pcol(3, 3)] = sig2 + float(self.q_floor) ** 2
        brow[20] = 1.0
        self.birth_map, self.birth_row = torch.tensor(bmap, dtype=_F64), torch.tensor(brow, dtype=_F64)
        self.index_tt = torch.arange(2 * t, dtype=i64).reshape(1, 2 * t, 1)
        self.slots_tt = torch.arange(1, 2 * t + 1, dtype=i64).reshape(1, 2 * t, 1)
        self.slots_sh = torch.arange(1, 2 * t + s + 1, dtype=i64).reshape(1, 2 * t + s, 1)

    def _wall_buffers(self, buf, s: int) -> None:
        """The walls' constants: each wall's nearest sector and scale (the signatures'), its axis and (sign, offset),
        and the walls with range_wall for the obstacle test (``_walls``)."""
        scale = wall_scale(s)
        finite = np.isfinite(scale)
        self.wall_k = [int(np.argmin(scale[w])) for w in range(4)]
        self.wall_sk = [float(scale[w, self.wall_k[w]]) for w in range(4)]
        buf("scale_fin", np.where(finite, scale, 0.0))
        buf("scale_seen", finite, torch.bool)
        buf("wall_ks", self.wall_k, torch.int64)
        buf("wall_sks", self.wall_sk)
        wall_axis = [w % 2 for w in range(4)]
        buf("wall_axis", wall_axis, torch.int64)
        wall_tab = np.array([[-1.0, -1.0, 1.0, 1.0], [self.size, self.size, 0.0, 0.0]])   # walls 0, 1 lie at size:
        buf("wall_tab", wall_tab)     # a wall's distance from the low side is sign d + offset (size - d = -d + size)
        # the four walls and range_wall (an axis value times 0 plus it), shaped (5, 1) so that the gathered axis
        # values come as (N, 5, 1), the product's shape (no Unsqueeze)
        range_wall = _range_wall(self.range - 1e-6, self.wall_tol)
        buf("perp_axis", np.array(wall_axis + [0]).reshape(5, 1), torch.int64)
        buf("perp_tab", np.concatenate([wall_tab, [[0.0], [range_wall]]], 1)[:, :, None])
        buf("perp_inf", [[math.inf]] * 4 + [[range_wall]])
        # inf: the sector never sees the wall; range_wall's row: 1
        buf("scale_inf5", np.concatenate([np.where(finite, scale, np.inf), np.ones((1, s))]))

    # ------------------------------------------------------------------ state helpers
    def initial_state(self, n: int, slots: int | None = None) -> tuple[torch.Tensor, ...]:
        """The episode-start state of n envs (``pack(initial_state(n), max_tracks)``)."""
        k = self.max_tracks if slots is None else int(slots)
        return (torch.zeros(n, 2, dtype=_F64), torch.full((n, 2), float("nan"), dtype=_F64),
                torch.zeros(n, k, 4, dtype=_F64), torch.zeros(n, k, 4, 4, dtype=_F64),
                torch.full((n, k), -1, dtype=torch.int64))

    def reset(self, state: tuple[torch.Tensor, ...], mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``state`` with the rows where ``mask`` (N,) bool is set back at the episode start."""
        init = self.initial_state(state[0].shape[0], state[2].shape[1])
        return tuple(torch.where(mask.reshape((-1,) + (1,) * (s.dim() - 1)), i, s) for s, i in zip(state, init))

    @staticmethod
    def rows(x, p, misses, k: int):
        """Track rows (N, k, 21) from (x, p, misses) with k slots (empty slots: zeros, misses -1)."""
        return torch.cat([x.to(_F64), p.to(_F64).reshape(-1, k, 16), (misses + 1).to(_F64).reshape(-1, k, 1)], 2)

    @staticmethod
    def unrows(rows, k: int):
        """(x (N, k, 4), p (N, k, 4, 4), misses (N, k) int64) from track rows."""
        x, p, m1 = torch.split(rows, [4, 16, 1], dim=2)
        return x, p.reshape(-1, k, 4, 4), m1.reshape(-1, k).long() - 1

    # ------------------------------------------------------------------ the graph
    def forward(self, obs, pos, origin, x, p, misses, actions):
        clear, mid = self.observe(obs, pos, origin, x, p, misses)
        return (clear, *self.predict(mid, actions))

    def clearances(self, obs, pos, origin, x, p, misses):
        """(clear (N, 16), the state after taking in the frame, T + S slots): ``TrackPlanner.clearances``."""
        clear, (pos, origin, mid, *_) = self.observe(obs, pos, origin, x, p, misses)
        k = self.max_tracks + self.num_sectors
        return (clear, pos, origin, *self.unrows(nn.functional.pad(mid, (0, 0, 0, k - mid.shape[1])), k))

    def advance(self, pos, origin, x, p, misses, actions):
        """The next carried state (T slots) after flying ``actions`` (N,) int64: ``TrackPlanner.advance``'s
        tracker part, then ``pack``'s capacity rule. Any number of slots in."""
        return self.predict((pos, origin, self.rows(x, p, misses, x.shape[1])), actions)

    def observe(self, obs, pos, origin, x, p, misses):
        """(clear (N, 16), mid): ``clearances`` with the state after the frame as (pos, origin, rows (N, K, 21),
        org, known, K as a (1,) int64 tensor, the rows' prediction columns (F x and F p F^T (N, K, 21), their xy,
        v (N, K, 2) and m1 (N, K, 1): ``mid_map``'s product)), K <= T + S the slots in use (at least 1); org (N, 2):
        the origin after the frame (NaN on the axes not known: every use of it is masked by ``known`` or compares it,
        and a comparison with NaN is False), known (N, 2) bool; :meth:`predict` takes the tuple as it is."""
        return self.observe_rows(obs, pos, origin, self.rows(x, p, misses, x.shape[1]))

    def observe_rows(self, obs, pos, origin, rows):
        """:meth:`observe` with the carried tracks as rows (N, T, 21) (the exported step's ``trk_rows``)."""
        s, t = self.num_sectors, self.max_tracks
        if not torch.jit.is_tracing() and (obs.dim() != 2 or obs.shape[1] != s + 2 or rows.shape[1:] != (t, ROW)):
            raise ValueError(f"track front end: obs must be (N, {s + 2}) and the tracks (N, {t}, ...), got "
                             f"{tuple(obs.shape)} and {tuple(rows.shape)}")
        r = obs[:, :s].to(_F64) * self.range
        pos = pos.to(_F64)
        # 1. walls; 2. detections, one per group head (a group: a run of linked circularly adjacent sectors)
        org, known, obstacle = self._walls(r, pos, origin)
        det, dvalid = self._detections(r, obstacle, pos)
        return self._frame(pos, org, known, det, dvalid, rows)

    def observe_shared_rows(self, obs, pos, origin, rows, points, spread, valid, axis):
        """:meth:`observe_rows` with other UAVs' echoes of the previous frame fused first: ``points`` (N, M, 2), each
        relative to the UAV's position now (world axes, metres), ``spread`` (N, M) the half-width of the sender's
        sector at that range, ``valid`` (N, M) bool (M >= 1), ``axis`` (N, M, 2) the sender's ray (its sector's centre
        direction, a unit vector; 0 where not known). Shared points update the tracks they gate to as
        measurements of the previous frame's position (:func:`_fuse`, :func:`_delayed_update`), free ones are
        grouped and born (:func:`_leaders`: at rest one frame ago, velocity std ``birth_vel_std``, predicted to
        now), and a track a shared point updated counts as seen (no miss); then this frame's
        own readings as :meth:`observe_rows` takes them. The mid state has at most 2 T + S slots, and its rows a
        22nd column: 1 in the rows that had a valid shared point this frame (``predict(..., shared=True)`` keeps
        their tracks out to ``share_keep`` metres, coasting ones too)."""
        s = self.num_sectors
        r = obs[:, :s].to(_F64) * self.range
        pos = pos.to(_F64)
        org, known, obstacle = self._walls(r, pos, origin)
        det, dvalid = self._detections(r, obstacle, pos)
        rows, seen, heard = self._shared_stage(rows.to(_F64), pos, points, spread, valid, axis)
        return self._frame(pos, org, known, det, dvalid, rows, seen, heard)

    def _shared_stage(self, rows, pos, points, spread, valid, axis):
        """The carried (N, T, 21) rows after the shared points of the previous frame: (rows (N, 2 T, 21): the tracks
        in their order, then the births in point order, seen (N, 2 T, 1): updated or born by a shared point, heard
        (N, 1, 1): the row had a valid shared point)."""
        z, r, ok = _shared_points(pos, points, spread, valid, axis, float(self.obstacle_radius), self.share_lat,
                                  self.share_along)
        n_t = _used(rows[..., 20] > 0.5)
        rows = _head(rows, n_t, 1)                                                  # the slots in use
        valid_t = rows[..., 20] > 0.5
        y, yy, g = _delayed_terms(rows, float(self.drift_std), float(self.q_floor), self.e42)
        assign = _assign_shared(z, r, ok, y, yy, valid_t, float(self.gate), _head(self.index_t, n_t, 1))
        info = _inv4(r)
        iz = _mv4(info, z)
        zbar, rbar, seen = _fuse(assign, info, iz, self.eye4)
        upd = _delayed_update(rows, zbar, rbar, seen, y, yy, g)
        member, born = _leaders(z, r, ok & ~assign.any(1), float(self.gate))
        zb, rb, _ = _fuse(member, info, iz, self.eye4)
        born_rows = torch.matmul(torch.cat([zb, rb], 2), self.birth_map) + self.birth_row      # (N, M, 21)
        ones = torch.ones_like(born_rows[..., :1])
        both = torch.cat([torch.cat([upd, seen.to(_F64)], 2), torch.cat([born_rows, ones], 2)], 1)
        out = self._pack(torch.cat([valid_t, born], 1), both, self.slots_tt)        # (N, 2 T, 22)
        return out[..., :ROW], out[..., ROW:] > 0.5, ok.any(1, keepdim=True).unsqueeze(2)

    def _frame(self, pos, org, known, det, dvalid, rows, seen=None, heard=None):
        """Steps 3-4 of :meth:`observe_rows` on its detections and the tracks ``rows`` (``seen``: (N, K, 1) the tracks
        a shared point updated, K <= 2 T, and ``heard`` (N, 1, 1) the rows that had a shared point; None: no sharing,
        K = T)."""
        c_d, c_t = _count(dvalid), _count(rows[..., 20] > 0.5)
        n_d, n_t = torch.clamp(c_d, min=1), torch.clamp(c_t, min=1)                  # as _used gives them
        pairs = c_t * c_d                  # > 0: some env has a track and some a detection; 1: one slot of each
        # 3. association, update, misses, births, on the slots in use
        head = _head
        index = (self.index_t if seen is None else self.index_tt, self.index_d)     # sliced where needed
        mid, n_mid = self._track_update(head(det, n_d, 1), head(dvalid, n_d, 1), head(rows.to(_F64), n_t, 1), index,
                                        pairs > 0, (n_t, n_d), with_n=True, one=pairs == 1,
                                        seen=None if seen is None else head(seen, n_t, 1))
        if heard is not None:              # the 22nd column: the row heard shared echoes (kept out to share_keep)
            mid = torch.cat([mid, heard.to(_F64).expand(-1, mid.shape[1], 1)], 2)
        # 4. clearances over every track, then the wall check
        # one product for the clearance's columns and the prediction's (see mid_map)
        cols, pred, xy, v, m1 = torch.split(torch.matmul(mid if seen is None else mid[..., :ROW], self.mid_map),
                                            self.mid_split, dim=2)
        clear = self._wall_check(self._clearance_cols(pos, cols), pos, org)
        return clear, (pos, org, mid, org, known, n_mid, (pred, xy, v, m1))

    def _walls(self, r, pos, origin):
        """Wall fixes of the origin and the obstacle sectors: (org (N, 2), known (N, 2), obstacle (N, S))."""
        org = _fix_walls(r, pos, origin, self.wall_tab, self.wall_ks, self.wall_sks, self.scale_fin,
                         self.scale_seen, self.wall_axis, self.range, self.wall_tol)
        known = org == org                                                           # False where NaN
        # each wall's distance along its axis, and a fifth "wall" at the sensor's range: perp (N, 5, 1)
        a = (org + pos)[:, self.perp_axis]                           # (N, 5, 1); NaN on an axis not fixed
        # perp >= 1e-300, not 0, so that an unseen sector's inf scale gives inf (0 * inf would be NaN); the wall
        # is only compared with r + tol, where 1e-300 and 0 give the same answer
        perp = torch.clamp(a * self.perp_tab[0] + self.perp_tab[1], min=1e-300)
        perp = torch.where(a == a, perp, self.perp_inf)                              # an unknown axis: no wall
        # min(walls, range_wall) - tol = min(walls - tol, range - 1e-6) to the bit (range_wall: see __init__), so
        # that (r < range - 1e-6) & (r < wall - tol) is one comparison and no Clip
        wall = (perp * self.scale_inf5).min(1).values                                # (N, S)
        obstacle = r < wall - self.wall_tol
        return org, known, obstacle

    def _detections(self, r, obstacle, pos):
        """(det (N, S, 7): world-fixed centre, covariance row by row and a 1, valid (N, S)) in detection order (the
        planner's walk from its first free sector), valid slots first; the other slots hold finite values."""
        s, rad = self.num_sectors, self.obstacle_radius
        ob = obstacle.to(_F64)
        # the first free sector (0 with none: the walk positions are then 0 .. s - 1 all the same)
        start = torch.argmin(ob, dim=1, keepdim=True)
        key = torch.remainder(self.ks - start, s)                                    # walk position
        # with no free sector, every obstacle sector is a group of its own. The readings of the obstacle sectors
        # only (inf or NaN elsewhere: r / 0): a difference with either is not below the tolerance, so "both
        # sectors are obstacles" needs no nodes of its own (a Div costs less than a Where); a link implies its
        # next sector is an obstacle, so a head is obstacle xor linked-into
        # with none free, ob - 1 = 0 everywhere: r / 0 is inf or NaN in every sector, so no link holds (a Sub
        # instead of a test and an And)
        r_ob = r / (ob - ob.amin(1, keepdim=True))
        link = torch.abs(r_ob[:, self.nxt] - r_ob) < self.group_tol
        head = torch.logical_xor(obstacle, link[:, self.prv])
        # the group walked from k: sectors k .. k + first, first = the first j whose link breaks (every row
        # has one: a free sector's link never holds, and with none free no link does)
        first = torch.argmin(link[:, self.roll_t].to(_F64), dim=2, keepdim=True)     # (N, S, 1): first 0
        walked = torch.where(self.walk_j <= first, r[:, self.roll_t], self.inf)    # (N, S, S)
        near = self.ks_s + torch.argmin(walked, dim=2)               # k s + j: tab_roll's row of (k + j) % s
        dist = walked.amin(2, keepdim=True) + rad                                    # (N, S, 1)
        two = first == 1
        sb = _spread(two, dist, float(rad), self.width / math.sqrt(12.0))
        ds = dist * sb
        vb = ds * ds + self.range_std ** 2
        cs, pvaq, rr, ts, one = torch.split(torch.where(two, self.tab_e, self.tab_roll[near]), [2, 4, 4, 4, 1], 2)
        rows = torch.cat([dist * cs + pos[:, None, :], pvaq + (rr * vb) * ts, one], 2)   # (N, S, 7)
        # detection order: heads by walk position, then the rest (distinct keys: no ties)
        keys, order = torch.topk(torch.where(head, key, key + s), s, dim=1, largest=False, sorted=True)
        return _Rows.apply(rows, order), keys < s

    def _track_update(self, det, dvalid, rows, index=None, go=None, n=None, with_n: bool = False, one=None,
                      seen=None):
        """Association, Kalman update, misses and births: the track rows (N, K, 21) after the frame (K: the slots in
        use, the kept tracks in order, then the births) from the (N, T', 21) tracks and (N, D', 7) detections;
        ``index``: their numbers (1, >= T', 1) and (1, 1, >= D') (sliced to T', D' where the general association needs
        them); ``go`` (1,) bool:
        False if no pair can exist (see :func:`_associate`; None: True); ``n``: (T', D') as (1,) int64 tensors
        (None: from the shapes); ``with_n``: (rows, K as a (1,) int64 tensor); ``one`` (1,) bool: one track slot and
        one detection slot (None: from ``go`` and ``n``); ``seen`` (N, T', 1) bool: the tracks a shared point
        updated this frame (no miss; None: none)."""
        t, d = rows.shape[1], det.shape[1]
        if index is None:
            index = (torch.arange(t).view(1, t, 1), torch.arange(d).view(1, 1, d))
        if go is None:
            go = torch.ones(1, dtype=torch.bool)
        if n is None:
            n = (torch.tensor([t]), torch.tensor([d]))
        rows20, m1 = torch.split(rows, [20, 1], dim=2)
        valid_t = m1 > 0.5
        if one is None:
            one = go & (torch.maximum(n[0], n[1]) == 1)
        upd, m1n, birth = _associate(go, one, n[0], n[1], det, dvalid, rows, rows20, m1, valid_t, index[0], index[1],
                                     self.kal_in, self.cost_row, self.cost_det, self.kal_out, self.kal_half,
                                     float(self.gate))
        if seen is not None:
            m1n = torch.where(seen, 1.0, m1n)
        keep = valid_t & (m1n < self.max_misses + 1.5)
        born = torch.matmul(det, self.det_row)                 # (N, D', 21): the 1 column adds the birth row
        mask = torch.cat([keep, birth], 1)                                           # (N, T' + D', 1)
        csum = torch.cumsum(mask.long(), 1)                   # its last entry: the row's count (_used, one node)
        n_mid = torch.clamp(csum.amax((0, 1)), min=1)                                # (1,)
        if seen is None:
            out = self._pack(mask, torch.cat([torch.cat([upd, m1n], 2), born], 1), _head(self.slots_all, n_mid, 1),
                             csum)
        else:                                   # up to 2 T + S slots
            out = self._pack(mask, torch.cat([torch.cat([upd, m1n], 2), born], 1), _head(self.slots_sh, n_mid, 1), csum)
        return (out, n_mid) if with_n else out

    @staticmethod
    def _pack(mask, rows, slots, csum=None):
        """The rows where ``mask`` (N, M) or (N, M, 1) is set, in order, in the slots ``slots`` (1, K, 1) numbers
        1 .. K (the rest zeros): a product with a 0/1 selection matrix, each output one source row plus exact zeros
        (finite rows only); ``csum``: the mask's cumulative sum along axis 1, if the caller has it."""
        ml = mask.long()
        dest = (torch.cumsum(ml, 1) if csum is None else csum) * ml                 # 1-based slot, 0: none
        across = dest.transpose(1, 2) if dest.dim() == 3 else dest[:, None, :]      # (N, 1, M)
        return torch.matmul((across == slots).to(_F64), rows)

    def _wall_check(self, clear, pos, org):
        """``clear`` with -1e9 where the heading's next ``wall_frames`` steps leave the airspace on a fixed axis
        (``org``: NaN where not fixed, which is all the check needs to know)."""
        if self.wall_frames > 0:
            clear = _wall_block(clear, pos[:, None, :], org[:, None, :], self.ahead, float(self.uav_radius),
                                float(self.size))
        return clear

    def _clearance(self, pos, rows):
        """Worst clearance (N, 16) of each heading over the valid tracks (``TrackPlanner.clearance``).

        Frame k's segment is d0 + u dv for u in [k, k + 1] (d0: the UAV relative to the track, dv: the
        relative velocity), so its closest approach is at u = clamp(-(d0 . dv) / |dv|^2, k, k + 1): the
        planner's ``segment_closest_approach(d0 + k dv, dv)`` in another order of the same arithmetic (the
        clearances agree to ~1e-13 m); w = -dv, so that no negation is needed (the same values, bit for bit). One
        product with the constant ``clear_map`` takes each track's x, y, vx, vy, m1 and its half position
        variance 0.5 var_k of every horizon frame (a sum of the covariance's six entries, in another order than
        the planner's). x and y are an axis (2) of their own, so that each step is one node for both and the dot
        products and the norm are one reduction over it (the same two-term sums). The big tensors are
        (N, K, 2, H, 16): the tracks lead and the headings are the innermost axis, so that every broadcast in
        onnxruntime's element-wise kernels repeats a value or a span of 16 or more (with the tracks innermost, a
        span was K values, 1 to 5 in most frames: ``research/step_costs.py`` timed the d0 - u w of a two-track frame
        at 1.46 us more than an ``Identity`` in that layout, 0.28 in this one).
        """
        return self._clearance_cols(pos, torch.matmul(rows, self.clear_map))

    def _clearance_cols(self, pos, cols):
        """:meth:`_clearance` from the rows' ``clear_map`` columns ``cols`` (N, K, 5 + H)."""
        h, r = self.horizon, _reshape0
        p, v, m1, half_var = torch.split(r(cols, [0, 0, -1, 1, 1]), [2, 2, 1, h], dim=2)  # (N, K, 2 | 1 | H, 1, 1)
        d0 = r(pos, [0, 1, -1, 1, 1]) - p                                           # (N, K, 2, 1, 1)
        w = v - self.step_xy                                                         # -dv, (N, K, 2, 1, 16)
        dd = torch.ops.uavnav.sumsq(w, 2)                                            # (N, K, 1, 1, 16)
        # dd = 0 (dv = 0): s = 0 / 1e-300, clamped to the frame start like the planner's 0 (only relative
        # speeds below 1e-150 m/s could differ)
        s_min = (d0 * w).sum(2, keepdim=True) / torch.clamp(dd, min=1e-300)         # -(d0 . dv) / |dv|^2
        u = torch.maximum(torch.minimum(s_min, self.hk_hi), self.hk_lo)              # (N, K, 1, H, 16)
        ca = torch.linalg.vector_norm(d0 - u * w, dim=2)                             # (N, K, H, 16)
        # min(sqrt(max(v, 0)), cap) as sqrt(clamp(v, 0, cap^2)) where sqrt(cap^2) is cap (sqrt is monotone and
        # correctly rounded: the same value, bit for bit); gain^2 is in the map
        if self.widen_cap2 is not None:
            widen = torch.sqrt(torch.clamp(half_var, min=0.0, max=self.widen_cap2))
        else:
            widen = torch.clamp(torch.sqrt(torch.clamp(half_var, min=0.0)), max=self.widen_cap)
        reach = self.uav_radius + self.obstacle_radius + self.margin
        # widen + reach where the slot holds a track (m1 >= 1), -inf where it is empty (m1 = 0): -(widen + reach)
        # over -1 or +0 (a negative over +0 is -inf), so that no Where is needed
        bar = r(((-reach) - widen) / (0.0 - torch.clamp(m1, max=1.0)), [0, 0, -1, 1])  # (N, K, H, 1)
        return torch.amin(ca - bar, dim=(1, 2))

    def predict(self, mid, actions, as_rows: bool = False, shared: bool = False):
        """The next carried state (pos, origin, x, p, misses), T slots, from ``observe``'s mid state after
        flying ``actions`` (N,) int64: ``TrackPlanner.advance``'s tracker part, then ``pack``'s capacity rule;
        ``as_rows``: (pos, origin, rows (N, T, 21)); ``shared``: the mid state of :meth:`observe_shared_rows`, its
        rows' 22nd column 1 in the rows that heard shared echoes this frame: their tracks are kept out to
        ``share_keep`` metres, the others' (as without sharing) to the sensor's range plus 27 m."""
        pos, origin, rows = mid[:3]
        if shared:
            rows, seen = rows[..., :ROW], rows[..., ROW:] > 0.5
        t = self.max_tracks
        pos = pos + self.step[actions]
        # NaN on the axes not known, so that no track flips there (a comparison with NaN is False)
        org = origin[:, None, :]                                                     # (N, 1, 2)
        if len(mid) > 6:                                          # observe's product: F x, F p F^T, xy, v, m1
            pred, xy, v, m1 = mid[6]
        else:
            pred = torch.matmul(rows, self.pred_map)                                 # x: F x; p: F p F^T
            xy, v, m1 = pred[..., :2], pred[..., 2:4], rows[..., 20:]
        # vector_norm: one ReduceL2 node, sqrt(vx^2 + vy^2) bit for bit
        qv = torch.linalg.vector_norm(v, dim=2, keepdim=True) * self.drift_std + self.q_floor
        pred = pred + (qv * qv) * self.noise_row                       # p22, p33 += qv (xy and v as they were)
        valid = m1 > 0.5                                                             # (N, K, 1)
        lo, hi = self.obstacle_radius, self.size - self.obstacle_radius
        a = xy + org
        over, under = a > hi, a < lo
        pred, xy = _mirror(pred, xy, v, a, org, over, under, over | under, valid, lo, hi)   # (N, K, 2) masks
        # (v: noise_row leaves it as it is)
        dist = torch.linalg.vector_norm(xy - pos[:, None, :], dim=2, keepdim=True)  # (N, K, 1), as valid
        keep = valid & (dist <= self.range + 2 * self.obstacle_radius + 25.0)
        if shared:
            keep = keep | (valid & seen & (dist <= self.share_keep))
        slots = mid[5] if len(mid) > 5 else torch.tensor([rows.shape[1]])           # the slots in use
        keep = _nearest(keep, dist, t, slots)
        out = self._pack(keep, pred, self.slots_t)
        return (pos, origin, out) if as_rows else (pos, origin, *self.unrows(out, t))


def state_tensors(arrays: dict) -> tuple[torch.Tensor, ...]:
    """(pos, origin, x, p, misses) from ``TrackPlanner.pack``'s arrays (``trk_*``)."""
    return tuple(torch.from_numpy(np.ascontiguousarray(arrays[f"trk_{k}"]))
                 for k in ("pos", "origin", "x", "p", "misses"))


__all__ = ["NUM_HEADINGS", "TrackFrontEnd", "state_tensors"]
