"""Which branches of the exported step do ``uavnav bench act``'s frames take? (issue 11)

    .venv/bin/python scripts/frame_kinds.py models/dqn-mixed [--frames 2000] [--json]

Records the frames ``uavnav bench act`` times (the agent flying validation episodes of its training scenario from
seed 0, one env, after 100 warm-up frames) and, from the agent's own state at each frame, counts the fraction of
frames by what the track front end's ``If`` nodes (``uavnav.deploy.track_torch``) see: ``no_pair`` (no track or no
detection: the association and the Kalman update are skipped), ``one_pair`` (one track and one detection: the small
update), ``more`` (the rest); ``no_obstacle`` (no sector reads an obstacle); ``axis_unknown`` (an axis of the origin
not fixed yet: the wall signatures are looked at), ``wall_candidate`` (and a wall on such an axis has its nearest
sector reading something: they are tested) and ``near_wall`` (the UAV within its ``wall_frames`` steps, plus one
metre and its radius, of a fixed wall: where a heading's wall check can block it). The p50 of the step lies in
the kind that holds the 50th percentile.
Needs torch (the front end's stages run eagerly).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def kinds(model: str, frames: int) -> dict:
    """The fractions of the frames (see the module doc)."""
    import torch

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_step_bound import _frames

    from uavnav import agents
    from uavnav.deploy.export import build_step_module

    agent = agents.load(model)
    feeds, _, _ = _frames(agent, frames)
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
            tally["no_pair" if nt == 0 or nd == 0 else "one_pair" if nt == nd == 1 else "more"] += 1
            tally["no_obstacle"] += int(not bool(obstacle.any()))
            unknown = torch.isnan(origin[0])
            tally["axis_unknown"] += int(bool(unknown.any()))
            reads = r[0, fe.wall_ks] < fe.range - 1e-6
            tally["wall_candidate"] += int(bool((reads & unknown[fe.wall_axis]).any()))
    return {"model": model, "frames": len(feeds), **{k: round(v / len(feeds), 3) for k, v in tally.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="a model directory (models/dqn-mixed)")
    ap.add_argument("--frames", type=int, default=2000, help="frames after the 100 warm-up ones (default 2000)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    if a.frames < 1:
        ap.error(f"--frames must be >= 1, got {a.frames}")
    out = kinds(a.model, a.frames)
    if a.json:
        print(json.dumps(out))
    else:
        print(", ".join(f"{k} {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
