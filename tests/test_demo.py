"""`uavnav demo`: the shipped Layered-RQN beside the planners, one JSON object."""

import json

from uavnav.cli import main


def test_demo_reports_the_shipped_model_and_the_planners(tmp_path, capsys):
    assert main(["demo", "--episodes", "2", "--out", str(tmp_path / "demo.gif"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    keys = list(out["results"])
    assert any(k.startswith("layered-rqn") for k in keys)
    assert {"greedy", "track", "vo"} <= set(keys)
    assert all(0.0 <= r["success_rate"] <= 1.0 and r["episodes"] == 2 for r in out["results"].values())
    assert (tmp_path / "demo.gif").stat().st_size > 0
