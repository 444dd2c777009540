"""The one algorithm registry: every consumer reads its names from it, and every entry resolves."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from uavnav import agents
from uavnav.agents import config as C
from uavnav.agents import peers, registry
from uavnav.agents.base import Agent
from uavnav.deploy import export

SRC = Path(__file__).resolve().parents[1] / "src" / "uavnav"
CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "algos"


def test_every_entry_resolves_to_its_classes():
    assert set(registry.ALGOS) | set(registry.PEER_ALGOS) == set(registry.REGISTRY)
    for name, entry in registry.REGISTRY.items():
        cls = registry.config_class(name)
        assert dataclasses.is_dataclass(cls), name
        if entry.family == "uavnav":
            assert issubclass(registry.agent_class(name), Agent), name
        else:
            assert entry.policy and entry.exportable, name          # uavnav.deploy.peer_export
            assert peers.sb3_class(name).__name__ == entry.agent.split(":")[1], name
        assert (CONFIGS / f"{name}.toml").is_file(), f"{name} has no default config file"


def test_the_consumers_read_the_registry():
    assert agents.ALGOS is registry.ALGOS and agents.PEER_ALGOS is registry.PEER_ALGOS
    assert list(C.CONFIG_CLASSES) == list(registry.ALGOS)
    assert list(peers.CONFIG_CLASSES) == list(registry.PEER_ALGOS)
    assert export.SUPPORTED == registry.EXPORTABLE
    for name in registry.ALGOS:
        assert C.config_class(name) is registry.config_class(name)
        assert agents.agent_class(name) is registry.agent_class(name)


def test_unknown_names_list_what_is_allowed():
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'; choose one of dqn, .*sb3-qrdqn"):
        registry.info("ppo")
    with pytest.raises(ValueError, match="unknown algorithm 'sb3-ppo'; choose one of dqn, .*layered-rqn$"):
        registry.agent_class("sb3-ppo")
    with pytest.raises(ValueError, match="unknown peer algorithm 'dqn'"):
        registry.info("dqn", "peer")


def test_no_second_list_of_algorithm_names_in_the_package():
    # a tuple, list or set literal holding two or more algorithm names outside the registry is a second
    # registry (docstrings, comparisons and dicts of per-algorithm data such as colours are fine)
    offenders = []
    for path in SRC.rglob("*.py"):
        if path.name == "registry.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                continue
            named = [k.value for k in node.elts if isinstance(k, ast.Constant) and k.value in registry.REGISTRY]
            if len(named) >= 2:
                offenders.append(f"{path.relative_to(SRC)}:{node.lineno}: {named}")
    assert not offenders, "\n".join(offenders)


def test_train_help_lists_every_algorithm(capsys):
    from uavnav.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for entry in registry.REGISTRY.values():
        assert f"{entry.name}" in out and entry.summary in out, entry.name


def test_each_family_has_one_training_loop():
    from uavnav.agents import train

    assert registry.trainer("dqn") is train.run and registry.trainer("sb3-ppo") is peers.run
    with pytest.raises(ValueError, match="unknown algorithm 'nope'"):
        registry.trainer("nope")


class _Recorder:
    """A training loop that records its keywords and returns a summary."""

    def __init__(self) -> None:
        self.calls: list[dict] = []

    def __call__(self, **kw):
        self.calls.append(kw)
        return {"algo": kw["algo"], "scenario": str(kw["scenario"]), "episodes": kw["episodes"], "interrupted": False,
                "env_steps": 1, "success_last_100": 0.0, "steps_per_s": 1.0, "wall_s": 0.0, "out": str(kw["out"]),
                "rows": [{"episode": 1}], "agent": object(), "model": object()}


def test_every_way_to_train_goes_through_launch_and_the_registry(monkeypatch, tmp_path):
    from uavnav import api
    from uavnav.cli import main
    from uavnav.experiments import jobs

    rec = _Recorder()
    monkeypatch.setattr(registry, "trainer", lambda name: rec)
    s = api.train("dqn", "convergence", 3, tmp_path / "a", progress=False)
    assert "rows" not in s and "agent" not in s and rec.calls[-1]["num_envs"] == 16
    assert main(["train", "--algo", "sb3-ppo", "--scenario", "mixed", "--episodes", "2", "--out",
                 str(tmp_path / "b"), "--no-progress", "--json"]) == 0
    assert rec.calls[-1]["algo"] == "sb3-ppo" and rec.calls[-1]["num_envs"] is None
    jobs._train({"kind": "train", "algo": "dqn", "scenario": "convergence", "seed": 1, "episodes": 2,
                 "num_envs": 0, "dir": str(tmp_path / "runs" / "c"), "label": "train dqn s1"})
    assert rec.calls[-1]["seed"] == 1 and rec.calls[-1]["out"] == tmp_path / "runs" / "c"
    agent = agents.make_agent("dqn", "convergence")
    assert "rows" not in agent.learn(2, num_envs=2) and rec.calls[-1]["agent"] is agent
    assert [c["algo"] for c in rec.calls] == ["dqn", "sb3-ppo", "dqn", "dqn"]


def test_the_entry_point_checks_before_any_loop_runs(tmp_path):
    from uavnav.agents.launch import train

    agent = agents.make_agent("dqn", "convergence")
    for kw, match in [(dict(algo="nope"), "unknown algorithm 'nope'"),
                      (dict(scenario="nowhere"), "nowhere"),
                      (dict(config={"lr_typo": 1}), "lr_typo"),
                      (dict(algo="ddqn", agent=agent), "not one of 'ddqn'"),
                      (dict(agent=agent, resume=True), "no config, no resume"),
                      (dict(algo="sb3-ppo", resume=True), "--resume is not supported for sb3-ppo"),
                      (dict(algo="sb3-ppo", eval_every=5), "--eval-every is not supported"),
                      (dict(algo="sb3-ppo", seed=-1), "seed must be an integer")]:
        args = dict(dict(algo="dqn", scenario="convergence"), **kw)
        with pytest.raises(ValueError, match=match):
            train(args.pop("algo"), args.pop("scenario"), 2, tmp_path / "x", **args)
    assert not (tmp_path / "x").exists()
