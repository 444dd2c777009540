"""`uavnav bench train`: env-steps/s of a training run, including learning, optionally vs SB3's DQN.

Ours: the real training loop (``train.run``) on the native batched env with ``num_envs`` envs, the
algorithm's default config, no files. SB3: ``stable_baselines3.DQN`` on the single Gymnasium env
(its DummyVecEnv of one, VecFrameStack for the same stacked input) with the same MLP, batch size,
buffer size, learning rate, learning start, soft update, and the same train frequency (one
gradient step per ``num_envs * train_every`` env-steps) and target update frequency. Both with
``torch.set_num_threads(config.torch_threads)``, in the same process, one after the other.

Where a training step's time goes (env, front end, labels, networks, replay), per default agent:
``python research/train_profile.py --vs-sb3`` and docs/findings.md, "Where does training time go?" (the gradient
steps are 54-82 % of a run; they are the work SB3's DQN does for the same network and batch).
"""

from __future__ import annotations

import time
from typing import Any


def bench_train(algo: str, steps: int, vs_sb3: bool = False, num_envs: int = 16, scenario: str = "convergence",
                seed: int = 0, learner: str = "auto") -> dict[str, Any]:
    """The figures ``uavnav bench train --json`` prints (``learner``: where ours takes its gradient steps)."""
    import torch

    from uavnav.agents import make_agent, make_config
    from uavnav.agents.base import torch_threads
    from uavnav.agents.learner import resolve
    from uavnav.agents.train import run

    cfg = make_config(algo)
    torch_threads(cfg.torch_threads)
    agent = make_agent(algo, scenario, cfg, seed=seed)
    t0 = time.perf_counter()
    mode = resolve(learner)           # what "auto" gives here
    summary = run(agent, scenario=scenario, episodes=10**9, seed=seed, num_envs=num_envs, max_env_steps=steps,
                  learner=mode)
    ours_s = time.perf_counter() - t0
    ours = summary["env_steps"] / ours_s
    out: dict[str, Any] = {
        "algo": algo, "steps": steps, "num_envs": num_envs, "scenario": scenario,
        "torch_threads": torch.get_num_threads(), "learner": mode, "ours_steps_per_s": round(ours, 1),
        "ours_env_steps": summary["env_steps"], "ours_updates": agent.updates, "ours_wall_s": round(ours_s, 3),
        "sb3_steps_per_s": None, "ratio": None,
    }
    if vs_sb3:
        sb3, info = _sb3_dqn(algo, cfg, steps, num_envs, scenario, seed)
        out.update(sb3_steps_per_s=round(sb3, 1), ratio=round(ours / sb3, 2), sb3=info)
    return out


def _sb3_dqn(algo: str, cfg: Any, steps: int, num_envs: int, scenario: str, seed: int) -> tuple[float, dict]:
    try:
        import stable_baselines3 as sb3
        from stable_baselines3 import DQN
        from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack
    except ImportError as e:
        raise ValueError(f"--vs-sb3 needs stable-baselines3 (pip install stable-baselines3): {e}") from None
    import gymnasium as gym

    import uavnav.envs  # noqa: F401
    from uavnav.envs import ENV_ID

    hidden = list(getattr(cfg, "hidden", (400, 400))) if isinstance(getattr(cfg, "hidden", None), tuple) \
        else [400, 400]
    stack = int(getattr(cfg, "frame_stack", 1))
    env = DummyVecEnv([lambda: gym.make(ENV_ID, scenario=scenario, mode="training")])
    if stack > 1:
        env = VecFrameStack(env, n_stack=stack)
    every = num_envs * getattr(cfg, "train_every", 1)
    lr = getattr(cfg, "lr", getattr(cfg, "lr_avoid", 1e-3))
    model = DQN("MlpPolicy", env, learning_rate=lr, buffer_size=cfg.buffer_size,
                learning_starts=cfg.learning_starts, batch_size=cfg.batch_size if algo != "drqn" else 64,
                tau=1.0 - cfg.soft_update_keep, gamma=cfg.gamma, train_freq=(every, "step"), gradient_steps=1,
                target_update_interval=every, exploration_initial_eps=cfg.eps_start,
                exploration_final_eps=cfg.eps_final, exploration_fraction=0.5, max_grad_norm=cfg.grad_clip_norm,
                policy_kwargs={"net_arch": hidden}, seed=seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    dt = time.perf_counter() - t0
    env.close()
    info = {"version": sb3.__version__, "net_arch": hidden, "frame_stack": stack, "train_freq": every,
            "batch_size": model.batch_size, "buffer_size": cfg.buffer_size, "learning_rate": lr,
            "wall_s": round(dt, 3), "note": "SB3 DQN on the single env (DummyVecEnv of 1)"}
    return steps / dt, info
