"""Replay buffers: the sum tree against a naive cumulative sum, proportional sampling, IS weights."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavnav.agents.replay import EpisodeReplay, PrioritizedReplay, Replay, SumTree

FIELDS = {"x": ((2,), np.float32), "a": ((), np.int64)}


def naive_find(p: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.cumsum(p), u, side="right")


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 50), min_size=1, max_size=70), st.data())
def test_sum_tree_matches_naive_cumsum_exactly_on_integers(prio, data):
    p = np.asarray(prio, dtype=np.float64)
    if p.sum() == 0:
        p[0] = 1.0
    tree = SumTree(len(p))
    tree.update(np.arange(len(p)), p)
    assert tree.size & (tree.size - 1) == 0 and tree.size >= len(p)
    assert tree.total == p.sum()
    assert tree.min == p.min()
    # every integer boundary and points inside the intervals (all exact in float64)
    u = np.concatenate([np.arange(int(p.sum())), np.arange(int(p.sum())) + 0.5])
    np.testing.assert_array_equal(tree.find(u), naive_find(p, u))
    # updates of a random subset, duplicates included, keep the tree consistent
    idx = np.asarray(data.draw(st.lists(st.integers(0, len(p) - 1), min_size=1, max_size=10)))
    new = np.asarray(data.draw(st.lists(st.integers(1, 9), min_size=len(idx), max_size=len(idx))), float)
    last = {}
    for i, v in zip(idx, new):
        last[i] = v
    idx_u = np.asarray(list(last)), np.asarray(list(last.values()))
    tree.update(*idx_u)
    p[idx_u[0]] = idx_u[1]
    assert tree.total == p.sum()
    for node in range(1, tree.size):
        assert tree.sums[node] == tree.sums[2 * node] + tree.sums[2 * node + 1]
    u = np.arange(int(p.sum())) + 0.25
    np.testing.assert_array_equal(tree.find(u), naive_find(p, u))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(1e-6, 1e3), min_size=1, max_size=64), st.lists(st.floats(0, 1, exclude_max=True),
                                                                          min_size=1, max_size=32))
def test_sum_tree_on_floats_lands_in_the_right_interval(prio, us):
    p = np.asarray(prio)
    tree = SumTree(len(p))
    tree.update(np.arange(len(p)), p)
    np.testing.assert_allclose(tree.total, p.sum(), rtol=1e-12)
    u = np.asarray(us) * tree.total
    got = tree.find(u)
    c = np.concatenate([[0.0], np.cumsum(p)])
    tol = 1e-9 * p.sum()
    assert np.all((c[got] <= u + tol) & (u < c[got + 1] + tol))
    assert np.all(p[got] > 0)


def test_zero_priorities_are_never_found():
    tree = SumTree(5)                      # padded to 8 leaves
    tree.update(np.arange(5), np.array([0.0, 2.0, 0.0, 1.0, 0.0]))
    u = np.linspace(0, 3, 301, endpoint=False)
    assert set(tree.find(u).tolist()) == {1, 3}
    assert tree.find(np.array([np.nextafter(3.0, 0)]))[0] == 3


def test_proportional_sampling_frequencies_chi_square():
    rng = np.random.default_rng(0)
    buf = PrioritizedReplay(8, FIELDS, alpha=1.0, eps=0.0)
    buf.add({"x": np.zeros((8, 2), np.float32), "a": np.arange(8)})
    td = np.array([1.0, 2.0, 3.0, 4.0, 0.5, 8.0, 1.5, 6.0])
    buf.update_priorities(np.arange(8), td)
    counts = np.zeros(8)
    draws = 0
    for _ in range(400):
        idx, _ = buf.sample(64, beta=0.4, rng=rng)
        np.add.at(counts, idx, 1)
        draws += 64
    expected = draws * td / td.sum()
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 24.3          # 7 degrees of freedom, p = 0.001
    # and alpha shapes them: p^alpha
    buf2 = PrioritizedReplay(4, FIELDS, alpha=0.5, eps=0.0)
    buf2.add({"x": np.zeros((4, 2), np.float32), "a": np.arange(4)})
    buf2.update_priorities(np.arange(4), np.array([1.0, 4.0, 9.0, 16.0]))
    np.testing.assert_allclose(buf2.tree.get(np.arange(4)), [1.0, 2.0, 3.0, 4.0])


def test_importance_weights_by_hand():
    buf = PrioritizedReplay(4, FIELDS, alpha=1.0, eps=0.0)
    buf.add({"x": np.zeros((4, 2), np.float32), "a": np.arange(4)})
    buf.update_priorities(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    # P = [0.1, 0.2, 0.3, 0.4], N = 4, beta = 0.5: w_i = (4 P_i)^-0.5 / (4 * 0.1)^-0.5
    rng = np.random.default_rng(1)
    idx, w = buf.sample(4, beta=0.5, rng=rng)
    P = np.array([0.1, 0.2, 0.3, 0.4])
    by_hand = (4 * P) ** -0.5 / (4 * 0.1) ** -0.5
    np.testing.assert_allclose(w, by_hand[idx], rtol=1e-6)
    assert by_hand[0] == 1.0 and np.all(w <= 1.0)
    # beta = 1 undoes the sampling bias completely: w_i * P_i is constant
    idx, w = buf.sample(4, beta=1.0, rng=rng)
    np.testing.assert_allclose(w * P[idx], 0.1, rtol=1e-6)
    # stratified: 4 strata of the total 10 -> [0, 2.5) [2.5, 5) [5, 7.5) [7.5, 10)
    assert idx[0] in (0, 1) and idx[1] in (1, 2) and idx[2] in (2, 3) and idx[3] == 3


def test_new_transitions_enter_at_max_priority_and_eps_keeps_them_alive():
    buf = PrioritizedReplay(8, FIELDS, alpha=0.6, eps=1e-3)
    buf.add({"x": np.zeros((2, 2), np.float32), "a": np.arange(2)})
    np.testing.assert_allclose(buf.tree.get([0, 1]), 1.0)
    buf.update_priorities(np.array([0, 1]), np.array([5.0, 0.0]))
    assert buf.max_priority == pytest.approx(5.001)
    assert buf.tree.get([1])[0] == pytest.approx(1e-3 ** 0.6)
    buf.add({"x": np.zeros((1, 2), np.float32), "a": np.arange(1)})
    assert buf.tree.get([2])[0] == pytest.approx(5.001 ** 0.6)


def test_prioritized_state_roundtrip():
    rng = np.random.default_rng(0)
    buf = PrioritizedReplay(16, FIELDS, alpha=0.6, eps=1e-6)
    for _ in range(5):
        buf.add({"x": rng.random((4, 2)).astype(np.float32), "a": rng.integers(0, 9, 4)})
        idx, _ = buf.sample(3, 0.5, rng)
        buf.update_priorities(idx, rng.random(3))
    arrays, meta = buf.state_dict()
    other = PrioritizedReplay(16, FIELDS, alpha=0.6, eps=1e-6)
    other.load_state_dict(arrays, meta)
    np.testing.assert_array_equal(other.tree.sums, buf.tree.sums)
    assert (other.ptr, other.size, other.max_priority) == (buf.ptr, buf.size, buf.max_priority)
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    np.testing.assert_array_equal(buf.sample(8, 0.7, r1)[0], other.sample(8, 0.7, r2)[0])


def test_uniform_ring_and_exclusion_of_newest():
    buf = Replay(5, FIELDS)
    for k in range(3):
        buf.add({"x": np.full((2, 2), k, np.float32), "a": np.array([2 * k, 2 * k + 1])})
    assert len(buf) == 5 and buf.ptr == 1
    assert sorted(buf.data["a"].tolist()) == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(buf.data["a"][buf.recent(2)], [5, 4])
    rng = np.random.default_rng(0)
    idx = buf.sample_uniform(2000, rng, exclude_newest=2)
    assert set(buf.data["a"][idx].tolist()) == {1, 2, 3}


def test_episode_replay_windows_stay_inside_episodes():
    rng = np.random.default_rng(0)
    er = EpisodeReplay(50, {"t": ((), np.int64), "ep": ((), np.int64)})
    for e in range(12):
        n = int(rng.integers(3, 15))
        er.add_episode({"t": np.arange(n), "ep": np.full(n, e)})
    assert er.frames <= 50 and er.num_episodes >= 3
    b, mask = er.sample_windows(200, 6, rng)
    for row_t, row_e, m in zip(b["t"], b["ep"], mask):
        k = int(m.sum())
        assert k >= 1 and m[:k].all() and not m[k:].any()
        assert len(set(row_e[:k].tolist())) == 1                       # one episode per window
        np.testing.assert_array_equal(np.diff(row_t[:k]), 1)           # consecutive frames
    held = {int(e) for s, ln in zip(er.starts, er.lengths) for e in er.data["ep"][s:s + ln]}
    assert set(b["ep"][mask].tolist()) <= held
