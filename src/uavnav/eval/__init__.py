"""Evaluation: the episode runner, the paper's indicators and their confidence intervals."""

from uavnav.eval.metrics import SUMMARY_KEYS, summarize
from uavnav.eval.runner import EVAL_SEED_BASE, eval_seed, run_episodes
from uavnav.eval.stats import bootstrap_mean_ci, mean_t_interval, wilson_interval

__all__ = ["run_episodes", "eval_seed", "EVAL_SEED_BASE", "summarize", "SUMMARY_KEYS", "wilson_interval",
           "bootstrap_mean_ci", "mean_t_interval"]
