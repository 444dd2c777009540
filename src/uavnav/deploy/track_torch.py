"""The ``track`` front end (:class:`uavnav.planners.track.TrackPlanner`) as a fixed-shape torch module.

:class:`TrackFrontEnd` computes what the Layered-RQN agent's front end computes each frame
(``clearances`` then ``advance``, with the acting state packed to ``max_tracks`` tracks between frames),
on a batch of N envs, with fixed shapes and tensor ops only: no ``.item()``, no data-dependent shapes, and
one loop on tensor values, the association's rounds, scripted (``_mutual_best``) into one ONNX ``Loop`` that
ends when no pair is left (the group walk, the walls' signatures, both axes and the horizon are tensor
axes), so ``torch.onnx.export(..., opset_version=17, dynamo=False)`` (the exporter
``deploy/export.py`` uses) turns it into one graph with a dynamic batch axis that onnxruntime runs on CPU.
Everything is float64. Written for onnxruntime at batch 1, where a node costs ~0.3-0.6 us before any work:
scalar fills instead of ``full_like`` (no Shape/ConstantOfShape pairs), compaction as a 0/1 matrix product
instead of expand + gather, and big tensors laid out with their broadcast axes leading (an Add whose
broadcast leaves an innermost span of 5 elements runs ~7x slower than one whose broadcast axis leads:
``scripts/bench_front_end.py --node-cost``). Session 6: 859 -> 584
nodes after onnxruntime's graph optimisation, batch-1 p50 720-798 -> 462-549 us for ``forward``
(``clearances`` and ``advance``) on recorded ``mixed`` frames, the same agreement with numpy
(``scripts/bench_front_end.py [--parts]``, old (commit 358e993's ``src`` on ``PYTHONPATH``) and new
alternating on the 2-core dev box). Session 9: the association's 16 unrolled greedy rounds became
``_mutual_best``'s few rounds in a ``Loop``: 584 -> 555 nodes, p50 410-413 -> 382-395 us (the same
command, commit 54cd84a's ``src`` and the new one alternating). That is still about the
numpy planner's own speed: the node count, not the arithmetic, is now most of the cost.

State tensors (one row per env; the arrays of ``TrackPlanner.pack``, slot for slot):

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
the kept tracks plus at most S births). Used slots come first, in ``pack``'s order: the tracks kept,
in their order, then the births in detection order (the order the planner's sector walk finds them);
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
- ``forward(obs, pos, origin, x, p, misses, actions)``: both, ``(clear, next state)``.
- ``initial_state(n)`` and ``reset(state, mask)``: the episode-start state (``pack(initial_state(n), T)``).

- ``state_tensors(arrays)``: (pos, origin, x, p, misses) from ``pack``'s ``trk_*`` arrays.

So the agent's frame ``s = unpack(arrays); clear = clearances(obs, s); arrays = pack(advance(obs, s, a), T)``
is ``clear, *mid = fe.clearances(obs, *state); state = fe.advance(*mid, a)`` with ``state =
state_tensors(arrays)``. Exported, the graph's ``obs`` keeps the dtype it was traced with (float32 for
the agent's observations); onnxruntime has float64 kernels for every op used (asin: see below).

Agreement with the numpy planner (``tests/test_track_torch.py``): every discrete decision is the same
arithmetic on the same float64 values (wall signatures, wall-reading removal, grouping, detection
order, births, misses, mirroring, dead reckoning, the wall check), and the bearing's sines and cosines
are the planner's own ``math.cos``/``math.sin`` values, tabulated. What differs by a few ulps is linear
algebra: the 2x2 inverses (closed form here, LAPACK there), the order of the few-term sums inside
numpy's einsum/matmul, ``hypot`` (here ``sqrt(dx^2 + dy^2)``), each horizon frame's closest approach (here
``d0 + clamp(-(d0 . dv) / |dv|^2, k, k + 1) dv``, the planner's ``segment_closest_approach(d0 + k dv, dv)``
in another order) and ``asin`` (here float32 asin refined by two float64 Newton steps, via
``asin x = pi/2 - 2 asin sqrt((1 - x) / 2)`` above 0.5: onnxruntime has no float64 Asin). Measured:
clearances and tracks within 2e-12 of numpy's over 16,800 compared env frames of ``mixed`` and ``fast``
(40 m/s) at T = 32, with no discrete difference.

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
    """asin of x in [0, 1] in float64 (float32 asin, two Newton steps; cos >= 0.86 at every step)."""
    high = x > 0.5
    u = torch.where(high, torch.sqrt(torch.clamp((1.0 - x) * 0.5, min=0.0)), x)       # u in [0, 0.5]
    y = torch.asin(u.float()).double()
    for _ in range(2):
        y = y - (torch.sin(y) - u) / torch.cos(y)
    return torch.where(high, math.pi / 2 - 2.0 * y, y)


def _inv2(a, b, c, d):
    """Entries of the inverse of [[a, b], [c, d]]."""
    det = a * d - b * c
    return d / det, -b / det, -c / det, a / det


def _mutual_best(cost: torch.Tensor, gate: float) -> torch.Tensor:
    """The planner's greedy gated association on (N, T, D) costs (inf: no pair): assign (N, T, D) bool.

    Greedy takes the cheapest pair left within the gate (first in (track, detection) order on equal costs),
    drops its track's and detection's other pairs, and again. Every pair that is the first minimum of both its
    row and its column (in that order) is one greedy takes: a pair greedy takes before it is cheaper, or as
    cheap and earlier, so it shares neither its track nor its detection. Taking all of them at once, dropping
    their rows and columns and repeating therefore gives greedy's pairs exactly, in a few rounds instead of
    min(T, D) (the global minimum is always one of them, so each round takes at least one pair). Scripted, the
    loop is one ONNX ``Loop`` that stops when no pair is left within the gate (or after min(T, D) rounds, greedy's
    most; a NaN cost counts as no pair, so that it cannot hide a row's or column's minimum).
    """
    t, d = cost.shape[1], cost.shape[2]
    dropped = torch.full_like(cost, math.inf)
    cost = torch.where(torch.isnan(cost), dropped, cost)
    dets = torch.arange(d).view(1, 1, d)
    tracks = torch.arange(t).view(1, t, 1)
    assign = cost < -1.0                                   # all False (costs are >= 0 or inf)
    live = cost <= gate
    rounds, most = 0, min(t, d)
    while bool(live.any()) and rounds < most:
        rounds += 1
        row_first = torch.argmin(cost, dim=2).unsqueeze(2)  # (N, T, 1): first on ties
        col_first = torch.argmin(cost, dim=1).unsqueeze(1)  # (N, 1, D): first on ties
        take = (dets == row_first) & (tracks == col_first) & live
        assign = assign | take
        cost = torch.where(take.any(2, keepdim=True) | take.any(1, keepdim=True), dropped, cost)
        live = cost <= gate
    return assign


with warnings.catch_warnings():     # scripted, not traced: a traced loop would keep the probe's round count
    warnings.simplefilter("ignore", DeprecationWarning)   # torch 2.13 calls torch.jit deprecated; it is pinned
    _mutual_best = torch.jit.script(_mutual_best)


def _compact(dest: torch.Tensor, size: int, tensors: list[torch.Tensor]) -> list[torch.Tensor]:
    """Move source m of each row to slot dest[:, m] (``size``: nowhere); unfilled slots are 0.

    ``tensors`` are float64 (N, M, ...) with M = dest.shape[1] and finite values; out (N, size, ...). A
    batched product with a 0/1 selection matrix: each output is one source plus exact zeros, so it is
    exact (up to the sign of a zero).
    """
    m = dest.shape[1]
    sel = (dest[:, None, :] == torch.arange(size, dtype=torch.int64)[None, :, None]).to(_F64)   # (N, size, M)
    out = []
    for t in tensors:
        trail = tuple(t.shape[2:])
        out.append(torch.matmul(sel, t.reshape(-1, m, math.prod(trail))).reshape(-1, size, *trail))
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
        self.gate, self.birth_vel_std, self.q_floor, self.range_std = pl.gate, pl.birth_vel_std, pl.q_floor, \
            pl.range_std
        self.group_tol, self.wall_tol, self.max_misses, self.wall_frames = pl.group_tol, pl.wall_tol, \
            pl.max_misses, pl.wall_frames

        width = 2.0 * np.pi / s                                       # the planner's _table, to the bit
        scale = wall_scale(s)
        finite = np.isfinite(scale)
        self.width = width
        self.wall_k = [int(np.argmin(scale[w])) for w in range(4)]
        self.wall_sk = [float(scale[w, self.wall_k[w]]) for w in range(4)]
        self.register_buffer("scale_fin", torch.from_numpy(np.where(finite, scale, 0.0)))
        self.register_buffer("scale_seen", torch.from_numpy(finite))
        self.register_buffer("cos_c", torch.tensor([math.cos(k * width) for k in range(s)], dtype=_F64))
        self.register_buffer("sin_c", torch.tensor([math.sin(k * width) for k in range(s)], dtype=_F64))
        self.register_buffer("cos_e", torch.tensor([math.cos((k + 0.5) * width) for k in range(s)], dtype=_F64))
        self.register_buffer("sin_e", torch.tensor([math.sin((k + 0.5) * width) for k in range(s)], dtype=_F64))
        self.register_buffer("roll", torch.tensor([[(k + j) % s for k in range(s)] for j in range(s)],
                                                  dtype=torch.int64))
        self.register_buffer("vel_diag", torch.diag(torch.tensor([0.0, 0.0, 1.0, 1.0], dtype=_F64)))
        self.register_buffer("step", torch.from_numpy(np.ascontiguousarray(self.uav_speed * UNIT_HEADINGS)))
        self.register_buffer("ahead", torch.from_numpy(
            np.ascontiguousarray(self.wall_frames * self.uav_speed * UNIT_HEADINGS)))
        self.register_buffer("roll_t", self.roll.t().contiguous())                  # [k, j] = (k + j) % s
        self.register_buffer("wall_ks", torch.tensor(self.wall_k, dtype=torch.int64))
        self.register_buffer("wall_sks", torch.tensor(self.wall_sk, dtype=_F64))
        self.register_buffer("wall_axis", torch.tensor([w % 2 for w in range(4)], dtype=torch.int64))
        self.register_buffer("wall_far", torch.tensor([w < 2 for w in range(4)])[None, :])  # walls at size
        self.register_buffer("inf", torch.tensor(math.inf, dtype=_F64))
        self.register_buffer("cov_pick", torch.tensor([0, 5, 2, 7, 10, 15], dtype=torch.int64))  # 00 11 02 13 22 33
        h = self.horizon                                              # the horizon frames as one axis
        self.register_buffer("hk2", torch.tensor([float(2 * (k + 1)) for k in range(h)], dtype=_F64))
        self.register_buffer("hk3", torch.tensor([float((k + 1) ** 2) for k in range(h)], dtype=_F64))
        self.register_buffer("hk_lo", torch.tensor([float(k) for k in range(h)], dtype=_F64)[:, None, None])
        self.register_buffer("hk_hi", torch.tensor([float(k + 1) for k in range(h)], dtype=_F64)[:, None, None])
        self.register_buffer("step_t", self.step.t().contiguous())                     # (2, 16)
        self.register_buffer("cv_f", torch.tensor([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
                                                  dtype=_F64))                       # constant velocity, one frame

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

    # ------------------------------------------------------------------ the graph
    def forward(self, obs, pos, origin, x, p, misses, actions):
        clear, *after = self.clearances(obs, pos, origin, x, p, misses)
        return (clear, *self.advance(*after, actions))

    def clearances(self, obs, pos, origin, x, p, misses):
        """(clear (N, 16), the state after taking in the frame, T + S slots): ``TrackPlanner.clearances``."""
        s, r_ = self.num_sectors, self.range
        t = self.max_tracks
        if not torch.jit.is_tracing() and (obs.dim() != 2 or obs.shape[1] != s + 2 or x.shape[1] != t):
            raise ValueError(f"track front end: obs must be (N, {s + 2}) and the tracks (N, {t}, ...), got "
                             f"{tuple(obs.shape)} and {tuple(x.shape)}")
        r = obs[:, :s].to(_F64) * r_
        pos = pos.to(_F64)
        # 1. walls; 2. detections, one per group head (a group: a run of linked circularly adjacent sectors)
        org, known, obstacle = self._walls(r, pos, origin)
        z, rz, dvalid = self._detections(r, obstacle, pos)
        # 3. association, update, misses, births
        x, p, mis = self._track_update(z, rz, dvalid, x, p, misses)
        # 4. clearances over every track, then the wall check
        clear = self._wall_check(self._clearance(pos, x, p, mis >= 0), pos, org, known)
        return clear, pos, torch.where(known, org, math.nan), x, p, mis

    def _walls(self, r, pos, origin):
        """Wall fixes of the origin and the obstacle sectors: (org (N, 2), known (N, 2), obstacle (N, S))."""
        r_ = self.range
        known = ~torch.isnan(origin)
        org = torch.where(known, origin, 0.0)
        # fix an unknown axis from a wall's signature (in wall order; a fix counts at once). Each
        # wall's signature test on all four at once (N, 4, S), then the fixes in order.
        rk = r[:, self.wall_ks]                                                      # (N, 4)
        d = rk / self.wall_sks
        pred = d[..., None] * self.scale_fin                                         # (N, 4, S)
        seen = self.scale_seen & (pred < r_ - 0.5)
        r3 = r[:, None, :]
        matches = (seen & (torch.abs(r3 - pred) < self.wall_tol)).long().sum(2)
        bad = (seen & (r3 > pred + self.wall_tol)).any(2)
        sign = (rk < r_ - 1e-6) & (matches >= 2) & ~bad                              # (N, 4)
        fixed = torch.where(self.wall_far, self.size - d, d) - pos[:, self.wall_axis]   # (N, 4): each wall's fix
        # in wall order, a fix counting at once: walls 0, 1 fix axes 0, 1; walls 2, 3 only what is still unknown
        first, second = sign[:, :2], sign[:, 2:]
        org = torch.where(known, org, torch.where(first, fixed[:, :2], torch.where(second, fixed[:, 2:], org)))
        known = known | first | second
        a = (org + pos)[:, self.wall_axis]                                           # (N, 4)
        perp = torch.clamp(torch.where(self.wall_far, self.size - a, a), min=0.0)
        known4 = known[:, self.wall_axis]
        cand = torch.where(self.scale_seen & known4[..., None], perp[..., None] * self.scale_fin, self.inf)
        wall = cand.min(1).values                                                    # (N, S)
        obstacle = (r < r_ - 1e-6) & (r < wall - self.wall_tol)
        return org, known, obstacle

    def _track_update(self, z, rz, dvalid, x, p, misses):
        """Association, Kalman update, misses and births: the tracks (x, p, misses) with T + S slots."""
        tvalid = misses >= 0
        x = torch.where(tvalid[..., None], x.to(_F64), 0.0)
        p = torch.where(tvalid[..., None, None], p.to(_F64), 0.0)
        assign = self._associate(z, rz, dvalid, tvalid, x, p)
        x, p, used_t, used_d = self._kalman(z, rz, x, p, assign)
        mis = torch.where(used_t, 0, misses + 1)
        keep = tvalid & (mis <= self.max_misses)
        return self._births(z, rz, dvalid & ~used_d, keep, x, p, mis)

    def _associate(self, z, rz, dvalid, tvalid, x, p):
        """The greedy gated association by Mahalanobis cost: assign (N, T, S) bool."""
        s, t = self.num_sectors, self.max_tracks
        # components first, (N, C, T, D), so that the element-wise kernels run on whole (T, D) planes
        nu = z.transpose(1, 2)[:, :, None, :] - x[:, :, :2].transpose(1, 2)[:, :, :, None]      # (N, 2, T, D)
        sm = (p[:, :, :2, :2].reshape(-1, t, 4).transpose(1, 2)[:, :, :, None]
              + rz.reshape(-1, s, 4).transpose(1, 2)[:, :, None, :])                 # (N, 4, T, D): S row by row
        i00, i01, i10, i11 = _inv2(sm[:, 0], sm[:, 1], sm[:, 2], sm[:, 3])            # each (N, T, D)
        n0, n1 = nu[:, 0], nu[:, 1]
        cost = n0 * (i00 * n0 + i01 * n1) + n1 * (i10 * n0 + i11 * n1)               # (N, T, D)
        cost = torch.where(tvalid[:, :, None] & dvalid[:, None, :], cost, self.inf)
        return _mutual_best(cost, self.gate)

    def _kalman(self, z, rz, x, p, assign):
        """The Kalman update of the assigned tracks: (x, p, used_t (N, T), used_d (N, S))."""
        s, t = self.num_sectors, self.max_tracks
        eye2 = torch.eye(2, dtype=_F64)
        used_t, used_d = assign.any(2), assign.any(1)
        af = assign.to(_F64)
        zt = torch.matmul(af, z)                                                     # (N, T, 2)
        rzt = torch.matmul(af, rz.reshape(-1, s, 4)).reshape(-1, t, 2, 2)
        rzt = torch.where(used_t[..., None, None], rzt, eye2)
        sk = (p[..., :2, :2] + rzt).reshape(-1, t, 4)
        inv = torch.cat(_inv2(*torch.split(sk, 1, dim=2)), 2).reshape(-1, t, 2, 2)
        gain = torch.matmul(p[..., :, :2], inv)                                      # (N, T, 4, 2)
        x_new = x + torch.matmul(gain, (zt - x[..., :2])[..., None])[..., 0]
        p_new = p - torch.matmul(gain, p[..., :2, :])
        p_new = 0.5 * (p_new + p_new.transpose(-1, -2))
        x = torch.where(used_t[..., None], x_new, x)
        p = torch.where(used_t[..., None, None], p_new, p)
        return x, p, used_t, used_d

    def _births(self, z, rz, birth, keep, x, p, mis):
        """The kept tracks in order, then the births in detection order, packed into T + S slots."""
        s, t = self.num_sectors, self.max_tracks
        xb = nn.functional.pad(z, (0, 2))                                            # (N, D, 4)
        pb = nn.functional.pad(rz, (0, 2, 0, 2)) + self.birth_vel_std ** 2 * self.vel_diag   # (N, D, 4, 4)
        n_kept = keep.long().sum(1, keepdim=True)
        dest_t = torch.where(keep, torch.cumsum(keep.long(), 1) - 1, t + s)
        dest_b = torch.where(birth, n_kept + torch.cumsum(birth.long(), 1) - 1, t + s)
        dest = torch.cat([dest_t, dest_b], dim=1)
        count = nn.functional.pad((mis + 1).to(_F64), (0, s), value=1.0)           # misses + 1; births: 0 + 1
        x, p, mis1 = _compact(dest, t + s, [torch.cat([x, xb], 1), torch.cat([p, pb], 1), count])
        return x, p, mis1.long() - 1

    def _wall_check(self, clear, pos, org, known):
        """``clear`` with -1e9 where the heading's next ``wall_frames`` steps leave the airspace on a fixed axis."""
        if self.wall_frames > 0:
            a = (pos[:, None, :] + self.ahead) + org[:, None, :]                     # (N, 16, 2)
            inside = (a >= self.uav_radius) & (a <= self.size - self.uav_radius)
            clear = torch.where((~known[:, None, :] | inside).all(2), clear, -1e9)
        return clear

    def _detections(self, r, obstacle, pos):
        """Centres (N, S, 2) in the world-fixed frame, covariances (N, S, 2, 2), valid (N, S), in detection
        order (the planner's walk from its first free sector), valid slots first."""
        s = self.num_sectors
        ks = torch.arange(s, dtype=torch.int64)
        roll = self.roll                                              # roll[j, k] = (k + j) % s
        nxt, prv = roll[1], roll[s - 1]
        all_obs = obstacle.all(1, keepdim=True)
        link = obstacle & obstacle[:, nxt] & (torch.abs(r[:, nxt] - r) < self.group_tol) & ~all_obs
        head = obstacle & ~link[:, prv]
        start = torch.where(obstacle, s, ks[None, :]).min(1).values
        start = torch.where(start >= s, 0, start)
        key = torch.remainder(ks[None, :] - start[:, None], s)                       # walk position
        # walk each head's group: length, nearest sector (the first on equal readings)
        # member[:, k, j]: sector k + j is in the group walked from k (every link k .. k + j - 1 holds)
        broken = (~link[:, self.roll_t]).long()                                      # (N, S, S): [k, j]
        member = (torch.cumsum(broken, 2) - broken) == 0
        length = member.long().sum(2)
        walked = torch.where(member, r[:, self.roll_t], self.inf)
        rmin = walked.min(2).values
        near = torch.remainder(ks[None, :] + torch.argmin(walked, dim=2), s)        # the first nearest
        dist = rmin + self.obstacle_radius
        two = length == 2
        ratio = torch.clamp(self.obstacle_radius / torch.clamp(dist, min=1e-9), max=1.0)
        sb = torch.where(two, torch.clamp(_asin(ratio), min=1e-3) / math.sqrt(3.0), self.width / math.sqrt(12.0))
        c = torch.where(two, self.cos_e, self.cos_c[near])
        sn = torch.where(two, self.sin_e, self.sin_c[near])
        va = self.range_std ** 2
        ds = dist * sb
        vb = ds * ds + va
        ca, sa, cb, sbb = c * va, sn * va, c * vb, sn * vb             # rot @ diag(va, vb) = [[ca, -sbb], [sa, cb]]
        cov = torch.stack([ca * c + sbb * sn, ca * sn - sbb * c, sa * c - cb * sn, sa * sn + cb * c],
                          -1).reshape(-1, s, 2, 2)
        zc = torch.stack([dist * c, dist * sn], -1) + pos[:, None, :]
        # detection order: rank of each head by walk position
        rank = (head[:, None, :] & (key[:, None, :] < key[:, :, None])).long().sum(2)     # (N, S)
        dest = torch.where(head, rank, s)
        z, cov = _compact(dest, s, [zc, cov])
        dvalid = ks[None, :] < head.long().sum(1, keepdim=True)
        cov = torch.where(dvalid[..., None, None], cov, torch.eye(2, dtype=_F64))
        return z, cov, dvalid

    def _clearance(self, pos, x, p, valid):
        """Worst clearance (N, 16) of each heading over the valid tracks (``TrackPlanner.clearance``).

        Frame k's segment is d0 + u dv for u in [k, k + 1] (d0: the UAV relative to the track, dv: the
        relative velocity), so its closest approach is at u = clamp(-(d0 . dv) / |dv|^2, k, k + 1): the
        planner's ``segment_closest_approach(d0 + k dv, dv)`` in another order of the same arithmetic (the
        clearances agree to ~1e-13 m). The big tensors are (N, H, 16, K), broadcast dims leading, so that
        onnxruntime's element-wise kernels run on long contiguous spans.
        """
        k = x.shape[1]
        xt = x.transpose(1, 2)                                                       # (N, 4, K)
        d0x, d0y = torch.split((pos[:, :, None] - xt[:, :2])[:, :, None, None, :], 1, dim=1)   # (N, 1, 1, 1, K)
        dv = self.step_t[None, :, None, :, None] - xt[:, 2:, None, None, :]          # (N, 2, 1, 16, K)
        dvx, dvy = dv[:, 0], dv[:, 1]                                                # (N, 1, 16, K)
        d0x, d0y = d0x[:, 0], d0y[:, 0]                                              # (N, 1, 1, K)
        dd = dvx * dvx + dvy * dvy
        pos_dd = dd > 0.0
        s_min = torch.where(pos_dd, -(d0x * dvx + d0y * dvy) / torch.where(pos_dd, dd, 1.0), 0.0)
        u = torch.maximum(torch.minimum(s_min, self.hk_hi), self.hk_lo)              # (N, H, 16, K)
        cx, cy = d0x + u * dvx, d0y + u * dvy
        ca = torch.sqrt(cx * cx + cy * cy)
        pf = p.reshape(-1, k, 16).transpose(1, 2)[:, self.cov_pick]                  # (N, 6, K): 00 11 02 13 22 33
        pv, pc, vv = pf[:, 0] + pf[:, 1], pf[:, 2] + pf[:, 3], pf[:, 4] + pf[:, 5]     # (N, K)
        var = pv[:, None] + self.hk2[:, None] * pc[:, None] + self.hk3[:, None] * vv[:, None]   # (N, H, K)
        widen = torch.clamp(self.widen * torch.sqrt(torch.clamp(0.5 * var, min=0.0)), max=self.widen_cap)
        reach = self.uav_radius + self.obstacle_radius + self.margin
        bar = torch.where(valid[:, None, :], widen + reach, -math.inf)[:, :, None, :]  # (N, H, 1, K): -inf: no track
        return torch.amin(ca - bar, dim=(1, 3))

    def advance(self, pos, origin, x, p, misses, actions):
        """The next carried state (T slots) after flying ``actions`` (N,) int64: ``TrackPlanner.advance``'s
        tracker part, then ``pack``'s capacity rule."""
        pos = pos + self.step[actions]
        valid = misses >= 0
        known = ~torch.isnan(origin)
        org = torch.where(known, origin, 0.0)[:, None, :]                           # (N, 1, 2)
        xy, v = x[..., :2] + x[..., 2:], x[..., 2:]                                  # (N, K, 2)
        q = torch.matmul(torch.matmul(self.cv_f, p), self.cv_f.t())                   # F P F^T (0/1 F: exact)
        vx, vy = torch.split(v, 1, dim=2)
        speed = torch.sqrt(vx * vx + vy * vy)[..., 0]
        qv = speed * self.drift_std + self.q_floor
        qv = qv * qv
        q = q + qv[..., None, None] * self.vel_diag
        lo, hi = self.obstacle_radius, self.size - self.obstacle_radius
        a = xy + org
        over, under = a > hi, a < lo
        flip = (over | under) & valid[..., None] & known[:, None, :]                 # (N, K, 2)
        a2 = torch.where(over, 2 * hi - a, torch.where(under, 2 * lo - a, a))
        xy = torch.where(flip.any(1, keepdim=True), a2 - org, xy)                    # the whole row, per axis
        xn = torch.cat([xy, torch.where(flip, -v, v)], -1)
        dx, dy = torch.split(xy - pos[:, None, :], 1, dim=2)
        dist = torch.sqrt(dx * dx + dy * dy)[..., 0]
        keep = valid & ~(dist > self.range + 2 * self.obstacle_radius + 25.0)
        t, k = self.max_tracks, x.shape[1]
        ids = torch.arange(k, dtype=torch.int64)
        before = (dist[:, None, :] < dist[:, :, None]) | ((dist[:, None, :] == dist[:, :, None])
                                                          & (ids[None, None, :] < ids[None, :, None]))
        rank = (keep[:, None, :] & before).long().sum(2)                             # among the kept, stable
        keep = keep & (rank < t)
        dest = torch.where(keep, torch.cumsum(keep.long(), 1) - 1, t)
        xn = torch.where(valid[..., None], xn, 0.0)
        q = torch.where(valid[..., None, None], q, 0.0)
        xo, po, mo = _compact(dest, t, [xn, q, (misses + 1).to(_F64)])
        return pos, origin, xo, po, mo.long() - 1


def state_tensors(arrays: dict) -> tuple[torch.Tensor, ...]:
    """(pos, origin, x, p, misses) from ``TrackPlanner.pack``'s arrays (``trk_*``)."""
    return tuple(torch.from_numpy(np.ascontiguousarray(arrays[f"trk_{k}"]))
                 for k in ("pos", "origin", "x", "p", "misses"))


__all__ = ["NUM_HEADINGS", "TrackFrontEnd", "state_tensors"]
