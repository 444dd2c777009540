"""Real learning: every algorithm finds the known optimal policy of the hazard corridor in seconds.

The task (``tests/toy.py``): east to the target 4 cells away, but in a random cell a hazard
waits and flying east there collides; waiting one frame lets it pass. Optimal: 5 frames, no
collision. Small networks and a faster schedule than the paper's (the task is tiny); everything else,
the training loop included, is what ``uavnav train`` runs.
"""

import numpy as np
import pytest
import torch
import toy
from lrqn_configs import TD_MACHINERY

from uavnav import agents
from uavnav.agents import train
from uavnav.agents.layered_rqn import ACQUIRE, AVOID

FAST = dict(learning_starts=200, eps_start=0.5, eps_decay=0.005, eps_final=0.05, buffer_size=5000)
# the toy's reward_avoid is its own term and its last two numbers are no target distance and bearing: the
# baselines learn from the toy's reward and numbers as they are
# (and without the track front end: the toy's 18 numbers are no sensor ring a tracker could read)
TOY = dict(proximity="sensors", bearing_encoding="angle", tracker_input=False, tracker_veto=False)
CONFIGS = {
    "dqn": dict(FAST, **TOY, hidden=[64, 64], batch_size=32),
    "ddqn": dict(FAST, **TOY, hidden=[64, 64], batch_size=32),
    "dpqn": dict(FAST, **TOY, hidden=[64, 64], batch_size=32),
    "drqn": dict(FAST, **TOY, hidden=48, batch_size=16, seq_len=12, frames_per_update=2),
    # the toy's reward_avoid is its own term (no obstacle distances to rebuild it from), and its 18 numbers
    # are no sensor ring (a rolled view of them means nothing): the heading-shared head is off. The paper's
    # machinery: the Avoid Network learns by TD on that reward and the Packed Network chooses (the toy has no
    # simulator to look ahead in and no sensor ring to track)
    "layered-rqn": dict(FAST, **TD_MACHINERY, hidden=48, packed_hidden=32, batch_size=32, lr_packed=1e-3,
                        avoid_proximity="sensors", heading_head=False),
}
EPISODES = {"dqn": 600, "ddqn": 600, "dpqn": 600, "drqn": 500, "layered-rqn": 500}


def _train(algo, seed=0):
    agent = agents.make_agent(algo, toy.SPEC, CONFIGS[algo], seed=seed)
    summary = train.run(agent, episodes=EPISODES[algo], env=toy.HazardCorridor(4), seed=seed, scenario="toy")
    return agent, summary


@pytest.mark.parametrize("algo", ["dqn", "ddqn", "dpqn", "drqn"])
def test_baseline_learns_the_optimal_policy(algo):
    agent, summary = _train(algo)
    early = np.mean([r["success"] for r in summary["rows"][:20]])   # before learning starts
    res = toy.greedy_rollout(agent, episodes=30)
    assert res == {"success": 1.0, "collisions": 0, "frames": float(toy.OPTIMAL_FRAMES)}, res
    assert early < 0.5                                   # it was not solved by luck from the start
    assert agent.updates > 100


def _inspect(agent):
    """Fly the optimal path with the agent's own states; what each network wants at each frame."""
    env = toy.HazardCorridor(30)
    obs, _ = env.reset(seed=7)
    state = agent.initial_state(30)
    seen = []
    for _ in range(toy.OPTIMAL_FRAMES):
        hazard = obs[:, 0] < 0.5
        with torch.no_grad():
            x, _ = agent.preprocess(obs, state)
            qs, _ = agent.q_values(x, state)
        seen.append({"hazard": hazard, "avoid": qs["avoid"].argmax(1).numpy(),
                     "acquire": qs["acquire"].argmax(1).numpy(), "choice": qs["packed"].argmax(1).numpy()})
        _, state = agent.act(obs, state)
        optimal = np.where(hazard, 8, 0)           # wait (any heading but east) at the hazard, else east
        state["memory"] = np.full((30, 2), np.nan)
        obs, *_ = env.step(optimal)
    return {k: np.concatenate([s[k] for s in seen]) for k in seen[0]}


def test_layered_rqn_learns_sub_networks_and_the_packed_choice():
    agent, summary = _train("layered-rqn")
    res = toy.greedy_rollout(agent, episodes=30)
    assert res == {"success": 1.0, "collisions": 0, "frames": float(toy.OPTIMAL_FRAMES)}, res
    s = _inspect(agent)
    hz = s["hazard"]
    assert hz.any() and (~hz).any()
    assert np.all(s["avoid"][hz] != 0)              # the Avoid Network never flies into the hazard
    assert np.all(s["acquire"][~hz] == 0)           # the Acquire Network flies at the target,
    assert np.all(s["acquire"][hz] == 0)            # hazard or not: alone it would collide
    assert np.all(s["choice"][hz] == AVOID)         # the Packed Network hands the hazard to Avoid ...
    assert np.all(s["choice"][~hz] == ACQUIRE)      # ... and open corridor to Acquire
    late = summary["rows"][-100:]
    assert np.mean([r["chose_avoid"] for r in late]) > 0.05
