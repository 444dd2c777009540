"""``OnnxPolicy``: an exported policy step run by onnxruntime, behind the runner's Policy protocol.

Needs numpy and onnxruntime only (no torch, no onnx). The state is a dict of numpy arrays keyed by
the graph's state input names (the agent's own acting state keys, less the ones the graph does not need:
``trk_offset`` and ``trk_last`` of the track front end, ``s_packed`` of a verdict Layered-RQN; the front end's
``trk_x``, ``trk_p``, ``trk_misses`` as one ``trk_rows``); ``initial_state`` is built from the file's
``state`` metadata, so nothing but the file is needed. ``act`` reads only the graph's keys of the state it
is given (an agent's state with more keys works, its track arrays turned into ``trk_rows``: :func:`rows_of`)
and returns the graph's.
"""

from __future__ import annotations

import json
import math
import operator
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.deploy import FORMAT

REQUIRED_META = ("format", "algorithm", "observation_width", "action_count", "state")
_DTYPES = {"float32": np.float32, "float64": np.float64, "bool": np.bool_, "int64": np.int64}
_ORT_TYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(bool)": np.bool_,
              "tensor(int64)": np.int64}


class _Pool:
    """The outputs of one batch size in arrays allocated once, bound to the session with onnxruntime's
    ``IOBinding`` (the graph writes its outputs in place and reads its state where the last call wrote it).

    A flight stack's loop runs the step this way: no output is allocated per call and the state stays at the same
    addresses (``python research/bench_onnx_act.py --model M``, 2-core dev box, 2026-12-15: ``act`` through the pool
    at 0.93-0.96 of the same ``act`` through ``InferenceSession.run``, for drqn-mixed, dqn-mixed and
    layered-rqn-fast). A set of outputs is
    written only while nothing outside the pool refers to any of its arrays, so a state someone keeps is never
    overwritten (``last`` hands out copies); at most ``SETS`` sets, beyond which ``act`` runs the plain
    ``InferenceSession.run``.
    """

    SETS = 4

    def __init__(self, sess: Any, n: int, width: int, outputs: list[tuple[str, tuple, Any]],
                 pairs: list[tuple[str, str]]) -> None:
        self.sess, self.outputs, self.pairs = sess, outputs, pairs        # pairs: (state input, its output)
        self.obs = np.zeros((n, width), dtype=np.float32)
        self.sets: list[dict[str, np.ndarray]] = []
        self.arrays: list[tuple[np.ndarray, ...]] = []       # each set's arrays (the refcount test's)
        self.keys = tuple(k for k, _ in pairs)               # the state inputs, in pair order
        self.states: list[tuple[np.ndarray, ...]] = []       # each set's state arrays, in the order of keys
        self.binds: dict[tuple[int, int], Any] = {}
        self._base = None

    def _refs(self, i: int) -> int:
        return max(map(sys.getrefcount, self.arrays[i]))

    def new(self) -> int:
        """A new set of outputs (uninitialised); its index."""
        out = {name: np.empty(shape, dtype=dt) for name, shape, dt in self.outputs}
        self.sets.append(out)
        self.arrays.append(tuple(out.values()))
        self.states.append(tuple(out[o] for _, o in self.pairs))
        if self._base is None:
            self._base = self._refs(len(self.sets) - 1)          # the pool's own references
        return len(self.sets) - 1

    def index_of(self, state: dict) -> int:
        """The set whose arrays ``state`` holds (every one of them), or -1."""
        if not self.keys:
            return -1
        v = state.get(self.keys[0]) if type(state) is dict else None
        for i, arrays in enumerate(self.states):
            if v is arrays[0]:          # then every other one (map: no Python frame per array)
                return i if all(map(operator.is_, map(state.get, self.keys), arrays)) else -1
        return -1

    def free(self, exclude: int) -> int:
        """A set nothing outside the pool refers to (a new one while fewer than ``SETS``), other than ``exclude``;
        -1 if none."""
        for i in range(len(self.sets)):
            if i != exclude and self._refs(i) <= self._base:
                return i
        return self.new() if len(self.sets) < self.SETS else -1

    def adopt(self, feed: dict[str, np.ndarray]) -> int:
        """A free set holding the state ``feed`` (the graph's state inputs, checked); its index, or -1."""
        i = self.free(-1)
        if i >= 0:
            for k, o in self.pairs:
                np.copyto(self.sets[i][o], feed[k])
        return i

    def binding(self, i: int, j: int) -> Any:
        """The IOBinding that reads the state from set ``i`` and writes the outputs to set ``j``."""
        b = self.binds.get((i, j))
        if b is None:
            b = self.sess.io_binding()
            b.bind_input("obs", "cpu", 0, np.float32, self.obs.shape, self.obs.ctypes.data)
            for k, o in self.pairs:
                a = self.sets[i][o]
                b.bind_input(k, "cpu", 0, a.dtype, a.shape, a.ctypes.data)
            for name, _, _ in self.outputs:
                a = self.sets[j][name]
                b.bind_output(name, "cpu", 0, a.dtype, a.shape, a.ctypes.data)
            self.binds[(i, j)] = b._iobinding
            b = b._iobinding
        return b


def _ort():
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise ValueError(f"running an ONNX policy needs onnxruntime (pip install 'uavnav[deploy]'): {e}") from None
    return ort


def session_options(threads: int = 1):
    """onnxruntime options for batch-1 latency: one intra-op thread, sequential, all graph optimisations, and no
    memory reuse between the graph's tensors (each gets its own place in the planned block: 2-4% faster at batch 1
    on this box, ``python research/bench_ort_options.py MODEL``, variant ``mem_reuse``)."""
    ort = _ort()
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.enable_mem_reuse = False
    so.log_severity_level = 3
    return so


class OnnxPolicy:
    """A ``uavnav-policy-step/1`` ONNX file as a Policy (``initial_state`` / ``reset_state`` / ``act``).

    ValueError (naming the file or the input) for: a missing file, a file that is not ONNX, an ONNX
    model of another layout (no uavnav metadata, missing inputs or outputs), an observation of the
    wrong width, an observation with NaN or infinity, a state for another number of envs.
    After each ``act``, ``last`` holds the graph's head outputs (``q``, and ``choice`` ... for Layered-RQN; an SB3
    PPO or RecurrentPPO peer's ``logits`` instead of ``q``).
    ``act`` writes the graph's outputs into arrays it allocated once per batch size (:class:`_Pool`, onnxruntime's
    IOBinding); the state it returns lives there, and stays as returned for as long as anyone holds it (editing it
    in place before passing it back is fine: the next call reads what it holds).
    """

    uses_ground_truth = False

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        ort = _ort()
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"--onnx {str(p)!r}: no such file")
        try:
            sess = ort.InferenceSession(str(p), sess_options=session_options(threads),
                                        providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own InvalidProtobuf / Fail / InvalidGraph types
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(f"{str(p)!r} is not a loadable ONNX model ({first[:200]})") from None
        self.path = str(p)
        self.session = sess
        meta = dict(sess.get_modelmeta().custom_metadata_map)
        missing = [k for k in REQUIRED_META if k not in meta]
        if missing:
            raise ValueError(f"{self.path!r} is an ONNX model but not a uavnav policy step: metadata_props lacks "
                             f"{', '.join(missing)} (export one with `uavnav export --model DIR --out FILE`)")
        if meta["format"] != FORMAT:
            raise ValueError(f"{self.path!r}: format {meta['format']!r} is not supported (expected {FORMAT!r})")
        self.metadata = meta
        self.algo = meta["algorithm"]
        self.name = f"onnx:{self.algo}"
        try:
            self.width = int(meta["observation_width"])
            self.n_actions = int(meta["action_count"])
            self.states = json.loads(meta["state"])
            self._state_shapes = {s["name"]: tuple(int(d) for d in s["shape"][1:]) for s in self.states}
            self.state_names = [s["name"] for s in self.states]
            self.next_names = [s["next"] for s in self.states]
            for s in self.states:
                if s["dtype"] not in _DTYPES:
                    raise ValueError(f"unknown state dtype {s['dtype']!r}")
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
            raise ValueError(f"{self.path!r}: malformed uavnav metadata ({e})") from None
        inputs = {i.name: i for i in sess.get_inputs()}
        outputs = [o.name for o in sess.get_outputs()]
        need_in = ["obs", *self.state_names]
        lack = [k for k in need_in if k not in inputs]
        if lack:
            raise ValueError(f"{self.path!r} lacks input(s) {', '.join(lack)} (has {', '.join(inputs)})")
        extra = [k for k in inputs if k not in need_in]
        if extra:
            raise ValueError(f"{self.path!r} has unexpected input(s) {', '.join(extra)}")
        shape = inputs["obs"].shape
        if len(shape) != 2 or (isinstance(shape[1], int) and shape[1] != self.width):
            raise ValueError(f"{self.path!r}: input obs has shape {shape}, metadata says (batch, {self.width})")
        lack = [k for k in ("action", *self.next_names) if k not in outputs]
        if "q" not in outputs and "logits" not in outputs:       # Q-values, or a policy-gradient peer's logits
            lack.append("q (or logits)")
        if lack:
            raise ValueError(f"{self.path!r} lacks output(s) {', '.join(lack)} (has {', '.join(outputs)})")
        self.output_names = outputs
        self._next_of = {s["next"]: s["name"] for s in self.states}
        self._state_dtypes = [(s["name"], np.dtype(_DTYPES[s["dtype"]])) for s in self.states]
        self._next_index = [(outputs.index(s["next"]), s["name"]) for s in self.states]
        self._head_index = [(i, k) for i, k in enumerate(outputs) if k not in self._next_of]
        self._action_index = outputs.index("action")
        self._bind_runs(sess)

    def _bind_runs(self, sess: Any) -> None:
        """The calls ``act`` makes, and whether its outputs can be pooled (:class:`_Pool`)."""
        # the bare binding call: InferenceSession.run only adds Python-side input checks, which act does itself
        inner = getattr(sess, "_sess", None)
        self._run = inner.run if inner is not None and hasattr(inner, "run") else sess.run
        self._run_bound = getattr(inner, "run_with_iobinding", None)
        # one RunOptions for every call: onnxruntime builds a default one per call given None (~0.6 us on this box)
        self._run_options = _ort().RunOptions()
        out_meta = {o.name: o for o in sess.get_outputs()}
        self._out_types = {k: _ORT_TYPES.get(o.type) for k, o in out_meta.items()}
        self._out_shapes = {k: list(o.shape) for k, o in out_meta.items()}
        # outputs of a fixed shape but the batch axis (every uavnav step's): preallocated and bound, see _Pool
        self._poolable = self._run_bound is not None and all(
            self._out_types[k] is not None and len(sh) >= 1 and all(isinstance(d, int) for d in sh[1:])
            for k, sh in self._out_shapes.items())
        self._pools: dict[int, _Pool] = {}
        self._pool_lock = threading.Lock()      # one thread at a time in the pool; others run plainly
        self._last: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------------------ protocol
    def initial_state(self, n: int) -> dict[str, np.ndarray]:
        """The state of n envs at an episode start (from the file's ``state`` metadata)."""
        out = {}
        for s in self.states:
            dt = _DTYPES[s["dtype"]]
            fill = np.nan if s["initial"] == "nan" else s["initial"]
            out[s["name"]] = np.full((int(n), *[int(d) for d in s["shape"][1:]]), fill, dtype=dt)
        return out

    def reset_state(self, state: dict, mask_n: np.ndarray) -> dict:
        """A copy of ``state`` with the rows where ``mask_n`` is True back at their episode-start value.

        Keys the file has no state tensor of (e.g. an agent's ``trk_offset``, which the graph does not need)
        are passed through unchanged.
        """
        mask = np.asarray(mask_n, dtype=bool)
        if not mask.any():
            return state
        blank = self.initial_state(len(mask))
        out = {}
        for k, v in state.items():
            if k in blank:
                v = np.array(v, copy=True)
                v[mask] = blank[k][mask]
            out[k] = v
        return out

    def act(self, obs: np.ndarray, state: dict, explore: bool = False, world: Any = None):
        """Batched (N, W) -> (int64 actions (N,), state); single (W,) -> (int, state). Greedy only."""
        if explore:
            raise ValueError("an exported ONNX policy is greedy: explore=True is not supported")
        x = obs if type(obs) is np.ndarray and obs.dtype == np.float32 else np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if single:
            x = x.reshape(1, -1)
        if x.ndim != 2 or x.shape[1] != self.width:
            raise ValueError(f"obs must have shape ({self.width},) or (N, {self.width}) for {self.path!r}, "
                             f"got {np.shape(obs)}")
        # NaN or inf anywhere makes the sum non-finite (obs values lie within [-1, 1]); tolist is cheaper at batch 1
        total = sum(x.ravel().tolist()) if x.size <= 256 else float(np.add.reduce(x, axis=None))
        if not math.isfinite(total):
            bad = np.argwhere(~np.isfinite(x))[0]
            raise ValueError(f"obs holds a non-finite value (NaN or inf) at {tuple(int(i) for i in bad)}")
        n = x.shape[0]
        feed = None
        if self._poolable and self._pool_lock.acquire(blocking=False):
            try:
                pool = self._pools.get(n) or self._pool(n)
                i = pool.index_of(state)                             # the state the last call wrote: no checks
                if i < 0:
                    feed = self._checked_state(state, n)
                    i = pool.adopt(feed)
                j = pool.free(i) if i >= 0 else -1
                if j >= 0:
                    pool.obs[...] = x
                    self._run_bound(pool.binding(i, j), self._run_options)
                    out = self._last = pool.sets[j]
                    a = out["action"]
                    return (a.item() if single else a.copy()), dict(zip(pool.keys, pool.states[j]))
            finally:
                self._pool_lock.release()
        if feed is None:
            feed = self._checked_state(state, n)
        feed["obs"] = x
        res = self._run(self.output_names, feed, self._run_options)
        self._last = dict(zip(self.output_names, res))
        a = res[self._action_index]
        return (int(a[0]) if single else a), {k: res[i] for i, k in self._next_index}

    def _pool(self, n: int) -> _Pool:
        """The output pool of batch size n (the graph's outputs can be preallocated: ``_poolable``)."""
        outputs = [(k, (n, *self._out_shapes[k][1:]), self._out_types[k]) for k in self.output_names]
        pool = self._pools[n] = _Pool(self.session, n, self.width, outputs,
                                      [(k, s["next"]) for k, s in zip(self.state_names, self.states)])
        return pool

    def _checked_state(self, state: Any, n: int) -> dict[str, np.ndarray]:
        """The graph's state inputs from ``state`` (ValueError naming what is wrong); an agent's own state (its
        ``trk_x``, ``trk_p``, ``trk_misses``) gets its ``trk_rows``."""
        feed = {}
        try:
            if "trk_rows" in self.state_names and "trk_rows" not in state and "trk_x" in state:
                state = {**state, "trk_rows": rows_of(state)}                 # an agent's own state
            for k, dt in self._state_dtypes:
                v = state[k]
                if type(v) is not np.ndarray or v.dtype != dt or v.shape[0] != n:
                    v = self._coerce_state(k, v, dt, n)
                if v.shape[1:] != self._state_shapes[k]:
                    raise ValueError(f"state {k!r} has shape {v.shape}, the graph's is (N, "
                                     f"{', '.join(map(str, self._state_shapes[k]))})")
                feed[k] = v
        except (KeyError, TypeError, IndexError):
            raise ValueError(f"state must be a dict with {', '.join(self.state_names)} "
                             "(use initial_state(n))") from None
        return feed

    @staticmethod
    def _coerce_state(k: str, v: Any, dt: np.dtype, n: int) -> np.ndarray:
        v = np.asarray(v, dtype=dt)
        if v.ndim == 0 or v.shape[0] != n:
            raise ValueError(f"state {k!r} is for {len(v) if v.ndim else 0} envs, obs for {n}")
        return v

    @property
    def last(self) -> dict[str, np.ndarray]:
        """The head outputs of the latest ``act`` (``action``, ``q``; Layered-RQN: ``choice``, ``q_avoid``...),
        as copies."""
        out = self._last
        return {} if out is None else {k: out[k].copy() for _, k in self._head_index}


def rows_of(state: dict) -> np.ndarray:
    """The graph's ``trk_rows`` (N, T, 21) float64 from an agent's ``trk_x`` (N, T, 4), ``trk_p`` (N, T, 4, 4) and
    ``trk_misses`` (N, T): x, p row by row, misses + 1 (0: an empty slot)."""
    x, p, misses = (np.asarray(state[k]) for k in ("trk_x", "trk_p", "trk_misses"))
    n, t = misses.shape
    return np.concatenate([x.astype(np.float64), p.reshape(n, t, 16).astype(np.float64),
                           (misses + 1).astype(np.float64)[..., None]], axis=2)


def onnx_policy_for(path: str | Path, scenario: Any = None) -> tuple[OnnxPolicy, str, dict[str, Any]]:
    """(policy, name, metadata) for ``uavnav evaluate --onnx``; ValueError if ``scenario``'s width differs.

    ``scenario``: a Scenario (or None: no check); its observation is ``num_sectors + 2`` numbers.
    """
    pol = OnnxPolicy(path)
    if scenario is not None and hasattr(scenario, "num_sectors"):
        width = int(scenario.num_sectors) + 2
        if width != pol.width:
            raise ValueError(f"{pol.path!r} was exported for {pol.width} observation numbers "
                             f"(num_sectors={pol.width - 2}) but the scenario gives {width} "
                             f"(num_sectors={width - 2})")
    meta: dict[str, Any] = {k: pol.metadata[k] for k in ("algorithm", "uavnav_version", "training_scenario",
                                                         "observation_width") if k in pol.metadata}
    try:
        meta["source_model"] = json.loads(pol.metadata.get("source_model", "{}"))
    except json.JSONDecodeError:
        pass
    return pol, pol.name, meta
