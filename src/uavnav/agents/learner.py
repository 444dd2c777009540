"""Where a training run's gradient steps run: here (``inline``) or in a learner process beside the loop (``process``).

The training loop (:func:`uavnav.agents.train.run`) plans the gradient steps of vector step t-1 at the start of
step t (:meth:`~uavnav.agents.base.Agent.plan_update`: the batches are sampled from replay there, before step t
adds to it), hands the plan to the learner, acts, steps the env and stores step t, and then collects the steps'
results (:meth:`Learner.collect`). So the networks act on step t with the weights of the updates up to t-2, one
gradient step behind the learner, and a gradient step takes its batch from the transitions up to t-1. Both modes
follow that one schedule and give the same weights bit for bit; they differ only in where the work is done:

- ``inline``: the plan runs in :meth:`Learner.collect`, in this process, one thing after another;
- ``process``: a forked learner process takes the gradient steps while this process acts, steps the env and
  stores, on its own CPU core. The trained networks' parameters live in shared memory; after each update they
  are copied into the acting networks (:meth:`~uavnav.agents.base.Agent.trained_networks`); the targets and the
  optimizers' state come back when the run saves or ends (:meth:`Learner.sync`). The gradient steps of the
  default agents are most of a training step's time (``python research/train_profile.py``), so on 2 cores the
  loop's other work mostly hides behind them. Where an agent has :meth:`~uavnav.agents.base.Agent.target_values`
  (the DQN family: the target network's values of the batch's next inputs; Layered-RQN: its TD steps' bootstrap
  values), this process computes them right after handing the plan over, while the learner takes the plan's
  first forward passes, and sends them after the plan; after the update it redoes those targets' soft updates on
  the same weights (:meth:`~uavnav.agents.base.Agent.follow_update`), so the values are those the learner would
  have computed, bit for bit. That takes a target pass off the chain of updates, which every step waits for
  (``python research/learner_timeline.py``: DQN's update 1,590 us to 1,385 us).

``auto`` (the default) is ``process`` on Linux where a spare core exists and this is not already a worker of a
process pool (whose siblings use the other cores), else ``inline``. Between vector steps nothing is in flight, so
a checkpoint, an evaluation or Ctrl-C always sees a finished update.
"""

from __future__ import annotations

import contextlib
import gc
import io
import mmap
import multiprocessing
import os
import pickle
import signal
import sys
import traceback
from typing import Any

import numpy as np

LEARNERS = ("auto", "inline", "process")
"""Where the gradient steps run (``uavnav train --learner``)."""


def _tree_map(obj: Any, fn: Any, leaf: type) -> Any:
    """``obj`` (dicts, lists and dataclasses of ...) rebuilt with every ``leaf`` in it replaced by ``fn(leaf)``."""
    if isinstance(obj, leaf):
        return fn(obj)
    if isinstance(obj, dict):
        return {k: _tree_map(v, fn, leaf) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_tree_map(v, fn, leaf) for v in obj]
    if hasattr(obj, "__dataclass_fields__"):
        return type(obj)(**{k: _tree_map(getattr(obj, k), fn, leaf) for k in obj.__dataclass_fields__})
    return obj


class _ArenaPickler(pickle.Pickler):
    """Pickles everything but numpy arrays, which it copies into an arena and names by their place there."""

    def __init__(self, file: Any, arena: _Arena) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.arena = arena

    def persistent_id(self, obj: Any) -> tuple[int, tuple[int, ...], str] | None:
        return self.arena._put(obj) if type(obj) is np.ndarray and obj.dtype != object else None


class _ArenaUnpickler(pickle.Unpickler):
    """The inverse of :class:`_ArenaPickler`: the arrays come back as views of the arena."""

    def __init__(self, file: Any, arena: _Arena) -> None:
        super().__init__(file)
        self.arena = arena

    def persistent_load(self, pid: tuple[int, tuple[int, ...], str]) -> np.ndarray:
        return self.arena._view(pid)


class _Arena:
    """An anonymous shared memory map (made before the fork, so both processes map it) that carries the plans'
    arrays to the learner process: :meth:`pack` copies them in and pickles the rest around them, :meth:`unpack`
    gives the object back with views of the arena for its arrays."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.buf = mmap.mmap(-1, size)
        self.at = 0

    def pack(self, obj: Any, append: bool = False) -> bytes | None:
        """``obj`` pickled with its arrays copied in; None where they do not fit. ``append``: after the last pack's
        arrays (which stay valid), instead of over them."""
        if not append:
            self.at = 0
        f = io.BytesIO()
        try:
            _ArenaPickler(f, self).dump(obj)
        except MemoryError:
            return None
        return f.getvalue()

    def _put(self, obj: np.ndarray) -> tuple[int, tuple[int, ...], str]:
        a = np.ascontiguousarray(obj)
        start = -(-self.at // 64) * 64
        if start + a.nbytes > self.size:
            raise MemoryError
        np.frombuffer(self.buf, dtype=np.uint8, count=a.nbytes, offset=start)[:] = a.reshape(-1).view(np.uint8)
        self.at = start + a.nbytes
        return start, a.shape, a.dtype.str

    def unpack(self, data: bytes) -> Any:
        """The inverse of :meth:`pack`: arrays that are views of the arena (valid until the next plan)."""
        return _ArenaUnpickler(io.BytesIO(data), self).load()

    def _view(self, slot: tuple[int, tuple[int, ...], str]) -> np.ndarray:
        offset, shape, dtype = slot
        n = int(np.prod(shape, dtype=np.int64))
        return np.frombuffer(self.buf, dtype=np.dtype(dtype), count=n, offset=offset).reshape(shape)


def _nbytes(obj: Any) -> int:
    """The bytes of the arrays in ``obj`` (each rounded up to the arena's 64-byte alignment)."""
    sizes: list[int] = []
    _tree_map(obj, lambda a: sizes.append(-(-a.nbytes // 64) * 64), np.ndarray)
    return sum(sizes)


def process_usable() -> bool:
    """Whether ``auto`` picks a learner process: on Linux (where ``fork`` is safe with PyTorch's libraries; elsewhere
    ``process`` must be asked for), this process may use at least 2 CPUs, and it is not a multiprocessing child (a
    pool worker, whose siblings use the other cores)."""
    if not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods():
        return False
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cpus >= 2 and multiprocessing.parent_process() is None and not multiprocessing.current_process().daemon


def resolve(mode: str = "auto") -> str:
    """``mode`` (one of :data:`LEARNERS`) as the learner it gives here, "inline" or "process"; ValueError for an
    unknown mode, or for ``process`` where a learner process cannot be started."""
    if mode not in LEARNERS:
        raise ValueError(f"learner must be one of {', '.join(LEARNERS)}, got {mode!r}")
    if mode == "process" and "fork" not in multiprocessing.get_all_start_methods():
        raise ValueError("learner 'process' needs the 'fork' start method, which this platform lacks; use 'inline'")
    if mode == "process" and multiprocessing.current_process().daemon:
        raise ValueError("learner 'process' cannot start from a daemonic process (a process pool's worker); use "
                         "'inline'")
    if mode == "auto":
        return "process" if process_usable() else "inline"
    return mode


def make_learner(agent: Any, mode: str = "auto") -> InlineLearner | ProcessLearner:
    """The learner of ``mode`` (:func:`resolve`) for ``agent``."""
    return ProcessLearner(agent) if resolve(mode) == "process" else InlineLearner(agent)


class InlineLearner:
    """The gradient steps in this process: a plan runs when it is collected."""

    mode = "inline"

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.plan: list | None = None

    def submit(self, plan: list) -> None:
        """Take the plan of the next update."""
        self.plan = plan

    def collect(self) -> dict[str, float] | None:
        """Run the submitted plan (if any): its scalars, or None."""
        plan, self.plan = self.plan, None
        if plan is None:
            return None
        return self.agent.finish_update(plan, self.agent.run_update(plan))

    def sync(self) -> None:
        """Nothing to bring back: the agent's networks and optimizers are the learner's."""

    def close(self) -> None:
        """Nothing to stop."""


class ProcessLearner:
    """The gradient steps in a forked learner process (started at the first plan); see the module docstring."""

    mode = "process"

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.plan: list | None = None
        self.proc: Any = None
        self.conn: Any = None
        self.params: list = []
        self.shared: list = []
        self.arena: _Arena | None = None
        self.failed = False
        from uavnav.agents.base import Agent

        self.sends_values = type(agent).target_values is not Agent.target_values
        """Whether the agent computes target values here (:meth:`~uavnav.agents.base.Agent.target_values`): then a
        values message follows every plan."""

    def _start(self, plan: list) -> None:
        import torch

        ctx = multiprocessing.get_context("fork")
        self.params = [p for net in self.agent.trained_networks().values() for p in net.parameters()]
        self.shared = [p.detach().clone().share_memory_() for p in self.params]
        self.arena = _Arena(max(4 * _nbytes(plan), 1 << 20))      # a larger plan goes pickled
        mine, theirs = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, daemon=True, name="uavnav-learner",
                                args=(self.agent, theirs, mine, self.shared, self.arena, torch.get_num_threads()))
        self.proc.start()
        theirs.close()
        self.conn = mine

    def submit(self, plan: list) -> None:
        """Send the plan of the next update to the learner process (started now if not yet running)."""
        if self.proc is None:
            self._start(plan)
        packed = self.arena.pack(plan)
        self.conn.send(("run", plan) if packed is None else ("arena", packed))
        self.plan = plan
        if not self.sends_values:
            return
        try:
            values = self.agent.target_values(plan)      # while the learner starts on the plan
        except BaseException:
            # The learner's step that asks for the values fails instead of waiting; its answer is taken here, so
            # that nothing is left in flight and the error raised is this one.
            self.conn.send(("novalues", None))
            self.plan = None
            with contextlib.suppress(RuntimeError):
                self._reply()
            raise
        packed = None if values is None else self.arena.pack(values, append=True)
        self.conn.send(("values", values if packed is None else packed))

    def collect(self) -> dict[str, float] | None:
        """Wait for the submitted plan (if any), copy the trained weights into the acting networks; its scalars."""
        import torch

        plan, self.plan = self.plan, None
        if plan is None:
            return None
        results = self._reply()
        with torch.no_grad():
            torch._foreach_copy_(self.params, self.shared)
        if self.sends_values:
            self.agent.follow_update(plan)
        return self.agent.finish_update(plan, results)

    def sync(self) -> None:
        """Bring the targets' weights and the optimizers' state back from the learner process (before a save)."""
        if self.proc is None or self.failed:
            return
        from uavnav.agents import checkpoint as ckpt

        self.conn.send(("pull", None))
        targets, opts = self._reply()
        for name, net in self.agent.training_networks().items():
            ckpt.load_module(name, net, targets, "the learner process")
        for name, opt in self.agent.optimizers().items():
            ckpt.load_optimizer(name, opt, *opts[name])

    def close(self) -> None:
        """Bring the state back (:meth:`sync`) and stop the learner process."""
        if self.proc is None:
            return
        try:
            if not self.failed and self.proc.is_alive():
                if self.plan is not None:      # a step that raised between submit and collect: take its answer first
                    self.collect()
                self.sync()
                self.conn.send(("stop", None))
                self.proc.join(10)
        finally:
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join(10)
            self.conn.close()
            self.proc = None

    def _reply(self) -> Any:
        try:
            _spin(self.conn, SPIN_S)
            kind, payload = self.conn.recv()
        except (EOFError, OSError):
            self.failed = True
            self.proc.join(1)
            raise RuntimeError(f"the learner process ended unexpectedly (exit code {self.proc.exitcode})") from None
        if kind == "error":
            self.failed = True
            raise RuntimeError(f"the learner process failed:\n{payload}")
        return payload


SPIN_S = 0.003
"""Seconds each side polls for the other's message before it blocks: a blocked process wakes tens of microseconds
late, twice per update, while the loop waits for a learner that is about to answer (or the learner for the next
plan) only a few hundred microseconds."""


def _spin(conn: Any, seconds: float) -> None:
    """Poll ``conn`` until a message is there or ``seconds`` have passed (then ``recv`` blocks)."""
    import time

    end = time.perf_counter() + seconds
    while not conn.poll() and time.perf_counter() < end:
        pass


class _Values:
    """The learner process's source of :meth:`~uavnav.agents.base.Agent.target_values`: the plan's arrays one by one,
    received from the loop when a step of the plan first asks (None each time where the loop sent none)."""

    def __init__(self, conn: Any, arena: _Arena) -> None:
        self.conn = conn
        self.arena = arena
        self.arrays: list[np.ndarray] | None = None
        self.none = False

    def new_plan(self) -> None:
        """Nothing received yet for the plan about to run."""
        self.arrays, self.none = None, False

    def __call__(self) -> np.ndarray | None:
        if self.arrays is None:
            _spin(self.conn, SPIN_S)
            kind, arrays = self.conn.recv()
            if kind != "values":
                raise RuntimeError("the training loop sent no target values for the plan"
                                   + ("" if kind == "novalues" else f" (got {kind!r})"))
            self.arrays = [] if arrays is None else list(self.arena.unpack(arrays) if isinstance(arrays, bytes)
                                                          else arrays)
            self.none = arrays is None
        if self.none:
            return None
        if not self.arrays:
            raise RuntimeError("a step asked for more target values than the training loop sent for the plan")
        return self.arrays.pop(0)


def _serve(agent: Any, conn: Any, other_end: Any, shared: list, arena: _Arena, threads: int) -> None:
    """The learner process: the trained networks on the shared parameters, one plan after another."""
    import torch

    from uavnav.agents import checkpoint as ckpt

    signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C is the loop's: it ends the run between steps
    other_end.close()                                 # so that a parent that dies ends recv() with EOFError
    torch.set_num_threads(threads)
    # The plans carry their batches: this copy of the replay is not read here. Freed (by its reference count), its
    # pages are not kept alive (and so not copied) while the loop's process writes its own replay on. The objects
    # inherited from the loop are frozen out of the garbage collector: a collection would touch every one of them,
    # copying the pages they lie on (a full collection here took 0.14 s before the first update).
    agent.replay = None
    gc.freeze()
    params = [p for net in agent.trained_networks().values() for p in net.parameters()]
    for p, s in zip(params, shared):
        p.data = s
    values = agent.values_from = _Values(conn, arena)
    while True:
        try:
            _spin(conn, SPIN_S)
            kind, payload = conn.recv()
        except (EOFError, OSError):
            return
        if kind == "stop":
            return
        if kind in ("values", "novalues"):    # left by a plan whose steps did not ask (or failed first)
            continue
        try:
            if kind in ("run", "arena"):
                values.new_plan()
                out: Any = agent.run_update(payload if kind == "run" else arena.unpack(payload))
            else:
                out = ({k: v for name, net in agent.training_networks().items()
                        for k, v in ckpt.module_arrays(name, net).items()},
                       {name: ckpt.optimizer_arrays(name, opt) for name, opt in agent.optimizers().items()})
            conn.send(("ok", out))
        except Exception:  # noqa: BLE001 - the parent raises it with this traceback
            conn.send(("error", traceback.format_exc()))
