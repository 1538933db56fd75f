"""`hybridnav analyze --attribution`: the switch's log-odds split among its inputs by
integrated gradients, on a real (tiny, untrained) switch in a replayed hybrid evaluation."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from apartment_task import write_apartment_task
from hybridnav.analysis.attribution import (
    MEMORY,
    PREVIOUS,
    SHARE_GROUPS,
    SwitchInputs,
    input_groups,
    integrated_gradients,
    shares_at_changes,
    switch_attribution,
    write_attribution,
)
from hybridnav.cli import main
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.planners.hybrid import switch_model_from
from hybridnav.planners.neural.policy import ActorCritic, PolicyConfig
from hybridnav.planners.neural.weights import save_weights
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.render import CameraSpec

# A switch like the shipped one (RGB-D, the planners' proposals and the clock), tiny.
_SWITCH = PolicyConfig(rgb=True, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                       compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                       head_hidden=32, proposals=True, clock=True)  # fmt: skip


def _switch(seed: int = 0) -> ActorCritic:
    torch.manual_seed(seed)
    model = ActorCritic(_SWITCH, (120, 160), num_actions=2).eval()
    with torch.no_grad():  # an untrained head is near-constant: give the log-odds a slope
        for p in model.actor.parameters():
            p.mul_(50.0)
    return model


def _inputs(seed: int, token: int = 1, mask: float = 1.0, hidden: bool = True) -> SwitchInputs:
    g = torch.Generator().manual_seed(seed)
    goal = torch.cat([torch.rand(3, generator=g), torch.zeros(8), torch.rand(1, generator=g)])
    goal[3 + seed % 4] = goal[7 + (seed + 1) % 4] = 1.0  # one-hot (a^c, a^n)
    h = torch.randn(2, 32, generator=g) * 0.5 if hidden else torch.zeros(2, 32)
    return SwitchInputs(torch.rand(4, 16, 16, generator=g), goal, token, mask, h)


def test_input_groups_follow_the_layout_of_the_prepared_inputs():
    names = [(n, k, (s.start, s.stop)) for n, k, s in input_groups(_switch())]
    assert names == [("rgb", "image", (0, 3)), ("depth", "image", (3, 4)),
                     ("goal distance", "goal", (0, 1)), ("goal direction", "goal", (1, 3)),
                     ("proposals", "goal", (3, 11)), ("clock", "goal", (11, 12))]  # fmt: skip


def test_input_groups_cover_every_channel_and_column_the_network_reads():
    """Against `prepare_observations` itself, with every optional input on: the groups
    tile the image's channels and the goal vector's columns, in order."""
    import numpy as np

    from hybridnav.planners.neural.policy import (
        CLOCK_KEY,
        GOAL_KEY,
        MEMORY_KEY,
        ODOMETRY_KEY,
        PROPOSALS_KEY,
        prepare_observations,
    )
    from hybridnav.sim.privileged import EGOMAP_KEY

    cfg = dataclasses.replace(_SWITCH, egomap=True, odometry=True, memory_ring=6)
    model = ActorCritic(cfg, (120, 160), num_actions=2)
    obs = {"rgb": np.zeros((1, 120, 160, 3), np.uint8), "depth": np.zeros((1, 120, 160, 1),
           np.float32), EGOMAP_KEY: np.zeros((1, 16, 16, 2), np.float32),
           GOAL_KEY: np.ones((1, 2), np.float32), PROPOSALS_KEY: np.array([[1, 2]]),
           ODOMETRY_KEY: np.zeros((1, 3), np.float32), CLOCK_KEY: np.zeros((1, 1), np.float32),
           MEMORY_KEY: np.zeros((1, 6), np.float32)}  # fmt: skip
    image, goal = prepare_observations(obs, cfg)
    for kind, width in (("image", image.shape[1]), ("goal", goal.shape[1])):
        spans = [s.indices(width)[:2] for _, k, s in input_groups(model) if k == kind]
        assert spans[0][0] == 0 and spans[-1][1] == width
        assert all(a[1] == b[0] for a, b in zip(spans, spans[1:], strict=False))
    names = [n for n, _, _ in input_groups(model)]
    assert names[2] == "Egomap*" and names[-3:] == ["odometry", "clock", "memory ring"]


def test_shares_sum_to_the_change_of_the_log_odds():
    model = _switch()
    x, base = _inputs(1), _inputs(2, token=0, mask=0.0, hidden=False)
    coarse = integrated_gradients(model, x, base, steps=16)
    res = integrated_gradients(model, x, base, steps=256)
    change = res["log_odds"] - res["baseline"]
    assert abs(change) > 0.5  # a real change to split
    # exact in the limit: the midpoint rule's error shrinks with the path's points
    spread = sum(abs(v) for v in res["shares"].values())
    assert abs(res["residual"]) < 0.01 * spread < abs(coarse["residual"])
    assert res["residual"] == pytest.approx(change - sum(res["shares"].values()))
    with torch.no_grad():  # the end points are the network's own log-odds
        logits, _, _ = model(x.image[None], x.goal[None], torch.tensor([[1]]),
                             torch.tensor([[1.0]]), x.hidden[:, None])  # fmt: skip
    assert res["log_odds"] == pytest.approx(float(logits[0, 0, 1] - logits[0, 0, 0]), abs=1e-5)
    assert set(res["shares"]) == {"rgb", "depth", "goal distance", "goal direction",
                                  "proposals", "clock", PREVIOUS, MEMORY}  # fmt: skip


def test_an_input_that_did_not_change_gets_no_share_and_one_that_did_gets_it_all():
    model = _switch(3)
    base = _inputs(4)
    goal = base.goal.clone()
    goal[11] = 0.95  # only the clock moved
    x = SwitchInputs(base.image, goal, base.token, base.mask, base.hidden)
    res = integrated_gradients(model, x, base, steps=64)
    others = {k: v for k, v in res["shares"].items() if k != "clock"}
    assert all(v == 0.0 for v in others.values())
    change = res["log_odds"] - res["baseline"]
    assert res["shares"]["clock"] == pytest.approx(change, abs=0.02 * abs(change) + 1e-4)
    # at an episode's first step (mask 0) the memory is wiped: it cannot have a share
    y = SwitchInputs(base.image, base.goal, base.token, 0.0, base.hidden * 3.0)
    assert integrated_gradients(model, y, base, 8)["shares"][MEMORY] == 0.0


def test_bad_arguments_are_refused():
    neural = ActorCritic(_SWITCH, (120, 160)).eval()
    with pytest.raises(ValueError, match="2 actions"):
        integrated_gradients(neural, _inputs(1), _inputs(2))
    with pytest.raises(ValueError, match="steps"):
        integrated_gradients(_switch(), _inputs(1), _inputs(2), steps=0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A hybrid (tiny untrained π^n, the switch above) and a classical evaluation of the
    same 3 short episodes."""
    root = tmp_path_factory.mktemp("attribution")
    dataset, scenes = write_apartment_task(root, 3, seed=5)
    cam = CameraSpec.preset("locobot")
    meta = {"camera": {"height": cam.height, "width": cam.width, "hfov_deg": cam.hfov_deg},
            "env": {"max_depth": 10.0}}  # fmt: skip
    torch.manual_seed(0)
    plain = dataclasses.replace(_SWITCH, proposals=False, clock=False)
    neural = ActorCritic(plain, (cam.height, cam.width))
    weights = save_weights(neural, root / "neural.pt", **meta)
    switch = switch_model_from(neural, _SWITCH)
    with torch.no_grad():
        for p in switch.actor.parameters():
            p.mul_(50.0)
    switch_path = save_weights(switch, root / "switch.pt", **meta)
    env = EnvConfig(depth_noise="redwood+", max_steps=40)
    out = {"hybrid": root / "hybrid", "classical": root / "classical"}
    evaluate("hybrid", env, dataset=dataset, scenes=scenes, out_dir=out["hybrid"],
             progress=False, n_boot=20,
             agent_options={"weights": str(weights), "switch_weights": str(switch_path),
                            "seed": 0})  # fmt: skip
    evaluate("classical", env, dataset=dataset, scenes=scenes, out_dir=out["classical"],
             progress=False, n_boot=20)  # fmt: skip
    return out


def test_a_replayed_hybrid_run_is_explained_step_by_step(runs):
    res = switch_attribution(runs["hybrid"], every=7, steps=16, progress=False)
    assert res["episodes"] == 3
    # the inputs rebuilt from the replay are those the switch acted on
    assert res["max_abs_check"] < 1e-4
    recs = read_records(runs["hybrid"] / "episodes.jsonl")
    by_id = {r["episode_id"]: r for r in recs}
    for ep in res["per_episode"]:
        rec = by_id[ep["episode_id"]]
        steps = [r["step"] for r in ep["rows"]]
        dec = rec["decisions"]
        handovers = {t for t in range(1, len(dec)) if dec[t - 1] == "0" and dec[t] == "1"}
        assert steps == sorted({t for t in range(len(dec)) if t % 7 == 0} | handovers)
        assert [r["decision"] for r in ep["rows"]] == [int(dec[t]) for t in steps]
        first = ep["rows"][0]  # the baseline itself: nothing changed yet
        assert first["log_odds"] == first["baseline"]
        assert all(v == 0.0 for v in first["shares"].values())
        for r in ep["rows"]:
            assert r["baseline"] == first["baseline"]
            spread = sum(abs(v) for v in r["shares"].values())  # 16 points: a coarse path
            assert abs(r["residual"]) < 0.02 + 0.15 * spread
    n = sum(w["n"] for w in res["windows"].values())
    assert n == sum(len(ep["rows"]) for ep in res["per_episode"])


def test_the_command_writes_its_table_and_refuses_other_agents(runs, tmp_path, capsys):
    out = tmp_path / "a"
    assert main(["analyze", str(runs["hybrid"]), "--attribution", "--every", "10",
                 "--episodes", "2", "--out", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "| steps | n | p(π^n) |" in text and "clock" in text
    for name in ("md", "png", "json"):
        assert (out / f"attribution.{name}").stat().st_size > 0
    assert (out / "attribution_episode.png").stat().st_size > 0
    assert json.loads((out / "attribution.json").read_text())["episodes"] == 2
    res = switch_attribution(runs["hybrid"], max_episodes=2, spread=True, progress=False)
    recs = read_records(runs["hybrid"] / "episodes.jsonl")
    assert [e["episode_id"] for e in res["per_episode"]] == [recs[0]["episode_id"],
                                                             recs[-1]["episode_id"]]  # fmt: skip
    with pytest.raises(ValueError, match="learned switch"):
        switch_attribution(runs["classical"], progress=False)
    with pytest.raises(ValueError, match="no episode of 1000 steps"):
        switch_attribution(runs["hybrid"], min_steps=1000, progress=False)
    assert main(["analyze", str(runs["hybrid"]), "--attribution", "--spl"]) != 0


@pytest.fixture(scope="module")
def flipping(tmp_path_factory):
    """A hybrid whose switch changes its mind both ways: π^n cannot STOP away from the goal
    (`stop_within`), so an episode goes on after a hand-over, and the untrained switch's
    head is left near-uniform (no slope), so it hands back and forth."""
    root = tmp_path_factory.mktemp("flipping")
    dataset, scenes = write_apartment_task(root, 2, seed=7)
    cam = CameraSpec.preset("locobot")
    meta = {"camera": {"height": cam.height, "width": cam.width, "hfov_deg": cam.hfov_deg},
            "env": {"max_depth": 10.0}}  # fmt: skip
    torch.manual_seed(1)
    plain = dataclasses.replace(_SWITCH, proposals=False, clock=False, stop_within=0.3)
    neural = ActorCritic(plain, (cam.height, cam.width))
    weights = save_weights(neural, root / "neural.pt", **meta)
    switch = switch_model_from(neural, _SWITCH)
    switch_path = save_weights(switch, root / "switch.pt", **meta)
    out = root / "hybrid"
    evaluate("hybrid", EnvConfig(max_steps=30), dataset=dataset, scenes=scenes, out_dir=out,
             progress=False, n_boot=20,
             agent_options={"weights": str(weights), "switch_weights": str(switch_path),
                            "seed": 0})  # fmt: skip
    return out


def test_shares_at_decision_changes_are_group_means_over_both_directions(flipping, tmp_path):
    """Every step where the decision changed, to π^n or back, is explained; the shares of
    the inputs of a group add up (rgb + depth is the image), their mean |value| is taken
    and normalised over the groups the switch has."""
    res = switch_attribution(flipping, every=7, steps=16, progress=False)
    by_id = {r["episode_id"]: r for r in read_records(flipping / "episodes.jsonl")}
    changes, ways = [], set()
    for ep in res["per_episode"]:
        dec = by_id[ep["episode_id"]]["decisions"]
        want = {t for t in range(1, len(dec)) if dec[t] != dec[t - 1]}
        ways |= {dec[t - 1] + dec[t] for t in want}
        rows = [r for r in (*ep["rows"], *ep["back_rows"]) if r["change"]]
        assert sorted(r["step"] for r in rows) == sorted(want)
        # only steps that change back to classical off the every-7 grid are extra rows
        assert all(r["decision"] == 0 and r["step"] % 7 for r in ep["back_rows"])
        changes += rows
    assert ways == {"01", "10"}  # the untrained switch changes its mind both ways
    assert res["decision_changes"] == len(changes)
    assert res["handovers"]["n"] == sum(r["handover"] for r in changes)  # as before: to π^n
    groups = {"image": ("rgb", "depth"), "goal": ("goal distance", "goal direction"),
              "proposals": ("proposals",), "clock": ("clock",),
              "previous_decision": (PREVIOUS,), "memory": (MEMORY,)}  # fmt: skip
    mean = {g: sum(abs(sum(r["shares"][k] for k in ks)) for r in changes) / len(changes)
            for g, ks in groups.items()}  # fmt: skip
    got = res["shares_at_handovers"]
    assert list(got) == list(groups)
    assert got == pytest.approx({g: v / sum(mean.values()) for g, v in mean.items()})
    assert sum(got.values()) == pytest.approx(1.0)
    assert all(SHARE_GROUPS[k] == g for g, ks in groups.items() for k in ks)
    # a sum of the inputs of a group, not a sum of their sizes: shares of opposite signs
    # cancel within the image
    row = {"shares": {"rgb": 1.0, "depth": -1.0, "clock": 0.5, PREVIOUS: 0.0, MEMORY: -0.5}}
    assert shares_at_changes([row]) == {"image": 0.0, "clock": 0.5, "previous_decision": 0.0,
                                        "memory": 0.5}  # fmt: skip
    assert shares_at_changes([]) == {}
    paths = write_attribution(res, tmp_path / "a")
    assert "where the decision changed" in paths["md"].read_text()
    assert json.loads(paths["json"].read_text())["shares_at_handovers"] == pytest.approx(got)
