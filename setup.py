"""Build step: ship the top-level configs/ and models/ inside the package (uavnav/_data/), see uavnav.paths.

Everything else is declared in pyproject.toml. The folders stay where they are in the checkout (tests, docs
and the README point at them); a non-editable build copies them into the build tree, so the wheel holds
uavnav/_data/configs/** and uavnav/_data/models/**. An editable install copies nothing: uavnav.paths finds
the checkout's own folders. MANIFEST.in puts them in the sdist, so a wheel built from it has them too.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
DATA_FOLDERS = ("configs", "models")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.tmp", ".*")


class BuildPyWithData(build_py):
    """build_py that also copies configs/ and models/ into <build_lib>/uavnav/_data/."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        dest = Path(self.build_lib) / "uavnav" / "_data"
        for name in DATA_FOLDERS:
            src = HERE / name
            if not src.is_dir():
                raise SystemExit(f"setup.py: {src} is missing: the wheel would ship without its {name}/")
            shutil.rmtree(dest / name, ignore_errors=True)
            shutil.copytree(src, dest / name, ignore=IGNORE)


setup(cmdclass={"build_py": BuildPyWithData})
