"""Probe (docs/findings.md, "Why is dodging hard here?"): how much of dodging is in the current frame's readings?

Flies 256 `mixed` training worlds for 2400 frames with a half-greedy, half-wandering policy, fits a
classifier of "this heading collides in this frame" on the 16 readings rotated to the heading, and flies
it as a shield over greedy flight (greedy unless the risk of its heading exceeds a threshold, then the
least risky heading) on 100 validation episodes. Prints the data size and SR / CN per threshold.

    .venv/bin/python research/probe_shield.py      (about 3 minutes on 2 cores)
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch import nn

from uavnav.agents.train import make_env
from uavnav.eval.runner import run_episodes
from uavnav.planners.greedy import GreedyPlanner

ROLL = (np.arange(16)[:, None] + np.arange(16)[None, :]) % 16


def collect(n: int = 256, frames: int = 2400) -> tuple[np.ndarray, np.ndarray]:
    """(rotated readings (F, 16), collided (F,)) from a half-greedy, half-wandering flight."""
    env, g, rng = make_env("mixed", n), GreedyPlanner(), np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    gs = g.reset_state(g.initial_state(n), np.ones(n, bool))
    a_prev = rng.integers(0, 16, n)
    xs, ys = [], []
    for _ in range(frames):
        ag, gs = g.act(obs, gs)
        wander = np.where(rng.random(n) < 0.3, rng.integers(0, 16, n), a_prev)
        a = np.where(rng.random(n) < 0.5, ag, wander)
        xs.append(obs[:, :16][np.arange(n)[:, None], ROLL[a]])
        obs, _, term, trunc, info = env.step(a)
        ys.append(np.asarray(info["collision"]))
        gs = g.reset_state(gs, term | trunc)
        a_prev = a
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)


class Shield:
    """Greedy flight, overridden by the least risky heading where greedy's risk exceeds ``thr``."""

    uses_ground_truth = False

    def __init__(self, model: nn.Module, thr: float) -> None:
        self.model, self.thr, self.g = model, thr, GreedyPlanner()

    def initial_state(self, n):
        return self.g.initial_state(n)

    def reset_state(self, s, mask):
        return self.g.reset_state(s, mask)

    def act(self, obs, s, explore=False, world=None):
        a, s = self.g.act(obs, s)
        views = obs[:, :16][:, ROLL].reshape(-1, 16).astype(np.float32)
        with torch.no_grad():
            risk = torch.sigmoid(self.model(torch.from_numpy(views))).numpy().reshape(-1, 16)
        dev = np.abs((np.arange(16)[None, :] - a[:, None] + 8) % 16 - 8)
        safe = np.argmin(risk + 0.002 * dev, axis=1)
        return np.where(risk[np.arange(len(a)), a] > self.thr, safe, a), s


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    x, y = collect()
    print(f"frames {len(y)}, collisions {int(y.sum())}", flush=True)
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(16, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 1))
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    loss_f = nn.BCEWithLogitsLoss(pos_weight=torch.tensor(20.0))
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    for _ in range(6):
        perm = torch.randperm(len(yt))
        for i in range(0, len(yt), 2048):
            b = perm[i:i + 2048]
            loss = loss_f(model(xt[b])[:, 0], yt[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
    for thr in (0.3, 0.5, 0.7):
        res = run_episodes(Shield(model, thr), "mixed", "validation", episodes=100, seed=0)
        print(f"threshold {thr}: SR {np.mean([r['success'] for r in res]):.2f}, "
              f"CN/episode {np.mean([r['collisions'] for r in res]):.2f}", flush=True)


if __name__ == "__main__":
    main()
