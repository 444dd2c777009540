"""`uavnav bench eval`: how fast an evaluation flies its episodes (episodes/s and frames/s).

The figures of one :func:`uavnav.eval.evaluation.evaluate` run (the same episodes ``uavnav evaluate`` flies, as
rows of the batched env): its wall time from the first reset to the last episode's end (loading the model or the
file is outside it), the episodes, and the frames flown over all of them.
"""

from __future__ import annotations

from typing import Any

from uavnav.eval.evaluation import evaluate


def bench_eval(model: str | None = None, policy: str | None = None, onnx: str | None = None,
               scenario: str = "mixed", mode: str = "validation", episodes: int = 60, seed: int = 0,
               num_envs: int | None = None) -> dict[str, Any]:
    """The figures ``uavnav bench eval --json`` prints: ``episodes_per_s``, ``frames_per_s``, ``wall_s``,
    ``episodes``, ``frames``, with what was flown (``policy``, ``scenario``, ``mode``, ``seed``) and its
    ``success_rate`` (so that two timed runs can be checked to have flown alike)."""
    summary, eps = evaluate(model, policy, scenario, mode=mode, episodes=episodes, seed=seed, num_envs=num_envs,
                            onnx=onnx)
    wall = float(summary["wall_s"])
    frames = int(sum(int(e["frames"]) for e in eps))
    return {"policy": summary["policy"], "scenario": scenario, "mode": mode, "seed": seed,
            "episodes": len(eps), "frames": frames, "wall_s": round(wall, 3),
            "episodes_per_s": round(len(eps) / wall, 3) if wall > 0 else None,
            "frames_per_s": round(frames / wall, 1) if wall > 0 else None,
            "success_rate": summary["success_rate"]}
