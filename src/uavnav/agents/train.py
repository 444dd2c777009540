"""The training loop: N envs of the native batched env, one agent, metrics, checkpoints, resume.

    env i of a run with seed S is seeded S * 1000 + i (evaluation uses seeds >= 1_000_000)
    every vector step t: plan the gradient steps of step t-1 (batches from replay) and hand them to the learner
    -> batched act -> env.step -> store -> reset the ended envs' state -> collect the gradient steps
    (uavnav.agents.learner: in a learner process they run while step t acts, steps and stores)
    a row of metrics.csv per finished episode, in the order episodes finish (env index breaks ties)
    the step that reaches ``episodes`` may end more episodes (other envs): those rows are held back, kept
    in the checkpoint, and a resume records them first, as an uninterrupted longer run would

The env runs with ``autoreset_mode="same_step"``: an ended env is reset inside the step and its
true last observation is ``info["final_obs"]``, which is what the stored transition gets. So there
is no autoreset transition at all, and nothing crosses an episode boundary.

Checkpoints (every ``checkpoint_every`` episodes, at the end, and on Ctrl-C) hold everything the
run depends on: networks, targets, Adam moments, replay, RNG states, schedules, the env's exact
state, the agents' acting state, the half-finished episodes' sums and the rows held back. A resumed run
therefore continues bit for bit: its metrics.csv equals an uninterrupted run's, wall_time aside. A checkpoint
is taken between vector steps, when no gradient step is in flight, with the learner's targets and optimizer
state brought back first.
"""

from __future__ import annotations

import contextlib
import csv
import os
import shutil
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents import checkpoint as ckpt
from uavnav.agents import config as C
from uavnav.agents.learner import make_learner
from uavnav.agents.learner import resolve as resolve_learner
from uavnav.fileio import write_text_atomic

BASE_COLUMNS = ("episode", "env", "return", "reward_avoid", "reward_acquire", "reward_packed", "collisions",
                "reached", "frames", "success", "epsilon")
"""metrics.csv columns every algorithm writes (then its extra columns, then wall_time)."""
SEED_STRIDE = 1000
"""Training env i of a run with seed S is seeded S * SEED_STRIDE + i."""


def make_env(scenario: Any, num_envs: int, uavs: int | None = None, share_range: float | None = None,
             **overrides: Any):
    """The native batched training env (same-step autoreset); with ``uavs`` N, the swarm's: ``num_envs`` UAV rows
    of ``num_envs // N`` respawning airspaces (:class:`uavnav.swarm.training.SwarmVectorEnv`; ``share_range``: the
    UAVs share their echoes, which the loop hands to the agent's front end)."""
    if uavs is not None:
        from uavnav.swarm.training import SwarmVectorEnv

        return SwarmVectorEnv(num_envs, scenario, uavs, share_range=share_range, **overrides)
    if share_range is not None:
        raise ValueError("share_range needs uavs (--share-range needs --uavs N): echoes are shared among the UAVs "
                         "of one airspace")
    import gymnasium as gym

    import uavnav.envs  # noqa: F401  (registers the id)
    from uavnav.envs import ENV_ID

    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", scenario=scenario,
                        mode="training", autoreset_mode="same_step", **overrides)


class _Interrupt:
    """Turns the first SIGINT into a flag the loop checks after a complete step (a second one aborts)."""

    def __init__(self) -> None:
        self.flag = False
        self.prev: Any = None

    def __enter__(self) -> _Interrupt:
        if threading.current_thread() is threading.main_thread():
            self.prev = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.flag:
            raise KeyboardInterrupt
        self.flag = True

    def __exit__(self, *exc) -> None:
        if self.prev is not None:
            signal.signal(signal.SIGINT, self.prev)


class Metrics:
    """metrics.csv, appended a row per episode (flushed at checkpoints and every second)."""

    def __init__(self, path: Path | None, columns: tuple[str, ...], keep_rows: int | None) -> None:
        self.path, self.columns = path, columns
        self.rows: list[dict[str, Any]] = []
        self.tail: list[tuple[bool, float]] = []
        """(success, return) of the last (up to 100) rows kept from before a resume, oldest first."""
        self._f = None
        self._last_flush = time.monotonic()
        if path is None:
            return
        if keep_rows is not None and keep_rows > 0 and not path.exists():
            raise ValueError(f"cannot resume: {str(path)!r} is missing, and the checkpoint in model/ has "
                             f"{keep_rows} episodes; restore the file or start a new run")
        if keep_rows is not None and path.exists():          # resume: drop rows after the checkpoint
            with open(path, newline="") as f:
                lines = list(csv.reader(f))
            if not lines or tuple(lines[0]) != columns:
                raise ValueError(f"{str(path)!r} does not have the columns this run writes")
            kept = lines[1: keep_rows + 1]
            if len(kept) < keep_rows or (kept and kept[-1][0] != str(keep_rows)):
                last = kept[-1][0] if kept else "none"
                raise ValueError(f"cannot resume: {str(path)!r} has {len(lines) - 1} episode rows (last episode "
                                 f"{last}), fewer than the {keep_rows} episodes of the checkpoint in model/; "
                                 "restore the file or start a new run")
            i_success, i_return = columns.index("success"), columns.index("return")
            self.tail = [(row[i_success] in ("1", "True"), float(row[i_return])) for row in kept[-100:]]
            with open(path, "w", newline="") as f:
                csv.writer(f).writerows(lines[: keep_rows + 1])
            self._f = open(path, "a", newline="")
        else:
            self._f = open(path, "w", newline="")
            csv.writer(self._f).writerow(columns)
        self._w = csv.writer(self._f)

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if self._f is not None:
            self._w.writerow([_fmt(row.get(k, "")) for k in self.columns])

    def flush(self, force: bool = False) -> None:
        if self._f is not None and (force or time.monotonic() - self._last_flush > 1.0):
            self._f.flush()
            os.fsync(self._f.fileno())
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._f is not None:
            self.flush(force=True)
            self._f.close()
            self._f = None


def _fmt(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return v


def run(agent: Any = None, *, algo: str | None = None, scenario: Any = "convergence", episodes: int,
        seed: int = 0, out: str | Path | None = None, config: Any = None, resume: bool = False,
        num_envs: int = 16, checkpoint_every: int = 100, tensorboard: bool = False, progress: bool = False,
        env: Any = None, stop: Callable[[dict], bool] | None = None, max_env_steps: int | None = None,
        log: Callable[[str], None] | None = None, evaluate: Callable[[Any], dict] | None = None,
        eval_every: int = 0, uavs: int | None = None, share_range: float | None = None,
        learner: str = "auto") -> dict[str, Any]:
    """Train until ``episodes`` episodes have finished; returns a summary (``rows``: the per-episode dicts).

    Either pass a built ``agent`` or an ``algo`` (with an optional ``config``: a config object, a dict
    or a TOML path). ``out``: the run directory (``metrics.csv``, ``config.toml``, ``model/``, ``tb/``);
    it must not exist yet (or be empty) unless ``resume``. ``env``: an env to use instead of the native one
    (tests); ``stop(progress)`` is polled after every step (like Ctrl-C: checkpoint and return);
    ``max_env_steps``: stop after that many frames (benchmarks; no checkpoint).
    ``evaluate(agent) -> dict`` is called every ``eval_every`` episodes (and at the end); each result, with
    ``episode``, ``env_steps``, ``wall_time`` and ``train_wall_time`` (the run's wall time less the time spent
    evaluating), is a row of ``DIR/evals.csv`` and of the summary's ``evals``. ``uavs`` N: train in the swarm,
    one row per UAV of respawning airspaces of N UAVs (parameter sharing; :func:`make_env`), ``num_envs`` rows;
    ``share_range``: they share their echoes. The model's metadata records both; a resume must give the same.
    ``learner``: where the gradient steps run, "inline" or in a learner process beside the loop ("process"; "auto":
    where a spare core exists); both give the same run bit for bit (:mod:`uavnav.agents.learner`).

    The run directory is locked for the whole run (:class:`RunLock`: a second run into it is a ValueError at
    once). A new run that fails (an OSError such as a full disk, or any other exception) before its first
    checkpoint leaves no files behind, so that it never blocks a retry; a resumed run's files are kept.
    """
    _check_run_args(episodes, num_envs, seed, checkpoint_every, eval_every)
    resolve_learner(learner)          # a bad mode fails before anything is written
    log = log or _stderr_log
    with _run_dir(out, resume, log) as out_dir:
        r = _start(agent, algo=algo, scenario=scenario, episodes=episodes, seed=seed, out_dir=out_dir,
                   config=config, resume=resume, num_envs=num_envs, checkpoint_every=checkpoint_every,
                   tensorboard=tensorboard, progress=progress, env=env, stop=stop, max_env_steps=max_env_steps,
                   log=log, evaluate=evaluate, eval_every=eval_every, swarm=_swarm_args(uavs, share_range),
                   learner=learner)
        with contextlib.closing(r), _Interrupt() as intr:
            while r.episodes_done < episodes:
                _plan(r)       # the previous step's gradient steps: they run while this step acts and stores
                # One epsilon per vector step (the schedule's value now); each agent draws its exploration
                # coin per env from it (Agent.explore_mask), never one coin for the whole batch.
                eps = r.agent.epsilon
                actions, new_state, rec = _act(r, eps)
                next_obs, reward, terminated, truncated, info = r.env.step(actions)
                ended = terminated | truncated
                _store(r, rec, actions, reward, next_obs, terminated, truncated, info, new_state)
                new_state = _end_episodes(r, ended, reward, info, next_obs, new_state, eps)
                r.obs, r.state = next_obs, new_state
                r.agent.metadata["episodes"] = r.episodes_done
                _log(r, ended, eps)
                _learn(r, ended)       # the gradient steps planned above are done: nothing is in flight now
                _checkpoint_if_due(r)
                _evaluate_if_due(r)
                if _should_stop(r, intr):      # Ctrl-C and stop() only after a complete step
                    break
            _finish(r)
        return _summary(r)


# ------------------------------------------------------------------------- run: checks and directory
def _stderr_log(msg: str) -> None:
    """The default ``log``: one line to stderr, flushed."""
    print(msg, file=sys.stderr, flush=True)


def _check_run_args(episodes: Any, num_envs: Any, seed: Any, checkpoint_every: int, eval_every: Any) -> None:
    """ValueError for an argument of :func:`run` out of its range."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 or seed * SEED_STRIDE + num_envs > 1_000_000:
        raise ValueError(f"seed must be an integer in 0..{(1_000_000 - num_envs) // SEED_STRIDE} "
                         f"(training seeds stay below the evaluation seeds), got {seed!r}")
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    if isinstance(eval_every, bool) or not isinstance(eval_every, int) or eval_every < 0:
        raise ValueError(f"eval_every must be a non-negative integer, got {eval_every!r}")


@contextlib.contextmanager
def _run_dir(out: str | Path | None, resume: bool, log: Callable[[str], None]) -> Iterator[Path | None]:
    """The run directory, checked and locked while the run writes it (None without ``out``).

    A new run that fails before its first checkpoint leaves nothing behind (a folder it created is removed).
    """
    if out is None:
        if resume:
            raise ValueError("--resume needs a run directory (--out)")
        yield None
        return
    out_dir = Path(out)
    if resume and not _has_checkpoint(out_dir):
        raise ValueError(f"nothing to resume in {str(out_dir)!r}: it has no model/ checkpoint")
    if not resume and out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {str(out_dir)!r} exists and is not a directory")
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with RunLock(out_dir):
            if not resume:
                _check_new_run_dir(out_dir, log)
            try:
                yield out_dir
            except BaseException:
                if not resume and not _has_checkpoint(out_dir):
                    _clear_failed_start(out_dir)      # a new run with no checkpoint: nothing to keep
                raise
    except BaseException:
        if created:
            _rmdir_if_empty(out_dir)
        raise


def _check_new_run_dir(out_dir: Path, log: Callable[[str], None]) -> None:
    """A new run's (locked) directory must be empty, or hold only what a run killed before its first episode left."""
    if _killed_start(out_dir):
        log(f"note: reusing {str(out_dir)!r}: the run started there ended before its first episode")
        _clear_failed_start(out_dir)
    if any(p.name != LOCK_NAME for p in out_dir.iterdir()):
        if (out_dir / "config.toml").is_file() and not _has_checkpoint(out_dir):
            raise ValueError(f"run directory {str(out_dir)!r} holds a run that ended without a checkpoint "
                             f"({_rows_in(out_dir / 'metrics.csv')} episodes in metrics.csv), which "
                             "--resume cannot continue; remove the directory to start over, or choose "
                             "another --out")
        raise ValueError(f"run directory {str(out_dir)!r} already exists and is not empty; "
                         "pass --resume to continue it, or choose another --out")


# ------------------------------------------------------------------------------- run: set up
_ACC_KEYS = ("return", "reward_avoid", "reward_acquire")
"""The per-env sums of the half-finished episodes (metrics.csv columns; saved in checkpoints)."""


@dataclass(eq=False)
class _Run:
    """What a training run carries from one vector step to the next: the checkpoint's part, then the logging's."""

    agent: Any
    env: Any
    out_dir: Path | None
    metrics: Metrics
    scen_name: str
    seed: int
    episodes: int
    checkpoint_every: int
    stop: Callable[[dict], bool] | None
    max_env_steps: int | None
    log: Callable[[str], None]
    evaluate: Callable[[Any], dict] | None
    eval_every: int
    obs: np.ndarray
    state: dict[str, np.ndarray]
    acc: dict[str, np.ndarray]
    episodes_done: int
    wall_before: float
    eval_wall: float
    recent: deque
    """The whole run's last 100 episodes, (success, return), a resume's included."""
    tb: Any
    bar: Any
    t0: float
    steps_at_start: int
    stats_sum: dict[str, float] = field(default_factory=dict)
    stats_n: int = 0
    interrupted: bool = False
    last_ckpt: int = 0
    last_post: float = 0.0
    last_eval: int = 0
    evals: list[dict[str, Any]] = field(default_factory=list)
    learner: Any = None
    """Where the gradient steps run (:mod:`uavnav.agents.learner`)."""
    last_ended: np.ndarray | None = None
    """The envs that ended in the last vector step, for its gradient steps' plan (None before the first step)."""
    pending: list[dict[str, Any]] = field(default_factory=list)
    """Rows of episodes that ended in the step that reached ``episodes``, beyond it (env order, no episode
    number yet): an uninterrupted longer run records them next, so the checkpoint keeps them for a resume."""

    def wall(self) -> float:
        """The run's wall time so far (a resumed run's earlier time included)."""
        return self.wall_before + time.perf_counter() - self.t0

    def save(self) -> None:
        """Checkpoint everything the run depends on into ``out_dir/model`` (nothing without ``out_dir``)."""
        if self.out_dir is None:
            return
        self.metrics.flush(force=True)
        self.learner.sync()
        _save_run(self.out_dir, self.agent, self.env, self.obs, self.state, self.acc, self.episodes_done,
                  self.wall(), self.seed, self.scen_name, self.env.num_envs, self.episodes, self.eval_wall,
                  self.pending, self.last_ended)

    def run_eval(self) -> None:
        """Evaluate the agent now: a row of the summary's evals and of ``evals.csv``, and a log line."""
        t_eval = time.perf_counter()
        res = self.evaluate(self.agent)
        self.eval_wall += time.perf_counter() - t_eval
        row = {"episode": self.episodes_done, "env_steps": int(self.agent.env_steps),
               "wall_time": round(self.wall(), 3), "train_wall_time": round(self.wall() - self.eval_wall, 3), **res}
        self.evals.append(row)
        if self.out_dir is not None:
            _append_csv(self.out_dir / "evals.csv", row)
        self.log(f"evaluation at episode {self.episodes_done}: " + ", ".join(f"{k} {v}" for k, v in res.items()))

    def close(self) -> None:
        """Stop the learner (its state back in the agent); close metrics.csv, the progress bar and TensorBoard."""
        if self.learner is not None:
            self.learner.close()
        self.metrics.close()
        if self.bar is not None:
            self.bar.close()
        if self.tb is not None:
            self.tb.close()


def _start(agent: Any, *, algo: str | None, scenario: Any, episodes: int, seed: int, out_dir: Path | None,
           config: Any, resume: bool, num_envs: int, checkpoint_every: int, tensorboard: bool, progress: bool,
           env: Any, stop: Callable[[dict], bool] | None, max_env_steps: int | None, log: Callable[[str], None],
           evaluate: Callable[[Any], dict] | None, eval_every: int, swarm: dict[str, Any] | None = None,
           learner: str = "auto") -> _Run:
    """Agent, env, config.toml and metrics.csv of a new or resumed run, its episodes started or restored."""
    from uavnav.agents.base import torch_threads

    scen_name = scenario if isinstance(scenario, str) else getattr(scenario, "name", str(scenario))
    agent, run_json, run_arrays = _get_agent(agent, algo, scenario, scen_name, seed, out_dir, config, resume,
                                             num_envs, swarm)
    torch_threads(agent.config.torch_threads)
    agent.ensure_training()
    if episodes <= agent.episodes and run_json is not None:
        log(f"run already has {agent.episodes} episodes (>= {episodes}); nothing to do")
    if swarm is not None:
        agent.metadata.update(swarm)
    if env is None:
        env = make_env(scenario, num_envs, **({} if swarm is None else _swarm_env_args(swarm)))
    _check_env(env, agent, episodes, new_run=run_json is None)
    columns = BASE_COLUMNS + tuple(agent.extra_columns) + ("wall_time",)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        if run_json is None:
            _write_config_toml(out_dir / "config.toml", agent, scen_name, episodes, seed, env.num_envs,
                               checkpoint_every)
    metrics = Metrics(None if out_dir is None else out_dir / "metrics.csv", columns,
                      keep_rows=None if run_json is None else int(run_json["episodes_done"]))
    obs, state, acc, episodes_done, wall_before = _begin_episodes(env, agent, seed, run_json, run_arrays)
    recent: deque = deque(metrics.tail, maxlen=100)
    tb = _tensorboard(out_dir) if tensorboard and out_dir is not None else None
    bar = _progress(progress, episodes, episodes_done)
    r = _Run(agent=agent, env=env, out_dir=out_dir, metrics=metrics, scen_name=scen_name, seed=seed,
             episodes=episodes, checkpoint_every=checkpoint_every, stop=stop, max_env_steps=max_env_steps,
             log=log, evaluate=evaluate, eval_every=eval_every, obs=obs, state=state, acc=acc,
             episodes_done=episodes_done, wall_before=wall_before,
             eval_wall=float(run_json.get("eval_wall_time", 0.0)) if run_json is not None else 0.0,
             recent=recent, tb=tb, bar=bar, t0=time.perf_counter(), steps_at_start=agent.env_steps,
             last_ckpt=episodes_done, last_eval=episodes_done, learner=make_learner(agent, learner),
             last_ended=None if run_arrays is None or "learn.ended" not in run_arrays
             else np.array(run_arrays["learn.ended"], dtype=bool))
    if run_json is not None:
        r.pending = [_row_from_json(row) for row in run_json.get("pending_rows", [])]
        _add_pending(r)
        r.last_ckpt = r.last_eval = r.episodes_done
    return r


def _get_agent(agent: Any, algo: str | None, scenario: Any, scen_name: str, seed: int, out_dir: Path | None,
               config: Any, resume: bool, num_envs: int,
               swarm: dict[str, Any] | None = None) -> tuple[Any, dict | None, dict[str, np.ndarray] | None]:
    """(agent, run.json, run arrays): the checkpoint's on resume (no run.json otherwise), else built or checked."""
    from uavnav.agents import make_agent

    if resume:
        assert out_dir is not None
        return _load_run(out_dir, algo, scen_name, seed, num_envs, config, swarm)
    if agent is None:
        if algo is None:
            raise ValueError("give an agent or an algo")
        agent = make_agent(algo, scenario, config, seed=seed)
    elif algo is not None and algo != agent.algo:
        raise ValueError(f"agent is {agent.algo!r}, algo={algo!r}")
    return agent, None, None


def _check_env(env: Any, agent: Any, episodes: int, new_run: bool) -> None:
    """The env's observations must fit the agent; a new run must be able to take a gradient step at all."""
    from uavnav.agents.features import check_obs_width, env_obs_width

    width = env_obs_width(env)
    if width is not None:
        check_obs_width(agent.spec, width)          # e.g. resuming with another num_sectors
    if new_run:
        check_budget(agent.config, episodes, env.num_envs, _max_frames(env, agent))


def _begin_episodes(env: Any, agent: Any, seed: int, run_json: dict | None,
                    run_arrays: dict[str, np.ndarray] | None) -> tuple[np.ndarray, dict, dict, int, float]:
    """(obs, acting state, reward sums, episodes done, wall time before) of a new run, or restored on resume."""
    n = env.num_envs
    if run_json is None:
        obs, _ = env.reset(seed=seed * SEED_STRIDE)
        state = agent.initial_state(n)
        agent.on_reset(obs, np.ones(n, dtype=bool))
        return obs, state, {k: np.zeros(n) for k in _ACC_KEYS}, agent.episodes, 0.0
    from uavnav.envs.vector import load_vector_state

    assert run_arrays is not None
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    env_arrays = {k[4:]: v for k, v in run_arrays.items() if k.startswith("env.")}
    if hasattr(base, "load_run_state"):          # the swarm env restores itself
        base.load_run_state(env_arrays, run_json["env"])
    else:
        load_vector_state(base, env_arrays, run_json["env"])
    obs = np.array(run_arrays["obs"])
    state = {k[4:]: np.array(v) for k, v in run_arrays.items() if k.startswith("act.")}
    acc = {k: np.array(run_arrays[f"acc.{k}"], dtype=np.float64) for k in _ACC_KEYS}
    return obs, state, acc, int(run_json["episodes_done"]), float(run_json["wall_time"])


# ------------------------------------------------------------------------ run: one vector step
def _act(r: _Run, eps: float) -> tuple[np.ndarray, dict, dict]:
    """(actions, next acting state, record for observe) of all envs in one forward pass, without gradients."""
    import torch

    current = getattr(r.env, "current_shared", None)      # a swarm env's echoes of the current observations
    if current is not None:
        r.agent.shared_echoes = current()
    with torch.no_grad():
        actions, new_state, rec = r.agent.policy_step(r.obs, r.state, eps)
    r.agent.label(rec, r.obs, actions, r.env)      # before the step: labels of the frame acted on
    return actions, new_state, rec


def _store(r: _Run, rec: dict, actions: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
           terminated: np.ndarray, truncated: np.ndarray, info: dict, new_state: dict) -> None:
    """Hand the step's transitions to the agent (its replay), an ended env's with its true last observation."""
    ended = terminated | truncated
    true_next = next_obs
    if ended.any():
        # Same-step autoreset: next_obs of an ended env is already the next episode's first observation.
        # The stored transition gets the true last one (final_obs), so the autoreset transition (last obs ->
        # next episode's first) never enters replay and nothing crosses an episode boundary.
        true_next = next_obs.copy()
        fm = info["_final_obs"]
        true_next[fm] = np.stack(info["final_obs"][fm]) if info["final_obs"].dtype == object \
            else info["final_obs"][fm]
    if "shared_points" in info:      # the echoes delivered with the true next observations (the next input's)
        r.agent.shared_echoes = {"points": info["shared_points"], "spread": info["shared_spread"],
                                 "valid": info["shared_valid"]}
    # terminated and truncated go in apart: only terminated (collision, boundary, target) zeroes the
    # bootstrap; a time-limit end (truncated) bootstraps from its own final_obs, never through the
    # truncation into the next episode.
    r.agent.observe(rec, actions, reward, true_next, terminated, truncated, info, new_state)


def _plan(r: _Run) -> None:
    """Plan the last vector step's gradient steps (their batches sampled now) and hand them to the learner."""
    if r.last_ended is not None:
        plan = r.agent.plan_update(r.last_ended)
        if plan:
            r.learner.submit(plan)


def _learn(r: _Run, ended: np.ndarray) -> None:
    """Collect the planned gradient step(s), if any; their scalars are summed for TensorBoard."""
    st = r.learner.collect()
    r.last_ended = ended
    if st:
        for k, v in st.items():
            r.stats_sum[k] = r.stats_sum.get(k, 0.0) + v
        r.stats_n += 1


def _end_episodes(r: _Run, ended: np.ndarray, reward: np.ndarray, info: dict, next_obs: np.ndarray,
                  new_state: dict, eps: float) -> dict:
    """Add the step's rewards; rows for the episodes that ended; returns the state with those envs reset."""
    r.acc["return"] += reward
    r.acc["reward_avoid"] += info["reward_avoid"]
    r.acc["reward_acquire"] += info["reward_acquire"]
    if not ended.any():
        return new_state
    idx = np.flatnonzero(ended)
    em = info["episode_metrics"]
    extra = r.agent.episode_stats(idx)
    _add_rows(r, idx, em, extra, eps)
    for k in _ACC_KEYS:
        r.acc[k][idx] = 0.0
    # Recurrent hidden states (and frame stacks, target memory) go back to their episode-start value
    # per env, only in the envs that ended; the others carry theirs on.
    new_state = r.agent.reset_state(new_state, ended)
    r.agent.on_reset(next_obs, ended)
    return new_state


def _add_rows(r: _Run, idx: np.ndarray, em: dict, extra: dict, eps: float) -> None:
    """A metrics.csv row per episode that ended in envs ``idx`` (env order). Those beyond ``episodes`` (ended in
    the step that reached it) go to ``r.pending``: the checkpoint keeps them and a resume records them first."""
    for j, i in enumerate(idx):
        acc = r.acc
        row = {"env": int(i),
               "return": float(acc["return"][i]), "reward_avoid": float(acc["reward_avoid"][i]),
               "reward_acquire": float(acc["reward_acquire"][i]),
               "reward_packed": float(extra["reward_packed"][j]) if "reward_packed" in extra else "",
               "collisions": int(em["collisions"][i]), "reached": bool(em["reached"][i]),
               "frames": int(em["frames"][i]), "success": bool(em["success"][i]), "epsilon": eps}
        for k in r.agent.extra_columns:
            row[k] = float(extra[k][j])
        r.pending.append(row)
    _add_pending(r)


def _add_pending(r: _Run) -> None:
    """Record the pending rows, oldest first, while the run has fewer than ``episodes`` episodes."""
    while r.pending and r.episodes_done < r.episodes:
        r.episodes_done += 1
        r.agent.episodes = r.episodes_done
        r.agent.metadata["episodes"] = r.episodes_done
        row = {"episode": r.episodes_done, **r.pending.pop(0), "wall_time": round(r.wall(), 3)}
        r.metrics.add(row)
        r.recent.append((row["success"], row["return"]))


_NONFINITE = {"nan": float("nan"), "inf": float("inf"), "-inf": float("-inf")}


def _row_to_json(row: dict[str, Any]) -> dict[str, Any]:
    """A pending row for run.json: its values exactly (JSON floats round-trip), NaN and infinities as strings."""
    return {k: (repr(v) if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}


def _row_from_json(row: dict[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`_row_to_json`."""
    return {k: (_NONFINITE[v] if isinstance(v, str) and v in _NONFINITE else v) for k, v in row.items()}


def _log(r: _Run, ended: np.ndarray, eps: float) -> None:
    """TensorBoard every 200 gradient steps, the progress bar when episodes end, metrics.csv each second."""
    now = time.perf_counter()
    if r.tb is not None and r.stats_n >= 200:
        _log_tensorboard(r, eps)
    if r.bar is not None and ended.any():
        _log_progress(r, now)
    r.metrics.flush()


def _log_tensorboard(r: _Run, eps: float) -> None:
    """The mean of the summed update scalars, epsilon and the last 100 episodes' means; the sums restart."""
    step = r.agent.env_steps
    for k, v in r.stats_sum.items():
        r.tb.add_scalar(k, v / r.stats_n, step)
    r.tb.add_scalar("train/epsilon", eps, step)
    if r.recent:
        r.tb.add_scalar("train/success_100", float(np.mean([s for s, _ in r.recent])), step)
        r.tb.add_scalar("train/return_100", float(np.mean([ret for _, ret in r.recent])), step)
    r.stats_sum, r.stats_n = {}, 0


def _log_progress(r: _Run, now: float) -> None:
    """Advance the progress bar; its success / reward / steps-per-second postfix at most every half second."""
    r.bar.update(min(r.episodes_done, r.episodes) - r.bar.n)
    if now - r.last_post > 0.5 and r.recent:
        sps = (r.agent.env_steps - r.steps_at_start) / max(now - r.t0, 1e-9)
        r.bar.set_postfix(success=f"{np.mean([s for s, _ in r.recent]):.2f}",
                          reward=f"{np.mean([ret for _, ret in r.recent]):.1f}", steps_s=f"{sps:.0f}",
                          refresh=False)
        r.last_post = now


def _checkpoint_if_due(r: _Run) -> None:
    """Checkpoint when a multiple of ``checkpoint_every`` episodes was passed (the end saves by itself)."""
    if r.episodes_done // r.checkpoint_every > r.last_ckpt // r.checkpoint_every and r.episodes_done < r.episodes:
        r.save()
        r.last_ckpt = r.episodes_done


def _evaluate_if_due(r: _Run) -> None:
    """Evaluate when a multiple of ``eval_every`` episodes was passed (the end evaluates by itself)."""
    if (r.evaluate is not None and r.eval_every and r.episodes_done // r.eval_every > r.last_eval // r.eval_every
            and r.episodes_done < r.episodes):
        r.run_eval()
        r.last_eval = r.episodes_done


def _should_stop(r: _Run, intr: _Interrupt) -> bool:
    """Ctrl-C or ``stop(progress)`` (the run is interrupted: checkpoint and return), or ``max_env_steps`` reached."""
    if intr.flag or (r.stop is not None and r.stop({"episodes": r.episodes_done, "env_steps": r.agent.env_steps})):
        r.interrupted = True
        return True
    return r.max_env_steps is not None and r.agent.env_steps - r.steps_at_start >= r.max_env_steps


def _finish(r: _Run) -> None:
    """The last evaluation (not after an interrupt) and the last checkpoint (not after ``max_env_steps``)."""
    if r.evaluate is not None and not r.interrupted and r.episodes_done > r.last_eval:
        r.run_eval()
    if r.max_env_steps is None or r.interrupted:
        r.save()


def _summary(r: _Run) -> dict[str, Any]:
    """What :func:`run` returns (and the log line of an interrupted run)."""
    elapsed = time.perf_counter() - r.t0
    frames = r.agent.env_steps - r.steps_at_start
    rows = r.metrics.rows
    last = [{"success": sc, "return": ret} for sc, ret in r.metrics.tail] + rows
    last = last[-100:]
    if r.interrupted and r.out_dir is not None:
        r.log(f"interrupted after {r.episodes_done} episodes; checkpoint saved to {str(r.out_dir / 'model')!r} "
              f"(continue with --resume)")
    return {
        "algo": r.agent.algo, "scenario": r.scen_name, "seed": r.seed, "episodes": r.episodes_done,
        "interrupted": r.interrupted, "env_steps": frames, "wall_s": round(elapsed, 3),
        "total_wall_s": round(r.wall(), 3),
        "steps_per_s": round(frames / elapsed, 1) if elapsed > 0 else None,
        "success_last_100": float(np.mean([row["success"] for row in last])) if last else None,
        "return_last_100": float(np.mean([row["return"] for row in last])) if last else None,
        "out": None if r.out_dir is None else str(r.out_dir), "rows": rows, "agent": r.agent, "evals": r.evals,
    }


# ----------------------------------------------------------------------------------- helpers
LOCK_NAME = ".uavnav-train.lock"
"""The lock file :class:`RunLock` holds in a run directory while a run writes it (removed at the end)."""


class RunLock:
    """An exclusive lock on a run directory: ``fcntl.flock`` on ``DIR/.uavnav-train.lock``, held while a run
    writes the directory. A second lock on it fails at once with a ValueError naming the directory (and the
    holder's pid). The kernel releases the lock of a process that dies, so a stale file never blocks a run;
    where ``fcntl`` does not exist (Windows) nothing is locked."""

    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory)
        self.path = self.dir / LOCK_NAME
        self.fd: int | None = None

    def __enter__(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            return self
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise OSError(f"cannot write in run directory {str(self.dir)!r}: {e.strerror or e}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.read(fd, 32).decode(errors="replace").strip()
                os.close(fd)
                raise ValueError(f"run directory {str(self.dir)!r} is in use by another training"
                                 + (f" (pid {holder})" if holder.isdigit() else "")
                                 + "; wait for it to end, or choose another --out") from None
            try:              # the previous holder may have removed the file between our open and flock
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                try:
                    os.ftruncate(fd, 0)
                    os.write(fd, f"{os.getpid()}\n".encode())
                except OSError:   # a full disk: the lock holds all the same
                    pass
                return self
            os.close(fd)

    def __exit__(self, *exc: Any) -> None:
        if self.fd is not None:
            try:
                os.unlink(self.path)
            except OSError:
                pass
            os.close(self.fd)
            self.fd = None


def _has_checkpoint(out_dir: Path) -> bool:
    return (out_dir / "model").exists() or (out_dir / "model.old").exists()


RUN_FILES = frozenset({"config.toml", "config.toml.tmp", "metrics.csv", "evals.csv", "tb", LOCK_NAME})
"""What a run writes into its directory besides the checkpoint (model/, model.old, .model.tmp-PID)."""


def _killed_start(out_dir: Path) -> bool:
    """Whether ``out_dir`` (locked by us) holds only what a run killed before its first episode leaves: no
    checkpoint, no other files, a metrics.csv without rows. Such a directory can be reused for a new run."""
    if _has_checkpoint(out_dir):
        return False
    names = {p.name for p in out_dir.iterdir()}
    if ("config.toml" not in names or "evals.csv" in names
            or any(n not in RUN_FILES and not n.startswith(".model.tmp-") for n in names)):
        return False
    return _rows_in(out_dir / "metrics.csv") == 0


def _rows_in(path: Path) -> int:
    """Rows of a CSV file after its header (0 if it does not exist)."""
    if not path.is_file():
        return 0
    with open(path, newline="") as f:
        return max(sum(1 for _ in csv.reader(f)) - 1, 0)


def _clear_failed_start(out_dir: Path) -> None:
    """Remove what a new run wrote into ``out_dir`` (it was empty when the run started), the lock aside."""
    for p in out_dir.iterdir():
        if p.name == LOCK_NAME:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            try:
                p.unlink()
            except OSError:
                pass


def _rmdir_if_empty(d: Path) -> None:
    try:
        d.rmdir()
    except OSError:
        pass


def _max_frames(env: Any, agent: Any) -> int | None:
    """The frame limit of the training env's episodes (the agent's spec where the env does not say)."""
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    t = getattr(getattr(base, "world", None), "max_frames", None)
    return t if t is not None else getattr(getattr(agent, "spec", None), "max_frames", None)


def check_budget(cfg: Any, episodes: int, num_envs: int, max_frames: int | None) -> None:
    """ValueError naming the fields if a new run of ``episodes`` episodes could never take a gradient step.

    The replay never holds more than ``buffer_size`` transitions, nor more than the run's frames: at most
    ``(episodes + num_envs) * max_frames`` (each env ends an episode every max_frames frames at the latest).
    """
    starts = getattr(cfg, "learning_starts", None)
    buffer = getattr(cfg, "buffer_size", None)
    if starts is None or buffer is None:
        return
    if starts > buffer:
        raise ValueError(f"config key 'learning_starts' ({starts}) is beyond buffer_size ({buffer}): the replay "
                         "never holds more than buffer_size transitions, so no gradient step would ever happen")
    need = max(starts, getattr(cfg, "batch_size", 0))
    if max_frames is not None and need > (episodes + num_envs) * max_frames:
        horizon = (episodes + num_envs) * max_frames
        what = "learning_starts" if starts >= need else "batch_size"
        raise ValueError(f"config key {what!r} ({need}) is beyond the most frames --episodes {episodes} can take "
                         f"with {num_envs} envs of at most {max_frames} frames ((episodes + num_envs) * max_frames "
                         f"= {horizon}): no gradient step would ever happen; lower {what} or train more episodes")


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    """Append one row to a CSV (header first if the file is new), flushed to disk."""
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
        f.flush()
        os.fsync(f.fileno())


def _write_config_toml(path: Path, agent, scenario: str, episodes: int, seed: int, n: int, every: int) -> None:
    header = (f"uavnav train --algo {agent.algo} --scenario {scenario} --episodes {episodes} --seed {seed} "
              f"--num-envs {n} --checkpoint-every {every}\nThe algorithm's full config; "
              "pass it back with --config to repeat the run.")
    write_text_atomic(path, C.to_toml(agent.algo, agent.config, header))


def _save_run(out_dir: Path, agent, env, obs, state, acc, episodes_done: int, wall: float, seed: int,
              scenario: str, n: int, episodes: int, eval_wall: float = 0.0,
              pending: list[dict[str, Any]] | None = None, last_ended: np.ndarray | None = None) -> None:
    from uavnav.envs.vector import vector_state

    base = env.unwrapped if hasattr(env, "unwrapped") else env
    env_arrays, env_meta = base.run_state() if hasattr(base, "run_state") else vector_state(base)
    arrays = {f"env.{k}": v for k, v in env_arrays.items()}
    arrays["obs"] = obs
    arrays.update({f"act.{k}": v for k, v in state.items()})
    arrays.update({f"acc.{k}": v for k, v in acc.items()})
    if last_ended is not None:
        arrays["learn.ended"] = last_ended
    run_json = {"episodes_done": episodes_done, "wall_time": wall, "eval_wall_time": eval_wall, "seed": seed,
                "scenario": scenario,
                "num_envs": n, "episodes_target": episodes, "env": env_meta, "state_keys": sorted(state),
                "pending_rows": [_row_to_json(row) for row in pending or ()]}
    swarm = {k: agent.metadata[k] for k in SWARM_KEYS if k in agent.metadata}
    run_json.update(swarm)
    agent.save(out_dir / "model", extra_files={"run.safetensors": arrays, "run.json": run_json},
               extra_meta={"episodes": episodes_done, "num_envs": n, **swarm})


def _load_run(out_dir: Path, algo: str | None, scenario: str, seed: int, n: int, config: Any,
              swarm: dict[str, Any] | None = None):
    from uavnav.agents import load_files

    names = (ckpt.WEIGHTS, "config.json", "target.safetensors", "optimizer.safetensors", "replay.safetensors",
             "training.json", "run.safetensors", "run.json")
    d, meta, files = ckpt.read_model_dir(out_dir, names)
    if algo is not None and meta.get("algo") != algo:
        raise ValueError(f"{str(d)!r} holds a {meta.get('algo')!r} run, not {algo!r}; nothing was changed")
    rj = files["run.json"]
    swarm = swarm or {}
    for key, want in (("scenario", scenario), ("seed", seed), ("num_envs", n),
                      *((k, swarm.get(k)) for k in SWARM_KEYS)):
        if rj.get(key) != want:
            raise ValueError(f"{str(d)!r} was trained with {key}={rj.get(key)!r}; resume it with the same "
                             f"value (got {want!r}); nothing was changed")
    agent = load_files(d, meta, files, algo=meta.get("algo"))
    if config is not None:
        want_cfg = _as_config(agent.algo, config)
        if C.to_dict(want_cfg) != C.to_dict(agent.config):
            raise ValueError("--config differs from the config of the run being resumed; omit it to resume")
    agent.load_training_files(files, files["training.json"])
    agent.metadata.update({k: rj[k] for k in SWARM_KEYS if k in rj})
    agent.episodes = int(rj["episodes_done"])
    agent.metadata["episodes"] = agent.episodes
    return agent, rj, files["run.safetensors"]


SWARM_KEYS = ("uavs", "share_range")
"""What a swarm run records in its model's meta.json and run.json: the UAVs per airspace and the share range (None,
metres, or "inf")."""


def _swarm_args(uavs: Any, share_range: Any) -> dict[str, Any] | None:
    """The swarm keys of a run (None for a single-UAV run); ValueError naming the argument that is out of range."""
    from uavnav.swarm.sharing import check_share_range

    if uavs is None:
        if share_range is not None:
            raise ValueError("share_range needs uavs (--share-range needs --uavs N): echoes are shared among the "
                             "UAVs of one airspace")
        return None
    if isinstance(uavs, bool) or not isinstance(uavs, (int, np.integer)) or uavs < 1:
        raise ValueError(f"uavs (--uavs) must be an integer >= 1, got {uavs!r}")
    try:
        share = check_share_range(share_range)
    except ValueError as e:
        raise ValueError(f"--share-range: {e}") from None
    return {"uavs": int(uavs), "share_range": None if share is None else "inf" if np.isinf(share) else share}


def _swarm_env_args(swarm: dict[str, Any]) -> dict[str, Any]:
    """:func:`make_env`'s keywords of a run's swarm keys."""
    share = swarm["share_range"]
    return {"uavs": swarm["uavs"], "share_range": None if share is None else float(share)}


def _as_config(algo: str, config: Any):
    if isinstance(config, C.CommonConfig):
        return config
    if isinstance(config, dict):
        return C.from_mapping(algo, config)
    return C.load_toml(algo, config)


def _tensorboard(out_dir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:  # pragma: no cover
        raise ValueError(f"--tensorboard needs the tensorboard package: {e}") from None
    return SummaryWriter(str(out_dir / "tb"))


def _progress(enabled: bool, total: int, initial: int):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="ep", dynamic_ncols=True, smoothing=0.05,
                mininterval=0.5, file=sys.stderr)


__all__ = ["run", "make_env", "BASE_COLUMNS", "SEED_STRIDE", "RunLock", "check_budget"]
