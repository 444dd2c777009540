"""Where uavnav's project data lives: ``configs/`` (experiments, algos, scenarios) and ``models/``.

Two layouts, one answer (:func:`data_root`):

- a source checkout (an editable install, the tests, CI): the checkout's own top-level ``configs/`` and
  ``models/`` folders, found from this file (``src/uavnav/paths.py`` -> the folder holding ``pyproject.toml``);
- an installed wheel (``pip install .``): the copies shipped inside the package as package data,
  ``uavnav/_data/configs`` and ``uavnav/_data/models`` (``setup.py``'s ``build_py`` copies them in), found
  through :mod:`importlib.resources`.

Paths a user gives (``--config configs/algos/dqn-paper.toml``, ``--scenario configs/scenarios/dense-fast.toml``,
``--model models/layered-rqn-mixed``, an experiment's ``train.variants``) go through :func:`resolve`: a path that
exists as given (relative to the current directory) is used as given, exactly as before; a relative path that
starts with ``configs/`` or ``models/`` and does not exist there, but does under :func:`data_root`, resolves
there. So the paths in the README and in the experiment TOMLs work from any directory, installed or not.

Outputs are not data: :func:`work_root` is where ``runs/`` and ``docs/results/`` go by default (the checkout,
or the current directory for an installed package).

This module imports nothing from uavnav, so every layer may use it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DATA_FOLDERS = ("configs", "models")
"""The top-level folders of project data (shipped in the wheel under ``uavnav/_data/``)."""
PACKAGE_DATA_NAME = "_data"
"""The folder inside the installed package that holds the copies of :data:`DATA_FOLDERS`."""

_PACKAGE_DIR = Path(__file__).resolve().parent
CHECKOUT_ROOT: Path | None = _PACKAGE_DIR.parents[1] if _PACKAGE_DIR.parent.name == "src" else None
"""The source checkout this package would be imported from (``src/uavnav`` -> ``..``); it counts as a checkout
only if it holds ``pyproject.toml`` and ``configs/experiments/`` (:func:`checkout_root`)."""
PACKAGE_DATA: Path | None = None
"""The packaged data folder; None: ``importlib.resources.files("uavnav") / "_data"`` (:func:`package_data_root`)."""


def checkout_root() -> Path | None:
    """The source checkout's root folder when uavnav runs from one (editable install, tests), else None."""
    root = CHECKOUT_ROOT
    if root is not None and (root / "pyproject.toml").is_file() and (root / "configs" / "experiments").is_dir():
        return root
    return None


def package_data_root() -> Path:
    """The folder of data shipped inside the installed package (it may be absent in a checkout)."""
    if PACKAGE_DATA is not None:
        return Path(PACKAGE_DATA)
    res = resources.files(__package__ or "uavnav").joinpath(PACKAGE_DATA_NAME)
    return Path(str(res))          # wheels install unzipped: the traversable is a plain folder


def data_root() -> Path:
    """The folder holding ``configs/`` and ``models/``: the checkout's root, else the packaged data folder.

    It is not checked here (a command line's defaults are built from it); the functions that list or load
    data name the folder in their errors.
    """
    return checkout_root() or package_data_root()


def configs_dir(kind: str | None = None) -> Path:
    """``configs/`` (or ``configs/<kind>``: ``experiments``, ``algos``, ``scenarios``) under :func:`data_root`."""
    d = data_root() / "configs"
    return d / kind if kind else d


def experiments_dir() -> Path:
    """The folder of the experiment TOMLs (``configs/experiments``)."""
    return configs_dir("experiments")


def experiment_names() -> list[str]:
    """The experiments found in :func:`experiments_dir` (sorted); ValueError naming the folder if there are none."""
    d = experiments_dir()
    names = sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []
    if not names:
        raise ValueError(f"no experiment files in {str(d)!r} (not a source checkout, and the installed package "
                         f"ships no configs: rebuild it with `pip install .` from the source tree)")
    return names


def models_dir() -> Path:
    """The folder of the shipped models (``models/``)."""
    return data_root() / "models"


def model_dir(name: str) -> Path:
    """The shipped model ``name`` (e.g. ``layered-rqn-mixed``); it may not exist (callers say so)."""
    return models_dir() / name


def resolve(path: str | Path) -> Path:
    """A user's path to a config, scenario, experiment or model: as given if it exists (relative paths against
    the current directory); else, for a relative path starting with ``configs/`` or ``models/``, the same path
    under :func:`data_root` if that exists; else as given (the caller's error names it)."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    if p.parts and p.parts[0] in DATA_FOLDERS:
        q = data_root() / p
        if q.exists():
            return q
    return p


def work_root() -> Path:
    """Where outputs go by default (``runs/``, ``docs/results/``): the checkout's root, else the current directory."""
    return checkout_root() or Path.cwd()


__all__ = ["DATA_FOLDERS", "checkout_root", "package_data_root", "data_root", "configs_dir", "experiments_dir",
           "experiment_names", "models_dir", "model_dir", "resolve", "work_root"]
