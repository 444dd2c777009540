"""Layered-RQN's Avoid Network options: history input, dense look-ahead labels, the track teacher, the safe rule,
and the fusion by the Avoid Network's verdict."""

import numpy as np
import pytest
import torch
from track_reference import ReferenceTracker

from uavnav import agents
from uavnav.agents import train
from uavnav.agents.config import from_mapping
from uavnav.agents.layered_rqn import ACQUIRE, AVOID, LayeredRQNAgent
from uavnav.sim.lookahead import heading_clear
from uavnav.sim.world import NUM_HEADINGS

SMALL = {"hidden": 16, "packed_hidden": 8, "learning_starts": 64, "batch_size": 16, "buffer_size": 4096}


def _drive(agent, env, steps, eps=0.3, seed=0, label=False):
    """Act, label (optionally), store; like train.run's loop without the bookkeeping."""
    obs, _ = env.reset(seed=seed)
    n = env.num_envs
    state = agent.initial_state(n)
    agent.on_reset(obs, np.ones(n, bool))
    log = []
    for _ in range(steps):
        with torch.no_grad():
            a, new_state, rec = agent.policy_step(obs, state, eps)
        if label:
            agent.label(rec, obs, a, env)
        nobs, r, term, trunc, info = env.step(a)
        ended = term | trunc
        true_next = nobs.copy()
        if ended.any():
            true_next[ended] = info["final_obs"][ended]
        agent.observe(rec, a, r, true_next, term, trunc, info, new_state)
        log.append({"obs": obs, "a": a, "ended": ended, "rec": rec})
        new_state = agent.reset_state(new_state, ended)
        agent.on_reset(nobs, ended)
        obs, state = nobs, new_state
    return log


def test_heading_clear_matches_stepping_each_heading_by_hand():
    env = train.make_env("mixed", 4)
    env.reset(seed=3)
    world = env.unwrapped.world
    for _ in range(5):
        world.step(np.zeros(4, dtype=np.int64) + 2)
    labels = heading_clear(world, 4)
    for i in range(4):
        for k in range(NUM_HEADINGS):
            w = world.select(i)
            safe = True
            for _ in range(4):
                ev = w.step(np.array([k]))
                if ev.collisions[0] > 0 or ev.out_of_bounds[0]:
                    safe = False
                    break
                if ev.reached[0]:
                    break
            assert labels[i, k] == safe, (i, k)
    assert world.frame_n.min() == 5           # the worlds themselves did not move


def test_heading_clear_sees_a_head_on_obstacle():
    env = train.make_env("convergence", 1)
    env.reset(seed=0)
    w = env.unwrapped.world
    w.uav_pos_n2[0] = [250.0, 250.0]
    w.target_pos_n2[0] = [250.0, 450.0]
    w.obs_pos_nm2[0, :] = [480.0, 20.0]                # everything far away ...
    w.obs_pos_nm2[0, 0] = [280.0, 250.0]              # ... but one obstacle 30 m east, coming west at 15 m/frame
    w.obs_heading_nm[0, :] = -np.pi / 2
    w.obs_heading_nm[0, 0] = np.pi
    w.drift_ntm[:] = 0.0
    lab = heading_clear(w, 2)[0]
    assert not lab[0]                                  # east: closing 20 m/frame, contact within 2 frames
    assert lab[8] and lab[4] and lab[12]               # west (closing 10 m/frame), north, south: clear


def test_history_input_holds_the_past_readings_and_flown_headings():
    agent = agents.make_agent("layered-rqn", "convergence", dict(SMALL, sensor_delta=True, history=2,
                                                                 tracker_input=False, tracker_veto=False))
    assert agent.in_dim == 34 + 2 * (16 + 16)
    env = train.make_env("convergence", 3, max_frames_training=6)
    log = _drive(agent, env, 25, label=True)
    x = agent.replay.get(np.arange(agent.replay.size))["x"].reshape(25, 3, -1)
    for t in range(25):
        for i in range(3):
            # frames back to this env's episode start
            back = 0
            while back < t and not log[t - back - 1]["ended"][i]:
                back += 1
            for k in (1, 2):
                past = x[t, i, 34 + 16 * (k - 1):34 + 16 * k]
                act = x[t, i, 66 + 16 * (k - 1):66 + 16 * k]
                if k <= back:
                    np.testing.assert_array_equal(past, log[t - k]["obs"][i, :16])
                    assert act.sum() == 1 and act[log[t - k]["a"][i]] == 1
                else:                          # before the episode: its first frame stands in, no heading
                    np.testing.assert_array_equal(past, log[t - back]["obs"][i, :16])
                    assert act.sum() == 0


def test_heading_head_with_history_scores_a_rotated_frame_at_the_rotated_heading():
    from uavnav.agents.nets import HeadingLSTMQ

    torch.manual_seed(0)
    n_in = 34 + 2 * 32
    net = HeadingLSTMQ(n_in, 8, 1, 16, history=2)
    with torch.no_grad():
        net.head.weight.zero_()
    rng = np.random.default_rng(1)
    x = rng.random((4, n_in)).astype(np.float32)
    x[:, 17] = rng.uniform(-1, 1, 4)
    q = net.step(torch.from_numpy(x), net.zero_state(4))[0]
    for k in (3, 9):
        xr = x.copy()
        for lo in (0, 18, 34, 50, 66, 82):
            xr[:, lo:lo + 16] = np.roll(x[:, lo:lo + 16], k, axis=1)
        xr[:, 17] = ((x[:, 17] * np.pi + 2 * np.pi * k / 16 + np.pi) % (2 * np.pi) - np.pi) / np.pi
        qr = net.step(torch.from_numpy(xr), net.zero_state(4))[0]
        torch.testing.assert_close(qr, torch.roll(q, k, dims=1), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="history=2"):
        HeadingLSTMQ(34, 8, 1, 16, history=2)


def test_safe_heading_is_the_nearest_safe_one_else_the_least_unsafe():
    s = -np.ones((3, 16))
    s[0, [3, 9]] = 1.0            # wanted 5: heading 3 is 2 steps away, 9 is 4
    s[1, 15] = 0.2                # wanted 1: 15 is 2 steps away across 0
    s[2] = -np.linspace(1, 2, 16)  # nothing safe: the least unsafe (heading 0)
    np.testing.assert_array_equal(LayeredRQNAgent.safe_heading(s, np.array([5, 1, 7])), [3, 15, 0])


def test_safe_heading_ranks_the_unsafe_exactly_in_float32():
    # nothing safe: the safest is heading 2 even though 1e6 - s rounds -0.115 and -0.102 to one float32 value
    s = np.full((1, 16), -0.5, dtype=np.float32)
    s[0, 1], s[0, 2] = -0.115, -0.102
    assert np.float32(1e6) - s[0, 1] == np.float32(1e6) - s[0, 2]
    assert LayeredRQNAgent.safe_heading(s, np.array([9]))[0] == 2


@pytest.mark.parametrize("critic", ["truth", "track"])
def test_dense_labels_are_stored_with_their_frame(critic):
    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic=critic, history=1))
    env = train.make_env("mixed", 3, max_frames_training=12)
    teacher = ReferenceTracker()               # the brute-force definition of the track front end (mixed's geometry)
    obs, _ = env.reset(seed=5)
    n = 3
    state = agent.initial_state(n)
    agent.on_reset(obs, np.ones(n, bool))
    tstate = teacher.initial_state(n)
    for _ in range(30):
        with torch.no_grad():
            a, new_state, rec = agent.policy_step(obs, state, 0.3)
        if critic == "truth":
            want = heading_clear(env.unwrapped.world, agent.config.safety_horizon).astype(np.float32)
        else:
            want = np.clip(teacher.clearances(obs, tstate), -20, 20) / 20
            tstate = teacher.advance(obs, tstate, a)
        agent.label(rec, obs, a, env)
        np.testing.assert_allclose(rec["y_avoid"], want, rtol=1e-6, atol=1e-9)
        nobs, r, term, trunc, info = env.step(a)
        ended = term | trunc
        true_next = nobs.copy()
        if ended.any():
            true_next[ended] = info["final_obs"][ended]
        agent.observe(rec, a, r, true_next, term, trunc, info, new_state)
        state = agent.reset_state(new_state, ended)
        agent.on_reset(nobs, ended)
        tstate = teacher.reset_state(tstate, ended)
        obs = nobs
    assert (agent.replay.get(np.arange(agent.replay.size))["y_avoid"] <= 0).any()
    stats = agent.update(np.zeros(n, bool))
    assert stats is not None and "avoid/loss" in stats and "avoid/unsafe_recall" in stats


def test_the_truth_critic_learns_to_flag_a_dangerous_heading():
    """A tiny known problem: heading k is unsafe exactly when its sector reads under 0.3 (an echo ahead).

    After training on random frames, fresh frames are classified (safe: Q_v > 0) almost without error."""
    agent = agents.make_agent("layered-rqn", "convergence", dict(SMALL, avoid_critic="truth", lr_avoid=3e-3,
                                                                 safety_unsafe_weight=1.0))
    rng = np.random.default_rng(0)

    def batch(b):
        x = rng.random((b, agent.in_dim)).astype(np.float32)
        return x, (x[:, :16] >= 0.3).astype(np.float32)

    s = agent.nets["avoid"].zero_state(128).numpy()
    for _ in range(500):
        x, y = batch(128)
        agent.safety_step({"x": x, "s_avoid": s, "y_avoid": y})
    x, y = batch(128)
    with torch.no_grad():
        out = agent.nets["avoid"].step(torch.from_numpy(x), torch.from_numpy(s))[0].numpy()
    assert ((out > 0) == (y > 0.5)).mean() > 0.95


def test_options_that_would_be_ignored_are_errors():
    with pytest.raises(ValueError, match="avoid_critic"):
        from_mapping("layered-rqn", {"avoid_critic": "oracle"})
    for key, v in (("avoid_n_step", 3), ("avoid_prioritized", True)):
        with pytest.raises(ValueError, match=key):
            from_mapping("layered-rqn", {"avoid_critic": "truth", key: v})
    with pytest.raises(ValueError, match="history"):
        from_mapping("layered-rqn", {"history": -1})


@pytest.mark.parametrize("critic", ["truth", "track"])
def test_resume_with_a_dense_critic_is_identical_episode_for_episode(critic, tmp_path):
    """The track teacher's tracks travel in the checkpoint: a cut and resumed run equals an uncut one."""
    from pathlib import Path

    from safetensors.numpy import load_file

    kw = dict(algo="layered-rqn", scenario="mixed", episodes=10, seed=2, num_envs=3, checkpoint_every=4,
              config=dict(SMALL, avoid_critic=critic, history=2))
    env_kw = {"max_frames_training": 30}
    full = train.run(out=tmp_path / "full", env=train.make_env("mixed", 3, **env_kw), **kw)
    part = train.run(out=tmp_path / "cut", env=train.make_env("mixed", 3, **env_kw),
                     stop=lambda p: p["env_steps"] >= 100, **kw)
    assert part["interrupted"] and 0 < part["episodes"] < 10
    rest = train.run(out=tmp_path / "cut", resume=True, env=train.make_env("mixed", 3, **env_kw), **kw)
    assert rest["episodes"] == full["episodes"] == 10

    def rows(p):
        lines = Path(p).read_text().splitlines()
        w = lines[0].split(",").index("wall_time")
        return [",".join(x for i, x in enumerate(line.split(",")) if i != w) for line in lines[1:]]

    assert rows(tmp_path / "full" / "metrics.csv") == rows(tmp_path / "cut" / "metrics.csv")
    wa = load_file(str(tmp_path / "full" / "model" / "weights.safetensors"))
    wb = load_file(str(tmp_path / "cut" / "model" / "weights.safetensors"))
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)


def test_a_dense_critic_with_history_exports_and_matches_the_agent(tmp_path):
    pytest.importorskip("onnx")
    from uavnav.deploy.export import export_onnx

    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic="truth", history=1))
    agent.save(tmp_path / "m", weights_only=True)
    res = export_onnx(tmp_path / "m", tmp_path / "m.onnx")      # raises if the graph differs from the agent
    assert res["check"]["max_abs_q_diff"] <= 1e-4 and (tmp_path / "m.onnx").is_file()


def test_a_one_frame_safety_unroll_is_the_one_step_safety_update():
    import copy

    base = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic="truth", avoid_unroll=1,
                                                          avoid_sequences=16))
    _drive(base, train.make_env("mixed", 3, max_frames_training=20), 30, label=True)
    a, b = copy.deepcopy(base), copy.deepcopy(base)
    slots = a.replay.sample_uniform(16, copy.deepcopy(a.rng))   # the starts b's unroll will draw
    a.safety_step(a.replay.get(slots))
    b.safety_unroll_step()
    for (k, pa), pb in zip(a.nets["avoid"].state_dict().items(), b.nets["avoid"].state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=1e-6, atol=1e-7, msg=k)
    # and a longer unroll differs (gradients through time)
    c = copy.deepcopy(base)
    c.config = from_mapping("layered-rqn", dict(SMALL, avoid_critic="truth", avoid_unroll=4, avoid_sequences=16))
    c.safety_unroll_step()
    assert not all(torch.equal(x, y) for x, y in zip(c.nets["avoid"].state_dict().values(),
                                                     b.nets["avoid"].state_dict().values()))


def test_tracker_front_end_input_is_tracks_clearances_and_replays_as_acted():
    """With tracker_input the last 16 inputs are track's clearances of the frame (scaled), the front end's
    tracks travel in the acting state (reset per env), and the stored next input is the next frame's input."""
    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic="truth", tracker_input=True))
    env = train.make_env("mixed", 3, max_frames_training=15)
    teacher = ReferenceTracker()               # the brute-force definition of the track front end (mixed's geometry)
    obs, _ = env.reset(seed=8)
    state = agent.initial_state(3)
    agent.on_reset(obs, np.ones(3, bool))
    tstate = teacher.initial_state(3)
    xs, x2s = [], []
    for _ in range(40):
        with torch.no_grad():
            a, new_state, rec = agent.policy_step(obs, state, 0.3)
        want = np.clip(teacher.clearances(obs, tstate), -20, 20) / 20
        np.testing.assert_allclose(rec["x"][:, -16:], want, rtol=1e-6, atol=1e-7)
        tstate = teacher.advance(obs, tstate, a)
        nobs, r, term, trunc, info = env.step(a)
        ended = term | trunc
        true_next = nobs.copy()
        if ended.any():
            true_next[ended] = info["final_obs"][ended]
        xs.append(rec["x"])
        x2s.append(agent.next_input(true_next, new_state))
        state = agent.reset_state(new_state, ended)
        tstate = teacher.reset_state(tstate, ended)
        agent.on_reset(nobs, ended)
        obs = nobs
        x2s[-1] = (x2s[-1], ended)
    for t in range(39):
        x2, ended = x2s[t]
        cont = ~ended
        np.testing.assert_allclose(x2[cont], xs[t + 1][cont], rtol=1e-6)


def test_packed_sees_the_avoid_verdict_on_the_acquire_heading_and_replays_it():
    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic="truth", fusion="packed",
                                                           packed_sees_avoid=True))
    assert agent.nets["packed"].lstm.input_size == agent.in_dim + 2
    env = train.make_env("mixed", 3, max_frames_training=15)
    obs, _ = env.reset(seed=2)
    state = agent.initial_state(3)
    agent.on_reset(obs, np.ones(3, bool))
    with torch.no_grad():
        x, _ = agent.preprocess(obs, state)
        qs, _ = agent.q_values(x, state)
        a, new_state, rec = agent.policy_step(obs, state, 0.0)
    acq = qs["acquire"].argmax(dim=1).numpy()
    verdict = np.tanh(qs["avoid"].numpy()[np.arange(3), acq])
    np.testing.assert_allclose(rec["x_packed"][:, -2], verdict, rtol=1e-6)
    np.testing.assert_allclose(rec["x_packed"][:, -1], np.tanh(qs["avoid"].numpy().max(axis=1)), rtol=1e-6)
    log = _drive(agent, env, 30, label=True)
    d = agent.replay.get(np.arange(agent.replay.size))
    with torch.no_grad():
        q_rep, _ = agent.nets["packed"].step(torch.from_numpy(d["x_packed"]), torch.from_numpy(d["s_packed"]))
    assert q_rep.shape == (90, 2) and len(log) == 30
    assert agent.update(np.zeros(3, bool)) is not None          # the packed TD step runs on x_packed
    with pytest.raises(ValueError, match="packed_gamma"):
        from_mapping("layered-rqn", {"fusion": "packed", "packed_sees_avoid": True, "packed_gamma": 0.5})


def _split_verdicts(agent, obs, state):
    """Shift the Avoid Network's output (its head's last bias, shared by all headings) so that the Acquire
    Network's heading is unsafe in about half of these frames: an untrained Avoid Network finds all safe."""
    with torch.no_grad():
        x, _ = agent.preprocess(obs, state)
        qs, _ = agent.q_values(x, state)
        at = qs["avoid"].gather(1, qs["acquire"].argmax(dim=1, keepdim=True))[:, 0].numpy()
        agent.nets["avoid"].head_out.bias -= float(np.median(at))


def test_verdict_fusion_flies_the_acquire_heading_unless_the_avoid_network_finds_it_unsafe():
    # the Avoid Network's verdict alone (the tracker's veto on it is off)
    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic="truth", fusion="verdict",
                                                           tracker_veto=False))
    n = 16
    env = train.make_env("mixed", n, max_frames_training=20)
    obs, _ = env.reset(seed=6)
    state = agent.initial_state(n)
    agent.on_reset(obs, np.ones(n, bool))
    _split_verdicts(agent, obs, state)
    chosen, turned = {ACQUIRE: 0, AVOID: 0}, 0
    for _ in range(15):
        with torch.no_grad():
            x, _ = agent.preprocess(obs, state)
            qs, _ = agent.q_values(x, state)
            a, new_state, rec = agent.policy_step(obs, state, 0.0)
            _, _, rec_explore = agent.policy_step(obs, state, 1.0)
        q_avoid, acquire = qs["avoid"].numpy(), qs["acquire"].argmax(dim=1).numpy()
        safe = q_avoid[np.arange(n), acquire] > 0.0          # the Avoid Network's verdict on Acquire's heading
        np.testing.assert_array_equal(rec["choice"], np.where(safe, ACQUIRE, AVOID))
        np.testing.assert_array_equal(a[safe], acquire[safe])
        np.testing.assert_array_equal(a[~safe], LayeredRQNAgent.safe_heading(q_avoid, acquire)[~safe])
        np.testing.assert_array_equal(rec_explore["choice"], rec["choice"])     # no coin on the verdict
        chosen[ACQUIRE] += int(safe.sum())
        chosen[AVOID] += int((~safe).sum())
        turned += int((a[~safe] != acquire[~safe]).sum())
        obs, _, term, trunc, _ = env.step(a)
        ended = term | trunc
        state = agent.reset_state(new_state, ended)
        agent.on_reset(obs, ended)
    assert chosen[ACQUIRE] > 0 and chosen[AVOID] > 0 and turned > 0      # both branches, and headings that differ


@pytest.mark.parametrize("fusion", ["verdict", "packed"])
def test_the_packed_network_is_trained_only_when_it_chooses(fusion):
    import copy

    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, avoid_critic="truth", fusion=fusion))
    _drive(agent, train.make_env("mixed", 3, max_frames_training=20), 30, label=True)
    before = {k: copy.deepcopy(net.state_dict()) for k, net in agent.nets.items()}
    stats = agent.update(np.zeros(3, bool))
    assert stats is not None and agent.updates == 1
    changed = {k: any(not torch.equal(v, agent.nets[k].state_dict()[name]) for name, v in before[k].items())
               for k in before}
    assert changed == {"avoid": True, "acquire": True, "packed": fusion == "packed"}
    assert any(k.startswith("packed/") for k in stats) == (fusion == "packed")


def test_fusion_is_checked_and_the_options_it_would_ignore_are_errors():
    with pytest.raises(ValueError, match="'fusion' must be one of packed, verdict"):
        from_mapping("layered-rqn", {"fusion": "bogus"})
    no_veto = {"tracker_veto": False}          # (the tracker's veto, on by default, needs a dense critic too)
    with pytest.raises(ValueError, match="'fusion'.*avoid_critic"):     # the verdict needs a dense critic
        from_mapping("layered-rqn", {**no_veto, "fusion": "verdict", "avoid_critic": "td"})
    assert from_mapping("layered-rqn", {**no_veto, "fusion": "packed", "avoid_critic": "td"}).avoid_critic == "td"
    for key in ("packed_sees_avoid", "explore_choice"):      # options of the Packed Network's choice
        with pytest.raises(ValueError, match=key):
            from_mapping("layered-rqn", {"fusion": "verdict", key: True})
        assert getattr(from_mapping("layered-rqn", {"fusion": "packed", key: True}), key) is True


def test_boxed_weight_weights_the_frames_the_front_end_finds_boxed_in():
    agent = agents.make_agent("layered-rqn", "mixed", dict(SMALL, boxed_weight=4.0))
    x = np.zeros((3, agent.in_dim), dtype=np.float32)
    x[0, -16:] = -0.2                    # boxed in: no heading clear
    x[1, -16:] = -0.2
    x[1, -3] = 0.5                       # one heading clear
    x[2, -16:] = 0.0                     # a clearance of exactly 0 is not clear either
    b = {"x": x, "s_avoid": agent.initial_state(3)["s_avoid"], "y_avoid": np.ones((3, 16), dtype=np.float32)}
    seen = {}
    agent.safety_loss_step = lambda out, y, rows=None: seen.setdefault("rows", rows)
    agent.safety_step(b)
    np.testing.assert_array_equal(seen["rows"].numpy()[:, 0], [4.0, 1.0, 4.0])


def test_boxed_weight_needs_the_front_end_and_the_truth_critic():
    with pytest.raises(ValueError, match="boxed_weight"):
        agents.make_agent("layered-rqn", "mixed", dict(SMALL, boxed_weight=4.0, avoid_critic="track"))
