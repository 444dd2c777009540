"""The library face (uavnav.api): every function returns one JSON-able dict, the names are the scenario's own, and
each command's --json prints what its function returns."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest

from uavnav import api

ROOT = Path(__file__).resolve().parents[1]


def test_the_surface_is_the_commands_and_every_function_is_typed_and_documented():
    assert api.__all__ == ["train", "evaluate", "fly_episode", "render_episode", "export", "reproduce"]
    assert not hasattr(api, "load_policy")            # objects that act come from agents / planners / deploy
    for name in api.__all__:
        fn = getattr(api, name)
        sig = inspect.signature(fn)
        assert fn.__doc__ and sig.return_annotation in ("dict[str, Any]", dict), name
        assert all(p.annotation is not inspect.Parameter.empty for p in sig.parameters.values()
                   if p.kind is not p.VAR_KEYWORD), name
        assert not [p for p in sig.parameters if p.startswith("_")], name


@pytest.mark.parametrize("fn", ["evaluate", "fly_episode", "render_episode"])
def test_scenario_overrides_have_the_scenarios_names_everywhere(fn):
    params = inspect.signature(getattr(api, fn)).parameters
    assert {"num_obstacles", "obstacle_speed"} <= set(params)
    assert "obstacles" not in params and "speed" not in params


@pytest.mark.parametrize("call", [
    lambda: api.evaluate(policy="greedy", scenario="mixed", episodes=1, obstacles=3),
    lambda: api.evaluate(policy="greedy", scenario="mixed", episodes=1, speed=40.0),
    lambda: api.fly_episode("greedy", "mixed", obstacles=3),
    lambda: api.render_episode("x.gif", policy="greedy", speed=40.0),
], ids=["evaluate-obstacles", "evaluate-speed", "fly_episode-obstacles", "render_episode-speed"])
def test_the_old_keyword_names_are_refused_naming_the_allowed_keys(call):
    with pytest.raises(ValueError, match=r"unknown scenario key '(obstacles|speed)'; allowed keys: .*num_obstacles"):
        call()


def test_evaluate_and_fly_episode_take_the_overrides():
    s = api.evaluate(policy="greedy", scenario="mixed", num_obstacles=3, obstacle_speed=40.0, episodes=2, seed=0)
    assert s["num_obstacles"] == 3 and s["obstacle_speeds"] == [40.0] and s["episodes"] == 2
    json.dumps(s)
    e = api.fly_episode("greedy", "mixed", seed=1_000_000, num_obstacles=3, record=False, snapshots=True)
    assert e["policy"] == "greedy" and len(e["snapshots"][0]["obstacle_pos"]) == 3


def test_render_episode_takes_the_overrides(tmp_path):
    m = api.render_episode(tmp_path / "run.gif", policy="greedy", scenario="mixed", num_obstacles=2,
                           obstacle_speed=5.0, fps=5)
    assert Path(m["out"]).is_file() and m["policy"] == "greedy"
    json.dumps(m)


def test_reproduce_returns_one_dict_with_its_section(tmp_path):
    exp = tmp_path / "smoke.toml"
    exp.write_text('name = "smoke"\ntitle = "Smoke"\n\n[evaluate]\nscenario = "mixed"\nmode = "validation"\n'
                   'episodes = 2\nseed = 0\npolicies = ["greedy"]\n')
    kw = dict(runs=tmp_path / "runs", out=tmp_path / "out", results=tmp_path / "RESULTS.md", workers=1,
              progress=False)
    s = api.reproduce(str(exp), **kw)
    assert isinstance(s, dict) and s["experiment"] == "smoke" and s["jobs"] == 1
    assert "| eval greedy" in s["section"] and s["section"] in (tmp_path / "RESULTS.md").read_text()
    json.dumps(s)
    assert api.reproduce(str(exp), **kw)["jobs_reused"] == 1


def test_export_writes_a_file_that_evaluate_flies_like_the_model(tmp_path, capsys):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    pytest.importorskip("torch")
    from uavnav.cli import main

    model = ROOT / "models" / "dqn-mixed"
    out = tmp_path / "dqn.onnx"
    res = api.export(model, out)
    assert res["out"] == str(out) and out.stat().st_size == res["bytes"] and res["algorithm"] == "dqn"
    json.dumps(res)
    kw = dict(scenario="mixed", episodes=4, seed=0)
    by_onnx, by_model = api.evaluate(onnx=out, **kw), api.evaluate(model=model, **kw)
    for k in ("episodes", "success_rate", "collisions_total", "mutations_mean", "path_length_mean", "timeouts"):
        assert by_onnx[k] == by_model[k], k
    assert main(["export", "--model", str(model), "--out", str(tmp_path / "cli.onnx"), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(printed) == set(res) and printed["bytes"] == res["bytes"]
    with pytest.raises(ValueError, match="opset 16 is not allowed"):
        api.export(model, tmp_path / "old.onnx", opset=16)
