"""A/B of two exported policy steps of one model at batch 1: is B faster than A?

    .venv/bin/python research/bench_step_ab.py models/dqn-fast A.onnx B.onnx [--frames 1500] [--sessions N]
        [--rounds 6] [--json]

Records the frames ``uavnav bench act`` times (the agent flying validation episodes of its training scenario from
seed 0, one env, each frame's observation with the agent's own state at that frame), checks that A and B give the
same outputs on them (to 1e-9; float32 ones, the Q-values, to 1e-4), and times the bare ``InferenceSession.run`` of
each. On this 2-core box a session's speed depends on where its memory landed: sessions of one file, created one
after another, can differ by several percent in p50 (run it with B = A to see), more than most changes being
judged. So each file gets
``--sessions`` sessions, created in ABBA order, and every round times every session in a shuffled order; the figure
of a file is the median over its sessions and rounds of the per-pass p50, and ``b_over_a`` their ratio.
``a_over_a`` is the same ratio between the two halves of A's sessions: the noise floor of the comparison.
``--paired`` (for a box whose speed changes during the run: the 2-core dev box's halves for minutes at a time,
and the per-session figures then differ by 20%): each A session is paired with a B session and the two are timed
call by call, alternating on every frame, so that both see the same speed; ``b_over_a`` is the median over pairs
of p50(B) / p50(A), ``a_over_a`` the same between pairs of A sessions. Each call then follows the other file's, so
both run with their caches disturbed: the figure compares the two, it is not either's steady-state latency.
Needs torch, onnx and onnxruntime (``uavnav[deploy]``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _sessions(paths: list[str], k: int) -> list[tuple[int, object]]:
    """(file index, session) pairs, ``k`` per file, created in ABBA order."""
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    order = [i if j % 2 == 0 else 1 - i for j in range(k) for i in (0, 1)]
    return [(i, ort.InferenceSession(paths[i], session_options(), providers=["CPUExecutionProvider"]))
            for i in order]


def _pass(sess, feeds: list[dict]) -> float:
    """p50 in microseconds of one pass over the frames."""
    run, outs = sess._sess.run, [o.name for o in sess.get_outputs()]
    ns = np.empty(len(feeds))
    for t, f in enumerate(feeds):
        t0 = time.perf_counter_ns()
        run(outs, f, None)
        ns[t] = time.perf_counter_ns() - t0
    return float(np.median(ns)) / 1e3


def _paired(x, y, rounds: int) -> float:
    """p50(y) / p50(x) of two (session, feeds) alternating call by call (x y y x ... on each frame in turn), so
    that the machine's speed changes (on this box its speed can halve for minutes at a time) hit both alike."""
    (sx, fx), (sy, fy) = x, y
    runs = [(sx._sess.run, [o.name for o in sx.get_outputs()], fx), (sy._sess.run, [o.name for o in sy.get_outputs()],
                                                                     fy)]
    ns = np.empty((2, rounds * len(fx)))
    k = 0
    for _ in range(rounds):
        for t in range(len(fx)):
            order = (0, 1) if t % 2 == 0 else (1, 0)
            for i in order:
                run, outs, f = runs[i]
                t0 = time.perf_counter_ns()
                run(outs, f[t], None)
                ns[i, k] = time.perf_counter_ns() - t0
            k += 1
    return float(np.median(ns[1]) / np.median(ns[0]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="the model directory both files were exported from")
    ap.add_argument("a", help="exported step A (uavnav export)")
    ap.add_argument("b", help="exported step B")
    ap.add_argument("--frames", type=int, default=1500, help="frames timed per pass (default 1500)")
    ap.add_argument("--sessions", type=int, default=4, help="sessions per file, created in ABBA order (default 4)")
    ap.add_argument("--rounds", type=int, default=6, help="passes over every session (default 6)")
    ap.add_argument("--paired", action="store_true", help="time A and B call by call, alternating, in session pairs "
                    "(A/A: two A sessions the same way); for a box whose speed changes during the run")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    for name in ("a", "b"):
        if not Path(getattr(a, name)).is_file():
            ap.error(f"{name} {getattr(a, name)!r}: no such file")
    if a.frames < 10 or a.sessions < 2 or a.sessions % 2 or a.rounds < 1:
        ap.error("--frames must be >= 10, --sessions an even number >= 2, --rounds >= 1")
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_step_bound import _frames

    from uavnav import agents

    agent = agents.load(a.model)
    feeds, _, _ = _frames(agent, a.frames)
    built = _sessions([a.a, a.b], a.sessions)
    fed = []
    for i, sess in built:
        present = {x.name for x in sess.get_inputs()}
        fed.append((i, sess, [{k: v for k, v in f.items() if k in present} for f in feeds]))
    (_, sa, fa), (_, sb, fb) = fed[0], next(x for x in fed if x[0] == 1)
    for f0, f1 in zip(fa[::25], fb[::25]):
        for x, y in zip(sa.run(None, f0), sb.run(None, f1)):
            tol = 1e-4 if np.asarray(x).dtype == np.float32 else 1e-9      # float32: the Q-values' 1e-4
            if not np.allclose(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), rtol=1e-12,
                               atol=tol, equal_nan=True):
                raise SystemExit(f"{a.a} and {a.b} give different outputs")
    if a.paired:
        sa_all = [(x[1], x[2]) for x in fed if x[0] == 0]
        sb_all = [(x[1], x[2]) for x in fed if x[0] == 1]
        ba = [_paired(x, y, a.rounds) for x, y in zip(sa_all, sb_all)]
        aa = [_paired(sa_all[j], sa_all[j + 1], a.rounds) for j in range(0, len(sa_all) - 1, 2)]
        out = {"model": a.model, "a": a.a, "b": a.b, "frames": a.frames, "sessions": a.sessions, "rounds": a.rounds,
               "paired": True, "b_over_a": round(float(np.median(ba)), 3), "a_over_a": round(float(np.median(aa)), 3),
               "b_over_a_per_pair": [round(v, 3) for v in ba], "a_over_a_per_pair": [round(v, 3) for v in aa]}
        print(json.dumps(out) if a.json else f"paired: B / A {out['b_over_a']} (per pair {out['b_over_a_per_pair']}); "
              f"A / A {out['a_over_a']} (per pair {out['a_over_a_per_pair']})")
        return 0
    rng = np.random.default_rng(0)
    p50 = [[] for _ in fed]
    for _ in range(a.rounds):
        for j in rng.permutation(len(fed)):
            p50[j].append(_pass(fed[j][1], fed[j][2]))
    by = {i: [v for (k, _, _), vs in zip(fed, p50) if k == i for v in vs] for i in (0, 1)}
    a_idx = [j for j, (k, _, _) in enumerate(fed) if k == 0]
    half = len(a_idx) // 2
    a1 = [v for j in a_idx[:half] for v in p50[j]]
    a2 = [v for j in a_idx[half:] for v in p50[j]]
    out = {"model": a.model, "a": a.a, "b": a.b, "frames": a.frames, "sessions": a.sessions, "rounds": a.rounds,
           "a_us_p50": round(float(np.median(by[0])), 1), "b_us_p50": round(float(np.median(by[1])), 1),
           "b_over_a": round(float(np.median(by[1]) / np.median(by[0])), 3),
           "a_over_a": round(float(np.median(a2) / np.median(a1)), 3),
           "per_session_us_p50": [{"file": "ab"[k], "p50": round(float(np.median(v)), 1)} for (k, _, _), v
                                  in zip(fed, p50)]}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"A {out['a_us_p50']} us, B {out['b_us_p50']} us: B / A {out['b_over_a']} (A / A between its "
              f"halves: {out['a_over_a']}); per session " + ", ".join(f"{s['file']} {s['p50']}"
                                                                      for s in out["per_session_us_p50"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
