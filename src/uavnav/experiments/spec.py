"""The paper's experiments as data: TOML files under configs/experiments/, validated into an Experiment.

A file declares what to train (algorithms x seeds on one scenario), what to evaluate (planners and the
trained models, on settings = scenario overrides), and which report turns the results into figures and
a section of docs/RESULTS.md. A ``[*.quick]`` table overrides fields for ``--quick``.

    name = "table3"                 # also the report that renders it
    title = "..."
    [train]
    algos = ["dqn", "layered-rqn"]
    scenario = "mixed"
    seeds = [0, 1, 2]
    episodes = 3000
    [train.quick]
    episodes = 20
    [evaluate]
    scenario = "mixed"
    mode = "validation"
    episodes = 150
    seed = 0
    policies = ["greedy", "vo"]
    settings = [{}]                 # scenario overrides, one evaluation per setting
    record = false                  # also keep trajectories (figures of single episodes)
    [swarm]                         # airspaces of N UAVs (uavnav.eval.swarm; the `swarm` report)
    episodes = 100                  # airspaces per (method, setting, N, share range)
    uavs = [1, 2, 4, 8]
    share_ranges = ["none", 200.0, "inf"]   # for the policies that use shared echoes
    policies = ["track", "vo"]
    [[swarm.scenarios]]             # settings: name, scenario, overrides, models
    name = "mixed"
    scenario = "mixed"
    models = {layered-rqn = "models/layered-rqn-mixed"}
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from typing import Any

from uavnav import paths

REPORTS = ("fig5", "table2", "fig6", "fig7", "table3", "fig8", "smoke", "swarm")


@dataclass(frozen=True)
class TrainSpec:
    """Which agents to train for an experiment."""

    algos: tuple[str, ...] = ()
    """Algorithms (uavnav train --algo)."""
    scenario: str = "convergence"
    """Training scenario."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds: every seed is trained and reported (mean and CI), none is chosen."""
    episodes: int = 1000
    """Training episodes per run."""
    num_envs: int = 0
    """Worlds stepped together while training (0: the algorithm's default)."""
    variants: dict = field(default_factory=dict)
    """Named variants trained beside ``algos``: {name = "configs/algos/X.toml"} (the file's ``algo`` key)."""
    variant_seeds: tuple[int, ...] = ()
    """Training seeds of the variants (empty: ``seeds``)."""
    peers: tuple[str, ...] = ()
    """Peers from the ecosystem trained beside ``algos`` on the same frame budget (sb3-*: needs ``.[peers]``)."""
    peer_seeds: tuple[int, ...] = ()
    """Training seeds of the peers (empty: ``seeds``)."""
    eval_every: int = 0
    """Validation evaluations every this many training episodes into the run's evals.csv (0: none)."""
    eval_episodes: int = 150
    """Episodes of each evaluation during training."""
    eval_seed: int = 0
    """Evaluation seed of the evaluations during training (they select nothing: the last model is the one used)."""
    uavs: int = 0
    """0: every run trains one UAV alone; N: in the swarm (``uavnav train --uavs N``), every UAV of respawning
    airspaces of N UAVs a row of the batch; an experiment with a ``[swarm]`` table then flies the models there."""
    share_range: Any = None
    """With ``uavs``: the share range of the training (``uavnav train --share-range``): "none" (or absent), metres
    or "inf"."""


@dataclass(frozen=True)
class EvalSpec:
    """What to evaluate and how."""

    scenario: str = "mixed"
    """Evaluation scenario (the trained models' scenario may differ: Fig. 8)."""
    mode: str = "validation"
    """'validation' (the paper's protocol: collisions counted, episode goes on) or 'training'."""
    episodes: int = 150
    """Episodes per (policy, setting)."""
    seed: int = 0
    """Evaluation seed (episodes use seeds >= 1,000,000, disjoint from training)."""
    policies: tuple[str, ...] = ()
    """Planners evaluated beside the trained models."""
    settings: tuple[dict, ...] = ({},)
    """Scenario overrides; one evaluation per setting (Fig. 8's sweeps)."""
    record: bool = False
    """Keep trajectories and snapshots (figures of single episodes)."""
    planner_args: dict = field(default_factory=dict)
    """Per-planner constructor arguments, e.g. {oracle = {beam = 32}}."""


@dataclass(frozen=True)
class SwarmSpec:
    """Airspaces of N UAVs flown by planners and shipped models (:func:`uavnav.eval.swarm.run_swarm_episodes`)."""

    episodes: int = 100
    """Airspaces per (method, setting, N, share range); the indicators are per UAV-episode."""
    seed: int = 0
    """Evaluation seed (airspace k is reset as evaluation episode k)."""
    mode: str = "validation"
    """'validation' (collisions counted) or 'training'."""
    uavs: tuple[int, ...] = (1, 2, 4, 8)
    """UAVs per airspace."""
    share_ranges: tuple = ("none",)
    """Share ranges flown by the policies that use shared echoes (``uses_shared``): "none", metres or "inf"; every
    other policy ignores the echoes and flies "none" only, as does every policy with one UAV."""
    policies: tuple[str, ...] = ()
    """Planners; one not registered in this checkout is left out (the report says so)."""
    scenarios: tuple[dict, ...] = ()
    """Settings: tables of ``name``, ``scenario``, ``overrides`` (scenario fields) and ``models`` ({method = model
    directory}, flown on that setting)."""


@dataclass(frozen=True)
class Experiment:
    """One experiment of the paper: training runs, evaluations, and the report that renders them."""

    name: str
    """Experiment and report name (fig5, table2, fig6, fig7, table3, fig8, smoke)."""
    title: str = ""
    """Heading of its section in RESULTS.md."""
    train: TrainSpec | None = None
    """Training runs (None: planners only)."""
    evaluate: EvalSpec | None = None
    """Evaluations (None: training curves only)."""
    swarm: SwarmSpec | None = None
    """Evaluations of airspaces of N UAVs (None: none)."""


def _build(cls: type, data: dict, where: str) -> Any:
    allowed = {f.name: f for f in fields(cls)}
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k not in allowed:
            raise ValueError(f"{where}: unknown key {k!r}; allowed keys: {', '.join(allowed)}")
        default = getattr(cls(), k) if cls is not Experiment else None
        if isinstance(default, tuple):
            if not isinstance(v, list):
                raise ValueError(f"{where}.{k} must be a list, got {v!r}")
            v = tuple(v)
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise ValueError(f"{where}.{k} must be true or false, got {v!r}")
        elif isinstance(default, int):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{where}.{k} must be a non-negative integer, got {v!r}")
        elif isinstance(default, str) and not isinstance(v, str):
            raise ValueError(f"{where}.{k} must be a string, got {v!r}")
        elif isinstance(default, dict) and not isinstance(v, dict):
            raise ValueError(f"{where}.{k} must be a table, got {v!r}")
        kw[k] = v
    return cls(**kw)


def variant_algo(name: str, path: Any, where: str = "train.variants") -> str:
    """The algorithm of variant ``name`` (its config file is loaded and checked)."""
    from uavnav.agents import ALGOS
    from uavnav.agents import config as C

    if name in ALGOS:
        raise ValueError(f"{where}: variant name {name!r} is an algorithm's name; choose another")
    if not isinstance(path, str):
        raise ValueError(f"{where}.{name} must be the path of an algorithm TOML file, got {path!r}")
    try:
        algo = tomllib.loads(paths.resolve(path).read_text()).get("algo")
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{where}.{name}: cannot read {path!r}: {e}") from None
    if algo not in ALGOS:
        raise ValueError(f"{where}.{name}: {path!r} must name its algorithm (algo = one of {', '.join(ALGOS)})")
    C.load_toml(algo, path)
    return algo


def _validate(exp: Experiment) -> None:
    from uavnav.planners import PLANNERS
    from uavnav.sim.scenarios import make_scenario

    if exp.name not in REPORTS:
        raise ValueError(f"experiment name {exp.name!r} is not allowed; choose one of {', '.join(REPORTS)}")
    if exp.train is not None:
        from uavnav.agents import ALGOS

        for a in exp.train.algos:
            if a not in ALGOS:
                raise ValueError(f"{exp.name}: train.algos: unknown algorithm {a!r}; allowed: {', '.join(ALGOS)}")
        for name, path in exp.train.variants.items():
            variant_algo(name, path, where=f"{exp.name}: train.variants")
        from uavnav.agents import PEER_ALGOS

        for a in exp.train.peers:
            if a not in PEER_ALGOS:
                raise ValueError(f"{exp.name}: train.peers: unknown peer {a!r}; allowed: {', '.join(PEER_ALGOS)}")
        make_scenario(exp.train.scenario)
        if exp.train.episodes < 1:
            raise ValueError(f"{exp.name}: train.episodes must be >= 1")
        if exp.train.uavs:
            from uavnav.experiments.swarm import share_value
            from uavnav.swarm.world import check_num_uavs

            check_num_uavs(exp.train.uavs, make_scenario(exp.train.scenario))
            share_value("none" if exp.train.share_range is None else exp.train.share_range, f"{exp.name}: train")
        elif exp.train.share_range is not None:
            raise ValueError(f"{exp.name}: train.share_range needs train.uavs (the UAVs of one airspace share)")
        if exp.train.eval_every < 0 or exp.train.eval_episodes < 1:
            raise ValueError(f"{exp.name}: train.eval_every must be >= 0 and train.eval_episodes >= 1, got "
                             f"{exp.train.eval_every} and {exp.train.eval_episodes}")
    if exp.evaluate is not None:
        ev = exp.evaluate
        for p in ev.policies:
            if p not in PLANNERS:
                raise ValueError(f"{exp.name}: evaluate.policies: unknown planner {p!r}; "
                                 f"allowed: {', '.join(PLANNERS)}")
        for s in ev.settings:
            if not isinstance(s, dict):
                raise ValueError(f"{exp.name}: evaluate.settings must be a list of tables, got {s!r}")
            make_scenario(ev.scenario, **s)
        if ev.mode not in ("training", "validation"):
            raise ValueError(f"{exp.name}: evaluate.mode must be 'training' or 'validation', got {ev.mode!r}")
        if ev.episodes < 1:
            raise ValueError(f"{exp.name}: evaluate.episodes must be >= 1")
    if exp.swarm is not None:
        from uavnav.experiments.swarm import validate

        validate(exp.swarm, f"{exp.name}: swarm")


def parse(data: dict, quick: bool = False, where: str = "experiment") -> Experiment:
    """An Experiment from a TOML dict (``quick``: apply the ``[train.quick]``/``[evaluate.quick]`` tables)."""
    data = dict(data)
    parts: dict[str, Any] = {}
    for key, cls in (("train", TrainSpec), ("evaluate", EvalSpec), ("swarm", SwarmSpec)):
        if key in data:
            table = dict(data.pop(key))
            q = table.pop("quick", {})
            if not isinstance(q, dict):
                raise ValueError(f"{where}.{key}.quick must be a table")
            parts[key] = _build(cls, {**table, **q} if quick else table, f"{where}.{key}")
    for k in data:
        if k not in ("name", "title"):
            raise ValueError(f"{where}: unknown key {k!r}; allowed keys: name, title, train, evaluate, swarm")
    if "name" not in data:
        raise ValueError(f"{where}: missing key 'name'")
    exp = Experiment(name=data["name"], title=data.get("title", ""), **parts)
    _validate(exp)
    return exp


def load(name_or_path: str, quick: bool = False) -> Experiment:
    """Load configs/experiments/<name>.toml (or a path to a TOML file)."""
    p = paths.resolve(name_or_path)
    if p.suffix != ".toml":
        p = paths.experiments_dir() / f"{name_or_path}.toml"
        if not p.is_file():
            known = paths.experiment_names()
            raise ValueError(f"unknown experiment {name_or_path!r}; choose one of {', '.join(known)}")
    if not p.is_file():
        raise ValueError(f"experiment file {str(p)!r} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"experiment file {str(p)!r} is not valid TOML: {e}") from e
    return parse(data, quick=quick, where=p.name)
