"""DRQN (Hausknecht & Stone 2015): an LSTM Q-network that learns at episode ends, from a zero state.

This is the offline-style recurrent learner the paper contrasts Layered-RQN with ("these approaches
are offline learning algorithm, which only update their parameters at the end of an episode").

Acting (every frame, batched): Q_t, s_{t+1} = LSTM(x_t | s_t), s_0 = 0 at each episode start;
a_t = argmax Q_t, or a uniform heading on the env's own epsilon coin.
Storing: a frame waits in its env's episode buffer; the whole episode enters replay when it ends.
Learning (only on steps where an episode ended): an ended episode of F frames earns F frames of
credit, and every ``frames_per_update`` frames of credit buy one gradient step (the per-frame learners
take one per vector step of 16 envs: DRQN gets as many steps, only later), each on ``batch_size``
windows of up to ``seq_len`` = 40 frames (random episode, random start: Hausknecht & Stone's
bootstrapped random updates) unrolled from a zero state:
    Q_k    = Q_eval(x_s .. x_k)[a_k]                         (unroll from zero at the window start)
    y_k    = r_k + gamma * (1 - terminated_k) * max_a Q_target(x_s .. x_k, x_{k+1})[a]
    loss   = mean over the window's frames of Huber(y_k - Q_k)
The reward is the env's (reward_avoid + reward_acquire).
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from uavnav.agents.base import Agent, OneQ, Step
from uavnav.agents.config import DRQNConfig
from uavnav.agents.extras import ExtraInputs
from uavnav.agents.features import input_width, learning_reward
from uavnav.agents.nets import LSTMQ, adam, optimise, soft_update
from uavnav.agents.replay import EpisodeReplay


class DRQNAgent(ExtraInputs, OneQ, Agent):
    """DRQN; see the module docstring."""

    algo = "drqn"
    config: DRQNConfig

    def build(self) -> None:
        c, s = self.config, self.spec
        d = input_width(s.obs_dim, c.bearing_encoding) + self.extra_width()
        self.q = LSTMQ(d, c.hidden, c.layers, s.n_actions)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.fields = {"x": ((d,), np.float32), "a": ((), np.int64), "r": ((), np.float32),
                       "x2": ((d,), np.float32), "done": ((), np.float32)}

    def build_training(self) -> None:
        self.opt = adam(self.q.parameters(), self.config.lr)
        self.replay = EpisodeReplay(self.config.buffer_size, self.fields)
        self.stage: dict[str, np.ndarray] | None = None   # per-env episode buffers, (N, T, ...)
        self.stage_len = np.zeros(0, dtype=np.int64)
        self.credit = 0.0

    # ------------------------------------------------------------------------------- acting
    def blank_state(self, n: int) -> dict[str, np.ndarray]:
        return {"s": self.q.zero_state(n).numpy(), **self.extra_blank(n)}

    def policy_step(self, obs: np.ndarray, state: dict, eps: float):
        x, offset = self.preprocess(obs, state)
        n = len(x)
        q, s2 = self.q.step(torch.from_numpy(x), torch.from_numpy(state["s"]))
        a = self.greedy_heading(q.detach().numpy(), x)
        coin = self.explore_mask(n, eps)
        if coin.any():
            a[coin] = self.rng.integers(0, self.spec.n_actions, size=int(coin.sum()))
        return a, {"memory": self.remember(offset, a), "s": s2.numpy(), **self.extra_next(obs, a)}, {"x": x}

    # ----------------------------------------------------------------------------- learning
    def _ensure_stage(self, n: int, frames: int) -> None:
        if self.stage is None or self.stage["x"].shape[0] != n:
            T = max(self.spec.max_frames, 1)
            self.stage = {k: np.zeros((n, T, *shape), dtype=dt) for k, (shape, dt) in self.fields.items()}
            self.stage_len = np.zeros(n, dtype=np.int64)
        T = self.stage["x"].shape[1]
        if frames > T:  # an episode longer than the training frame limit (not in training mode)
            self.stage = {k: np.concatenate([v, np.zeros_like(v)], axis=1) for k, v in self.stage.items()}

    def observe(self, rec, actions, reward, next_obs, terminated, truncated, info, state) -> None:
        n = len(actions)
        self._ensure_stage(n, int(self.stage_len.max(initial=0)) + 1)
        rows = np.arange(n)
        t = self.stage_len
        r = learning_reward(reward, info, self.spec, self.config.proximity) * self.config.reward_scale
        step = {"x": rec["x"], "a": actions, "r": r.astype(np.float32),
                "x2": self.next_input(next_obs, state), "done": terminated.astype(np.float32)}
        for k, v in step.items():
            self.stage[k][rows, t] = v
        self.stage_len = t + 1
        self.env_steps += n
        for i in np.flatnonzero(terminated | truncated):
            ln = int(self.stage_len[i])
            self.replay.add_episode({k: v[i, :ln] for k, v in self.stage.items()})
            if len(self.replay) >= self.config.learning_starts:
                self.credit += ln
            self.stage_len[i] = 0

    def plan_update(self, ended: np.ndarray) -> list[Step] | None:
        c = self.config
        if not ended.any() or len(self.replay) < max(c.learning_starts, 1) or self.credit < c.frames_per_update:
            return None
        plan = []
        while self.credit >= c.frames_per_update:
            batch, mask = self.replay.sample_windows(c.batch_size, c.seq_len, self.rng)
            plan.append(Step("learn_windows", {"b": batch, "mask": mask}))
            self.credit -= c.frames_per_update
        return plan

    def learn_windows(self, b: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, float]:
        """One gradient step on padded windows (B, L) with validity ``mask``."""
        c = self.config
        x, x2 = torch.from_numpy(b["x"]), torch.from_numpy(b["x2"])
        a = torch.from_numpy(b["a"])
        r, done = torch.from_numpy(b["r"]), torch.from_numpy(b["done"])
        m = torch.from_numpy(mask)
        q = self.q.unroll(x).gather(2, a[..., None])[..., 0]
        with torch.no_grad():
            seq2 = torch.cat([x[:, :1], x2], dim=1)          # x_s, x_{s+1}, ..., x_{s+L}
            q2 = self.q_target.unroll(seq2)[:, 1:].max(dim=2).values
            y = r + c.gamma * (1.0 - done) * q2
        per = torch.nn.functional.huber_loss(q, y, reduction="none", delta=c.huber_delta)
        loss = per[m].mean()
        optimise(self.opt, loss, self.q.parameters(), c.grad_clip_norm)
        soft_update(self.q_target, self.q, c.soft_update_keep)
        ae = (y - q.detach()).abs()[m]
        return {"q/td_abs": float(ae.mean()), "q/clip_rate": float((ae > c.huber_delta).float().mean()),
                "q/loss": float(loss.detach()), "q/frames": float(m.sum())}

    # -------------------------------------------------------------------------- checkpoints
    def replay_state(self):
        arrays, meta = self.replay.state_dict()
        if self.stage is not None:
            for k, v in self.stage.items():
                arrays[f"stage.{k}"] = v
            arrays["stage.len"] = self.stage_len
        return arrays, dict(meta, credit=self.credit)

    def load_replay_state(self, arrays, meta) -> None:
        self.replay.load_state_dict({k: v for k, v in arrays.items() if k.startswith("replay.")}, meta)
        if "stage.len" in arrays:
            self.stage = {k: np.array(arrays[f"stage.{k}"]) for k in self.fields}
            self.stage_len = np.array(arrays["stage.len"], dtype=np.int64)
        self.credit = float(meta["credit"])
