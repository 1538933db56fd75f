"""The command line end to end: what the README tells a user to run."""

import json

import numpy as np
from PIL import Image

from hybridnav.cli import main
from hybridnav.scenes.loaders import load_scene


def test_generate_then_show(tmp_path, capsys):
    out = tmp_path / "scenes"
    assert main(["scenes", "generate", "--split", "val", "--count", "2", "--seed", "0",
                 "--out", str(out), "--quiet"]) == 0
    glbs = sorted(out.glob("*.glb"))
    assert [p.name for p in glbs] == ["val_0_000.glb", "val_0_001.glb"]
    assert all(p.with_suffix(".scene.json").exists() for p in glbs)
    scene = load_scene(glbs[0])
    assert scene.meta.split == "val" and scene.meta.seed is not None

    top = tmp_path / "top.png"
    capsys.readouterr()
    assert main(["scenes", "show", str(glbs[0]), "--out", str(top), "--frames", "2",
                 "--camera", "locobot"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["scene"] == "val_0_000" and info["navigable_m2"] > 10
    img = np.asarray(Image.open(top))
    assert img.ndim == 3 and img.shape[0] > 100
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5  # classes coloured, not blank
    frames = np.asarray(Image.open(tmp_path / "top.frames.png"))
    assert frames.shape == (2 * 120, 3 * 160, 3)  # two rows of RGB | depth | semantic
    assert frames[:, :160].std() > 5  # the RGB views show something


def test_bad_input_is_one_clear_line(tmp_path, capsys):
    missing = tmp_path / "nope.glb"
    assert main(["scenes", "show", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "nope.glb" in err and "Traceback" not in err
    assert main(["scenes", "generate", "--split", "test", "--count", "1",
                 "--out", str(tmp_path)]) == 2
    assert "train" in capsys.readouterr().err  # lists the valid splits
    assert main(["scenes", "generate", "--split", "val", "--count", "0",
                 "--out", str(tmp_path)]) == 2
