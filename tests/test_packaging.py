"""A wheel (not an editable install) carries the shipped agent: from an empty folder it runs
the demo's full pipeline, shows the weights, loads the robot agent and finds the configs by
name, all from package data, while the candidates stay in the repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # builds and installs a wheel: `-m "not slow"` skips it


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{cmd}: rc {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory) -> tuple[Path, Path]:
    """(the built wheel, a fresh venv's python with it installed): built from a copy of the
    tree, so the checkout gets no build/ or egg-info, and installed without its
    dependencies, which the venv sees through a .pth naming this interpreter's
    site-packages (only them: this checkout's editable install stays out of sight)."""
    root = tmp_path_factory.mktemp("pkg")
    tree = root / "tree"
    tree.mkdir()
    for name in ("setup.py", "pyproject.toml", "MANIFEST.in", "README.md"):
        shutil.copy2(REPO / name, tree / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    shutil.copytree(REPO / "src", tree / "src", ignore=ignore)
    shutil.copytree(REPO / "configs", tree / "configs")
    shutil.copytree(REPO / "weights", tree / "weights")
    _run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation",
          "-q", "-w", str(root / "dist")], cwd=tree)  # fmt: skip
    (wheel,) = (root / "dist").glob("hybridnav-*.whl")
    venv.EnvBuilder(with_pip=False).create(root / "venv")
    py = root / "venv" / "bin" / "python"
    inner = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                 cwd=root).stdout.strip()  # fmt: skip
    outer = [p for p in sys.path if p.endswith(("site-packages", "dist-packages"))]
    (Path(inner) / "outer_site.pth").write_text("\n".join(outer) + "\n")
    # into the venv's site-packages by this interpreter's pip (the venv has none; --target
    # works with any pip), its console script checked in the wheel's entry points
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile",
          "--target", inner, str(wheel)], cwd=root)  # fmt: skip
    return wheel, py


def test_the_wheel_carries_the_shipped_weights_and_configs_but_not_the_candidates(wheel_env):
    wheel, _ = wheel_env
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {n.removeprefix("hybridnav/_shipped/") for n in names if "/_shipped/" in n}
    for w in REPO.glob("weights/*.pt"):
        assert f"weights/{w.name}" in shipped and f"weights/{w.stem}.json" in shipped
    assert {f"configs/{c.name}" for c in REPO.glob("configs/*.yaml")} <= shipped
    assert not [n for n in names if "candidates" in n or "__pycache__" in n]
    (points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    assert "hybridnav = hybridnav.cli:main" in zipfile.ZipFile(wheel).read(points).decode()
    assert wheel.stat().st_size < 30e6  # a few MB per shipped file, nothing else


def test_the_installed_wheel_runs_the_shipped_agent_from_an_empty_folder(wheel_env, tmp_path):
    _, py = wheel_env
    empty = tmp_path / "empty"
    empty.mkdir()
    check = (
        "import hybridnav, sys\n"
        "from pathlib import Path\n"
        "from hybridnav.shipped import shipped_path, config_path\n"
        "from hybridnav.robot import RobotAgent\n"
        "from hybridnav.rl.config import load_train_config\n"
        "site = Path(sys.prefix)\n"
        "assert site in Path(hybridnav.__file__).parents, hybridnav.__file__\n"
        "w = shipped_path('weights/neural_world2.pt')\n"
        "assert site in w.parents and w.with_suffix('.json').is_file(), w\n"
        "assert site in config_path('neural_cpu').parents\n"
        "assert config_path('neural_cpu.yaml') == config_path('configs/neural_cpu.yaml')\n"
        "assert load_train_config('neural_cpu').policy.hidden_size > 0\n"
        "agent = RobotAgent.load()\n"
        "print('ok', type(agent).__name__)\n"
    )
    assert _run([str(py), "-c", check], cwd=empty).stdout.split() == ["ok", "RobotAgent"]
    hybridnav = [str(py), "-m", "hybridnav"]
    shown = _run([*hybridnav, "weights", "show", "weights/hybrid_world2_paper.pt"], cwd=empty)
    assert "the switch π^h" in shown.stdout and "manifest" in shown.stdout
    _run([*hybridnav, "demo", "--episodes", "1", "--workers", "1", "--out", "d"], cwd=empty)
    report = (empty / "d" / "report.md").read_text()
    for agent in ("classical", "neural", "hybrid", "random-switch", "oracle-switch"):
        assert f"| redwood+ | {agent} | " in report  # every agent ran its episode
    assert not (empty / "weights").exists() and not (empty / "configs").exists()
