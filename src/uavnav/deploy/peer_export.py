"""Export a Stable-Baselines3 peer (PPO, RecurrentPPO, QR-DQN) as one ONNX policy step, like our agents'.

The graph mirrors :class:`uavnav.agents.peers.PeerPolicy` ``act(obs, state)`` with ``explore=False`` (SB3's
``predict(..., deterministic=True)``), for a batch of B envs:

inputs
    obs        (B, W) float32       the raw sensor numbers (the layout of ``uavnav.deploy.export``)
    frames     (B, F, W) float32    the last F observations, oldest first (F = frame_stack; SB3's
                                    ``VecFrameStack`` layout, zeros before an episode's first frame)
    fresh      (B,) bool            True at an episode start (the older frames are then zeros and, for
                                    RecurrentPPO, the LSTM state is reset)
    RecurrentPPO:
    lstm_h, lstm_c (B, L, H) float32  the actor LSTM's state, batch first (``PeerPolicy``'s ``lstm_h`` and
                                    ``lstm_c`` are (L, B, H), SB3's layout: :func:`graph_state` transposes)
outputs
    action     (B,) int64           heading index k: fly 2*pi*k/16 (the argmax, first on ties)
    logits     (B, 16) float32      PPO and RecurrentPPO: the action logits (SB3's deterministic action is the
                                    argmax of their softmax)
    q          (B, 16) float32      QR-DQN: the Q-values, the mean over its quantiles
    next_<name> for every state input <name>.

The metadata is our agents' (``export._metadata``: format ``uavnav-policy-step/1``, so ``uavnav evaluate --onnx``
and :class:`uavnav.deploy.policy.OnnxPolicy` run it), the algorithm being the peer's name. Exporting loads the peer
with SB3's loader, which unpickles parts of its zip (``uavnav.agents.peers.load``): export only peers you trust;
the ONNX file it writes holds no code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

RECURRENT = "sb3-recurrent-ppo"
"""The peer with an LSTM state."""
QUANTILE = "sb3-qrdqn"
"""The peer whose head is Q-values (the others' are action logits)."""


def heads(pol: Any) -> list[str]:
    """The graph's head outputs: ``action`` and ``q`` (QR-DQN) or ``logits`` (PPO, RecurrentPPO)."""
    return ["action", "q" if pol.algo == QUANTILE else "logits"]


def graph_state(pol: Any, state: dict) -> dict[str, np.ndarray]:
    """The graph's state from a ``PeerPolicy`` state: the same arrays, the LSTM's batch axis first."""
    out = {"frames": state["frames"], "fresh": state["fresh"]}
    if pol.algo == RECURRENT:
        out["lstm_h"] = np.ascontiguousarray(np.swapaxes(state["lstm_h"], 0, 1))
        out["lstm_c"] = np.ascontiguousarray(np.swapaxes(state["lstm_c"], 0, 1))
    return out


STATE_DOCS = {
    "frames": "the last frame_stack observations, oldest first (SB3's VecFrameStack; zeros before the first)",
    "fresh": "True at an episode start: the older frames are zeros (and the LSTM state is reset)",
    "lstm_h": "RecurrentPPO: the actor LSTM's h, (layers, cells) per row",
    "lstm_c": "RecurrentPPO: the actor LSTM's c, (layers, cells) per row",
}


def state_spec(pol: Any) -> list[dict[str, Any]]:
    """The state inputs in graph order: {name, next, dtype, shape (per row: "batch" first), initial, doc}."""
    from uavnav.deploy.export import _fill

    out = []
    for name, v in graph_state(pol, pol.initial_state(1)).items():
        v = np.asarray(v)
        out.append({"name": name, "next": f"next_{name}", "dtype": str(v.dtype), "shape": ["batch", *v.shape[1:]],
                    "initial": _fill(v[0]), "doc": STATE_DOCS[name]})
    return out


def _features(policy: Any, x: Any) -> Any:
    """The actor's features of the flat frames ``x``, as SB3's ``get_distribution`` takes them (``BaseModel``'s
    ``extract_features`` with the actor's extractor: the observation preprocessed, then flattened)."""
    from stable_baselines3.common.policies import BaseModel

    return BaseModel.extract_features(policy, x, policy.pi_features_extractor)


def build_peer_module(pol: Any) -> tuple[Any, list[str]]:
    """(``nn.Module`` whose forward(obs, *state) is the peer's deterministic step, its head output names)."""
    import torch
    from torch import nn

    policy = pol.model.policy
    algo = pol.algo

    class PeerStep(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, obs, frames, fresh, *lstm):
            older = torch.where(fresh[:, None, None], torch.zeros_like(frames[:, 1:]), frames[:, 1:])
            frames = torch.cat([older, obs[:, None, :]], 1)
            x = frames.reshape(frames.shape[0], -1)
            if algo == QUANTILE:
                q = self.policy.quantile_net(x).mean(dim=1)             # (B, n_quantiles, 16) -> (B, 16)
                return torch.argmax(q, dim=1), q, frames, torch.zeros_like(fresh)
            features = _features(self.policy, x)
            nxt = ()
            if algo == RECURRENT:
                keep = (~fresh).to(torch.float32)[None, :, None]            # SB3: (1 - episode_start) * state
                h0, c0 = (s.transpose(0, 1) * keep for s in lstm)
                out, (h, c) = self.policy.lstm_actor(features[None], (h0, c0))
                features, nxt = out[0], (h.transpose(0, 1), c.transpose(0, 1))
            logits = self.policy.action_net(self.policy.mlp_extractor.forward_actor(features))
            return (torch.argmax(logits, dim=1), logits, frames, torch.zeros_like(fresh)) + nxt

    return PeerStep().eval(), heads(pol)


def export_peer(pol: Any, out: Any, opset: int, check: bool = True, model_dir: Any = None) -> dict[str, Any]:
    """Export a loaded ``PeerPolicy`` to ``out`` (.onnx); the summary of ``uavnav.deploy.export.export_onnx``."""
    from uavnav.deploy import export as ex

    module, head_outputs = build_peer_module(pol)
    states = state_spec(pol)
    # quiet: the exporter's deprecation notice and its warning that an LSTM's batch size is traced
    model, input_names, output_names = ex.trace_step(module, ex.probe_batch(pol, 2),
                                                     graph_state(pol, pol.initial_state(2)), states, head_outputs,
                                                     opset, quiet=Warning)
    out = Path(out)
    ex.write_step(model, out, f"uavnav {pol.algo} policy step (Stable-Baselines3 peer, deterministic): obs + state "
                              "-> action, head, next state. See metadata_props.",
                  ex._metadata(pol, states, head_outputs))
    summary = ex.step_summary(out, pol.algo, model_dir, opset, input_names, output_names, states)
    if check:
        summary["check"] = check_against_peer(pol, out)
    return summary


def peer_head(pol: Any, obs: np.ndarray, state: dict) -> dict[str, np.ndarray]:
    """The peer's own head for ``obs`` and ``state`` (SB3's networks, not the graph): {"head", "margin"}: the
    logits (PPO, RecurrentPPO) or Q-values (QR-DQN) the graph outputs, and per row how far the deterministic action
    is from changing (the gap between the two best Q-values, or between the two most probable actions: SB3 takes
    the argmax of the softmax)."""
    import torch

    from uavnav.agents.peers import push_frames
    from uavnav.deploy.export import _gap

    policy, x = pol.model.policy, np.asarray(obs, dtype=np.float32)
    frames = push_frames(state["frames"], x, state["fresh"])
    with torch.no_grad():
        xt = torch.from_numpy(frames.reshape(len(x), -1))
        if pol.algo == QUANTILE:
            q = policy.quantile_net(xt).mean(dim=1).numpy()
            return {"head": q, "margin": _gap(q)}
        features = _features(policy, xt)
        if pol.algo == RECURRENT:
            lstm = (torch.from_numpy(state["lstm_h"]), torch.from_numpy(state["lstm_c"]))
            features, _ = policy._process_sequence(features, lstm, torch.from_numpy(state["fresh"]).float(),
                                                   policy.lstm_actor)
        logits = policy.action_net(policy.mlp_extractor.forward_actor(features))
        probs = torch.softmax(logits, dim=1).numpy()
    return {"head": logits.numpy(), "margin": _gap(probs)}


def check_against_peer(pol: Any, path: Any, frames: int = 6, n: int = 8, atol: float = 1e-4) -> dict[str, Any]:
    """Fly ``frames`` synthetic frames of n envs through the peer and the file; RuntimeError on a mismatch (the
    head differing by more than ``atol``, or the action where the peer's two best are further apart than that)."""
    from uavnav.deploy.export import probe_batch
    from uavnav.deploy.policy import OnnxPolicy

    onnx_pol = OnnxPolicy(path)
    key = heads(pol)[1]
    st_p, st_o = pol.initial_state(n), onnx_pol.initial_state(n)
    worst = 0.0
    for t in range(frames):
        obs = probe_batch(pol, n, seed=t)
        ref = peer_head(pol, obs, st_p)
        a_ref, st_p = pol.act(obs, st_p)
        a_onnx, st_o = onnx_pol.act(obs, st_o)
        worst = max(worst, float(np.abs(ref["head"] - onnx_pol.last[key]).max()))
        real = (a_ref != a_onnx) & (ref["margin"] > atol)
        if real.any() or worst > atol:
            raise RuntimeError(f"exported graph differs from the {pol.algo} peer at probe frame {t}: actions "
                               f"{a_ref.tolist()} vs {a_onnx.tolist()}, max |d{key}| {worst:.3g}")
        if (a_ref != a_onnx).any():
            st_o = {k: np.array(v) for k, v in graph_state(pol, st_p).items()}
    return {"frames": frames, "envs": n, f"max_abs_{key}_diff": worst}
