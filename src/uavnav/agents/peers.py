"""Peers from the ecosystem: Stable-Baselines3 PPO, sb3-contrib RecurrentPPO and QR-DQN on our env.

    uavnav train --algo sb3-ppo --scenario convergence --episodes 300 --seed 0 --out runs/ppo
    uavnav evaluate --model runs/ppo --scenario convergence --episodes 50 --seed 5 --json

A thin adapter, no copied algorithm code (needs the optional extra: ``pip install 'uavnav[peers]'``):

- Training runs SB3's own ``learn`` on :class:`SB3VecEnv`, an SB3 ``VecEnv`` over our native batched
  env (``gym.make_vec(..., vectorization_mode="vector_entry_point")``, training mode, same-step
  autoreset). Env i of a run with seed S is seeded ``S * 1000 + i``, as for our agents, so a peer
  sees the same training episodes. The frame stack (``frame_stack`` > 1) is built by
  :func:`push_frames`, SB3's ``VecFrameStack`` layout (oldest frame first, zeros before an
  episode's first frame); the same function builds it at evaluation.
- The frame budget is ours: ``--episodes E`` means E finished training episodes. SB3 is stopped by a
  callback once E episodes have ended (a partly collected rollout is dropped); the horizon SB3's
  schedules see (``total_timesteps``, e.g. QR-DQN's epsilon decay) is ``(E + num_envs) *
  max_frames_training``, the most frames E episodes can take.
- ``DIR/model/`` holds SB3's own ``model.zip`` and ``meta.json`` (format ``uavnav-sb3-peer/1``:
  algo, scenario, observation width, frame stack, the config, the zip's sha256). Loading it runs
  SB3's loader, which unpickles parts of the zip: load only peer models you trust (our own agents'
  safetensors checkpoints never unpickle).
- Evaluation: :func:`load` returns a :class:`PeerPolicy`, the Policy protocol of
  ``uavnav.planners.base``; its per-env state holds the frame stack and (RecurrentPPO) the LSTM
  state, both zeroed where an episode starts, so ``uavnav.eval.runner.run_episodes`` drives it like
  any agent.

Hyper-parameters: SB3's defaults except the adapter's settings (8 envs, 4 stacked frames; QR-DQN 4 envs,
RecurrentPPO no stack) and PPO's MLP of 256x256, in ``configs/algos/sb3-*.toml``; every value validated, an
unknown key is a ValueError naming it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import sys
import time
import typing
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents import config as C
from uavnav.agents import registry

if typing.TYPE_CHECKING:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

PEER_ALGOS = registry.PEER_ALGOS
"""The peers' names, as ``--algo`` takes them (from ``uavnav.agents.registry``)."""
PEER_FORMAT = "uavnav-sb3-peer/1"
"""``format`` in a peer model directory's meta.json."""
MODEL_ZIP = "model.zip"
EXTRA_COLUMNS = ("env_steps",)
"""metrics.csv columns after our trainer's BASE_COLUMNS (then wall_time): frames trained when the episode ended."""


# ------------------------------------------------------------------------------------------ configs
@dataclass
class PeerConfig:
    """What every peer shares (the adapter's settings, not SB3's)."""

    num_envs: int = 8
    """Worlds of the native batched env SB3 collects from."""
    frame_stack: int = 4
    """Observations stacked into the policy input, oldest first (1 = none)."""
    torch_threads: int = 1
    """torch.set_num_threads during training (1 is fastest for these small nets on 2 cores)."""


@dataclass
class _PPOConfig(PeerConfig):
    """What PPO and RecurrentPPO share: SB3 PPO's defaults (sb3-contrib's RecurrentPPO has the same ones but for
    its rollout and its LSTM)."""

    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and of the value MLP (SB3 and sb3-contrib default)."""
    learning_rate: float = 3e-4
    """Adam learning rate (SB3 and sb3-contrib default)."""
    n_steps: int = 2048
    """Frames per env per rollout (SB3 PPO's default; a rollout is n_steps * num_envs frames)."""
    batch_size: int = 64
    """Minibatch size (SB3 PPO's default)."""
    n_epochs: int = 10
    """Epochs over each rollout (SB3 and sb3-contrib default)."""
    gamma: float = 0.99
    """Discount factor (SB3 and sb3-contrib default)."""
    gae_lambda: float = 0.95
    """GAE lambda (SB3 and sb3-contrib default)."""
    clip_range: float = 0.2
    """PPO clip range (SB3 and sb3-contrib default)."""
    normalize_advantage: bool = True
    """Normalize advantages per minibatch (SB3 and sb3-contrib default)."""
    ent_coef: float = 0.0
    """Entropy coefficient (SB3 and sb3-contrib default)."""
    vf_coef: float = 0.5
    """Value loss coefficient (SB3 and sb3-contrib default)."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip (SB3 and sb3-contrib default)."""


@dataclass
class SB3PPOConfig(_PPOConfig):
    """Stable-Baselines3 PPO with an MLP over stacked frames (SB3's defaults but net_arch, frame_stack, num_envs)."""

    net_arch: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the policy and of the value MLP (256x256; SB3's default is 64x64)."""


@dataclass
class SB3RecurrentPPOConfig(_PPOConfig):
    """sb3-contrib RecurrentPPO (MlpLstmPolicy): its defaults, no frame stack (the LSTM is the memory)."""

    frame_stack: int = 1
    """Observations stacked into the policy input (1 = none: the LSTM carries the history)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and value MLPs after the LSTM (SB3 default)."""
    n_steps: int = 128
    """Frames per env per rollout (sb3-contrib default; a rollout is n_steps * num_envs frames)."""
    batch_size: int = 128
    """Minibatch size (sb3-contrib default)."""
    lstm_hidden_size: int = 256
    """LSTM cells (sb3-contrib default)."""
    n_lstm_layers: int = 1
    """LSTM layers (sb3-contrib default)."""
    shared_lstm: bool = False
    """Actor and critic share one LSTM (sb3-contrib default: no)."""
    enable_critic_lstm: bool = True
    """The critic has its own LSTM (sb3-contrib default)."""


@dataclass
class SB3QRDQNConfig(PeerConfig):
    """sb3-contrib QR-DQN with an MLP over stacked frames: its defaults, at one gradient step per 4 frames."""

    num_envs: int = 4
    """Worlds SB3 collects from; 4 with train_freq 1 keeps the default's one gradient step per 4 frames."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the quantile MLP (sb3-contrib default)."""
    n_quantiles: int = 200
    """Quantiles per action (sb3-contrib default)."""
    learning_rate: float = 5e-5
    """Adam learning rate (sb3-contrib default)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (sb3-contrib default; allocated lazily, only filled rows cost memory)."""
    learning_starts: int = 100
    """Frames collected before the first gradient step (sb3-contrib default)."""
    batch_size: int = 32
    """Transitions per gradient step (sb3-contrib default)."""
    tau: float = 1.0
    """Target update coefficient (1 = hard copy; sb3-contrib default)."""
    gamma: float = 0.99
    """Discount factor (sb3-contrib default)."""
    train_freq: int = 1
    """Vector-env steps (each num_envs frames) between updates (default 4 steps of one env = 4 frames)."""
    gradient_steps: int = 1
    """Gradient steps per update (sb3-contrib default)."""
    target_update_interval: int = 10_000
    """Frames between target network updates (sb3-contrib default)."""
    exploration_fraction: float = 0.005
    """Fraction of the horizon over which epsilon decays (sb3-contrib default; horizon: see the module doc)."""
    exploration_initial_eps: float = 1.0
    """Epsilon at the start (sb3-contrib default)."""
    exploration_final_eps: float = 0.01
    """Epsilon after the decay (sb3-contrib default)."""
    max_grad_norm: float = 0.0
    """Gradient-norm clip (0 = none, the sb3-contrib default)."""


CONFIG_CLASSES: dict[str, type[PeerConfig]] = {name: registry.config_class(name) for name in PEER_ALGOS}
_POSITIVE_INT = {"num_envs", "frame_stack", "torch_threads", "n_steps", "batch_size", "n_epochs", "lstm_hidden_size",
                 "n_lstm_layers", "n_quantiles", "buffer_size", "train_freq", "gradient_steps",
                 "target_update_interval"}
_UNIT = {"gamma", "gae_lambda", "tau", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps"}
_POSITIVE = {"learning_rate", "clip_range", "vf_coef"}
_NONNEG = {"ent_coef", "max_grad_norm", "learning_starts"}


def _check_algo(algo: str) -> None:
    registry.info(algo, "peer")


def validate(cfg: PeerConfig) -> PeerConfig:
    """Check every value's range and the combinations that could never learn; ValueError naming the fields."""
    C.check_ranges(cfg, _POSITIVE_INT, _UNIT, _POSITIVE, _NONNEG)
    if isinstance(cfg, _PPOConfig):
        rollout = cfg.n_steps * cfg.num_envs
        if cfg.batch_size < 2 or cfg.batch_size > rollout:
            raise ValueError(f"batch_size ({cfg.batch_size}) must be in 2..n_steps * num_envs "
                             f"({cfg.n_steps} * {cfg.num_envs} = {rollout} frames a rollout)")
    if isinstance(cfg, SB3QRDQNConfig):
        if cfg.batch_size > cfg.buffer_size:
            raise ValueError(f"batch_size ({cfg.batch_size}) must be at most buffer_size ({cfg.buffer_size})")
        if cfg.exploration_final_eps > cfg.exploration_initial_eps:
            raise ValueError(f"exploration_final_eps ({cfg.exploration_final_eps}) must be <= "
                             f"exploration_initial_eps ({cfg.exploration_initial_eps})")
    return cfg


def check_budget(cfg: PeerConfig, episodes: int, max_frames: int) -> int:
    """The horizon (most frames ``episodes`` episodes can take); ValueError if the config could never learn in it."""
    horizon = (episodes + cfg.num_envs) * max_frames
    if isinstance(cfg, _PPOConfig) and cfg.n_steps * cfg.num_envs > horizon:
        raise ValueError(f"n_steps * num_envs ({cfg.n_steps} * {cfg.num_envs} frames a rollout) exceeds the most "
                         f"frames --episodes {episodes} can take ({horizon}): no update would ever happen; "
                         "lower n_steps or num_envs, or train more episodes")
    if isinstance(cfg, SB3QRDQNConfig) and cfg.learning_starts >= horizon:
        raise ValueError(f"learning_starts ({cfg.learning_starts}) is beyond the most frames --episodes {episodes} "
                         f"can take ({horizon}): no update would ever happen")
    return horizon


def from_mapping(algo: str, values: dict[str, Any] | None = None) -> PeerConfig:
    """The config of peer ``algo`` with ``values`` applied; unknown keys raise ValueError naming them."""
    from uavnav.agents.config import _convert

    _check_algo(algo)
    cls = CONFIG_CLASSES[algo]
    values = dict(values or {})
    if "algo" in values:
        named = values.pop("algo")
        if named != algo:
            raise ValueError(f"the config is for algo {named!r}, not {algo!r}")
    known = [f.name for f in fields(cls)]
    unknown = sorted(k for k in values if k not in known)
    if unknown:
        raise ValueError(f"unknown config key(s) for {algo}: {', '.join(unknown)}; allowed: {', '.join(known)}")
    hints = typing.get_type_hints(cls)
    return validate(cls(**{k: _convert(k, hints[k], v) for k, v in values.items()}))


def make_config(algo: str, config: Any = None) -> PeerConfig:
    """A validated config of ``algo`` from None (defaults), a config object, a dict or a TOML path."""
    _check_algo(algo)
    cls = CONFIG_CLASSES[algo]
    if config is None:
        return validate(cls())
    if isinstance(config, PeerConfig):
        if type(config) is not cls:
            raise ValueError(f"config is a {type(config).__name__}, {algo} needs a {cls.__name__}")
        return validate(config)
    if isinstance(config, dict):
        return from_mapping(algo, config)
    if isinstance(config, (str, Path)):
        from uavnav.sim.scenarios import read_toml

        p = Path(config)
        data = read_toml(p, "config file")
        try:
            return from_mapping(algo, data)
        except ValueError as e:
            raise ValueError(f"config file {str(p)!r}: {e}") from None
    raise ValueError(f"config must be None, a {cls.__name__}, a dict or a TOML path, got {type(config).__name__}")


def _sb3_kwargs(algo: str, cfg: PeerConfig) -> dict[str, Any]:
    """The keyword arguments of the SB3 class (everything but the adapter's own settings)."""
    kw = {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name not in {g.name for g in fields(PeerConfig)}}
    arch = list(kw.pop("net_arch"))
    if algo == "sb3-ppo":
        kw["policy_kwargs"] = {"net_arch": {"pi": arch, "vf": list(arch)}}
    elif algo == "sb3-recurrent-ppo":
        kw["policy_kwargs"] = {"net_arch": {"pi": arch, "vf": list(arch)},
                               **{k: kw.pop(k) for k in ("lstm_hidden_size", "n_lstm_layers", "shared_lstm",
                                                         "enable_critic_lstm")}}
    else:
        kw["policy_kwargs"] = {"net_arch": arch, "n_quantiles": kw.pop("n_quantiles")}
        kw["max_grad_norm"] = kw["max_grad_norm"] or None
    return kw


# ------------------------------------------------------------------------------------ SB3 imports
def sb3_class(algo: str) -> type:
    """The SB3 algorithm class of ``algo``; ValueError naming the extra when it is not installed."""
    import importlib

    _check_algo(algo)
    mod, cls = registry.info(algo).agent.split(":")
    try:
        importlib.import_module("stable_baselines3")
        return getattr(importlib.import_module(mod), cls)
    except ImportError as e:
        raise ValueError(f"{algo} needs stable-baselines3 and sb3-contrib: install uavnav[peers] "
                         f"(pip install 'uavnav[peers]'); {e}") from None


# ------------------------------------------------------------------------------------ frame stack
def push_frames(frames_nkd: np.ndarray, obs_nd: np.ndarray, fresh_n: np.ndarray) -> np.ndarray:
    """The stack after ``obs``: the oldest frame dropped, ``obs`` last; where ``fresh`` (an episode's first
    frame) the older frames are zeros. SB3's ``VecFrameStack`` layout: flattened, oldest frame first."""
    out = np.empty_like(frames_nkd)
    out[:, :-1] = frames_nkd[:, 1:]
    out[:, -1] = obs_nd
    out[np.asarray(fresh_n, dtype=bool), :-1] = 0.0
    return out


def make_vec_env(venv: Any, frame_stack: int, seed: int, on_episode: Any = None) -> Any:
    """An SB3 VecEnv over the native batched ``venv`` (training mode, same-step autoreset); see SB3VecEnv."""
    from stable_baselines3.common.vec_env import VecEnv

    class SB3VecEnv(_SB3VecEnvBody, VecEnv):
        """SB3's VecEnv face of our native batched env: numpy in, numpy out, no loop over single envs.

        ``reset()`` seeds env i with ``seed + i`` (SB3's own ``seed()`` call is ignored, so runs match our
        trainer's seeds); an ended env's ``infos[i]`` has ``terminal_observation`` (its stacked last
        observation), ``TimeLimit.truncated`` and Monitor's ``episode``; ``on_episode(i, info, sums)`` is
        called for every finished episode with the env's step ``info`` and the episode's sums of
        ``return``, ``reward_avoid`` and ``reward_acquire``.
        """

    return SB3VecEnv(venv, frame_stack, seed, on_episode)


class _SB3VecEnvBody:
    """The methods of :func:`make_vec_env`'s ``SB3VecEnv`` (which adds SB3's ``VecEnv`` base, imported lazily)."""

    num_envs: int

    def __init__(self, venv: Any, frame_stack: int, seed: int, on_episode: Any) -> None:
        import gymnasium as gym

        self.venv, self.k, self.base_seed, self.on_episode = venv, int(frame_stack), int(seed), on_episode
        space = venv.single_observation_space
        self.obs_dim = int(space.shape[0])
        box = gym.spaces.Box(np.tile(space.low, self.k), np.tile(space.high, self.k), dtype=np.float32)
        super().__init__(venv.num_envs, box, venv.single_action_space)
        n = self.num_envs
        self.frames = np.zeros((n, self.k, self.obs_dim), dtype=np.float32)
        self.sums = {k: np.zeros(n) for k in ("return", "reward_avoid", "reward_acquire")}
        self.lengths = np.zeros(n, dtype=np.int64)
        self.env_steps = 0
        self.t0 = time.perf_counter()
        self._actions: np.ndarray | None = None
        self._started = False

    def _flat(self, frames: np.ndarray) -> np.ndarray:
        return frames.reshape(frames.shape[0], -1).copy()

    def seed(self, seed: int | None = None):
        return [self.base_seed + i for i in range(self.num_envs)]

    def reset(self):
        obs, _ = self.venv.reset(seed=None if self._started else self.base_seed)
        self._started = True
        self.frames = push_frames(self.frames, obs, np.ones(self.num_envs, dtype=bool))
        for v in self.sums.values():
            v[:] = 0.0
        self.lengths[:] = 0
        return self._flat(self.frames)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        n = self.num_envs
        ended = terminated | truncated
        self.env_steps += n
        self.sums["return"] += reward
        self.sums["reward_avoid"] += info["reward_avoid"]
        self.sums["reward_acquire"] += info["reward_acquire"]
        self.lengths += 1
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        if ended.any():
            self._end_episodes(infos, obs, terminated, truncated, info)
        self.frames = push_frames(self.frames, obs, ended)
        for v in self.sums.values():
            v[ended] = 0.0
        self.lengths[ended] = 0
        return self._flat(self.frames), reward.astype(np.float32), ended.copy(), infos

    def _end_episodes(self, infos: list[dict[str, Any]], obs: np.ndarray, terminated: np.ndarray,
                      truncated: np.ndarray, info: dict) -> None:
        """Fill the ended envs' ``infos`` (stacked true last observation, time limit, Monitor's episode)."""
        n = self.num_envs
        ended = terminated | truncated
        last = obs.copy()
        last[ended] = info["final_obs"][ended]
        final_frames = push_frames(self.frames, last, np.zeros(n, dtype=bool))
        for i in np.flatnonzero(ended):
            infos[i]["terminal_observation"] = final_frames[i].reshape(-1).copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["episode"] = {"r": float(self.sums["return"][i]), "l": int(self.lengths[i]),
                                   "t": round(time.perf_counter() - self.t0, 6)}
            if self.on_episode is not None:
                self.on_episode(int(i), info, {k: float(v[i]) for k, v in self.sums.items()})

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        m = len(self._indices(indices))
        if attr_name == "render_mode":
            return [None] * m
        return [getattr(self.venv, attr_name)] * m

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"SB3VecEnv does not set {attr_name!r} on the native batched env")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError(f"SB3VecEnv does not call {method_name!r} per env (one batched world)")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


# ---------------------------------------------------------------------------------------- training
def run(algo: str, scenario: Any = "convergence", *, episodes: int, seed: int = 0, out: str | Path | None = None,
        config: Any = None, resume: bool = False, num_envs: int | None = None, checkpoint_every: int = 100,
        eval_every: int = 0, evaluate: Any = None, tensorboard: bool = False, progress: bool = False,
        log: Any = None) -> dict[str, Any]:
    """The peers' training loop (``registry.TRAINERS``; train through :func:`uavnav.agents.launch.train`, the one
    entry point): SB3's ``learn`` until ``episodes`` training episodes have ended; the summary (``rows``: one
    dict per episode; ``model``: the SB3 model).

    Writes ``out/metrics.csv`` (our trainer's columns, ``epsilon`` blank for PPO, then ``env_steps``),
    ``out/config.toml`` and ``out/model/`` (every ``checkpoint_every`` episodes, at the end, on Ctrl-C).
    ``num_envs`` overrides the config's. ``resume`` and ``eval_every`` are ValueErrors (SB3 trains in one go;
    evaluate its model after), so ``evaluate`` is never called.
    """
    from uavnav.agents.base import torch_threads
    from uavnav.agents.train import BASE_COLUMNS, SEED_STRIDE, Metrics, _Interrupt, _progress, make_env

    if resume:
        raise ValueError(f"--resume is not supported for {algo} (SB3 peers train in one go)")
    if eval_every:
        raise ValueError(f"--eval-every is not supported for {algo} (SB3 trains it; evaluate its model after)")
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    cls = sb3_class(algo)
    cfg, scen_name, horizon = _run_settings(algo, scenario, episodes, seed, config, num_envs, checkpoint_every)
    out_dir = _new_run_dir(out, algo)
    n = cfg.num_envs
    torch_threads(cfg.torch_threads)
    if out_dir is not None:
        _write_run_config(out_dir, algo, cfg, scen_name, episodes, seed)
    metrics = Metrics(None if out_dir is None else out_dir / "metrics.csv",
                      BASE_COLUMNS + EXTRA_COLUMNS + ("wall_time",), keep_rows=None)
    r = _PeerRun(algo, episodes, out_dir, metrics, _progress(progress, episodes, 0))
    r.vec = make_vec_env(make_env(scenario, n), cfg.frame_stack, seed * SEED_STRIDE, r.on_episode)
    tb = str(out_dir / "tb") if tensorboard and out_dir is not None else None
    r.model = cls(registry.info(algo).policy, r.vec, seed=seed, device="cpu", verbose=0, tensorboard_log=tb,
                  **_sb3_kwargs(algo, cfg))
    r.meta_base = {"algo": algo, "scenario": scen_name, "seed": seed, "obs_dim": r.vec.obs_dim,
                   "frame_stack": cfg.frame_stack, "num_envs": n, "policy": registry.info(algo).policy,
                   "sb3_class": registry.info(algo).agent.replace(":", "."), "config": C.to_dict(cfg)}
    try:
        with _Interrupt() as intr:
            r.model.learn(total_timesteps=horizon, callback=_stop_callback(r, intr, checkpoint_every),
                          progress_bar=False)
            interrupted = intr.flag and r.done < episodes
        r.save()
    finally:
        r.close()
    if interrupted and out_dir is not None:
        log(f"interrupted after {r.done} episodes; model saved to {str(out_dir / 'model')!r} "
            f"({algo} runs cannot be resumed)")
    return r.summary(scen_name, seed, interrupted, cfg, horizon)


def _run_settings(algo: str, scenario: Any, episodes: Any, seed: Any, config: Any, num_envs: int | None,
                  checkpoint_every: int) -> tuple[PeerConfig, str, int]:
    """(config, scenario name, horizon) of a run, every argument checked (the same checks and messages as our
    trainer's) before anything is written."""
    from uavnav.agents.train import _check_run_args
    from uavnav.sim.scenarios import make_scenario

    cfg = make_config(algo, config)
    if num_envs is not None:
        cfg = validate(dataclasses.replace(cfg, num_envs=num_envs))
    _check_run_args(episodes, cfg.num_envs, seed, checkpoint_every, 0)
    scen = make_scenario(scenario)
    horizon = check_budget(cfg, episodes, int(scen.max_frames_training))
    return cfg, scenario if isinstance(scenario, str) else scen.name, horizon


def _new_run_dir(out: str | Path | None, algo: str) -> Path | None:
    """The run directory (None without ``out``): it must not exist yet, or be empty (peer runs never resume)."""
    out_dir = None if out is None else Path(out)
    if out_dir is not None and out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ValueError(f"run directory {str(out_dir)!r} already exists and is not empty; choose another --out "
                         f"({algo} runs cannot be resumed)")
    return out_dir


def _write_run_config(out_dir: Path, algo: str, cfg: PeerConfig, scen_name: str, episodes: int, seed: int) -> None:
    """Create ``out_dir`` and write its ``config.toml`` (the peer's full config, the command line as its header)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    header = (f"uavnav train --algo {algo} --scenario {scen_name} --episodes {episodes} --seed {seed} "
              f"--num-envs {cfg.num_envs}\nThe peer's full config; pass it back with --config to repeat the run.")
    (out_dir / "config.toml").write_text(C.to_toml(algo, cfg, header))


class _PeerRun:
    """A peer training run's state beside SB3's: episodes counted into metrics.csv, the bar, checkpoints."""

    def __init__(self, algo: str, episodes: int, out_dir: Path | None, metrics: Any, bar: Any) -> None:
        self.algo, self.episodes, self.out_dir, self.metrics, self.bar = algo, episodes, out_dir, metrics, bar
        self.t0 = time.perf_counter()
        self.done = 0
        """Training episodes ended so far (none counted beyond ``episodes``)."""
        self.model: Any = None
        self.vec: Any = None
        self.meta_base: dict[str, Any] = {}

    def on_episode(self, i: int, info: dict, sums: dict[str, float]) -> None:
        """The VecEnv's callback for a finished episode in env ``i``: a metrics.csv row."""
        if self.done >= self.episodes:
            return
        self.done += 1
        em = info["episode_metrics"]
        eps = getattr(self.model, "exploration_rate", "") if self.algo == "sb3-qrdqn" else ""
        self.metrics.add({"episode": self.done, "env": i, "return": sums["return"],
                          "reward_avoid": sums["reward_avoid"], "reward_acquire": sums["reward_acquire"],
                          "reward_packed": "",
                          "collisions": int(em["collisions"][i]), "reached": bool(em["reached"][i]),
                          "frames": int(em["frames"][i]), "success": bool(em["success"][i]),
                          "epsilon": eps, "env_steps": self.vec.env_steps,
                          "wall_time": round(time.perf_counter() - self.t0, 3)})
        if self.bar is not None:
            self.bar.update(1)

    def save(self) -> None:
        """Write ``out_dir/model`` (SB3's zip and meta.json; nothing without ``out_dir``)."""
        if self.out_dir is not None:
            self.metrics.flush(force=True)
            wall = round(time.perf_counter() - self.t0, 3)
            save_model(self.out_dir / "model", self.model, dict(self.meta_base, episodes=self.done,
                                                                env_steps=self.vec.env_steps, wall_s=wall))

    def close(self) -> None:
        """Close metrics.csv, the progress bar and the env."""
        self.metrics.close()
        if self.bar is not None:
            self.bar.close()
        self.vec.close()

    def summary(self, scen_name: str, seed: int, interrupted: bool, cfg: PeerConfig, horizon: int) -> dict[str, Any]:
        """What :func:`run` returns."""
        elapsed = time.perf_counter() - self.t0
        rows = self.metrics.rows
        last = rows[-100:]
        steps = self.vec.env_steps
        return {"algo": self.algo, "scenario": scen_name, "seed": seed, "episodes": self.done,
                "interrupted": interrupted, "env_steps": steps, "wall_s": round(elapsed, 3),
                "total_wall_s": round(elapsed, 3), "steps_per_s": round(steps / elapsed, 1) if elapsed > 0 else None,
                "success_last_100": float(np.mean([r["success"] for r in last])) if last else None,
                "return_last_100": float(np.mean([r["return"] for r in last])) if last else None,
                "num_envs": cfg.num_envs, "frame_stack": cfg.frame_stack, "horizon": horizon,
                "out": None if self.out_dir is None else str(self.out_dir), "rows": rows, "model": self.model}


def _stop_callback(r: _PeerRun, intr: Any, checkpoint_every: int) -> Any:
    """The SB3 callback that stops ``learn`` once ``episodes`` episodes have ended (or on Ctrl-C), checkpointing."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Stop(BaseCallback):
        """Stops SB3 once ``episodes`` episodes have ended (or on Ctrl-C); checkpoints on the way."""

        def __init__(self) -> None:
            super().__init__()
            self.last_ckpt = 0

        def _on_step(self) -> bool:
            done = r.done
            if done // checkpoint_every > self.last_ckpt // checkpoint_every and done < r.episodes:
                r.save()
                self.last_ckpt = done
            r.metrics.flush()
            return done < r.episodes and not intr.flag

    return _Stop()


def save_model(path: Path, model: Any, meta: dict[str, Any]) -> Path:
    """Write a peer model directory atomically: SB3's ``model.zip`` and ``meta.json`` with its sha256."""
    from uavnav.agents import checkpoint as ckpt

    with ckpt.atomic_dir(path) as tmp:
        model.save(str(tmp / MODEL_ZIP))
        versions = ckpt.versions()
        for mod in ("stable_baselines3", "sb3_contrib"):
            try:
                versions[mod] = __import__(mod).__version__
            except ImportError:  # pragma: no cover
                pass
        files = {MODEL_ZIP: ckpt.sha256(tmp / MODEL_ZIP)}
        ckpt.write_json(tmp / "meta.json", dict(meta, format=PEER_FORMAT, files=files, versions=versions,
                                                git_commit=ckpt.git_commit(),
                                                saved_at=time.strftime("%Y-%m-%dT%H:%M:%S%z")))
    return path


# ------------------------------------------------------------------------------------------ loading
def is_peer_dir(path: str | Path) -> bool:
    """Whether ``path`` (a model or run directory) holds a peer model (meta.json's format)."""
    from uavnav.agents import checkpoint as ckpt

    try:
        d = ckpt.resolve(path)
        meta = json.loads((d / "meta.json").read_text())
    except (ValueError, OSError):
        return False
    return isinstance(meta, dict) and meta.get("format") == PEER_FORMAT


def load(path: str | Path, algo: str | None = None, scenario: Any = None) -> PeerPolicy:
    """The :class:`PeerPolicy` of a peer model directory (or a run directory holding ``model/``).

    Checks meta.json and the zip's sha256, then runs SB3's loader (it unpickles parts of the zip:
    load only models you trust). ValueError for a missing extra, file or mismatch; with ``scenario``
    (a name, TOML path, Scenario or env: what it will fly) also when its observation width differs from
    the model's.
    """
    from uavnav.agents import checkpoint as ckpt

    d = ckpt.resolve(path)
    meta = ckpt.read_json(d / "meta.json")
    if not isinstance(meta, dict) or meta.get("format") != PEER_FORMAT:
        raise ValueError(f"{str(d)!r} is not a peer model (format {PEER_FORMAT!r})")
    name = meta.get("algo")
    if name not in PEER_ALGOS:
        raise ValueError(f"{str(d)!r}: unknown peer algorithm {name!r} in meta.json")
    if algo is not None and algo != name:
        raise ValueError(f"{str(d)!r} holds a {name!r} model, not {algo!r}")
    z = d / MODEL_ZIP
    if not z.is_file():
        raise ValueError(f"peer model file {str(z)!r} is missing")
    if ckpt.sha256(z) != meta.get("files", {}).get(MODEL_ZIP):
        raise ValueError(f"peer model file {str(z)!r} is corrupted (sha256 does not match meta.json)")
    try:
        obs_dim, stack = int(meta["obs_dim"]), int(meta["frame_stack"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{str(d)!r}: meta.json is incomplete ({e})") from None
    if scenario is not None:
        from uavnav.sim.scenarios import Scenario, make_scenario

        if not isinstance(scenario, (str, Path, Scenario)):          # an env: the scenario it flies
            scenario = getattr(getattr(scenario, "unwrapped", scenario), "scenario", scenario)
        width = int(getattr(make_scenario(str(scenario) if isinstance(scenario, Path) else scenario),
                            "num_sectors", 16)) + 2
        if width != obs_dim:
            raise ValueError(f"{str(d)!r}: the {name} model was trained on {obs_dim} observation numbers "
                             f"(num_sectors={obs_dim - 2}) but the scenario gives {width} "
                             f"(num_sectors={width - 2}); evaluate it on num_sectors={obs_dim - 2}")
    cls = sb3_class(name)
    model = cls.load(str(z), device="cpu")
    if tuple(model.observation_space.shape) != (obs_dim * stack,):
        raise ValueError(f"{str(d)!r}: the model takes {model.observation_space.shape} inputs, meta.json says "
                         f"obs_dim {obs_dim} x frame_stack {stack}")
    pol = PeerPolicy(model, name, obs_dim, stack)
    pol.metadata = {k: meta[k] for k in ("algo", "scenario", "seed", "episodes", "env_steps", "obs_dim",
                                         "frame_stack", "num_envs", "config", "versions", "git_commit", "saved_at")
                    if k in meta}
    pol.metadata["path"] = str(d)
    return pol


class PeerPolicy:
    """A trained SB3 model as a Policy (``uavnav.planners.base``): batched, with a per-env state.

    The state is a dict of arrays: ``frames`` (N, frame_stack, obs_dim), ``fresh`` (N,) (the next
    observation starts an episode) and, for RecurrentPPO, ``lstm_h`` / ``lstm_c`` (layers, N, cells),
    the actor's LSTM state. ``reset_state`` zeroes them where the mask is True and leaves the others.
    """

    uses_ground_truth = False

    def __init__(self, model: Any, algo: str, obs_dim: int, frame_stack: int) -> None:
        self.model, self.algo, self.name = model, algo, algo
        self.obs_dim, self.frame_stack = int(obs_dim), int(frame_stack)
        self.recurrent = algo == "sb3-recurrent-ppo"
        self.metadata: dict[str, Any] = {"algo": algo}
        if self.recurrent:
            shape = model.policy.lstm_hidden_state_shape      # (layers, 1, cells)
            self.lstm_layers, self.lstm_cells = int(shape[0]), int(shape[2])

    def initial_state(self, n: int) -> dict[str, np.ndarray]:
        """n envs at an episode start: zero frames (and LSTM states), every env fresh."""
        state = {"frames": np.zeros((n, self.frame_stack, self.obs_dim), dtype=np.float32),
                 "fresh": np.ones(n, dtype=bool)}
        if self.recurrent:
            state["lstm_h"] = np.zeros((self.lstm_layers, n, self.lstm_cells), dtype=np.float32)
            state["lstm_c"] = np.zeros((self.lstm_layers, n, self.lstm_cells), dtype=np.float32)
        return state

    def reset_state(self, state: dict[str, np.ndarray], mask_n: np.ndarray) -> dict[str, np.ndarray]:
        """A copy of ``state`` with the envs where ``mask_n`` is True back at an episode start."""
        mask = np.asarray(mask_n, dtype=bool)
        out = {k: v.copy() for k, v in state.items()}
        out["frames"][mask] = 0.0
        out["fresh"][mask] = True
        if self.recurrent:
            out["lstm_h"][:, mask] = 0.0
            out["lstm_c"][:, mask] = 0.0
        return out

    @functools.cached_property
    def spec(self) -> Any:
        """The ``EnvSpec`` of the training scenario, as our agents' ``spec`` (where the scenario is gone, e.g. a
        temporary TOML file, one with meta.json's observation width)."""
        from uavnav.agents.features import EnvSpec

        scen = str(self.metadata.get("scenario", ""))
        try:
            spec = EnvSpec.from_scenario(scen)
        except (ValueError, OSError, KeyError, TypeError):
            spec = None
        return spec if spec is not None and spec.obs_dim == self.obs_dim else EnvSpec(obs_dim=self.obs_dim,
                                                                                      scenario=scen)

    def act(self, obs: np.ndarray, state: dict[str, np.ndarray], explore: bool = False,
            world: Any = None) -> tuple[Any, dict[str, np.ndarray]]:
        """Batched (N, W) -> (int64 actions (N,), state); single (W,) -> (int, state), as our agents' ``act``."""
        batch = np.asarray(obs, dtype=np.float32)
        single = batch.ndim == 1
        if single:
            batch = batch[None]
        if batch.ndim != 2 or batch.shape[1] != self.obs_dim:
            raise ValueError(f"{self.algo} model takes observations of {self.obs_dim} numbers (N, {self.obs_dim}) "
                             f"or ({self.obs_dim},), got shape {np.shape(obs)}")
        frames = push_frames(state["frames"], batch, state["fresh"])
        x = frames.reshape(batch.shape[0], -1)
        new = {"frames": frames, "fresh": np.zeros(batch.shape[0], dtype=bool)}
        if self.recurrent:
            actions, (h, c) = self.model.predict(x, state=(state["lstm_h"], state["lstm_c"]),
                                                 episode_start=state["fresh"], deterministic=not explore)
            new["lstm_h"], new["lstm_c"] = np.asarray(h, dtype=np.float32), np.asarray(c, dtype=np.float32)
        else:
            actions, _ = self.model.predict(x, deterministic=not explore)
        a = np.asarray(actions, dtype=np.int64).reshape(batch.shape[0])
        return (int(a[0]) if single else a), new


__all__ = ["PEER_ALGOS", "PEER_FORMAT", "CONFIG_CLASSES", "SB3PPOConfig", "SB3RecurrentPPOConfig", "SB3QRDQNConfig",
           "make_config", "from_mapping", "validate", "check_budget", "push_frames", "make_vec_env", "run", "load",
           "is_peer_dir", "PeerPolicy"]
