"""What a careless user tries gets one clear line and exit code 2, never a traceback, and
never a run that goes wrong half-way (issue 47's defects, each reproduced)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hybridnav.cli import main
from hybridnav.robot import RobotAgent, shipped_path

REPO = Path(__file__).resolve().parents[1]


def _err(capsys) -> str:  # noqa: ANN001
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("hybridnav: error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_a_switch_given_as_the_planner_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    switch = str(REPO / "weights/hybrid_cpu.pt")
    assert main(["evaluate", "--agent", "neural", "--weights", switch, "--split", "val",
                 "--world", "1", "--episodes", "1", "--out", str(out)]) == 2  # fmt: skip
    assert "is a switch π^h (2 outputs), not π^n" in _err(capsys)
    assert not out.exists()  # no run folder, no episode started
    # the same by its shipped name from another folder, where it loads from too
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--agent", "neural", "--weights", "weights/hybrid_cpu.pt",
                 "--split", "val", "--world", "1", "--episodes", "1", "--out", str(out)]) == 2
    assert "is a switch π^h (2 outputs), not π^n" in _err(capsys)
    assert not out.exists()
    with pytest.raises(ValueError, match="is a switch"):
        RobotAgent.load(REPO / "weights/hybrid_cpu.pt", None)
    with pytest.raises(ValueError, match="is a planner π\\^n"):
        RobotAgent.load(REPO / "weights/neural_cpu.pt", REPO / "weights/neural_cpu.pt")


def test_a_switch_of_another_camera_is_refused_unless_asked(tmp_path, capsys):
    base = ["evaluate", "--agent", "hybrid", "--split", "val", "--world", "1", "--episodes", "1",
            "--weights", str(REPO / "weights/candidates/neural_cpu_fast.pt"),
            "--switch-weights", str(REPO / "weights/hybrid_cpu.pt")]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "a")]) == 2
    assert "trained on camera" in _err(capsys) and not (tmp_path / "a").exists()
    from hybridnav.cli import _check_weights

    _check_weights({"weights": base[10], "switch_weights": base[12]}, True)  # asked: no error


@pytest.mark.parametrize(
    ("kind", "says"),
    [("file_parent", "a part of the path is a file"), ("existing_file", "a file of that name"),
     ("denied", "no permission")],
)  # fmt: skip
def test_odd_out_paths_are_one_line(tmp_path, capsys, kind, says):
    f = tmp_path / "f"
    f.write_text("x")
    out = {"file_parent": f / "sub", "existing_file": f, "denied": Path("/sys/hybridnav_x")}[kind]
    rc = main(["evaluate", "--agent", "oracle", "--split", "val", "--world", "1",
               "--episodes", "1", "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 2
    line = _err(capsys)
    assert says in line and "choose another --out" in line, line


def test_show_into_an_existing_folder_leaves_nothing_behind(tmp_path, capsys):
    from hybridnav.scenes.loaders import save_scene
    from hybridnav.scenes.primitives import box_room
    from hybridnav.scenes.scene import SceneMeta

    glb = save_scene(box_room().build(SceneMeta("b")), tmp_path / "b.glb")
    d = tmp_path / "pictures"
    d.mkdir()
    assert main(["scenes", "show", str(glb), "--out", str(d)]) == 2
    assert "it is a folder; name a file" in _err(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.glb", "b.scene.json", "pictures"]
    assert list(d.iterdir()) == []


def test_millimetre_depth_is_refused_with_the_fix():
    from hybridnav.sim.render import CameraSpec

    agent = RobotAgent.classical(CameraSpec.preset("locobot"))
    agent.reset()
    mm = np.full((120, 160), 2000, np.uint16)
    with pytest.raises(ValueError, match="millimetres"):
        agent.act(depth=mm, goal=[3.0, 0.0])
    with pytest.raises(ValueError, match="median is 2000.0 m"):
        agent.act(depth=mm.astype(np.float32), goal=[3.0, 0.0])
    step = agent.act(depth=mm.astype(np.float32) / 1000.0, goal=[3.0, 0.0])
    assert 0 <= step.action <= 3


def test_demo_finds_the_shipped_weights_from_any_folder_and_never_runs_the_tour_instead(
    tmp_path, capsys, monkeypatch
):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    found = shipped_path("weights/neural_world2.pt")
    assert found.is_absolute() and found.is_file()
    assert main(["demo", "--weights", "nope.pt", "--out", str(tmp_path / "d")]) == 2
    line = _err(capsys)
    assert "nope.pt not found" in line and "--tour" in line
    assert not (tmp_path / "d").exists()  # no tour ran in its place


@pytest.mark.slow
def test_ctrl_c_during_evaluate_says_where_the_records_are(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "hybridnav", "evaluate", "--agent", "classical", "--split", "val",
         "--world", "1", "--episodes", "40", "--out", str(out), "--quiet"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    end = time.monotonic() + 120
    while time.monotonic() < end and not (out / "episodes.jsonl").exists():
        time.sleep(0.2)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-1500:]
    assert "Traceback" not in err and "the same command resumes" in err
    assert str(out / "episodes.jsonl") in err
    assert os.path.exists(out / "config.json")


def test_a_camera_of_another_aspect_ratio_is_refused(tmp_path, capsys):
    """The same horizontal field of view but a quarter of the height: another vertical
    field of view than π^n was trained on (sim-eval: 256 x 256 at 79 degrees)."""
    assert main(["evaluate", "--agent", "neural", "--weights", str(REPO / "weights/neural_cpu.pt"),
                 "--camera", "160x40@79", "--split", "val", "--world", "1", "--episodes", "1",
                 "--out", str(tmp_path / "r"), "--quiet"]) == 2  # fmt: skip
    line = _err(capsys)
    assert "trained on 256x256" in line and "vertical field of view" in line


def test_a_dataset_that_fails_leaves_no_run_to_trip_the_fixed_one(tmp_path, capsys):
    import dataclasses

    from apartment_task import write_apartment_task
    from hybridnav.sim.episodes import read_dataset, write_dataset

    good, scenes = write_apartment_task(tmp_path / "task", 2, seed=5)
    eps = read_dataset(good)
    far = dataclasses.replace(eps[0], start_position=(100.0, 0.0, 100.0))
    bad = write_dataset([far, *eps[1:]], tmp_path / "bad.json.gz")
    out = tmp_path / "run"
    base = ["evaluate", "--agent", "oracle", "--scenes", str(scenes), "--out", str(out), "--quiet"]
    assert main([*base, "--dataset", str(bad)]) == 2
    assert "not on the navigable area" in _err(capsys)
    assert not (out / "config.json").exists() and not (out / "episodes.jsonl").exists()
    assert main([*base, "--dataset", str(good)]) == 0  # the fixed dataset, the same --out
