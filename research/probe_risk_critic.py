"""Can a learnt critic on `track`'s own estimates rank headings better than its hand-set clearance rule?

A screen of docs/findings.md ("Can learning beat the front end where it is boxed in?"). Three steps, all on
`mixed`, Table 3's protocol:

1. ``collect``: fly ``track`` (with ``--explore`` of its headings random, for variety) on collection seeds and
   record, every frame and every heading, features computed from the tracker alone (``heading_features``:
   worst clearance as ``track`` computes it, the nominal miss without widening, its uncertainty, the frame it
   comes in, a Gaussian collision probability per track, how many tracks block, the known-wall flag) and the
   simulator's label: would holding that heading for ``--horizon`` frames collide (``heading_clear``; the
   truth is for the label only, never for acting).
2. ``fit``: a small MLP shared by the 16 headings, P(unsafe | features), binary cross-entropy.
3. ``fly``: the critic flies (sensor only: ``world=None``): among headings with P(unsafe) < tau the one
   nearest the target bearing (ties: the last heading), else the least risky; known walls stay excluded.
   Reported beside ``track``'s defaults on the same episodes.

    python research/probe_risk_critic.py --collect-seeds 40 41 42 --episodes 300 --seeds 5 6 --taus 0.1 0.2 0.3
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from uavnav.eval.runner import run_episodes
from uavnav.planners import make_planner
from uavnav.planners.track import TrackState
from uavnav.sim.lookahead import heading_clear
from uavnav.sim.sensors import readings
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS, segment_closest_approach

FEATURES = ("clear", "miss", "sigma_at_miss", "frame_at_miss", "z_miss", "risk", "risk_max", "blocking",
            "wall", "clear_first2", "clear_second", "tracks", "reading", "boxed")


def _ncdf(x: np.ndarray) -> np.ndarray:
    return torch.special.ndtr(torch.from_numpy(np.ascontiguousarray(x))).numpy()


def heading_features(pl, e, clear: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(16, F) features of each heading from the tracker ``e`` (after it took in the frame) and ``clear``."""
    f = np.zeros((NUM_HEADINGS, len(FEATURES)))
    wall = clear <= -1e8
    f[:, FEATURES.index("wall")] = wall
    f[:, FEATURES.index("boxed")] = not (clear > 0).any()
    # the sector facing each heading (16 sectors = 16 headings)
    s = len(r)
    f[:, FEATURES.index("reading")] = r[(np.arange(NUM_HEADINGS) * s) // NUM_HEADINGS] / pl.range
    cl = np.where(wall, -20.0, np.clip(clear, -20.0, 20.0))
    f[:, FEATURES.index("clear")] = cl / 20.0
    t = e.x.shape[0]
    f[:, FEATURES.index("tracks")] = t / 10.0
    if t == 0:
        f[:, FEATURES.index("miss")] = 1.0
        f[:, FEATURES.index("z_miss")] = 1.0
        f[:, FEATURES.index("clear_first2")] = 1.0
        f[:, FEATURES.index("clear_second")] = 1.0
        return f
    step = pl.uav_speed * UNIT_HEADINGS
    d0 = e.pos[None, None, :] - e.x[None, :, :2]
    dv = step[:, None, :] - e.x[None, :, 2:]
    reach0 = pl.uav_radius + pl.obstacle_radius
    reach = reach0 + pl.margin
    ps = e.p
    pv, pc, vv = ps[:, 0, 0] + ps[:, 1, 1], ps[:, 0, 2] + ps[:, 1, 3], ps[:, 2, 2] + ps[:, 3, 3]
    cas, sigs, cls = [], [], []
    for k in range(pl.horizon):
        var = pv + 2 * (k + 1) * pc + (k + 1) ** 2 * vv
        sigma = np.sqrt(np.maximum(0.5 * var, 0.0))
        widen = np.minimum(pl.widen * sigma, pl.widen_cap)
        ca = segment_closest_approach(d0 + k * dv, dv)                  # (16, T)
        cas.append(ca)
        sigs.append(np.broadcast_to(sigma[None, :], ca.shape))
        cls.append(ca - reach - widen[None, :])
    ca, sg, cw = np.stack(cas), np.stack(sigs), np.stack(cls)          # (H, 16, T)
    miss = ca - reach0
    flat = miss.transpose(1, 0, 2).reshape(NUM_HEADINGS, -1)
    j = flat.argmin(1)
    sgf = sg.transpose(1, 0, 2).reshape(NUM_HEADINGS, -1)
    f[:, FEATURES.index("miss")] = np.clip(flat[np.arange(16), j], -20, 20) / 20.0
    f[:, FEATURES.index("sigma_at_miss")] = np.minimum(sgf[np.arange(16), j], 30.0) / 10.0
    f[:, FEATURES.index("frame_at_miss")] = (j // t) / pl.horizon
    z = miss / np.maximum(sg, 0.5)
    f[:, FEATURES.index("z_miss")] = np.clip(z.min(axis=(0, 2)), -5, 5) / 5.0
    # 1-d Gaussian probability that the miss is within reach, per track and frame
    lo = (reach0 - np.maximum(ca, 0.0)) / np.maximum(sg, 0.5)
    hi = (-reach0 - np.maximum(ca, 0.0)) / np.maximum(sg, 0.5)
    p = np.clip(_ncdf(lo) - _ncdf(hi), 0.0, 1.0).max(axis=0)         # (16, T): worst frame
    f[:, FEATURES.index("risk")] = 1.0 - np.prod(1.0 - p, axis=1)
    f[:, FEATURES.index("risk_max")] = p.max(axis=1)
    worst_t = cw.min(axis=0)                                            # (16, T)
    f[:, FEATURES.index("blocking")] = (worst_t < 0).sum(1) / 3.0
    f[:, FEATURES.index("clear_first2")] = np.clip(cw[:2].min(axis=(0, 2)), -20, 20) / 20.0
    srt = np.sort(worst_t, axis=1)
    f[:, FEATURES.index("clear_second")] = np.clip(srt[:, 1] if t > 1 else 20.0, -20, 20) / 20.0
    return f


def tree_clearance(pl, e, first: int = 1) -> np.ndarray:
    """(16, 16) worst clearance of flying heading h1 for ``first`` frames, then h2 for the rest of the horizon,
    with ``track``'s widened clearance per frame (h1 == h2: ``track``'s own clearance of holding h1)."""
    t = e.x.shape[0]
    if t == 0:
        return np.full((NUM_HEADINGS, NUM_HEADINGS), np.inf)
    step = pl.uav_speed * UNIT_HEADINGS                                          # (16, 2)
    d0 = (e.pos[None, :] - e.x[:, :2])[None, None]                               # (1, 1, T, 2)
    v = e.x[None, None, :, 2:]
    dv1 = step[:, None, None, :] - v                                             # (16, 1, T, 2)
    dv2 = step[None, :, None, :] - v                                             # (1, 16, T, 2)
    reach = pl.uav_radius + pl.obstacle_radius + pl.margin
    ps = e.p
    pv, pc, vv = ps[:, 0, 0] + ps[:, 1, 1], ps[:, 0, 2] + ps[:, 1, 3], ps[:, 2, 2] + ps[:, 3, 3]
    worst = np.full((NUM_HEADINGS, NUM_HEADINGS), np.inf)
    for k in range(pl.horizon):
        var = pv + 2 * (k + 1) * pc + (k + 1) ** 2 * vv
        widen = np.minimum(pl.widen * np.sqrt(np.maximum(0.5 * var, 0.0)), pl.widen_cap)
        if k < first:
            start, dv = d0 + k * dv1, np.broadcast_to(dv1, (16, 16, t, 2))
        else:
            start, dv = d0 + first * dv1 + (k - first) * dv2, np.broadcast_to(dv2, (16, 16, t, 2))
        ca = segment_closest_approach(np.broadcast_to(start, (16, 16, t, 2)), dv)
        worst = np.minimum(worst, (ca - reach - widen).min(axis=2))
    return worst


class Collect:
    """``track`` flying, logging (features, truth) every frame; ``explore`` of the headings random."""

    name = "track-collect"
    uses_ground_truth = True
    accepts_active = True

    def __init__(self, planner, horizon: int, explore: float, seed: int) -> None:
        self.p, self.h, self.explore = planner, horizon, explore
        self.rng = np.random.default_rng(seed)
        self.xs, self.ys = [], []

    def initial_state(self, n):
        return self.p.initial_state(n)

    def reset_state(self, state, mask):
        return self.p.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None, active=None):
        truth = heading_clear(world, self.h)
        a, state = self.p.act(obs, state, explore, world=None, active=None)
        rows = range(len(obs)) if active is None else np.flatnonzero(active)
        for i in rows:
            e = state.envs[i]
            self.xs.append(e.feat)          # the features of the frame, stored by FeaturePlanner before it moved
            self.ys.append(~truth[i])
        coin = self.rng.random(len(a)) < self.explore
        if coin.any():       # explored frames fly another heading: re-advance those envs' trackers
            offset = state.offset.copy()
            for i in np.flatnonzero(coin):
                e = state.envs[i]
                new = int(self.rng.integers(0, NUM_HEADINGS))
                e.pos = e.pos - self.p.uav_speed * UNIT_HEADINGS[a[i]] + self.p.uav_speed * UNIT_HEADINGS[new]
                e.last = new
                offset[i] += self.p.uav_speed * (UNIT_HEADINGS[a[i]] - UNIT_HEADINGS[new])
                a[i] = new
            state = TrackState(offset, state.envs)
        return a, state


class FeaturePlanner:
    """A TrackPlanner that picks by ``track``'s rule, the critic, ``tree`` or ``prefer``; with a critic or
    ``features`` it stores each env's heading features (``e.feat``) before it picks a heading."""

    def __init__(self, planner, critic=None, tau: float = 0.2, boxed_only: bool = False, tree: int = 0,
                 prefer: tuple = ()) -> None:
        self.p, self.critic, self.tau, self.boxed_only, self.tree = planner, critic, tau, boxed_only, tree
        self.prefer = tuple(prefer)
        self.features = critic is not None            # Collect sets it; the other rules do not read them
        self.name = "track-critic"
        self.uses_ground_truth = False
        self.accepts_active = True
        self.uav_speed = planner.uav_speed

    def initial_state(self, n):
        return self.p.initial_state(n)

    def reset_state(self, state, mask):
        return self.p.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None, active=None):
        pl = self.p
        obs64, s = pl._check(obs)
        off = pl.target.target_offset(obs, state.offset)
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        a = np.zeros(len(obs), dtype=np.int64)
        rows = range(len(obs)) if active is None else np.flatnonzero(np.asarray(active, bool)[:len(obs)])
        for i in rows:
            e = state.envs[i]
            r = readings(obs64[i]) * pl.range
            clear = pl._assess(e, r, s)
            if self.features:
                e.feat = heading_features(pl, e, clear, r)
            boxed = not (clear > 0).any()
            if self.tree and (boxed or not self.boxed_only):
                tree = tree_clearance(pl, e, self.tree).max(axis=1)
                a[i] = pl._pick(np.where(clear <= -1e8, clear, tree), float(want[i]), e.last)
            elif self.prefer and not boxed:      # among clear headings: near the target, and clear by C metres
                w, c = self.prefer
                ks = np.arange(NUM_HEADINGS)
                dist = np.abs(float(want[i]) - ks) % NUM_HEADINGS
                dist = np.minimum(dist, NUM_HEADINGS - dist)
                cost = dist + w * np.maximum(0.0, c - np.minimum(clear, c)) / c + np.where(ks == e.last, -1e-3, 0.0)
                a[i] = int(np.argmin(np.where(clear > 0.0, cost, np.inf)))
            elif self.critic is None or (self.boxed_only and not boxed):
                a[i] = pl._pick(clear, float(want[i]), e.last)
            else:
                with torch.no_grad():
                    risk = torch.sigmoid(self.critic(torch.from_numpy(e.feat).float()))[:, 0].numpy()
                risk = np.where(clear <= -1e8, 2.0, risk)
                score = self.tau - risk          # > 0: safe enough; none: the least risky
                a[i] = pl._pick(score, float(want[i]), e.last)
            pl._advance(e, int(a[i]))
        return a, TrackState(off - pl.uav_speed * UNIT_HEADINGS[a], state.envs)


def fit(x: np.ndarray, y: np.ndarray, epochs: int = 8, seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(x.shape[1], 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    xt, yt = torch.from_numpy(x).float(), torch.from_numpy(y).float()
    n = len(xt)
    for ep in range(epochs):
        perm = torch.randperm(n)
        tot = 0.0
        for b in range(0, n, 1024):
            idx = perm[b:b + 1024]
            loss = nn.functional.binary_cross_entropy_with_logits(net(xt[idx])[:, 0], yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
        print(f"  epoch {ep}: bce {tot / n:.4f}", flush=True)
    return net


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--collect-seeds", type=int, nargs="+", default=[40, 41, 42])
    ap.add_argument("--collect-episodes", type=int, default=300)
    ap.add_argument("--explore", type=float, default=0.1)
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 6])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--taus", type=float, nargs="+", default=[0.1, 0.2, 0.3])
    ap.add_argument("--drop", nargs="*", default=[], help="feature names to leave out (ablation)")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--cache", default=None, help="npz of the collected samples: written once, then read")
    ap.add_argument("--boxed-only", action="store_true", help="the critic decides only where track finds none clear")
    ap.add_argument("--tree", type=int, default=0,
                    help="no critic: fly the heading whose best two-segment plan (it TREE frames, then any) is clear")
    ap.add_argument("--prefer", type=float, nargs=2, default=(), metavar=("W", "C"),
                    help="no critic: among clear headings minimise steps to the target + W * (C - clearance)+ / C")
    a = ap.parse_args()
    if a.prefer:
        out = {"prefer": list(a.prefer)}
        for sd in a.seeds:
            res = run_episodes(FeaturePlanner(make_planner("track", "mixed"), prefer=a.prefer), "mixed", "validation",
                               a.episodes, sd, num_envs=a.episodes)
            out[f"seed{sd}"] = float(np.mean([r["success"] for r in res]))
            out[f"seed{sd}_coll"] = float(np.mean([r["collisions"] for r in res]))
        print(json.dumps(out), flush=True)
        return
    if a.tree:
        out = {"tree": a.tree, "boxed_only": a.boxed_only}
        for sd in a.seeds:
            for name, pol in (("track", FeaturePlanner(make_planner("track", "mixed"))),
                              ("tree", FeaturePlanner(make_planner("track", "mixed"), boxed_only=a.boxed_only,
                                                      tree=a.tree))):
                res = run_episodes(pol, "mixed", "validation", a.episodes, sd, num_envs=a.episodes)
                out[f"seed{sd}_{name}"] = float(np.mean([r["success"] for r in res]))
                out[f"seed{sd}_{name}_coll"] = float(np.mean([r["collisions"] for r in res]))
            print(json.dumps(out), flush=True)
        return
    t0 = time.time()
    xs, ys = [], []
    cache = Path(a.cache) if a.cache else None
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            xs, ys = [z["x"]], [z["y"]]
        print(f"loaded {cache}", flush=True)
    for cs in (a.collect_seeds if not xs else []):
        fp = FeaturePlanner(make_planner("track", "mixed"))
        fp.features = True
        col = Collect(fp, a.horizon, a.explore, cs)
        run_episodes(col, "mixed", "validation", a.collect_episodes, cs, num_envs=a.collect_episodes)
        xs.append(np.concatenate(col.xs))
        ys.append(np.concatenate(col.ys).reshape(-1))
        print(f"collected seed {cs}: {len(col.xs)} frames ({time.time() - t0:.0f} s)", flush=True)
    x, y = np.concatenate(xs), np.concatenate(ys).astype(np.float32)
    if cache is not None and not cache.exists():
        np.savez_compressed(cache, x=x, y=y)
    keep = [i for i, n in enumerate(FEATURES) if n not in a.drop]
    x = x[:, keep]
    print(f"{len(x)} heading samples, unsafe share {y.mean():.3f}", flush=True)
    net = fit(x, y, a.epochs)

    class Pick(nn.Module):
        def forward(self, f):
            return net(f[:, keep])
    full = Pick()
    out = {"features": [FEATURES[i] for i in keep], "samples": int(len(x))}
    for sd in a.seeds:
        base = run_episodes(FeaturePlanner(make_planner("track", "mixed")), "mixed", "validation", a.episodes, sd,
                            num_envs=a.episodes)
        out[f"seed{sd}_track"] = float(np.mean([r["success"] for r in base]))
        for tau in a.taus:
            res = run_episodes(FeaturePlanner(make_planner("track", "mixed"), full, tau, a.boxed_only), "mixed",
                               "validation", a.episodes, sd, num_envs=a.episodes)
            out[f"seed{sd}_tau{tau}"] = float(np.mean([r["success"] for r in res]))
            out[f"seed{sd}_tau{tau}_coll"] = float(np.mean([r["collisions"] for r in res]))
        print(json.dumps(out), flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
