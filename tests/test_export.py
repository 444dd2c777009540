"""A trained policy exported as one ONNX step, identical to the Python agent, runnable without torch.

The full check (20 episodes for every shipped model) is ``scripts/check_onnx.py``; here the paper's
Layered-RQN (no front end) flies 20 full validation episodes on ``mixed`` (1000-frame limit, target covered
from frame 100), the models with the track front end (numpy in the agent: slow to fly beside) fewer, and
the baselines, which wander until the frame limit, fewer still.

"Same heading" is checked up to float32 ties: where the agent's own two best Q-values are within 1e-4
(measured: 0 to 2 ulps apart), its choice is decided by its own rounding (the agent disagrees with
itself between batch sizes there), and onnxruntime's kernels round differently from torch's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")
torch = pytest.importorskip("torch")

from uavnav import agents  # noqa: E402
from uavnav.deploy import FORMAT  # noqa: E402
from uavnav.deploy.check import TIE, TOL_Q, SideBySide  # noqa: E402
from uavnav.deploy.export import (  # noqa: E402
    ROWS_OF,
    agent_only_state,
    export_onnx,
    graph_state,
    graph_state_names,
    packed_in_graph,
    probe_batch,
    state_spec,
    unsupported,
)
from uavnav.deploy.policy import OnnxPolicy  # noqa: E402
from uavnav.eval.runner import run_episodes  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MODELS = sorted(p.name for p in (ROOT / "models").iterdir() if (p / "meta.json").exists())
EXPORTABLE = [m for m in MODELS if unsupported(agents.load(ROOT / "models" / m)) is None]
"""Shipped models the ONNX step holds: all of them (the track front end is in the graph: planners/track_graph.py)."""
TRACKER = {m for m in MODELS if getattr(agents.load(ROOT / "models" / m).config, "tracker_input", False)}
"""Shipped models with the track front end (our default Layered-RQN; the baselines once shipped with it)."""
LRQN = "layered-rqn-paper-mixed"
"""The paper's Layered-RQN (three LSTM networks and the Packed Network's choice), no front end: fast to fly."""
DEFAULT_LRQN = "layered-rqn-mixed"
"""Our default Layered-RQN: the track front end, its veto, the dense critic's safe heading and the verdict."""
TD = {"avoid_critic": "td", "tracker_input": False, "tracker_veto": False, "fusion": "packed", "explore_choice": True}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """name -> path of the model's export (exported on first use)."""
    d = tmp_path_factory.mktemp("onnx")
    cache: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in cache:
            out = d / f"{name}.onnx"
            res = export_onnx(ROOT / "models" / name, out)
            assert res["check"]["max_abs_q_diff"] <= TOL_Q
            cache[name] = out
        return cache[name]

    return get


def test_every_shipped_model_is_covered():
    """Every shipped model exports, the baselines with or without the front end (plain ones are shipped now,
    ones with the front end may replace them): the graph's state is the agent's less its agent-only state, the
    track arrays as one trk_rows."""
    assert len(MODELS) >= 11 and set(EXPORTABLE) == set(MODELS), sorted(set(MODELS) - set(EXPORTABLE))
    assert {LRQN, DEFAULT_LRQN} <= set(EXPORTABLE) and DEFAULT_LRQN in TRACKER
    for name in MODELS:
        agent = agents.load(ROOT / "models" / name)
        names = [s["name"] for s in state_spec(agent)]
        assert names == graph_state_names(agent)
        trk = [k for k in agent.initial_state(1) if k.startswith("trk_")]
        packed = () if packed_in_graph(agent) else ("s_packed",)
        assert set(agent.initial_state(1)) - set(names) == set((ROWS_OF if trk else ()) + packed)
        assert set(names) - set(agent.initial_state(1)) == ({"trk_rows"} if trk else set())
        assert (name in TRACKER) == bool(trk)


FLOWN = sorted({m for m in EXPORTABLE if m not in TRACKER} | {DEFAULT_LRQN, "drqn-mixed", "dqn-fast"} & set(EXPORTABLE))
"""Shipped models flown side by side in the suite: every one without the front end, and of those with it our
default Layered-RQN and two baselines (the numpy front end beside the graph is slow to fly; all of them, 20
episodes each: ``python scripts/check_onnx.py``)."""


@pytest.mark.parametrize("name", EXPORTABLE)
def test_every_shipped_model_exports_and_matches_on_probe_frames(name, exported):
    path = exported(name)                      # export_onnx's own check: probe frames against the agent, q <= TOL_Q
    assert OnnxPolicy(path).width == agents.load(ROOT / "models" / name).spec.obs_dim


@pytest.mark.parametrize("name", FLOWN)
def test_onnx_flies_like_the_agent(name, exported):
    episodes = 3 if not name.startswith("layered-rqn") else (6 if name in TRACKER else 20)
    episodes = 2 if name in TRACKER and not name.startswith("layered-rqn") else episodes
    agent = agents.load(ROOT / "models" / name)
    sbs = SideBySide(agent, OnnxPolicy(exported(name)))
    eps = run_episodes(sbs, "mixed", mode="validation", episodes=episodes, seed=0)
    rep = sbs.report()
    assert len(eps) == episodes and rep["frames"] == max(e["frames"] for e in eps)
    assert rep["max_abs_q_diff"] <= TOL_Q, rep
    assert rep["mismatches_not_ties"] == 0, rep           # any differing heading is a float32 tie of the agent
    assert rep["heading_mismatches"] + rep["choice_mismatches"] <= max(1, rep["decisions"] // 1000), rep


def test_side_by_side_resyncs_the_file_to_the_agent_after_a_mismatch(exported):
    """Where the headings differ, the file's state follows the agent's again (its track arrays as trk_rows)."""
    agent = agents.load(ROOT / "models" / DEFAULT_LRQN)
    pol = OnnxPolicy(exported(DEFAULT_LRQN))
    sbs = SideBySide(agent, pol)
    real = pol.act

    def off_by_one(obs, state, **kw):                      # the file flies another heading in env 1
        a, nxt = real(obs, state, **kw)
        a = a.copy()
        a[1] = (a[1] + 1) % 16
        return a, nxt
    pol.act = off_by_one
    st = sbs.initial_state(3)
    obs = probe_batch(agent, 3)
    for _ in range(3):
        _, st = sbs.act(obs, st)
    ga = graph_state(agent, st[0])
    assert len(sbs.mismatches) == 3 and "trk_rows" in st[1]
    for k in st[1]:                                       # env 1 is the agent's again; the others are the file's own
        np.testing.assert_array_equal(st[1][k][1], ga[k][1])


def _compare_evaluate(name: str, path: Path, episodes: int, seed: int) -> tuple[dict, dict, list, set]:
    from uavnav.eval.evaluation import evaluate

    by_model, eps_m = evaluate(str(ROOT / "models" / name), None, "mixed", episodes=episodes, seed=seed)
    by_onnx, eps_o = evaluate(None, None, "mixed", episodes=episodes, seed=seed, onnx=str(path))
    sbs = SideBySide(agents.load(ROOT / "models" / name), OnnxPolicy(path))
    ties = sbs.episodes_with_mismatch(run_episodes(sbs, "mixed", mode="validation", episodes=episodes, seed=seed))
    differ = [a["episode"] for a, b in zip(eps_m, eps_o) if a != b]
    return by_model, by_onnx, differ, ties


KEYS = ("episodes", "success_rate", "collisions_total", "collisions_mean", "mutations_mean", "path_length_mean",
        "timeouts", "frames_mean", "out_of_bounds", "collisions_by_speed")


@pytest.mark.parametrize("name,episodes,seed", [(LRQN, 20, 1), (LRQN, 20, 0),
                                                ("dqn-fast", 3, 0)])
def test_evaluate_onnx_gives_the_model_metrics(name, episodes, seed, exported):
    by_model, by_onnx, differ, ties = _compare_evaluate(name, exported(name), episodes, seed)
    assert by_onnx["policy"] == by_model["policy"].replace("model:", "onnx:")
    assert set(differ) <= ties                 # only an episode a float32 tie fell in may differ
    if not ties:
        assert {k: by_onnx[k] for k in KEYS} == {k: by_model[k] for k in KEYS}


def test_evaluate_onnx_cli(exported, capsys):
    from uavnav.cli import main

    assert main(["evaluate", "--onnx", str(exported(LRQN)), "--scenario", "mixed",
                 "--episodes", "3", "--seed", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 3 and out["policy"] == "onnx:layered-rqn" and out["onnx_metadata"]["algorithm"]
    for bad in (["--choice", "avoid"], ["--model", str(ROOT / "models" / LRQN)]):
        assert main(["evaluate", "--onnx", str(exported(LRQN)), "--scenario", "mixed",
                     "--episodes", "1", "--seed", "0", *bad]) == 2


@pytest.mark.parametrize("name", [LRQN, DEFAULT_LRQN, "dqn-mixed", "drqn-mixed", "ddqn-fast"])
def test_metadata_and_initial_state(name, exported):
    agent = agents.load(ROOT / "models" / name)
    pol = OnnxPolicy(exported(name))
    meta = pol.metadata
    assert meta["format"] == FORMAT and meta["algorithm"] == agent.algo
    assert meta["training_scenario"] == agent.spec.scenario and meta["uavnav_version"]
    assert int(meta["observation_width"]) == agent.spec.obs_dim == 18 and meta["observation_sectors"] == "16"
    assert "2*pi*k/16" in meta["action_headings"] and meta["action_count"] == "16"
    ins = [i.name for i in pol.session.get_inputs()]
    outs = pol.output_names
    assert ins[0] == "obs" and ins[1:] == list(graph_state(agent, agent.initial_state(1)))
    assert outs[:2] == ["action", "q"] and all(f"next_{k}" in outs for k in ins[1:])
    assert ("choice" in outs) == (agent.algo == "layered-rqn")
    assert json.loads(meta["state"]) == state_spec(agent)
    a, o = agent.initial_state(3), pol.initial_state(3)
    ga = graph_state(agent, a)
    assert list(ga) == list(o) and set(a) - set(o) <= set(agent_only_state(agent) + ROWS_OF)
    if agent.algo == "layered-rqn":      # the Packed Network is in the graph unless the verdict chooses
        verdict = agent.config.fusion == "verdict"
        assert ("q_packed" in outs) != verdict and ("s_packed" in ins) != verdict
        assert meta["packed_network"].startswith("left out" if verdict else "in the graph")
    if name in TRACKER:          # the front end's state: NaN origin, empty slots (misses -1), documented
        spec = {s["name"]: s for s in json.loads(meta["state"])}
        assert spec["trk_origin"]["initial"] == "nan" and spec["trk_rows"]["initial"] == 0
        assert spec["trk_rows"]["shape"] == ["batch", agent.config.tracker_tracks, 21] and spec["trk_rows"]["doc"]
        assert not ga["trk_rows"].any()                   # empty slots: misses + 1 = 0, all zeros
    for k in o:
        assert ga[k].dtype == o[k].dtype and ga[k].shape == o[k].shape
        np.testing.assert_array_equal(ga[k], o[k])          # NaN where the agent has NaN
    mask = np.array([True, False, True])
    _, st = pol.act(np.full((3, 18), 0.5, np.float32), o)
    _, st_from_agent = pol.act(np.full((3, 18), 0.5, np.float32), a)     # the agent's state (more keys) will do
    assert list(st_from_agent) == list(o)
    for k in o:
        np.testing.assert_array_equal(st_from_agent[k], st[k])
    reset = pol.reset_state(st, mask)
    for k in reset:
        np.testing.assert_array_equal(reset[k][mask], o[k][mask])
        np.testing.assert_array_equal(reset[k][~mask], st[k][~mask])


def test_single_obs_and_batches(exported):
    pol = OnnxPolicy(exported("drqn-mixed"))
    obs = np.full(18, 0.5, np.float32)
    a, st = pol.act(obs, pol.initial_state(1))
    assert isinstance(a, int) and 0 <= a < 16
    acts, st = pol.act(np.tile(obs, (5, 1)), pol.initial_state(5))
    assert acts.dtype == np.int64 and acts.shape == (5,) and (acts == a).all()
    assert st["s"].shape == (5, 4, 120) and pol.last["q"].shape == (5, 16)


def _same(st: dict, rt: dict) -> None:
    """The two states are equal, key by key (NaN equal to NaN)."""
    assert set(st) == set(rt)
    for k in rt:
        np.testing.assert_array_equal(st[k], rt[k], err_msg=k)


def _plain(path) -> OnnxPolicy:
    """The policy without its output pool: every act an InferenceSession.run (the reference for the pool)."""
    pol = OnnxPolicy(path)
    pol._poolable = False
    return pol


def test_output_pool_never_overwrites_a_state_someone_keeps(exported):
    path = exported("drqn-mixed")
    pooled, plain = OnnxPolicy(path), _plain(path)
    rng = np.random.default_rng(0)
    frames = [rng.uniform(0.05, 1.0, (1, 18)).astype(np.float32) for _ in range(12)]
    kept, ref = [pooled.initial_state(1)], [plain.initial_state(1)]
    for x in frames:                                    # every state kept: the pool must not reuse its arrays
        a, st = pooled.act(x, kept[-1])
        b, rt = plain.act(x, ref[-1])
        assert a == b and np.array_equal(pooled.last["q"], plain.last["q"])
        kept.append(st)
        ref.append(rt)
    for st, rt in zip(kept, ref):                       # each kept state still holds what that call returned
        _same(st, rt)
    assert len(pooled._pools[1].sets) == pooled._pools[1].SETS      # it ran out of free sets and went on plainly
    # branching from an old state gives what the plain path gives from it
    a, st = pooled.act(frames[0], kept[3])
    b, rt = plain.act(frames[0], ref[3])
    assert a == b
    _same(st, rt)


def test_output_pool_in_a_loop_matches_run_and_reads_edits(exported):
    path = exported("dqn-mixed")
    pooled, plain = OnnxPolicy(path), _plain(path)
    rng = np.random.default_rng(1)
    st, rt = pooled.initial_state(3), plain.initial_state(3)
    for t in range(15):                                 # a flight loop: only the latest state is kept
        x = rng.uniform(0.05, 1.0, (3, 18)).astype(np.float32)
        a, st = pooled.act(x, st)
        b, rt = plain.act(x, rt)
        assert (a == b).all()
        _same(st, rt)
        if t == 7:                                      # a state edited in place is what the next call reads
            st["memory"][1] = rt["memory"][1] = [40.0, -25.0]
        if t == 10:
            st = pooled.reset_state(st, np.array([True, False, False]))
            rt = plain.reset_state(rt, np.array([True, False, False]))
    assert len(pooled._pools[3].sets) <= 3              # the loop alternates between two sets (three after the reset)
    q = pooled.last["q"]
    q[:] = 0.0                                          # last hands out copies
    assert not np.array_equal(pooled.last["q"], q)
    a1, _ = pooled.act(np.full(18, 0.5, np.float32), pooled.initial_state(1))   # another batch size, its own pool
    b1, _ = plain.act(np.full(18, 0.5, np.float32), plain.initial_state(1))
    assert a1 == b1 and set(pooled._pools) == {1, 3}
    bad = pooled.initial_state(3)
    bad["trk_rows"] = np.zeros((3, 31, 21))
    with pytest.raises(ValueError, match=r"state 'trk_rows' has shape \(3, 31, 21\), the graph's is \(N, 32, 21\)"):
        pooled.act(np.full((3, 18), 0.5, np.float32), bad)


def test_output_pool_under_threads(exported):
    """Two threads flying their own envs through one policy get what each would get alone."""
    import threading

    path = exported("dqn-mixed")
    shared, plain = OnnxPolicy(path), _plain(path)
    rng = np.random.default_rng(2)
    frames = [[rng.uniform(0.05, 1.0, 18).astype(np.float32) for _ in range(25)] for _ in range(2)]
    expect = []
    for fs in frames:
        st, acts = plain.initial_state(1), []
        for x in fs:
            a, st = plain.act(x, st)
            acts.append(a)
        expect.append(acts)
    got: list = [None, None]

    def fly(k: int) -> None:
        st, acts = shared.initial_state(1), []
        for x in frames[k]:
            a, st = shared.act(x, st)
            acts.append(a)
        got[k] = acts

    threads = [threading.Thread(target=fly, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert got == expect


def test_bad_inputs(exported, tmp_path):
    import onnx
    from onnx import TensorProto, helper

    with pytest.raises(ValueError, match="no such file"):
        OnnxPolicy(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf \x00\xff" * 10)
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        OnnxPolicy(junk)
    # a valid ONNX model of another layout: no uavnav metadata
    g = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "other",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 18])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, 18])])
    other = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(other, tmp_path / "other.onnx")
    with pytest.raises(ValueError, match="not a uavnav policy step.*format"):
        OnnxPolicy(tmp_path / "other.onnx")
    # ... with our metadata but not our inputs
    src = OnnxPolicy(exported("dqn-mixed")).metadata
    for k, v in src.items():
        p = other.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(other, tmp_path / "relabelled.onnx")
    with pytest.raises(ValueError, match="lacks input.*obs.*memory"):
        OnnxPolicy(tmp_path / "relabelled.onnx")

    pol = OnnxPolicy(exported(LRQN))
    st = pol.initial_state(2)
    with pytest.raises(ValueError, match=r"shape \(18,\) or \(N, 18\).*got \(2, 17\)"):
        pol.act(np.zeros((2, 17), np.float32), st)
    with pytest.raises(ValueError, match="got \\(2, 19\\)"):
        pol.act(np.zeros((2, 19), np.float32), st)
    obs = np.full((2, 18), 0.5, np.float32)
    obs[1, 16] = np.nan
    with pytest.raises(ValueError, match=r"non-finite.*\(1, 16\)"):
        pol.act(obs, st)
    obs[1, 16] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        pol.act(obs, st)
    with pytest.raises(ValueError, match="is for 2 envs, obs for 3"):
        pol.act(np.full((3, 18), 0.5, np.float32), st)
    with pytest.raises(ValueError, match="state must be a dict with memory"):
        pol.act(np.full((2, 18), 0.5, np.float32), {"memory": st["memory"]})
    with pytest.raises(ValueError, match="greedy"):
        pol.act(np.full((2, 18), 0.5, np.float32), st, explore=True)

    from uavnav.cli import main

    assert main(["evaluate", "--onnx", str(junk), "--scenario", "mixed", "--episodes", "1", "--seed", "0"]) == 2


def test_fly_onnx_example_needs_no_torch(exported):
    path = exported(LRQN)
    code = ("import runpy, sys; sys.argv = ['fly_onnx.py', sys.argv[1], '--seed', '2']; "
            "runpy.run_path(sys.argv[0].replace('fly_onnx.py', " + repr(str(ROOT / "examples" / "fly_onnx.py"))
            + "), run_name='__main__'); print('TORCH', 'torch' in sys.modules)")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120,
                         env=env, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert lines[-1] == "TORCH False"
    ep = json.loads(lines[-2])
    assert ep["algorithm"] == "layered-rqn" and ep["frames"] > 0 and set(ep) >= {"collisions", "success", "reached"}
    # the same episode through the Python agent
    from uavnav.eval.runner import run_episodes as run

    ref = run(agents.load(ROOT / "models" / LRQN), "mixed", episodes=1, seeds=[2])[0]
    assert ref["frames"] == ep["frames"] and ref["collisions"] == ep["collisions"]


def test_export_and_bench_cli(tmp_path, capsys):
    from uavnav.cli import main
    from uavnav.deploy.bench import bench_act

    out = tmp_path / "sub" / "drqn.onnx"
    assert main(["export", "--model", str(ROOT / "models" / "drqn-fast"), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out.exists() and res["algorithm"] == "drqn" and res["inputs"][:3] == ["obs", "memory", "s"]
    assert res["check"]["max_abs_q_diff"] <= TOL_Q
    assert main(["export", "--model", str(tmp_path / "nope"), "--out", str(tmp_path / "x.onnx")]) == 2
    b = bench_act(ROOT / "models" / "drqn-fast", onnx=out, steps=40, batch=8, batch_steps=3, rounds=2, warmup=5)
    for k in ("torch_us_p50", "torch_us_p99", "onnx_us_p50", "onnx_us_p99", "ratio", "batch",
              "torch_batch8_steps_per_s", "onnx_batch8_steps_per_s", "torch_threads"):
        assert k in b, k
    assert b["batch"] == 1 and b["ratio"] == pytest.approx(b["onnx_us_p50"] / b["torch_us_p50"], rel=1e-2)
    assert len(b["round_ratios"]) == 2 and all(
        r == pytest.approx(o / t, rel=1e-2) for r, o, t in zip(b["round_ratios"], b["round_onnx_us_p50"],
                                                               b["round_torch_us_p50"]))
    assert b["round_ratio_median"] == pytest.approx(float(np.median(b["round_ratios"])), abs=1e-3)
    with pytest.raises(ValueError, match="holds a drqn policy"):
        bench_act(ROOT / "models" / "dqn-fast", onnx=out, steps=5)
    parser_help = subprocess.run([sys.executable, "-m", "uavnav.cli", "bench", "act", "--help"], capture_output=True,
                                 text=True, cwd=ROOT, timeout=60)
    assert parser_help.returncode == 0 and "--onnx" in parser_help.stdout


def test_bench_act_rounds_fly_on_from_the_state_the_last_round_left(tmp_path, monkeypatch):
    """Batch 1 is one flight cut into rounds: a round that starts mid-episode must start from the state the
    previous round (the warm-up first) left, never from initial_state (the front end would have lost its tracks)."""
    import uavnav.deploy.bench as bench
    from uavnav.deploy.export import export_onnx

    out = tmp_path / "dqn.onnx"
    export_onnx(ROOT / "models" / "dqn-fast", out, check=False)
    calls: list = []
    real_calls, real_session = bench._time_calls, bench._time_session

    def spy(real, kind):
        def run(policy, xs, starts, state=None):
            ns, after = real(policy, xs, starts, state)
            calls.append((kind, id(policy), xs.shape[1] if xs.ndim == 3 else 1, state, after, bool(starts[0].any())))
            return ns, after
        return run

    monkeypatch.setattr(bench, "_time_calls", spy(real_calls, "act"))
    monkeypatch.setattr(bench, "_time_session", spy(real_session, "session"))
    bench.bench_act(ROOT / "models" / "dqn-fast", onnx=out, steps=30, batch=3, batch_steps=2, rounds=3, warmup=5)
    single = {}
    for kind, who, n, state, after, _ in calls:
        if n == 1:
            single.setdefault((kind, who), []).append((state, after))
    assert len(single) == 3                                   # torch's act, the ONNX act, the bare session
    for runs in single.values():
        assert len(runs) == 4 and runs[0][0] is None          # the warm-up starts the episode, then 3 rounds
        assert all(state is prev_after for (_, prev_after), (state, _) in zip(runs, runs[1:]))
    batched = [c for c in calls if c[2] == 3]
    assert batched and all(state is None and starts for _, _, _, state, _, starts in batched)


PLAIN = {"tracker_input": False, "tracker_veto": False}   # the baselines without the front end (-plain configs)
SHORT = 250
"""Frame limit of the fresh agents with the front end (numpy in the agent: slow to fly beside; the target
is covered from frame 100, so dead reckoning is flown too where an episode lasts)."""


@pytest.mark.parametrize("algo,config,scenario,frames", [
    ("layered-rqn", dict(TD, sensor_delta=True, heading_head=False), {}, None),
    ("layered-rqn", TD, {"num_sectors": 8}, None),
    ("dqn", PLAIN, {"num_sectors": 8}, None),
    ("drqn", dict(PLAIN, bearing_encoding="cos_sin"), {}, None),
    ("ddqn", dict(PLAIN, bearing_encoding="cos_sin"), {}, None),
    ("layered-rqn", {}, {}, SHORT),                                       # our defaults: the front end, veto, verdict
    ("layered-rqn", {"history": 2, "fusion": "packed", "packed_sees_avoid": True, "tracker_veto": False},
     {"num_sectors": 8}, SHORT),
    ("dqn", {}, {}, SHORT),                                               # the baselines' defaults: front end + veto
    ("drqn", {}, {}, SHORT),
    ("drqn", {"sensor_delta": True, "tracker_veto": False}, {}, SHORT),
    ("ddqn", dict(PLAIN, sensor_delta=True, bearing_encoding="cos_sin"), {}, None),
])
def test_other_layouts_export(algo, config, scenario, frames, tmp_path):
    """Fresh (untrained) agents of other layouts: the width comes from the checkpoint, not a constant 18."""
    from uavnav.agents import config as C
    from uavnav.sim.scenarios import Scenario, make_scenario

    if "num_sectors" in scenario and "num_sectors" not in Scenario.__dataclass_fields__:
        pytest.skip("no num_sectors scenario field")
    if config and "bearing_encoding" in config and "bearing_encoding" not in C.DQNConfig.__dataclass_fields__:
        pytest.skip("no bearing_encoding config field")
    scen = make_scenario("mixed", **scenario)
    agent = agents.make_agent(algo, scen, config, seed=3)
    agent.save(tmp_path / "m", weights_only=True)
    assert unsupported(agent) is None
    res = export_onnx(tmp_path / "m", tmp_path / "p.onnx")          # raises if the graph differs from the agent
    pol = OnnxPolicy(tmp_path / "p.onnx")
    width = scen.num_sectors + 2
    assert pol.width == width and res["check"]["max_abs_q_diff"] <= 1e-5
    assert ("trk_rows" in pol.state_names) == bool(agent.config.tracker_input)
    sbs = SideBySide(agent, pol)
    limit = {} if frames is None else {"max_frames_validation": frames}
    eps = run_episodes(sbs, scen, mode="validation", episodes=3, seed=0, num_envs=3, **limit)
    rep = sbs.report()
    assert rep["frames"] == max(e["frames"] for e in eps)       # (an untrained agent may leave the airspace soon)
    assert rep["max_abs_q_diff"] <= 1e-5 and rep["mismatches_not_ties"] == 0, rep
    if width != 18:
        with pytest.raises(ValueError, match="num_sectors"):
            from uavnav.deploy.policy import onnx_policy_for

            onnx_policy_for(tmp_path / "p.onnx", make_scenario("mixed"))


def test_a_refused_option_is_named(tmp_path, monkeypatch):
    """What the graph does not hold is refused with the option's name and its exportable value, and nothing
    is written (every option of the shipped configs is in the graph now: this is the mechanism)."""
    from uavnav.deploy import export

    agents.make_agent("drqn", "mixed", seed=1).save(tmp_path / "m", weights_only=True)
    monkeypatch.setattr(export, "BASELINE_PLAIN", (("tracker_input", False),))
    with pytest.raises(ValueError, match="cannot export a drqn trained with tracker_input=True yet; "
                                         "exportable: tracker_input=False"):
        export_onnx(tmp_path / "m", tmp_path / "p.onnx")
    assert not (tmp_path / "p.onnx").exists()
    agents.make_agent("layered-rqn", "mixed", seed=1).save(tmp_path / "l", weights_only=True)
    monkeypatch.setattr(export, "LAYERED_PLAIN", (("history", 0), ("fusion", "packed")))
    with pytest.raises(ValueError, match="cannot export a Layered-RQN trained with fusion='verdict'"):
        export_onnx(tmp_path / "l", tmp_path / "p.onnx")
    assert not (tmp_path / "p.onnx").exists()


def test_tie_assumption_holds_for_the_agent_itself():
    """The premise of the tie allowance: the Python agent's own Q-values change with the batch size (float32
    rounding of other kernel paths) by about as much as the file's differ from them (measured: ~2e-5)."""
    from uavnav.deploy.export import agent_q

    agent = agents.load(ROOT / "models" / LRQN)
    worst = 0.0

    class BatchOfOne(SideBySide):
        def act(self, obs, state, explore=False, world=None):
            nonlocal worst
            ref = agent_q(self.agent, obs, state[0])["q"]
            for i in range(0, len(obs), 5):
                one = agent_q(self.agent, obs[i:i + 1], {k: v[i:i + 1] for k, v in state[0].items()})["q"][0]
                worst = max(worst, float(np.abs(one - ref[i]).max()))
            return super().act(obs, state, explore, world)

    sbs = BatchOfOne(agent, _AgentAsOnnx(agent))
    run_episodes(sbs, "mixed", mode="validation", episodes=10, seed=0)
    assert worst <= TIE                         # batch 1 vs batch 10 rounding: within the tie allowance


class _AgentAsOnnx:
    """The agent behind OnnxPolicy's ``last`` interface (for the agent-vs-itself check)."""

    def __init__(self, agent):
        self.agent = agent
        self.last: dict = {}

    def initial_state(self, n):
        return self.agent.initial_state(n)

    def reset_state(self, state, mask):
        return self.agent.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None):
        from uavnav.deploy.export import agent_q

        self.last = agent_q(self.agent, obs, state)
        return self.agent.act(obs, state)


def test_cos_sin_target_columns_match_the_agents_features():
    """The exported step's one-pass target columns (``_target_cos_sin``) against the agent's numpy features
    (``network_input`` then ``encode_bearing``): seen, covered with a remembered offset (every direction, straight
    behind, the UAV on the target, beyond the diagonal) and never seen; within a few float32 ulps."""
    from uavnav.agents.features import encode_bearing, network_input
    from uavnav.deploy.export import _target_cos_sin, build_step_module

    agent = agents.load(str(ROOT / "models" / "dqn-mixed"))
    module, _ = build_step_module(agent)
    spec, rng = agent.spec, np.random.default_rng(3)
    n = 64
    obs = rng.uniform(0.0, 1.0, (n, spec.obs_dim)).astype(np.float32)
    obs[:, -1] = rng.uniform(-1.0, 1.0, n).astype(np.float32)                 # bearing / pi
    angles = np.linspace(-np.pi, np.pi, n // 2, endpoint=False)
    memory = np.full((n, 2), np.nan)
    memory[: n // 2] = np.stack([np.cos(angles), np.sin(angles)], 1) * rng.uniform(0.5, 300.0, (n // 2, 1))
    memory[0], memory[1], memory[2] = (-40.0, 0.0), (0.0, 0.0), (900.0, -10.0)   # behind, on it, beyond
    obs[: n // 2 + 8, -2] = -1.0                        # covered: remembered (first half), never seen (8 rows)
    want = encode_bearing(network_input(obs, memory, spec, True)[0], "cos_sin")[:, -3:]
    got, offset = _target_cos_sin(module, torch.from_numpy(obs), torch.from_numpy(memory))
    assert np.allclose(got.numpy(), want, rtol=0.0, atol=1e-6), np.abs(got.numpy() - want).max()
    assert (np.isnan(offset.numpy()) == np.isnan(network_input(obs, memory, spec, True)[1])).all()
