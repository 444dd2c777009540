"""The policy an evaluation flies: a trained model directory, a planner, or an exported ONNX file.

:func:`load_policy` is shared by ``uavnav evaluate`` / ``uavnav render`` (through :mod:`uavnav.api`), the
experiments' evaluation jobs and figures, and the deploy checks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uavnav.planners import PLANNERS, make_planner


def load_policy(model: str | None, policy: str | None, scenario: Any,
                onnx: str | None = None) -> tuple[Any, str, dict]:
    """(policy, its name, metadata) from exactly one of ``model`` (a model directory), ``policy`` (a planner
    name) or ``onnx`` (an exported file, run by onnxruntime); ``scenario`` is the Scenario flown.

    The errors name the command-line flags (--model / --policy / --onnx).
    """
    if sum(v is not None for v in (model, policy, onnx)) != 1:
        raise ValueError("give exactly one of --model DIR, --policy NAME or --onnx FILE "
                         f"(policies: {', '.join(PLANNERS)})")
    if onnx is not None:
        from uavnav.deploy.policy import onnx_policy_for

        return onnx_policy_for(onnx, scenario)
    if policy is not None:
        return make_planner(policy, scenario), policy, {}
    path = Path(model)
    if not path.is_dir():
        raise ValueError(f"--model {model!r} is not a directory")
    try:
        from uavnav import agents
    except ImportError as e:
        raise ValueError(f"--model needs uavnav.agents, which cannot be imported: {e}") from e
    if not hasattr(agents, "load"):
        raise ValueError("--model needs uavnav.agents.load, which does not exist yet")
    agent = agents.load(str(path))
    meta = dict(getattr(agent, "metadata", {}) or {})
    return agent, f"model:{meta.get('algo', path.name)}", meta
