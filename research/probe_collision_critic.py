"""Probe: can a network learn, from the rangefinder alone, which headings are safe? (docs/findings.md)

A screen of docs/findings.md, outside the agent so that it is cheap to vary. Dense self-supervised labels
from the simulator (``uavnav.sim.lookahead.heading_clear``): for every frame and every heading k, would
holding k for ``--horizon`` frames stay free of collisions and walls. A behaviour policy (``track`` with
``--eps`` random headings) flies ``--frames`` training frames of ``mixed``; a heading-shared network on
the last ``--stack`` frames of readings and flown headings (rolled so that heading k is in front) learns
the 16 labels by binary cross-entropy. Then it flies the rule of ``track`` on its own predictions: the
heading nearest the target among those predicted safe (p >= ``--threshold``), else the safest one, on
the Table 3 protocol (``mixed``, validation, target covered from frame 100).

    python research/probe_collision_critic.py --frames 200000 --seed 5 --json
"""

from __future__ import annotations

import argparse
import json
import os
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import uavnav  # noqa: F401
from uavnav.eval.runner import run_episodes
from uavnav.planners import make_planner
from uavnav.planners.greedy import GreedyPlanner
from uavnav.sim.lookahead import heading_clear
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS

ROLL = (np.arange(NUM_HEADINGS)[None, :] + np.arange(NUM_HEADINGS)[:, None]) % NUM_HEADINGS   # [k, j] = j + k


class SafetyNet(nn.Module):
    """Logit of "heading k is safe for the horizon", one shared MLP applied to the view rolled to k."""

    def __init__(self, stack: int, hidden: int = 128) -> None:
        super().__init__()
        self.stack = stack
        self.mlp = nn.Sequential(nn.Linear(2 * stack * NUM_HEADINGS, hidden), nn.ReLU(),
                                 nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, feat_bk2s: torch.Tensor) -> torch.Tensor:
        """feat (B, K, 2, 16): readings and flown-heading one-hots of the last K frames -> logits (B, 16)."""
        b = feat_bk2s.shape[0]
        rolled = feat_bk2s[..., torch.from_numpy(ROLL)]                       # (B, K, 2, 16 k, 16 j)
        rolled = rolled.permute(0, 3, 1, 2, 4).reshape(b, NUM_HEADINGS, -1)    # (B, 16, K*2*16)
        return self.mlp(rolled)[..., 0]


class History:
    """Per env rolling stack of (readings, previous flown heading one-hot), K frames, newest first."""

    def __init__(self, n: int, stack: int) -> None:
        self.buf = np.zeros((n, stack, 2, NUM_HEADINGS), dtype=np.float32)
        self.fresh = np.ones(n, dtype=bool)

    def push(self, readings_n16: np.ndarray, prev_action_n: np.ndarray) -> np.ndarray:
        onehot = np.zeros((len(readings_n16), NUM_HEADINGS), dtype=np.float32)
        ok = prev_action_n >= 0
        onehot[np.flatnonzero(ok), prev_action_n[ok]] = 1.0
        frame = np.stack([readings_n16, onehot], axis=1)                      # (N, 2, 16)
        self.buf = np.concatenate([frame[:, None], self.buf[:, :-1]], axis=1)
        if self.fresh.any():                                                   # episode start: pad with this frame
            self.buf[self.fresh] = np.repeat(frame[self.fresh][:, None], self.buf.shape[1], axis=1)
            self.buf[self.fresh, :, 1] = 0.0
        self.fresh[:] = False
        return self.buf.copy()


CLIP = 20.0
"""Teacher clearances are clipped to +-CLIP metres and scaled by it."""


def collect(frames: int, horizon: int, stack: int, eps: float, seed: int, n: int = 64):
    env = gym.make_vec("uavnav/Airspace-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       scenario="mixed", mode="training")
    world = env.unwrapped.world
    pol = make_planner("track", "mixed")
    front = pol.tracker(NUM_HEADINGS)                  # the planner's own batched tracker (16 sectors)
    obs, _ = env.reset(seed=seed * 100_000)
    state = pol.reset_state(pol.initial_state(n), np.ones(n, dtype=bool))
    hist = History(n, stack)
    prev = np.full(n, -1)
    rng = np.random.default_rng(seed)
    feats, labels, teacher = [], [], []
    skip = np.zeros(n, dtype=bool)               # next_step autoreset: this step only resets
    while len(feats) * n < frames:
        f = hist.push(obs[:, :NUM_HEADINGS], prev)
        y = heading_clear(world, horizon)
        keep = ~skip
        feats.append(f[keep])
        # the teacher's clearance of each heading at this frame (metres, clipped and scaled): what act's tracker
        # computes from this frame before it picks (observe leaves the state as it was)
        clear, _ = front.observe(obs, state)
        yt = np.clip(clear, -CLIP, CLIP).astype(np.float32) / CLIP
        a, state = pol.act(obs, state)
        labels.append(y[keep])
        teacher.append(yt[keep])
        coin = rng.random(n) < eps
        a = np.where(coin, rng.integers(0, NUM_HEADINGS, n), a)
        obs, _, term, trunc, _ = env.step(a)
        if skip.any():
            state = pol.reset_state(state, skip)
            hist.fresh |= skip
            prev = np.where(skip, -1, prev)
        ended = term | trunc
        prev = np.where(ended, -1, a)
        skip = ended
    return np.concatenate(feats), np.concatenate(labels), np.concatenate(teacher)


class SafetyPolicy:
    """Flies track's rule on the network's predicted safety (sensors only)."""

    name = "safety-net"
    uses_ground_truth = False

    def __init__(self, net: SafetyNet, threshold: float, logits: bool = True) -> None:
        self.net, self.threshold, self.logits = net, threshold, logits
        self.target = GreedyPlanner()

    def initial_state(self, n):
        return {"off": self.target.initial_state(n), "hist": History(n, self.net.stack), "prev": np.full(n, -1)}

    def reset_state(self, state, mask):
        mask = np.asarray(mask, dtype=bool)
        state["off"] = self.target.reset_state(state["off"], mask)
        state["hist"].fresh |= mask
        state["prev"] = np.where(mask, -1, state["prev"])
        return state

    def act(self, obs, state, explore=False, world=None):
        f = state["hist"].push(obs[:, :NUM_HEADINGS], state["prev"])
        with torch.no_grad():
            out = self.net(torch.from_numpy(f))
            p = (torch.sigmoid(out) if self.logits else (out > 0).float()).numpy()
        off = self.target.target_offset(obs, state["off"])
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        ks = np.arange(NUM_HEADINGS)
        dist = np.abs(want[:, None] - ks[None]) % NUM_HEADINGS
        dist = np.minimum(dist, NUM_HEADINGS - dist)
        tie = np.where(ks[None] == state["prev"][:, None], -1e-3, 0.0)
        score = np.where(p >= self.threshold, dist + tie, 1e6 - p + 1e-3 * dist)
        a = np.argmin(score, axis=1)
        state["off"] = off - 5.0 * UNIT_HEADINGS[a]
        state["prev"] = a
        return a, state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=200_000)
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--stack", type=int, default=4)
    ap.add_argument("--eps", type=float, default=0.2)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--threshold", type=float, default=0.5)
    ap.add_argument("--unsafe-weight", type=float, default=10.0, help="loss weight of unsafe labels (they are rare)")
    ap.add_argument("--seed", type=int, default=5, help="evaluation seed (5: tuning, never reported)")
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--target", choices=["truth", "track"], default="truth",
                    help="truth: the simulator's safe/unsafe labels (BCE); track: distil track's clearances (Huber)")
    ap.add_argument("--cache", default=None, help="an .npz to keep the collected frames in (reused when it exists)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    t0 = time.time()
    if a.cache and os.path.exists(a.cache):
        z = np.load(a.cache)
        x, y, yt, xv, yv, ytv = z["x"], z["y"], z["yt"], z["xv"], z["yv"], z["ytv"]
    else:
        x, y, yt = collect(a.frames, a.horizon, a.stack, a.eps, seed=1)
        xv, yv, ytv = collect(20_000, a.horizon, a.stack, a.eps, seed=2)
        if a.cache:
            np.savez(a.cache, x=x, y=y, yt=yt, xv=xv, yv=yv, ytv=ytv)
    if a.target == "track":
        y, yv = yt, ytv
    t_collect = time.time() - t0
    net = SafetyNet(a.stack, a.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y.astype(np.float32))
    for ep in range(a.epochs):
        perm = torch.randperm(len(xt))
        for i in range(0, len(xt), 512):
            idx = perm[i:i + 512]
            if a.target == "truth":
                w = 1.0 + (a.unsafe_weight - 1.0) * (1.0 - yt[idx])
                loss = nn.functional.binary_cross_entropy_with_logits(net(xt[idx]), yt[idx], weight=w)
            else:
                loss = nn.functional.smooth_l1_loss(net(xt[idx]), yt[idx], beta=0.1)
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            pv = net(torch.from_numpy(xv)).numpy()
        if a.target == "truth":
            pv, unsafe = 1.0 / (1.0 + np.exp(-pv)), ~yv
        else:                                     # safe = clearance > 0, i.e. scaled output > 0: threshold 0.5
            pv, unsafe = (pv > 0).astype(np.float64), yv <= 0
        recall = float(((pv < a.threshold) & unsafe).sum() / max(unsafe.sum(), 1))
        false_alarm = float(((pv < a.threshold) & ~unsafe).sum() / max((~unsafe).sum(), 1))
        if not a.json:
            print(f"epoch {ep}: loss {float(loss.detach()):.4f} unsafe recall {recall:.3f} "
                  f"false alarms {false_alarm:.3f}")
    t_train = time.time() - t0 - t_collect
    pol = SafetyPolicy(net.eval(), a.threshold, a.target == "truth")
    res = run_episodes(pol, "mixed", "validation", a.episodes, a.seed)
    out = {"frames": int(len(x)), "unsafe_rate": float((y <= 0).mean()), "unsafe_recall": recall,
           "false_alarm": false_alarm, "success_rate": float(np.mean([r["success"] for r in res])),
           "collisions_mean": float(np.mean([r["collisions"] for r in res])),
           "timeouts": int(sum(r["timeout"] for r in res)), "collect_s": round(t_collect, 1),
           "train_s": round(t_train, 1), "args": vars(a)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
