"""Evaluation: the episode runners (one UAV, and N UAVs in one airspace), the paper's indicators and their confidence
intervals."""

from uavnav.eval.metrics import SUMMARY_KEYS, summarize
from uavnav.eval.runner import EVAL_SEED_BASE, eval_seed, run_episodes
from uavnav.eval.stats import bootstrap_mean_ci, mean_t_interval, wilson_interval
from uavnav.eval.swarm import run_swarm_episodes, summarize_swarm

__all__ = ["run_episodes", "eval_seed", "EVAL_SEED_BASE", "summarize", "SUMMARY_KEYS", "wilson_interval",
           "bootstrap_mean_ci", "mean_t_interval", "run_swarm_episodes", "summarize_swarm"]
