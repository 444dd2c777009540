"""Where does a training step of each default agent spend its time? Parts of the real training loop, timed

    .venv/bin/python research/train_profile.py [--algos dqn,layered-rqn] [--steps 10000] [--scenario mixed]
        [--num-envs 16] [--learner inline|process] [--vs-sb3] [--json]

Runs ``uavnav.agents.train.run`` (what ``uavnav train`` and ``uavnav bench train`` run) with each algorithm's
default config for ``--steps`` env-steps and times, with ``time.perf_counter`` around each call, the loop's parts:

- ``env``: the batched env's step (world, sensors, rewards, autoreset);
- ``act``: the agent's ``policy_step`` (network input, the networks' forward pass, the heading rule), of which
  ``act.front_end`` is the batched ``track`` front end (``Tracker.observe`` / ``predict``);
- ``labels``: Layered-RQN's look-ahead labels (``label``: ``heading_clear``, 16 headings x ``safety_horizon`` frames);
- ``store``: handing the transitions to the agent (``observe``), of which ``store.front_end`` is the next input's
  pass through the front end and ``store.replay`` the replay's ``add``;
- ``plan``: planning the gradient steps when due (``plan_update``), of which ``plan.replay`` is sampling and
  gathering batches;
- ``learn``: collecting them (the learner's ``collect``): with ``--learner inline`` (the default here) the gradient
  steps themselves, with ``--learner process`` the time the loop waits for the learner process;
- ``other``: the rest of the loop (episode ends, counters, progress).

Prints microseconds per vector step (``num_envs`` env-steps) and shares of the run, then the gradient steps' count
and cost each. Timing adds a few microseconds a call; the shares are what to read.

``--vs-sb3``: also SB3's DQN on the same steps, right after each run in the same process (``uavnav bench train``'s
comparison), and with ``--learner inline`` the ratio's ceiling of a loop that does everything one after another:
SB3's wall time over what no change to our loop's Python can remove (the gradient steps, the env's step and the
front end's passes, at their measured cost). A learner process (``uavnav train``'s default on 2 cores) takes the
gradient steps beside the rest, which that ceiling does not bound.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from typing import Any

ALGOS = ("dqn", "ddqn", "dpqn", "drqn", "layered-rqn")


class Clock:
    """Seconds per part; a call inside a timed part also counts as ``part.inner``."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.stack: list[str] = []

    def wrap(self, name: str, fn: Any, nested: bool = False) -> Any:
        """``fn`` timed as part ``name`` (``nested``: as ``<outer part>.name`` when called inside one)."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            key = f"{self.stack[-1]}.{name}" if nested and self.stack else name
            self.stack.append(key.split(".")[0])
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total[key] += time.perf_counter() - t0
                self.calls[key] += 1
                self.stack.pop()

        return timed


def profile(algo: str, steps: int, scenario: str, num_envs: int, seed: int = 0,
            learner: str = "inline") -> dict[str, Any]:
    """One run's parts (see the module docstring)."""
    import torch

    from uavnav.agents import learner as L
    from uavnav.agents import make_agent, make_config, train
    from uavnav.agents.base import torch_threads
    from uavnav.agents.replay import Replay
    from uavnav.planners.tracker import Tracker

    cfg = make_config(algo)
    torch_threads(cfg.torch_threads)
    agent = make_agent(algo, scenario, cfg, seed=seed)
    env = train.make_env(scenario, num_envs)
    clock = Clock()
    saved = {k: getattr(train, k) for k in ("_act", "_store", "_learn")}
    saved_cls = {(c, k): getattr(c, k) for c, k in ((Tracker, "observe"), (Tracker, "predict"), (Replay, "add"),
                                                      (Replay, "get"), (Replay, "sample_uniform"),
                                                      (L.InlineLearner, "collect"), (L.ProcessLearner, "collect"))}
    env.step = clock.wrap("env", env.step)
    agent.label = clock.wrap("labels", agent.label)
    agent.policy_step = clock.wrap("act", agent.policy_step)
    agent.observe = clock.wrap("store", agent.observe)
    agent.plan_update = clock.wrap("plan", agent.plan_update)
    for c, k in saved_cls:
        if k == "collect":
            setattr(c, k, clock.wrap("learn", saved_cls[(c, k)]))
        else:
            setattr(c, k, clock.wrap("front_end" if c is Tracker else "replay", saved_cls[(c, k)], nested=True))
    updates0 = agent.updates
    try:
        t0 = time.perf_counter()
        summary = train.run(agent, scenario=scenario, episodes=10**9, seed=seed, num_envs=num_envs,
                            max_env_steps=steps, env=env, learner=learner)
        wall = time.perf_counter() - t0
    finally:
        for k, v in saved.items():
            setattr(train, k, v)
        for (c, k), v in saved_cls.items():
            setattr(c, k, v)
    vec = summary["env_steps"] / num_envs
    tops = ("env", "act", "labels", "store", "plan", "learn")
    parts = {k: clock.total.get(k, 0.0) for k in tops}
    parts.update({k: v for k, v in clock.total.items() if "." in k})
    parts["other"] = max(wall - sum(clock.total.get(k, 0.0) for k in tops), 0.0)
    updates = agent.updates - updates0
    learn = clock.total.get("learn", 0.0)
    floor = learn + sum(clock.total.get(k, 0.0) for k in ("env", "act.front_end", "store.front_end"))
    return {"algo": algo, "scenario": scenario, "num_envs": num_envs, "learner": learner,
            "env_steps": summary["env_steps"],
            "floor_s": round(floor, 3),
            "wall_s": round(wall, 3), "env_steps_per_s": round(summary["env_steps"] / wall, 1),
            "torch_threads": torch.get_num_threads(),
            "us_per_vector_step": {k: round(v / vec * 1e6, 1) for k, v in parts.items()},
            "share": {k: round(v / wall, 3) for k, v in parts.items()},
            "gradient_steps": updates, "us_per_gradient_step": round(learn / max(updates, 1) * 1e6, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algos", default=",".join(ALGOS), help="comma-separated algorithms (default: all five)")
    ap.add_argument("--steps", type=int, default=10000, help="env-steps per run (default 10000)")
    ap.add_argument("--scenario", default="mixed", help="training scenario (default mixed)")
    ap.add_argument("--num-envs", type=int, default=16, help="envs of the batched env (default 16, as uavnav train)")
    ap.add_argument("--learner", choices=("inline", "process"), default="inline",
                    help="where the gradient steps run (default inline: every part one after another)")
    ap.add_argument("--vs-sb3", action="store_true", help="also SB3's DQN on the same steps, and the ceiling")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    algos = [x for x in a.algos.split(",") if x]
    bad = [x for x in algos if x not in ALGOS]
    if bad:
        ap.error(f"--algos: unknown {', '.join(bad)}; choose from {', '.join(ALGOS)}")
    runs = []
    for x in algos:
        r = profile(x, a.steps, a.scenario, a.num_envs, learner=a.learner)
        if a.vs_sb3:
            from uavnav.agents import make_config
            from uavnav.agents.bench import _sb3_dqn

            sb3, _ = _sb3_dqn(x, make_config(x), a.steps, a.num_envs, a.scenario, 0)
            r.update(sb3_steps_per_s=round(sb3, 1), ratio=round(r["env_steps_per_s"] / sb3, 2))
            if a.learner == "inline":
                r["ratio_ceiling"] = round(a.steps / sb3 / r["floor_s"], 2)
        runs.append(r)
    if a.json:
        print(json.dumps({"runs": runs}, indent=1))
        return 0
    keys = ["env", "act", "act.front_end", "labels", "store", "store.front_end", "store.replay", "plan",
            "plan.replay", "learn", "other"]
    print("| algo | env-steps/s | " + " | ".join(keys) + " | gradient steps | us each |")
    print("| --- " * (len(keys) + 4) + "|")
    for r in runs:
        us, sh = r["us_per_vector_step"], r["share"]
        cells = [f"{us[k]:.0f} ({100 * sh[k]:.0f}%)" if k in us else "-" for k in keys]
        print(f"| {r['algo']} | {r['env_steps_per_s']:.0f} | " + " | ".join(cells)
              + f" | {r['gradient_steps']} | {r['us_per_gradient_step']:.0f} |")
    print(f"(us per vector step of num_envs env-steps, share of the run's wall time; learner {a.learner})")
    for r in runs:
        if "ratio" in r and "ratio_ceiling" not in r:
            print(f"{r['algo']}: ours {r['env_steps_per_s']:.0f}, SB3 DQN {r['sb3_steps_per_s']:.0f} env-steps/s: "
                  f"{r['ratio']}x")
        elif "ratio" in r:
            print(f"{r['algo']}: ours {r['env_steps_per_s']:.0f}, SB3 DQN {r['sb3_steps_per_s']:.0f} env-steps/s: "
                  f"{r['ratio']}x; gradient steps + env + front end take {r['floor_s']} s: at most "
                  f"{r['ratio_ceiling']}x with everything else free")
    return 0


if __name__ == "__main__":
    sys.exit(main())
