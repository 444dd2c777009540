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
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.deploy import FORMAT

REQUIRED_META = ("format", "algorithm", "observation_width", "action_count", "state")
_DTYPES = {"float32": np.float32, "float64": np.float64, "bool": np.bool_, "int64": np.int64}


def _ort():
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise ValueError(f"running an ONNX policy needs onnxruntime (pip install 'uavnav[deploy]'): {e}") from None
    return ort


def session_options(threads: int = 1):
    """onnxruntime options for batch-1 latency: one intra-op thread, sequential, all graph optimisations, and no
    memory reuse between the graph's tensors (each gets its own place in the planned block: 2-4% faster at batch 1
    on this box, ``python scripts/bench_ort_options.py MODEL``, variant ``mem_reuse``)."""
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
    After each ``act``, ``last`` holds the graph's head outputs (``q``, and ``choice`` ... for Layered-RQN).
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
        lack = [k for k in ("action", "q", *self.next_names) if k not in outputs]
        if lack:
            raise ValueError(f"{self.path!r} lacks output(s) {', '.join(lack)} (has {', '.join(outputs)})")
        self.output_names = outputs
        self._next_of = {s["next"]: s["name"] for s in self.states}
        self._state_dtypes = [(s["name"], np.dtype(_DTYPES[s["dtype"]])) for s in self.states]
        self._next_index = [(outputs.index(s["next"]), s["name"]) for s in self.states]
        self._head_index = [(i, k) for i, k in enumerate(outputs) if k not in self._next_of]
        self._action_index = outputs.index("action")
        # the bare binding call: InferenceSession.run only adds Python-side input checks, which act does itself
        inner = getattr(sess, "_sess", None)
        self._run = inner.run if inner is not None and hasattr(inner, "run") else sess.run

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
        feed = {"obs": x}
        n = x.shape[0]
        try:
            for k, dt in self._state_dtypes:
                v = state[k]
                if type(v) is not np.ndarray or v.dtype != dt or v.shape[0] != n:
                    v = self._coerce_state(k, v, dt, n)
                feed[k] = v
        except KeyError:
            if "trk_rows" in self.state_names and "trk_rows" not in state and "trk_x" in state:
                return self.act(obs, {**state, "trk_rows": rows_of(state)})     # an agent's own state
            raise ValueError(f"state must be a dict with {', '.join(self.state_names)} "
                             "(use initial_state(n))") from None
        except (TypeError, IndexError):
            raise ValueError(f"state must be a dict with {', '.join(self.state_names)} "
                             "(use initial_state(n))") from None
        res = self._run(self.output_names, feed, None)
        self._res = res
        a = res[self._action_index]
        return (int(a[0]) if single else a), {k: res[i] for i, k in self._next_index}

    @staticmethod
    def _coerce_state(k: str, v: Any, dt: np.dtype, n: int) -> np.ndarray:
        v = np.asarray(v, dtype=dt)
        if v.ndim == 0 or v.shape[0] != n:
            raise ValueError(f"state {k!r} is for {len(v) if v.ndim else 0} envs, obs for {n}")
        return v

    @property
    def last(self) -> dict[str, np.ndarray]:
        """The head outputs of the latest ``act`` (``action``, ``q``; Layered-RQN: ``choice``, ``q_avoid``...)."""
        res = getattr(self, "_res", None)
        return {} if res is None else {k: res[i] for i, k in self._head_index}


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
