"""The policy an evaluation flies: a trained model directory, a planner, or an exported ONNX file; and
:class:`Recorded`, an episode's recorded headings flown again.

:func:`load_policy` is shared by ``uavnav evaluate`` / ``uavnav render`` (through :mod:`uavnav.api`), the
experiments' evaluation jobs and figures, and the deploy checks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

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


class Recorded:
    """One recorded episode's headings flown again: ``uavnav.eval.runner.run_episodes(actions=True)`` keeps them,
    and the episode's world, seeded the same, flies the same frames under them, so a figure re-flies an episode
    at the cost of the simulator's steps alone, without the policy that chose them. One env; ValueError once the
    recorded headings run out."""

    name = "recorded"
    uses_ground_truth = False

    def __init__(self, actions: Any) -> None:
        self.actions = np.asarray(actions, dtype=np.int64).reshape(-1)

    def initial_state(self, n: int) -> int:
        """The frame to fly next (one env only)."""
        if n != 1:
            raise ValueError(f"a recorded episode flies one env, not {n}")
        return 0

    def reset_state(self, state: int, mask_n: np.ndarray) -> int:
        return 0 if bool(np.asarray(mask_n).reshape(-1)[0]) else state

    def act(self, obs: np.ndarray, state: int, explore: bool = False, world: Any = None) -> tuple[np.ndarray, int]:
        if state >= len(self.actions):
            raise ValueError(f"the recorded episode has {len(self.actions)} headings; frame {state + 1} asked for "
                             "another")
        return self.actions[state:state + 1].copy(), state + 1
