"""Side-by-side check of an exported file against the Python agent it came from.

``SideBySide(agent, onnx_policy)`` is a Policy that flies the agent's own headings and, at every
frame, also steps the ONNX policy on the same observations from its own state, recording every
heading that differs and the largest |Q difference|. ``check_model`` runs it over full evaluation
episodes (default: 20 validation episodes of ``mixed``, 1000-frame limit, target covered from frame
100) and compares ``uavnav evaluate --onnx`` with ``--model`` on the same seeds.
``scripts/check_onnx.py`` runs it for every shipped model.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.deploy.export import agent_q, graph_state

TOL_Q = 1e-4
"""Q-values of the file and the agent agree within this (absolute)."""
TIE = 1e-4
"""A heading (or choice) mismatch counts as a float32 tie where the agent's own decision margin is within this
(``export.agent_q``'s "margin": the top-2 gap of the Q-values it took the argmax of; with the veto, a dense
critic or the verdict, the gap or |safety| of every decision on the way to the heading)."""


class SideBySide:
    """Acts with ``agent``; steps ``onnx`` beside it and records disagreements (see the module doc)."""

    uses_ground_truth = False

    def __init__(self, agent: Any, onnx: Any) -> None:
        self.agent, self.onnx = agent, onnx
        self.name = f"side-by-side:{agent.algo}"
        self.frames = 0
        self.decisions = 0
        self.max_abs_q_diff = 0.0
        self.mismatches: list[dict[str, Any]] = []
        self.choice_mismatches: list[dict[str, Any]] = []

    def initial_state(self, n: int):
        return self.agent.initial_state(n), self.onnx.initial_state(n)

    def reset_state(self, state, mask_n):
        return self.agent.reset_state(state[0], mask_n), self.onnx.reset_state(state[1], mask_n)

    def act(self, obs, state, explore: bool = False, world: Any = None):
        sa, so = state
        ref = agent_q(self.agent, obs, sa)
        a_ref, sa2 = self.agent.act(obs, sa)
        a_onnx, so2 = self.onnx.act(obs, so)
        q = self.onnx.last["q"]
        self.frames += 1
        self.decisions += len(a_ref)
        self.max_abs_q_diff = max(self.max_abs_q_diff, float(np.abs(ref["q"] - q).max()))
        if "choice" in ref:
            for i in np.flatnonzero(ref["choice"] != self.onnx.last["choice"]):
                self.choice_mismatches.append({"frame": self.frames, "env": int(i),
                                               "agent_top2_gap": float(ref["choice_margin"][i])})
        bad = np.flatnonzero(a_ref != a_onnx)
        if len(bad):
            so2 = {k: v.copy() for k, v in so2.items()}
            sg = graph_state(self.agent, sa2)               # the agent's state in the file's keys
            for i in bad:
                self.mismatches.append({"frame": self.frames, "env": int(i), "agent": int(a_ref[i]),
                                        "onnx": int(a_onnx[i]), "agent_top2_gap": float(ref["margin"][i])})
                for k in so2:           # follow the agent again from here
                    so2[k][i] = sg[k][i]
        return a_ref, (sa2, so2)

    def report(self, tie: float = TIE) -> dict[str, Any]:
        """Counts; a mismatch is a "tie" where the agent's own two best Q-values are within ``tie``."""
        gaps = [m["agent_top2_gap"] for m in self.mismatches + self.choice_mismatches]
        return {"frames": self.frames, "decisions": self.decisions, "heading_mismatches": len(self.mismatches),
                "choice_mismatches": len(self.choice_mismatches), "max_abs_q_diff": self.max_abs_q_diff,
                "mismatches_not_ties": sum(g > tie for g in gaps), "largest_mismatch_gap": max(gaps, default=None),
                "mismatch_examples": (self.mismatches + self.choice_mismatches)[:5]}

    def episodes_with_mismatch(self, episodes: list[dict]) -> set[int]:
        """Indices of the runner's episodes (one batch: env i = episode i) that a mismatch fell in."""
        frames = {e["episode"]: e["frames"] for e in episodes}
        return {m["env"] for m in self.mismatches + self.choice_mismatches if m["frame"] <= frames.get(m["env"], -1)}


METRIC_KEYS = ("episodes", "success_rate", "collisions_total", "collisions_mean", "mutations_mean",
               "path_length_mean", "timeouts", "frames_mean", "out_of_bounds", "collisions_by_speed")


def check_model(model_dir: str | Path, onnx_path: str | Path | None = None, scenario: str = "mixed",
                episodes: int = 20, seed: int = 0, compare_evaluate: bool = True) -> dict[str, Any]:
    """Export (unless ``onnx_path`` exists), fly side by side, and compare evaluate --onnx with --model.

    ``exact``: no heading or choice differs at any frame and the evaluations are equal. ``ok``: the
    Q-values agree within TOL_Q at every frame, every mismatch is a float32 tie (the agent's own top-2
    gap within TIE), and the only episodes whose evaluate metrics differ are ones such a tie fell in.
    """
    from uavnav import agents
    from uavnav.deploy.export import export_onnx
    from uavnav.deploy.policy import OnnxPolicy
    from uavnav.eval.runner import MAX_BATCH, run_episodes

    if not 1 <= episodes <= MAX_BATCH:
        raise ValueError(f"episodes must be in 1..{MAX_BATCH} (one batch: env i flies episode i)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(onnx_path) if onnx_path is not None else Path(tmp) / "policy.onnx"
        if not path.exists():
            export_onnx(model_dir, path)
        agent = agents.load(str(model_dir))
        sbs = SideBySide(agent, OnnxPolicy(path))
        eps = run_episodes(sbs, scenario, mode="validation", episodes=episodes, seed=seed)
        out = {"model": str(model_dir), "scenario": scenario, "episodes": len(eps), "seed": seed,
               "episode_frames": [e["frames"] for e in eps], **sbs.report()}
        tie_eps = sbs.episodes_with_mismatch(eps)
        out["episodes_with_tie"] = sorted(tie_eps)
        differ: list[int] = []
        if compare_evaluate:
            from uavnav.eval.evaluation import evaluate

            by_model, eps_m = evaluate(str(model_dir), None, scenario, episodes=episodes, seed=seed)
            by_onnx, eps_o = evaluate(None, None, scenario, episodes=episodes, seed=seed, onnx=str(path))
            diff = {k: (by_model.get(k), by_onnx.get(k)) for k in METRIC_KEYS if by_model.get(k) != by_onnx.get(k)}
            differ = [a["episode"] for a, b in zip(eps_m, eps_o) if a != b]
            out["evaluate_equal"] = not diff
            out["evaluate_diff"] = diff
            out["episodes_differing"] = differ
            out["evaluate"] = {k: by_model.get(k) for k in METRIC_KEYS}
    out["exact"] = (out["heading_mismatches"] == 0 and out["choice_mismatches"] == 0
                    and out.get("evaluate_equal", True))
    out["ok"] = (out["max_abs_q_diff"] <= TOL_Q and out["mismatches_not_ties"] == 0
                 and set(differ) <= tie_eps)
    return out
