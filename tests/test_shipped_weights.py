"""The weights the main job runs on are what their manifests say: the bytes (SHA-256, size),
a loadable network with the manifest's camera and policy, and a switch paired with the
shipped π^n — so that a commit that retrains one file without the other, or edits a
manifest by hand, fails here instead of in a user's evaluation."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from hybridnav.planners.hybrid import check_pairing
from hybridnav.planners.neural import load_weights

WEIGHTS = Path(__file__).resolve().parent.parent / "weights"
SHIPPED = sorted(WEIGHTS.glob("*.pt"))


def _manifest(pt: Path) -> dict:
    return json.loads(pt.with_suffix(".json").read_text())


@pytest.mark.parametrize("pt", SHIPPED, ids=lambda p: p.name)
def test_manifest_describes_the_file(pt):
    m = _manifest(pt)
    assert m["file"] == pt.name
    assert m["sha256"] == hashlib.sha256(pt.read_bytes()).hexdigest()
    assert m["size_bytes"] == pt.stat().st_size < 8_000_000  # "a few MB"
    _, info = load_weights(pt)
    assert info["camera"] == m["camera"] and info["policy"] == m["policy"]
    assert info["meta"]["env_steps"] == m["env_steps"] and info["meta"]["seed"] == m["seed"]
    assert m["trained_by"] and all(c.startswith("hybridnav train") for c in m["trained_by"])
    for ev in m["evaluations"]:  # each quoted evaluation names this file
        assert f"weights/{pt.name}" in ev["command"]


@pytest.mark.parametrize("switch, neural", [("hybrid_cpu.pt", "neural_cpu.pt"),
                                            ("hybrid_world2_paper.pt", "neural_world2.pt"),
                                            ("hybrid_world2_best.pt", "neural_world2.pt")])
def test_the_shipped_switch_is_paired_with_the_shipped_neural_planner(switch, neural):
    """World 1's pair and world 2's (the defaults of `evaluate` and `demo`)."""
    switch, neural = WEIGHTS / switch, WEIGHTS / neural
    m = _manifest(switch)
    assert m["neural_sha256"] == _manifest(neural)["sha256"]
    _, info = load_weights(switch)
    assert check_pairing(switch, info, neural)


@pytest.mark.parametrize("pt", SHIPPED, ids=lambda p: p.name)
def test_weights_info_reads_each_file_as_its_manifest_says(pt):
    """One reader of what a file is: its kind, its trained camera (the robot agent checks a
    robot's camera against it) and its preset (what `evaluate` picks by default)."""
    from hybridnav.planners.neural.weights import WeightsError, WeightsInfo, weights_info

    m, wi = _manifest(pt), weights_info(pt)
    assert wi.kind == ("switch" if m["num_actions"] == 2 else "neural")
    c = wi.camera
    assert {"width": c.width, "height": c.height, "hfov_deg": c.hfov_deg} == m["camera"]
    assert wi.preset == wi.env["camera"] and wi.meta["seed"] == m["seed"]
    _, info = load_weights(pt)
    wrong = {**info, "camera": {**info["camera"], "width": info["camera"]["width"] + 1}}
    with pytest.raises(WeightsError, match="record two cameras"):
        WeightsInfo.from_info(wrong, pt)
    with pytest.raises(WeightsError, match="do not record their camera"):
        WeightsInfo.from_info({**info, "camera": {}, "env": {}}, pt)
