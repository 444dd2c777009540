"""What every agent shares: the Policy protocol, exploration, counters, save and load.

An agent is driven in two ways.

Evaluation (the Policy protocol of ``planners/base.py``)::

    state = agent.initial_state(n)
    state = agent.reset_state(state, mask_n)             # zero hidden state where an episode starts
    actions_n, state = agent.act(obs, state)              # (N, num_sectors + 2); a single obs -> python int

Training (``train.py``), every vector-env step::

    plan = agent.plan_update(ended_before)                       # the last step's gradient steps, if due
    learner.submit(plan)                                         # they run now (learner process) or at collect
    actions, state, rec = agent.policy_step(obs, state, eps)     # batched inference, exploration
    agent.label(rec, obs, actions, env)                          # dense labels from the world (Layered-RQN option)
    ... env.step(actions) ...
    agent.observe(rec, actions, reward, next_obs, terminated, truncated, info, state)   # replay
    agent.on_reset(obs_after_reset, ended)                       # envs that start a new episode
    stats = learner.collect()                                    # finish_update: priorities, counters, scalars

``agent.update(ended)`` does all three parts of an update here and now; they are apart so that the gradient steps
can run beside the loop (:mod:`uavnav.agents.learner`):
``plan_update`` samples the batches from replay (numpy only, this process), ``run_update`` takes the gradient
steps (torch only: it reads nothing but the plan and the networks), ``finish_update`` writes what they return
back (priorities, counters) and gives the scalars.

The acting state is a dict of numpy arrays with one row per env: the dead-reckoned target offset
(``memory``), and per algorithm the LSTM state(s) or the frame stack. ``reset_state`` puts rows back
to their episode-start value, so nothing leaks from one episode into the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents import checkpoint as ckpt
from uavnav.agents import config as C
from uavnav.agents.features import EnvSpec, check_obs_width, fly, network_input
from uavnav.sim.sensors import NUM_SECTORS


@dataclass
class Step:
    """One planned gradient step: ``agent.<method>(**args)`` on batches sampled from replay."""

    method: str
    """The agent's method that takes the step (torch only); it returns scalars, or (scalars, |TD errors|)."""
    args: dict[str, Any]
    """Its keyword arguments: numpy arrays and numbers."""
    slots: np.ndarray | None = None
    """Replay slots whose priorities become the step's |TD errors| (prioritized replay), or None."""
    counts: int = 1
    """What the step adds to ``Agent.updates``."""
    stats: dict[str, float] = field(default_factory=dict)
    """Scalars known when planned (e.g. the IS exponent), logged with the step's own."""


class Agent:
    """Base class: see the module docstring. Subclasses set ``algo`` and implement the hooks."""

    algo = "base"
    uses_ground_truth = False
    extra_columns: tuple[str, ...] = ()
    """Per-episode metrics.csv columns this algorithm adds (see ``episode_stats``)."""
    reuse_front_pass = True
    """Reuse ``observe``'s front-end pass over the next frame (``next_input``) in the next ``policy_step``,
    for the rows whose observation and tracks did not change (an exact cache: False computes it again)."""
    _front_cache: dict | None = None
    _caching_front = False
    shared_echoes: Any = None
    """Other UAVs' echoes for the rows of the next front pass (``.points`` / ``["points"]`` (N, M, 2), ``spread``,
    ``valid`` (N, M)), or None (no sharing): set by the training loop from a swarm env, and by :meth:`act` from its
    ``shared=``; the ``track`` front end fuses them (:meth:`front_pass`)."""

    def __init__(self, spec: EnvSpec, config: C.CommonConfig, seed: int = 0, training: bool = True) -> None:
        import torch

        self.spec = spec
        self.config = config
        self.name = self.algo
        self.seed = int(seed)
        self.rng = np.random.default_rng([self.seed, 7919])
        self.episodes = 0
        """Finished training episodes (drives epsilon and other schedules)."""
        self.env_steps = 0
        """Training frames collected (summed over envs)."""
        self.updates = 0
        """Gradient steps taken."""
        self.values_from: Any = None
        """In a learner process: a callable giving the next array of :meth:`target_values` (from the loop), or None
        where the loop sent none for the plan (the step then computes its values itself)."""
        self.metadata: dict[str, Any] = {"algo": self.algo, "scenario": spec.scenario, "seed": self.seed,
                                         "episodes": 0}
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.build()
        self._training_ready = False
        if training:
            self.ensure_training()

    def ensure_training(self) -> None:
        """Create optimizers and replay if not yet there (a loaded agent acts without them: fast to load)."""
        if not self._training_ready:
            self.build_training()
            self._training_ready = True

    # --------------------------------------------------------------------------- to implement
    def build(self) -> None:
        """Create the eval and target networks (called with torch seeded by ``seed``)."""
        raise NotImplementedError

    def build_training(self) -> None:
        """Create optimizers, replay and training counters."""
        raise NotImplementedError

    def blank_state(self, n: int) -> dict[str, np.ndarray]:
        """Acting state of n envs at an episode start (the algorithm's part; memory is added here)."""
        return {}

    def policy_step(self, obs: np.ndarray, state: dict, eps: float) -> tuple[np.ndarray, dict, dict]:
        """(actions (N,), next state, record for ``observe``) for a batch of raw observations."""
        raise NotImplementedError

    def observe(self, rec: dict, actions: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
                terminated: np.ndarray, truncated: np.ndarray, info: dict, state: dict) -> None:
        """Store the step's transitions (``next_obs``: the true next observation, final obs where ended)."""
        raise NotImplementedError

    def on_reset(self, obs: np.ndarray, mask: np.ndarray) -> None:
        """Envs where ``mask`` is True start a new episode with first observation ``obs[mask]``."""

    def label(self, rec: dict, obs: np.ndarray, actions: np.ndarray, env: Any) -> None:
        """Training only, before ``env.step(actions)``: add dense labels of this frame to ``rec`` (default none)."""

    def plan_update(self, ended: np.ndarray) -> list[Step] | None:
        """The gradient steps due after a vector step whose envs ``ended``, their batches sampled from replay
        (numpy only), or None when none is due."""
        raise NotImplementedError

    def run_update(self, plan: list[Step]) -> list[tuple[dict[str, float], np.ndarray | None]]:
        """Take the planned gradient steps in order: (scalars, |TD errors| or None) of each. Torch only: reads
        nothing but the plan and the networks, so it may run in a learner process."""
        out = []
        for step in plan:
            res = getattr(self, step.method)(**step.args)
            out.append(res if isinstance(res, tuple) else (res, None))
        return out

    def finish_update(self, plan: list[Step], results: list[tuple[dict[str, float], np.ndarray | None]]
                      ) -> dict[str, float]:
        """Write the steps' results back (priorities at their slots, the update counter); their scalars."""
        stats: dict[str, float] = {}
        for step, (st, td_abs) in zip(plan, results):
            if step.slots is not None:
                self.replay.update_priorities(step.slots, td_abs)
            self.updates += step.counts
            stats.update(st)
            stats.update(step.stats)
        return stats

    def update(self, ended: np.ndarray) -> dict[str, float] | None:
        """Gradient step(s) if due, here and now; returns scalars for logging, or None."""
        plan = self.plan_update(ended)
        if plan is None:
            return None
        return self.finish_update(plan, self.run_update(plan))

    def trained_networks(self) -> dict[str, Any]:
        """Name -> network the gradient steps change that also acts (a learner process hands these back after
        every update; targets and optimizers only when the run saves)."""
        return self.networks()

    def target_values(self, plan: list[Step]) -> list[np.ndarray] | None:
        """What the training loop's process computes of ``plan`` while a learner process starts its steps (the
        target network's values of the batches' next inputs), one array per step that asks for them; None: the
        learner's steps compute them themselves. A step takes its array through :attr:`values_from` (in the
        learner process; None there, or the call's answer None: the step computes it)."""
        return None

    def follow_update(self, plan: list[Step]) -> None:
        """Beside a learner process, once the trained weights of ``plan``'s update are back: bring what
        :meth:`target_values` reads up to date the way the update did (the targets' soft updates), on the same
        weights."""

    def networks(self) -> dict[str, Any]:
        """Name -> acting (eval) network: what ``weights.safetensors`` holds."""
        raise NotImplementedError

    def training_networks(self) -> dict[str, Any]:
        """Name -> target network."""
        return {}

    def optimizers(self) -> dict[str, Any]:
        """Name -> optimizer."""
        return {}

    def replay_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, json) of the replay and any other per-step training state."""
        return {}, {}

    def load_replay_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """Restore :meth:`replay_state`."""

    def episode_stats(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """Values of ``extra_columns`` for the episodes that just ended in envs ``idx`` (and reset them)."""
        return {}

    # ----------------------------------------------------------------------------- shared logic
    @property
    def epsilon(self) -> float:
        """Exploration probability now: eps_start * (1 - eps_decay)^episodes, floored at eps_final."""
        c = self.config
        return max(c.eps_final, c.eps_start * (1.0 - c.eps_decay) ** self.episodes)

    def initial_state(self, n: int) -> dict[str, np.ndarray]:
        """Acting state of n envs (all at an episode start)."""
        st = {"memory": np.full((n, 2), np.nan)}
        st.update(self.blank_state(n))
        return st

    def reset_state(self, state: dict, mask_n: np.ndarray) -> dict:
        """A copy of ``state`` with the rows where ``mask_n`` is True back at their episode-start value."""
        mask = np.asarray(mask_n, dtype=bool)
        if not mask.any():
            return state
        n = len(mask)
        blank = self.initial_state(n)
        out = {}
        for k, v in state.items():
            v = v.copy()
            v[mask] = blank[k][mask]
            out[k] = v
        return out

    fuse_shared: bool | None = None
    """Whether the front end fuses other UAVs' shared echoes in a swarm: None (default) as the model was trained (with
    ``share_range`` in its metadata), True for any model with the ``track`` front end (``uavnav evaluate
    --fuse-echoes``: a model trained alone flies with echoes), False never."""

    @property
    def uses_shared(self) -> bool:
        """Whether the swarm runners hand this agent other UAVs' shared echoes (``act(..., shared=)``): a model
        with the ``track`` front end (``tracker_input``) trained with shared echoes (``share_range`` in its
        metadata, ``uavnav train --uavs N --share-range R``), or told to (:attr:`fuse_shared`)."""
        if not getattr(self.config, "tracker_input", False):
            return False
        return self.metadata.get("share_range") is not None if self.fuse_shared is None else bool(self.fuse_shared)

    def act(self, obs: np.ndarray, state: dict, explore: bool = False, world: Any = None, shared: Any = None):
        """Policy protocol: batched (N, obs_dim) -> (int64 actions (N,), state); single (obs_dim,) -> (int, state).

        obs_dim = num_sectors + 2 of the scenario the agent was built for (18 = the paper's). ``shared``: other
        UAVs' echoes for these rows (:attr:`shared_echoes`; the swarm runner's, for :attr:`uses_shared` agents).
        """
        import torch

        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if single:
            x = x[None]
        if x.ndim == 2 and x.shape[1] != self.spec.obs_dim:
            check_obs_width(self.spec, x.shape[1], "the observation")      # names num_sectors
        if x.ndim != 2 or x.shape[1] != self.spec.obs_dim:
            raise ValueError(f"obs must have shape ({self.spec.obs_dim},) or (N, {self.spec.obs_dim}), "
                             f"got {np.shape(obs)}")
        n_state = len(state["memory"])
        if n_state != len(x):
            raise ValueError(f"state is for {n_state} envs, obs for {len(x)}")
        kept, self.shared_echoes = self.shared_echoes, shared
        try:
            with torch.inference_mode():
                actions, state, _ = self.policy_step(x, state, self.epsilon if explore else 0.0)
        finally:
            self.shared_echoes = kept
        return (int(actions[0]) if single else actions), state

    def explore_mask(self, n: int, eps: float) -> np.ndarray:
        """An independent epsilon coin per env (never one coin for the whole batch)."""
        if eps <= 0.0:
            return np.zeros(n, dtype=bool)
        return self.rng.random(n) < eps

    def preprocess(self, obs: np.ndarray, state: dict) -> tuple[np.ndarray, np.ndarray]:
        """(network input (N, obs_dim), target offset now (N, 2)) with the target memory applied."""
        return network_input(obs, state["memory"], self.spec, self.config.target_memory)

    def make_tracker(self, **settings: Any):
        """The batched ``track`` front end (:class:`uavnav.planners.tracker.Tracker`) for this agent's geometry, with
        ``tracker_tracks`` tracks a world (32 where the config has none); ``settings``: other ``TrackPlanner``
        settings than its defaults (screens only: the agents use none)."""
        from uavnav.planners.track import TrackPlanner

        sc = self.spec
        settings.setdefault("max_tracks", int(getattr(self.config, "tracker_tracks", 32)))
        planner = TrackPlanner(diagonal=sc.diagonal, uav_speed=sc.uav_speed, size=sc.diagonal / math.sqrt(2.0),
                               sensor_range=sc.sensor_range, **settings)
        return planner.tracker(sc.num_sectors)

    def remember(self, offset: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The memory after flying ``actions``: the offset dead-reckoned one frame."""
        return fly(offset, actions, self.spec)

    def next_input(self, next_obs: np.ndarray, state: dict) -> np.ndarray:
        """The network input of the next observation, as the next ``policy_step`` will compute it."""
        self._caching_front = self.reuse_front_pass
        try:
            return self.preprocess(next_obs, state)[0]
        finally:
            self._caching_front = False

    def front_pass(self, front: Any, obs: np.ndarray, state: dict) -> tuple[np.ndarray, Any]:
        """(clearances (N, 16), the tracks after taking in ``obs``): ``front.observe(obs, state)``, the carried
        ``state`` unchanged.

        In training every frame is taken in twice: by ``observe`` (``next_input``, for the replay's next input)
        and by the next ``policy_step``. The first pass is kept, and the second reuses it where the whole batch's
        observations and track arrays are bit for bit the same (no env ended and was reset in between); else it
        is computed again. The kept tracks were never advanced (only a ``policy_step`` advances them), and the
        cache is used once. With :attr:`shared_echoes` set, the front end fuses them first, and the cache also
        needs the same echoes.
        """
        from uavnav.planners.tracker import STATE_KEYS

        obs = np.asarray(obs)
        shared = _echo_arrays(self.shared_echoes)
        cache, self._front_cache = self._front_cache, None
        if cache is not None and cache["obs"].shape == obs.shape and np.array_equal(cache["obs"], obs) and all(
                np.array_equal(cache[k], state[k], equal_nan=k == "trk_origin") for k in STATE_KEYS) \
                and _same_echoes(cache["shared"], shared):
            clear, mid = cache["clear"], cache["mid"]
        elif shared is None:
            clear, mid = front.observe(obs, state)
        else:
            clear, mid = front.observe(obs, state, shared=shared)
        if self._caching_front:
            self._front_cache = {"obs": obs.copy(), "clear": clear, "mid": mid, "shared": shared,
                                 **{k: np.array(state[k], copy=True) for k in STATE_KEYS}}
        return clear, mid

    # ---------------------------------------------------------------------------- checkpoints
    def weights_arrays(self) -> dict[str, np.ndarray]:
        """The acting networks as flat arrays."""
        out: dict[str, np.ndarray] = {}
        for name, net in self.networks().items():
            out.update(ckpt.module_arrays(name, net))
        return out

    def config_json(self) -> dict[str, Any]:
        """What config.json holds."""
        return {"algo": self.algo, "config": C.to_dict(self.config), "env_spec": self.spec.to_dict()}

    def meta_json(self) -> dict[str, Any]:
        """What meta.json holds (besides format, hashes, time)."""
        from uavnav.agents.nets import num_params

        return {"algo": self.algo, "scenario": self.spec.scenario, "seed": self.seed,
                "episodes": int(self.episodes), "env_steps": int(self.env_steps), "updates": int(self.updates),
                "epsilon": self.epsilon, "parameters": int(sum(num_params(n) for n in self.networks().values())),
                "versions": ckpt.versions(), "git_commit": ckpt.git_commit()}

    def training_files(self) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
        """({file: arrays}, training json) for resuming: targets, optimizers, replay, RNG, counters."""
        self.ensure_training()
        targets: dict[str, np.ndarray] = {}
        for name, net in self.training_networks().items():
            targets.update(ckpt.module_arrays(name, net))
        opt_arrays: dict[str, np.ndarray] = {}
        opt_meta: dict[str, Any] = {}
        for name, opt in self.optimizers().items():
            a, m = ckpt.optimizer_arrays(name, opt)
            opt_arrays.update(a)
            opt_meta[name] = m
        rep_arrays, rep_meta = self.replay_state()
        files = {"target.safetensors": targets, "optimizer.safetensors": opt_arrays,
                 "replay.safetensors": rep_arrays}
        js = {"rng": ckpt.rng_state(self.rng), "episodes": int(self.episodes), "env_steps": int(self.env_steps),
              "updates": int(self.updates), "optimizers": opt_meta, "replay": rep_meta}
        return files, js

    def load_training_files(self, files: dict[str, dict[str, np.ndarray]], js: dict[str, Any]) -> None:
        """Restore :meth:`training_files`."""
        self.ensure_training()
        where = "checkpoint"
        for name, net in self.training_networks().items():
            ckpt.load_module(name, net, files["target.safetensors"], where)
        for name, opt in self.optimizers().items():
            ckpt.load_optimizer(name, opt, files["optimizer.safetensors"], js["optimizers"][name])
        self.load_replay_state(files["replay.safetensors"], js["replay"])
        self.rng = ckpt.rng_from_state(js["rng"])
        self.episodes, self.env_steps, self.updates = int(js["episodes"]), int(js["env_steps"]), int(js["updates"])
        self.metadata["episodes"] = self.episodes

    def save(self, path: str | Path, weights_only: bool = False,
             extra_files: dict[str, Any] | None = None, extra_meta: dict[str, Any] | None = None) -> Path:
        """Write a model directory atomically (``weights_only``: just what evaluation needs, e.g. to ship)."""
        files: dict[str, Any] = {ckpt.WEIGHTS: self.weights_arrays(), "config.json": self.config_json()}
        if not weights_only:
            tf, tj = self.training_files()
            files.update(tf)
            files["training.json"] = tj
        if extra_files:
            files.update(extra_files)
        meta = self.meta_json()
        meta["resumable"] = not weights_only
        meta.update(extra_meta or {})
        return ckpt.write_model_dir(path, files, meta)

    def learn(self, episodes: int, scenario: Any = None, seed: int | None = None, num_envs: int = 16,
              out: str | Path | None = None, **kwargs: Any) -> dict[str, Any]:
        """Train for ``episodes`` more episodes on ``scenario`` (default: the one it was built for), through the
        one training entry point, :func:`uavnav.agents.launch.train` (``agent=self``); ``kwargs``: its other
        keywords (``checkpoint_every``, ``eval_every``, ``evaluate``, ``progress``, ``log``, ...). Returns its
        summary (JSON-able; no per-episode rows: ``out`` writes them to ``out/metrics.csv``).
        """
        from uavnav.agents.launch import train

        if scenario is None:
            scenario = self.spec.scenario or "convergence"
            if self.spec.num_sectors != NUM_SECTORS:      # the name alone would give the paper's 16 sectors
                from uavnav.sim.scenarios import make_scenario

                scenario = make_scenario(scenario, num_sectors=self.spec.num_sectors)
        return train(self.algo, scenario, self.episodes + int(episodes), out, seed=self.seed if seed is None else seed,
                     num_envs=num_envs, agent=self, **kwargs)


def _echo_arrays(shared: Any) -> dict[str, np.ndarray] | None:
    """Shared echoes (an object with ``.points``, ``.spread``, ``.valid`` or a mapping of them) as a dict of
    copies, or None."""
    if shared is None:
        return None
    get = (lambda k: shared[k]) if isinstance(shared, dict) else (lambda k: getattr(shared, k))
    return {k: np.array(get(k), copy=True) for k in ("points", "spread", "valid")}


def _same_echoes(a: dict[str, np.ndarray] | None, b: dict[str, np.ndarray] | None) -> bool:
    """Whether two :func:`_echo_arrays` results are the same (both None, or equal arrays, NaN equal to NaN)."""
    if a is None or b is None:
        return a is b
    return all(a[k].shape == b[k].shape and np.array_equal(a[k], b[k], equal_nan=k != "valid") for k in a)


def torch_threads(n: int) -> None:
    """Set torch's intra-op threads (a no-op when already so)."""
    import torch

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)


class OneQ:
    """Checkpoint hooks of an agent with one Q-network ``q``, its target ``q_target`` and its optimiser ``opt``
    (the DQN family and DRQN); mixed in before :class:`Agent`."""

    def networks(self):
        return {"q": self.q}

    def training_networks(self):
        return {"q_target": self.q_target}

    def optimizers(self):
        return {"opt": self.opt}
