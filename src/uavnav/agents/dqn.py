"""DQN (Mnih et al. 2015): an MLP Q-network over stacked frames, uniform replay, a soft-updated target.

Acting (every vector-env step, all N envs in one forward pass):
    x_t   = stack of the last ``frame_stack`` network inputs (the first one repeated at an episode start)
    a_t   = argmax_a Q(x_t, a), replaced by a uniform heading where the env's own epsilon coin says so
Learning (every ``train_every`` vector steps, once ``learning_starts`` transitions are stored):
    y     = r + gamma * (1 - terminated) * max_a' Q_target(x_{t+1}, a')
    loss  = mean Huber_delta(y - Q(x_t, a_t))
    target <- keep * target + (1 - keep) * eval           (the paper's soft update ratio, keep = 0.95)
``terminated`` is collision / boundary / target: a time-limit end (truncated) still bootstraps, from
the true last observation (``info["final_obs"]``), never from the next episode's first one.
The reward is the env's reward (reward_avoid + reward_acquire), as for any end-to-end learner.
``double`` switches to the double target (DDQN's default); DPQN changes only the sampling.
Beside a learner process (uavnav.agents.learner) the loop's process computes Q_target(x_{t+1}) of each batch
(``target_values``) while the learner takes Q(x_t): the same floats, one forward pass off the chain of updates.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from uavnav.agents.base import Agent, OneQ, Step
from uavnav.agents.config import DQNConfig
from uavnav.agents.extras import ExtraInputs
from uavnav.agents.features import input_width, learning_reward
from uavnav.agents.nets import MLPQ, adam, optimise, soft_update, td_loss
from uavnav.agents.replay import Replay


class DQNAgent(ExtraInputs, OneQ, Agent):
    """DQN; see the module docstring."""

    algo = "dqn"
    config: DQNConfig

    def build(self) -> None:
        c, s = self.config, self.spec
        self.frame_dim = input_width(s.obs_dim, c.bearing_encoding) + self.extra_width()
        self.in_dim = self.frame_dim * c.frame_stack
        self.q = MLPQ(self.in_dim, c.hidden, s.n_actions)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)

    def build_training(self) -> None:
        self.opt = adam(self.q.parameters(), self.config.lr)
        self.replay = self.make_replay()
        self.vec_steps = 0

    def replay_fields(self) -> dict:
        """Field -> (shape, dtype) of one stored transition."""
        d = self.in_dim
        return {"x": ((d,), np.float32), "a": ((), np.int64), "r": ((), np.float32),
                "x2": ((d,), np.float32), "done": ((), np.float32)}

    def make_replay(self) -> Replay:
        """Uniform replay."""
        return Replay(self.config.buffer_size, self.replay_fields())

    # ------------------------------------------------------------------------------- acting
    def blank_state(self, n: int) -> dict[str, np.ndarray]:
        return {"stack": np.zeros((n, self.config.frame_stack, self.frame_dim), dtype=np.float32),
                "fresh": np.ones(n, dtype=bool), **self.extra_blank(n)}

    def stacked(self, x: np.ndarray, state: dict) -> np.ndarray:
        """The frame stack with ``x`` pushed in (filled with ``x`` at an episode start)."""
        stack = np.concatenate([state["stack"][:, 1:], x[:, None]], axis=1)
        fresh = state["fresh"]
        if fresh.any():
            stack[fresh] = x[fresh][:, None, :]
        return stack

    def policy_step(self, obs: np.ndarray, state: dict, eps: float):
        x, offset = self.preprocess(obs, state)
        stack = self.stacked(x, state)
        n = len(x)
        flat = stack.reshape(n, -1)
        a = self.greedy_heading(self.q(torch.from_numpy(flat)).detach().numpy(), x)
        coin = self.explore_mask(n, eps)
        if coin.any():
            a[coin] = self.rng.integers(0, self.spec.n_actions, size=int(coin.sum()))
        new_state = {"memory": self.remember(offset, a), "stack": stack, "fresh": np.zeros(n, dtype=bool),
                     **self.extra_next(obs, a)}
        return a, new_state, {"x": flat}

    # ----------------------------------------------------------------------------- learning
    def observe(self, rec, actions, reward, next_obs, terminated, truncated, info, state) -> None:
        n = len(actions)
        x2 = self.stacked(self.next_input(next_obs, state), state).reshape(n, -1)
        r = (learning_reward(reward, info, self.spec, self.config.proximity)
             * self.config.reward_scale).astype(np.float32)
        self.replay.add({"x": rec["x"], "a": actions, "r": r, "x2": x2, "done": terminated.astype(np.float32)})
        self.env_steps += n

    def plan_update(self, ended: np.ndarray) -> list[Step] | None:
        c = self.config
        self.vec_steps += 1
        if len(self.replay) < max(c.learning_starts, c.batch_size) or self.vec_steps % c.train_every:
            return None
        idx = self.replay.sample_uniform(c.batch_size, self.rng)
        return [Step("learn_batch", {"b": self.replay.get(idx)})]

    def target_values(self, plan: list[Step]) -> list[np.ndarray]:
        """Q_target(x2) of the plan's batch: the learner process takes its forward pass of Q(x) meanwhile."""
        if len(plan) != 1:
            raise ValueError(f"DQNAgent.target_values takes plans of one gradient step, got {len(plan)}: the second "
                             "step's target depends on the first; an agent that plans more overrides target_values "
                             "(return None) and follow_update (do nothing)")
        with torch.no_grad():
            return [self.q_target(torch.from_numpy(plan[0].args["b"]["x2"])).numpy()]

    def follow_update(self, plan: list[Step]) -> None:
        """The learner's soft update of the target, redone here on the same weights (the same floats)."""
        soft_update(self.q_target, self.q, self.config.soft_update_keep)

    def td_target(self, r: torch.Tensor, x2: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """y = r + gamma * (1 - done) * max_a' Q_target(x2, a'); with ``double``: Q_target(x2, argmax_a' Q(x2, a'))."""
        with torch.no_grad():
            a_star = self.q(x2).argmax(dim=1, keepdim=True) if self.config.double else None
            given = None if self.values_from is None else self.values_from()
            q2_all = self.q_target(x2) if given is None else torch.from_numpy(given)
            q2 = q2_all.max(dim=1).values if a_star is None else q2_all.gather(1, a_star)[:, 0]
        return r + self.config.gamma * (1.0 - done) * q2

    def learn_batch(self, b: dict[str, np.ndarray], weights: np.ndarray | None = None):
        """One gradient step on a batch; returns (scalars, |TD errors| (B,))."""
        c = self.config
        x, x2 = torch.from_numpy(b["x"]), torch.from_numpy(b["x2"])
        a = torch.from_numpy(b["a"])
        r, done = torch.from_numpy(b["r"]), torch.from_numpy(b["done"])
        q = self.q(x).gather(1, a[:, None])[:, 0]
        y = self.td_target(r, x2, done)
        w = None if weights is None else torch.from_numpy(weights)
        loss, err = td_loss(q, y, c.huber_delta, w)
        optimise(self.opt, loss, self.q.parameters(), c.grad_clip_norm)
        soft_update(self.q_target, self.q, c.soft_update_keep)
        ae = err.abs()
        scalars = torch.stack([ae.mean(), (ae > c.huber_delta).float().mean(), loss.detach(), q.detach().mean()])
        return dict(zip(("q/td_abs", "q/clip_rate", "q/loss", "q/mean"), scalars.tolist())), ae.numpy()

    # -------------------------------------------------------------------------- checkpoints
    def replay_state(self):
        arrays, meta = self.replay.state_dict()
        meta = dict(meta, vec_steps=self.vec_steps)
        return arrays, meta

    def load_replay_state(self, arrays, meta) -> None:
        self.replay.load_state_dict(arrays, meta)
        self.vec_steps = int(meta["vec_steps"])
