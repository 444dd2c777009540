"""`uavnav bench act`: per-step latency of the PyTorch agent's ``act`` and of its exported ONNX file.

Both are timed through the Policy protocol, ``act(obs, state)`` -> (actions, next state), on the same
recorded observations (the agent flying validation episodes of its training scenario), in the same
process, interleaved in rounds so that machine load hits both alike. At batch 1 the rounds are one flight cut in
pieces: each side's state is carried from the warm-up into the first round and from each round into the next, and
reset only where an episode starts (a round that began from ``initial_state`` mid-episode would fly with a front
end that had lost its tracks and its wall fixes, frames unlike any a flight has):

- batch 1: one env, every call timed alone (``perf_counter_ns``), p50 and p99 in microseconds;
- batch 256: 256 envs, throughput in env-steps/s (and the per-call p50): keys ``torch_batch256_steps_per_s``,
  ``onnx_batch256_steps_per_s``, ``batch256_ratio`` (onnx / torch throughput).

Batch 1 and batch 256 each have their own agent and their own onnxruntime session (the same model and file,
loaded twice): a flight stack's session only ever sees batch 1, and a session that also served batch 256 keeps
its arena grown for the batch-1 calls after it.

Torch runs with ``torch.set_num_threads(config.torch_threads)`` (1 for every shipped model, as training
runs it; ``torch_threads=`` / ``--torch-threads`` to change it), onnxruntime with one intra-op thread
(``policy.session_options``). The garbage collector is paused during timed loops.
``onnx_session_us_p50`` is the bare ``InferenceSession.run`` (no Python wrapper, no input checks, outputs
allocated by onnxruntime each call) on the same frames, its state reset at the same episode starts;
``onnx_us_p50`` is ``OnnxPolicy.act``: its checks, and the step writing into outputs bound once
(``policy._Pool``), as a flight stack's loop would run it. ``loadavg_1min_at_start``: the machine's load when
the run started (on a shared 2-core box other jobs' preemptions show in the p99s); ``realtime=True``
(``--realtime``) times both under SCHED_FIFO, as a flight stack runs its control loop, so that they do not
(``scheduler`` says which ran). ``round_torch_us_p50``, ``round_onnx_us_p50``, ``round_ratios``: the same per round
(the frames of each round, torch's then onnxruntime's, back to back): on a shared box whose speed changes from
minute to minute they show how far one run's ratio can move. ``round_ratio_median``: their median, a figure that a
change of the box's speed between rounds moves less than ``ratio`` (the pooled p50s: with some rounds slow, both
land in the upper part of the fast rounds' samples, where the two latency distributions' shapes differ; one run
of dqn-mixed on the 2-core x86_64 dev box (2026-12-21) had its rounds at 0.253-0.329, ``ratio`` 0.403). ``ratio``
stays the figure of record.
"""

from __future__ import annotations

import gc
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _record(agent: Any, scenario: str, n: int, frames: int, seed: int,
            states_out: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(obs (frames, n, W), episode start (frames, n)) of the agent flying n validation envs; with ``states_out``
    (a list), the agent's state at each frame, before it acts, is appended to it."""
    import gymnasium as gym

    import uavnav  # noqa: F401  (registers the env)
    from uavnav.envs import ENV_ID

    env = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", scenario=scenario,
                       mode="validation")
    try:
        obs, _ = env.reset(seed=[seed * 1000 + i for i in range(n)])
        state = agent.initial_state(n)
        starts = np.ones(n, dtype=bool)
        xs, ss = [], []
        for _ in range(frames):
            xs.append(obs.copy())
            ss.append(starts.copy())
            if states_out is not None:
                states_out.append(state)
            a, state = agent.act(obs, state)
            obs, _, term, trunc, _ = env.step(a)
            starts = np.asarray(term) | np.asarray(trunc)
            state = agent.reset_state(state, starts)
    finally:
        env.close()
    return np.stack(xs), np.stack(ss)


def _time_calls(policy: Any, xs: np.ndarray, starts: np.ndarray, state: dict | None = None
                ) -> tuple[np.ndarray, dict]:
    """(nanoseconds of each ``policy.act`` over the recorded frames, the state after the last): the state carried
    from ``state`` (None: ``initial_state``, for frames that begin an episode), reset at episode starts only."""
    n = xs.shape[1]
    if state is None:
        state = policy.initial_state(n)
    out = np.empty(len(xs), dtype=np.int64)
    clock = time.perf_counter_ns
    for t in range(len(xs)):
        if starts[t].any():
            state = policy.reset_state(state, starts[t])
        x = xs[t] if n > 1 else xs[t, 0]
        t0 = clock()
        _, state = policy.act(x, state)
        out[t] = clock() - t0
    return out, state


def _time_session(policy: Any, xs: np.ndarray, starts: np.ndarray, state: dict | None = None
                  ) -> tuple[np.ndarray, dict]:
    """(nanoseconds of the bare ``session.run`` at batch 1, the state after the last frame): the state carried and
    reset as ``_time_calls`` carries and resets it, so that both run the same frames; no checks."""
    if state is None:
        state = policy.initial_state(1)
    names = policy.output_names
    nxt_idx = [(names.index(s["next"]), s["name"]) for s in policy.states]
    run = policy.session.run
    out = np.empty(len(xs), dtype=np.int64)
    clock = time.perf_counter_ns
    for t in range(len(xs)):
        if starts[t].any():
            state = policy.reset_state(state, starts[t])
        feed = {"obs": xs[t:t + 1], **state}
        t0 = clock()
        res = run(names, feed)
        out[t] = clock() - t0
        state = {k: res[i] for i, k in nxt_idx}
    return out, state


def _realtime_on() -> str:
    """Run this process under SCHED_FIFO (priority 1) if allowed, as an onboard flight stack would run its
    policy; returns the scheduler in force. Other jobs on the machine then cannot preempt the timed calls."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        return "SCHED_FIFO"
    except (AttributeError, OSError):
        return "SCHED_OTHER (SCHED_FIFO not permitted)"


def bench_act(model: str | Path, onnx: str | Path | None = None, steps: int = 2000, batch: int = 256,
              batch_steps: int = 40, rounds: int = 4, warmup: int = 100, seed: int = 0,
              torch_threads: int | None = None, realtime: bool = False) -> dict[str, Any]:
    """The figures ``uavnav bench act --json`` prints (see the module docstring)."""
    import onnxruntime  # noqa: F401  (the deploy extra: needed before anything is loaded)

    from uavnav import agents
    from uavnav.agents.base import torch_threads as set_threads
    from uavnav.deploy.policy import OnnxPolicy

    load0 = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    agent = agents.load(str(model))
    set_threads(int(torch_threads) if torch_threads else int(getattr(getattr(agent, "config", None),
                                                                     "torch_threads", 1)))
    with tempfile.TemporaryDirectory() as tmp:
        pol = _onnx_policy(model, onnx, agent, Path(tmp))
        pols = (pol, OnnxPolicy(pol.path))                     # batch 1, batch 256: a session each
        ags = (agent, agents.load(str(model)))
        scenario = agent.spec.scenario or "mixed"
        xs1, st1 = _record(agent, scenario, 1, warmup + steps, seed)
        xsb, stb = _record(agent, scenario, batch, batch_steps, seed + 1)
        chunks = np.array_split(np.arange(warmup, warmup + steps), rounds)
        lat, thr, sched = _measure(ags, pols, (xs1, st1), (xsb, stb), warmup, chunks, realtime)
    us = {k: np.concatenate(v) / 1000.0 for k, v in lat.items()}
    bt = {k: np.concatenate(v) / 1e9 for k, v in thr.items()}
    out = _figures(agent, model, onnx, steps, rounds, batch, us, bt)
    out.update({"loadavg_1min_at_start": load0, "scheduler": sched})
    out["ratio"] = round(out["onnx_us_p50"] / out["torch_us_p50"], 3)
    # per round (each round's chunk of frames, torch then onnx back to back): how the machine's state moved them
    out["round_torch_us_p50"] = [_pct(v / 1000.0, 50) for v in lat["torch"]]
    out["round_onnx_us_p50"] = [_pct(v / 1000.0, 50) for v in lat["onnx"]]
    out["round_ratios"] = [round(o / t, 3) for o, t in zip(out["round_onnx_us_p50"], out["round_torch_us_p50"])]
    out["round_ratio_median"] = round(float(np.median(out["round_ratios"])), 3)
    out[f"batch{batch}_ratio"] = round(out[f"onnx_batch{batch}_steps_per_s"]
                                       / out[f"torch_batch{batch}_steps_per_s"], 3)
    return out


def _onnx_policy(model: str | Path, onnx: str | Path | None, agent: Any, tmp: Path) -> Any:
    """The OnnxPolicy of ``onnx``, or of the model exported into ``tmp``; ValueError if it is another policy."""
    from uavnav.deploy.policy import OnnxPolicy

    path = onnx
    if path is None:
        from uavnav.deploy.export import export_onnx

        path = tmp / "policy.onnx"
        export_onnx(model, path, check=False)
    pol = OnnxPolicy(path)
    if pol.algo != agent.algo or pol.width != agent.spec.obs_dim:
        raise ValueError(f"--onnx {str(path)!r} holds a {pol.algo} policy of width {pol.width}, "
                         f"--model {str(model)!r} a {agent.algo} of width {agent.spec.obs_dim}")
    return pol


def _measure(ags: tuple[Any, Any], pols: tuple[Any, Any], single: tuple[np.ndarray, np.ndarray],
             batched: tuple[np.ndarray, np.ndarray], warmup: int, chunks: list[np.ndarray], realtime: bool
             ) -> tuple[dict[str, list[np.ndarray]], dict[str, list[np.ndarray]], str]:
    """(batch-1 latencies, batched call times, scheduler): the warm-up, then interleaved rounds with gc off;
    ``ags``, ``pols``: (the agent, the ONNX policy) for batch 1 and for batch 256."""
    import torch

    (agent, agent_b), (pol, pol_b) = ags, pols
    xs1, st1 = single
    xsb, stb = batched
    lat: dict[str, list[np.ndarray]] = {"torch": [], "onnx": [], "session": []}
    thr: dict[str, list[np.ndarray]] = {"torch": [], "onnx": []}
    # batch 1 is one flight: each round goes on from the state the last one left (see the module docstring)
    with torch.inference_mode():
        state = {"torch": _time_calls(agent, xs1[:warmup], st1[:warmup])[1],
                 "onnx": _time_calls(pol, xs1[:warmup], st1[:warmup])[1],
                 "session": _time_session(pol, xs1[:warmup, 0], st1[:warmup])[1]}
        _time_calls(agent_b, xsb[:2], stb[:2])
        _time_calls(pol_b, xsb[:2], stb[:2])
    enabled = gc.isenabled()
    gc.disable()
    sched = _realtime_on() if realtime else "SCHED_OTHER"
    try:
        for idx in chunks:
            ns, state["torch"] = _time_calls(agent, xs1[idx], st1[idx], state["torch"])
            lat["torch"].append(ns)
            ns, state["onnx"] = _time_calls(pol, xs1[idx], st1[idx], state["onnx"])
            lat["onnx"].append(ns)
            ns, state["session"] = _time_session(pol, xs1[idx, 0], st1[idx], state["session"])
            lat["session"].append(ns)
            thr["torch"].append(_time_calls(agent_b, xsb, stb)[0])       # each from the recording's first frame
            thr["onnx"].append(_time_calls(pol_b, xsb, stb)[0])
    finally:
        if sched == "SCHED_FIFO":
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if enabled:
            gc.enable()
    return lat, thr, sched


def _pct(a: np.ndarray, q: float) -> float:
    """The ``q`` th percentile of ``a``, to 2 decimals."""
    return round(float(np.percentile(a, q)), 2)


def _figures(agent: Any, model: str | Path, onnx: str | Path | None, steps: int, rounds: int, batch: int,
             us: dict[str, np.ndarray], bt: dict[str, np.ndarray]) -> dict[str, Any]:
    """The result's figures (latencies ``us`` in microseconds, batched call times ``bt`` in seconds) and versions."""
    import onnxruntime as ort
    import torch

    return {
        "algo": agent.algo, "model": str(model), "onnx": None if onnx is None else str(onnx),
        "batch": 1, "steps": int(steps), "rounds": int(rounds),
        "torch_us_p50": _pct(us["torch"], 50), "torch_us_p99": _pct(us["torch"], 99),
        "onnx_us_p50": _pct(us["onnx"], 50), "onnx_us_p99": _pct(us["onnx"], 99),
        "onnx_session_us_p50": _pct(us["session"], 50), "onnx_session_us_p99": _pct(us["session"], 99),
        "throughput_batch": int(batch),
        f"torch_batch{batch}_steps_per_s": round(batch * len(bt["torch"]) / float(bt["torch"].sum()), 1),
        f"onnx_batch{batch}_steps_per_s": round(batch * len(bt["onnx"]) / float(bt["onnx"].sum()), 1),
        f"torch_batch{batch}_us_p50": _pct(bt["torch"] * 1e6, 50),
        f"onnx_batch{batch}_us_p50": _pct(bt["onnx"] * 1e6, 50),
        "torch_threads": torch.get_num_threads(), "onnx_intra_op_threads": 1,
        "versions": {"torch": torch.__version__, "onnxruntime": ort.__version__, "numpy": np.__version__},
        "machine": f"{platform.machine()}, {platform.processor() or platform.system()}, {os.cpu_count()} CPUs",
    }
