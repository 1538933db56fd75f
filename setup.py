"""The wheel carries the shipped weights, their manifests and the configs as package data.

They live at the checkout's top level (``weights/``, ``configs/``), where commands, docs and
manifests name them; a wheel copies them into ``hybridnav/_shipped/`` so that
``hybridnav.shipped.shipped_path`` finds them from any folder. Candidates and training
notes stay in the repository: only the top-level files of each folder travel.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
PATTERNS = {"weights": ("*.pt", "*.json"), "configs": ("*.yaml",)}


class BuildPyWithShipped(build_py):
    """build_py, then the shipped files into the built package (not for editable installs,
    which find them in the checkout)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        dest = Path(self.build_lib) / "hybridnav" / "_shipped"
        for folder, patterns in PATTERNS.items():
            for pattern in patterns:
                for src in sorted((ROOT / folder).glob(pattern)):
                    (dest / folder).mkdir(parents=True, exist_ok=True)
                    shutil.copy2(src, dest / folder / src.name)


setup(cmdclass={"build_py": BuildPyWithShipped})
