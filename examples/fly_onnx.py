"""Fly one episode with an exported policy, using only numpy, onnxruntime and the Gymnasium env (no torch).

    uavnav export --model models/layered-rqn-mixed --out policy.onnx
    python examples/fly_onnx.py policy.onnx [--scenario mixed] [--mode validation] [--seed 0]

Everything the policy needs is in the file: the graph maps (obs, state) to (action, ..., next state),
and the ``state`` metadata gives each state tensor's name, dtype, per-row shape and episode-start value.
This is the loop a flight stack in another language would run. Prints the episode's indicators as JSON.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import onnxruntime as ort

import uavnav.envs  # noqa: F401  (registers uavnav/Airspace-v0; imports numpy and gymnasium only)

DTYPES = {"float32": np.float32, "float64": np.float64, "bool": np.bool_, "int64": np.int64}


def initial_state(states: list[dict], n: int = 1) -> dict[str, np.ndarray]:
    """The episode-start state of n envs, from the file's ``state`` metadata."""
    out = {}
    for s in states:
        fill = np.nan if s["initial"] == "nan" else s["initial"]
        out[s["name"]] = np.full([n, *s["shape"][1:]], fill, dtype=DTYPES[s["dtype"]])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("onnx", help="a file written by `uavnav export`")
    ap.add_argument("--scenario", default=None, help="default: the scenario the policy was trained on")
    ap.add_argument("--mode", default="validation")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(args.onnx, opts, providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    states = json.loads(meta["state"])
    names = [o.name for o in sess.get_outputs()]

    env = gym.make("uavnav/Airspace-v0", scenario=args.scenario or meta["training_scenario"], mode=args.mode)
    obs, info = env.reset(seed=args.seed)
    state = initial_state(states)
    actions = []
    while True:
        out = dict(zip(names, sess.run(names, {"obs": obs[None].astype(np.float32), **state})))
        action = int(out["action"][0])                  # fly heading 2*pi*action/16
        state = {s["name"]: out[s["next"]] for s in states}
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    env.close()
    metrics = {k: (v.item() if hasattr(v, "item") else v) for k, v in info["episode_metrics"].items()}
    print(json.dumps({"algorithm": meta["algorithm"], "scenario": args.scenario or meta["training_scenario"],
                      "seed": args.seed, "first_actions": actions[:10], **metrics}, sort_keys=True))


if __name__ == "__main__":
    main()
