"""Layered-RQN (Guo et al. 2021): an Avoid Network, an Acquire Network and a Packed Network that chooses.

Networks (Section 3; sizes from Section 4.1), each with an eval and a target copy and its own Adam:
    Avoid   Q_v(x_t | s^v_t) over the 16 headings, 2 LSTM layers x 120 cells, lr 1e-3
    Acquire Q_q(x_t | s^q_t) over the 16 headings, 2 LSTM layers x 120 cells, lr 1e-3
    Packed  Q_p(x_t | s^p_t) over {0: avoid, 1: acquire}, 2 LSTM layers x 64 cells, lr 1e-4
Acting, every frame, for all N envs at once (three batched LSTM steps):
    c_t = argmax Q_p                        (uniform on the env's own epsilon coin)
    a_t = argmax Q_v if c_t = avoid else argmax Q_q      (a uniform heading on a second coin)
Rewards, from the env's per-frame info (``envs/core.py``):
    Avoid    r^v_t = 0.1 * (reward_avoid_t + alpha)       (offset and scale: see docs/reconstruction.md, section 7)
    Acquire  r^q_t = reward_acquire_t
    Packed   the lagging reward: the choice at t is judged over the tau = 3 frames t .. t+tau-1
             r^p_t = -failure_punishment                      if a collision or the boundary happens in them
                   = zeta * (d_t - d_{t+k}) / (k * speed)     otherwise (k = frames of the window that
                                                                 happened before the episode ended)
             d = ground-truth distance to the target (a training signal, like the env's rewards).
             Choosing "acquire" pays in open air (progress ~ 1 per frame), "avoid" pays in clutter
             (acquire would be punished there).
Learning (online and incremental, the paper's "update incrementally by utilizing the current state and
the action-value of the last moment"): every vector step, each network takes one gradient step on a
batch from the shared replay. A transition stores the LSTM state each network had when it acted
(stored-state replay); an update is one LSTM step from it, and the bootstrap is one target-network
step from the state that step produced:
    Q, s_{t+1} = Q_eval(x_t | s_t);    y = r + gamma * (1 - terminated) * max Q_target(x_{t+1} | s_{t+1})
    loss = mean Huber_delta(y - Q[a])  (the clipped TD loss; delta = 1)
    (the Packed Network's gamma is ``packed_gamma`` = 0: its target is the lagging reward itself)
    target <- 0.95 * target + 0.05 * eval after each step.
Packed transitions are sampled only once their window is complete (the newest (tau-1) * N are skipped).
Beside a learner process (uavnav.agents.learner) the loop's process computes the TD steps' bootstrap values
(``target_values``: s_{t+1} from the eval network's LSTM layers, then the target's step) while the learner takes the
steps before them: the same floats, a target pass off the chain of updates.

Our options for the Avoid Network (docs/findings.md, "What teaches the Avoid Network to dodge?"), ``avoid_critic``:
    "td"     the above (the paper's).
    "truth"  dense self-supervised labels: for every frame and heading k, y_k = 1 if holding k for
             ``safety_horizon`` frames stays free of collisions and walls (the simulator's true future,
             ``sim.lookahead.heading_clear``, computed at training time only). Q_v(x | s) are 16 logits,
             trained by cross-entropy (unsafe labels weighted ``safety_unsafe_weight``) from the stored state.
    "track"  distillation: y_k = the sensor-only ``track`` planner's clearance of heading k (metres, clipped
             to +-safety_clip and divided by it), run alongside on the same readings and flown headings;
             Q_v regresses it (Huber). The teacher sees only what the agent sees, so it is realisable.
With "truth" or "track", a heading is safe when Q_v > 0, and the Avoid Network's action is the safe heading
nearest the Acquire Network's (the least unsafe one when none is); the Packed Network still chooses, unless
``fusion`` = "verdict": then c_t = acquire if Q_v(Acquire's heading) > 0 else avoid, so the agent flies the
Acquire Network's heading unless the Avoid Network finds it unsafe (docs/findings.md, "Why does the Packed
Network lose the dodging, and what replaces it?": the Packed Network lost a fifth of the Avoid Network's
successes); the Packed Network is then not trained.
``tracker_veto`` (with ``tracker_input``): a heading is safe only if the front end's clearance of it is > 0
as well as Q_v > 0 (the hand-built tracker can veto the learnt verdict, never overrule an objection).
``history`` K > 0 appends the readings of the K previous frames and the K previous flown headings
(one-hots) to every network's input (a one-step update from a stored state teaches the LSTM no memory).
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import torch

from uavnav.agents.base import Agent, Step
from uavnav.agents.config import LayeredRQNConfig
from uavnav.agents.nets import LSTMQ, HeadingLSTMQ, adam, optimise, soft_update, td_loss
from uavnav.agents.replay import PrioritizedReplay, Replay
from uavnav.sim.sensors import target_distance_of
from uavnav.sim.world import NUM_HEADINGS

AVOID, ACQUIRE = 0, 1
NUM_SECTORS = 16   # the paper's; the agent uses its env's, self.spec.num_sectors
NETS = ("avoid", "acquire", "packed")


_TD_STEPS = ("td_step", "td_errors")
"""The plan steps that bootstrap from a target network's values (:meth:`LayeredRQNAgent.target_values`)."""


class LayeredRQNAgent(Agent):
    """Layered-RQN; see the module docstring."""

    algo = "layered-rqn"
    config: LayeredRQNConfig
    extra_columns = ("chose_avoid", "chose_acquire")
    force_choice: int | None = None
    """Evaluation aid: AVOID or ACQUIRE flies that sub-network every frame instead of the Packed Network's choice."""

    def build(self) -> None:
        c, s = self.config, self.spec
        d = self.in_dim = (s.obs_dim + (s.num_sectors if c.sensor_delta else 0)
                           + c.history * (s.num_sectors + NUM_HEADINGS) + (NUM_HEADINGS if c.tracker_input else 0))
        q_net = (functools.partial(HeadingLSTMQ, num_sectors=s.num_sectors, history=c.history,
                                   heading_rings=int(c.tracker_input)) if c.heading_head else LSTMQ)
        self.front = self.make_tracker() if c.tracker_input else None   # the hand-built front end (acting too)
        self.nets = {
            "avoid": q_net(d, c.hidden, c.layers, s.n_actions),
            "acquire": q_net(d, c.hidden, c.layers, s.n_actions),
            "packed": LSTMQ(d + (2 if c.packed_sees_avoid else 0), c.packed_hidden, c.packed_layers, 2),
        }
        self.targets = {k: copy.deepcopy(v).requires_grad_(False) for k, v in self.nets.items()}

    def build_training(self) -> None:
        c = self.config
        lrs = {"avoid": c.lr_avoid, "acquire": c.lr_acquire, "packed": c.lr_packed}
        self.opts = {k: adam(v.parameters(), lrs[k]) for k, v in self.nets.items()}
        d = self.in_dim
        fields = {"x": ((d,), np.float32), "x2": ((d,), np.float32), "a": ((), np.int64),
                  **({"x_packed": ((d + 2,), np.float32)} if c.packed_sees_avoid else {}),
                  "choice": ((), np.int64), "r_avoid": ((), np.float32), "r_acquire": ((), np.float32),
                  "done": ((), np.float32), "ended": ((), np.bool_), "reached": ((), np.float32),
                  "lag_fail": ((), np.bool_), "lag_d0": ((), np.float64),
                  "lag_d1": ((), np.float64), "lag_frames": ((), np.int64)}
        for k, net in self.nets.items():
            fields[f"s_{k}"] = ((2 * net.layers, net.hidden), np.float32)
        if c.avoid_critic != "td":
            fields["y_avoid"] = ((NUM_HEADINGS,), np.float32)        # the Avoid Network's dense labels
        # with avoid_prioritized the priorities are the Avoid Network's; the other two sample uniformly
        self.replay = (PrioritizedReplay(c.buffer_size, fields, alpha=c.avoid_priority_alpha, eps=1e-3)
                       if c.avoid_prioritized else Replay(c.buffer_size, fields))
        self.vec_steps = 0
        self.n_envs = 0
        # per-env training bookkeeping (allocated on the first step)
        self.lag_slots = np.zeros((max(c.tau - 1, 0), 0), dtype=np.int64)  # slots whose window is open, newest first
        self.d_prev = np.zeros(0)          # distance to the target before the coming frame
        self.ep_packed = np.zeros(0)       # lagging rewards of the running episode
        self.ep_avoid = np.zeros(0, dtype=np.int64)
        self.ep_frames = np.zeros(0, dtype=np.int64)
        self.teacher = self.make_tracker() if c.avoid_critic == "track" else None   # training only
        self.teacher_state = None

    # ------------------------------------------------------------------------------- acting
    def blank_state(self, n: int) -> dict[str, np.ndarray]:
        st = {f"s_{k}": net.zero_state(n).numpy() for k, net in self.nets.items()}
        if self.config.sensor_delta:
            st["prev_range"] = np.full((n, self.spec.num_sectors), np.nan, dtype=np.float32)   # NaN: episode start
        if self.config.history:
            k = self.config.history
            st["hist_range"] = np.full((n, k, self.spec.num_sectors), np.nan, dtype=np.float32)   # newest first
            st["hist_act"] = np.full((n, k), -1, dtype=np.int64)                                 # -1: none yet
        if self.config.tracker_input:
            st.update(self.front.initial_state(n))
        return st

    def preprocess(self, obs: np.ndarray, state: dict) -> tuple[np.ndarray, np.ndarray]:
        """The base input (N, 18), plus with ``sensor_delta`` the readings' change since the last frame (N, 34)."""
        x, offset = super().preprocess(obs, state)
        c, ns = self.config, self.spec.num_sectors
        now = x[:, :ns]
        parts = [x]
        if c.sensor_delta:
            prev = state["prev_range"]
            parts.append(np.where(np.isnan(prev), 0.0, now - prev).astype(np.float32))
        if c.history:
            past = state["hist_range"].copy()                               # (N, K, S); NaN before the start
            for k in range(c.history):                                      # the episode's first frame stands in
                older = now if k == 0 else past[:, k - 1]
                past[:, k] = np.where(np.isnan(past[:, k]), older, past[:, k])
            acts = state["hist_act"]
            onehot = np.zeros((len(x), c.history, NUM_HEADINGS), dtype=np.float32)
            ii, kk = np.nonzero(acts >= 0)
            onehot[ii, kk, acts[ii, kk]] = 1.0
            parts += [past.reshape(len(x), -1), onehot.reshape(len(x), -1)]
        if c.tracker_input:      # the front end takes in this frame (on a copy of the carried tracks)
            clear, self._front_after = self.front_pass(self.front, obs, state)
            parts.append((np.clip(clear, -c.safety_clip, c.safety_clip) / c.safety_clip).astype(np.float32))
        if len(parts) == 1:
            return x, offset
        return np.concatenate(parts, axis=1).astype(np.float32), offset

    def q_values(self, x: np.ndarray, state: dict) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray]]:
        """Q of each network for inputs x and their states, and the next states. With ``fusion = "verdict"`` the
        Packed Network chooses nothing and is not flown (no "packed" Q; its state stays as it started), as in the
        exported graph."""
        xt = torch.from_numpy(x)
        qs, nxt = {}, {}
        for k, net in self.nets.items():
            if k == "packed" and self.config.fusion == "verdict":
                nxt["s_packed"] = state["s_packed"]
                continue
            if k == "packed" and self.config.packed_sees_avoid:
                xt_p = torch.from_numpy(self.packed_input(x, qs["avoid"], qs["acquire"]))
                q, s2 = net.step(xt_p, torch.from_numpy(state[f"s_{k}"]))
            else:
                q, s2 = net.step(xt, torch.from_numpy(state[f"s_{k}"]))
            qs[k] = q
            nxt[f"s_{k}"] = s2.numpy()
        return qs, nxt

    @staticmethod
    def packed_input(x: np.ndarray, q_avoid: torch.Tensor, q_acquire: torch.Tensor) -> np.ndarray:
        """The Packed Network's input with ``packed_sees_avoid``: x, then tanh of the Avoid Network's output at
        the Acquire Network's heading (its verdict on what acquiring would fly) and tanh of its best output."""
        at = q_avoid.gather(1, q_acquire.argmax(dim=1, keepdim=True))[:, 0]
        extra = torch.stack([torch.tanh(at), torch.tanh(q_avoid.max(dim=1).values)], dim=1)
        return np.concatenate([x, extra.detach().numpy().astype(np.float32)], axis=1)

    def policy_step(self, obs: np.ndarray, state: dict, eps: float):
        x, offset = self.preprocess(obs, state)
        n = len(x)
        qs, nxt = self.q_values(x, state)
        acquire = qs["acquire"].argmax(dim=1).numpy()
        safety = qs["avoid"].numpy()
        if self.config.tracker_veto:
            safety = self.veto(safety, x[:, -NUM_HEADINGS:])
        avoid = (qs["avoid"].argmax(dim=1).numpy() if self.config.avoid_critic == "td"
                 else self.safe_heading(safety, acquire))
        if self.config.fusion == "verdict":     # acquire unless the Avoid Network finds that heading unsafe
            choice = np.where(safety[np.arange(n), acquire] > 0.0, ACQUIRE, AVOID).astype(np.int64)
        else:
            choice = qs["packed"].argmax(dim=1).numpy()
            if self.config.explore_choice:
                coin = self.explore_mask(n, eps)
                if coin.any():
                    choice[coin] = self.rng.integers(0, 2, size=int(coin.sum()))
        if self.force_choice is not None:
            choice = np.full(n, int(self.force_choice), dtype=choice.dtype)
        a = np.where(choice == AVOID, avoid, acquire)
        coin = self.explore_mask(n, eps)
        if coin.any():
            a[coin] = self.rng.integers(0, self.spec.n_actions, size=int(coin.sum()))
        rec = {"x": x, "choice": choice}
        if self.config.packed_sees_avoid:
            rec["x_packed"] = self.packed_input(x, qs["avoid"], qs["acquire"])
        rec.update({k: state[k] for k in nxt})
        nxt["memory"] = self.remember(offset, a)
        if self.config.sensor_delta:
            nxt["prev_range"] = np.ascontiguousarray(x[:, :self.spec.num_sectors])
        if self.config.history:
            nxt["hist_range"] = np.concatenate([x[:, None, :self.spec.num_sectors], state["hist_range"][:, :-1]], 1)
            nxt["hist_act"] = np.concatenate([a[:, None].astype(np.int64), state["hist_act"][:, :-1]], 1)
        if self.config.tracker_input:
            nxt.update(self.front.predict(self._front_after, a))
        return a, nxt, rec

    @staticmethod
    def veto(safety_nk: np.ndarray, clear_nk: np.ndarray) -> np.ndarray:
        """``tracker_veto``: headings whose front-end clearance (scaled, the input's last 16) is <= 0 become
        unsafe (< 0), ranked by that clearance; the others keep the Avoid Network's safety (N, 16)."""
        blocked = np.minimum(safety_nk, 0.0) + (np.minimum(clear_nk, 0.0) - 1e-3)
        return np.where(clear_nk > 0.0, safety_nk, blocked)

    @staticmethod
    def safe_heading(safety_nk: np.ndarray, wanted_n: np.ndarray) -> np.ndarray:
        """Per row, the heading nearest ``wanted`` among those with safety > 0 (ties: the lower index), else the
        safest (N,)."""
        k = safety_nk.shape[1]
        ks = np.arange(k)
        steps = np.abs(ks[None, :] - np.asarray(wanted_n)[:, None]) % k
        steps = np.minimum(steps, k - steps)
        safe = safety_nk > 0.0
        # two argmins, not one over a "1e6 - safety" score: in float32 that ties every heading within 1/16 of the safest
        return np.where(safe.any(axis=1), np.where(safe, steps, k).argmin(axis=1), safety_nk.argmax(axis=1))

    def label(self, rec: dict, obs: np.ndarray, actions: np.ndarray, env) -> None:
        """Training only: put the Avoid Network's dense labels of this frame into ``rec`` (before env.step)."""
        c = self.config
        if c.avoid_critic == "truth":
            from uavnav.sim.lookahead import heading_clear

            base = env.unwrapped if hasattr(env, "unwrapped") else env
            # a swarm env's rows: the other UAVs are bodies holding the headings chosen this frame
            world = base.label_world(actions) if hasattr(base, "label_world") else base.world
            rec["y_avoid"] = heading_clear(world, c.safety_horizon).astype(np.float32)
        elif c.avoid_critic == "track":
            n = len(obs)
            if self.teacher_state is None or len(self.teacher_state["trk_pos"]) != n:
                self.teacher_state = self.teacher.initial_state(n)
            clear, mid = self.teacher.observe(obs, self.teacher_state)
            self.teacher_state = self.teacher.predict(mid, actions)
            rec["y_avoid"] = (np.clip(clear, -c.safety_clip, c.safety_clip) / c.safety_clip).astype(np.float32)

    # ----------------------------------------------------------------------------- learning
    def lag_reward(self, fail: np.ndarray, d0: np.ndarray, d1: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """The Packed Network's lagging reward of finished windows (see the module docstring)."""
        c = self.config
        with np.errstate(invalid="ignore", divide="ignore"):
            progress = (d0 - d1) / (np.maximum(frames, 1) * self.spec.uav_speed)
        progress = np.clip(np.nan_to_num(progress, nan=0.0), -1.0, 1.0)
        return np.where(fail, -c.failure_punishment, c.zeta * progress).astype(np.float32)

    def avoid_reward(self, info: dict) -> np.ndarray:
        """The Avoid Network's reward before offset and scale: the env's, or with obstacle-only closeness."""
        r = np.asarray(info["reward_avoid"], dtype=np.float64)
        if self.config.avoid_proximity == "sensors":
            return r
        s = self.spec

        def closeness(d: np.ndarray) -> np.ndarray:
            return s.alpha * (1.0 - np.minimum(np.asarray(d, dtype=np.float64) / s.sensor_range, 1.0)) ** s.beta

        return r + closeness(info["d_min"]) - closeness(info["d_obstacle"])

    def _alloc(self, n: int) -> None:
        c = self.config
        need = (max(c.tau, c.avoid_n_step) + 1) * n
        if self.config.buffer_size < need:
            raise ValueError(f"buffer_size={c.buffer_size} is too small for {n} envs "
                             f"(needs >= (max(tau, avoid_n_step) + 1) * num_envs = {need})")
        self.n_envs = n
        self.lag_slots = np.full((max(c.tau - 1, 0), n), -1, dtype=np.int64)
        self.d_prev = np.full(n, np.nan)
        self.ep_packed = np.zeros(n)
        self.ep_avoid = np.zeros(n, dtype=np.int64)
        self.ep_frames = np.zeros(n, dtype=np.int64)

    def on_reset(self, obs: np.ndarray, mask: np.ndarray) -> None:
        if self.n_envs != len(mask):
            self._alloc(len(mask))
        ts = self.teacher_state
        if self.teacher is not None and ts is not None and len(ts["trk_pos"]) == len(mask):
            self.teacher_state = self.teacher.reset(self.teacher_state, mask)
        dist = target_distance_of(obs)      # the second-last column, whatever num_sectors is
        d = np.where(dist >= 0, dist.astype(np.float64) * self.spec.diagonal, np.nan)
        self.d_prev = np.where(mask, d, self.d_prev)

    def observe(self, rec, actions, reward, next_obs, terminated, truncated, info, state) -> None:
        c, n = self.config, len(actions)
        if self.n_envs != n:
            self._alloc(n)
        fail = np.asarray(info["collision"], dtype=bool) | np.asarray(info["out_of_bounds"], dtype=bool)
        d_now = np.asarray(info["d_target"], dtype=np.float64)
        ended = terminated | truncated
        slots = self.replay.add({
            "x": rec["x"], "x2": self.next_input(next_obs, state), "a": actions, "choice": rec["choice"],
            "r_avoid": ((self.avoid_reward(info) + c.avoid_reward_offset) * c.avoid_reward_scale
                        ).astype(np.float32),
            "r_acquire": (np.asarray(info["reward_acquire"]) * c.reward_scale).astype(np.float32),
            "done": terminated.astype(np.float32), "ended": ended, "lag_fail": fail,
            "reached": np.asarray(info["reached"], dtype=np.float32), "lag_d0": self.d_prev.copy(),
            "lag_d1": d_now, "lag_frames": np.ones(n, dtype=np.int64),
            **{k: rec[k] for k in ("s_avoid", "s_acquire", "s_packed", "y_avoid", "x_packed") if k in rec}})
        data = self.replay.data
        for k in range(len(self.lag_slots)):      # this frame also belongs to the open windows
            s = self.lag_slots[k]
            ok = s >= 0
            data["lag_fail"][s[ok]] |= fail[ok]
            data["lag_d1"][s[ok]] = d_now[ok]
            data["lag_frames"][s[ok]] += 1
        # windows that close now: the oldest open one (its tau-th frame), and all of an ended episode
        closing = [self.lag_slots[-1]] if len(self.lag_slots) else [slots]
        if len(self.lag_slots):
            self.lag_slots = np.concatenate([slots[None], self.lag_slots[:-1]], axis=0)
            if ended.any():
                closing += [np.where(ended, s, -1) for s in self.lag_slots]
                self.lag_slots[:, ended] = -1
        for s in closing:
            ok = s >= 0
            if ok.any():
                r = self.lag_reward(data["lag_fail"][s[ok]], data["lag_d0"][s[ok]], data["lag_d1"][s[ok]],
                                    data["lag_frames"][s[ok]])
                self.ep_packed[ok] += r
        self.ep_avoid += rec["choice"] == AVOID
        self.ep_frames += 1
        self.d_prev = d_now
        self.env_steps += n

    def plan_update(self, ended: np.ndarray) -> list[Step] | None:
        c = self.config
        self.vec_steps += 1
        skip = max(c.tau - 1, 0) * self.n_envs
        if (len(self.replay) < max(c.learning_starts, c.batch_size + skip) or self.vec_steps % c.train_every):
            return None
        weights = None
        if c.avoid_prioritized:
            slots, weights = self.replay.sample(c.batch_size, c.avoid_priority_beta, self.rng)
        else:
            slots = self.replay.sample_uniform(c.batch_size, self.rng)
        b = self.replay.get(slots)
        prio = slots if c.avoid_prioritized else None
        td = "td_step" if prio is None else "td_errors"        # td_errors hands back |TD errors| for the priorities
        if c.avoid_critic != "td" and c.avoid_unroll > 0:
            plan = [Step("safety_unroll_step", {"seq": self.sequences(target=False)})]
        elif c.avoid_critic != "td":
            plan = [Step("safety_step", {"b": b})]
        elif c.avoid_unroll > 0:
            plan = [Step("unroll_step", {"seq": self.sequences(target=True)})]
        elif c.avoid_n_step == 1:
            plan = [Step(td, dict(name="avoid", b=b, a=b["a"], r=b["r_avoid"], gamma=c.avoid_gamma,
                                  done=self.avoid_done(b), weights=weights), slots=prio)]
        else:
            r_n, last, disc = self.n_step_returns(slots)
            plan = [Step(td, dict(name="avoid", b=b, a=b["a"], r=r_n, gamma=disc, done=self.avoid_done(last),
                                  last=last, weights=weights), slots=prio)]
        if c.avoid_prioritized:      # the Acquire Network keeps its own uniform batch
            b = self.replay.get(self.replay.sample_uniform(c.batch_size, self.rng))
        plan.append(Step("td_step", dict(name="acquire", b=b, a=b["a"], r=b["r_acquire"], gamma=c.acquire_gamma),
                         counts=0))
        if c.fusion == "packed":      # with "verdict" the Packed Network chooses nothing and is not trained
            bp = self.replay.get(self.replay.sample_uniform(c.batch_size, self.rng, exclude_newest=skip))
            r_p = self.lag_reward(bp["lag_fail"], bp["lag_d0"], bp["lag_d1"], bp["lag_frames"])
            plan.append(Step("td_step", dict(name="packed", b=bp, a=bp["choice"], r=r_p, gamma=c.packed_gamma),
                             counts=0))
        return plan

    def sequence_slots(self, starts: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
        """(slots (B, L), valid (B, L)): each start's env's next frames, cut after an episode end or the present."""
        n, cap = self.n_envs, self.replay.capacity
        newer = (self.replay.ptr - 1 - starts) % cap
        k = np.arange(length)
        slots = (starts[:, None] + k[None, :] * n) % cap
        ended = self.replay.data["ended"][slots]
        before_end = np.concatenate([np.zeros((len(starts), 1), bool), np.cumsum(ended, axis=1)[:, :-1] > 0], 1)
        valid = (k[None, :] * n <= newer[:, None]) & ~before_end
        return slots, valid

    def sequences(self, target: bool) -> dict[str, np.ndarray]:
        """``avoid_sequences`` random starts' sequences of up to ``avoid_unroll`` frames of one env (numpy): inputs x
        (B, L, in), the first frame's stored state s, the labels, and where ``target`` the TD step's next inputs,
        actions, rewards and bootstrap mask; ``valid`` (B, L) cuts a sequence after an episode end."""
        c = self.config
        starts = self.replay.sample_uniform(c.avoid_sequences, self.rng)
        slots, valid = self.sequence_slots(starts, c.avoid_unroll)
        d = self.replay.data
        seq = {"x": d["x"][slots], "s": d["s_avoid"][starts], "valid": valid}
        if target:
            flat = {"done": d["done"][slots].reshape(-1), "reached": d["reached"][slots].reshape(-1)}
            seq.update(x2=d["x2"][slots], a=d["a"][slots], r=d["r_avoid"][slots],
                       done=np.ascontiguousarray(self.avoid_done(flat), dtype=np.float32).reshape(slots.shape))
        else:
            seq["y"] = d["y_avoid"][slots]
        return seq

    def unroll_step(self, seq: dict[str, np.ndarray] | None = None) -> dict[str, float]:
        """One Avoid update on sequences unrolled from their first frame's stored state, gradients through time.

        For each of ``avoid_sequences`` random starts (``seq``: :meth:`sequences`, sampled now when None), up to
        ``avoid_unroll`` frames of the same env:
            Q_k, s_{k+1} = Q_eval(x_k | s_k)   from s_0 = the stored state (BPTT through the whole sequence)
            y_k = r_k + gamma * (1 - done_k) * max_a Q_target(x'_k | s^T_{k+1})
        with s^T the target network unrolled over the same frames from the same stored state; the loss is
        the mean Huber over the valid frames (a sequence stops after an episode end).
        """
        c = self.config
        seq = self.sequences(target=True) if seq is None else seq
        net, target = self.nets["avoid"], self.targets["avoid"]
        x, x2 = torch.from_numpy(seq["x"]), torch.from_numpy(seq["x2"])              # (B, L, in)
        s = torch.from_numpy(seq["s"])
        s_t = s.clone()
        qs, q2s = [], []
        for k in range(x.shape[1]):
            q, s = net.step(x[:, k], s)
            qs.append(q)
            with torch.no_grad():
                _, s_t = target.step(x[:, k], s_t)
                q2s.append(target.step(x2[:, k], s_t)[0].max(dim=1).values)
        q_all = torch.stack(qs, dim=1)                                   # (B, L, 16)
        q_a = q_all.gather(2, torch.from_numpy(seq["a"])[..., None])[..., 0]
        done = torch.from_numpy(seq["done"])
        y = torch.from_numpy(seq["r"]) + c.avoid_gamma * (1.0 - done) * torch.stack(q2s, dim=1)
        m = torch.from_numpy(seq["valid"])
        stats, _ = self.descend("avoid", q_a[m], y[m])
        stats["avoid/frames"] = float(m.sum())
        return stats

    def safety_unroll_step(self, seq: dict[str, np.ndarray] | None = None) -> dict[str, float]:
        """One supervised Avoid step on sequences of up to ``avoid_unroll`` frames of one env (``seq``:
        :meth:`sequences`, sampled now when None), unrolled from the first frame's stored state with gradients
        through time (the LSTM is taught to remember)."""
        seq = self.sequences(target=False) if seq is None else seq
        net = self.nets["avoid"]
        x = torch.from_numpy(seq["x"])                                   # (B, L, in)
        s = torch.from_numpy(seq["s"])
        outs = []
        for k in range(x.shape[1]):
            q, s = net.step(x[:, k], s)
            outs.append(q)
        m = torch.from_numpy(seq["valid"])
        stats = self.safety_loss_step(torch.stack(outs, dim=1)[m], torch.from_numpy(seq["y"])[m])
        stats["avoid/frames"] = float(m.sum())
        return stats

    def safety_step(self, b: dict[str, np.ndarray]) -> dict[str, float]:
        """One supervised Avoid step on the dense labels, one LSTM step from each stored state."""
        out, _ = self.nets["avoid"].step(torch.from_numpy(b["x"]), torch.from_numpy(b["s_avoid"]))
        rows = None
        if self.config.boxed_weight != 1.0:    # frames the front end finds boxed in (its clearances: the last 16)
            boxed = (b["x"][:, -NUM_HEADINGS:] <= 0.0).all(axis=1)
            rows = torch.from_numpy(np.where(boxed, self.config.boxed_weight, 1.0).astype(np.float32))[:, None]
        return self.safety_loss_step(out, torch.from_numpy(b["y_avoid"]), rows)

    def safety_loss_step(self, out: torch.Tensor, y: torch.Tensor,
                         rows: torch.Tensor | None = None) -> dict[str, float]:
        """The dense critic's loss on outputs (B, 16) and labels (B, 16) (``rows``: (B, 1) frame weights of
        the "truth" critic), one gradient step; its stats."""
        c = self.config
        if c.avoid_critic == "truth":
            w = 1.0 + (c.safety_unsafe_weight - 1.0) * (1.0 - y)
            if rows is not None:
                w = w * rows
            loss = torch.nn.functional.binary_cross_entropy_with_logits(out, y, weight=w)
        else:
            loss = torch.nn.functional.smooth_l1_loss(out, y, beta=0.1)
        self.gradient_step("avoid", loss)
        safe_true, safe_pred = y > (0.5 if c.avoid_critic == "truth" else 0.0), out.detach() > 0.0
        unsafe = ~safe_true
        return {"avoid/loss": float(loss.detach()),
                "avoid/unsafe_recall": float((~safe_pred & unsafe).sum() / unsafe.sum().clamp(min=1)),
                "avoid/false_alarm": float((~safe_pred & safe_true).sum() / safe_true.sum().clamp(min=1))}

    def gradient_step(self, name: str, loss: torch.Tensor) -> None:
        """Adam step of network ``name`` on ``loss`` (gradient-norm clip), then its target's soft update."""
        c = self.config
        net, target, opt = self.nets[name], self.targets[name], self.opts[name]
        optimise(opt, loss, net.parameters(), c.grad_clip_norm)
        soft_update(target, net, c.soft_update_keep)

    def descend(self, name: str, q: torch.Tensor, y: torch.Tensor,
                weights: np.ndarray | None = None) -> tuple[dict[str, float], torch.Tensor]:
        """One clipped-loss gradient step of network ``name`` on Q and targets y; (stats, |TD errors|)."""
        c = self.config
        loss, err = td_loss(q, y, c.huber_delta, None if weights is None else torch.from_numpy(weights))
        self.gradient_step(name, loss)
        ae = err.abs()
        return ({f"{name}/td_abs": float(ae.mean()), f"{name}/clip_rate": float((ae > c.huber_delta).float().mean()),
                 f"{name}/q_mean": float(q.detach().mean())}, ae)

    def avoid_done(self, b: dict[str, np.ndarray]) -> np.ndarray:
        """Where the Avoid Network does not bootstrap: terminations, except reaching the target (by default)."""
        if self.config.avoid_continuing:
            return np.zeros_like(b["done"])
        return b["done"] * (1.0 - b["reached"]) if self.config.avoid_bootstrap_at_target else b["done"]

    def n_step_returns(self, slots: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """(n-step avoid returns (B,), fields of each window's last transition, gamma^frames (B,)).

        A vector step writes its N transitions to N consecutive slots, so an env's next transition
        sits N slots on; a window stops early where its episode ended (terminated or truncated) and
        where the next frame has not happened yet (the newest transitions get shorter windows).
        """
        g = self.config.avoid_gamma
        seq, valid = self.sequence_slots(slots, self.config.avoid_n_step)           # (B, n) each
        powers = g ** np.arange(seq.shape[1])
        ret = (valid * powers * self.replay.data["r_avoid"][seq]).sum(axis=1)
        frames = valid.sum(axis=1)                                                   # >= 1: the first is valid
        last = seq[np.arange(len(slots)), frames - 1]
        disc = g ** frames
        return ret.astype(np.float32), self.replay.get(last), disc.astype(np.float32)

    def td_step(self, name: str, b: dict[str, np.ndarray], a: np.ndarray, r: np.ndarray,
                gamma: float | np.ndarray | None = None, done: np.ndarray | None = None,
                last: dict[str, np.ndarray] | None = None, weights: np.ndarray | None = None,
                slots: np.ndarray | None = None) -> dict[str, float]:
        """:meth:`td_errors`' step and its scalars; ``slots``: where to write the new priorities |TD error|."""
        stats, ae = self.td_errors(name, b, a, r, gamma, done, last, weights)
        if slots is not None:
            self.replay.update_priorities(slots, ae)
        return stats

    def td_errors(self, name: str, b: dict[str, np.ndarray], a: np.ndarray, r: np.ndarray,
                  gamma: float | np.ndarray | None = None, done: np.ndarray | None = None,
                  last: dict[str, np.ndarray] | None = None,
                  weights: np.ndarray | None = None) -> tuple[dict[str, float], np.ndarray]:
        """One stored-state gradient step of network ``name`` on batch ``b`` with actions a and rewards r;
        (scalars, |TD errors| (B,)).

        ``last`` (n-step): the transitions to bootstrap after, one LSTM step from their stored state;
        ``gamma`` is then the per-sample discount of that bootstrap. ``weights``: IS weights inside the
        Huber loss.
        """
        c = self.config
        gamma = c.gamma if gamma is None else gamma
        x, s = self._inputs(name, b)
        q_all, s_next = self.nets[name].step(x, s)
        q = q_all.gather(1, torch.from_numpy(a)[:, None])[:, 0]
        with torch.no_grad():
            given = None if self.values_from is None else self.values_from()
            q2 = self.bootstrap(name, b, last, s_next.detach()) if given is None else torch.from_numpy(given)
            d = torch.from_numpy(b["done"] if done is None else np.ascontiguousarray(done, dtype=np.float32))
            gm = torch.from_numpy(np.asarray(gamma, dtype=np.float32)) if isinstance(gamma, np.ndarray) else gamma
            y = torch.from_numpy(r) + gm * (1.0 - d) * q2
        stats, ae = self.descend(name, q, y, weights)
        return stats, ae.numpy()

    def _inputs(self, name: str, b: dict[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        """(x, stored state) of network ``name`` for batch ``b``."""
        x = torch.from_numpy(b["x_packed"] if name == "packed" and "x_packed" in b else b["x"])
        return x, torch.from_numpy(b[f"s_{name}"])

    @torch.no_grad()
    def bootstrap(self, name: str, b: dict[str, np.ndarray], last: dict[str, np.ndarray] | None = None,
                  s_next: torch.Tensor | None = None) -> torch.Tensor:
        """max_a Q_target(x' | s') of each row of a TD step (:meth:`td_errors`): s' is the eval network's state
        after the row's frame (``s_next`` where the step has it), or after ``last``'s frame (n-step)."""
        net, target = self.nets[name], self.targets[name]
        if last is None:
            x, s = self._inputs(name, b)
            x2 = torch.from_numpy(b["x2"])
            s2 = net.next_state(x, s) if s_next is None else s_next
            if x2.shape[1] != x.shape[1]:       # packed_sees_avoid (packed_gamma = 0: the bootstrap is void)
                x2 = torch.nn.functional.pad(x2, (0, x.shape[1] - x2.shape[1]))
        else:
            x2 = torch.from_numpy(last["x2"])
            s2 = net.next_state(torch.from_numpy(last["x"]), torch.from_numpy(last[f"s_{name}"]))
        return target.step(x2, s2)[0].max(dim=1).values

    def target_values(self, plan: list[Step]) -> list[np.ndarray]:
        """The bootstrap values of the plan's TD steps (:meth:`bootstrap`), computed here while the learner
        process takes the steps before them and their forward passes."""
        names = [st.args["name"] for st in plan if st.method in _TD_STEPS]
        if len(set(names)) != len(names):
            raise ValueError(f"LayeredRQNAgent.target_values takes plans with one TD step per network, got {names}: "
                             "a network's second step bootstraps from the target its first one changed")
        return [self.bootstrap(st.args["name"], st.args["b"], st.args.get("last")).numpy()
                for st in plan if st.method in _TD_STEPS]

    def follow_update(self, plan: list[Step]) -> None:
        """The learner's soft updates of the targets of the plan's TD steps (what :meth:`target_values` reads),
        redone here on the same weights."""
        for st in plan:
            if st.method in _TD_STEPS:
                name = st.args["name"]
                soft_update(self.targets[name], self.nets[name], self.config.soft_update_keep)

    def episode_stats(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        frames = np.maximum(self.ep_frames[idx], 1)
        avoid = self.ep_avoid[idx] / frames
        out = {"reward_packed": self.ep_packed[idx].copy(), "chose_avoid": avoid, "chose_acquire": 1.0 - avoid}
        self.ep_packed[idx] = 0.0
        self.ep_avoid[idx] = 0
        self.ep_frames[idx] = 0
        return out

    # -------------------------------------------------------------------------- checkpoints
    def networks(self):
        return dict(self.nets)

    def training_networks(self):
        return {f"{k}_target": v for k, v in self.targets.items()}

    def optimizers(self):
        return {f"opt_{k}": v for k, v in self.opts.items()}

    def replay_state(self):
        arrays, meta = self.replay.state_dict()
        arrays.update({"lag.slots": self.lag_slots, "lag.d_prev": self.d_prev, "ep.packed": self.ep_packed,
                       "ep.avoid": self.ep_avoid, "ep.frames": self.ep_frames})
        if self.teacher is not None and self.teacher_state is not None:     # the track teacher's tracks
            arrays.update({f"teacher.{k}": v for k, v in self.teacher_state.items()})
        return arrays, dict(meta, vec_steps=self.vec_steps, n_envs=self.n_envs)

    def load_replay_state(self, arrays, meta) -> None:
        self.replay.load_state_dict({k: v for k, v in arrays.items() if k.startswith("replay.")}, meta)
        self.vec_steps, self.n_envs = int(meta["vec_steps"]), int(meta["n_envs"])
        self.lag_slots = np.array(arrays["lag.slots"], dtype=np.int64).reshape(max(self.config.tau - 1, 0), -1)
        self.d_prev = np.array(arrays["lag.d_prev"], dtype=np.float64)
        self.ep_packed = np.array(arrays["ep.packed"], dtype=np.float64)
        self.ep_avoid = np.array(arrays["ep.avoid"], dtype=np.int64)
        if self.teacher is not None and "teacher.trk_pos" in arrays:
            self.teacher_state = {k[len("teacher."):]: np.array(v) for k, v in arrays.items()
                                  if k.startswith("teacher.")}
        self.ep_frames = np.array(arrays["ep.frames"], dtype=np.int64)
