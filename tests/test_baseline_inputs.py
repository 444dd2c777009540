"""The baselines' optional inputs (agents/extras.py): ``sensor_delta`` and ``tracker_input`` against
references computed outside the agent (the front end against its brute-force definition,
tests/track_reference.py), per-env state reset, and a save/load round trip."""

import numpy as np
import pytest
import torch
from track_reference import ReferenceTracker

from uavnav import agents
from uavnav.envs.vector import AirspaceVectorEnv
from uavnav.sim.world import NUM_HEADINGS

ALGOS = ("dqn", "drqn")


def _frames(n_envs=3, frames=25, seed=4):
    """Observations and random headings of a short roll-out on `mixed` (per frame: obs (N, 18), actions (N,))."""
    env = AirspaceVectorEnv(n_envs, scenario="mixed", mode="validation")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(frames):
        a = rng.integers(0, NUM_HEADINGS, size=n_envs)
        out.append((obs.copy(), a))
        obs, *_ = env.step(a)
    env.close()
    return out


def _step(agent, obs, state):
    """One greedy policy step as the training loop takes it (no autograd)."""
    with torch.inference_mode():
        return agent.policy_step(obs, state, 0.0)


@pytest.mark.parametrize("algo", ALGOS)
def test_sensor_delta_is_the_readings_change(algo):
    plain = {"tracker_input": False, "tracker_veto": False, "torch_threads": 1}
    base = agents.make_agent(algo, "mixed", plain)
    agent = agents.make_agent(algo, "mixed", dict(plain, sensor_delta=True))
    frames = _frames()
    state = agent.initial_state(3)
    prev = None
    for obs, _ in frames:
        x, _ = agent.preprocess(obs, state)
        x0, _ = base.preprocess(obs, base.initial_state(3))
        w = x0.shape[1]
        assert x.shape[1] == w + 16
        want = np.zeros((3, 16), np.float32) if prev is None else obs[:, :16] - prev[:, :16]
        np.testing.assert_allclose(x[:, w:], want, atol=1e-6)
        _, state, _ = _step(agent, obs, state)
        prev = obs


@pytest.mark.parametrize("algo", ALGOS)
def test_tracker_input_is_the_front_ends_clearance(algo):
    agent = agents.make_agent(algo, "mixed", {"tracker_input": True, "tracker_clip": 20.0, "torch_threads": 1})
    spec = agent.spec
    ref = ReferenceTracker(diagonal=spec.diagonal, uav_speed=spec.uav_speed, size=spec.diagonal / np.sqrt(2.0),
                       sensor_range=spec.sensor_range)
    frames = _frames()
    state, rs = agent.initial_state(3), ref.initial_state(3)
    seen_blocked = False
    for obs, _ in frames:
        x, _ = agent.preprocess(obs, state)
        clear = ref.clearances(obs, rs)
        want = np.clip(clear, -20.0, 20.0) / 20.0
        np.testing.assert_allclose(x[:, -NUM_HEADINGS:], want, atol=1e-6)
        seen_blocked |= bool((want < 1.0).any())
        a, state, _ = _step(agent, obs, state)
        rs = ref.advance(obs, rs, a)                       # the reference flies the agent's headings
    assert seen_blocked                                    # the roll-out met obstacles: the check is not vacuous


@pytest.mark.parametrize("algo", ALGOS)
def test_reset_state_blanks_the_tracks_of_that_env_only(algo):
    agent = agents.make_agent(algo, "mixed", {"tracker_input": True, "sensor_delta": True, "torch_threads": 1})
    state = agent.initial_state(3)
    for obs, _ in _frames(frames=6):
        _, state, _ = _step(agent, obs, state)
    assert (state["trk_misses"] >= 0).any(axis=1).all()            # every env tracks something by now
    reset = agent.reset_state(state, np.array([False, True, False]))
    blank = agent.initial_state(3)
    for k in ("trk_misses", "trk_pos", "prev_range"):
        np.testing.assert_array_equal(reset[k][1], blank[k][1])
        np.testing.assert_array_equal(reset[k][[0, 2]], state[k][[0, 2]])


@pytest.mark.parametrize("algo", ALGOS)
def test_extra_inputs_round_trip_through_save_and_load(algo, tmp_path):
    agent = agents.make_agent(algo, "mixed", {"tracker_input": True, "sensor_delta": True, "torch_threads": 1})
    agent.save(tmp_path / "m", weights_only=True)
    back = agents.load(tmp_path / "m")
    assert back.config.tracker_input and back.config.sensor_delta
    s1, s2 = agent.initial_state(3), back.initial_state(3)
    for obs, _ in _frames(frames=10):
        a1, s1 = agent.act(obs, s1)
        a2, s2 = back.act(obs, s2)
        np.testing.assert_array_equal(a1, a2)


def test_bad_tracker_fields_are_errors_naming_them():
    with pytest.raises(ValueError, match="tracker_clip"):
        agents.make_agent("dqn", "mixed", {"tracker_clip": 0.0})
    with pytest.raises(ValueError, match="tracker_tracks"):
        agents.make_agent("drqn", "mixed", {"tracker_tracks": 0})


def test_veto_picks_the_best_clear_heading_else_the_least_blocked():
    agent = agents.make_agent("dqn", "mixed", {"tracker_input": True, "tracker_veto": True, "torch_threads": 1})
    q = np.tile(np.arange(16, dtype=np.float32), (3, 1))            # Q prefers heading 15
    x = np.zeros((3, 20 + 16), np.float32)
    x[:, -16:] = 1.0
    x[1, -16:][[15, 14]] = -0.5                                     # 15 and 14 blocked: 13 is the best clear one
    x[2, -16:] = -0.9
    x[2, -16 + 4] = -0.1                                            # none clear: 4 is the least blocked
    np.testing.assert_array_equal(agent.greedy_heading(q, x), [15, 13, 4])
    plain = agents.make_agent("dqn", "mixed", {"tracker_input": True, "tracker_veto": False, "torch_threads": 1})
    np.testing.assert_array_equal(plain.greedy_heading(q, x), [15, 15, 15])
    with pytest.raises(ValueError, match="tracker_veto.*tracker_input"):
        agents.make_agent("drqn", "mixed", {"tracker_veto": True, "tracker_input": False})
