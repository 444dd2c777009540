"""The full ONNX export check, for every shipped model (or the ones named).

    .venv/bin/python scripts/check_onnx.py [MODEL_DIR ...] [--episodes 20] [--scenario mixed] [--seed 0] [--json]

For each model: export it, fly ``--episodes`` full validation episodes (1000-frame limit, target
covered from frame 100 on ``mixed``) with the Python agent and the ONNX policy side by side on the
same observations (``uavnav.deploy.check.SideBySide``): the heading must be the same at every frame
and the Q-values within 1e-4; then ``uavnav evaluate --onnx`` must give the same metrics as
``--model`` on the same seeds. A model is "exact" when both hold at every frame; "ok" when the Q-values
agree and every differing heading is a float32 tie (the agent's own decision margin within 1e-4: its two
best Q-values, or with the track front end's veto, a dense critic or the verdict the nearest of its
decisions to flipping, ``deploy.export.agent_q``; its choice is then decided by its own rounding: the
agent disagrees with itself there between batch sizes), and only the episodes such a tie fell in
differ. Exit status 1 if any model is neither. Models with the track front end (numpy in the agent)
take minutes each.
tests/test_export.py runs the same check on fewer episodes for most models (the test suite's time budget).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", help="model directories (default: every directory under models/)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--scenario", default="mixed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from uavnav.deploy.check import check_model

    models = args.models or sorted(str(p) for p in (ROOT / "models").iterdir() if (p / "meta.json").exists())
    results, ok = [], True
    from uavnav import agents
    from uavnav.deploy.export import unsupported

    for m in models:
        reason = unsupported(agents.load(m))
        if reason:                              # not a failure of the export: a model it cannot hold yet
            print(f"skip  {Path(m).name:<24} {reason}", flush=True)
            results.append({"model": m, "skipped": reason})
            continue
        t0 = time.perf_counter()
        r = check_model(m, scenario=args.scenario, episodes=args.episodes, seed=args.seed)
        r["wall_s"] = round(time.perf_counter() - t0, 1)
        ok &= r["ok"]
        results.append(r)
        tag = "exact" if r["exact"] else ("ok" if r["ok"] else "FAIL")
        gap = r["largest_mismatch_gap"]
        ties = "" if gap is None else f" (float32 ties: agent's margin <= {gap:.1e})"
        differ = "" if r.get("evaluate_equal", True) else f" except episodes {r['episodes_differing']}"
        print(f"{tag:<5} {Path(m).name:<24} {r['episodes']} ep., {r['decisions']} decisions: "
              f"{r['heading_mismatches']} heading / {r['choice_mismatches']} choice mismatches{ties}, "
              f"max |dQ| {r['max_abs_q_diff']:.1e}; evaluate --onnx == --model: {r.get('evaluate_equal')}{differ} "
              f"({r['wall_s']} s)", flush=True)
    if args.json:
        print(json.dumps({"ok": ok, "results": results}, sort_keys=True, default=str))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
