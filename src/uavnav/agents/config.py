"""Typed hyper-parameters: one dataclass per algorithm, TOML in and out, every value validated.

Every field has a one-line docstring (the string right under it). :func:`from_mapping` builds a
config from a dict (TOML or JSON) and rejects unknown keys *naming them*, wrong types and values out
of range; :func:`load_toml` reads ``configs/algos/<algo>.toml``-style files. The defaults are the
paper's (Section 4.1) where it gives a number; ``docs/reconstruction.md, section 7`` says where not.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from uavnav.agents import registry


@dataclass
class CommonConfig:
    """What every algorithm shares (the paper: "hyper-parameters equal to those of Layered-RQN")."""

    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    batch_size: int = 64
    """Transitions per gradient step (DRQN: sequences per gradient step)."""
    buffer_size: int = 8100
    """Replay capacity in transitions (our reading of the paper's "size is 8100")."""
    learning_starts: int = 1000
    """Transitions stored before the first gradient step."""
    soft_update_keep: float = 0.95
    """Soft update ratio: after each gradient step target <- keep * target + (1 - keep) * eval."""
    huber_delta: float = 1.0
    """TD errors beyond this have their gradient clipped (Huber loss; Mnih et al.'s error clipping)."""
    grad_clip_norm: float = 10.0
    """Global gradient-norm clip per step (0 = off)."""
    eps_start: float = 0.3
    """Exploration probability at the first episode (paper: selection probability 0.3)."""
    eps_decay: float = 1e-3
    """Multiplicative decay per finished episode: eps_k = eps_start * (1 - eps_decay)^k (paper: "e-3")."""
    eps_final: float = 0.01
    """Floor of the exploration probability."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning (a positive scale changes no greedy policy)."""
    target_memory: bool = True
    """When the target is covered, feed the target dead-reckoned from its last seen offset and the flown headings."""
    torch_threads: int = 1
    """torch.set_num_threads during training (1 is fastest for these small nets on 2 cores)."""


@dataclass
class DQNConfig(CommonConfig):
    """DQN (Mnih et al. 2015): MLP Q-network over stacked frames, uniform replay, target network.

    Our defaults; the paper's settings are ``configs/algos/dqn-paper.toml`` (docs/findings.md, the baselines).
    """

    gamma: float = 0.9
    """Discount factor (paper: 0.99; ours: 0.9; docs/findings.md, the baselines)."""
    soft_update_keep: float = 0.995
    """Soft update ratio: after each gradient step target <- keep * target + (1 - keep) * eval (paper: 0.95)."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this before learning (paper: 1; a positive scale changes no greedy policy)."""
    lr: float = 3e-4
    """Adam learning rate (paper: 0.001, the rate of the Avoid and Acquire Networks)."""
    train_every: int = 1
    """Vector-env steps (each = num_envs frames) between gradient steps."""
    hidden: tuple[int, ...] = (400, 400)
    """Hidden layer widths of the MLP (about 0.19M parameters, like one 2x120 LSTM Q-network)."""
    frame_stack: int = 4
    """Observations stacked into the MLP input ("linearly stacking several obstacles states")."""
    double: bool = False
    """Double-DQN target: online argmax, target evaluation (True for DDQN)."""
    bearing_encoding: str = "cos_sin"
    """Target bearing in the network input: "angle" (bearing / pi, the paper's) or "cos_sin" (cos b, sin b)."""
    proximity: str = "obstacles"
    """Closeness term of the learning reward: "sensors" (the env's, walls included) or "obstacles" (d_obstacle)."""
    sensor_delta: bool = False
    """Append the readings' change since the last frame (num_sectors numbers) to every frame's input."""
    tracker_input: bool = True
    """Append the track front end's clearance of each heading (the input our Layered-RQN gets; agents/extras.py)."""
    tracker_tracks: int = 32
    """With tracker_input: tracks kept per env in the acting state (the nearest)."""
    tracker_clip: float = 20.0
    """With tracker_input: clearances are clipped to +-this many metres and divided by it."""
    tracker_veto: bool = True
    """With tracker_input: act on the best-valued heading the front end finds clear (Layered-RQN's veto)."""


@dataclass
class DDQNConfig(DQNConfig):
    """DDQN (van Hasselt et al. 2016): DQN with the double target."""

    double: bool = True
    """Double-DQN target: online argmax, target evaluation."""


@dataclass
class DPQNConfig(DQNConfig):
    """DPQN (Schaul et al. 2016): DQN with proportional prioritized replay."""

    alpha: float = 0.6
    """Priority exponent: P(i) = p_i^alpha / sum_k p_k^alpha."""
    beta_start: float = 0.4
    """Importance-sampling exponent at the first episode."""
    beta_episodes: int = 5000
    """Episodes over which beta is annealed linearly to 1."""
    priority_eps: float = 1e-6
    """Added to |TD error| so that no transition has zero priority."""


@dataclass
class DRQNConfig(CommonConfig):
    """DRQN (Hausknecht & Stone 2015): LSTM Q-network trained at episode ends on sequences from a zero state.

    Our defaults; the paper's settings are ``configs/algos/drqn-paper.toml`` (docs/findings.md, the baselines).
    """

    gamma: float = 0.9
    """Discount factor (paper: 0.99; ours: 0.9; docs/findings.md, the baselines)."""
    soft_update_keep: float = 0.995
    """Soft update ratio: after each gradient step target <- keep * target + (1 - keep) * eval (paper: 0.95)."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this before learning (paper: 1; a positive scale changes no greedy policy)."""
    lr: float = 3e-4
    """Adam learning rate (paper: 0.001, the rate of the Avoid and Acquire Networks)."""
    batch_size: int = 16
    """Sequences per gradient step."""
    hidden: int = 120
    """LSTM cells per layer (paper: 120)."""
    layers: int = 2
    """LSTM layers (paper: 2)."""
    seq_len: int = 40
    """Longest training sequence, frames (paper: historical trajectories limited to 40)."""
    frames_per_update: int = 16
    """Collected frames per gradient step (the per-frame learners: one per step of 16 envs), spent at episode ends."""
    bearing_encoding: str = "cos_sin"
    """Target bearing in the network input: "angle" (bearing / pi, the paper's) or "cos_sin" (cos b, sin b)."""
    proximity: str = "obstacles"
    """Closeness term of the learning reward: "sensors" (the env's, walls included) or "obstacles" (d_obstacle)."""
    sensor_delta: bool = False
    """Append the readings' change since the last frame (num_sectors numbers) to every frame's input."""
    tracker_input: bool = True
    """Append the track front end's clearance of each heading (the input our Layered-RQN gets; agents/extras.py)."""
    tracker_tracks: int = 32
    """With tracker_input: tracks kept per env in the acting state (the nearest)."""
    tracker_clip: float = 20.0
    """With tracker_input: clearances are clipped to +-this many metres and divided by it."""
    tracker_veto: bool = True
    """With tracker_input: act on the best-valued heading the front end finds clear (Layered-RQN's veto)."""


@dataclass
class LayeredRQNConfig(CommonConfig):
    """Layered-RQN (the paper): Avoid + Acquire LSTM Q-networks and a Packed Network that chooses between them."""

    train_every: int = 1
    """Vector-env steps (each = num_envs frames) between gradient steps."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (paper: 8100; the Avoid Network's dense labels are supervised data)."""
    lr_avoid: float = 1e-3
    """Adam learning rate of the Avoid Network (paper: 0.001)."""
    lr_acquire: float = 1e-3
    """Adam learning rate of the Acquire Network (paper: 0.001)."""
    lr_packed: float = 1e-4
    """Adam learning rate of the Packed Network (paper: 0.0001)."""
    hidden: int = 120
    """LSTM cells per layer of the Avoid and Acquire Networks (paper: 120)."""
    layers: int = 2
    """LSTM layers of the Avoid and Acquire Networks (paper: 2)."""
    packed_hidden: int = 64
    """LSTM cells per layer of the Packed Network (the paper gives no size; its task has 2 outputs)."""
    packed_layers: int = 2
    """LSTM layers of the Packed Network."""
    tau: int = 3
    """Lagging-reward window: the choice at frame t is judged over frames t .. t+tau-1 (paper: 3)."""
    zeta: float = 0.5
    """Lagging reward without a failure: zeta * (metres gained on the target) / (frames * speed) (paper: 0.5)."""
    packed_gamma: float = 0.0
    """Discount of the Packed Network's lagging rewards (they already look tau frames ahead)."""
    failure_punishment: float = 1.0
    """Lagging reward when a collision (or the boundary) happens in the window: minus this."""
    avoid_reward_offset: float = 0.0
    """Added to reward_avoid for the Avoid Network (4 = alpha keeps a terminal collision from looking cheap)."""
    avoid_reward_scale: float = 0.1
    """The Avoid Network's rewards (offset included) are multiplied by this, instead of by reward_scale."""
    explore_choice: bool = False
    """Explore the Packed Network's choice with its own epsilon coin (besides the heading's coin)."""
    avoid_gamma: float = 0.95
    """Discount of the Avoid Network (paper: 0.99 for all; avoiding is a task of a few frames)."""
    acquire_gamma: float = 0.99
    """Discount of the Acquire Network (paper: 0.99; 0.9 sharpens its heading choice, but did not raise SR)."""
    avoid_bootstrap_at_target: bool = True
    """The Avoid Network bootstraps through reaching the target (that ends the episode, not its safety task)."""
    avoid_continuing: bool = True
    """The Avoid Network bootstraps through every termination (validation goes on after a collision); offset 0."""
    avoid_unroll: int = 0
    """0: one-step Avoid updates (the paper); L > 0: unroll L frames from the stored state with BPTT (R2D2-style)."""
    avoid_sequences: int = 16
    """Sequences per Avoid update when avoid_unroll > 0 (each up to avoid_unroll frames)."""
    avoid_n_step: int = 1
    """The Avoid Network learns n-step returns (1 = the paper's one-step update); bootstraps from the stored state."""
    avoid_proximity: str = "obstacles"
    """Avoid closeness term: "sensors" (the env's, walls included) or "obstacles" (walls keep their penalty)."""
    avoid_prioritized: bool = False
    """The Avoid Network samples its batches by proportional priority |TD error| (collisions are rare events)."""
    avoid_priority_alpha: float = 0.6
    """Priority exponent of the Avoid Network's sampling (Schaul et al.: 0.6)."""
    avoid_priority_beta: float = 0.5
    """Importance-sampling exponent of the Avoid Network's prioritized batches (weights act inside its loss)."""
    heading_head: bool = True
    """Avoid and Acquire Networks score each heading with one shared head on the frame rolled to it (nets.py)."""
    sensor_delta: bool = True
    """Append the 16 rangefinder readings' change since the previous frame to every network's input (34 numbers)."""
    history: int = 0
    """Past frames appended to every network's input: their readings and the headings flown then (0: none)."""
    avoid_critic: str = "truth"
    """Avoid Network's task: "td" (Q-learning on its reward), "truth" (heading safe: look-ahead), "track" (distil)."""
    safety_horizon: int = 5
    """Frames of holding a heading that the "truth" labels look ahead (the simulator's true future)."""
    safety_unsafe_weight: float = 10.0
    """Loss weight of "unsafe" labels in the "truth" critic's cross-entropy (they are rare)."""
    boxed_weight: float = 1.0
    """Loss weight of frames where the front end finds no heading clear ("truth" critic, tracker_input; 1: none)."""
    packed_sees_avoid: bool = False
    """The Packed Network also sees the Avoid Network's verdict on the Acquire Network's heading (2 inputs)."""
    tracker_input: bool = True
    """Append track's clearance of each heading (clipped, scaled like safety_clip) to every network's input."""
    tracker_tracks: int = 32
    """Tracks the tracker front end keeps per env in the acting state (the nearest ones)."""
    safety_clip: float = 20.0
    """The "track" critic learns track's clearance of each heading clipped to +-this many metres, divided by it."""
    tracker_veto: bool = True
    """With tracker_input: a heading is safe only if the front end's clearance is > 0 too (it vetoes the verdict)."""
    fusion: str = "verdict"
    """Who picks the heading: "packed" (the Packed Network, the paper) or "verdict" (Acquire's unless Avoid objects)."""


CONFIG_CLASSES: dict[str, type[CommonConfig]] = {name: registry.config_class(name) for name in registry.ALGOS}
"""Algorithm name -> its config class (from ``uavnav.agents.registry``)."""


# ------------------------------------------------------------------------------------- validation
_POSITIVE_INT = {"batch_size", "buffer_size", "train_every", "frame_stack", "beta_episodes", "hidden", "layers",
                 "seq_len", "packed_hidden", "packed_layers", "tau", "torch_threads", "frames_per_update",
                 "avoid_n_step", "avoid_sequences", "safety_horizon", "tracker_tracks"}
_UNIT = {"gamma", "avoid_gamma", "acquire_gamma", "avoid_priority_alpha", "avoid_priority_beta",
         "packed_gamma", "soft_update_keep", "eps_start", "eps_final", "eps_decay",
         "beta_start"}
_POSITIVE = {"lr", "reward_scale", "avoid_reward_scale", "lr_avoid", "lr_acquire", "lr_packed", "huber_delta",
             "safety_unsafe_weight", "safety_clip", "tracker_clip", "boxed_weight"}
_NONNEG = {"avoid_unroll", "grad_clip_norm", "zeta", "failure_punishment", "avoid_reward_offset", "alpha",
           "priority_eps", "learning_starts", "history"}


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> its one-line docstring (read from the class source, once a class)."""
    return dict(_field_docs(cls))


@functools.cache
def _field_docs(cls: type) -> dict[str, str]:
    import ast
    import inspect

    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for a, b in zip(body, body[1:]):
            if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                    and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
                docs[a.target.id] = b.value.value
    return docs


def _convert(name: str, hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"config key {name!r} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ValueError(f"config key {name!r} must be an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"config key {name!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"config key {name!r} must be finite, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"config key {name!r} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) == 0:
            raise ValueError(f"config key {name!r} must be a non-empty list of integers, got {value!r}")
        out = tuple(_convert(name, int, v) for v in value)
        if any(v < 1 for v in out):
            raise ValueError(f"config key {name!r} must hold positive integers, got {value!r}")
        return out
    raise TypeError(f"unsupported config type {hint!r} for {name}")


AVOID_PROXIMITY = ("sensors", "obstacles")
AVOID_CRITICS = ("td", "truth", "track")
"""Values of ``avoid_critic`` (see ``layered_rqn.py``)."""
FUSIONS = ("packed", "verdict")
"""Values of ``fusion``: the Packed Network's choice (the paper) or the Avoid Network's verdict."""
BEARING_ENCODINGS = ("angle", "cos_sin")
"""Values of ``bearing_encoding`` (``features.BEARING_ENCODINGS``)."""


def check_ranges(cfg: Any, positive_int: set[str] = _POSITIVE_INT, unit: set[str] = _UNIT,
                 positive: set[str] = _POSITIVE, nonneg: set[str] = _NONNEG) -> None:
    """Check each field named in a set against its range (tuples: non-empty, positive); ValueError naming it."""
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, tuple):
            if not v or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in v):
                raise ValueError(f"config key {f.name!r} must be a non-empty list of positive integers, got {v!r}")
            continue
        if f.name in positive_int and v < 1:
            raise ValueError(f"config key {f.name!r} must be >= 1, got {v!r}")
        if f.name in unit and not 0.0 <= v <= 1.0:
            raise ValueError(f"config key {f.name!r} must be in [0, 1], got {v!r}")
        if f.name in positive and not v > 0.0:
            raise ValueError(f"config key {f.name!r} must be > 0, got {v!r}")
        if f.name in nonneg and v < 0:
            raise ValueError(f"config key {f.name!r} must be >= 0, got {v!r}")


def validate(cfg: CommonConfig) -> CommonConfig:
    """Check every value's range; raise ValueError naming the field."""
    check_ranges(cfg)
    if cfg.eps_final > cfg.eps_start:
        raise ValueError(f"eps_final ({cfg.eps_final}) must be <= eps_start ({cfg.eps_start})")
    if isinstance(cfg, LayeredRQNConfig) and cfg.avoid_proximity not in AVOID_PROXIMITY:
        raise ValueError(f"config key 'avoid_proximity' must be one of {', '.join(AVOID_PROXIMITY)}, "
                         f"got {cfg.avoid_proximity!r}")
    if isinstance(cfg, LayeredRQNConfig) and cfg.packed_sees_avoid and cfg.packed_gamma != 0.0:
        raise ValueError("config key 'packed_sees_avoid' needs packed_gamma = 0 (the Packed Network's target is "
                         f"then the lagging reward itself), got packed_gamma = {cfg.packed_gamma}")
    if isinstance(cfg, LayeredRQNConfig) and cfg.avoid_critic not in AVOID_CRITICS:
        raise ValueError(f"config key 'avoid_critic' must be one of {', '.join(AVOID_CRITICS)}, "
                         f"got {cfg.avoid_critic!r}")
    if isinstance(cfg, LayeredRQNConfig) and cfg.avoid_critic != "td":
        for key, off in (("avoid_n_step", 1), ("avoid_prioritized", False)):
            if getattr(cfg, key) != off:
                raise ValueError(f"config key {key!r} only applies to avoid_critic = 'td' (the Avoid Network's "
                                 f"TD updates); with avoid_critic = {cfg.avoid_critic!r} set it to {off!r}")
    if isinstance(cfg, LayeredRQNConfig):
        _check_fusion(cfg)
        _check_avoid_updates(cfg)
    if isinstance(cfg, (DQNConfig, DRQNConfig)) and cfg.proximity not in AVOID_PROXIMITY:
        raise ValueError(f"config key 'proximity' must be one of {', '.join(AVOID_PROXIMITY)}, got {cfg.proximity!r}")
    if isinstance(cfg, (DQNConfig, DRQNConfig)) and cfg.bearing_encoding not in BEARING_ENCODINGS:
        raise ValueError(f"config key 'bearing_encoding' must be one of {', '.join(BEARING_ENCODINGS)}, "
                         f"got {cfg.bearing_encoding!r}")
    if isinstance(cfg, (DQNConfig, DRQNConfig)) and cfg.tracker_veto and not cfg.tracker_input:
        raise ValueError("config key 'tracker_veto' needs tracker_input = true (the veto reads the front end's "
                         "clearances), got tracker_input = false")
    if cfg.batch_size > cfg.buffer_size:
        raise ValueError(f"config key 'batch_size' ({cfg.batch_size}) must be at most buffer_size "
                         f"({cfg.buffer_size}): a batch is drawn from the replay, which never holds more than "
                         "buffer_size transitions")
    if isinstance(cfg, DRQNConfig) and cfg.batch_size * cfg.seq_len > cfg.buffer_size:
        raise ValueError(f"buffer_size ({cfg.buffer_size}) must hold at least batch_size * seq_len frames "
                         f"({cfg.batch_size} * {cfg.seq_len} = {cfg.batch_size * cfg.seq_len})")
    return cfg


def _default(cls: type, name: str) -> Any:
    """The default value of field ``name`` of dataclass ``cls``."""
    return next(f.default for f in fields(cls) if f.name == name)


def _check_avoid_updates(cfg: LayeredRQNConfig) -> None:
    """The Avoid Network's update options that another option makes void (layered_rqn.py ``update``): an error
    naming both fields, never silently ignored. Only settings the defaults never produce are refused."""
    if cfg.avoid_unroll > 0:
        # update() takes the unrolled path first: uniform sequences, no IS weights, no priority updates, 1-step TD
        if cfg.avoid_prioritized:
            raise ValueError(f"config key 'avoid_prioritized' = true does nothing with avoid_unroll = "
                             f"{cfg.avoid_unroll}: the unrolled Avoid updates sample their sequences uniformly "
                             "(no importance weights, no priority updates); set avoid_prioritized = false or "
                             "avoid_unroll = 0")
        if cfg.avoid_n_step != 1:
            raise ValueError(f"config key 'avoid_n_step' = {cfg.avoid_n_step} does nothing with avoid_unroll = "
                             f"{cfg.avoid_unroll}: the unrolled Avoid updates bootstrap one frame ahead; set "
                             "avoid_n_step = 1 or avoid_unroll = 0")
    elif cfg.avoid_sequences != _default(LayeredRQNConfig, "avoid_sequences"):
        raise ValueError(f"config key 'avoid_sequences' = {cfg.avoid_sequences} only applies with avoid_unroll > 0 "
                         "(the sequences of the unrolled Avoid updates); with avoid_unroll = 0 leave it at "
                         f"{_default(LayeredRQNConfig, 'avoid_sequences')}")
    if cfg.avoid_continuing and not cfg.avoid_bootstrap_at_target:
        raise ValueError("config key 'avoid_bootstrap_at_target' = false does nothing with avoid_continuing = true "
                         "(the Avoid Network then bootstraps through every termination); set avoid_continuing = "
                         "false or avoid_bootstrap_at_target = true")


def _check_fusion(cfg: LayeredRQNConfig) -> None:
    """``fusion`` and the fields it makes meaningless (an error naming both, never silently ignored)."""
    if cfg.boxed_weight != 1.0 and not (cfg.tracker_input and cfg.avoid_critic == "truth"):
        raise ValueError("config key 'boxed_weight' needs tracker_input = true and avoid_critic = 'truth' (it weights "
                         f"the frames the front end finds boxed in), got tracker_input = "
                         f"{str(cfg.tracker_input).lower()}, avoid_critic = {cfg.avoid_critic!r}")
    if cfg.tracker_veto and not (cfg.tracker_input and cfg.avoid_critic != "td"):
        raise ValueError("config key 'tracker_veto' needs tracker_input = true and a dense avoid_critic ('truth' or "
                         f"'track'), got tracker_input = {str(cfg.tracker_input).lower()}, avoid_critic = "
                         f"{cfg.avoid_critic!r}; set tracker_veto = false")
    if cfg.fusion not in FUSIONS:
        raise ValueError(f"config key 'fusion' must be one of {', '.join(FUSIONS)}, got {cfg.fusion!r}")
    if cfg.fusion != "verdict":
        return
    if cfg.avoid_critic == "td":
        raise ValueError("config key 'fusion' = 'verdict' needs a dense avoid_critic ('truth' or 'track': the "
                         "verdict is the Avoid Network's safety of a heading), got avoid_critic = 'td'")
    for key, off in (("packed_sees_avoid", False), ("explore_choice", False)):
        if getattr(cfg, key) != off:
            raise ValueError(f"config key {key!r} only applies to the Packed Network's choice (fusion = 'packed'); "
                             f"with fusion = 'verdict' set it to {str(off).lower()}")


SAVED_BEFORE: dict[str, dict[str, Any]] = {
    "layered-rqn": {"avoid_unroll": 0, "avoid_sequences": 16,
                    "avoid_n_step": 1, "avoid_continuing": False, "avoid_proximity": "sensors",
                    "avoid_prioritized": False, "heading_head": False, "sensor_delta": False,
                    "history": 0, "avoid_critic": "td", "tracker_input": False, "packed_sees_avoid": False,
                    "fusion": "packed", "tracker_veto": False, "acquire_gamma": 0.99},
    **{algo: {"bearing_encoding": "angle", "proximity": "sensors", "sensor_delta": False, "tracker_input": False,
              "tracker_veto": False} for algo in registry.with_network("stack", "lstm")},
}
"""Fields added after models were first saved, with the value those models were trained with: a saved
config.json without them means these (never today's defaults, which would build a different network)."""


def saved_config(algo: str, values: dict[str, Any]) -> CommonConfig:
    """The config of a saved model's config.json (fields it predates take the value it was trained with)."""
    return from_mapping(algo, {**SAVED_BEFORE.get(algo, {}), **values})


def from_mapping(algo: str, values: dict[str, Any] | None = None) -> CommonConfig:
    """The config of ``algo`` with ``values`` applied; unknown keys raise ValueError naming them."""
    cls = config_class(algo)
    values = dict(values or {})
    if "algo" in values:
        named = values.pop("algo")
        if named != algo:
            raise ValueError(f"the config is for algo {named!r}, not {algo!r}")
    hints = typing.get_type_hints(cls)
    known = [f.name for f in fields(cls)]
    unknown = sorted(k for k in values if k not in known)
    if unknown:
        raise ValueError(f"unknown config key(s) for {algo}: {', '.join(unknown)}; allowed: {', '.join(known)}")
    kwargs = {k: _convert(k, hints[k], v) for k, v in values.items()}
    return validate(cls(**kwargs))


def config_class(algo: str) -> type[CommonConfig]:
    """The config class of ``algo``; ValueError for an unknown algorithm."""
    return CONFIG_CLASSES[registry.info(algo, "uavnav").name]


def load_toml(algo: str, path: str | Path) -> CommonConfig:
    """Read a TOML config file for ``algo`` (keys at the top level; an optional ``algo = "..."`` must match)."""
    from uavnav.sim.scenarios import read_toml

    p = Path(path)
    data = read_toml(p, "config file")
    try:
        return from_mapping(algo, data)
    except ValueError as e:
        raise ValueError(f"config file {str(p)!r}: {e}") from None


def to_dict(cfg: CommonConfig) -> dict[str, Any]:
    """Plain dict (TOML/JSON friendly: tuples become lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}


def to_toml(algo: str, cfg: CommonConfig, header: str = "") -> str:
    """TOML text of ``cfg`` with each field's docstring as a comment above it."""
    import tomli_w

    docs = field_docs(type(cfg))
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    lines.append(tomli_w.dumps({"algo": algo}).strip())
    for k, v in to_dict(cfg).items():
        lines.append("")
        if k in docs:
            lines.append(f"# {docs[k]}")
        lines.append(tomli_w.dumps({k: v}).strip())
    return "\n".join(lines) + "\n"


def merged(cfg: CommonConfig, **changes: Any) -> CommonConfig:
    """A validated copy of ``cfg`` with some fields changed."""
    return validate(dataclasses.replace(cfg, **changes))


__all__ = ["CommonConfig", "DQNConfig", "DDQNConfig", "DPQNConfig", "DRQNConfig", "LayeredRQNConfig",
           "CONFIG_CLASSES", "from_mapping", "load_toml", "to_dict", "to_toml", "validate", "field_docs",
           "config_class", "merged"]
