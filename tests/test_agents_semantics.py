"""The traps: targets, termination vs truncation, autoreset, hidden states, stored-state replay, memory."""

import numpy as np
import pytest
import torch
from lrqn_configs import TD_MACHINERY
from torch import nn

from uavnav import agents
from uavnav.agents import train
from uavnav.agents.features import EnvSpec
from uavnav.agents.layered_rqn import AVOID

# the baselines see the bearing as the sensor gives it (bearing / pi) here, so that these tests can compare the
# network input with the observation; the cos_sin encoding of our defaults is tested in test_baselines.py
# the baselines on the raw 18 numbers (no front end): the layout these tests index
ANGLE = {"bearing_encoding": "angle", "tracker_input": False, "tracker_veto": False}
SMALL = {"dqn": {"hidden": [32, 32], "frame_stack": 1, "learning_starts": 64, "batch_size": 16, **ANGLE},
         "ddqn": {"hidden": [32, 32], "frame_stack": 1, "learning_starts": 64, "batch_size": 16, **ANGLE},
         "dpqn": {"hidden": [32, 32], "frame_stack": 1, "learning_starts": 64, "batch_size": 16, **ANGLE},
         "drqn": {"hidden": 16, "learning_starts": 64, "batch_size": 4, "seq_len": 8, **ANGLE},
         "layered-rqn": {"hidden": 16, "packed_hidden": 8, "learning_starts": 64, "batch_size": 16}}
# the paper's machinery (Avoid TD updates on its reward, the Packed Network choosing): the tests of those updates,
# and of stored-state replay with a bare acting loop (no look-ahead labels), use it; the rest use our defaults
SMALL_TD = dict(SMALL["layered-rqn"], **TD_MACHINERY)


class Recorder:
    """Wraps a vector env and records what it returned (obs before, true next obs, flags)."""

    def __init__(self, env):
        self.env, self.num_envs, self.log = env, env.num_envs, []
        self.unwrapped = env.unwrapped

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.obs = obs.copy()
        return obs, info

    def step(self, actions):
        obs, r, term, trunc, info = self.env.step(actions)
        true_next = obs.copy()
        if info.get("_final_obs") is not None and np.any(info["_final_obs"]):
            true_next[info["_final_obs"]] = info["final_obs"][info["_final_obs"]]
        self.log.append({"obs": self.obs, "next": true_next, "reset_obs": obs.copy(), "term": term.copy(),
                         "trunc": trunc.copy(), "a": np.asarray(actions).copy()})
        self.obs = obs.copy()
        return obs, r, term, trunc, info


class Table(nn.Module):
    """Q(x) = table[int(x[:, 0])]: a hand-built Q-function."""

    def __init__(self, table):
        super().__init__()
        self.table = torch.as_tensor(table, dtype=torch.float32)

    def forward(self, x):
        return self.table[x[:, 0].long()]


def test_ddqn_target_differs_from_dqn_exactly_where_argmaxes_disagree():
    spec = EnvSpec()
    dqn = agents.make_agent("dqn", spec, {"frame_stack": 1})
    ddqn = agents.make_agent("ddqn", spec, {"frame_stack": 1})
    q_eval = [[1.0, 5.0, 0.0], [3.0, 0.0, 2.0], [0.0, 1.0, 9.0], [4.0, 4.5, 0.0]]
    q_targ = [[2.0, 1.0, 7.0], [3.0, 0.5, 2.0], [0.0, 1.0, 8.0], [6.0, 1.0, 0.0]]
    for a in (dqn, ddqn):
        a.q, a.q_target = Table(q_eval), Table(q_targ)
    x2 = torch.zeros(5, 18)
    x2[:, 0] = torch.tensor([0, 1, 2, 3, 0])
    r = torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0])
    done = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0])
    g = dqn.config.gamma
    y_dqn = dqn.td_target(r, x2, done)
    y_ddqn = ddqn.td_target(r, x2, done)
    # DQN: max of the target; DDQN: the target at the eval argmax (row 0: a*=1, row 3: a*=1)
    np.testing.assert_allclose(y_dqn.numpy(), [1 + g * 7, 1 + g * 3, 1 + g * 8, 1 + g * 6, 1.0], rtol=1e-6)
    np.testing.assert_allclose(y_ddqn.numpy(), [1 + g * 1, 1 + g * 3, 1 + g * 8, 1 + g * 1, 1.0], rtol=1e-6)
    differs = ~np.isclose(y_dqn.numpy(), y_ddqn.numpy())
    np.testing.assert_array_equal(differs, [True, False, False, True, False])
    # DPQN uses the DQN target unless configured double
    dpqn = agents.make_agent("dpqn", spec, {"frame_stack": 1})
    dpqn.q, dpqn.q_target = Table(q_eval), Table(q_targ)
    np.testing.assert_allclose(dpqn.td_target(r, x2, done).numpy(), y_dqn.numpy())


@pytest.mark.parametrize("algo", ["dqn", "layered-rqn"])
def test_replay_gets_true_last_obs_never_the_autoreset_and_bootstraps_only_through_time_limits(algo):
    env = Recorder(train.make_env("convergence", 4, max_frames_training=9))
    agent = agents.make_agent(algo, "convergence", dict(SMALL[algo], buffer_size=4096))
    train.run(agent, episodes=30, env=env, seed=3)
    log = env.log
    frames = sum(len(s["a"]) for s in log)
    assert agent.replay.added == frames and frames <= agent.replay.capacity
    d = agent.replay.get(np.arange(frames))
    obs = np.concatenate([s["obs"] for s in log])
    nxt = np.concatenate([s["next"] for s in log])
    reset_obs = np.concatenate([s["reset_obs"] for s in log])
    term = np.concatenate([s["term"] for s in log])
    trunc = np.concatenate([s["trunc"] for s in log])
    acts = np.concatenate([s["a"] for s in log])
    assert trunc.any() and term.any()
    # convergence never covers the target, so the network input is the observation itself
    # (Layered-RQN appends the readings' change: its first 18 numbers are the observation)
    np.testing.assert_array_equal(d["x"][:, :18], obs)
    np.testing.assert_array_equal(d["x2"][:, :18], nxt)
    np.testing.assert_array_equal(d["a"], acts)
    ended = term | trunc
    assert not np.any(np.all(d["x2"][ended, :18] == reset_obs[ended], axis=1))   # never the next episode's start
    np.testing.assert_array_equal(d["done"], term.astype(np.float32))      # bootstrap through truncation only
    assert np.all(d["done"][trunc] == 0.0)


def test_td_targets_bootstrap_through_truncation_not_termination():
    agent = agents.make_agent("layered-rqn", "convergence", SMALL_TD)
    rng = np.random.default_rng(0)
    n = 6
    d = agent.in_dim
    b = {"x": rng.random((n, d)).astype(np.float32), "x2": rng.random((n, d)).astype(np.float32),
         "done": np.array([1, 0, 1, 0, 0, 1], np.float32)}
    for k, net in agent.nets.items():
        b[f"s_{k}"] = rng.standard_normal((n, 2 * net.layers, net.hidden)).astype(np.float32) * 0.1
    r = rng.standard_normal(n).astype(np.float32)
    net, target = agent.nets["avoid"], agent.targets["avoid"]
    with torch.no_grad():
        _, s_next = net.step(torch.from_numpy(b["x"]), torch.from_numpy(b["s_avoid"]))
        q2 = target.step(torch.from_numpy(b["x2"]), s_next)[0].max(dim=1).values.numpy()
    y = r + agent.config.gamma * (1 - b["done"]) * q2
    np.testing.assert_allclose(y[b["done"] == 1], r[b["done"] == 1])
    assert np.all(np.abs(y - r)[b["done"] == 0] > 0)
    # the agent's own step uses exactly that target: one step with lr 0 leaves weights, returns |y - Q|
    for g in agent.opts["avoid"].param_groups:
        g["lr"] = 0.0
    st = agent.td_step("avoid", b, np.zeros(n, np.int64), r)
    with torch.no_grad():
        q = net.step(torch.from_numpy(b["x"]), torch.from_numpy(b["s_avoid"]))[0][:, 0].numpy()
    assert st["avoid/td_abs"] == pytest.approx(float(np.abs(y - q).mean()), rel=1e-5)


def _drive(agent, env, steps, eps=0.3, seed=0):
    """A bare acting + storing loop that also records the online Q of every transition (Layered-RQN)."""
    obs, _ = env.reset(seed=seed)
    n = env.num_envs
    state = agent.initial_state(n)
    agent.on_reset(obs, np.ones(n, bool))
    online, starts = [], []
    first = np.ones(n, bool)
    for _ in range(steps):
        with torch.no_grad():
            x, _ = agent.preprocess(obs, state)
            qs, _ = agent.q_values(x, state) if hasattr(agent, "q_values") else ({}, None)
            online.append({k: v.clone() for k, v in qs.items()})
            a, new_state, rec = agent.policy_step(obs, state, eps)
        nobs, r, term, trunc, info = env.step(a)
        ended = term | trunc
        true_next = nobs.copy()
        if ended.any():
            true_next[ended] = info["final_obs"][ended]
        agent.observe(rec, a, r, true_next, term, trunc, info, new_state)
        starts.append(first.copy())
        new_state = agent.reset_state(new_state, ended)
        agent.on_reset(nobs, ended)
        first = ended.copy()
        obs, state = nobs, new_state
    return online, np.concatenate(starts)


def test_q_from_a_replayed_stored_state_equals_the_online_q():
    agent = agents.make_agent("layered-rqn", "convergence", dict(SMALL_TD, buffer_size=4096))
    env = train.make_env("convergence", 3, max_frames_training=12)
    online, starts = _drive(agent, env, 40)
    d = agent.replay.get(np.arange(agent.replay.size))
    with torch.no_grad():
        for k, net in agent.nets.items():
            for t, o in enumerate(online):          # as stored (3 slots a step); float round-off may differ
                rows = slice(3 * t, 3 * t + 3)     # with memory alignment, so not bit for bit
                q, _ = net.step(torch.from_numpy(d["x"][rows]), torch.from_numpy(d[f"s_{k}"][rows]))
                torch.testing.assert_close(q, o[k], rtol=1e-6, atol=1e-6, msg=f"{k} {t}")
            q, _ = net.step(torch.from_numpy(d["x"]), torch.from_numpy(d[f"s_{k}"]))   # as a training batch
            torch.testing.assert_close(q, torch.cat([o[k] for o in online]), rtol=1e-6, atol=1e-6)
            # each episode's first transition starts from a zero state, later ones do not
            s = d[f"s_{k}"]
            assert np.all(s[starts] == 0) and np.all(np.abs(s[~starts]).sum(axis=(1, 2)) > 0)
    # the stored choice is the one the packed network (or its coin) made, the action the one flown
    assert set(np.unique(d["choice"])) <= {0, 1}


def _drqn_loop(agent, env, steps, on_end=None):
    obs, _ = env.reset(seed=1)
    n = env.num_envs
    state = agent.initial_state(n)
    online = [[] for _ in range(n)]
    log = []
    for _ in range(steps):
        with torch.no_grad():
            x, _ = agent.preprocess(obs, state)
            q = agent.q.step(torch.from_numpy(x), torch.from_numpy(state["s"]))[0]
            a, new_state, rec = agent.policy_step(obs, state, 0.0)
        for i in range(n):
            online[i].append(q[i])
        nobs, r, term, trunc, info = env.step(a)
        ended = term | trunc
        true_next = nobs.copy()
        if ended.any():
            true_next[ended] = info["final_obs"][ended]
        before = agent.updates
        agent.observe(rec, a, r, true_next, term, trunc, info, new_state)
        if on_end is not None:
            for i in np.flatnonzero(ended):
                on_end(torch.stack(online[i]))
                online[i] = []
        agent.update(ended)
        log.append((bool(ended.any()), agent.updates - before))
        state = agent.reset_state(new_state, ended)
        if ended.any():
            assert np.all(state["s"][ended] == 0) and np.all(state["s"][~ended] == new_state["s"][~ended])
        obs = nobs
    return log


def test_drqn_learns_only_at_episode_ends():
    agent = agents.make_agent("drqn", "convergence", dict(SMALL["drqn"], learning_starts=1, frames_per_update=4))
    log = _drqn_loop(agent, train.make_env("convergence", 2, max_frames_training=7), 21)
    assert all(k == 0 for ended, k in log if not ended)
    assert sum(k for _, k in log) == agent.updates > 0


def test_drqn_unroll_from_zero_state_matches_online_acting():
    agent = agents.make_agent("drqn", "convergence", dict(SMALL["drqn"], learning_starts=10**6))
    episodes = []                      # online Q of each finished episode, in the order replay got them
    _drqn_loop(agent, train.make_env("convergence", 2, max_frames_training=9), 25, episodes.append)
    assert len(episodes) == agent.replay.num_episodes >= 4 and agent.updates == 0
    for q_online, s, ln in zip(episodes, agent.replay.starts, agent.replay.lengths):
        assert ln == len(q_online)
        with torch.no_grad():
            q_unroll = agent.q.unroll(torch.from_numpy(agent.replay.data["x"][s:s + ln])[None])[0]
        torch.testing.assert_close(q_unroll, q_online, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("algo", ["dqn", "drqn", "layered-rqn"])
def test_reset_state_zeroes_exactly_the_masked_envs(algo):
    agent = agents.make_agent(algo, "convergence", SMALL[algo])
    rng = np.random.default_rng(0)
    state = agent.initial_state(4)
    obs = rng.random((4, 18)).astype(np.float32)
    for _ in range(3):
        _, state = agent.act(obs, state)
    fresh = agent.initial_state(4)
    mask = np.array([False, True, False, True])
    out = agent.reset_state(state, mask)
    for k in state:
        np.testing.assert_array_equal(out[k][mask], fresh[k][mask])
        np.testing.assert_array_equal(out[k][~mask], state[k][~mask])
        idle = k == "s_packed" and agent.config.fusion == "verdict"       # the verdict's Packed Network is not flown
        assert np.array_equal(state[k], fresh[k]) if idle else (not np.array_equal(state[k], fresh[k])
                                                                 or k == "fresh")    # something was carried


def test_frame_stack_starts_filled_with_the_first_observation():
    agent = agents.make_agent("dqn", "convergence", {"frame_stack": 3, "hidden": [8], **ANGLE})
    o1 = np.full((2, 18), 0.1, np.float32)
    o2 = np.full((2, 18), 0.2, np.float32)
    _, st = agent.act(o1, agent.initial_state(2))
    np.testing.assert_array_equal(st["stack"], np.float32(0.1))
    _, st = agent.act(o2, st)
    np.testing.assert_allclose(st["stack"][:, :, 0], [[0.1, 0.1, 0.2]] * 2)
    st = agent.reset_state(st, np.array([True, False]))
    _, st = agent.act(o2, st)
    np.testing.assert_allclose(st["stack"][:, :, 0], [[0.2, 0.2, 0.2], [0.1, 0.2, 0.2]])


def test_target_memory_dead_reckons_the_covered_target_to_the_truth():
    env = train.make_env("mixed", 3, cover_target_from=5)
    agent = agents.make_agent("drqn", "mixed", SMALL["drqn"])
    plain = agents.make_agent("drqn", "mixed", dict(SMALL["drqn"], target_memory=False))
    obs, _ = env.reset(seed=4)
    st = agent.initial_state(3)
    alive = np.ones(3, bool)
    diag = env.unwrapped.scenario.diagonal
    for t in range(40):
        x, _ = agent.preprocess(obs, st)
        xp, _ = plain.preprocess(obs, st)
        w = env.unwrapped.world
        delta = w.target_pos_n2 - w.uav_pos_n2
        truth = np.stack([np.hypot(*delta.T) / diag, np.arctan2(delta[:, 1], delta[:, 0]) / np.pi], 1)
        if t >= 5:
            assert np.all(obs[alive, 16] == -1)
            np.testing.assert_array_equal(xp, obs)                     # off: the covered features stay
            np.testing.assert_allclose(x[alive, 16:], truth[alive], atol=3e-5)
        else:
            np.testing.assert_array_equal(x, obs)
        a, st = agent.act(obs, st)
        obs, _, term, trunc, _ = env.step(a)
        alive &= ~(term | trunc)
    assert alive.any()
    # before the target was ever seen, nothing is invented
    x, _ = agent.preprocess(obs, agent.initial_state(3))
    np.testing.assert_array_equal(x, obs)


def test_exploration_coin_is_independent_per_env():
    agent = agents.make_agent("dqn", "convergence", {"hidden": [8], "frame_stack": 1})
    m = agent.explore_mask(20000, 0.3)
    assert 0.28 < m.mean() < 0.32
    obs = np.random.default_rng(0).random((64, 18)).astype(np.float32)
    greedy, _ = agent.act(obs, agent.initial_state(64))
    a, _, _ = agent.policy_step(obs, agent.initial_state(64), 0.5)
    changed = a != greedy
    assert 0 < changed.sum() < 64                 # some envs explored, others did not: one coin each
    lay = agents.make_agent("layered-rqn", "convergence",      # the Packed Network's choice has its own coin
                            dict(SMALL["layered-rqn"], fusion="packed", explore_choice=True))
    with torch.no_grad():
        _, _, rec = lay.policy_step(obs, lay.initial_state(64), 1.0)
    assert 0 < (rec["choice"] == AVOID).sum() < 64


def test_lagging_reward_windows_by_hand():
    """tau = 3: the choice at t is judged over frames t, t+1, t+2 (fewer if the episode ends)."""
    agent = agents.make_agent("layered-rqn", "convergence", dict(SMALL_TD, buffer_size=64,
                                                                 sensor_delta=False))   # 18-number records
    n = 2
    agent.on_reset(np.array([[0.5] * 16 + [100 / agent.spec.diagonal, 0.0]] * n, np.float32), np.ones(n, bool))
    # env 0 approaches 5 m a frame and collides at its 4th frame; env 1 flies away 5 m a frame, time limit at 5
    d0 = [95.0, 90.0, 85.0, 80.0, 75.0]
    d1 = [105.0, 110.0, 115.0, 120.0, 125.0]
    coll0 = [False, False, False, True, False]
    for t in range(5):
        info = {"collision": np.array([coll0[t] and t < 4, False]), "out_of_bounds": np.zeros(n, bool),
                "d_target": np.array([d0[t], d1[t]]), "reward_avoid": np.zeros(n), "reward_acquire": np.zeros(n),
                "d_min": np.full(n, 100.0), "d_obstacle": np.full(n, 100.0),
                "reached": np.zeros(n, dtype=bool)}
        term = np.array([t == 3, False])
        trunc = np.array([False, t == 4])
        rec = {"x": np.zeros((n, 18), np.float32), "choice": np.array([1, 0])}
        rec.update({k: v for k, v in agent.initial_state(n).items() if k.startswith("s_")})
        agent.observe(rec, np.zeros(n, np.int64), np.zeros(n), np.zeros((n, 18), np.float32), term, trunc, info,
                      agent.initial_state(n))
        if term[0]:
            agent.on_reset(np.array([[0.5] * 16 + [50 / agent.spec.diagonal, 0.0]] * n, np.float32), term)
    d = agent.replay.get(np.arange(agent.replay.size))
    r = agent.lag_reward(d["lag_fail"], d["lag_d0"], d["lag_d1"], d["lag_frames"])
    z = agent.config.zeta
    env0 = r[0::2]
    env1 = r[1::2]
    # env 0: the window of frame 0 (frames 0-2) is clean, 15 m in 3 frames of 5 m: full progress; the
    # windows of frames 1, 2, 3 hold the collision at frame 3 (cut there). Frame 4 starts the next
    # episode (50 m -> 75 m: flying away, clipped at -1).
    p = agent.config.failure_punishment
    np.testing.assert_allclose(env0, [z, -p, -p, -p, -z], rtol=1e-5)
    # env 1 flies straight away: progress -1 per frame in every window, windows cut at the episode end
    np.testing.assert_allclose(env1, -z, rtol=1e-5)
    np.testing.assert_array_equal(d["lag_frames"][1::2], [3, 3, 3, 2, 1])
    np.testing.assert_array_equal(d["lag_frames"][0::2][:4], [3, 3, 2, 1])


@pytest.mark.parametrize("bootstrap", [True, False])
def test_avoid_network_bootstraps_through_reaching_the_target_only_when_configured(bootstrap):
    ag = agents.make_agent("layered-rqn", config={**TD_MACHINERY, "learning_starts": 1, "batch_size": 16,
                                                   "buffer_size": 64, "avoid_bootstrap_at_target": bootstrap,
                                                   "avoid_continuing": False, "sensor_delta": False})
    n = 4
    ag._alloc(n)
    x = np.zeros((n, 18), np.float32)
    rec = {"x": x, "choice": np.zeros(n, np.int64), **ag.blank_state(n)}
    info = {"collision": np.array([False, True, False, False]), "out_of_bounds": np.zeros(n, bool),
            "reached": np.array([True, False, False, False]), "d_target": np.full(n, 50.0),
            "reward_avoid": np.zeros(n), "reward_acquire": np.zeros(n), "d_min": np.full(n, 100.0),
            "d_obstacle": np.full(n, 100.0)}
    term = np.array([True, True, False, False])
    for _ in range(8):
        ag.observe(rec, np.zeros(n, np.int64), np.zeros(n), x, term, np.zeros(n, bool), info, ag.initial_state(n))
    seen = []

    def spy(name, b, a, r, gamma=None, done=None, **_):
        seen.append((name, np.asarray(b["done"] if done is None else done), np.asarray(b["reached"]), b["done"]))
        return {}

    ag.td_step = spy
    for _ in range(5):
        ag.update(np.zeros(n, bool))
    differs = False
    for name, used, reached, done in seen:
        expected = done * (1 - reached) if (bootstrap and name == "avoid") else done
        np.testing.assert_array_equal(used, expected)
        differs |= bool((used != done).any())
    assert differs == bootstrap       # a reached transition was sampled and bootstrapped only when asked


def test_dpqn_importance_weights_act_inside_the_huber_loss_it_optimises():
    from uavnav.agents.nets import td_loss

    q = torch.tensor([0.0, 0.0, 0.0], requires_grad=True)
    y = torch.tensor([0.5, 3.0, -2.0])
    w = torch.tensor([1.0, 0.25, 0.0])
    loss, err = td_loss(q, y, 1.0, w)
    loss.backward()
    # Huber(0.5) = 0.125; Huber(3) = 2.5 (linear part); the third has weight 0
    assert loss.item() == pytest.approx((0.125 + 0.25 * 2.5 + 0.0) / 3)
    np.testing.assert_allclose(q.grad.numpy(), -np.array([0.5, 0.25 * 1.0, 0.0]) / 3)   # clipped, weighted
    # the DPQN update hands its IS weights to that loss and its |TD errors| back to the tree
    agent = agents.make_agent("dpqn", "convergence", dict(SMALL["dpqn"], learning_starts=16, batch_size=8))
    seen = {}
    orig = agent.learn_batch

    def spy(b, weights=None):
        seen["w"] = weights
        stats, e = orig(b, weights=weights)
        seen["err"] = e
        return stats, e

    agent.learn_batch = spy      # the spy sees the gradient steps where they run: in this process
    train.run(agent, episodes=2, env=train.make_env("convergence", 4, max_frames_training=10), seed=0,
              learner="inline")
    assert seen["w"] is not None and seen["w"].shape == (8,) and np.all(seen["w"] <= 1.0) and np.all(seen["w"] > 0)
    assert agent.replay.max_priority >= float(np.abs(seen["err"]).max())


def test_sensor_delta_input_is_the_readings_change_zero_at_episode_starts_and_replayed_as_acted():
    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, sensor_delta=True))
    assert all(net.lstm.input_size == 34 for net in agent.nets.values())
    env = train.make_env("convergence", 3, max_frames_training=7)
    log = Recorder(env)
    online, starts = _drive(agent, log, 30)
    d = agent.replay.get(np.arange(agent.replay.size))
    x = d["x"].reshape(30, 3, 34)
    prev = None
    for t, step in enumerate(log.log):
        np.testing.assert_array_equal(x[t, :, :16], step["obs"][:, :16])
        start = starts.reshape(30, 3)[t]
        assert np.all(x[t, start, 16 + 2:] == 0)
        if prev is not None:
            cont = ~start
            np.testing.assert_allclose(x[t, cont, 18:], step["obs"][cont, :16] - prev[cont, :16], atol=1e-6)
        # the stored next input is the next frame's input (the readings' change included)
        np.testing.assert_allclose(d["x2"].reshape(30, 3, 34)[t, :, 18:],
                                   step["next"][:, :16] - step["obs"][:, :16], atol=1e-6)
        prev = step["obs"]
    assert np.abs(x[:, :, 18:]).sum() > 0
    # and Q from the replayed stored state is still the online Q
    with torch.no_grad():
        q, _ = agent.nets["avoid"].step(torch.from_numpy(d["x"]), torch.from_numpy(d["s_avoid"]))
    torch.testing.assert_close(q, torch.cat([o["avoid"] for o in online]), rtol=1e-6, atol=1e-6)


def test_n_step_avoid_returns_match_a_per_env_walk_and_stop_at_episode_ends():
    n, steps, nstep, g = 3, 40, 4, 0.9
    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, avoid_n_step=nstep, avoid_gamma=g))
    env = train.make_env("convergence", n, max_frames_training=6)
    _drive(agent, env, steps)
    d = agent.replay.data
    per_env = [[(float(d["r_avoid"][t * n + i]), bool(d["ended"][t * n + i]), t * n + i) for t in range(steps)]
               for i in range(n)]
    slots = np.array([t * n + i for t in range(steps - nstep + 1) for i in range(n)])
    ret, last, disc = agent.n_step_returns(slots)
    ended_seen = 0
    for j, s in enumerate(slots):
        i, t = s % n, s // n
        want, k, fac = 0.0, 0, 1.0
        while True:
            r, ended, slot = per_env[i][t + k]
            want += fac * r
            fac *= g
            if ended or k == nstep - 1:
                break
            k += 1
        ended_seen += ended and k < nstep - 1
        assert ret[j] == pytest.approx(want, rel=1e-5, abs=1e-6)
        assert disc[j] == pytest.approx(fac, rel=1e-6)
        np.testing.assert_array_equal(last["x"][j], d["x"][slot])
    assert ended_seen > 0                      # some windows were cut by an episode end


def test_n_step_update_bootstraps_from_the_window_end_with_its_discount():
    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, avoid_n_step=3, learning_starts=32))
    env = train.make_env("convergence", 2, max_frames_training=9)
    _drive(agent, env, 40)
    seen = []
    real = agent.td_step

    def spy(name, b, a, r, gamma=None, done=None, last=None, **kw):
        seen.append((name, gamma, last))
        return real(name, b, a, r, gamma, done, last, **kw)

    agent.td_step = spy
    agent.update(np.zeros(2, bool))
    avoid = [s for s in seen if s[0] == "avoid"]
    assert len(avoid) == 1 and avoid[0][2] is not None
    gamma = avoid[0][1]
    g = agent.config.avoid_gamma
    allowed = np.array([g, g ** 2, g ** 3], dtype=np.float32)
    assert np.all(np.isclose(gamma[:, None], allowed[None]).any(axis=1))
    assert np.isclose(gamma, allowed[2]).any()
    assert all(s[2] is None for s in seen if s[0] != "avoid")


def test_obstacle_only_avoid_reward_is_the_scenario_formula_on_the_nearest_obstacle():
    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, avoid_proximity="obstacles"))
    env = train.make_env("convergence", 4, max_frames_training=30)
    obs, _ = env.reset(seed=3)
    scen = env.unwrapped.scenario
    rng = np.random.default_rng(0)
    differs = 0
    for _ in range(60):
        obs, r, term, trunc, info = env.step(rng.integers(0, 16, 4))
        info_now = info
        want = (-scen.alpha * (1 - np.minimum(info_now["d_obstacle"] / scen.sensor_range, 1)) ** scen.beta
                - scen.collision_penalty * info_now["collisions_in_frame"]
                - scen.boundary_penalty * info_now["out_of_bounds"])
        np.testing.assert_allclose(agent.avoid_reward(info_now), want, atol=1e-9)
        differs += int(np.sum(np.abs(want - info_now["reward_avoid"]) > 1e-6))   # walls near: they differ
    assert differs > 0


@pytest.mark.parametrize("delta", [False, True])
def test_heading_head_scores_a_rotated_frame_at_the_rotated_heading(delta):
    from uavnav.agents.nets import HeadingLSTMQ

    torch.manual_seed(0)
    n_in = 34 if delta else 18
    net = HeadingLSTMQ(n_in, 8, 1, 16)
    with torch.no_grad():
        net.head.weight.zero_()        # the LSTM's share is not rotation-symmetric: switch it off
    rng = np.random.default_rng(1)
    x = rng.random((5, n_in)).astype(np.float32)
    x[:, 17] = rng.uniform(-1, 1, 5)
    x[0, 16], x[0, 17] = -1.0, 0.0      # a covered target
    s = net.zero_state(5)
    q = net.step(torch.from_numpy(x), s)[0]
    for k in (1, 5, 11):
        xr = x.copy()
        xr[:, :16] = np.roll(x[:, :16], k, axis=1)
        if delta:
            xr[:, 18:] = np.roll(x[:, 18:], k, axis=1)
        seen = x[:, 16] >= 0
        xr[seen, 17] = ((x[seen, 17] * np.pi + 2 * np.pi * k / 16 + np.pi) % (2 * np.pi) - np.pi) / np.pi
        qr = net.step(torch.from_numpy(xr), s)[0]
        torch.testing.assert_close(qr, torch.roll(q, k, dims=1), rtol=1e-5, atol=1e-5)
    # with the LSTM's share on, Q still depends on it (the head is not only the local view)
    with torch.no_grad():
        net.head.weight.normal_()
    q_on = net.step(torch.from_numpy(x), s)[0]
    assert not torch.allclose(q_on, q)


def test_prioritized_avoid_batches_weight_the_loss_and_write_back_avoid_td_errors_only():
    import copy

    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, learning_starts=32, avoid_prioritized=True))
    env = train.make_env("convergence", 2, max_frames_training=9)
    _drive(agent, env, 40)
    before = {k: copy.deepcopy(agent.nets[k]) for k in ("avoid",)}
    tgt = copy.deepcopy(agent.targets["avoid"])
    prio_before = agent.replay.tree.get(np.arange(agent.replay.size)).copy()
    plan = agent.plan_update(np.zeros(2, bool))
    (avoid,) = [s for s in plan if s.args["name"] == "avoid"]
    assert all(s.slots is None and s.args.get("weights") is None for s in plan if s is not avoid)  # acquire: uniform
    w, slots = avoid.args["weights"], avoid.slots.copy()
    b, a, r, done = (avoid.args[k] for k in ("b", "a", "r", "done"))
    agent.finish_update(plan, agent.run_update(plan))
    assert w is not None and np.all((w > 0) & (w <= 1))
    # the new priorities are (|y - Q| + eps)^alpha of the pre-update networks, on the sampled slots only
    with torch.no_grad():
        q_all, s2 = before["avoid"].step(torch.from_numpy(b["x"]), torch.from_numpy(b["s_avoid"]))
        q = q_all.gather(1, torch.from_numpy(a)[:, None])[:, 0].numpy()
        q2 = tgt.step(torch.from_numpy(b["x2"]), s2)[0].max(dim=1).values.numpy()
    y = r + agent.config.avoid_gamma * (1 - done) * q2
    want = (np.abs(y - q) + 1e-3) ** 0.6
    after = agent.replay.tree.get(np.arange(agent.replay.size))
    last_write = {int(s): k for k, s in enumerate(slots)}          # a slot drawn twice keeps its last value
    idx = np.array(sorted(last_write))
    np.testing.assert_allclose(after[idx], want[[last_write[i] for i in idx]], rtol=1e-4, atol=1e-6)
    untouched = np.setdiff1d(np.arange(agent.replay.size), idx)
    np.testing.assert_array_equal(after[untouched], prio_before[untouched])


def test_unroll_sequences_follow_one_env_and_stop_after_an_episode_end():
    n, steps, L = 3, 30, 5
    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, avoid_unroll=L))
    _drive(agent, train.make_env("convergence", n, max_frames_training=6), steps)
    ended = agent.replay.data["ended"]
    starts = np.arange(steps * n)
    slots, valid = agent.sequence_slots(starts, L)
    cut = 0
    for s, row, ok in zip(starts, slots, valid):
        want, t, alive = [], s, True
        for k in range(L):
            alive = alive and t < steps * n
            want.append(alive)
            if alive:
                assert row[k] == t                     # the same env, k frames on
                if ended[t]:
                    alive = False
            t += n
        np.testing.assert_array_equal(ok, want)
        cut += int(not all(want))
    assert cut > 0 and valid[:, 0].all()


def test_a_one_frame_unroll_is_the_one_step_stored_state_update():
    import copy

    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, avoid_unroll=1, avoid_sequences=16))
    _drive(agent, train.make_env("convergence", 2, max_frames_training=9), 40)
    other = copy.deepcopy(agent)
    before = copy.deepcopy(agent.nets["avoid"])
    starts = np.arange(3, 80, 5)[:16]
    agent.replay.sample_uniform = lambda k, rng, exclude_newest=0: starts
    agent.unroll_step()
    b = other.replay.get(starts)
    other.td_step("avoid", b, b["a"], b["r_avoid"], other.config.avoid_gamma, done=other.avoid_done(b))
    for p, q in zip(agent.nets["avoid"].parameters(), other.nets["avoid"].parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert any(not torch.equal(p, q) for p, q in zip(agent.nets["avoid"].parameters(), before.parameters()))


@pytest.mark.parametrize("g", [0.0, 0.5])
def test_acquire_updates_discount_by_acquire_gamma(g):
    """The Acquire Network's TD target is r + acquire_gamma * max Q_target(x', s'); the others keep theirs."""
    agent = agents.make_agent("layered-rqn", "convergence",
                              dict(SMALL_TD, buffer_size=4096, learning_starts=32, acquire_gamma=g))
    _drive(agent, train.make_env("convergence", 2, max_frames_training=9), 40)
    seen = {}
    real = agent.td_step

    def spy(name, b, a, r, gamma=None, done=None, last=None, weights=None, slots=None):
        seen[name] = gamma
        return real(name, b, a, r, gamma, done, last, weights=weights, slots=slots)

    agent.td_step = spy
    agent.update(np.zeros(2, bool))
    assert seen["acquire"] == g
    assert seen["avoid"] == agent.config.avoid_gamma


def test_soft_update_moves_the_target_the_configured_fraction_toward_the_eval_network():
    from uavnav.agents.nets import MLPQ, soft_update

    torch.manual_seed(0)
    target, source = MLPQ(3, (4,), 2), MLPQ(3, (4,), 2)
    want = [0.95 * t.detach() + 0.05 * s.detach() for t, s in zip(target.parameters(), source.parameters())]
    soft_update(target, source, 0.95)
    for t, w in zip(target.parameters(), want):
        torch.testing.assert_close(t.detach(), w)
    assert all(not torch.equal(t, s) for t, s in zip(target.parameters(), source.parameters()))
