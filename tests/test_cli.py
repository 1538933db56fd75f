"""The command line end to end: what the README tells a user to run."""

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hybridnav.cli import main
from hybridnav.eval.runner import read_records
from hybridnav.scenes.loaders import load_scene
from rl_scenes import write_trivial_task


def test_generate_then_show(tmp_path, capsys):
    out = tmp_path / "scenes"
    assert main(["scenes", "generate", "--split", "val", "--count", "2", "--seed", "0",
                 "--out", str(out), "--quiet"]) == 0
    glbs = sorted(out.glob("*.glb"))
    assert [p.name for p in glbs] == ["w2_val_0_000.glb", "w2_val_0_001.glb"]
    assert all(p.with_suffix(".scene.json").exists() for p in glbs)
    scene = load_scene(glbs[0])
    assert scene.meta.split == "val" and scene.meta.seed is not None

    top = tmp_path / "top.png"
    capsys.readouterr()
    assert main(["scenes", "show", str(glbs[0]), "--out", str(top), "--frames", "2",
                 "--camera", "locobot"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["scene"] == "w2_val_0_000" and info["navigable_m2"] > 10
    img = np.asarray(Image.open(top))
    assert img.ndim == 3 and img.shape[0] > 100
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5  # classes coloured, not blank
    frames = np.asarray(Image.open(tmp_path / "top.frames.png"))
    assert frames.shape == (2 * 120, 3 * 160, 3)  # two rows of RGB | depth | semantic
    assert frames[:, :160].std() > 5  # the RGB views show something


def test_a_mesh_of_long_triangles_shows_gives_episodes_and_evaluates(tmp_path, capsys):
    """A 60 x 60 m floor of two triangles and a 20 m wall of two: top-down products once
    sampled every triangle by its longest edge and refused this (65 M+ points)."""
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    v = ["v -30 0 -30", "v 30 0 -30", "v 30 0 30", "v -30 0 30",
         "v -10 0 0.37", "v 10 0 0.37", "v 10 2.5 0.37", "v -10 2.5 0.37"]  # fmt: skip
    f = ["f 1 4 3", "f 1 3 2", "f 5 6 7", "f 5 7 8", "f 5 7 6", "f 5 8 7"]
    (scenes / "hall.obj").write_text("\n".join(v + f) + "\n")
    top = tmp_path / "top.png"
    assert main(["scenes", "show", str(scenes / "hall.obj"), "--out", str(top),
                 "--scale", "1"]) == 0  # fmt: skip
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 3500 < info["navigable_m2"] < 3600  # 3,600 m² less the wall's band and the rim
    img = np.asarray(Image.open(top))[:1200, :1200]  # a 1,204-cell grid at scale 1
    wall = np.flatnonzero((img[606] != img[300]).any(axis=1))  # z = 0.37 is row 607 of 1200
    assert 395 <= wall.min() <= 400 and 800 <= wall.max() <= 805  # x from -10 to 10 m
    sizes = []
    for scale in ("6", "9"):  # 1,204 cells x 9 px would pass 8,192 px: lowered to 6
        assert main(["scenes", "show", str(scenes / "hall.obj"), "--out", str(top),
                     "--scale", scale]) == 0  # fmt: skip
        sizes.append(Image.open(top).size)
    assert sizes[0] == sizes[1]
    with pytest.raises(SystemExit) as bad:
        main(["scenes", "show", str(scenes / "hall.obj"), "--cell", "0"])
    assert bad.value.code == 2 and "positive number of metres" in capsys.readouterr().err
    data = tmp_path / "eps.json.gz"
    assert main(["episodes", "generate", "--scenes", str(scenes), "--per-scene", "1",
                 "--out", str(data), "--quiet"]) == 0  # fmt: skip
    assert main(["evaluate", "--agent", "oracle", "--dataset", str(data), "--scenes",
                 str(scenes), "--out", str(tmp_path / "run"), "--quiet"]) == 0  # fmt: skip
    assert [r["success"] for r in read_records(tmp_path / "run" / "episodes.jsonl")] == [True]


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


def test_evaluate_actuation_multiplier_reaches_the_run(tmp_path, capsys):
    """--actuation-multiplier scales the LoCoBot noise of the run (Habitat Challenge 2020's
    0.5), is recorded in config.json and shown in the header; bad values are one clear line."""
    dataset, scenes = write_trivial_task(tmp_path / "task", n=2)
    base = ["evaluate", "--agent", "oracle", "--dataset", str(dataset), "--scenes", str(scenes),
            "--quiet"]  # fmt: skip
    paths = {}
    for mult in ("0.5", "0"):
        out = tmp_path / f"x{mult}"
        assert main([*base, "--actuation", "locobot", "--actuation-multiplier", mult,
                     "--out", str(out)]) == 0  # fmt: skip
        header = capsys.readouterr().out.splitlines()[0]
        assert f"actuation locobot×{mult} ·" in header
        env = json.loads((out / "config.json").read_text())["env_config"]
        assert env["actuation_noise"] == "locobot"
        assert env["actuation_noise_multiplier"] == float(mult)
        paths[mult] = [r["path_length"] for r in read_records(out / "episodes.jsonl")]
    # the goal is 4 forward steps ahead: exact without noise, not with half of it
    assert all(abs(p - 1.0) < 1e-6 for p in paths["0"])
    assert any(abs(p - 1.0) > 1e-3 for p in paths["0.5"])
    assert main([*base, "--actuation", "locobot", "--out", str(tmp_path / "x1")]) == 0
    assert "actuation locobot ·" in capsys.readouterr().out  # the default, 1, is not shown
    env = json.loads((tmp_path / "x1" / "config.json").read_text())["env_config"]
    assert env["actuation_noise_multiplier"] == 1.0
    assert env["cull_back_faces"] is False  # the renderer's default
    assert main([*base, "--cull-back-faces", "--out", str(tmp_path / "cull")]) == 0
    env = json.loads((tmp_path / "cull" / "config.json").read_text())["env_config"]
    assert env["cull_back_faces"] is True

    for bad in ("-0.5", "nan", "inf"):
        assert main([*base, "--actuation", "locobot", "--actuation-multiplier", bad,
                     "--out", str(tmp_path / "bad")]) == 2  # fmt: skip
        err = capsys.readouterr().err
        assert "--actuation-multiplier must be a finite number >= 0" in err
        assert "Traceback" not in err
    assert main([*base, "--actuation-multiplier", "0.5", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "needs --actuation locobot" in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()  # refused before any work


def test_evaluate_uses_the_camera_the_weights_were_trained_with(tmp_path, capsys):
    """Without --camera, `evaluate` runs π^n with its training camera (sim-eval here); asking
    for another field of view is one clear line, not silent wrong numbers."""
    import torch

    from hybridnav.planners.neural import ActorCritic, PolicyConfig, save_weights
    from hybridnav.planners.neural.weights import trained_camera

    dataset, scenes = write_trivial_task(tmp_path / "task", n=1)
    torch.manual_seed(0)
    model = ActorCritic(PolicyConfig(rgb=False, input_size=(16, 16), base_width=4,
                                     blocks=(1, 1, 1, 1), compressed_size=64, visual_size=32,
                                     hidden_size=32, embed_size=8, head_hidden=0), (256, 256))
    model.actor.bias.data[0] = 20.0  # STOP at once: the run is about the camera
    weights = save_weights(model, tmp_path / "w.pt",
                           camera={"width": 256, "height": 256, "hfov_deg": 79.0},
                           env={"max_depth": 10.0})  # fmt: skip
    assert trained_camera(weights) == "sim-eval"
    base = ["evaluate", "--agent", "neural", "--weights", str(weights), "--dataset",
            str(dataset), "--scenes", str(scenes), "--quiet"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "run")]) == 0
    assert "camera sim-eval ·" in capsys.readouterr().out.splitlines()[0]
    env = json.loads((tmp_path / "run" / "config.json").read_text())["env_config"]
    assert env["camera"] == "sim-eval"
    assert main([*base, "--camera", "locobot", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "trained with a 79.0° camera" in err and "Traceback" not in err


def test_classical_options_reach_the_planner_and_the_run(tmp_path, capsys):
    """`--classical-option KEY=VALUE` sets a ClassicalConfig field for the classical agent:
    recorded in the run (so a report tells the variants apart) and changing its actions
    where the setting matters; bad keys, values and agents are one clear line."""
    dataset, scenes = write_trivial_task(tmp_path / "task", n=2)
    base = ["evaluate", "--agent", "classical", "--dataset", str(dataset), "--scenes",
            str(scenes), "--quiet"]  # fmt: skip
    runs = {}
    for name, extra in (("default", []),
                        ("far", ["--classical-option", "agent_radius=1.2",
                                 "--classical-option", "collision_marks=all"])):  # fmt: skip
        assert main([*base, *extra, "--out", str(tmp_path / name)]) == 0
        runs[name] = read_records(tmp_path / name / "episodes.jsonl")
    conf = json.loads((tmp_path / "far" / "config.json").read_text())
    assert conf["agent_options"] == {"agent_radius": 1.2, "collision_marks": "all"}
    assert "agent_options" not in json.loads((tmp_path / "default" / "config.json").read_text())
    # the recorded options build the planner the run used
    from hybridnav.eval.runner import AGENTS
    from hybridnav.sim.env import EnvConfig, PointNavEnv
    from hybridnav.sim.episodes import read_dataset

    env = PointNavEnv(EnvConfig(sensors=AGENTS["classical"].sensors),
                      episodes=read_dataset(dataset), scenes_root=scenes)  # fmt: skip
    planner = AGENTS["classical"].make(env, **conf["agent_options"])
    assert planner.config.agent_radius == 1.2 and planner.config.collision_marks == "all"
    assert AGENTS["classical"].make(env).config.collision_marks == "unexplained"
    env.close()
    assert all(len(v) == 2 for v in runs.values())
    capsys.readouterr()
    for extra, says in ((["--classical-option", "turn_penalty=-1"], "turn_penalty"),
                        (["--classical-option", "nope=1"], "KEY one of"),
                        (["--classical-option", "reuse"], "KEY=VALUE")):  # fmt: skip
        assert main([*base, *extra, "--out", str(tmp_path / "x")]) == 2
        assert says in capsys.readouterr().err
    assert main(["evaluate", "--agent", "oracle", "--dataset", str(dataset), "--scenes",
                 str(scenes), "--classical-option", "reuse=exact", "--out",
                 str(tmp_path / "y")]) == 2  # fmt: skip
    assert "for the classical agent" in capsys.readouterr().err


def test_a_robots_own_camera_trains_evaluates_and_deploys(tmp_path, capsys):
    """`env.camera` as a mapping in a training config: π^n learns from that camera's images,
    its weights record it, `evaluate` defaults to it (named WxH@HFOV), `--camera WxH@HFOV`
    gives it, a preset of another field of view is refused, and `RobotAgent` expects it."""
    from hybridnav.robot import RobotAgent, weights_camera
    from hybridnav.sim.render import CameraSpec
    from rl_scenes import TINY_POLICY

    dataset, scenes = write_trivial_task(tmp_path / "task", n=2)
    config = tmp_path / "robot.yaml"
    config.write_text("env:\n  camera: {width: 48, height: 36, hfov_deg: 69.0}\n")
    sets = [*TINY_POLICY, "total_steps=32", "num_envs=2", "workers=0", "ppo.rollout_steps=16",
            "split=null", f"dataset={dataset}", f"scenes={scenes}", "torch_threads=1",
            "checkpoint_every=1"]  # fmt: skip
    run = tmp_path / "run"
    args = ["train", "neural", "--config", str(config), "--out", str(run)]
    assert main([*args, *(x for s in sets for x in ("--set", s))]) == 0
    own = CameraSpec(width=48, height=36, hfov_deg=69.0)
    weights = run / "weights.pt"
    assert weights_camera(weights) == own
    base = ["evaluate", "--agent", "neural", "--weights", str(weights), "--dataset",
            str(dataset), "--scenes", str(scenes), "--episodes", "1", "--quiet"]  # fmt: skip
    capsys.readouterr()
    for extra, name in (([], "a"), (["--camera", "48x36@69"], "b")):
        assert main([*base, *extra, "--out", str(tmp_path / name)]) == 0
        assert "camera 48x36@69° ·" in capsys.readouterr().out.splitlines()[0]
        env = json.loads((tmp_path / name / "config.json").read_text())["env_config"]
        assert (env["camera"]["width"], env["camera"]["hfov_deg"]) == (48, 69.0)
    assert main([*base, "--camera", "locobot", "--out", str(tmp_path / "bad")]) == 2
    assert "69.0° camera" in capsys.readouterr().err
    assert main([*base, "--camera", "48x36", "--out", str(tmp_path / "bad")]) == 2
    assert "WxH@HFOV" in capsys.readouterr().err
    robot = RobotAgent.load(weights, None)
    assert robot.camera == own
    robot.reset()
    step = robot.act(depth=np.full((36, 48), 2.0, np.float32), goal=(1.0, 0.0))
    assert step.action in (0, 1, 2, 3) and step.planner == "neural"


def test_weights_show_says_what_a_file_needs(tmp_path, capsys):
    """`weights show`: the camera a robot must match (its own or a preset's), the task, the
    options not in the paper, the manifest's numbers, and for a switch its π^n."""
    import torch

    from hybridnav.manifest import export_weights
    from hybridnav.planners.neural import ActorCritic, PolicyConfig, save_weights
    from hybridnav.planners.neural.weights import file_sha256

    torch.manual_seed(0)
    model = ActorCritic(PolicyConfig(rgb=False, input_size=(16, 16), base_width=4,
                                     blocks=(1, 1, 1, 1), compressed_size=64, visual_size=32,
                                     hidden_size=32, embed_size=8, head_hidden=0,
                                     stop_within=0.2), (36, 48))  # fmt: skip
    own = {"width": 48, "height": 36, "hfov_deg": 69.0, "near": 0.01, "far": 50.0,
           "sensor_height": 0.6}  # fmt: skip
    src = save_weights(model, tmp_path / "run.pt", camera={k: own[k] for k in
                                                           ("width", "height", "hfov_deg")},
                       env={"camera": own, "max_depth": 6.0, "forward_step": 0.25},
                       meta={"env_steps": 4096, "imitation_steps": 0, "updates": 8, "seed": 3,
                             "commands": ["hybridnav train neural --config x.yaml"]})  # fmt: skip
    manifest = export_weights(src, tmp_path / "w.pt")
    assert main(["weights", "show", str(tmp_path / "w.pt")]) == 0
    out = capsys.readouterr().out
    assert "a neural planner π^n (4 actions)" in out
    assert "camera: 48x36, HFOV 69°, VFOV 54.54°, mounted 0.6 m up (a camera of its own)" in out
    assert "depth ?–6.0 m" in out and "4,096 env steps" in out and "seed 3" in out
    assert "not in the paper: policy.stop_within=0.2" in out
    assert "back faces" not in out  # rendered as the default renderer does
    assert f"manifest {manifest}:" in out
    assert main(["weights", "show", str(tmp_path / "w.pt"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["sha256"] == file_sha256(tmp_path / "w.pt") and d["manifest"]["sha256_matches"]
    assert d["parameters"] == sum(p.numel() for p in model.parameters())
    m = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**m, "sha256": "0" * 64}))
    assert main(["weights", "show", str(tmp_path / "w.pt")]) == 0
    assert "its SHA-256 differs" in capsys.readouterr().out
    assert main(["weights", "show", str(tmp_path / "none.pt")]) == 2
    assert "not found" in capsys.readouterr().err
    # the shipped switch names the shipped π^n it was trained beside
    repo = Path(__file__).resolve().parents[1]
    # a π^n trained with env.cull_back_faces says how to evaluate it
    assert main(["weights", "show", str(repo / "weights/candidates/neural_cpu_fast.pt")]) == 0
    assert "rendered without back faces (evaluate it with --cull-back-faces)" in (
        capsys.readouterr().out)
    assert main(["weights", "show", str(repo / "weights/hybrid_cpu.pt")]) == 0
    out = capsys.readouterr().out
    assert "the switch π^h" in out and "(preset sim-eval)" in out
    sha = file_sha256(repo / "weights/neural_cpu.pt")
    assert f"trained beside the π^n with SHA-256 {sha[:12]}" in out


def _subparser(parser, words):
    """The (sub)parser that `hybridnav <words...>` reaches, and the words it consumed."""
    import argparse

    used = 0
    for word in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            break
        parser, used = subs[0].choices[word], used + 1
    return parser, used


def test_the_docs_name_only_options_the_commands_have():
    """Docs that match the code: every `--option` of every `hybridnav ...` line in the shell
    blocks of README and docs/ is one its (sub)command takes, and their Python blocks are
    valid Python."""
    import ast
    import re

    from hybridnav.cli import build_parser

    root = Path(__file__).parents[1]
    text = "\n".join(p.read_text() for p in [root / "README.md", *sorted(root.glob("docs/*.md"))])
    blocks = re.findall(r"```(\w*)\n(.*?)```", text, flags=re.S)
    for lang, body in blocks:
        if lang == "python":
            ast.parse(body)
    parser, checked = build_parser(), 0
    lines = [ln for lang, body in blocks if lang == "bash" for ln in body.splitlines()]
    for line in lines:
        cmd = line.split("#")[0].split("&&")[-1].strip()
        if cmd.startswith("torchrun"):
            cmd = cmd.split("-m ", 1)[-1]
        if not cmd.startswith("hybridnav "):
            continue
        words = cmd.split()[1:]
        sub, used = _subparser(parser, words)
        assert used > 0, f"docs: {line!r} names no hybridnav command"
        known = {s for a in sub._actions for s in a.option_strings}
        for flag in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", cmd):
            assert flag in known, f"docs: {line!r}: `{' '.join(words[:used])}` has no {flag}"
        checked += 1
    assert checked > 20  # the Commands block and the examples around it


def test_evaluate_flags_choose_the_world_and_the_redwood_fit():
    from hybridnav.cli import _env_config, build_parser

    flags = ["--world", "1", "--noise", "redwood+", "--redwood-fit", "fit-v1"]
    flags += ["--camera", "sim-eval"]
    args = build_parser().parse_args(["evaluate", "--agent", "classical", *flags])
    assert args.world == 1 and _env_config(args).redwood_fit == "fit-v1"
    args = build_parser().parse_args(["evaluate", "--agent", "classical", "--camera", "locobot"])
    assert args.world == 2 and _env_config(args).redwood_fit == "fit-v2"
    # each world's split is evaluated with the pair trained in it
    from hybridnav.cli import _agent_options

    for world, pair in (("1", ("neural_cpu.pt", "hybrid_cpu.pt")),
                        ("2", ("neural_world2.pt", "hybrid_world2_paper.pt"))):  # fmt: skip
        opts = _agent_options(build_parser().parse_args(["evaluate", "--agent", "hybrid",
                                                         "--world", world]))  # fmt: skip
        assert (opts["weights"], opts["switch_weights"]) == tuple(f"weights/{w}" for w in pair)
    with pytest.raises(SystemExit) as e:  # argparse's usage error
        build_parser().parse_args(["evaluate", "--agent", "classical", "--world", "3"])
    assert e.value.code == 2
