"""Onboard deployment: a trained policy exported as one ONNX graph of the whole policy step.

    from uavnav.deploy import export_onnx, OnnxPolicy
    export_onnx("models/layered-rqn-mixed", "policy.onnx")     # needs torch and onnx (the `deploy` extra)
    policy = OnnxPolicy("policy.onnx")                          # needs onnxruntime only (no torch)
    state = policy.initial_state(n)
    actions, state = policy.act(obs_nw, state)                  # the Policy protocol of planners/base.py

The graph (format ``uavnav-policy-step/1``, see :mod:`uavnav.deploy.export`) takes the raw sensor
numbers ``obs`` (batch, W) and the agent's acting state as explicit tensors, and returns the heading
index ``action``, the Q-values ``q`` (batch, 16) (Layered-RQN: also ``choice``, 0 avoid / 1 acquire)
and the next state. Everything the agent does between the sensors and the action is inside it. A
Stable-Baselines3 peer's model directory exports the same way (:mod:`uavnav.deploy.peer_export`: its frame stack
and LSTM state as tensors, ``logits`` or ``q`` as its head).
Nothing here imports torch at import time.
"""

from __future__ import annotations

from typing import Any

FORMAT = "uavnav-policy-step/1"
"""The ``format`` metadata value of an exported policy."""
OPSET = 20
"""The ONNX opset ``uavnav export`` writes by default: 20 for the bool ``ReduceMax`` of ``graph_pass.fold_any``."""


def export_onnx(model_dir: Any, out: Any, **kwargs: Any) -> dict[str, Any]:
    """Export a model directory to one ONNX file; see :func:`uavnav.deploy.export.export_onnx`."""
    from uavnav.deploy.export import export_onnx as _export

    return _export(model_dir, out, **kwargs)


def __getattr__(name: str) -> Any:
    if name == "OnnxPolicy":
        from uavnav.deploy.policy import OnnxPolicy

        return OnnxPolicy
    raise AttributeError(f"module 'uavnav.deploy' has no attribute {name!r}")


__all__ = ["FORMAT", "OPSET", "export_onnx", "OnnxPolicy"]
