"""Non-learning planners: the Policy protocol, no ground truth where promised, and their strength."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uavnav  # noqa: F401
from uavnav.eval import run_episodes, summarize
from uavnav.planners import PLANNERS, make_planner
from uavnav.planners.apf import APFPlanner
from uavnav.planners.greedy import GreedyPlanner
from uavnav.planners.oracle import OraclePlanner
from uavnav.planners.vo import VOPlanner
from uavnav.sim.world import NUM_HEADINGS


def _vec(n=4, scenario="mixed", mode="validation", seed=7, **overrides):
    env = gym.make_vec("uavnav/Airspace-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       scenario=scenario, mode=mode, **overrides)
    obs, _ = env.reset(seed=seed)
    return env, obs


def test_registry_and_unknown_name():
    assert PLANNERS == ("greedy", "apf", "track", "track-shared", "vo", "oracle")
    with pytest.raises(ValueError, match="greedy, apf, track, track-shared, vo, oracle"):
        make_planner("astar", "mixed")
    with pytest.raises(ValueError, match="scenario"):
        make_planner("greedy", "nowhere")


@pytest.mark.parametrize("name", PLANNERS)
def test_protocol_and_action_range(name):
    p = make_planner(name, "mixed", **({"horizon": 4, "beam": 4} if name == "oracle" else {}))
    assert p.name == name
    assert p.uses_ground_truth == (name in ("vo", "oracle"))
    env, obs = _vec()
    state = p.reset_state(p.initial_state(4), np.ones(4, dtype=bool))
    for t in range(12):
        a, state = p.act(obs, state, explore=False, world=env.unwrapped.world)
        a = np.asarray(a)
        assert a.shape == (4,) and a.dtype.kind in "iu"
        assert ((a >= 0) & (a < NUM_HEADINGS)).all()
        obs, *_ = env.step(a)
        if t == 5:                           # a mid-episode reset of one env is accepted
            state = p.reset_state(state, np.array([True, False, False, False]))


@pytest.mark.parametrize("name", ["greedy", "apf"])
def test_sensor_only_planners_ignore_the_world(name):
    p = make_planner(name, "mixed")
    env, obs = _vec(n=6, seed=11)
    s_with = p.reset_state(p.initial_state(6), np.ones(6, dtype=bool))
    s_without = p.reset_state(p.initial_state(6), np.ones(6, dtype=bool))
    for _ in range(130):                     # past frame 100: the target is covered (dead reckoning)
        a1, s_with = p.act(obs, s_with, world=env.unwrapped.world)
        a2, s_without = p.act(obs, s_without, world=None)
        np.testing.assert_array_equal(a1, a2)
        np.testing.assert_array_equal(s_with, s_without)
        obs, *_ = env.step(a1)


@pytest.mark.parametrize("cls", [VOPlanner, OraclePlanner])
def test_ground_truth_planners_need_the_world(cls):
    p = cls()
    with pytest.raises(ValueError, match="world"):
        p.act(np.zeros((1, 18), dtype=np.float32), p.initial_state(1), world=None)


def test_bad_knobs_raise():
    with pytest.raises(ValueError, match="horizon"):
        OraclePlanner(horizon=0)
    with pytest.raises(ValueError, match="beam"):
        OraclePlanner(beam=1.5)
    with pytest.raises(ValueError, match="d0"):
        APFPlanner(d0=2.0)
    with pytest.raises(ValueError, match="margin"):
        VOPlanner(margin=-1.0)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.01, 1.0), st.floats(-1.0, 1.0), st.floats(0.3, 1.0))
def test_apf_without_close_echoes_is_greedy(d, b, reading):
    """With every echo beyond the influence distance the field is the attraction alone."""
    apf, greedy = APFPlanner(d0=25.0), GreedyPlanner()
    obs = np.full((1, 18), max(reading, 0.26), dtype=np.float32)
    obs[0, 16], obs[0, 17] = d, b
    a1, _ = apf.act(obs, apf.initial_state(1))
    a2, _ = greedy.act(obs, greedy.initial_state(1))
    assert a1[0] == a2[0]


def test_apf_turns_away_from_a_close_echo():
    apf = APFPlanner()
    obs = np.ones((1, 18), dtype=np.float32)
    obs[0, 16], obs[0, 17] = 0.5, 0.0        # target straight along +x (heading 0)
    obs[0, 0] = 0.05                         # something 5 m ahead
    a, _ = apf.act(obs, apf.initial_state(1))
    assert a[0] != 0


def test_vo_velocity_estimate_is_a_frame_difference():
    p = VOPlanner()
    env, obs = _vec(n=2, seed=3)
    w = env.unwrapped.world
    state = p.reset_state(p.initial_state(2), np.ones(2, dtype=bool))
    a, state = p.act(obs, state, world=w)
    assert state.has_prev.all()
    q0 = w.obs_pos_nm2.copy()
    np.testing.assert_array_equal(state.prev_pos, q0)
    obs, *_ = env.step(a)
    state = p.reset_state(state, np.array([True, False]))
    assert not state.has_prev[0] and state.has_prev[1] and state.last[0] == -1


def test_oracle_reads_the_exact_future():
    env, obs = _vec(n=3, seed=21)
    w = env.unwrapped.world
    o = OraclePlanner(horizon=6)
    before = w.obs_pos_nm2.copy()
    fut = o.future_obstacles(w, np.array([0, 2]))
    np.testing.assert_array_equal(w.obs_pos_nm2, before)      # the real world is untouched
    for t in range(1, 7):
        obs, *_ = env.step(np.array([3, 8, 12]))
        np.testing.assert_array_equal(fut[:, t], w.obs_pos_nm2[[0, 2]])


def test_oracle_plans_only_active_rows():
    env, obs = _vec(n=3, seed=5)
    o = OraclePlanner(horizon=4, beam=4)
    a, _ = o.act(obs, None, world=env.unwrapped.world, active=np.array([False, True, False]))
    assert a[0] == 0 and a[2] == 0


def test_oracle_is_perfect_and_beats_greedy_on_mixed():
    oracle = summarize(run_episodes(make_planner("oracle", "mixed"), "mixed", episodes=8, seed=3))
    greedy = summarize(run_episodes(make_planner("greedy", "mixed"), "mixed", episodes=8, seed=3))
    assert oracle["success_rate"] == 1.0 and oracle["collisions_total"] == 0
    assert greedy["success_rate"] < oracle["success_rate"]


def test_vo_beats_greedy_and_apf_on_mixed():
    sr = {n: summarize(run_episodes(make_planner(n, "mixed"), "mixed", episodes=60, seed=4))["success_rate"]
          for n in ("greedy", "apf", "vo")}
    assert sr["vo"] > sr["greedy"] + 0.2
    assert sr["vo"] > sr["apf"]
    assert sr["vo"] >= 0.85
