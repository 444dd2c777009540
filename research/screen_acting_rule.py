"""Which part of the acting rule limits a trained Layered-RQN with the tracker front end? (eval only)

Flies one trained model (``--model``, a run of our defaults) on ``mixed`` (validation mode, Table 3's
protocol) with the rule that picks its heading changed, one variant after the other, on the same episodes:

    base           the learnt verdict alone: the Avoid Network's safety (no veto), the Acquire Network's heading
    threshold=T    a heading is safe when the Avoid Network's logit is > T instead of > 0
    greedy         the wanted heading is the (remembered) target bearing instead of the Acquire Network's
    veto           a heading is also unsafe where the front end's clearance is <= 0 (``tracker_veto``)
    trackrule      safety = the front end's clearance > 1.5 m alone (no learnt safety; ``track``'s margin)
    boxtrack       where no heading is safe, the front end's clearances decide alone (``track``'s fallback: its
                   clear heading nearest the wanted one, else its least blocked), not the learnt logits
    tiebreak       headings as near the wanted one break their tie by the target's exact (remembered) bearing, as
                   ``track`` does, instead of by the lower index
    boxlearned     where the front end finds no heading clear, the Avoid Network's output decides alone (it was
                   taught by the simulator's truth, the tracker's fallback only ranks its own predictions)
    exact          the safe-heading rule's "else the safest" ranked exactly: the agent's own rule
                   (a no-op on it; an older float32 score 1e6 - safety tied every heading within 1/16 of the safest)
    exacttie       exact, and among equally near safe headings the safer one (not the lower index)
    front:K=V      the front end (``track``) built with its setting K = V (a Python literal), e.g.
                   front:birth_vel_std=30; the networks are unchanged (eval only: they were trained on the default)
    A+B            both changes, e.g. greedy+trackrule, veto+threshold=1

    python research/screen_acting_rule.py --model DIR --seed 5 --episodes 150 base veto threshold=1 greedy trackrule
    python research/screen_acting_rule.py --model DIR --scenario fast --speed 40 --seed 5 base veto
    python research/screen_acting_rule.py --model models/layered-rqn-fast --scenario fast --speed 40 --seed 5 \
        --episodes 300 veto veto+front:birth_vel_std=30

Prints one JSON line per variant (``acquire_on_target``: the share of frames where the Acquire Network's
argmax is the heading nearest the remembered target bearing, the heading its reward pays most for).
Tune on seeds you never report (docs/findings.md).
"""

from __future__ import annotations

import argparse
import ast
import json

import numpy as np
import torch

from uavnav import agents
from uavnav.agents import config as C
from uavnav.agents.layered_rqn import LayeredRQNAgent
from uavnav.eval.metrics import summarize
from uavnav.eval.runner import run_episodes
from uavnav.planners.base import heading_index
from uavnav.planners.track import TrackPlanner
from uavnav.sim.world import NUM_HEADINGS

PARTS = ("base", "greedy", "veto", "trackrule", "boxtrack", "tiebreak", "exact", "exacttie", "boxlearned")


def _front_setting(part: str) -> tuple[str, object]:
    """("key", value) of a ``front:key=value`` variant part."""
    key, sep, value = part[len("front:"):].partition("=")
    try:
        return key, ast.literal_eval(value) if sep else None
    except (ValueError, SyntaxError):
        raise SystemExit(f"variant part {part!r}: the value must be a Python literal, "
                         "e.g. front:birth_vel_std=30") from None


def flown(model: str, variant: str) -> LayeredRQNAgent:
    """The model with its acting rule changed to ``variant``."""
    agent = agents.load(model)
    if not isinstance(agent, LayeredRQNAgent) or not agent.config.tracker_input:
        raise SystemExit(f"--model {model}: needs a Layered-RQN model trained with tracker_input = true")
    parts = set(variant.split("+"))
    agent.config = C.merged(agent.config, tracker_veto="veto" in parts)
    front = dict(_front_setting(p) for p in parts if p.startswith("front:"))
    if front:
        agent.front = agent.make_tracker(**front)
    threshold = sum(float(p.split("=", 1)[1]) for p in parts if p.startswith("threshold="))
    ns = agent.spec.num_sectors
    plain = LayeredRQNAgent.q_values

    def q_values(self, x: np.ndarray, state: dict):
        qs, nxt = plain(self, x, state)
        self._bearing_n = x[:, ns + 1].astype(np.float64) * np.pi
        on = qs["acquire"].argmax(dim=1).numpy() == heading_index(self._bearing_n)
        self.on_target = getattr(self, "on_target", (0, 0))
        self.on_target = (self.on_target[0] + int(on.sum()), self.on_target[1] + len(on))
        clear = torch.from_numpy(np.ascontiguousarray(x[:, -NUM_HEADINGS:]))   # the front end's clearance / 20
        if "greedy" in parts:
            h = heading_index(x[:, ns + 1].astype(np.float64) * np.pi)
            qs["acquire"] = torch.nn.functional.one_hot(torch.from_numpy(np.asarray(h)), NUM_HEADINGS).float()
        if "trackrule" in parts:
            qs["avoid"] = clear - 1.5 / agent.config.safety_clip
        qs["avoid"] = qs["avoid"] - threshold
        return qs, nxt

    agent.q_values = q_values.__get__(agent)
    tie = "safer" if "exacttie" in parts else "bearing" if "tiebreak" in parts else None
    if tie:
        def safe_heading(safety_nk: np.ndarray, wanted_n: np.ndarray) -> np.ndarray:
            """``LayeredRQNAgent.safe_heading`` with another tie-break among equally near safe headings."""
            k = safety_nk.shape[1]
            ks = np.arange(k)
            steps = np.abs(ks[None, :] - np.asarray(wanted_n)[:, None]) % k
            steps = np.minimum(steps, k - steps)
            safe = safety_nk > 0.0
            st = np.where(safe, steps, k)
            nearest = st == st.min(axis=1, keepdims=True)
            key = (np.asarray(safety_nk, dtype=np.float64) if tie == "safer" else
                   -np.abs(np.angle(np.exp(1j * (2 * np.pi * ks[None, :] / k - agent._bearing_n[:, None])))))
            return np.where(safe.any(axis=1), np.where(nearest, key, -np.inf).argmax(axis=1), safety_nk.argmax(axis=1))

        agent.safe_heading = safe_heading
    if "boxlearned" in parts:
        def veto_learned(safety_nk: np.ndarray, clear_nk: np.ndarray) -> np.ndarray:
            boxed = ~(clear_nk > 0.0).any(axis=1)
            return np.where(boxed[:, None], safety_nk, LayeredRQNAgent.veto(safety_nk, clear_nk))

        agent.veto = veto_learned
        agent.config = C.merged(agent.config, tracker_veto=True)
    if "boxtrack" in parts:
        vetoed = LayeredRQNAgent.veto if agent.config.tracker_veto else (lambda safety, clear: safety)

        def veto(safety_nk: np.ndarray, clear_nk: np.ndarray) -> np.ndarray:
            safety = vetoed(safety_nk, clear_nk)
            boxed = ~(safety > 0.0).any(axis=1)
            return np.where(boxed[:, None], clear_nk, safety)

        agent.veto = veto
        agent.config = C.merged(agent.config, tracker_veto=True)
    return agent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--scenario", default="mixed")
    p.add_argument("--speed", type=float, default=None, help="one obstacle speed class (m/frame), as evaluate --speed")
    p.add_argument("variants", nargs="+")
    args = p.parse_args()
    for v in args.variants:
        bad = [p for p in v.split("+") if p not in PARTS and not p.startswith(("threshold=", "front:"))]
        if bad:
            raise SystemExit(f"unknown variant part {bad[0]!r}; combine {', '.join(PARTS)}, threshold=T and "
                             "front:K=V with +")
        for part in v.split("+"):
            if part.startswith("front:"):
                key, value = _front_setting(part)
                try:
                    TrackPlanner(**{key: value})
                except TypeError:
                    raise SystemExit(f"variant part {part!r}: track has no setting {key!r}") from None
                except ValueError as e:
                    raise SystemExit(f"variant part {part!r}: {e}") from None
    extra = {} if args.speed is None else {"obstacle_speed": args.speed}
    for v in args.variants:
        agent = flown(args.model, v)
        s = summarize(run_episodes(agent, args.scenario, mode="validation", episodes=args.episodes,
                                   seed=args.seed, **extra))
        print(json.dumps({"variant": v, "scenario": args.scenario, "speed": args.speed, "seed": args.seed,
                          "episodes": args.episodes,
                          "success_rate": round(s["success_rate"], 3),
                          "collisions_mean": round(s["collisions_mean"], 3),
                          "out_of_bounds": s["out_of_bounds"], "timeouts": s["timeouts"],
                          # frames where the Acquire Network's heading is the one nearest the (remembered) target
                          "acquire_on_target": round(agent.on_target[0] / max(agent.on_target[1], 1), 3)}),
              flush=True)


if __name__ == "__main__":
    main()
