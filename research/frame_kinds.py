"""Which branches of the exported step do ``uavnav bench act``'s frames take?

    .venv/bin/python research/frame_kinds.py models/dqn-mixed [--frames 2000] [--time [--rounds 3]] [--json]

Records the frames ``uavnav bench act`` times (the agent flying validation episodes of its training scenario from
seed 0, one env, after 100 warm-up frames) and, from the agent's own state at each frame, counts the fraction of
frames by what the track front end's ``If`` nodes (``uavnav.planners.track_graph``) see: ``no_pair`` (no track or no
detection: the association and the Kalman update are skipped), ``one_pair`` (one track and one detection: the small
update), ``more`` (the rest); ``no_obstacle`` (no sector reads an obstacle); ``axis_unknown`` (an axis of the origin
not fixed yet: the wall signatures are looked at), ``wall_candidate`` (and a wall on such an axis has its nearest
sector reading something: they are tested) and ``near_wall`` (the UAV within its ``wall_frames`` steps, plus one
metre and its radius, of a fixed wall: where a heading's wall check can block it). The p50 of the step lies in
the kind that holds the 50th percentile. ``--time`` also times each frame (:func:`timed`) and gives, per pair kind,
the median cost of the exported step and of the agent's ``act``: which frames set the two p50s, and what each kind
costs on either side.
Needs torch (the front end's stages run eagerly); ``--time`` also onnx and onnxruntime.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def kinds(model: str, frames: int, labels: list | None = None) -> dict:
    """The fractions of the frames (see the module doc); ``labels`` (a list): each frame's pair kind appended."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_step_bound import _frames

    from uavnav import agents

    agent = agents.load(model)
    feeds, _, _ = _frames(agent, frames)
    return {"model": model, "frames": len(feeds), **_tally(agent, feeds, labels)}


def _tally(agent, feeds: list, labels: list | None) -> dict:
    import torch

    from uavnav.deploy.export import build_step_module

    fe = build_step_module(agent)[0].front
    tally = {k: 0 for k in ("no_pair", "one_pair", "more", "no_obstacle", "axis_unknown", "wall_candidate",
                            "near_wall")}
    reach = fe.wall_frames * fe.uav_speed + 1.0 + fe.uav_radius
    with torch.no_grad():
        for f in feeds:
            r = torch.from_numpy(f["obs"][:, :fe.num_sectors]).double() * fe.range
            origin, pos = torch.from_numpy(f["trk_origin"]), torch.from_numpy(f["trk_pos"])
            org, _, obstacle = fe._walls(r, pos, origin)
            ap = org + pos                                                 # NaN on an axis not fixed: False below
            tally["near_wall"] += int(bool(((ap < reach) | (ap > fe.size - reach)).any()))
            _, dvalid = fe._detections(r, obstacle, pos)
            nd, nt = int(dvalid.sum()), int((f["trk_rows"][0, :, 20] > 0.5).sum())
            kind = "no_pair" if nt == 0 or nd == 0 else "one_pair" if nt == nd == 1 else "more"
            tally[kind] += 1
            if labels is not None:
                labels.append(kind)
            tally["no_obstacle"] += int(not bool(obstacle.any()))
            unknown = torch.isnan(origin[0])
            tally["axis_unknown"] += int(bool(unknown.any()))
            reads = r[0, fe.wall_ks] < fe.range - 1e-6
            tally["wall_candidate"] += int(bool((reads & unknown[fe.wall_axis]).any()))
    return {k: round(v / len(feeds), 3) for k, v in tally.items()}


def timed(model: str, frames: int, rounds: int) -> dict:
    """``--time``: the frames' kinds and, per pair kind, the median microseconds of the bare onnxruntime step and
    of the agent's ``act``, each frame fed the agent's own recorded state, timed in ``rounds`` interleaved rounds
    (torch's pass over the frames, then onnxruntime's; the garbage collector paused) and taken at each frame's
    fastest round (the box's speed changes from minute to minute; a frame's cost is what it needs at the best
    speed seen); ``p50`` / ``ratio``: the overall medians of those per-frame figures. Needs onnxruntime."""
    import gc
    import tempfile
    import time

    import numpy as np
    import onnxruntime as ort

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_step_bound import _frames

    from uavnav import agents
    from uavnav.agents.base import torch_threads
    from uavnav.deploy.export import export_onnx
    from uavnav.deploy.policy import session_options

    agent = agents.load(model)
    torch_threads(int(getattr(agent.config, "torch_threads", 1)))                # as bench act runs it
    seen: list = []
    feeds, xs, _ = _frames(agent, frames, states_out=seen)
    labels: list = []
    out = {"model": model, "frames": len(feeds), **_tally(agent, feeds, labels)}
    with tempfile.TemporaryDirectory() as tmp:
        export_onnx(model, f"{tmp}/step.onnx", check=False)
        sess = ort.InferenceSession(f"{tmp}/step.onnx", session_options(), providers=["CPUExecutionProvider"])
    present = {i.name for i in sess.get_inputs()}
    feeds = [{k: v for k, v in f.items() if k in present} for f in feeds]
    run, names, clock = sess._sess.run, [o.name for o in sess.get_outputs()], time.perf_counter_ns
    t_ns, o_ns = np.zeros((rounds, len(feeds))), np.zeros((rounds, len(feeds)))
    gc.disable()
    try:
        for r in range(rounds):
            for t, (x, st) in enumerate(zip(xs, seen)):
                t0 = clock()
                agent.act(x[0], st)
                t_ns[r, t] = clock() - t0
            for t, f in enumerate(feeds):
                t0 = clock()
                run(names, f, None)
                o_ns[r, t] = clock() - t0
    finally:
        gc.enable()
    tu, ou, lab = t_ns.min(0) / 1e3, o_ns.min(0) / 1e3, np.asarray(labels)
    out["by_kind_us"] = {k: {"onnx": round(float(np.median(ou[lab == k])), 1),
                             "torch": round(float(np.median(tu[lab == k])), 1)} for k in PAIR_KINDS if (lab == k).any()}
    out.update(onnx_p50_us=round(float(np.median(ou)), 1), torch_p50_us=round(float(np.median(tu)), 1),
               ratio=round(float(np.median(ou) / np.median(tu)), 3))
    return out


PAIR_KINDS = ("no_pair", "one_pair", "more")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="a model directory (models/dqn-mixed)")
    ap.add_argument("--frames", type=int, default=2000, help="frames after the 100 warm-up ones (default 2000)")
    ap.add_argument("--time", action="store_true", help="also time the bare onnxruntime step and the agent's act per "
                    "frame kind (see timed)")
    ap.add_argument("--rounds", type=int, default=3, help="with --time: interleaved rounds (default 3)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    if a.frames < 1:
        ap.error(f"--frames must be >= 1, got {a.frames}")
    if a.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {a.rounds}")
    out = timed(a.model, a.frames, a.rounds) if a.time else kinds(a.model, a.frames)
    if a.json:
        print(json.dumps(out))
    else:
        print(", ".join(f"{k} {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
