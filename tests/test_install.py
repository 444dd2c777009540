"""`pip install .` gives a working uavnav: the wheel ships configs/ and models/, and uavnav.paths finds them.

The wheel is built offline from a copy of the checkout (`pip wheel . --no-deps --no-build-isolation`, about
20-40 s on a busy 2-core machine); the path tests fake an installed package by pointing uavnav.paths at a
missing checkout and a copy of the data. scripts/check_install.sh is the end-to-end run (install, then
`uavnav reproduce smoke --quick` and `uavnav demo` from another directory).
"""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from uavnav import paths
from uavnav.cli import build_parser, main
from uavnav.experiments import spec

ROOT = Path(__file__).resolve().parents[1]
NOT_COPIED = shutil.ignore_patterns(".git", ".venv", "runs", "build", "dist", "tmp", "*.egg-info", "__pycache__",
                                    ".pytest_cache", ".ruff_cache", ".hypothesis", "*.pyc", "demo.gif")


def _shipped_files() -> list[str]:
    """What the wheel must hold under uavnav/_data/: every config TOML and every model's files."""
    rels = [p.relative_to(ROOT) for p in sorted((ROOT / "configs").rglob("*.toml"))]
    rels += [p.relative_to(ROOT) for p in sorted((ROOT / "models").glob("*/*")) if p.is_file()]
    return [rel.as_posix() for rel in rels]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built offline from a copy of the checkout (the checkout itself gets no build/ folder)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=NOT_COPIED)
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INDEX="1")
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                          "--no-index", "-q", "-w", str(tmp / "dist")], capture_output=True, text=True, env=env,
                         cwd=tmp, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    (whl,) = (tmp / "dist").glob("uavnav-*.whl")
    return whl


def test_the_wheel_ships_the_experiments_algos_scenarios_and_models(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    want = _shipped_files()
    assert {"configs/experiments/table3.toml", "configs/experiments/smoke.toml", "configs/algos/dqn-paper.toml",
            "configs/scenarios/dense-fast.toml", "models/layered-rqn-mixed/meta.json",
            "models/layered-rqn-mixed/weights.safetensors"} <= set(want)
    missing = [f for f in want if f"uavnav/_data/{f}" not in names]
    assert not missing, f"not in the wheel: {missing}"
    assert "uavnav/paths.py" in names and "uavnav/cli/__init__.py" in names
    assert not any(n.startswith(("tests/", "docs/", "runs/", "configs/", "models/")) for n in names)
    metas = {n for n in names if n.startswith("uavnav/_data/models/") and n.endswith("/meta.json")}
    assert len(metas) == len(list((ROOT / "models").glob("*/meta.json")))


def test_the_unpacked_wheel_finds_its_data_from_another_directory(wheel, tmp_path):
    """The wheel's own code, imported from outside the checkout, reads the configs and models it ships."""
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)        # a pure-Python wheel installed is its files unpacked
    work = tmp_path / "work"
    work.mkdir()
    code = ("import uavnav, uavnav.paths as P\n"
            "from uavnav import agents\n"
            "from uavnav.experiments import spec\n"
            "from uavnav.sim.scenarios import make_scenario\n"
            f"assert uavnav.__file__.startswith({str(site)!r}), uavnav.__file__\n"
            "assert P.checkout_root() is None and P.data_root().parts[-2:] == ('uavnav', '_data'), P.data_root()\n"
            "exp = spec.load('table3')\n"
            "assert all(P.resolve(v).is_file() for v in exp.train.variants.values())\n"
            "agents.load('models/layered-rqn-mixed')\n"
            "make_scenario('configs/scenarios/dense-fast.toml')\n"
            "print(' '.join(P.experiment_names()))\n")
    env = dict(os.environ, PYTHONPATH=str(site))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=work, env=env,
                         timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert {"smoke", "table3", "fig8"} <= set(res.stdout.split())
    assert list(work.iterdir()) == []


@pytest.fixture
def installed(tmp_path, monkeypatch) -> Path:
    """uavnav as if installed: no checkout, the data in a packaged folder, the current directory elsewhere."""
    data = tmp_path / "site" / "uavnav" / "_data"
    shutil.copytree(ROOT / "configs", data / "configs")
    shutil.copytree(ROOT / "models" / "layered-rqn-mixed", data / "models" / "layered-rqn-mixed")
    monkeypatch.setattr(paths, "CHECKOUT_ROOT", tmp_path / "no-checkout")
    monkeypatch.setattr(paths, "PACKAGE_DATA", data)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return data


def test_without_a_checkout_experiments_variants_models_and_configs_come_from_the_package(installed):
    from uavnav import agents
    from uavnav.agents import config as C
    from uavnav.experiments.jobs import plan
    from uavnav.sim.scenarios import make_scenario

    assert paths.checkout_root() is None and paths.data_root() == installed
    assert paths.work_root() == Path.cwd()
    exp = spec.load("table3")                          # validation reads every variant's config file
    assert exp.train.variants["dqn-paper"] == "configs/algos/dqn-paper.toml"
    assert paths.resolve("configs/algos/dqn-paper.toml") == installed / "configs" / "algos" / "dqn-paper.toml"
    trains, _ = plan(exp, Path("runs"))
    variant = next(j for j in trains if j["algo"] == "dqn-paper")
    assert variant["base_algo"] == "dqn"
    assert C.load_toml("dqn", variant["config"]) == C.load_toml("dqn", installed / "configs/algos/dqn-paper.toml")
    args = build_parser().parse_args(["demo"])         # demo's model lookup
    assert Path(args.model) == installed / "models" / "layered-rqn-mixed"
    assert agents.load(args.model).metadata["algo"] == "layered-rqn"
    assert agents.load("models/layered-rqn-mixed").metadata["algo"] == "layered-rqn"
    dense = make_scenario(str(ROOT / "configs" / "scenarios" / "dense-fast.toml"))
    assert make_scenario("configs/scenarios/dense-fast.toml") == dense
    with pytest.raises(ValueError, match="choose one of fig5, fig6, fig7, fig8, smoke, swarm, table2, table3"):
        spec.load("nope")


def test_a_path_that_exists_where_given_wins_over_the_packaged_one(installed):
    mine = Path("configs/algos/dqn-paper.toml")
    mine.parent.mkdir(parents=True)
    mine.write_text('algo = "dqn"\n')
    assert paths.resolve(mine) == mine and not paths.resolve(mine).is_absolute()
    assert paths.resolve("configs/algos/missing.toml") == Path("configs/algos/missing.toml")
    assert paths.resolve("dense-fast.toml") == Path("dense-fast.toml")        # only configs/ and models/


def test_a_package_without_its_data_is_an_error_naming_the_folder(installed, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(paths, "PACKAGE_DATA", tmp_path / "empty")
    with pytest.raises(ValueError, match="no experiment files in .*empty"):
        spec.load("smoke")
    assert main(["reproduce", "smoke", "--quick", "--runs", str(tmp_path / "r"), "--out", str(tmp_path / "o"),
                 "--results", str(tmp_path / "R.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no experiment files in" in err[0] and "empty" in err[0]


def test_from_the_checkout_paths_are_the_checkouts_own(monkeypatch):
    monkeypatch.chdir(ROOT)
    assert paths.checkout_root() == ROOT and paths.data_root() == ROOT and paths.work_root() == ROOT
    assert paths.experiments_dir() == ROOT / "configs" / "experiments"
    assert paths.model_dir("layered-rqn-mixed") == ROOT / "models" / "layered-rqn-mixed"
    assert paths.resolve("configs/algos/dqn-paper.toml") == Path("configs/algos/dqn-paper.toml")   # as today
    assert Path(build_parser().parse_args(["demo"]).model) == ROOT / "models" / "layered-rqn-mixed"


def test_reproduce_help_and_an_unknown_experiment_list_the_experiments(capsys):
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert all(n in out for n in ("fig5", "table2", "table3", "fig8", "smoke", "models"))
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "nope"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'nope'" in err and "table3" in err and "smoke" in err
    with pytest.raises(ValueError, match="unknown experiment 'nope'; choose one of fig5, .*table3"):
        spec.load("nope")
