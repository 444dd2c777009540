"""The training loop: N envs of the native batched env, one agent, metrics, checkpoints, resume.

    env i of a run with seed S is seeded S * 1000 + i (evaluation uses seeds >= 1_000_000)
    every vector step: batched act -> env.step -> store -> learn -> reset the ended envs' state
    a row of metrics.csv per finished episode, in the order episodes finish (env index breaks ties)

The env runs with ``autoreset_mode="same_step"``: an ended env is reset inside the step and its
true last observation is ``info["final_obs"]``, which is what the stored transition gets. So there
is no autoreset transition at all, and nothing crosses an episode boundary.

Checkpoints (every ``checkpoint_every`` episodes, at the end, and on Ctrl-C) hold everything the
run depends on: networks, targets, Adam moments, replay, RNG states, schedules, the env's exact
state, the agents' acting state and the half-finished episodes' sums. A resumed run therefore
continues bit for bit: its metrics.csv equals an uninterrupted run's, wall_time aside.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents import checkpoint as ckpt
from uavnav.agents import config as C

BASE_COLUMNS = ("episode", "env", "return", "reward_avoid", "reward_acquire", "reward_packed", "collisions",
                "reached", "frames", "success", "epsilon")
"""metrics.csv columns every algorithm writes (then its extra columns, then wall_time)."""
SEED_STRIDE = 1000
"""Training env i of a run with seed S is seeded S * SEED_STRIDE + i."""


def make_env(scenario: Any, num_envs: int, **overrides: Any):
    """The native batched training env (same-step autoreset)."""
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
        eval_every: int = 0) -> dict[str, Any]:
    """Train until ``episodes`` episodes have finished; returns a summary (``rows``: the per-episode dicts).

    Either pass a built ``agent`` or an ``algo`` (with an optional ``config``: a config object, a dict
    or a TOML path). ``out``: the run directory (``metrics.csv``, ``config.toml``, ``model/``, ``tb/``);
    it must not exist yet (or be empty) unless ``resume``. ``env``: an env to use instead of the native one
    (tests); ``stop(progress)`` is polled after every step (like Ctrl-C: checkpoint and return);
    ``max_env_steps``: stop after that many frames (benchmarks; no checkpoint).
    ``evaluate(agent) -> dict`` is called every ``eval_every`` episodes (and at the end); each result, with
    ``episode``, ``env_steps``, ``wall_time`` and ``train_wall_time`` (the run's wall time less the time spent
    evaluating), is a row of ``DIR/evals.csv`` and of the summary's ``evals``.

    The run directory is locked for the whole run (:class:`RunLock`: a second run into it is a ValueError at
    once). A new run that fails (an OSError such as a full disk, or any other exception) before its first
    checkpoint leaves no files behind, so that it never blocks a retry; a resumed run's files are kept.
    """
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
    kw = dict(algo=algo, scenario=scenario, episodes=episodes, seed=seed, config=config, resume=resume,
              num_envs=num_envs, checkpoint_every=checkpoint_every, tensorboard=tensorboard, progress=progress,
              env=env, stop=stop, max_env_steps=max_env_steps, log=log, evaluate=evaluate, eval_every=eval_every)
    if out is None:
        if resume:
            raise ValueError("--resume needs a run directory (--out)")
        return _train(agent, out_dir=None, **kw)
    out_dir = Path(out)
    if resume and not _has_checkpoint(out_dir):
        raise ValueError(f"nothing to resume in {str(out_dir)!r}: it has no model/ checkpoint")
    if not resume and out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {str(out_dir)!r} exists and is not a directory")
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with RunLock(out_dir):
            if not resume and _killed_start(out_dir):
                (log or (lambda msg: print(msg, file=sys.stderr, flush=True)))(
                    f"note: reusing {str(out_dir)!r}: the run started there ended before its first episode")
                _clear_failed_start(out_dir)
            if not resume and any(p.name != LOCK_NAME for p in out_dir.iterdir()):
                if (out_dir / "config.toml").is_file() and not _has_checkpoint(out_dir):
                    raise ValueError(f"run directory {str(out_dir)!r} holds a run that ended without a checkpoint "
                                     f"({_rows_in(out_dir / 'metrics.csv')} episodes in metrics.csv), which "
                                     "--resume cannot continue; remove the directory to start over, or choose "
                                     "another --out")
                raise ValueError(f"run directory {str(out_dir)!r} already exists and is not empty; "
                                 "pass --resume to continue it, or choose another --out")
            try:
                return _train(agent, out_dir=out_dir, **kw)
            except BaseException:
                if not resume and not _has_checkpoint(out_dir):
                    _clear_failed_start(out_dir)      # a new run with no checkpoint: nothing to keep
                raise
    except BaseException:
        if created:
            _rmdir_if_empty(out_dir)
        raise


def _train(agent: Any, *, algo: str | None, scenario: Any, episodes: int, seed: int, out_dir: Path | None,
           config: Any, resume: bool, num_envs: int, checkpoint_every: int, tensorboard: bool, progress: bool,
           env: Any, stop: Callable[[dict], bool] | None, max_env_steps: int | None,
           log: Callable[[str], None] | None, evaluate: Callable[[Any], dict] | None,
           eval_every: int) -> dict[str, Any]:
    """The body of :func:`run` (arguments checked, ``out_dir`` locked and checked by it)."""
    from uavnav.agents import make_agent
    from uavnav.agents.base import torch_threads
    from uavnav.agents.features import check_obs_width, env_obs_width

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    run_json: dict[str, Any] | None = None
    run_arrays: dict[str, np.ndarray] | None = None
    scen_name = scenario if isinstance(scenario, str) else getattr(scenario, "name", str(scenario))

    if resume:
        assert out_dir is not None
        agent, run_json, run_arrays = _load_run(out_dir, algo, scen_name, seed, num_envs, config)
    else:
        if agent is None:
            if algo is None:
                raise ValueError("give an agent or an algo")
            agent = make_agent(algo, scenario, config, seed=seed)
        elif algo is not None and algo != agent.algo:
            raise ValueError(f"agent is {agent.algo!r}, algo={algo!r}")
    torch_threads(agent.config.torch_threads)
    agent.ensure_training()
    if episodes <= agent.episodes and run_json is not None:
        log(f"run already has {agent.episodes} episodes (>= {episodes}); nothing to do")
    if env is None:
        env = make_env(scenario, num_envs)
    n = env.num_envs
    width = env_obs_width(env)
    if width is not None:
        check_obs_width(agent.spec, width)          # e.g. resuming with another num_sectors
    if run_json is None:
        check_budget(agent.config, episodes, n, _max_frames(env, agent))
    columns = BASE_COLUMNS + tuple(agent.extra_columns) + ("wall_time",)

    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        if run_json is None:
            _write_config_toml(out_dir / "config.toml", agent, scen_name, episodes, seed, n, checkpoint_every)
    metrics = Metrics(None if out_dir is None else out_dir / "metrics.csv", columns,
                      keep_rows=None if run_json is None else int(run_json["episodes_done"]))

    # ------------------------------------------------------------------ start or restore the run
    acc_keys = ("return", "reward_avoid", "reward_acquire")
    if run_json is None:
        obs, _ = env.reset(seed=seed * SEED_STRIDE)
        state = agent.initial_state(n)
        agent.on_reset(obs, np.ones(n, dtype=bool))
        acc = {k: np.zeros(n) for k in acc_keys}
        episodes_done = agent.episodes
        wall_before = 0.0
    else:
        from uavnav.envs.vector import load_vector_state

        assert run_arrays is not None
        load_vector_state(env.unwrapped if hasattr(env, "unwrapped") else env,
                          {k[4:]: v for k, v in run_arrays.items() if k.startswith("env.")}, run_json["env"])
        obs = np.array(run_arrays["obs"])
        state = {k[4:]: np.array(v) for k, v in run_arrays.items() if k.startswith("act.")}
        acc = {k: np.array(run_arrays[f"acc.{k}"], dtype=np.float64) for k in acc_keys}
        episodes_done = int(run_json["episodes_done"])
        wall_before = float(run_json["wall_time"])

    recent: deque = deque(metrics.tail, maxlen=100)     # the whole run's last 100 episodes, a resume's included
    tb = _tensorboard(out_dir) if tensorboard and out_dir is not None else None
    bar = _progress(progress, episodes, episodes_done)
    t0 = time.perf_counter()
    steps_at_start = agent.env_steps
    stats_sum: dict[str, float] = {}
    stats_n = 0
    interrupted = False
    last_ckpt = episodes_done
    last_post = 0.0
    last_eval = episodes_done
    evals: list[dict[str, Any]] = []
    eval_wall = float(run_json.get("eval_wall_time", 0.0)) if run_json is not None else 0.0

    def run_eval() -> None:
        nonlocal eval_wall
        t_eval = time.perf_counter()
        res = evaluate(agent)
        eval_wall += time.perf_counter() - t_eval
        row = {"episode": episodes_done, "env_steps": int(agent.env_steps), "wall_time": round(wall(), 3),
               "train_wall_time": round(wall() - eval_wall, 3), **res}
        evals.append(row)
        if out_dir is not None:
            _append_csv(out_dir / "evals.csv", row)
        log(f"evaluation at episode {episodes_done}: " + ", ".join(f"{k} {v}" for k, v in res.items()))

    def wall() -> float:
        return wall_before + time.perf_counter() - t0

    def save() -> None:
        if out_dir is None:
            return
        metrics.flush(force=True)
        _save_run(out_dir, agent, env, obs, state, acc, episodes_done, wall(), seed, scen_name, n, episodes,
                  eval_wall)

    import torch

    try:
        with _Interrupt() as intr:
            while episodes_done < episodes:
                eps = agent.epsilon
                with torch.no_grad():
                    actions, new_state, rec = agent.policy_step(obs, state, eps)
                agent.label(rec, obs, actions, env)      # before the step: labels of the frame acted on
                next_obs, reward, terminated, truncated, info = env.step(actions)
                ended = terminated | truncated
                true_next = next_obs
                if ended.any():
                    true_next = next_obs.copy()
                    fm = info["_final_obs"]
                    true_next[fm] = np.stack(info["final_obs"][fm]) if info["final_obs"].dtype == object \
                        else info["final_obs"][fm]
                agent.observe(rec, actions, reward, true_next, terminated, truncated, info, new_state)
                st = agent.update(ended)
                if st:
                    for k, v in st.items():
                        stats_sum[k] = stats_sum.get(k, 0.0) + v
                    stats_n += 1
                acc["return"] += reward
                acc["reward_avoid"] += info["reward_avoid"]
                acc["reward_acquire"] += info["reward_acquire"]
                if ended.any():
                    idx = np.flatnonzero(ended)
                    em = info["episode_metrics"]
                    extra = agent.episode_stats(idx)
                    for j, i in enumerate(idx):
                        if episodes_done >= episodes:
                            break
                        episodes_done += 1
                        agent.episodes = episodes_done
                        row = {"episode": episodes_done, "env": int(i),
                               "return": float(acc["return"][i]), "reward_avoid": float(acc["reward_avoid"][i]),
                               "reward_acquire": float(acc["reward_acquire"][i]),
                               "reward_packed": float(extra["reward_packed"][j]) if "reward_packed" in extra else "",
                               "collisions": int(em["collisions"][i]), "reached": bool(em["reached"][i]),
                               "frames": int(em["frames"][i]), "success": bool(em["success"][i]),
                               "epsilon": eps, "wall_time": round(wall(), 3)}
                        for k in agent.extra_columns:
                            row[k] = float(extra[k][j])
                        metrics.add(row)
                        recent.append((row["success"], row["return"]))
                    for k in acc_keys:
                        acc[k][idx] = 0.0
                    new_state = agent.reset_state(new_state, ended)
                    agent.on_reset(next_obs, ended)
                obs, state = next_obs, new_state
                agent.metadata["episodes"] = episodes_done

                now = time.perf_counter()
                if tb is not None and stats_n >= 200:
                    for k, v in stats_sum.items():
                        tb.add_scalar(k, v / stats_n, agent.env_steps)
                    tb.add_scalar("train/epsilon", eps, agent.env_steps)
                    if recent:
                        tb.add_scalar("train/success_100", float(np.mean([s for s, _ in recent])), agent.env_steps)
                        tb.add_scalar("train/return_100", float(np.mean([r for _, r in recent])), agent.env_steps)
                    stats_sum, stats_n = {}, 0
                if bar is not None and ended.any():
                    bar.update(min(episodes_done, episodes) - bar.n)
                    if now - last_post > 0.5 and recent:
                        sps = (agent.env_steps - steps_at_start) / max(now - t0, 1e-9)
                        bar.set_postfix(success=f"{np.mean([s for s, _ in recent]):.2f}",
                                        reward=f"{np.mean([r for _, r in recent]):.1f}", steps_s=f"{sps:.0f}",
                                        refresh=False)
                        last_post = now
                metrics.flush()
                if episodes_done // checkpoint_every > last_ckpt // checkpoint_every and episodes_done < episodes:
                    save()
                    last_ckpt = episodes_done
                if (evaluate is not None and eval_every and episodes_done // eval_every > last_eval // eval_every
                        and episodes_done < episodes):
                    run_eval()
                    last_eval = episodes_done
                if intr.flag or (stop is not None and stop({"episodes": episodes_done, "env_steps": agent.env_steps})):
                    interrupted = True
                    break
                if max_env_steps is not None and agent.env_steps - steps_at_start >= max_env_steps:
                    break
            if evaluate is not None and not interrupted and episodes_done > last_eval:
                run_eval()
            if max_env_steps is None or interrupted:
                save()
    finally:
        metrics.close()
        if bar is not None:
            bar.close()
        if tb is not None:
            tb.close()
    elapsed = time.perf_counter() - t0
    frames = agent.env_steps - steps_at_start
    rows = metrics.rows
    last = [{"success": sc, "return": r} for sc, r in metrics.tail] + rows
    last = last[-100:]
    if interrupted and out_dir is not None:
        log(f"interrupted after {episodes_done} episodes; checkpoint saved to {str(out_dir / 'model')!r} "
            f"(continue with --resume)")
    return {
        "algo": agent.algo, "scenario": scen_name, "seed": seed, "episodes": episodes_done,
        "interrupted": interrupted, "env_steps": frames, "wall_s": round(elapsed, 3),
        "total_wall_s": round(wall(), 3),
        "steps_per_s": round(frames / elapsed, 1) if elapsed > 0 else None,
        "success_last_100": float(np.mean([r["success"] for r in last])) if last else None,
        "return_last_100": float(np.mean([r["return"] for r in last])) if last else None,
        "out": None if out_dir is None else str(out_dir), "rows": rows, "agent": agent, "evals": evals,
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
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(C.to_toml(agent.algo, agent.config, header))
    os.replace(tmp, path)


def _save_run(out_dir: Path, agent, env, obs, state, acc, episodes_done: int, wall: float, seed: int,
              scenario: str, n: int, episodes: int, eval_wall: float = 0.0) -> None:
    from uavnav.envs.vector import vector_state

    env_arrays, env_meta = vector_state(env.unwrapped if hasattr(env, "unwrapped") else env)
    arrays = {f"env.{k}": v for k, v in env_arrays.items()}
    arrays["obs"] = obs
    arrays.update({f"act.{k}": v for k, v in state.items()})
    arrays.update({f"acc.{k}": v for k, v in acc.items()})
    run_json = {"episodes_done": episodes_done, "wall_time": wall, "eval_wall_time": eval_wall, "seed": seed,
                "scenario": scenario,
                "num_envs": n, "episodes_target": episodes, "env": env_meta, "state_keys": sorted(state)}
    agent.save(out_dir / "model", extra_files={"run.safetensors": arrays, "run.json": run_json},
               extra_meta={"episodes": episodes_done, "num_envs": n})


def _load_run(out_dir: Path, algo: str | None, scenario: str, seed: int, n: int, config: Any):
    from uavnav.agents import load

    names = (ckpt.WEIGHTS, "config.json", "target.safetensors", "optimizer.safetensors", "replay.safetensors",
             "training.json", "run.safetensors", "run.json")
    d, meta, files = ckpt.read_model_dir(out_dir, names)
    if algo is not None and meta.get("algo") != algo:
        raise ValueError(f"{str(d)!r} holds a {meta.get('algo')!r} run, not {algo!r}; nothing was changed")
    rj = files["run.json"]
    for key, want in (("scenario", scenario), ("seed", seed), ("num_envs", n)):
        if rj.get(key) != want:
            raise ValueError(f"{str(d)!r} was trained with {key}={rj.get(key)!r}; resume it with the same "
                             f"value (got {want!r}); nothing was changed")
    agent = load(d, algo=meta.get("algo"), _files=files, _meta=meta)
    if config is not None:
        want_cfg = _as_config(agent.algo, config)
        if C.to_dict(want_cfg) != C.to_dict(agent.config):
            raise ValueError("--config differs from the config of the run being resumed; omit it to resume")
    agent.load_training_files(files, files["training.json"])
    agent.episodes = int(rj["episodes_done"])
    agent.metadata["episodes"] = agent.episodes
    return agent, rj, files["run.safetensors"]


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
