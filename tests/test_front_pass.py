"""Agent.front_pass: the track front end's pass over a frame, reused between observe and the next policy_step.

The reuse is an exact cache: training with it gives bit-for-bit the weights of training without it, and a batch
where any row's observation or tracks changed (an env reset, an ended env's final observation) is computed again.
"""

import numpy as np
import pytest
import torch

from uavnav import agents
from uavnav.agents.base import Agent
from uavnav.envs.vector import AirspaceVectorEnv
from uavnav.sim.world import NUM_HEADINGS

TINY = {"dqn": {"hidden": [16], "learning_starts": 40, "batch_size": 8, "buffer_size": 400, "torch_threads": 1},
        "layered-rqn": {"hidden": 12, "packed_hidden": 8, "learning_starts": 100, "batch_size": 16,
                        "buffer_size": 600, "torch_threads": 1}}


@pytest.mark.parametrize("algo", ["dqn", "layered-rqn"])
def test_training_with_the_reused_pass_is_bit_identical(algo, monkeypatch):
    weights, passes = {}, {}
    real = Agent.front_pass
    for reuse in (False, True):
        monkeypatch.setattr(Agent, "reuse_front_pass", reuse)
        calls = []

        def counting(self, front, obs, state, _real=real, _calls=calls):
            before = self._front_cache
            out = _real(self, front, obs, state)
            _calls.append(before is not None)
            return out

        monkeypatch.setattr(Agent, "front_pass", counting)
        agent = agents.make_agent(algo, "mixed", TINY[algo], seed=2)
        agent.learn(6, num_envs=3)
        assert agent.updates > 0, "no gradient step: the comparison would not cover learning"
        weights[reuse] = {f"{n}.{k}": v.detach().clone() for n, net in agent.networks().items()
                          for k, v in net.state_dict().items()}
        passes[reuse] = calls
    assert any(passes[True]) and not any(passes[False])         # the cache was there to be used, or not
    assert weights[False].keys() == weights[True].keys()
    for k in weights[False]:
        assert torch.equal(weights[False][k], weights[True][k]), k


def _tracked_agent():
    agent = agents.make_agent("dqn", "mixed", TINY["dqn"])
    env = AirspaceVectorEnv(3, scenario="mixed", mode="validation")
    obs, _ = env.reset(seed=1)
    state = agent.initial_state(3)
    for _ in range(6):                                           # a few frames, so that there are tracks
        with torch.inference_mode():
            a, state, _ = agent.policy_step(obs, state, 0.0)
        obs, *_ = env.step(a)
    env.close()
    return agent, obs, state


def test_the_same_frame_is_taken_from_the_cache_once():
    agent, obs, state = _tracked_agent()
    front = agent.front_end()
    agent.next_input(obs, state)                                # observe's pass, kept
    kept = agent._front_cache["mid"]
    clear, mid = agent.front_pass(front, obs, state)
    assert mid is kept and agent._front_cache is None            # reused, and used once
    want, want_mid = front.observe(obs, state)
    np.testing.assert_array_equal(clear, want)
    np.testing.assert_array_equal(mid.rows, want_mid.rows)


def test_changed_rows_are_computed_again():
    agent, obs, state = _tracked_agent()
    front = agent.front_end()
    tracked = np.flatnonzero((state["trk_misses"] >= 0).any(axis=1))
    assert len(tracked), "no env has tracks: the test would be vacuous"
    reset, other = int(tracked[0]), int((tracked[0] + 1) % 3)
    agent.next_input(obs, state)                                # observe's pass, kept
    kept = agent._front_cache["clear"].copy()
    state2 = agent.reset_state(state, np.arange(3) == reset)    # that env starts again, same observation
    obs2 = obs.copy()
    obs2[other, :4] *= 0.5                                       # another sees something else
    clear, mid = agent.front_pass(front, obs2, state2)
    want, want_mid = front.observe(obs2, state2)
    assert not np.array_equal(kept[reset], want[reset])          # reusing the kept row would be wrong
    np.testing.assert_array_equal(clear, want)
    assert clear.shape == (3, NUM_HEADINGS)
    assert agent._front_cache is None                            # used once
    np.testing.assert_array_equal(mid.rows, want_mid.rows)       # and the tracks after the frame agree too
    np.testing.assert_array_equal(mid.origin, want_mid.origin)
