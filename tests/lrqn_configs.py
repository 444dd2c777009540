"""Layered-RQN config bases shared by the tests (tests/ is on sys.path under pytest: ``from lrqn_configs import``).

Our defaults are docs/findings.md's agent: the tracker front end as input, the Avoid Network
trained on dense look-ahead labels ("truth"), the tracker's veto on its verdict and the fusion by that verdict.
Tests of the paper's machinery (the Avoid Network's TD updates on its reward, the Packed Network choosing and
its own exploration coin) start from TD_MACHINERY, which sets those fields as configs/algos/layered-rqn-paper.toml
does.
"""

TD_MACHINERY = {"avoid_critic": "td", "tracker_input": False, "tracker_veto": False, "fusion": "packed",
                "explore_choice": True}
"""The paper's Avoid TD updates, no tracker (input or veto), the Packed Network choosing and exploring its choice."""
