"""The swarm episode runner (uavnav.eval.swarm): one UAV flies the single runner's episodes, batching does not
matter, the UAV-episode dicts, shared echoes and the world view reach the policies that ask, vo's swarm path
(peers as moving bodies, the reciprocal rule) against a sampled reference, and the summary's keys."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from uavnav.eval.policy import load_policy
from uavnav.eval.runner import eval_seed, run_episodes
from uavnav.eval.swarm import SwarmView, run_swarm_episodes, summarize_swarm
from uavnav.planners import PLANNERS, make_planner
from uavnav.planners.vo import VOPlanner
from uavnav.sim.scenarios import make_scenario
from uavnav.sim.world import UNIT_HEADINGS
from uavnav.swarm.core import METRIC_KEYS, SwarmAirspace

SAME = ("seed", "collisions", "path_length", "mutations", "reached", "success", "frames", "timeout", "out_of_bounds")


def _policy(name: str, scenario: str = "mixed"):
    if name.startswith("models/"):
        return load_policy(name, None, make_scenario(scenario))[0]
    return make_planner(name, scenario)


@pytest.mark.parametrize("name", ["greedy", "vo", "track", "models/layered-rqn-mixed"])
def test_one_uav_flies_the_single_runners_episodes(name):
    eps = 3 if name.startswith("models/") else 6
    a = run_swarm_episodes(_policy(name), "mixed", 1, episodes=eps, seed=2)
    b = run_episodes(_policy(name), "mixed", episodes=eps, seed=2)
    assert [{k: e[k] for k in SAME} for e in a] == [{k: e[k] for k in SAME} for e in b]
    assert all(e["uav"] == 0 and e["uav_collisions"] == 0 for e in a)


@pytest.mark.parametrize("name", ["greedy", "vo", "track"])
def test_batching_does_not_change_the_results(name):
    kw = dict(episodes=3, seed=1, obstacle_speed=25)
    a = run_swarm_episodes(_policy(name, "fast"), "fast", 3, **kw)
    b = run_swarm_episodes(_policy(name, "fast"), "fast", 3, num_envs=2, **kw)
    assert a == b and len(a) == 9


def test_the_uav_episode_dicts():
    eps = run_swarm_episodes(make_planner("greedy", "mixed"), "mixed", 4, episodes=3, seed=0, record=True,
                             snapshots=True)
    assert [(e["episode"], e["uav"]) for e in eps] == [(k, u) for k in range(3) for u in range(4)]
    assert [e["seed"] for e in eps] == [eval_seed(0, k) for k in range(3) for _ in range(4)]
    for e in eps:
        assert set(METRIC_KEYS) | {"episode", "seed", "uav", "timeout", "out_of_bounds"} <= set(e)
        assert e["trajectory"].shape == (e["frames"] + 1, 2) and e["actions"].shape == (e["frames"],)
        assert np.allclose(np.hypot(*np.diff(e["trajectory"], axis=0).T), 5.0)
        assert e["success"] == (e["reached"] and e["collisions"] == 0 and e["uav_collisions"] == 0)
        snaps = e["snapshots"]
        assert np.array_equal(snaps[e["frames"]]["uav_pos"][e["uav"]], e["trajectory"][-1])
    assert eps[0]["snapshots"] is eps[3]["snapshots"]
    assert sum(e["uav_collisions"] for e in eps) % 2 == 0          # a contact counts for both UAVs
    with pytest.raises(ValueError, match="num_uavs"):
        run_swarm_episodes(make_planner("greedy"), "mixed", 0, episodes=1)
    with pytest.raises(ValueError, match="share_range"):
        run_swarm_episodes(make_planner("greedy"), "mixed", 2, share_range=-1.0, episodes=1)


class _Spy:
    """greedy, recording what the runner hands it."""

    name, uses_ground_truth, uses_shared, accepts_active = "spy", False, True, True

    def __init__(self) -> None:
        self.inner = make_planner("greedy")
        self.seen: list[tuple] = []

    def initial_state(self, n):
        return self.inner.initial_state(n)

    def reset_state(self, state, mask):
        return self.inner.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None, active=None, shared=None):
        self.seen.append((world, active.copy(), shared))
        return self.inner.act(obs, state)


@pytest.mark.parametrize("share_range", [None, math.inf])
def test_shared_echoes_reach_a_policy_that_uses_them(share_range):
    spy = _Spy()
    eps = run_swarm_episodes(spy, "mixed", 3, share_range=share_range, episodes=2, seed=0)
    assert all(world is None for world, _, _ in spy.seen)
    first = spy.seen[0]
    assert first[1].all() and first[2].points.shape == (6, 32, 2) and not first[2].valid.any()
    heard = sum(int(s.valid.sum()) for _, _, s in spy.seen)
    assert (heard > 0) == (share_range is not None)
    for (_, before, _), (_, _, s) in zip(spy.seen, spy.seen[1:]):     # nothing for UAVs that did not fly
        assert not s.valid[~before].any()
    assert len(spy.seen) == max(e["frames"] for e in eps)


def test_a_ground_truth_policy_gets_the_swarm_as_rows():
    sw = SwarmAirspace(make_scenario("mixed"), 2, 3, "validation")
    sw.seed(0)
    sw.reset([0, 1])
    view = SwarmView(sw.world)
    assert view.uav_pos_n2.shape == (6, 2) and view.obs_pos_nm2.shape == (6, 12, 2)
    np.testing.assert_array_equal(view.obs_pos_nm2[4], sw.world.obs_pos_em2[1])
    np.testing.assert_array_equal(view.peer_pos_nk2[4], sw.world.uav_pos_en2[1, [0, 2]])
    ahead = view.clone()
    ahead.step()
    assert not np.array_equal(ahead.obs_pos_nm2, view.obs_pos_nm2)
    np.testing.assert_array_equal(ahead.uav_pos_n2, view.uav_pos_n2)


def _sampled_peer_clearance(vo: VOPlanner, p, pp, prev, last, present, reciprocal: bool) -> np.ndarray:
    """Worst clearance per heading by sampling every frame's relative motion (the velocity obstacle's apex at v_B,
    or at (v_A + v_B) / 2)."""
    tau = np.linspace(0.0, 1.0, 2001)
    out = np.full((len(p), 16), np.inf)
    for r in range(len(p)):
        v_a = vo.uav_speed * UNIT_HEADINGS[last[r]] if last[r] >= 0 else np.zeros(2)
        for j in np.flatnonzero(present[r]):
            v_b = pp[r, j] - prev[r, j]
            apex = 0.5 * (v_a + v_b) if reciprocal else v_b
            for k in range(16):
                dv = vo.uav_speed * UNIT_HEADINGS[k] - apex
                for t in range(vo.horizon):
                    d = (p[r] - pp[r, j])[None] + (t + tau)[:, None] * dv[None]
                    gap = np.hypot(*d.T).min() - 2 * vo.uav_radius - vo.margin - vo.growth * np.hypot(*v_b) * t
                    out[r, k] = min(out[r, k], gap)
    return out


@pytest.mark.parametrize("reciprocal", [True, False])
def test_vo_peer_clearance_equals_a_sampled_reference(reciprocal):
    rng = np.random.default_rng(3)
    r, k = 4, 3
    p = rng.uniform(100, 140, (r, 2))
    pp = rng.uniform(100, 140, (r, k, 2))
    prev = pp - 5.0 * UNIT_HEADINGS[rng.integers(0, 16, (r, k))]
    last = np.array([3, -1, 8, 12])
    present = rng.random((r, k)) < 0.8
    vo = VOPlanner(reciprocal=reciprocal)
    state = SimpleNamespace(prev_peer=prev, last=last)
    world = SimpleNamespace(peer_pos_nk2=pp, peer_active_nk=present, peer_reciprocal=True)
    got, _ = vo.peer_clearance(world, p, state, np.ones(r, dtype=bool))
    want = _sampled_peer_clearance(vo, p, pp, prev, last, present, reciprocal)
    np.testing.assert_allclose(got, want, atol=1e-3)
    with pytest.raises(ValueError, match="reciprocal"):
        VOPlanner(reciprocal="yes")


def test_vo_flies_around_other_uavs():
    kw = dict(episodes=10, seed=0, num_obstacles=0)
    greedy = summarize_swarm(run_swarm_episodes(make_planner("greedy"), "mixed", 6, **kw), 6)
    vo = summarize_swarm(run_swarm_episodes(make_planner("vo"), "mixed", 6, **kw), 6, math.inf)
    assert greedy["uav_collisions_total"] > 2 * max(vo["uav_collisions_total"], 1)
    assert vo["uavs"] == 6 and vo["share_range"] == "inf" and greedy["share_range"] is None
    for key in ("uav_collisions_mean", "uav_collisions_mean_ci", "success_rate_ci", "collisions_total"):
        assert key in vo


def test_the_shared_track_planner_flies_the_swarm():
    if "track-shared" not in PLANNERS:
        pytest.skip("planner track-shared is not registered in uavnav.planners.PLANNERS")
    eps = run_swarm_episodes(make_planner("track-shared", "fast"), "fast", 3, share_range=math.inf, episodes=2,
                             obstacle_speed=40)
    assert len(eps) == 6
