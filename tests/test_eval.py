"""Evaluation: the runner (seeds, batching, records), the indicators, the intervals, the CLI."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from lrqn_configs import TD_MACHINERY

import uavnav  # noqa: F401
from uavnav.cli import main
from uavnav.eval import EVAL_SEED_BASE, SUMMARY_KEYS, eval_seed, run_episodes, summarize
from uavnav.eval.runner import fly_rendered, rendered_env
from uavnav.eval.stats import bootstrap_mean_ci, mean_t_interval, t_quantile95, wilson_interval
from uavnav.planners import make_planner

STRIP = ("trajectory", "actions", "target_pos", "snapshots")


def _plain(eps):
    return [{k: v for k, v in e.items() if k not in STRIP} for e in eps]


# ------------------------------------------------------------------ runner
def test_same_seed_same_results_and_batching_does_not_matter():
    vo = make_planner("vo", "mixed")
    ref = run_episodes(vo, "mixed", episodes=6, seed=2)
    assert _plain(run_episodes(vo, "mixed", episodes=6, seed=2)) == _plain(ref)
    for b in (1, 4):
        assert _plain(run_episodes(vo, "mixed", episodes=6, seed=2, num_envs=b)) == _plain(ref)
    assert [e["episode"] for e in ref] == list(range(6))
    other = run_episodes(vo, "mixed", episodes=6, seed=3)
    assert [e["seed"] for e in other] != [e["seed"] for e in ref]


def test_evaluation_seeds_are_not_training_seeds():
    assert eval_seed(0, 0) == EVAL_SEED_BASE == 1_000_000
    assert eval_seed(3, 7) == 1_030_007
    seeds = {eval_seed(s, k) for s in range(3) for k in range(10_000)}
    assert len(seeds) == 30_000 and min(seeds) >= EVAL_SEED_BASE
    eps = run_episodes(make_planner("greedy", "fast"), "fast", episodes=3, seed=0)
    assert [e["seed"] for e in eps] == [1_000_000, 1_000_001, 1_000_002]
    with pytest.raises(ValueError, match="episodes"):
        run_episodes(make_planner("greedy", "fast"), "fast", episodes=10_001, seed=0)


def test_episode_matches_a_single_env_with_the_same_seed():
    g = make_planner("greedy", "mixed")
    ep = run_episodes(g, "mixed", episodes=3, seed=5, record=True)[2]
    env = gym.make("uavnav/Airspace-v0", scenario="mixed", mode="validation")
    obs, _ = env.reset(seed=eval_seed(5, 2))
    state = g.reset_state(g.initial_state(1), np.ones(1, dtype=bool))
    actions = []
    while True:
        a, state = g.act(obs[None, :], state)
        actions.append(int(a[0]))
        obs, _, term, trunc, info = env.step(int(a[0]))
        if term or trunc:
            break
    m = info["episode_metrics"]
    for k in ("collisions", "path_length", "mutations", "reached", "success", "frames"):
        assert ep[k] == m[k], k
    np.testing.assert_array_equal(ep["actions"], actions)


def test_records_trajectories_and_snapshots():
    eps = run_episodes(make_planner("apf", "fast"), "fast", episodes=2, seed=1, record=True, snapshots=True,
                       obstacle_speed=40.0)
    for e in eps:
        traj = e["trajectory"]
        assert traj.shape == (e["frames"] + 1, 2) and e["actions"].shape == (e["frames"],)
        np.testing.assert_allclose(np.hypot(*np.diff(traj, axis=0).T), 5.0)
        assert math.isclose(e["path_length"], 5.0 * e["frames"])
        assert len(e["snapshots"]) == e["frames"] + 1
        np.testing.assert_array_equal(e["snapshots"][-1]["uav_pos"], traj[-1])
        assert e["snapshots"][0]["obstacle_vel"].shape == (12, 2)
        if e["reached"]:
            assert np.hypot(*(traj[-1] - e["target_pos"])) < 10.0


def test_runner_rejects_bad_input():
    g = make_planner("greedy", "mixed")
    with pytest.raises(ValueError, match="mode"):
        run_episodes(g, "mixed", mode="testing", episodes=1)
    with pytest.raises(ValueError, match="episodes"):
        run_episodes(g, "mixed", episodes=0)
    with pytest.raises(ValueError, match="num_envs"):
        run_episodes(g, "mixed", episodes=2, num_envs=0)
    with pytest.raises(ValueError, match="warp"):
        run_episodes(g, "mixed", episodes=1, warp=3)


def test_training_mode_ends_on_collision_and_explicit_seeds():
    eps = run_episodes(make_planner("greedy", "fast"), "fast", mode="training", seeds=[10, 11, 12, 13, 14, 15])
    assert [e["seed"] for e in eps] == [10, 11, 12, 13, 14, 15]
    for e in eps:
        assert e["collisions"] <= 1 and e["frames"] <= 100


# ------------------------------------------------------------- indicators
def _ep(success, collisions, pl, mutations=0, timeout=False):
    return {"episode": 0, "seed": 0, "success": success, "reached": success or collisions > 0,
            "collisions": collisions, "path_length": pl, "mutations": mutations, "frames": int(pl / 5),
            "timeout": timeout, "out_of_bounds": False}


def test_summary_indicators():
    eps = [_ep(True, 0, 100.0, 1), _ep(False, 2, 300.0, 3), _ep(True, 0, 200.0, 2), _ep(False, 0, 5000.0, 0, True)]
    s = summarize(eps)
    for k in SUMMARY_KEYS:
        assert k in s
    assert s["episodes"] == 4 and s["success_rate"] == 0.5 and s["collisions_total"] == 2
    assert s["collisions_mean"] == 0.5 and s["mutations_mean"] == 1.5 and s["timeouts"] == 1
    assert s["path_length_mean"] == 150.0              # successful episodes only
    lo, hi = s["success_rate_ci"]
    assert lo < 0.5 < hi
    none = summarize([_ep(False, 1, 50.0)])
    assert none["path_length_mean"] is None and none["path_length_mean_ci"] == [None, None]
    json.dumps(none, allow_nan=False)
    with pytest.raises(ValueError):
        summarize([])


def test_wilson_interval_by_hand():
    # 8 of 10, z = 1.96, z^2 = 3.8416: centre = (0.8 + 3.8416/20) / (1 + 3.8416/10) = 0.99208/1.38416
    # = 0.716738, half = 1.96/1.38416 * sqrt(0.8*0.2/10 + 3.8416/400) = 1.416021 * 0.160012 = 0.226581
    # -> [0.490157, 0.943319] (the textbook Wilson interval of 8/10: 0.490 to 0.943)
    lo, hi = wilson_interval(8, 10, z=1.96)
    assert lo == pytest.approx(0.490157, abs=1e-6) and hi == pytest.approx(0.943319, abs=1e-6)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    assert 0.0 < wilson_interval(0, 20)[1] < 0.2
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


def test_bootstrap_is_seeded_and_covers_the_mean():
    rng = np.random.default_rng(123)
    hits = 0
    trials = 200
    for i in range(trials):
        x = rng.exponential(1.0, size=60)
        lo, hi = bootstrap_mean_ci(x, resamples=400, seed=i)
        hits += lo <= 1.0 <= hi
    assert 0.88 <= hits / trials <= 0.99
    x = rng.normal(size=30)
    assert bootstrap_mean_ci(x, seed=4) == bootstrap_mean_ci(x, seed=4)
    assert bootstrap_mean_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert all(math.isnan(v) for v in bootstrap_mean_ci([]))


def test_t_interval_over_seeds_by_hand():
    # 3 seeds: mean 2, sample sd 1, t(0.975, 2 df) = 4.303: half width 4.303 / sqrt(3) = 2.484339
    m, lo, hi = mean_t_interval(np.array([[1.0, 10.0], [2.0, 10.0], [3.0, 10.0]]))
    np.testing.assert_allclose(m, [2.0, 10.0])
    np.testing.assert_allclose(lo, [2.0 - 4.303 / math.sqrt(3), 10.0])
    np.testing.assert_allclose(hi, [2.0 + 4.303 / math.sqrt(3), 10.0])
    one = np.array([[5.0, 6.0]])
    assert all(np.array_equal(v, one[0]) for v in mean_t_interval(one))      # one seed: no interval
    assert [t_quantile95(df) for df in (1, 2, 3, 4)] == [12.706, 4.303, 3.182, 2.776]


def _t_cdf(q: float, df: int) -> float:
    """Student's t CDF at q > 0 by Simpson's rule over the density (the brute-force reference)."""
    x = np.linspace(0.0, q, 20001)
    logc = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    f = np.exp(logc - (df + 1) / 2 * np.log1p(x * x / df))
    h = x[1] - x[0]
    return 0.5 + h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())


@pytest.mark.parametrize("df", [1, 2, 3, 5, 9, 17, 30, 31, 45, 80, 500])
def test_t_quantile_against_the_integrated_density(df):
    # the table's 3 decimals and the expansion beyond 30 both put the CDF within 1e-4 of 0.975
    assert abs(_t_cdf(t_quantile95(df), df) - 0.975) < 1e-4


def test_t_quantile_falls_towards_the_normal_quantile():
    q = [t_quantile95(df) for df in range(1, 400)]
    assert all(a > b for a, b in zip(q, q[1:]))
    assert q[-1] - 1.959963984540054 < 0.006
    with pytest.raises(ValueError, match="df"):
        t_quantile95(0)


def test_a_rendered_episode_is_the_runners_episode():
    g = make_planner("greedy", "mixed")
    ep = run_episodes(g, "mixed", episodes=2, seed=5, record=True)[1]
    env = rendered_env("mixed", "validation")
    flown = list(fly_rendered(env, g, eval_seed(5, 1)))
    assert len(flown) == ep["frames"] + 1 and flown[0].info == {}
    assert flown[0].image.ndim == 3 and flown[0].image.dtype == np.uint8
    assert not any(f.terminated or f.truncated for f in flown[:-1])
    m = flown[-1].info["episode_metrics"]
    for k in ("collisions", "path_length", "mutations", "reached", "success", "frames"):
        assert ep[k] == m[k], k

    late = list(fly_rendered(rendered_env("mixed", "validation"), g, eval_seed(5, 1), draw_from=len(flown) - 3))
    assert [f.image is None for f in late] == [True] * (len(flown) - 3) + [False] * 3
    for a, b in zip(flown[-3:], late[-3:]):
        assert np.array_equal(a.image, b.image)         # the same frames, drawn or not before


def test_a_gif_keeps_every_frame_and_its_colours(tmp_path):
    import imageio.v2 as imageio

    from uavnav.sim.render import save_animation

    g = make_planner("greedy", "mixed")
    frames = [f.image for f in fly_rendered(rendered_env("mixed", "validation"), g, eval_seed(5, 1))][:40]
    back = imageio.mimread(save_animation(frames, tmp_path / "a.gif", fps=10))
    assert len(back) == len(frames)
    for a, b in zip(frames[::13], back[::13]):
        err = np.abs(a.astype(int) - np.asarray(b)[..., :3].astype(int))
        assert np.mean(err) < 2.0 and np.quantile(err, 0.999) < 40     # one shared palette, no dithering noise
    with pytest.raises(ValueError, match="frame"):
        save_animation([], tmp_path / "b.gif")


def _decoded(path):
    from PIL import Image

    im, frames, durations = Image.open(path), [], []
    for k in range(im.n_frames):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB")))
        durations.append(im.info["duration"])
    return frames, durations


def test_a_gif_of_few_colours_gives_back_its_frames_exactly(tmp_path):
    """Each frame stores only its changes (unchanged pixels transparent): decoded, every frame is the one drawn,
    and a frame equal to the one before lengthens it instead."""
    from uavnav.sim.render import save_animation

    rng = np.random.default_rng(3)
    colours = rng.integers(0, 256, (6, 3), dtype=np.uint8)
    frames = [colours[rng.integers(0, 6, (24, 32))] for _ in range(5)]
    frames.insert(2, frames[1].copy())
    frames[4][5:9, 7:20] = colours[0]                 # a small change: only its box is written
    from PIL import Image

    path = save_animation(frames, tmp_path / "a.gif", fps=10)
    assert Image.open(path).info.get("transparency") is not None
    back, durations = _decoded(path)
    assert len(back) == len(frames) - 1 and sum(durations) == 100 * len(frames) and durations[1] == 200
    for a, b in zip([f for k, f in enumerate(frames) if k != 2], back):
        assert np.array_equal(a, b)


def test_a_gif_keeps_each_frames_changes_over_a_transparent_index():
    from uavnav.sim.render import delta_frames, unused_index

    assert unused_index([np.ones(256, int), np.ones(256, int)]) is None        # every index drawn: none is free
    counts = np.ones(256, int)
    counts[[7, 40]] = 0
    assert unused_index([counts, counts]) == 7
    a = np.array([[1, 2], [3, 4]], np.uint8)
    b = np.array([[1, 9], [3, 4]], np.uint8)
    kept, ms = delta_frames(np.stack([a, a, b, b]), 7, 50)
    assert ms == [100, 100] and len(kept) == 2 and np.array_equal(kept[0], a)
    assert np.array_equal(kept[1], np.array([[7, 9], [7, 7]], np.uint8))    # only the changed pixel kept
    whole, ms = delta_frames(np.stack([a, a, b]), None, 50)
    assert ms == [50] * 3 and all(np.array_equal(x, y) for x, y in zip(whole, [a, a, b]))


def test_the_headings_an_evaluation_keeps_fly_its_episodes_again():
    from uavnav.eval.policy import Recorded

    apf = make_planner("apf", "mixed")
    eps = run_episodes(apf, "mixed", mode="validation", episodes=3, seed=2, actions=True, num_obstacles=12)
    for e in eps:
        assert e["actions"].shape == (e["frames"],)
        env = rendered_env("mixed", "validation", num_obstacles=12)
        flown = list(fly_rendered(env, Recorded(e["actions"]), e["seed"], draw_from=10**9))
        assert len(flown) == e["frames"] + 1 and (flown[-1].terminated or flown[-1].truncated)
        m = flown[-1].info["episode_metrics"]
        for k in ("collisions", "mutations", "reached", "success", "frames", "path_length"):
            assert m[k] == e[k], k
    with pytest.raises(ValueError, match="recorded episode has 2 headings"):
        Recorded([3, 4]).act(None, 2)


# -------------------------------------------------------------------- CLI
def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_cli_json_keys_and_overrides(capsys, tmp_path):
    out = tmp_path / "eps.csv"
    rc = main(["evaluate", "--policy", "greedy", "--scenario", "fast", "--obstacles", "5", "--speed", "40",
               "--episodes", "7", "--seed", "2", "--csv", str(out), "--json"])
    assert rc == 0
    d = _last_json(capsys)
    for k in SUMMARY_KEYS + ("success_rate_ci", "collisions_mean_ci", "mutations_mean_ci", "path_length_mean_ci",
                             "policy", "scenario", "seed"):
        assert k in d, k
    assert d["episodes"] == 7 and d["policy"] == "greedy" and d["scenario"] == "fast" and d["seed"] == 2
    assert d["num_obstacles"] == 5 and d["obstacle_speeds"] == [40.0] and d["mode"] == "validation"
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 7 and int(rows[0]["seed"]) == eval_seed(2, 0)
    assert sum(r["success"] == "True" for r in rows) == round(d["success_rate"] * 7)


def test_cli_table(capsys):
    assert main(["evaluate", "--policy", "apf", "--scenario", "mixed", "--episodes", "3", "--seed", "0"]) == 0
    text = capsys.readouterr().out
    assert "SR (success rate)" in text and "apf on mixed" in text


@pytest.mark.parametrize("argv, message", [
    (["--policy", "astar", "--scenario", "mixed"], "greedy, apf, track, track-shared, vo, oracle"),
    (["--scenario", "mixed"], "exactly one of --model"),
    (["--policy", "greedy", "--model", ".", "--scenario", "mixed"], "exactly one of --model"),
    (["--policy", "greedy", "--scenario", "mixd"], "scenario"),
    (["--policy", "greedy", "--scenario", "mixed", "--mode", "test"], "mode"),
    (["--model", "/nonexistent/model", "--scenario", "mixed"], "not a directory"),
])
def test_cli_bad_input(capsys, argv, message):
    rc = main(["evaluate", *argv, "--episodes", "2", "--seed", "0", "--json"])
    assert rc == 2
    assert message in capsys.readouterr().err


def test_cli_argparse_rejects_bad_numbers():
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--policy", "greedy", "--scenario", "mixed", "--episodes", "0", "--seed", "0"])
    assert e.value.code == 2


class _StandIn:
    """A tiny stand-in for a trained agent: greedy behind the Policy protocol, with metadata."""

    uses_ground_truth = False

    def __init__(self):
        self._g = make_planner("greedy", "mixed")
        self.name = "stand-in"
        self.metadata = {"algo": "dqn", "scenario": "fast", "seed": 0, "episodes": 10}

    def initial_state(self, n):
        return self._g.initial_state(n)

    def reset_state(self, state, mask):
        return self._g.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None):
        return self._g.act(obs, state)


def test_cli_model_via_agents_load(capsys, tmp_path, monkeypatch):
    import uavnav.agents as agents

    seen = []
    monkeypatch.setattr(agents, "load", lambda d: seen.append(d) or _StandIn(), raising=False)
    rc = main(["evaluate", "--model", str(tmp_path), "--scenario", "mixed", "--episodes", "4", "--seed", "1",
               "--json"])
    assert rc == 0 and seen == [str(tmp_path)]
    d = _last_json(capsys)
    ref = summarize(run_episodes(make_planner("greedy", "mixed"), "mixed", episodes=4, seed=1))
    assert d["policy"] == "model:dqn" and d["model_metadata"]["algo"] == "dqn"
    assert d["success_rate"] == ref["success_rate"] and d["collisions_total"] == ref["collisions_total"]


def test_cli_with_a_real_model(capsys, tmp_path):
    """A real (untrained) agent saved by uavnav.agents and loaded back by `evaluate --model`."""
    agents = pytest.importorskip("uavnav.agents")
    if not (hasattr(agents, "load") and hasattr(agents, "make_agent")):
        pytest.skip("uavnav.agents.load/make_agent do not exist yet")
    agent = agents.make_agent("drqn", "mixed", seed=0)
    agent.save(str(tmp_path / "model"))
    rc = main(["evaluate", "--model", str(tmp_path / "model"), "--scenario", "mixed", "--episodes", "4",
               "--seed", "0", "--json"])
    assert rc == 0
    d = _last_json(capsys)
    assert d["episodes"] == 4 and d["policy"] == "model:drqn" and d["model_metadata"]["algo"] == "drqn"
    assert d["uses_ground_truth"] is False
    loaded = agents.load(str(tmp_path / "model"))
    a = _plain(run_episodes(loaded, "mixed", episodes=4, seed=0))
    b = _plain(run_episodes(loaded, "mixed", episodes=4, seed=0, num_envs=3))   # recurrent state per env
    assert a == b


def test_collisions_by_speed_add_up_per_episode_and_name_only_the_scenario_classes():
    from uavnav.eval.runner import run_episodes

    eps = run_episodes(make_planner("greedy"), "mixed", "validation", episodes=24, seed=5)
    assert sum(e["collisions"] for e in eps) > 0
    for e in eps:
        assert sum(e["collisions_by_speed"].values()) == e["collisions"]
        assert set(e["collisions_by_speed"]) <= {"5", "15", "25"}
    s = summarize(eps)
    assert sum(s["collisions_by_speed"].values()) == s["collisions_total"]
    # one speed class only: every collision is with it
    eps = run_episodes(make_planner("greedy"), "mixed", "validation", episodes=12, seed=5, obstacle_speed=40.0)
    assert all(set(e["collisions_by_speed"]) <= {"40"} for e in eps)


@pytest.mark.parametrize("base", [TD_MACHINERY, {}], ids=["paper-machinery", "ours"])
def test_choice_flies_one_layered_rqn_sub_network_and_is_refused_for_others(base, tmp_path):
    import torch

    from uavnav import agents
    from uavnav.agents.layered_rqn import ACQUIRE, AVOID, LayeredRQNAgent
    from uavnav.eval.evaluation import evaluate

    agent = agents.make_agent("layered-rqn", "mixed", dict(base, hidden=16, packed_hidden=8))
    obs = np.random.default_rng(0).random((6, 18)).astype(np.float32)
    with torch.no_grad():       # shift the Avoid Network's output: half the Acquire Network's headings unsafe
        st = agent.initial_state(6)
        x, _ = agent.preprocess(obs, st)
        qs, _ = agent.q_values(x, st)
        at = qs["avoid"].gather(1, qs["acquire"].argmax(dim=1, keepdim=True))[:, 0].numpy()
        agent.nets["avoid"].head_out.bias -= float(np.median(at))
    flown = {}
    for forced in (AVOID, ACQUIRE):
        agent.force_choice = forced
        st = agent.initial_state(6)
        a, _ = agent.act(obs, st)
        x, _ = agent.preprocess(obs, st)
        with torch.no_grad():
            q = {k: agent.nets[k].step(torch.from_numpy(x), torch.from_numpy(st[f"s_{k}"]))[0].numpy()
                 for k in ("avoid", "acquire")}
        acquire = q["acquire"].argmax(axis=1)
        # the Avoid Network's heading: its best Q (TD critic), else its safe heading nearest the Acquire Network's
        # (with the tracker's veto: safe by the front end's clearance, the input's last 16, too)
        safety = LayeredRQNAgent.veto(q["avoid"], x[:, -16:]) if agent.config.tracker_veto else q["avoid"]
        avoid = (q["avoid"].argmax(axis=1) if agent.config.avoid_critic == "td"
                 else LayeredRQNAgent.safe_heading(safety, acquire))
        np.testing.assert_array_equal(a, avoid if forced == AVOID else acquire)
        flown[forced] = a
    assert (flown[AVOID] != flown[ACQUIRE]).any()          # the two sub-networks fly differently here
    agent.save(tmp_path / "m")
    s, _ = evaluate(str(tmp_path / "m"), None, "mixed", episodes=2, seed=0, choice="avoid")
    assert s["choice"] == "avoid" and s["policy"].endswith("[avoid]")
    with pytest.raises(ValueError, match="needs a Layered-RQN model"):
        evaluate(None, "greedy", "mixed", episodes=1, seed=0, choice="avoid")
    with pytest.raises(ValueError, match="choice"):
        evaluate(None, "greedy", "mixed", episodes=1, seed=0, choice="both")
