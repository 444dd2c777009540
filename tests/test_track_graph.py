"""planners/track_graph.py, the one implementation of the ``track`` front end, against its brute-force definition
(tests/track_reference.py: each world on its own, every stage the textbook operation), in torch and as the
product runs it (:class:`uavnav.planners.tracker.Tracker`: the two exported graphs in onnxruntime).

Rollouts of the batched env (8 envs x 150 frames, ``mixed`` and ``fast`` at 40 m/s) fly the reference's own
heading choice (its ``_pick`` on its clearances) or, in a quarter of the frames, a random heading. The
reference's state is carried like the agent carries it (``unpack`` -> ``clearances`` -> ``advance`` ->
``pack(., 32)`` every frame); the torch state and the Tracker's are carried on their own (re-synced only after
a near-tie), and every frame compares the clearances and the packed tracks slot by slot, after the observation
step (against ``pack(., 32 + 16)``) and after the prediction.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from track_reference import ReferenceTracker as TrackPlanner  # noqa: E402

from uavnav.envs.vector import AirspaceVectorEnv  # noqa: E402
from uavnav.planners.track_graph import TrackFrontEnd, state_tensors  # noqa: E402
from uavnav.planners.tracker import Tracker  # noqa: E402
from uavnav.sim.world import NUM_HEADINGS  # noqa: E402

T = 32          # the agent's tracker_tracks
N_ENVS, FRAMES = 8, 150
TOL = 1e-6
KEYS = ("pos", "origin", "x", "p", "misses")


def _planner(env: AirspaceVectorEnv) -> TrackPlanner:
    sc = env.scenario       # the agent's make_tracker geometry
    return TrackPlanner(diagonal=sc.diagonal, uav_speed=sc.uav_speed, size=sc.size, sensor_range=sc.sensor_range)


def _clear_rows(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Per row: clearances agree (same -1e9 / inf / NaN patterns, finite values within TOL); max diff of those."""
    ok = np.ones(len(a), dtype=bool)
    for pa, pb in ((a == -1e9, b == -1e9), (np.isposinf(a), np.isposinf(b)), (np.isnan(a), np.isnan(b))):
        ok &= (pa == pb).all(1)
    fin = np.isfinite(a) & (a != -1e9) & np.isfinite(b)
    diff = np.where(fin, np.abs(np.where(fin, a, 0.0) - np.where(fin, b, 0.0)), 0.0).max(1)
    ok &= diff < TOL
    return ok, float(diff[ok].max()) if ok.any() else 0.0


def _state_rows(ref: dict, got: tuple) -> tuple[np.ndarray, float]:
    """Per row: the packed numpy arrays equal the torch state slot by slot (misses exactly, NaN patterns exactly,
    values within TOL; covariances within TOL relative to the row's largest entry); the max difference."""
    n = len(ref["trk_pos"])
    ok, worst = np.ones(n, dtype=bool), np.zeros(n)
    for k, g in zip(KEYS, got):
        r, g = ref[f"trk_{k}"], g.numpy()
        assert r.shape == g.shape and r.dtype == g.dtype, f"{k}: {r.shape} {r.dtype} vs {g.shape} {g.dtype}"
        r2, g2 = r.reshape(n, -1), g.reshape(n, -1)
        if k == "misses":
            ok &= (r2 == g2).all(1)
            continue
        ok &= (np.isnan(r2) == np.isnan(g2)).all(1)
        diff = np.nan_to_num(np.abs(r2 - g2), nan=0.0).max(1)
        if k == "p":
            diff = diff / np.maximum(1.0, np.abs(r2).max(1))
        ok &= diff < TOL
        worst = np.maximum(worst, diff)
    return ok, float(worst[ok].max()) if ok.any() else 0.0


def _assoc_tie(planner: TrackPlanner, arrays: dict, obs: np.ndarray, i: int, eps: float = 1e-9) -> float | None:
    """The gap of a near-tie in env i's association this frame (None: none): at some greedy step the cheapest
    unused pair and the next cheapest one, or the cheapest and the gate, are within eps (relative)."""
    e = planner.unpack({k: v[i:i + 1] for k, v in arrays.items()}).envs[0]
    s = obs.shape[1] - 2
    width, _, scale = planner._table(s)
    r = np.asarray(obs[i, :s], dtype=np.float64) * planner.range
    planner._fix_walls(e, r, scale)
    wall = planner._wall_pred(e, scale)
    z, rz, _ = planner._detections(r, (r < planner.range - 1e-6) & (r < wall - planner.wall_tol), s, width)
    if not len(z) or not len(e.x):
        return None
    nu = z[None] + e.pos[None, None] - e.x[:, None, :2]
    cost = np.einsum("tdi,tdij,tdj->td", nu, np.linalg.inv(e.p[:, None, :2, :2] + rz[None]), nu)
    for _ in range(min(cost.shape)):
        flat = np.sort(cost, axis=None)
        if abs(flat[0] - planner.gate) <= eps * planner.gate:
            return float(abs(flat[0] - planner.gate))
        if flat[0] > planner.gate:
            return None
        if len(flat) > 1 and flat[1] - flat[0] <= eps * max(1.0, flat[0]):
            return float(flat[1] - flat[0])
        ti, di = np.unravel_index(int(np.argmin(cost)), cost.shape)
        cost[ti, :] = cost[:, di] = np.inf
    return None


def _cut_tie(env_state, tracks: int, eps: float = 1e-9) -> bool:
    """Whether pack's capacity cut of this env (unlimited tracks) falls between near-equal distances."""
    if len(env_state.x) <= tracks:
        return False
    d = np.sort(np.hypot(env_state.x[:, 0] - env_state.pos[0], env_state.x[:, 1] - env_state.pos[1]))
    return bool(d[tracks] - d[tracks - 1] <= eps * max(1.0, d[tracks]))


def _rollout(scenario: str, seed: int, wanderers: int = 3, frames: int = FRAMES, tracks: int = T,
             **overrides) -> dict:
    """Roll out, compare every frame; rows that differ must be explained by a near-tie (then the torch row is
    set to the numpy one and the rollout goes on). Returns the counts and the largest differences."""
    env = AirspaceVectorEnv(N_ENVS, scenario=scenario, mode="validation", autoreset_mode="same_step", **overrides)
    planner = _planner(env)
    fe = TrackFrontEnd(planner, num_sectors=env.scenario.num_sectors, max_tracks=tracks)
    s = fe.num_sectors
    product = Tracker(planner, num_sectors=s, max_tracks=tracks)
    rng = np.random.default_rng(seed)
    wander = np.arange(N_ENVS) >= N_ENVS - wanderers
    sticky = rng.integers(0, NUM_HEADINGS, size=N_ENVS)
    obs, _ = env.reset(seed=seed)
    blank = planner.pack(planner.initial_state(N_ENVS), tracks)
    arrays = {k: v.copy() for k, v in blank.items()}
    state = fe.initial_state(N_ENVS)
    pstate = product.initial_state(N_ENVS)
    st = dict(frames=0, rows=0, rows_tracks=0, rows_fixed=0, rows_wall=0, rows_full=0, rows_many=0, resets=0,
              max_clear=0.0, max_state=0.0, most=0, ties=[], batch=[])
    for f in range(frames):
        where = f"{scenario} seed {seed} frame {f}"
        before = {k: v.copy() for k, v in arrays.items()}
        ref = planner.unpack(arrays)
        clear = planner.clearances(obs, ref)
        if f % 10 == 3:
            st["batch"].append((obs.copy(), tuple(t.clone() for t in state)))
        with torch.no_grad():
            clear_t, *after = fe.clearances(torch.from_numpy(obs), *state)
        clear_p, pmid = product.observe(obs, pstate)
        mid = planner.pack(ref, tracks + s)
        ok_c, dc = _clear_rows(clear, clear_t.numpy())
        ok_p, dp = _clear_rows(clear, clear_p)
        ok_m, dm = _state_rows(mid, tuple(after))
        diverged = ~(ok_c & ok_m & ok_p)
        dc = max(dc, dp)
        for i in np.flatnonzero(diverged):
            gap = _assoc_tie(planner, before, obs, i)
            assert gap is not None, (
                f"{where} env {i}: torch differs from numpy without a near-tie:\n{clear[i]}\n{clear_t[i].numpy()}")
            st["ties"].append((f, int(i), f"association tie, cost gap {gap:.3g}"))
        st["max_clear"], st["max_state"] = max(st["max_clear"], dc), max(st["max_state"], dm)
        count = (mid["trk_misses"] >= 0).sum(1)
        st["most"] = max(st["most"], int(count.max()))
        st["rows"] += N_ENVS
        st["rows_tracks"] += int((count > 0).sum())
        st["rows_fixed"] += int((~np.isnan(mid["trk_origin"]) & np.isnan(before["trk_origin"])).any(1).sum())
        st["rows_wall"] += int((clear == -1e9).any(1).sum())
        st["rows_full"] += int(np.isfinite(clear).all(1).sum())

        # the heading: the planner's own choice on its clearances, or a random one
        off = planner.target.target_offset(obs, ref.offset)
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        a = np.array([planner._pick(clear[i], float(want[i]), ref.envs[i].last) for i in range(N_ENVS)],
                     dtype=np.int64)
        coin = rng.random(N_ENVS) < 0.25
        a[coin] = rng.integers(0, NUM_HEADINGS, size=int(coin.sum()))
        turn = rng.random(N_ENVS) < 0.05
        sticky[turn] = rng.integers(0, NUM_HEADINGS, size=int(turn.sum()))
        a[wander] = sticky[wander]            # these envs hold a random heading for a while (to the walls)

        nxt = planner.advance(obs, ref, a)
        st["rows_many"] += sum(e.x.shape[0] > tracks for e in nxt.envs)     # pack cuts to the nearest
        arrays = planner.pack(nxt, tracks)
        with torch.no_grad():
            state = fe.advance(*after, torch.from_numpy(a))
        pstate = product.predict(pmid, a)
        ok_a, da = _state_rows(arrays, state)
        ok_pa, dpa = _state_rows(arrays, tuple(torch.from_numpy(pstate[f"trk_{k}"]) for k in KEYS))
        ok_a &= ok_pa
        da = max(da, dpa)
        for i in np.flatnonzero(~ok_a & ~diverged):
            assert _cut_tie(nxt.envs[i], tracks), f"{where} env {i}: the advanced state differs without a near-tie"
            st["ties"].append((f, int(i), "capacity cut tie"))
        st["max_state"] = max(st["max_state"], da)
        resync = torch.from_numpy(diverged | ~ok_a)
        if resync.any():         # a tie went the other way: carry on from the numpy state
            state = tuple(torch.where(resync.reshape((-1,) + (1,) * (t.dim() - 1)), r, t)
                          for t, r in zip(state, state_tensors(arrays)))
            for k in KEYS:
                pstate[f"trk_{k}"][resync.numpy()] = arrays[f"trk_{k}"][resync.numpy()]

        obs, _, term, trunc, _ = env.step(a)
        ended = term | trunc
        if ended.any():          # same_step autoreset: obs is already the new episode's first frame
            st["resets"] += int(ended.sum())
            for k in arrays:
                arrays[k][ended] = blank[k][ended]
            state = fe.reset(state, torch.from_numpy(ended))
            pstate = product.reset(pstate, ended)
        st["frames"] += 1
    return st


@pytest.fixture(scope="module")
def rollouts() -> dict:
    return {"mixed": _rollout("mixed", 11), "fast": _rollout("fast", 23, obstacle_speed=40.0),
            "crowded": _rollout("mixed", 5, frames=40, tracks=8, num_obstacles=300)}


@pytest.mark.parametrize("name", ["mixed", "fast", "crowded"])
def test_matches_numpy_planner_every_frame(rollouts, name):
    st = rollouts[name]
    print(f"\n{name}: {st['frames']} frames x {N_ENVS} envs, rows with tracks {st['rows_tracks']}/{st['rows']}, "
          f"walls fixed {st['rows_fixed']}, wall-blocked rows {st['rows_wall']}, rows cut to max_tracks "
          f"{st['rows_many']}, most tracks {st['most']}, resets {st['resets']}, max |dclear| {st['max_clear']:.3g}, "
          f"max |dstate| {st['max_state']:.3g}, near-tie divergences {st['ties']}")
    assert len(st["ties"]) <= st["rows"] // 100, "too many near-tie divergences"
    if name == "crowded":                 # 300 obstacles, max_tracks 8: pack's capacity rule at work
        assert st["rows_many"] > 0
        return
    assert st["frames"] == FRAMES
    assert st["rows_tracks"] > st["rows"] // 4, "too few frames with tracks: the comparison is vacuous"
    assert st["rows_fixed"] > 0, "no wall was ever fixed"
    assert st["rows_wall"] > 0, "the wall check never blocked a heading"
    assert st["rows_full"] > 0, "no frame had every heading's clearance finite"


def test_capacity_keeps_the_nearest_like_pack():
    """More than T tracks: advance keeps pack's T nearest, in their order (here T = 3 of 6)."""
    planner = TrackPlanner()
    fe = TrackFrontEnd(planner, num_sectors=16, max_tracks=3)
    st = planner.initial_state(1)
    e = st.envs[0]
    e.pos = np.array([250.0, 250.0])
    e.x = np.array([[300.0, 250.0, 0, 0], [255.0, 250, 0, 0], [250, 290, 0, 0], [250, 262, 0, 0],
                    [240, 240, 1, 0], [250, 300, 0, 0]], dtype=np.float64)
    e.p = np.stack([np.eye(4) * (i + 1) for i in range(6)])
    e.misses = np.array([0, 1, 0, 1, 0, 0])
    big = planner.pack(st, 6)
    want = planner.pack(planner.advance(np.zeros((1, 18)), st, np.array([3])), 3)
    with torch.no_grad():
        got = fe.advance(*state_tensors(big), torch.tensor([3]))
    assert _state_rows(want, got)[0].all()
    assert (want["trk_misses"][0] >= 0).sum() == 3


def test_all_sectors_obstacle_and_no_obstacle():
    """Every sector reading an obstacle: one detection per sector; nothing in range: no tracks, inf."""
    planner = TrackPlanner()
    fe = TrackFrontEnd(planner, num_sectors=16, max_tracks=T)
    for readings in (np.full(16, 0.2), 0.2 + 0.001 * np.arange(16), np.ones(16)):
        obs = np.concatenate([readings, [0.5, 0.1]])[None]
        st = planner.initial_state(1)
        st.envs[0].pos = np.array([0.0, 0.0])
        clear = planner.clearances(obs, st)
        with torch.no_grad():
            clear_t, *after = fe.clearances(torch.from_numpy(obs), *fe.initial_state(1))
        assert _clear_rows(clear, clear_t.numpy())[0].all(), f"{readings}: {clear} vs {clear_t}"
        assert _state_rows(planner.pack(st, T + 16), tuple(after))[0].all()


def test_onnx_export_runs_in_onnxruntime(rollouts, tmp_path):
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    env = AirspaceVectorEnv(1, scenario="mixed", mode="validation")
    fe = TrackFrontEnd(_planner(env), num_sectors=16, max_tracks=T).eval()
    batch = rollouts["mixed"]["batch"] + rollouts["fast"]["batch"]
    obs = np.concatenate([b[0] for b in batch]).astype(np.float32)
    state = tuple(torch.cat([b[1][i] for b in batch]) for i in range(5))
    actions = torch.from_numpy(np.random.default_rng(0).integers(0, NUM_HEADINGS, len(obs)))
    names = ["obs", "trk_pos", "trk_origin", "trk_x", "trk_p", "trk_misses", "action"]
    outs = ["clear", "next_trk_pos", "next_trk_origin", "next_trk_x", "next_trk_p", "next_trk_misses"]
    path = tmp_path / "track.onnx"
    probe = (torch.from_numpy(obs[:3]),) + tuple(s[:3] for s in state) + (actions[:3],)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(fe, probe, str(path), input_names=names, output_names=outs, opset_version=17,
                          dynamo=False, do_constant_folding=True,
                          dynamic_axes={k: {0: "batch"} for k in names + outs})
    onnx.checker.check_model(onnx.load(str(path)))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = dict(zip(names, [obs] + [s.numpy() for s in state] + [actions.numpy()]))
    got = sess.run(None, feed)
    with torch.no_grad():
        ref = fe(torch.from_numpy(obs), *state, actions)
    print(f"\nonnx: batch {len(obs)}, rows with tracks {(state[4].numpy() >= 0).any(1).sum()}, "
          f"rows with a fixed axis {(~np.isnan(state[1].numpy())).any(1).sum()}")
    ok, dc = _clear_rows(ref[0].numpy(), got[0])
    assert ok.all(), f"onnxruntime's clearances differ from torch's in rows {np.flatnonzero(~ok)}"
    assert np.isfinite(got[0]).any() and (got[0] == -1e9).any() and np.isposinf(got[0]).any()
    ok, ds = _state_rows({f"trk_{k}": r.numpy() for k, r in zip(KEYS, ref[1:])},
                         tuple(torch.from_numpy(g) for g in got[1:]))
    assert ok.all(), f"onnxruntime's next state differs from torch's in rows {np.flatnonzero(~ok)}"
    print(f"onnx vs torch: max |dclear| {dc:.3g}, max |dstate| {ds:.3g}")


def _greedy_reference(cost: np.ndarray, gate: float) -> np.ndarray:
    """The planner's association written the slow way: the cheapest pair left within the gate (the first in
    (track, detection) order on equal costs), drop its row and column, again."""
    c = np.array(cost, dtype=np.float64)
    out = np.zeros(c.shape, dtype=bool)
    while True:
        k = int(np.argmin(np.where(np.isnan(c), np.inf, c)))          # flat, C order: first on ties
        i, j = divmod(k, c.shape[1])
        if not c[i, j] <= gate:
            return out
        out[i, j] = True
        c[i, :] = np.inf
        c[:, j] = np.inf


def test_mutual_best_association_is_greedy_on_ties_gates_and_nan():
    from uavnav.planners.track_graph import _mutual_best

    rng = np.random.default_rng(0)
    cases = 0
    for trial in range(400):
        t, d = int(rng.integers(1, 9)), int(rng.integers(1, 9))
        # small integer costs tie often; inf marks no pair; a few NaN
        cost = rng.integers(0, 6, (t, d)).astype(np.float64) if trial % 2 else rng.random((t, d)) * 8
        cost[rng.random((t, d)) < 0.2] = np.inf
        cost[rng.random((t, d)) < 0.03] = np.nan
        want = _greedy_reference(cost, 4.0)
        got = _mutual_best(torch.from_numpy(cost)[None], 4.0)[0].numpy()
        assert (got == want).all(), (cost, want, got)
        cases += int(want.sum() > 1)
    assert cases > 100                  # most cases take several pairs, many through ties
    batch = rng.random((5, 6, 7)) * 6     # rows of a batch are independent
    got = _mutual_best(torch.from_numpy(batch), 4.0).numpy()
    assert all((got[k] == _greedy_reference(batch[k], 4.0)).all() for k in range(5))


def test_one_pair_update_is_the_general_association_of_one_track_and_one_detection():
    """``_associate``'s small path (one track slot, one detection slot: ``_one_pair``) against its general path on
    the same (N, 1, .) inputs (forced by the slot counts it is handed): the same pairs taken (near detections, ones
    beyond the gate, empty track slots, invalid detections), the same tracks after the update to 1e-9."""
    from uavnav.planners.track_graph import _associate

    planner = TrackPlanner(diagonal=707.1, uav_speed=5.0, size=500.0, sensor_range=100.0)
    fe = TrackFrontEnd(planner, num_sectors=16, max_tracks=T)
    rng = np.random.default_rng(7)
    n = 400
    x = np.concatenate([rng.uniform(50.0, 450.0, (n, 2)), rng.normal(0.0, 8.0, (n, 2))], 1)
    a = rng.normal(0.0, 1.0, (n, 4, 4))
    p = a @ a.transpose(0, 2, 1) + np.eye(4) * rng.uniform(0.2, 20.0, (n, 1, 1))       # SPD covariances
    m1 = rng.choice([0.0, 1.0, 2.0], n, p=[0.1, 0.6, 0.3])                             # 0: an empty slot
    rows = np.concatenate([x, p.reshape(n, 16), m1[:, None]], 1) * (m1[:, None] > 0)
    z = x[:, :2] + rng.normal(0.0, 1.0, (n, 1)) * rng.uniform(0.0, 12.0, (n, 2))       # near and far
    r = rng.normal(0.0, 1.0, (n, 2, 2))
    cov = r @ r.transpose(0, 2, 1) + np.eye(2) * 0.3
    det = torch.from_numpy(np.concatenate([z, cov.reshape(n, 4), np.ones((n, 1))], 1)[:, None, :])  # z, R, 1
    dvalid = torch.from_numpy(rng.uniform(size=(n, 1)) < 0.9)
    rows_t = torch.from_numpy(rows[:, None, :])
    rows20, m1_t = torch.split(rows_t, [20, 1], dim=2)
    index = (fe.index_t[:, :1], fe.index_d[:, :, :1])

    def run(slots: int):
        return _associate(torch.ones(1, dtype=torch.bool), torch.tensor([slots == 1]), torch.tensor([slots]),
                          torch.tensor([1]), det, dvalid, rows_t, rows20, m1_t, m1_t > 0.5, *index, fe.kal_in,
                          fe.cost_row, fe.cost_det, fe.kal_out, fe.kal_half, float(fe.gate))

    small, general = run(1), run(2)                          # one (one slot of each) takes _one_pair
    assert (small[1] == general[1]).all() and (small[2] == general[2]).all()            # misses, births
    taken = (general[1][:, 0, 0].numpy() == 1.0) & (m1 > 0)
    assert 50 < int(taken.sum()) < n - 50, "the cases should mix taken and refused pairs"
    assert np.allclose(small[0].numpy(), general[0].numpy(), rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------------- shared echoes
class _Shared:
    """Shared echoes as the front end takes them: ``points`` (N, M, 2), ``spread`` (N, M), ``valid`` (N, M), ``axis``
    (N, M, 2) the senders' rays."""

    def __init__(self, points: np.ndarray, spread: np.ndarray, valid: np.ndarray, axis: np.ndarray) -> None:
        self.points, self.spread, self.valid, self.axis = points, spread, valid, axis


def synthetic_echoes(obstacles: np.ndarray, senders: np.ndarray, uav: np.ndarray, rng: np.random.Generator,
                     sectors: int = 16, radius: float = 1.0, sensor_range: float = 100.0) -> _Shared:
    """Echoes of ``obstacles`` (N, O, 2) (where they were one frame ago) as ``senders`` (N, K, 2) at those positions
    would share them, relative to the receivers at ``uav`` (N, 2) now: each sender's obstacles within its range, the
    surface reading d along the sector's centre ray (a disc straddling two sectors echoes in both), spread
    d tan(pi / S); a few invalid and NaN slots in between. Many senders see one obstacle."""
    width = 2 * np.pi / sectors
    rel = obstacles[:, None, :, :] - senders[:, :, None, :]                        # (N, K, O, 2)
    dist = np.hypot(rel[..., 0], rel[..., 1])
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    d = dist - radius + rng.normal(0.0, 0.1, dist.shape)
    u = bearing / width
    k0 = np.round(u)
    off = np.abs(u - k0) * width                                                   # from the centre ray
    reach = np.arcsin(np.minimum(radius / np.maximum(dist, radius), 1.0))
    pts, spr, ok, ax = [], [], [], []
    for k, seen in ((k0, d < sensor_range), (k0 + np.where(u > k0, 1.0, -1.0), (d < sensor_range)
                                             & (0.5 * width - off < reach))):
        c = k * width
        pts.append(senders[:, :, None, :] + d[..., None] * np.stack([np.cos(c), np.sin(c)], -1) - uav[:, None, None])
        spr.append(d * np.tan(np.pi / sectors))
        ok.append(seen)
        ax.append(np.stack([np.cos(c), np.sin(c)], -1))
    n = len(uav)
    points = np.concatenate([a.reshape(n, -1, 2) for a in pts], 1)
    spread = np.concatenate([a.reshape(n, -1) for a in spr], 1)
    valid = np.concatenate([a.reshape(n, -1) for a in ok], 1)
    valid &= rng.random(valid.shape) > 0.05                                        # a few dropouts
    points[~valid & (rng.random(valid.shape) < 0.5)] = np.nan
    axis = np.concatenate([a.reshape(n, -1, 2) for a in ax], 1)
    axis[:, ::7] = 0.0                                                             # some rays not known
    return _Shared(points, spread, valid, axis)


def _front_shared(fe: TrackFrontEnd, obs: np.ndarray, state: tuple, sh: _Shared):
    """The torch front end's frame with shared echoes: (clear, the mid state as (pos, origin, x, p, misses) with
    2 T + S slots, the mid tuple for ``predict``)."""
    t = fe.max_tracks
    k = 2 * t + fe.num_sectors
    with torch.no_grad():
        clear, mid = fe.observe_shared_rows(torch.from_numpy(obs), state[0], state[1], fe.rows(*state[2:], t),
                                            *(torch.from_numpy(np.asarray(a)) for a in (sh.points, sh.spread,
                                                                                       sh.valid, sh.axis)))
    rows = torch.nn.functional.pad(mid[2][..., :21], (0, 0, 0, k - mid[2].shape[1]))
    return clear.numpy(), (mid[0], mid[1], *fe.unrows(rows, k)), mid


def _rollout_shared(scenario: str, seed: int, frames: int, senders: int = 2, **overrides) -> dict:
    """As :func:`_rollout`, with synthetic echoes of other UAVs hovering at random places (and one near the UAV):
    the reference, the torch front end and the Tracker's shared graphs, compared every frame."""
    n = 6
    env = AirspaceVectorEnv(n, scenario=scenario, mode="validation", autoreset_mode="same_step", **overrides)
    sc = env.scenario
    planner = TrackPlanner(diagonal=sc.diagonal, uav_speed=sc.uav_speed, size=sc.size, sensor_range=sc.sensor_range,
                           max_tracks=T)
    fe = TrackFrontEnd(planner, num_sectors=sc.num_sectors, max_tracks=T)
    product = Tracker(planner, num_sectors=sc.num_sectors, max_tracks=T)
    world = env.world
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    hover = np.concatenate([rng.uniform(50, 450, (n, senders - 1, 2)), world.uav_pos_n2[:, None] + 60.0], 1)
    blank = planner.pack(planner.initial_state(n), T)
    arrays = {k: v.copy() for k, v in blank.items()}
    state, pstate = fe.initial_state(n), product.initial_state(n)
    prev = world.obs_pos_nm2.copy()
    st = dict(frames=0, max_clear=0.0, max_state=0.0, taken=0, tracks=0, far=0, ties=0)
    for f in range(frames):
        sh = synthetic_echoes(prev, hover, world.uav_pos_n2, rng, sc.num_sectors, sc.obstacle_radius)
        ref = planner.unpack(arrays)
        clear = planner.clearances(obs, ref, shared=sh)
        clear_t, mid_t, mid = _front_shared(fe, obs, state, sh)
        clear_p, pmid = product.observe(obs, pstate, shared=sh)
        want = planner.pack(ref, 2 * T + sc.num_sectors)
        ok_c, dc = _clear_rows(clear, clear_t)
        ok_p, dp = _clear_rows(clear, clear_p)
        ok_m, dm = _state_rows(want, mid_t)
        bad = ~(ok_c & ok_p & ok_m)
        st["ties"] += int(bad.sum())
        assert bad.sum() <= 1, f"{scenario} frame {f}: rows {np.flatnonzero(bad)} differ ({dc}, {dp}, {dm})"
        st["max_clear"], st["max_state"] = max(st["max_clear"], dc, dp), max(st["max_state"], dm)
        st["taken"] += int(sh.valid.sum())
        count = (want["trk_misses"] >= 0).sum(1)
        st["tracks"] += int(count.sum())
        st["far"] += sum(int((np.hypot(*(e.x[:, :2] - e.pos).T) > sc.sensor_range + 30).sum()) for e in ref.envs)
        off = planner.target.target_offset(obs, ref.offset)
        head = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        a = np.array([planner._pick(clear[i], float(head[i]), ref.envs[i].last) for i in range(n)], dtype=np.int64)
        nxt = planner.advance(obs, ref, a)
        arrays = planner.pack(nxt, T)
        with torch.no_grad():
            state = fe.predict(mid, torch.from_numpy(a), shared=True)
        pstate = product.predict(pmid, a)
        ok_a, da = _state_rows(arrays, state)
        ok_pa, dpa = _state_rows(arrays, tuple(torch.from_numpy(pstate[f"trk_{k}"]) for k in KEYS))
        assert (ok_a & ok_pa).sum() >= n - 1, f"{scenario} frame {f}: the predicted tracks differ"
        st["max_state"] = max(st["max_state"], da, dpa)
        resync = ~(ok_a & ok_pa) | bad                         # a near-tie went the other way: go on from numpy's
        if resync.any():
            state = tuple(torch.where(torch.from_numpy(resync).reshape((-1,) + (1,) * (t.dim() - 1)), r, t)
                          for t, r in zip(state, state_tensors(arrays)))
            for k in KEYS:
                pstate[f"trk_{k}"][resync] = arrays[f"trk_{k}"][resync]
        prev = world.obs_pos_nm2.copy()
        obs, _, term, trunc, _ = env.step(a)
        ended = term | trunc
        if ended.any():
            for k in arrays:
                arrays[k][ended] = blank[k][ended]
            state = fe.reset(state, torch.from_numpy(ended))
            pstate = product.reset(pstate, ended)
            prev[ended] = world.obs_pos_nm2[ended]
        st["frames"] += 1
    return st


@pytest.mark.parametrize("scenario,overrides", [("mixed", {}), ("fast", {"obstacle_speed": 40.0})])
def test_shared_echoes_match_the_reference_every_frame(scenario, overrides):
    """Shared echoes of the previous frame (synthetic senders): the graph's delayed update, births and keep rule
    equal the reference's retrodict-update-predict, frame by frame, in torch and in onnxruntime."""
    st = _rollout_shared(scenario, 31, 60, **overrides)
    print(f"\nshared {scenario}: {st}")
    assert st["taken"] > 500 and st["tracks"] > 300, "too few shared points or tracks: the comparison is vacuous"
    assert st["far"] > 20, "no track beyond the own sensor's range: the keep rule went untested"
    assert st["ties"] <= 3
