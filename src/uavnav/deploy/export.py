"""Export a trained agent's whole policy step (greedy) as one ONNX graph.

The graph mirrors ``Agent.act(obs, state)`` with ``explore=False``, for a batch of B envs:

inputs
    obs        (B, W) float32   the raw sensor numbers (W = sectors + 2: readings / range, target
                                distance / diagonal (-1 covered), target bearing / pi (0 covered))
    memory     (B, 2) float64   dead-reckoned target offset in metres (NaN: target never seen yet)
    DQN, DDQN, DPQN:
    stack      (B, F, W) float32  the last F network inputs (F = frame_stack)
    fresh      (B,) bool          True at an episode start (the stack is then filled with this frame)
    DRQN:
    s          (B, 2L, H) float32 LSTM state: rows 0..L-1 are h of each layer, L..2L-1 are c
    Layered-RQN:
    s_avoid, s_acquire (B, 2L, H), s_packed (B, 2Lp, Hp) float32   the three networks' LSTM states (no
                       s_packed with fusion = "verdict": the Packed Network chooses nothing, the graph leaves it out)
    hist_range (B, K, S) float32  the K previous frames' readings, newest first (NaN before; history K > 0)
    hist_act   (B, K) int64       the K previous flown headings (-1: none yet; history K > 0)
    with sensor_delta (any algorithm):
    prev_range (B, S) float32     the last frame's readings (NaN at an episode start)
    with tracker_input (any algorithm): the track front end's state (``planners/track_graph.py``, T = tracker_tracks)
    trk_pos    (B, 2) float64     UAV position dead-reckoned from the start (0 at the start)
    trk_origin (B, 2) float64     absolute coordinate of the start per axis (NaN: not fixed by a wall yet)
    trk_rows   (B, T, 21) float64 one row per track slot, used slots first: 0-3 the mean (x, y, vx, vy), 4-19 the
                                covariance row by row, 20 consecutive misses + 1 (0: an empty slot, all zeros);
                                the agent's trk_x, trk_p, trk_misses as one tensor (``graph_state``)
    The inputs come in the agent's state order (``graph_state_names``).
outputs
    action     (B,) int64       heading index k: fly 2*pi*k/16 (greedy: argmax, first on ties; with
                                tracker_veto among the clear headings; Layered-RQN: see below)
    q          (B, 16) float32  Q-values of the headings (Layered-RQN: of the network its choice picked)
    Layered-RQN: choice (B,) int64 (0 avoid, 1 acquire), q_avoid, q_acquire (B, 16), q_packed (B, 2) (not with
                 fusion = "verdict")
    next_<name> for every state input <name>, same shape and dtype: feed it back on the next frame.

What happens inside, in the agent's order: target dead reckoning while covered (``features.py``,
in float64 like the agent), the bearing encoding (baselines), the readings' change (``sensor_delta``),
the history (Layered-RQN), the track front end's clearance of every heading (``tracker_input``: its
Kalman tracks take in the frame, ``clip(clear, -c, c) / c`` appended), the frame stack (DQN family) or
the LSTM step(s), then the heading: the baselines' argmax (``tracker_veto``: among the headings the
front end finds clear); Layered-RQN's Acquire argmax, the Avoid heading (argmax, or with a dense critic
the safe heading nearest Acquire's, after the veto) and the choice (the Packed Network's argmax, or the
verdict: acquire where the safety of Acquire's heading is > 0); last the dead-reckoned target offset and
the front end's tracks predicted after flying the chosen heading.

``metadata_props`` (all strings; JSON where structured): ``format`` (``uavnav-policy-step/1``),
``algorithm``, ``uavnav_version``, ``training_scenario``, ``observation_width``,
``observation_sectors``, ``observation_layout``, ``action_count``, ``action_headings`` (``2*pi*k/16``),
``packed_network`` (Layered-RQN: ``in the graph``, or why not), ``state`` (JSON list of {name, next, dtype,
shape, initial, doc}: the per-row ``initial`` value is ``0``, ``-1``, ``"nan"`` or ``true``: a caller builds the
episode-start state from it), ``outputs``, ``env_spec``, ``source_model``.

The file is ONNX opset 20 (``OPSET``): after the TorchScript export, ``graph_pass.fold_any`` writes each ``any``
the exporter spells as three nodes as one bool ``ReduceMax``, which opset 20 has (fewer nodes at batch 1).
"""

from __future__ import annotations

import json
import math
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents import registry
from uavnav.deploy import FORMAT, OPSET
from uavnav.deploy.graph_pass import ANY_OPSET, fold_any

SUPPORTED = registry.EXPORTABLE
"""The algorithms this module exports (from ``uavnav.agents.registry``)."""


def _torch_modules():
    """(torch, nn) imported lazily: this module is importable without torch."""
    import torch
    from torch import nn

    return torch, nn


def _onnx_lstm_layer():
    """An autograd Function: one LSTM layer, one frame; in torch the cell of ``nets.LSTMQ.step``, in the
    exported graph one ONNX ``LSTM`` node (its W, R, B in ONNX's gate order i, o, f, c)."""
    import torch

    class LSTMLayer(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x, h0, c0, w_ih, w_hh, b, W, R, B, hidden):  # noqa: N803 (ONNX's names)
            gates = torch.addmm(b, x[0], w_ih.t()) + h0[0] @ w_hh.t()
            i, f, g, o = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * c0[0] + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            return h[None], c[None]

        @staticmethod
        def symbolic(g, x, h0, c0, w_ih, w_hh, b, W, R, B, hidden):  # noqa: N803
            none = g.op("prim::Constant")
            none.setType(torch._C.OptionalType.ofTensor())
            _, yh, yc = g.op("LSTM", x, W, R, B, none, h0, c0, hidden_size_i=int(hidden), outputs=3)
            return yh, yc

    return LSTMLayer


class _LSTMExport:
    """The layers of an ``LSTMQ``'s ``nn.LSTM`` as (torch weights, ONNX W/R/B) for :func:`_onnx_lstm_layer`."""

    def __init__(self, module, net, prefix: str) -> None:
        import torch

        lstm = net.lstm
        self.layers, self.hidden = int(net.layers), int(net.hidden)
        H = self.hidden
        order = torch.cat([torch.arange(0, H), torch.arange(3 * H, 4 * H), torch.arange(H, 2 * H),
                           torch.arange(2 * H, 3 * H)])        # torch i, f, g, o -> ONNX i, o, f, c
        self.names = []
        for k in range(self.layers):
            w_ih, w_hh = getattr(lstm, f"weight_ih_l{k}").detach(), getattr(lstm, f"weight_hh_l{k}").detach()
            b_ih, b_hh = getattr(lstm, f"bias_ih_l{k}").detach(), getattr(lstm, f"bias_hh_l{k}").detach()
            tensors = {"w_ih": w_ih, "w_hh": w_hh, "b": b_ih + b_hh, "W": w_ih[order][None].contiguous(),
                       "R": w_hh[order][None].contiguous(), "B": torch.cat([b_ih[order], b_hh[order]])[None]}
            names = {}
            for key, t in tensors.items():
                names[key] = f"{prefix}_l{k}_{key}"
                module.register_buffer(names[key], t.clone())
            self.names.append(names)

    def step(self, module, x3, state):
        """(top layer h (1, B, H), next state (B, 2L, H)) from x3 (1, B, in) and state (B, 2L, H)."""
        import torch

        fn = module.lstm_fn
        L = self.layers
        # 2L tensors (1, B, H): h of each layer, then c (the reshape, a no-op, keeps onnxruntime from moving the
        # transpose past the split, which would make it 2L transposes)
        parts = state.transpose(0, 1).reshape(2 * L, -1, self.hidden).split(1, dim=0)
        inp, hs, cs = x3, [], []
        for k in range(L):
            n = self.names[k]
            b = {key: getattr(module, v) for key, v in n.items()}
            h, c = fn.apply(inp, parts[k], parts[L + k], b["w_ih"], b["w_hh"], b["b"], b["W"], b["R"], b["B"],
                            self.hidden)
            hs.append(h)
            cs.append(c)
            inp = h
        return inp, torch.cat(hs + cs, dim=0).transpose(0, 1)


LAYERED_PLAIN: tuple[tuple[str, Any], ...] = ()
"""Layered-RQN options the ONNX step does not hold yet, with their exportable value (none left: the track
front end, the veto, the dense critics' safe heading, the verdict, history and packed_sees_avoid are all in
the graph). :func:`unsupported` refuses a model with any of these, naming the option."""


BASELINE_PLAIN: tuple[tuple[str, Any], ...] = ()
"""Baseline (DQN family, DRQN) input options the ONNX step does not hold yet (agents/extras.py), with their
exportable value (none left: ``sensor_delta``, ``tracker_input`` and ``tracker_veto`` are in the graph)."""

def unsupported(agent: Any) -> str | None:
    """Why ``agent`` cannot be exported (an error message naming the option), or None if it can."""
    algo = getattr(agent, "algo", None)
    if algo not in SUPPORTED:
        return f"cannot export algorithm {algo!r}; exportable: {', '.join(SUPPORTED)}"
    if registry.info(algo).family == "peer":
        return None                                 # every peer: uavnav.deploy.peer_export
    if algo != "layered-rqn":
        for key, plain in BASELINE_PLAIN:
            if getattr(agent.config, key, plain) != plain:
                return (f"cannot export a {algo} trained with {key}={getattr(agent.config, key)!r} yet; "
                        f"exportable: {key}={plain!r} (e.g. configs/algos/{algo}-plain.toml)")
    if algo == "layered-rqn":
        for key, plain in LAYERED_PLAIN:
            if getattr(agent.config, key, plain) != plain:
                return (f"cannot export a Layered-RQN trained with {key}={getattr(agent.config, key)!r} yet; "
                        f"exportable: {key}={plain!r} (e.g. configs/algos/layered-rqn-paper.toml)")
    if getattr(agent.config, "tracker_input", False) and int(agent.spec.num_sectors) < 4:
        return (f"cannot export a {algo} with tracker_input on {agent.spec.num_sectors} sectors; the track front "
                "end needs num_sectors >= 4")
    return None


def packed_in_graph(agent: Any) -> bool:
    """Whether the graph holds the Packed Network: not for a Layered-RQN with ``fusion = "verdict"``, where it
    chooses nothing (nor is it trained): the heading, the choice and every state the heading depends on are the
    same without it, so the graph leaves out its two LSTM layers, its head and its state."""
    return not (agent.algo == "layered-rqn" and agent.config.fusion == "verdict")


def agent_only_state(agent: Any) -> tuple[str, ...]:
    """The agent's acting state keys the graph neither reads nor writes: where :func:`packed_in_graph` is False, the
    Packed Network's ``s_packed``."""
    return () if packed_in_graph(agent) else ("s_packed",)


def graph_state_names(agent: Any) -> list[str]:
    """The graph's state inputs (and, as ``next_<name>``, outputs), in the agent's order: its acting state keys
    less :func:`agent_only_state`, with :data:`ROWS_OF` as one ``trk_rows`` where ``trk_x`` is."""
    skip, out = agent_only_state(agent), []
    for k in agent.initial_state(1):
        if k in ROWS_OF:
            out += ["trk_rows"] if k == ROWS_OF[0] else []
        elif k not in skip:
            out.append(k)
    return out


def graph_state(agent: Any, state: dict) -> dict[str, np.ndarray]:
    """The exported graph's state (``graph_state_names``) from the agent's acting ``state``: the same arrays, with
    ``trk_x``, ``trk_p``, ``trk_misses`` as ``trk_rows`` (see :data:`ROWS_OF`, ``policy.rows_of``)."""
    from uavnav.deploy.policy import rows_of

    return {k: rows_of(state) if k == "trk_rows" else state[k] for k in graph_state_names(agent)}


def build_step_module(agent: Any):
    """(``nn.Module`` whose forward(obs, *state) is the agent's greedy policy step, its head output names).

    ``state`` are the tensors of :func:`graph_state_names`, in that order; forward returns the heads, then
    the next value of every state tensor in the same order.

    Built for a lean graph at batch 1 (every ONNX node costs about a microsecond in onnxruntime): the
    LSTMs as ONNX ``LSTM`` nodes, the heading heads' shared view of the frame computed once.
    """
    torch, nn = _torch_modules()
    algo = getattr(agent, "algo", None)
    if algo not in SUPPORTED:
        raise ValueError(f"cannot export algorithm {algo!r}; exportable: {', '.join(SUPPORTED)}")
    if registry.info(algo).family == "peer":
        from uavnav.deploy.peer_export import build_peer_module

        return build_peer_module(agent)
    encoding = str(getattr(agent.config, "bearing_encoding", "angle"))
    if encoding not in ("angle", "cos_sin"):
        raise ValueError(f"cannot export bearing_encoding={encoding!r}; exportable: angle, cos_sin")
    reason = unsupported(agent)
    if reason:
        raise ValueError(reason)
    step = _step_base(nn, agent, encoding)
    if registry.info(algo).network == "stack":
        return _dqn_step(step, agent), ["action", "q"]
    if algo == "drqn":
        return _drqn_step(step, agent), ["action", "q"]
    heads = ["action", "q", "choice", "q_avoid", "q_acquire"] + (["q_packed"] if packed_in_graph(agent) else [])
    return _layered_step(step, agent), heads


TRACK_STATE = ("trk_pos", "trk_origin", "trk_rows")
"""The track front end's state tensors in the graph, in ``TrackFrontEnd.observe_rows``' argument order."""

ROWS_OF = ("trk_x", "trk_p", "trk_misses")
"""The agent's track arrays (``TrackPlanner.pack``'s) that the graph carries as one tensor, ``trk_rows`` (B, T, 21):
x (columns 0-3), p row-major (4-19), misses + 1 (20; 0 = an empty slot): one input and one output instead of three,
and none of the nodes that would split and join them."""


def _step_base(nn: Any, agent: Any, encoding: str) -> type:
    """The base class of every family's step module: preprocessing, bearing encoding, dead reckoning, the
    optional inputs (readings' change, the track front end's clearance ring) and the front end's advance."""
    torch, _ = _torch_modules()

    spec, cfg = agent.spec, agent.config
    width = int(spec.obs_dim)
    names = graph_state_names(agent)
    tracker = bool(getattr(cfg, "tracker_input", False))
    clip = float(cfg.safety_clip if agent.algo == "layered-rqn" else getattr(cfg, "tracker_clip", 20.0))

    class Step(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            _step_init(self, agent, names, tracker, clip)
            self.encoding = encoding

        def forward(self, obs, *state):
            st = dict(zip(self.state_names, state))
            heads, nxt = self.step(obs, st)
            return (*heads, *(nxt[k] for k in self.state_names))

        def preprocess(self, obs, memory):
            """(network input (B, W) float32, target offset now (B, 2) float64): the readings, then the target
            columns of :func:`_target_columns`."""
            x_t, offset = _target_columns(self, obs, memory, width)
            return torch.cat([obs[:, :width - 2], x_t], dim=1), offset

        def target(self, obs, memory):
            """(the input's target columns (B, 2) float32, target offset now (B, 2)): see :func:`_target_columns`."""
            return _target_columns(self, obs, memory, width)

        def encode(self, x_t):
            """The baselines' ``bearing_encoding`` of the target columns: see :func:`_encode_bearing`."""
            return _encode_bearing(self, x_t, encoding)

        def delta(self, now, st, nxt):
            """``sensor_delta`` of this frame's readings ``now``: see :func:`_sensor_delta`."""
            return _sensor_delta(self, now, st, nxt)

        def track_ring(self, obs, st):
            """(the front end's clearance ring (B, 16) float32, its state after taking in the frame)."""
            clear, mid = self.front.observe_rows(obs, *(st[k] for k in TRACK_STATE))
            ring = (torch.clamp(clear, -self.clip, self.clip) / self.clip).float()
            return ring, mid

        def track_advance(self, mid, action, nxt):
            nxt.update(zip(TRACK_STATE, self.front.predict(mid, action, as_rows=True)))

        def greedy(self, q, ring):
            """argmax of q (B, 16), with ``tracker_veto`` vetoed by the ring: see :func:`_greedy_heading`."""
            return _greedy_heading(q, ring, bool(getattr(cfg, "tracker_veto", False)))

        def fly(self, offset, action):
            return offset - self.step_unit[action]                 # speed * unit[a], the same product

    return Step


def _step_init(m: Any, agent: Any, names: list[str], tracker: bool, clip: float) -> None:
    """The base step module's buffers and settings (``_step_base``'s ``Step.__init__``)."""
    torch, _ = _torch_modules()
    from uavnav.sim.world import UNIT_HEADINGS

    spec, cfg = agent.spec, agent.config
    sectors = int(spec.num_sectors)
    m.register_buffer("unit", torch.from_numpy(np.ascontiguousarray(UNIT_HEADINGS, dtype=np.float64)))
    m.register_buffer("step_unit", float(spec.uav_speed) * m.unit)
    # the target columns (distance / diagonal, bearing / pi) -> d, b, b - pi/2, distance / diagonal: one product
    # (each column one exact-zero-padded term) and one bias (see _sighting)
    m.register_buffer("sight_map", torch.tensor([[float(spec.diagonal), 0.0, 0.0, 1.0], [0.0, math.pi, math.pi, 0.0]],
                                                dtype=torch.float64))
    m.register_buffer("sight_bias", torch.tensor([0.0, 0.0, -math.pi / 2, 0.0], dtype=torch.float64))
    m.register_buffer("phase", torch.tensor([[0.0, math.pi / 2]], dtype=torch.float64))
    m.register_buffer("tiny_x", torch.tensor([[1e-150, 0.0]], dtype=torch.float64))
    m.register_buffer("one", torch.ones((), dtype=torch.float32))
    m.register_buffer("zero", torch.zeros((), dtype=torch.float32))
    m.diag, m.speed, m.width = float(spec.diagonal), float(spec.uav_speed), int(spec.obs_dim)
    m.target_memory = bool(cfg.target_memory)
    m.lstm_fn = _onnx_lstm_layer()
    m.state_names = list(names)
    m.sectors = sectors
    m.tracker = tracker
    if tracker:
        from uavnav.planners.track_graph import TrackFrontEnd

        planner = (agent.front if agent.algo == "layered-rqn" else agent.front_end()).planner
        m.front = TrackFrontEnd(planner, num_sectors=sectors, max_tracks=int(cfg.tracker_tracks))
        m.clip = clip


def _sensor_delta(m: Any, now: Any, st: dict, nxt: dict) -> Any:
    """``sensor_delta``: the readings' change since the last frame (0 at an episode start), (B, S); ``now``: this
    frame's readings (B, S)."""
    torch, _ = _torch_modules()
    prev = st["prev_range"]
    nxt["prev_range"] = now
    return torch.where(torch.isnan(prev), m.zero, now - prev)


def _greedy_heading(q: Any, ring: Any, veto: bool) -> Any:
    """argmax of q (B, 16); with ``veto`` among the headings the ring finds clear (none clear: the least blocked)."""
    torch, _ = _torch_modules()
    a = torch.argmax(q, dim=1)
    if not veto:
        return a
    # one ArgMax: over q where some heading is clear (the others at -inf), over the ring where none is
    clear = ring > 0.0
    by_q = torch.where(clear, q, -math.inf)
    return torch.argmax(torch.where(clear.any(dim=1, keepdim=True), by_q, ring), dim=1)   # any: one ReduceMax


def _sighting(m: Any, tgt: Any, memory: Any) -> tuple[Any, Any, Any, Any]:
    """(the distance column of ``tgt`` (B, 2: distance / diagonal, bearing / pi) as float64 (B, 1), (cos b, sin b)
    (B, 2) float64, visible (B, 1), the target offset now (B, 2) float64: seen, or the dead-reckoned ``memory``), as
    ``features.seen_offset`` gives them; sin b as cos(b - pi/2), so that one ``Cos`` gives both. d, b, b - pi/2 and
    the distance column come from one product and one bias (a ``Gemm``): each product column is one term (the
    others exact zeros), so d = distance * diagonal and b = bearing * pi round once, and b - pi/2 a second time,
    as a product then a subtraction do."""
    torch, _ = _torch_modules()
    d, bb, dist = torch.split(torch.addmm(m.sight_bias, tgt.double(), m.sight_map), [1, 2, 1], dim=1)   # Gemm
    cs = torch.cos(bb)
    visible = d >= 0.0
    return dist, cs, visible, torch.where(visible, d * cs, memory)


def _target_columns(m: Any, obs: Any, memory: Any, width: int) -> tuple[Any, Any]:
    """(the network input's target columns (B, 2) float32: distance, bearing; target offset now (B, 2) float64):
    ``features.network_input``, whose other columns are the observation's (the step module's ``preprocess``).

    Written for few graph nodes: sin b as cos(b - pi/2), the bearing by the half-angle formula
    atan2(y, x) = 2 atan(y / (r + x)) (well conditioned wherever it is used; onnxruntime has no
    float64 Atan, so the angle is taken in float32: within ~1e-7 of the agent's float64 one).
    """
    torch, _ = _torch_modules()
    tgt = obs[:, width - 2:]                                   # distance / diagonal, bearing / pi
    _, _, visible, offset = _sighting(m, tgt, memory)
    if not m.target_memory:
        return tgt, offset
    r = torch.linalg.vector_norm(offset, dim=1, keepdim=True)       # one ReduceL2: sqrt(x^2 + y^2) bit for bit
    dist = torch.clamp(r / m.diag, max=1.0).float()
    t = offset[:, 1:] / (r + offset[:, :1])
    bear = torch.atan(t.float()) * (2.0 / math.pi)
    bear = torch.where(torch.isnan(bear), m.one, bear)              # straight behind: y = 0, x < 0
    keep = visible | torch.isnan(r)                          # seen now, or never seen: the sensors as they are
    return torch.where(keep, tgt, torch.cat([dist, bear], dim=1)), offset


def _encode_bearing(m: Any, x_t: Any, encoding: str) -> Any:
    """The baselines' ``bearing_encoding`` (``features.encode_bearing``) of the target columns (B, 2): "angle" as
    they are, "cos_sin" (B, 3): the distance, cos b and sin b (0 where the distance is negative), sin b as
    cos(b - pi/2) so that one ``Cos`` gives both (within an ulp of sin b in float64, the same float32 values)."""
    if encoding == "angle":
        return x_t
    torch, _ = _torch_modules()
    d = x_t[:, :1]
    cs = torch.cos(x_t[:, 1:].double() * math.pi - m.phase).float()
    return torch.cat([d, torch.where(d >= 0.0, cs, m.zero)], dim=1)


def _target_cos_sin(m: Any, obs: Any, memory: Any) -> tuple[Any, Any]:
    """(the target columns (B, 3) float32 under ``cos_sin`` with ``target_memory``: distance, cos b, sin b; target
    offset now (B, 2) float64): :func:`_target_columns` then :func:`_encode_bearing` in 11 nodes fewer (the
    node count ``research/bench_ort_options.py`` prints: 244 -> 233 for dqn-mixed).

    Seen now: the sensors' distance and the cosine and sine of their bearing (the same values as the two steps
    give). Covered, with a remembered offset o: min(|o| / diagonal, 1) and o / |o| (the agent: the cosine and sine
    of its float32 bearing atan2(o) / pi, within a few float32 ulps of o / |o|; (1e-150, 0) is added to o first,
    a no-op for any offset above 1e-134 m, and at o = 0 it gives the agent's bearing 0; its square does not
    underflow). Never seen: the sensors' (negative) distance and (0, 0)."""
    torch, _ = _torch_modules()
    dist, cs, visible, offset = _sighting(m, obs[:, m.width - 2:], memory)
    o = offset + m.tiny_x
    r = torch.linalg.vector_norm(o, dim=1, keepdim=True)           # one ReduceL2
    covered = torch.cat([torch.clamp(r / m.diag, max=1.0), o / r], dim=1)
    sensed = torch.cat([dist, cs * visible.double()], dim=1)                # 0 (or -0) where not visible
    return torch.where(visible | torch.isnan(r), sensed, covered).float(), offset


def _baseline_input(m: Any, obs: Any, st: dict, nxt: dict) -> tuple[Any, Any, Any, Any]:
    """(one frame's input (B, d) float32, target offset now, the front end's state after the frame or None, the
    input's last 16 columns: the clearance ring with the front end): the frame (target memory, bearing encoding),
    then ``sensor_delta`` and ``tracker_input`` (agents/extras.py)."""
    torch, _ = _torch_modules()
    if m.encoding == "cos_sin" and m.target_memory:
        enc, offset = _target_cos_sin(m, obs, st["memory"])
    else:
        x_t, offset = m.target(obs, st["memory"])
        enc = m.encode(x_t)
    parts = [obs[:, :m.width - 2], enc]                             # the readings, then the target columns
    if "prev_range" in st:
        parts.append(m.delta(obs[:, :m.sectors], st, nxt))
    mid = ring = None
    if m.tracker:
        ring, mid = m.track_ring(obs, st)
        parts.append(ring)
    x = torch.cat(parts, dim=1)
    return x, offset, mid, (x[:, -16:] if ring is None else ring)


def _dqn_step(step: type, agent: Any) -> Any:
    """The step module of DQN, DDQN and DPQN: the frame stack (refilled at an episode start), then the MLP."""
    torch, _ = _torch_modules()

    class DQNStep(step):
        def __init__(self) -> None:
            super().__init__()
            self.q = agent.q

        def step(self, obs, st):
            nxt: dict = {}
            x, offset, mid, ring = _baseline_input(self, obs, st, nxt)
            fresh = st["fresh"]
            x1 = x[:, None, :]
            stacked = torch.where(fresh.reshape(-1, 1, 1), x1, torch.cat([st["stack"][:, 1:], x1], dim=1))
            q = self.q(stacked.reshape(stacked.shape[0], -1))
            a = self.greedy(q, ring)
            nxt.update(memory=self.fly(offset, a), stack=stacked,
                       fresh=torch.logical_xor(fresh, fresh))              # all False, batch-shaped
            if mid is not None:
                self.track_advance(mid, a, nxt)
            return (a, q), nxt

    return DQNStep()


def _drqn_step(step: type, agent: Any) -> Any:
    """The step module of DRQN: one LSTM step (ONNX ``LSTM`` nodes), then the Q head."""

    class DRQNStep(step):
        def __init__(self) -> None:
            super().__init__()
            self.q = agent.q
            self.cell = _LSTMExport(self, agent.q, "q")

        def step(self, obs, st):
            nxt: dict = {}
            x, offset, mid, ring = _baseline_input(self, obs, st, nxt)
            h, nxt["s"] = self.cell.step(self, x[None], st["s"])
            q = self.q.q_from(h[0], x)
            a = self.greedy(q, ring)
            nxt["memory"] = self.fly(offset, a)
            if mid is not None:
                self.track_advance(mid, a, nxt)
            return (a, q), nxt

    return DRQNStep()


def _layered_step(step: type, agent: Any) -> Any:
    """The step module of Layered-RQN: three LSTM networks, then ``LayeredRQNAgent.policy_step`` greedy: the
    Acquire Network's argmax, the Avoid Network's heading (its argmax, or with a dense critic the safe heading
    nearest Acquire's, after the front end's veto) and the choice between them (the Packed Network's, or the
    verdict: acquire unless the Avoid Network finds Acquire's heading unsafe)."""
    torch, _ = _torch_modules()
    from uavnav.agents.nets import HeadingLSTMQ

    cfg = agent.config
    history = int(cfg.history)
    fusion = (bool(cfg.tracker_veto), cfg.avoid_critic != "td", cfg.fusion == "verdict")
    sees_avoid = bool(cfg.packed_sees_avoid)
    packed = packed_in_graph(agent)
    n_act = int(agent.spec.n_actions)

    class LayeredStep(step):
        def __init__(self) -> None:
            super().__init__()
            self.avoid, self.acquire, self.packed = (agent.nets[k] for k in ("avoid", "acquire", "packed"))
            self.cells = {k: _LSTMExport(self, agent.nets[k], k)
                          for k in ("avoid", "acquire", "packed")[:3 if packed else 2]}
            self.shared_view = all(isinstance(n, HeadingLSTMQ) for n in (self.avoid, self.acquire))
            if self.shared_view:
                _view_buffers(self, self.avoid)
            ks = torch.arange(n_act, dtype=torch.int64)
            self.register_buffer("ks", ks)
            self.register_buffer("n_act", torch.tensor(n_act, dtype=torch.int64))
            gap = torch.remainder(torch.abs(ks[None, :] - ks[:, None]), n_act)
            self.register_buffer("circ", torch.minimum(gap, n_act - gap))    # [w, k]: steps between headings
            self.register_buffer("veto_eps", torch.tensor(1e-3, dtype=torch.float32))

        def step(self, obs, st):
            nxt: dict = {}
            x, offset, mid, ring = _layered_input(self, obs, st, nxt, history)
            x3 = x[None]
            z = _local_view(self, x) if self.shared_view else None
            h_v, nxt["s_avoid"] = self.cells["avoid"].step(self, x3, st["s_avoid"])
            h_q, nxt["s_acquire"] = self.cells["acquire"].step(self, x3, st["s_acquire"])
            q_v = _net_head(self.avoid, h_v[0], x, z)
            q_q = _net_head(self.acquire, h_q[0], x, z)
            acquire = torch.argmax(q_q, dim=1)
            q_p = None
            if packed:
                xp = x
                if sees_avoid:     # LayeredRQNAgent.packed_input
                    at = torch.gather(q_v, 1, acquire[:, None])
                    xp = torch.cat([x, torch.tanh(at), torch.tanh(q_v.max(dim=1, keepdim=True).values)], dim=1)
                h_p, nxt["s_packed"] = self.cells["packed"].step(self, xp[None], st["s_packed"])
                q_p = self.packed.q_from(h_p[0], xp)
            a, q, choice = _layered_fusion(self, ring, q_v, q_q, q_p, acquire, *fusion)
            nxt["memory"] = self.fly(offset, a)
            if history:
                nxt["hist_act"] = torch.cat([a[:, None], st["hist_act"][:, :-1]], dim=1)
            if mid is not None:
                self.track_advance(mid, a, nxt)
            return (a, q, choice, q_v, q_q) + ((q_p,) if packed else ()), nxt

    return LayeredStep()


def _view_buffers(m: Any, net: Any) -> None:
    """The buffers of :func:`_local_view` for a ``HeadingLSTMQ`` ``net``: ``view_idx`` (n, z_dim - 2), every
    rolled input's column of x per heading, in ``local_view``'s order, then the target distance's; ``view_angles``
    (n, 2): each heading's angle and that angle + pi/2."""
    torch, _ = _torch_modules()
    ns, n = net.ns, net.n
    cols = [net.roll_idx] + ([net.roll_idx + ns + 2] if net.delta else [])
    at = net.base
    for _ in range(net.history):                              # past readings, rolled like the readings
        cols.append(net.roll_idx + at)
        at += ns
    for _ in range(net.history + net.rings):                  # past flown headings and rings, rolled by heading
        cols.append(net.act_idx + at)
        at += n
    cols.append(torch.full((n, 1), ns))                      # the target distance, every heading alike
    m.register_buffer("view_idx", torch.cat(cols, dim=1).long())
    m.register_buffer("view_angles", torch.stack([net.angles, net.angles + math.pi / 2], dim=1).float())


def _local_view(m: Any, x: Any) -> Any:
    """``HeadingLSTMQ.local_view`` (B, n, z_dim) in few nodes: one gather of every rolled input, and the target's
    (cos, sin) relative to each heading as one cos (sin t = cos(t - pi/2): within ~1e-7 of the agent's float32 sin)."""
    torch, _ = _torch_modules()
    ns = m.sectors
    z = x[:, m.view_idx]                                                 # (B, n, z_dim - 2): ..., distance
    rel = x[:, ns + 1:ns + 2, None] * math.pi - m.view_angles            # (B, n, 2): bearing - heading (- pi/2)
    return torch.cat([z, torch.cos(rel) * (z[..., -1:] >= 0).float()], dim=2)


def _net_head(net: Any, h: Any, x: Any, z: Any) -> Any:
    """A network's Q row from its LSTM output (``HeadingLSTMQ.q_from`` on the shared view ``z`` if given)."""
    torch, _ = _torch_modules()
    if z is None:
        return net.q_from(h, x)
    hid = torch.relu(net.head(h)[:, None, :] + net.head_z(z))        # HeadingLSTMQ.q_from, z shared
    return net.head_out(hid)[..., 0]              # (a 1-D product would save a node but round otherwise than torch)


def _layered_input(m: Any, obs: Any, st: dict, nxt: dict, history: int) -> tuple[Any, Any, Any, Any]:
    """(the networks' input (B, d) float32, target offset now, the front end's state after the frame or None, the
    input's last 16 columns: the clearance ring with the front end)."""
    torch, _ = _torch_modules()
    x, offset = m.preprocess(obs, st["memory"])
    now = obs[:, :m.sectors]                                  # x's first columns: the readings as they are
    parts = [x]
    if "prev_range" in st:
        parts.append(m.delta(now, st, nxt))
    if history:
        parts += _history_input(m, now, st, nxt, history)
    mid = ring = None
    if m.tracker:
        ring, mid = m.track_ring(obs, st)
        parts.append(ring)
    if len(parts) > 1:
        x = torch.cat(parts, dim=1)
    return x, offset, mid, (x[:, -16:] if ring is None else ring)


def _history_input(m: Any, now: Any, st: dict, nxt: dict, history: int) -> list[Any]:
    """``history``: the K previous frames' readings and flown headings (one-hot), newest first.

    NaN readings (before the start) take the next newer frame's (the episode's first frame stands in); no
    heading flown yet is all zeros.
    """
    torch, _ = _torch_modules()
    past, older = [], now
    hist = st["hist_range"]
    for k in range(history):
        hk = hist[:, k]
        older = torch.where(torch.isnan(hk), older, hk)
        past.append(older)
    acts = st["hist_act"]
    onehot = (acts[..., None] == m.ks).float()                             # -1 matches none
    nxt["hist_range"] = torch.cat([now[:, None], hist[:, :-1]], dim=1)
    return [torch.cat(past, dim=1), onehot.reshape(onehot.shape[0], -1)]


def _safe_heading(m: Any, safety: Any, wanted: Any) -> Any:
    """``LayeredRQNAgent.safe_heading``: the heading nearest ``wanted`` with safety > 0, else the safest
    (argmin / argmax: the first on ties, as numpy's)."""
    torch, _ = _torch_modules()
    steps = m.circ[wanted]                                   # (B, n): min(|k - wanted| mod n, n - that)
    safe = safety > 0.0
    nearest = torch.argmin(torch.where(safe, steps, m.n_act), dim=1)
    return torch.where(safety.amax(dim=1) > 0.0, nearest, torch.argmax(safety, dim=1))    # any safe


def _layered_fusion(m: Any, clear: Any, q_v: Any, q_q: Any, q_p: Any, acquire: Any, veto: bool, dense: bool,
                    verdict: bool) -> tuple[Any, Any, Any]:
    """(heading, its network's Q row, choice: 0 = Avoid's): ``LayeredRQNAgent.policy_step``'s fusion; ``clear``
    (B, 16): what the veto reads, the input's last 16 columns (the clearance ring)."""
    torch, _ = _torch_modules()

    safety = q_v
    if veto:           # LayeredRQNAgent.veto
        blocked = torch.minimum(q_v, m.zero) + (torch.minimum(clear, m.zero) - m.veto_eps)
        safety = torch.where(clear > 0.0, q_v, blocked)
    avoid = _safe_heading(m, safety, acquire) if dense else torch.argmax(q_v, dim=1)
    if verdict:
        choice = (torch.gather(safety, 1, acquire[:, None])[:, 0] > 0.0).long()
    else:
        choice = torch.argmax(q_p, dim=1)
    is_avoid = choice == 0
    a = torch.where(is_avoid, avoid, acquire)
    q = torch.where(is_avoid[:, None], q_v, q_q)
    return a, q, choice


def _fill(row: np.ndarray) -> Any:
    """The constant a state row starts at (0, "nan", True...); ValueError if the row is not constant."""
    flat = np.asarray(row).reshape(-1)
    if flat.dtype == np.bool_:
        if not (flat == flat[0]).all():
            raise ValueError("a boolean initial state is not constant")
        return bool(flat[0])
    if np.isnan(flat).all():
        return "nan"
    if not (flat == flat[0]).all():
        raise ValueError("an initial state row is not constant")
    return float(flat[0])


STATE_DOCS = {
    "memory": "dead-reckoned target offset in metres (NaN: target never seen yet)",
    "stack": "the last frame_stack network inputs (refilled with the frame where fresh)",
    "fresh": "True at an episode start",
    "s": "LSTM state: rows 0..L-1 h of each layer, L..2L-1 c",
    "s_avoid": "Avoid Network LSTM state (h rows, then c rows)",
    "s_acquire": "Acquire Network LSTM state (h rows, then c rows)",
    "s_packed": "Packed Network LSTM state (h rows, then c rows)",
    "prev_range": "the last frame's readings / range (NaN at an episode start; sensor_delta)",
    "hist_range": "the K previous frames' readings, newest first (NaN before the start; history)",
    "hist_act": "the K previous flown headings, newest first (-1: none yet; history)",
    "trk_pos": "track front end: UAV position dead-reckoned from the start, metres",
    "trk_origin": "track front end: absolute coordinate of the start per axis (NaN: not fixed by a wall yet)",
    "trk_rows": "track front end: one row per track slot (T = tracker_tracks; used slots first): columns 0-3 the "
                "mean (x, y, vx, vy), world-fixed frame; 4-19 the 4x4 covariance row by row; 20 consecutive "
                "misses + 1 (0: an empty slot, all zeros)",
}
"""What each state tensor holds (the ``doc`` of its ``state`` metadata entry)."""


def state_spec(agent: Any) -> list[dict[str, Any]]:
    """The state inputs in graph order: {name, next, dtype, shape (per row: "batch" first), initial, doc}.

    Every agent state key except :func:`agent_only_state` (the graph does not need those), the track arrays as
    ``trk_rows`` (:func:`graph_state`).
    """
    init = graph_state(agent, agent.initial_state(1))
    out = []
    for name in graph_state_names(agent):
        v = np.asarray(init[name])
        entry = {"name": name, "next": f"next_{name}", "dtype": str(v.dtype), "shape": ["batch", *v.shape[1:]],
                 "initial": _fill(v[0])}
        if name in STATE_DOCS:
            entry["doc"] = STATE_DOCS[name]
        out.append(entry)
    return out


def _metadata(agent: Any, states: list[dict], outputs: list[str]) -> dict[str, str]:
    import uavnav

    spec = agent.spec
    width = int(spec.obs_dim)
    sectors = int(getattr(spec, "num_sectors", width - 2))
    meta = dict(getattr(agent, "metadata", {}) or {})
    source = {k: meta[k] for k in ("path", "seed", "episodes", "env_steps", "updates", "git_commit", "saved_at")
              if k in meta}
    layout = (f"obs[0:{sectors}]: rangefinder reading of sector k (centred on heading 2*pi*k/{sectors}, "
              f"counter-clockwise from +x) / range {spec.sensor_range:g} m, 1 = nothing in range; "
              f"obs[{sectors}]: target distance / {spec.diagonal:.6f} m (-1 while the target is covered); "
              f"obs[{sectors + 1}]: target bearing / pi in [-1, 1] (0 while covered)")
    out = {
        "format": FORMAT,
        "algorithm": agent.algo,
        "uavnav_version": uavnav.__version__,
        "training_scenario": str(spec.scenario),
        "observation_width": str(width),
        "observation_sectors": str(sectors),
        "observation_layout": layout,
        "action_count": str(int(spec.n_actions)),
        "action_headings": f"action k flies heading 2*pi*k/{int(spec.n_actions)} rad (counter-clockwise from +x) "
                           f"at {spec.uav_speed:g} m/frame",
        "state": json.dumps(states),
        "outputs": json.dumps(outputs + [s["next"] for s in states]),
        "env_spec": json.dumps(spec.to_dict(), sort_keys=True),
        "source_model": json.dumps(source, sort_keys=True, default=str),
    }
    if agent.algo == "layered-rqn":
        out["packed_network"] = ("in the graph" if packed_in_graph(agent) else
                                 "left out: fusion = verdict, so the Packed Network chooses nothing (its state "
                                 "s_packed and its q_packed are not in the graph)")
    return out


def probe_batch(agent: Any, n: int = 8, seed: int = 0) -> np.ndarray:
    """A batch of plausible observations (some with the target covered), for checks and tracing."""
    rng = np.random.default_rng(seed)
    w = int(agent.spec.obs_dim)
    obs = np.empty((n, w), dtype=np.float32)
    obs[:, :w - 2] = rng.uniform(0.05, 1.0, size=(n, w - 2))
    obs[:, w - 2] = rng.uniform(0.05, 0.9, size=n)
    obs[:, w - 1] = rng.uniform(-1.0, 1.0, size=n)
    covered = np.arange(n) % 3 == 1
    obs[covered, w - 2], obs[covered, w - 1] = -1.0, 0.0
    return obs


def trace_step(module: Any, probe: np.ndarray, state: dict, states: list[dict], heads: list[str], opset: int,
               quiet: type[Warning] = DeprecationWarning) -> tuple[Any, list[str], list[str]]:
    """(the ONNX model of ``module``'s forward(obs, *state) traced by the TorchScript exporter on the ``probe``
    observations and the graph ``state`` (keyed by ``states``' names), its input names, its output names), the
    batch axis dynamic; warnings of the kind ``quiet`` (the exporter's deprecation notice) are not shown."""
    import onnx

    torch, _ = _torch_modules()
    args = (torch.from_numpy(probe),) + tuple(torch.from_numpy(np.ascontiguousarray(state[s["name"]]))
                                              for s in states)
    input_names = ["obs"] + [s["name"] for s in states]
    output_names = heads + [s["next"] for s in states]
    dynamic = {name: {0: "batch"} for name in input_names + output_names}
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "step.onnx"
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", quiet)
            torch.onnx.export(module, args, str(raw), input_names=input_names, output_names=output_names,
                              dynamic_axes=dynamic, opset_version=opset, dynamo=False, do_constant_folding=True)
        model = onnx.load(str(raw))
    return model, input_names, output_names


def write_step(model: Any, out: Path, doc: str, meta: dict[str, str]) -> None:
    """``model`` with its doc string and ``metadata_props`` ``meta``, checked by onnx and written to ``out``
    atomically (a temporary file beside it, then renamed)."""
    import onnx

    model.doc_string = doc
    model.producer_name = "uavnav"
    del model.metadata_props[:]
    for k, v in meta.items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(model)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_name(out.name + ".tmp")
    onnx.save(model, str(tmp_out))
    tmp_out.replace(out)


def step_summary(out: Path, algo: str, model_dir: Any, opset: int, inputs: list[str], outputs: list[str],
                 states: list[dict]) -> dict[str, Any]:
    """The summary ``export_onnx`` returns (``uavnav export --json``), before its ``check``."""
    return {"out": str(out), "algorithm": algo, "model": str(model_dir), "opset": opset,
            "bytes": out.stat().st_size, "inputs": inputs, "outputs": outputs, "state": states}


def export_onnx(model_dir: Any, out: Any, opset: int = OPSET, check: bool = True) -> dict[str, Any]:
    """Export the model in ``model_dir`` (a model or run directory; a Stable-Baselines3 peer's too, see
    :mod:`uavnav.deploy.peer_export`) to ``out`` (.onnx); returns a summary.

    ``check``: run the file in onnxruntime beside the agent on a few frames (covered and visible
    target, episode start and later) and raise RuntimeError if a Q-value differs by more than 1e-4 or
    a heading differs where the agent's own two best Q-values are further apart than that.
    """
    try:
        import onnx  # noqa: F401  (the deploy extra: a clear error before anything is loaded)
    except ImportError as e:
        raise ValueError(f"export needs the onnx package (pip install 'uavnav[deploy]'): {e}") from None
    from uavnav import agents

    agent = agents.load(str(model_dir))
    if registry.info(agent.algo).family == "peer":                # SB3's networks: uavnav.deploy.peer_export
        from uavnav.deploy.peer_export import export_peer

        return export_peer(agent, out, opset, check=check, model_dir=model_dir)
    module, head_outputs = build_step_module(agent)
    module.eval()
    states = state_spec(agent)
    model, input_names, output_names = trace_step(module, probe_batch(agent, 2),
                                                  graph_state(agent, agent.initial_state(2)), states,
                                                  head_outputs, opset)
    if opset >= ANY_OPSET:
        fold_any(model)                                       # each any() in one node (see graph_pass)
    out = Path(out)
    write_step(model, out, f"uavnav {agent.algo} policy step (greedy): obs + state -> action, q, next state. "
                           "See metadata_props.", _metadata(agent, states, head_outputs))
    summary = step_summary(out, agent.algo, model_dir, opset, input_names, output_names, states)
    if check:
        summary["check"] = check_against_agent(agent, out)
    return summary


def _gap(v: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Per row, the best minus the second-best value of ``v`` (N, K) among ``mask`` (inf with fewer than two)."""
    v = np.asarray(v, dtype=np.float64)
    if mask is not None:
        v = np.where(mask, v, -np.inf)
    top = np.sort(v, axis=1)[:, -2:]
    with np.errstate(invalid="ignore"):
        g = top[:, 1] - top[:, 0]
    return np.where(np.isfinite(g), g, np.inf)


def _safe_margin(safety: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """How far ``LayeredRQNAgent.safe_heading(safety, wanted)`` is from another answer, per row: the smallest
    |safety| of a heading whose sign could change it (the chosen one and every nearer or equally near one);
    with none safe, also the gap between the two safest (the argmax)."""
    s = np.asarray(safety, dtype=np.float64)
    n, k = s.shape
    ks = np.arange(k)
    steps = np.abs(ks[None, :] - np.asarray(wanted)[:, None]) % k
    steps = np.minimum(steps, k - steps)
    safe = s > 0.0
    chosen = np.where(safe, steps, k).argmin(axis=1)
    near = steps <= steps[np.arange(n), chosen][:, None]
    sign = np.where(near, np.abs(s), np.inf).min(axis=1)
    return np.where(safe.any(axis=1), sign, np.minimum(_gap(s), np.abs(s).min(axis=1)))


def agent_q(agent: Any, obs: np.ndarray, state: dict) -> dict[str, np.ndarray]:
    """The agent's own Q-values for ``obs`` and ``state`` (its code, not the graph): {"q", "margin", and per network}.

    "q" is what the exported graph's ``q`` is: the Q of the headings (Layered-RQN: of the network its choice
    picked, the Packed Network's or the verdict's; force_choice ignored; the Avoid Network's raw output, before
    the veto). "margin" (N,): how far the agent's greedy heading is from changing (the gap to the runner-up
    in every decision it took: a float32 tie where within ``check.TIE``); Layered-RQN also "choice" and
    "choice_margin" (the Packed Network's top-2 gap, or with the verdict |safety of Acquire's heading|).
    """
    import torch

    x = np.asarray(obs, dtype=np.float32)
    cfg = agent.config
    with torch.inference_mode():
        xin, _ = agent.preprocess(x, state)
        ring = xin[:, -16:]
        veto = bool(getattr(cfg, "tracker_veto", False))
        if registry.info(agent.algo).network in ("stack", "lstm"):
            if agent.algo == "drqn":
                q = agent.q.step(torch.from_numpy(xin), torch.from_numpy(state["s"]))[0].numpy()
            else:
                flat = agent.stacked(xin, state).reshape(len(x), -1)
                q = agent.q(torch.from_numpy(flat)).numpy()
            if not veto:
                return {"q": q, "margin": _gap(q)}
            ok = ring > 0.0
            margin = np.where(ok.any(axis=1), _gap(q, ok), _gap(ring))
            return {"q": q, "margin": margin}
        qs, _ = agent.q_values(xin, state)
        qs = {k: v.numpy() for k, v in qs.items()}
    q_v, q_q, q_p = qs["avoid"], qs["acquire"], qs.get("packed")        # no packed Q with the verdict
    n = len(x)
    acquire = q_q.argmax(axis=1)
    safety = agent.veto(q_v, ring) if veto else q_v
    if cfg.fusion == "verdict":
        at = safety[np.arange(n), acquire]
        choice = np.where(at > 0.0, 1, 0).astype(np.int64)
        choice_margin = np.abs(at.astype(np.float64))
    else:
        choice = q_p.argmax(axis=1)
        choice_margin = _gap(q_p)
    if cfg.avoid_critic == "td":
        avoid_margin = _gap(q_v)
    else:
        avoid_margin = np.minimum(_safe_margin(safety, acquire), _gap(q_q))      # wanted = Acquire's heading
    margin = np.minimum(choice_margin, np.where(choice == 0, avoid_margin, _gap(q_q)))
    q = np.where((choice == 0)[:, None], q_v, q_q)
    return {"q": q, "margin": margin, "choice": choice, "choice_margin": choice_margin, "q_avoid": q_v,
            "q_acquire": q_q, "q_packed": q_p}


def check_against_agent(agent: Any, path: Any, frames: int = 6, n: int = 8, atol: float = 1e-4) -> dict[str, Any]:
    """Fly ``frames`` synthetic frames of n envs through the agent and the file; RuntimeError on a mismatch."""
    from uavnav.deploy.policy import OnnxPolicy

    pol = OnnxPolicy(path)
    st_a = agent.initial_state(n)
    st_o = pol.initial_state(n)
    worst = 0.0
    for t in range(frames):
        obs = probe_batch(agent, n, seed=t)
        if t >= 2:      # the target covered from here on in half the envs: dead reckoning
            obs[::2, -2], obs[::2, -1] = -1.0, 0.0
        ref = agent_q(agent, obs, st_a)
        a_ref, st_a = agent.act(obs, st_a)
        a_onnx, st_o = pol.act(obs, st_o)
        worst = max(worst, float(np.abs(ref["q"] - pol.last["q"]).max()))
        real = (a_ref != a_onnx) & (ref["margin"] > atol)      # not a float32 tie of the agent's
        if real.any() or worst > atol:
            raise RuntimeError(f"exported graph differs from the agent at probe frame {t}: actions "
                               f"{a_ref.tolist()} vs {a_onnx.tolist()}, max |dQ| {worst:.3g}")
        if (a_ref != a_onnx).any():       # follow the agent past a tie (its state in the file's keys)
            st_o = {k: np.array(v) for k, v in graph_state(agent, st_a).items()}
    return {"frames": frames, "envs": n, "max_abs_q_diff": worst}
