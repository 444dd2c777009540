"""Training in the swarm: the respawning airspaces of the batched core, the vector env of UAV rows the training loop
flies, the truth labels' view of the other UAVs, and a small Layered-RQN run through ``uavnav train --uavs``."""

import copy
import json
import math

import numpy as np
import pytest

from uavnav.sim.lookahead import heading_clear
from uavnav.sim.scenarios import make_scenario
from uavnav.swarm import SwarmAirspace
from uavnav.swarm.training import SwarmLabelView, SwarmVectorEnv
from uavnav.swarm.world import separation


def _fly_until_a_termination(core: SwarmAirspace, twin: SwarmAirspace, rng: np.random.Generator):
    """Step ``core`` (respawn) and ``twin`` (episodic) with the same actions until a UAV terminates before the frame
    limit; (obs, term, info) of the core and obs of the twin at that step."""
    for _ in range(400):
        a = rng.integers(0, 16, (core.num_envs, core.num_uavs))
        obs, _, term, trunc, info = core.step(a)
        obs_t, *_ = twin.step(a)
        if (term & (core.world.frame_e[:, None] < core.max_frames)).any():
            return obs, term, info, obs_t
        assert np.array_equal(obs, obs_t)             # nothing respawned yet: the two are the same airspaces
        if trunc.any():
            raise AssertionError("reached the frame limit before any UAV terminated")
    raise AssertionError("no UAV terminated")


def test_a_uav_that_leaves_respawns_apart_from_the_others():
    sc = make_scenario("mixed")
    core, twin = SwarmAirspace(sc, 2, 4, "training", respawn=True), SwarmAirspace(sc, 2, 4, "training")
    for c in (core, twin):
        c.seed(5)
        c.reset([0, 1])
    obs, term, info, obs_twin = _fly_until_a_termination(core, twin, np.random.default_rng(1))
    w = core.world
    assert np.array_equal(info["respawned"], term)
    assert np.array_equal(info["final_obs"], obs_twin)                 # the ended UAV's last observation
    assert np.array_equal(obs[term], w.observe()[term])                # its row: the new episode's first
    assert np.array_equal(obs[~term], obs_twin[~term])                 # the others sensed it where it ended
    for i, u in zip(*np.nonzero(term)):
        assert w.active_en[i, u] and w.frames_en[i, u] == 0 and w.last_action_en[i, u] == -1
        assert w.collisions_en[i, u] == w.uav_collisions_en[i, u] == 0 and not w.reached_en[i, u]
        assert not np.array_equal(obs[i, u], obs_twin[i, u])
        others = np.flatnonzero(np.arange(4) != u)
        gap = np.hypot(*(w.uav_pos_en2[i, others] - w.uav_pos_en2[i, u]).T)
        assert gap.min() >= separation(sc)
        assert np.hypot(*(w.target_pos_en2[i, others] - w.target_pos_en2[i, u]).T).min() >= separation(sc)
        assert np.hypot(*(w.obs_pos_em2[i] - w.uav_pos_en2[i, u]).T).min() >= sc.spawn_clear_start
        assert np.hypot(*(w.target_pos_en2[i, u] - w.uav_pos_en2[i, u])) >= sc.min_distance
        assert obs[i, u, -2] >= 0                                          # its own clock: the target is seen
    assert core.active.all()


def test_at_the_frame_limit_every_uav_is_truncated_and_none_respawns():
    sc = make_scenario("mixed", max_frames_training=6)
    core = SwarmAirspace(sc, 2, 3, "training", respawn=True)
    core.seed(0)
    core.reset([0, 1])
    for _ in range(6):
        obs, _, term, trunc, info = core.step(np.zeros((2, 3), dtype=np.int64))
    assert (term | trunc).all() and not core.active.any() and not info["respawned"].any()


def test_respawn_must_be_a_bool():
    with pytest.raises(ValueError, match="respawn"):
        SwarmAirspace(make_scenario("mixed"), 1, 2, respawn="yes")


@pytest.mark.parametrize("share_range", [None, math.inf])
def test_the_vector_env_is_the_respawning_swarm_stepped_by_hand(share_range):
    sc = make_scenario("mixed", max_frames_training=40)
    env = SwarmVectorEnv(8, sc, 4, share_range=share_range)
    hand = SwarmAirspace(sc, 2, 4, "training", share_range=share_range, respawn=True)
    obs, _ = env.reset(seed=30)
    hand.seed([30, 31])
    want = hand.reset([0, 1])
    assert np.array_equal(obs, want.reshape(8, -1))
    rng, ended_total, resets = np.random.default_rng(2), 0, 0
    for _ in range(90):
        a = rng.integers(0, 16, 8)
        obs, reward, term, trunc, info = env.step(a)
        h_obs, h_rew, h_term, h_trunc, h_info = hand.step(a.reshape(2, 4))
        ended = (h_term | h_trunc).reshape(-1)
        for k in ("d_min", "d_target", "reward_avoid", "collision", "respawned"):
            assert np.array_equal(info[k], h_info[k].reshape(-1)), k
        assert np.array_equal(reward, h_rew.reshape(-1)) and np.array_equal(term, h_term.reshape(-1))
        assert np.array_equal(trunc, h_trunc.reshape(-1))
        if ended.any():
            assert np.array_equal(info["_final_obs"], ended) and np.array_equal(info["_episode_metrics"], ended)
            assert np.array_equal(info["final_obs"][ended], h_info["final_obs"].reshape(8, -1)[ended])
            for k, v in h_info["episode_metrics"].items():
                assert np.array_equal(info["episode_metrics"][k][ended], v.reshape(-1)[ended]), k
            ended_total += int(ended.sum())
        done = np.flatnonzero(~hand.active.any(axis=1))
        if len(done):
            h_obs = h_obs.copy()
            h_obs[done] = hand.reset(done)
            resets += len(done)
        assert np.array_equal(obs, h_obs.reshape(8, -1))
        if share_range is not None:
            assert np.array_equal(info["shared_valid"], h_info["shared_valid"].reshape(8, -1))
            cur = env.current_shared()
            assert not cur.valid[ended].any()
            assert np.array_equal(cur.valid[~ended], h_info["shared_valid"].reshape(8, -1)[~ended])
        else:
            assert env.current_shared() is None and "shared_points" not in info
    assert ended_total > 8 and resets >= 2


def test_num_envs_must_be_a_multiple_of_the_uavs():
    with pytest.raises(ValueError, match="num_envs"):
        SwarmVectorEnv(6, "mixed", 4)


def _brute_force_clear(world, actions_r: np.ndarray, horizon: int) -> np.ndarray:
    """(R, 16): for each row and heading, a copy of the swarm world stepped ``horizon`` frames with that UAV holding
    the heading and every other UAV holding its chosen one; unsafe at a collision (obstacle or UAV) or the wall
    before the target."""
    e, n = world.e, world.n
    out = np.ones((e * n, 16), dtype=bool)
    for r in range(e * n):
        i, u = divmod(r, n)
        for k in range(16):
            w = copy.deepcopy(world)
            a = np.asarray(actions_r).reshape(e, n).copy()
            a[i, u] = k
            for _ in range(horizon):
                ev = w.step(a)
                if ev.collisions[i, u] + ev.uav_collisions[i, u] > 0 or ev.out_of_bounds[i, u]:
                    out[r, k] = False
                    break
                if ev.reached[i, u]:
                    break
    return out


def test_the_labels_view_is_a_brute_force_step_of_each_row():
    sc = make_scenario("mixed", num_obstacles=24)
    env = SwarmVectorEnv(8, sc, 4)
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(rng.integers(0, 16, 8))
    w = env.world
    w.uav_pos_en2[0, 1] = w.uav_pos_en2[0, 0] + [12.0, 0.0]        # two UAVs close: their contacts matter
    a = rng.integers(0, 16, 8)
    a[0], a[1] = 0, 8                                               # UAV 0 flies east, UAV 1 west
    view = env.label_world(a)
    assert isinstance(view, SwarmLabelView)
    got = heading_clear(view, 5)
    assert np.array_equal(got, _brute_force_clear(w, a, 5))
    assert not got[0, 0] and not got[1, 8]                          # flying at each other collides


def test_a_small_layered_rqn_run_in_the_swarm_learns_saves_and_flies(tmp_path):
    from uavnav import api
    from uavnav.agents import load
    from uavnav.eval.swarm import run_swarm_episodes

    cfg = tmp_path / "small.toml"
    cfg.write_text("learning_starts = 32\nbatch_size = 8\nhidden = 16\npacked_hidden = 8\n")
    kw = dict(seed=1, config=str(cfg), num_envs=8, progress=False, uavs=4, share_range=math.inf)
    s = api.train("layered-rqn", "mixed", 6, tmp_path / "run", **kw)
    assert s["episodes"] == 6
    meta = json.loads((tmp_path / "run" / "model" / "meta.json").read_text())
    assert meta["uavs"] == 4 and meta["share_range"] == "inf" and meta["updates"] > 0
    agent = load(tmp_path / "run")
    fresh = __import__("uavnav.agents", fromlist=["make_agent"]).make_agent("layered-rqn", "mixed", str(cfg), seed=1)
    changed = [not np.array_equal(p.detach().numpy(), q.detach().numpy())
               for p, q in zip(agent.nets["avoid"].parameters(), fresh.nets["avoid"].parameters())]
    assert any(changed)
    assert agent.uses_shared and agent.metadata["uavs"] == 4
    eps = run_swarm_episodes(agent, "mixed", 2, share_range=math.inf, episodes=1, seed=7, max_frames_validation=30)
    assert len(eps) == 2
    resumed = api.train("layered-rqn", "mixed", 9, tmp_path / "run", resume=True, **kw)
    full = api.train("layered-rqn", "mixed", 9, tmp_path / "full", **kw)
    assert resumed["episodes"] == full["episodes"] == 9
    rows = [[line.rsplit(",", 1)[0] for line in (tmp_path / d / "metrics.csv").read_text().splitlines()]
            for d in ("run", "full")]
    assert rows[0] == rows[1]                          # the resumed run is the uninterrupted one (clock aside)
    with pytest.raises(ValueError, match="share_range"):
        api.train("layered-rqn", "mixed", 12, tmp_path / "run", resume=True, **dict(kw, share_range=None))


def test_bad_swarm_training_arguments_name_the_flag(tmp_path):
    from uavnav import api

    with pytest.raises(ValueError, match="uavs"):
        api.train("layered-rqn", "mixed", 2, tmp_path / "a", uavs=0, progress=False)
    with pytest.raises(ValueError, match="share-range|share_range"):
        api.train("layered-rqn", "mixed", 2, tmp_path / "b", share_range=50.0, progress=False)
    with pytest.raises(ValueError, match="num_envs"):
        api.train("layered-rqn", "mixed", 2, tmp_path / "c", uavs=3, num_envs=16, progress=False)
    assert not any(tmp_path.iterdir())


def test_the_swarm_experiment_trains_in_the_swarm_and_flies_those_models_sharing(tmp_path):
    from uavnav.experiments import spec
    from uavnav.experiments.jobs import _swarm_keywords, plan

    exp = spec.load("swarm")
    trains, jobs = plan(exp, tmp_path)
    assert [(t["algo"], t["seed"], t["uavs"], t["share_range"]) for t in trains] == \
        [("layered-rqn", s, 4, "inf") for s in (0, 1, 2)]
    assert _swarm_keywords(trains[0]) == {"uavs": 4, "share_range": math.inf}
    mine = {(j["setting"], j["uavs"], j["share_range"]) for j in jobs if j["method"] == "layered-rqn-swarm s0"}
    assert {("mixed", n, r) for n in (2, 4, 8) for r in (None, 200.0, "inf")} <= mine
    assert ("mixed", 1, None) in mine and not any(s != "mixed" for s, _, _ in mine)
    with pytest.raises(ValueError, match="share_range"):
        spec.parse({"name": "swarm", "train": {"algos": ["layered-rqn"], "scenario": "mixed", "share_range": "inf"}})
