"""The neural planner's network, its weights file and its Planner wrapper."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from hybridnav.planners.neural import (
    ActorCritic,
    NeuralPlanner,
    PolicyConfig,
    WeightsError,
    load_weights,
    prepare_observations,
    save_weights,
)
from hybridnav.planners.neural.encoders import ResNetEncoder, StemMaxPool
from hybridnav.planners.neural.policy import START_TOKEN, count_parameters
from hybridnav.rl.config import load_train_config
from hybridnav.rl.ppo import _labelled

TINY = PolicyConfig(input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1), compressed_size=64,
                    visual_size=32, hidden_size=32, embed_size=8, head_hidden=16)  # fmt: skip


def test_resnet18_trunk_has_torchvisions_parameter_count():
    # torchvision's resnet18 has 11,689,512 parameters, of which fc holds 512*1000 + 1000;
    # GroupNorm has BatchNorm's two per channel.
    enc = ResNetEncoder((3, 224, 224), base_width=64)
    assert count_parameters(enc.trunk) == 11_689_512 - 513_000


@pytest.mark.parametrize("shape", [(8, 8, 32, 32), (1, 3, 31, 40), (2, 4, 7, 5), (1, 2, 1, 3)])
def test_stem_pool_is_max_pool2d_bit_for_bit_with_and_without_gradients(shape):
    g = torch.Generator().manual_seed(0)
    x = torch.relu(torch.randn(shape, generator=g))  # zeros: ties in most windows
    x.view(-1)[:: 7] = 2.5  # ties of equal maxima
    x.view(-1)[3] = float("nan")
    x.view(-1)[5] = float("-inf")
    ref = torch.nn.functional.max_pool2d(x, 3, 2, 1)
    with torch.no_grad():
        out = StemMaxPool()(x)  # the strided-views path
    assert out.shape == ref.shape
    assert torch.equal(out.isnan(), ref.isnan())
    assert torch.equal(out.nan_to_num(), ref.nan_to_num())
    xg = x.clone().requires_grad_(True)
    out_g = StemMaxPool()(xg)  # the max_pool2d path, for its backward
    out_g.square().nan_to_num().sum().backward()
    xr = x.clone().requires_grad_(True)
    torch.nn.functional.max_pool2d(xr, 3, 2, 1).square().nan_to_num().sum().backward()
    assert torch.equal(out_g.detach().nan_to_num(), ref.nan_to_num())
    assert torch.equal(xg.grad.nan_to_num(), xr.grad.nan_to_num())


def test_an_encoder_gives_the_same_features_with_its_stem_pool_or_max_pool2d():
    torch.manual_seed(0)
    enc = ResNetEncoder((4, 60, 80), base_width=8, compressed_size=768, output_size=256)
    for m in enc.modules():  # non-trivial norms, so every layer shapes the output
        if isinstance(m, torch.nn.GroupNorm):
            torch.nn.init.normal_(m.weight)
    x = torch.rand(8, 4, 60, 80)
    with torch.inference_mode():
        fast = enc(x)
        assert isinstance(enc.trunk[3], StemMaxPool)
        enc.trunk[3] = torch.nn.MaxPool2d(3, 2, 1)
        assert torch.equal(fast, enc(x))


def test_paper_preset_shapes_and_sizes():
    cfg = load_train_config("configs/neural_paper.yaml")
    assert cfg.env.camera == "sim-eval" and cfg.policy.hidden_size == 512
    model = ActorCritic(cfg.policy, (256, 256))
    assert model.rnn.num_layers == 2 and model.rnn.hidden_size == 512
    assert model.rnn.input_size == 512 + 32
    assert model.action_embedding.num_embeddings == 5  # 4 actions + the start token
    # 128x128 input -> 4x4 trunk output -> 128 channels of compression (2048 numbers)
    assert model.visual.feature_shape == (128, 4, 4)
    assert 7.0e6 < count_parameters(model) < 8.0e6
    obs = {
        "rgb": np.zeros((3, 256, 256, 3), np.uint8),
        "depth": np.zeros((3, 256, 256, 1), np.float32),
        "pointgoal_with_gps_compass": np.zeros((3, 2), np.float32),
    }
    image, goal = model.prepare(obs)
    assert image.shape == (3, 4, 128, 128) and goal.shape == (3, 3)
    logits, values, hidden = model(
        image, goal, torch.zeros(1, 3, dtype=torch.long), torch.zeros(1, 3),
        model.initial_hidden(3),
    )  # fmt: skip
    assert logits.shape == (1, 3, 4) and values.shape == (1, 3) and hidden.shape == (2, 3, 512)


def test_prepare_area_averages_and_encodes_the_goal():
    cfg = PolicyConfig(rgb=True, depth=True, input_size=(2, 2))
    depth = np.arange(16, dtype=np.float32).reshape(1, 4, 4, 1) / 16
    rgb = np.full((1, 4, 4, 3), 255, np.uint8)
    goal = np.array([[2.0, np.pi / 2]], np.float32)
    image, g = prepare_observations({"rgb": rgb, "depth": depth,
                                     "pointgoal_with_gps_compass": goal}, cfg)  # fmt: skip
    assert torch.allclose(image[0, :3], torch.ones(3, 2, 2))
    expect = depth[0, :, :, 0].reshape(2, 2, 2, 2).mean(axis=(1, 3))
    assert np.allclose(image[0, 3].numpy(), expect)
    assert np.allclose(g.numpy(), [[2.0, 0.0, 1.0]], atol=1e-6)
    bad = depth.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        prepare_observations({"rgb": rgb, "depth": bad, "pointgoal_with_gps_compass": goal}, cfg)
    with pytest.raises(KeyError, match="rgb"):
        prepare_observations({"depth": depth, "pointgoal_with_gps_compass": goal}, cfg)


def test_area_resize_is_interpolate_bit_for_bit():
    """The fast average-pool path must not move a single bit of what the networks see."""
    import torch.nn.functional as F

    from hybridnav.planners.neural.policy import _area_resize

    gen = torch.Generator().manual_seed(0)
    for shape, size in (((3, 4, 256, 256), (64, 64)), ((2, 4, 120, 160), (60, 80)),
                        ((1, 4, 120, 160), (40, 40)), ((2, 1, 50, 70), (16, 24))):  # fmt: skip
        x = torch.rand(shape, generator=gen)
        assert torch.equal(_area_resize(x, size), F.interpolate(x, size=size, mode="area"))
    cfg = PolicyConfig(rgb=True, depth=True, input_size=(16, 16))
    depth = np.full((1, 64, 64, 1), 0.5, np.float32)
    depth[0, 5, 7, 0] = np.inf  # one pixel of 4096: its block's mean is inf
    rgb = np.zeros((1, 64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="NaN or inf"):
        prepare_observations({"rgb": rgb, "depth": depth,
                              "pointgoal_with_gps_compass": np.zeros((1, 2), np.float32)}, cfg)


def _loop_reference(model: ActorCritic, x, masks, hidden):
    """The GRU stepped one step at a time, zeroing the state by hand at episode starts."""
    outs = []
    for t in range(x.shape[0]):
        hidden = hidden * masks[t].view(1, -1, 1)
        out, hidden = model.rnn(x[t : t + 1], hidden)
        outs.append(out)
    return torch.cat(outs), hidden


def test_recurrent_masking_matches_a_step_loop_and_resets_state():
    torch.manual_seed(0)
    model = ActorCritic(TINY, (16, 16))
    t_len, n = 7, 3
    x = torch.randn(t_len, n, 32 + 8)
    masks = torch.ones(t_len, n)
    masks[0, :] = 0
    masks[3, 1] = 0
    masks[5, 0] = 0
    h0 = torch.randn(2, n, 32)
    out, h = model._recurrent(x, masks, h0)
    ref_out, ref_h = _loop_reference(model, x, masks, h0)
    assert torch.allclose(out, ref_out, atol=1e-6) and torch.allclose(h, ref_h, atol=1e-6)
    # After env 1's reset at t=3 its outputs equal a fresh sequence started at t=3.
    fresh, _ = model.rnn(x[3:, 1:2], torch.zeros(2, 1, 32))
    assert torch.allclose(out[3:, 1:2], fresh, atol=1e-6)
    # ... and differ from what the unmasked state would have given.
    unmasked, _ = model.rnn(x[:, 1:2], h0[:, 1:2] * 0)
    assert not torch.allclose(out[3:, 1:2], unmasked[3:], atol=1e-4)


def _obs(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "rgb": rng.integers(0, 255, (16, 16, 3), dtype=np.uint8),
        "depth": rng.random((16, 16, 1), dtype=np.float32),
        "pointgoal_with_gps_compass": rng.random(2, dtype=np.float32),
    }


def test_planner_hidden_state_after_foreign_action_equals_feeding_it_directly():
    torch.manual_seed(1)
    model = ActorCritic(TINY, (16, 16))
    rng = np.random.default_rng(0)
    frames = [_obs(rng) for _ in range(5)]
    foreign = [3, 1, 1, 2, 1]
    p = NeuralPlanner(model, seed=0)
    p.reset()
    for o, a in zip(frames, foreign, strict=True):
        p.act(o)  # whatever it proposes, the executed action is `a`
        p.observe(a)
    # The same sequence fed straight through the network with the executed actions.
    batch = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    image, goal = model.prepare(batch)
    tokens = torch.tensor([[START_TOKEN] + [a + 1 for a in foreign[:-1]]]).T
    masks = torch.tensor([[0.0] + [1.0] * 4]).T
    with torch.no_grad():
        _, _, h = model(image, goal, tokens, masks, model.initial_hidden(1))
    assert torch.allclose(p.hidden, h, atol=1e-6)
    # A different executed history gives a different state (the test can fail).
    q = NeuralPlanner(model, seed=0)
    for o, a in zip(frames, [1, 1, 1, 1, 1], strict=True):
        q.act(o)
        q.observe(a)
    assert not torch.allclose(q.hidden, h, atol=1e-4)
    with pytest.raises(RuntimeError, match="observe"):
        q.act(frames[0])
        q.act(frames[0])


def test_goal_reaches_the_recurrent_state_only_with_goal_in_rnn(tmp_path):
    """The paper's formula reads G_t in the heads; `goal_in_rnn` also feeds it to the GRU
    (habitat-baselines' way), so that the state can follow how the goal moved."""
    rng = np.random.default_rng(3)
    frames = [_obs(rng) for _ in range(4)]
    batch = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    other = dict(batch)
    other["pointgoal_with_gps_compass"] = batch["pointgoal_with_gps_compass"] + 1.5
    tokens, masks = torch.zeros(4, 1, dtype=torch.long), torch.ones(4, 1)
    states = {}
    for flag in (False, True):
        torch.manual_seed(4)
        model = ActorCritic(PolicyConfig(**{**TINY.to_dict(), "goal_in_rnn": flag}), (16, 16))
        with torch.no_grad():
            h = [model(*model.prepare(b), tokens, masks, model.initial_hidden(1))[2]
                 for b in (batch, other)]  # fmt: skip
        states[flag] = torch.allclose(h[0], h[1], atol=1e-6)
        if flag:
            path = save_weights(model, tmp_path / "g.pt", camera={"width": 16, "height": 16,
                                "hfov_deg": 56.0}, env={"max_depth": 10.0})  # fmt: skip
            loaded, _ = load_weights(path)
            assert loaded.config.goal_in_rnn and loaded.rnn_goal_embedding is not None
    assert states == {False: True, True: False}


def test_weights_round_trip_half_and_errors(tmp_path):
    torch.manual_seed(2)
    model = ActorCritic(TINY, (16, 16))
    cam = {"width": 16, "height": 16, "hfov_deg": 56.0}
    path = save_weights(model, tmp_path / "w.pt", camera=cam, env={"max_depth": 10.0},
                        meta={"steps": 5}, half=True)  # fmt: skip
    loaded, info = load_weights(path)
    assert info["meta"]["steps"] == 5 and info["camera"] == cam
    rng = np.random.default_rng(0)
    batch = {k: v[None] for k, v in _obs(rng).items()}
    args = (torch.zeros(1, 1, dtype=torch.long), torch.zeros(1, 1))
    with torch.no_grad():
        a = model(*model.prepare(batch), *args, model.initial_hidden(1))[0]
        b = loaded(*loaded.prepare(batch), *args, loaded.initial_hidden(1))[0]
    assert torch.allclose(a, b, atol=2e-3)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match="could not be read"):
        load_weights(tmp_path / "junk.pt")
    with pytest.raises(WeightsError, match="not found"):
        load_weights(tmp_path / "missing.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(WeightsError, match="not a hybridnav"):
        load_weights(tmp_path / "other.pt")


def test_policy_config_rejects_impossible_values():
    with pytest.raises(ValueError, match="rgb, depth or egomap"):
        PolicyConfig(rgb=False, depth=False)
    with pytest.raises(ValueError, match="hidden_size"):
        PolicyConfig(hidden_size=0)
    with pytest.raises(ValueError, match="unknown policy config keys"):
        PolicyConfig.from_dict({"hiden_size": 3})


def test_depth_scan_sees_what_groupnorm_cannot(tmp_path):
    """The trunk (bias-free convolutions, GroupNorm) maps a depth image and the same image 5x
    farther to the same features; `depth_scan` — the nearest depth per vertical strip —
    tells them apart, reads dropout zeros as far, and survives the weights file."""
    torch.manual_seed(5)
    cfg = PolicyConfig(**{**TINY.to_dict(), "rgb": False, "depth_scan": 4})
    model = ActorCritic(cfg, (16, 16))
    near = 0.05 + 0.1 * torch.rand(1, 1, 16, 16)
    far = near * 5
    with torch.no_grad():
        assert torch.allclose(model.visual(near), model.visual(far), atol=1e-5)
        scan_near, scan_far = model.depth_scan(near), model.depth_scan(far)
    assert torch.allclose(scan_near[0], near[0, 0].reshape(16, 4, 4).amin(dim=(0, 2)))
    assert torch.allclose(scan_far, 5 * scan_near, atol=1e-6)
    holed = near.clone()
    holed[..., :4] = 0.0  # the first strip has no return
    assert model.depth_scan(holed)[0, 0] == 1.0
    goal, tokens, masks = torch.zeros(1, 3), torch.zeros(1, 1, dtype=torch.long), torch.ones(1, 1)
    with torch.no_grad():
        h = [model(x, goal, tokens, masks, model.initial_hidden(1))[2] for x in (near, far)]
    assert not torch.allclose(h[0], h[1], atol=1e-4)  # the GRU now knows how far the wall is
    path = save_weights(model, tmp_path / "s.pt", camera={"width": 16, "height": 16,
                        "hfov_deg": 56.0}, env={"max_depth": 10.0})  # fmt: skip
    loaded, _ = load_weights(path)
    assert loaded.config.depth_scan == 4 and loaded.scan_embedding is not None
    with pytest.raises(ValueError, match="needs the depth input"):
        PolicyConfig(depth=False, depth_scan=4)
    with pytest.raises(ValueError, match="depth_scan must be an integer"):
        PolicyConfig(depth_scan=-1)
    with pytest.raises(ValueError, match="more strips than the image is wide"):
        ActorCritic(PolicyConfig(**{**TINY.to_dict(), "depth_scan": 17}), (16, 16))


def test_odometry_tells_a_blocked_step_from_a_free_one():
    """With `odometry`, the same view and goal after a blocked forward step (no motion) and
    after a free one (0.25 m) give other odds; without it they cannot."""
    rng = np.random.default_rng(6)
    frame = {k: v[None] for k, v in _obs(rng).items()}
    blocked = {**frame, "odometry": np.zeros((1, 3), np.float32)}
    moved = {**frame, "odometry": np.array([[0.0, -0.25, 0.0]], np.float32)}
    tokens, masks = torch.zeros(1, 1, dtype=torch.long), torch.ones(1, 1)
    same = {}
    for flag in (False, True):
        torch.manual_seed(7)
        model = ActorCritic(PolicyConfig(**{**TINY.to_dict(), "odometry": flag}), (16, 16))
        assert model.config.goal_size == 3 + 2 * flag
        with torch.no_grad():
            logits = [model(*model.prepare(o), tokens, masks, model.initial_hidden(1))[0]
                      for o in (blocked, moved)]  # fmt: skip
        same[flag] = torch.allclose(logits[0], logits[1], atol=1e-7)
    assert same == {False: True, True: False}
    with pytest.raises(KeyError, match="odometry"):
        model.prepare(frame)
    with pytest.raises(ValueError, match="odometry must be true or false"):
        PolicyConfig(odometry=1)


def test_stop_within_masks_stop_only_where_the_goal_is_farther():
    """`policy.stop_within`: STOP has probability 0 where ρ > the radius, in sampling and in
    PPO's log-probs, and the network is unchanged where the goal is within it."""
    torch.manual_seed(0)
    base = ActorCritic(TINY, (16, 16))
    base.actor[-1].bias.data[0] = 8.0  # a planner that wants to STOP everywhere
    masked = ActorCritic(replace(TINY, stop_within=0.2), (16, 16))
    masked.load_state_dict(base.state_dict())
    rng = np.random.default_rng(0)
    frames = [_obs(rng), _obs(rng)]
    frames[0]["pointgoal_with_gps_compass"] = np.array([1.0, 0.3], np.float32)  # 1 m away
    frames[1]["pointgoal_with_gps_compass"] = np.array([0.15, -0.2], np.float32)  # within
    batch = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    image, goal = masked.prepare(batch)
    args = (image, goal, torch.zeros(1, 2, dtype=torch.long), torch.zeros(1, 2),
            masked.initial_hidden(2))  # fmt: skip
    with torch.no_grad():
        lb, vb, _ = base(*args)
        lm, vm, _ = masked(*args)
    p_far, p_near = torch.softmax(lm[0], -1)
    assert p_far[0] == 0.0 and torch.softmax(lb[0], -1)[0, 0] > 0.9
    assert torch.equal(lm[0, 0, 1:], lb[0, 0, 1:]) and torch.equal(lm[0, 1], lb[0, 1])
    assert p_near[0] > 0.9 and torch.equal(vm, vb)
    stop = torch.zeros(1, 2, dtype=torch.long)
    logp, _, entropy, logits = masked.evaluate_actions(*args, stop)
    assert torch.isfinite(logp).all() and torch.isfinite(entropy).all()
    assert logp[0, 0] < -1000 and logp[0, 1] > -0.2
    # A teacher's STOP that the mask forbids is no label; the one within the radius is.
    assert _labelled(stop, logits).tolist() == [[False, True]]
    assert _labelled(torch.tensor([[2, -1]]), logits).tolist() == [[True, False]]
    # Sampling 40 steps 1 m from the goal: never STOP; the unmasked planner mostly stops.
    chosen = {}
    for name, model in (("masked", masked), ("base", base)):
        planner = NeuralPlanner(model, seed=3)
        planner.reset()
        chosen[name] = []
        for _ in range(40):
            chosen[name].append(planner.act(frames[0]))
            planner.observe(chosen[name][-1])
    assert 0 not in chosen["masked"] and chosen["base"].count(0) > 30


def test_stop_within_rejects_impossible_values():
    for bad in (-0.1, math.nan, math.inf, True, "0.2"):
        with pytest.raises(ValueError, match="stop_within"):
            PolicyConfig(stop_within=bad)
    with pytest.raises(ValueError, match="stop_within masks"):
        ActorCritic(replace(TINY, stop_within=0.2), (16, 16), num_actions=2)
    assert PolicyConfig(stop_within=1).stop_within == 1.0


def test_temperature_sharpens_sampling_towards_the_argmax():
    """`temperature`: T = 1 is the trained policy (the same draws as the default), a small T
    samples the argmax, a large one nearly uniformly; impossible values are refused."""
    torch.manual_seed(2)
    model = ActorCritic(TINY, (16, 16))
    model.actor[-1].bias.data[:] = torch.tensor([-1.0, 1.0, 0.0, 0.0])  # a mild preference
    frame = _obs(np.random.default_rng(0))

    def actions(**kwargs) -> tuple[list[int], list[np.ndarray]]:
        planner = NeuralPlanner(model, seed=5, **kwargs)
        planner.reset()
        out, probs = [], []
        for _ in range(60):
            out.append(planner.act(frame))
            probs.append(planner.last_probs)
            planner.observe(1)  # the same executed history for every planner
        return out, probs

    default, p1 = actions()
    assert actions(temperature=1.0)[0] == default
    greedy, _ = actions(deterministic=True)
    cold, p_cold = actions(temperature=0.05)
    hot, p_hot = actions(temperature=50.0)
    assert cold == greedy and len(set(greedy)) == 1
    assert len(set(default)) > 1 and sum(a != greedy[0] for a in default) >= 10
    assert np.all(p_cold[0] <= 1.0) and p_cold[0].max() > 0.99
    assert p_hot[0].max() < 0.3 and len(set(hot)) == 4
    assert p1[0].max() < p_cold[0].max()
    for bad in (0.0, -1.0, math.nan, math.inf, True, "0.5"):
        with pytest.raises(ValueError, match="temperature"):
            NeuralPlanner(model, temperature=bad)


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")
def test_policy_images_are_the_networks_own_average_of_a_real_frame(tmp_path):
    """`PolicyImages` on a rendered env: its rgb_small / depth_small are the bits that
    `prepare_observations` computes from the raw frames (batched or not), at a size that
    divides the frame (a pool) and one that does not (area interpolation); the raw sensors
    leave the observation; bad sizes and parts are refused."""
    from gymnasium.utils.env_checker import check_env

    from hybridnav.planners.neural.images import PolicyImages
    from hybridnav.planners.neural.policy import SMALL_KEYS
    from hybridnav.scenes.primitives import box_room
    from hybridnav.scenes.scene import SceneMeta
    from hybridnav.sim.env import EnvConfig, PointNavEnv

    scene = box_room((4.0, 3.0)).build(SceneMeta("room"))
    sensors = ("rgb", "depth", "pointgoal_with_gps_compass")
    for size in ((60, 80), (16, 16)):  # 120x160 frames: /2 pools, 16x16 interpolates
        env = PointNavEnv(EnvConfig(sensors=sensors), scenes=[scene])
        wrapped = PolicyImages(env, size)
        assert set(wrapped.observation_space.spaces) == {
            "rgb_small", "depth_small", "pointgoal_with_gps_compass"}
        cfg = replace(TINY, input_size=size)
        raws, smalls = [], []
        obs, _ = env.reset(seed=3)
        small = wrapped._small(obs)
        for action in (2, 1, 1, 3, 1):
            raws.append(obs)
            smalls.append(small)
            obs, *_ = env.step(action)
            small = wrapped._small(obs)
        batch = {k: np.stack([o[k] for o in raws]) for k in sensors}
        mine = {k: np.stack([o[k] for o in smalls]) for k in smalls[0]}
        want, goal = prepare_observations(batch, cfg)
        got, goal2 = prepare_observations(mine, cfg)
        assert torch.equal(want, got) and torch.equal(goal, goal2)
        assert want.shape == (5, 4, *size) and float(want[:, :3].std()) > 0.01
        assert smalls[0][SMALL_KEYS["rgb"]].shape == (3, *size)
        env.close()
    check_env(PolicyImages(PointNavEnv(EnvConfig(sensors=sensors), scenes=[scene]), (16, 16)),
              skip_render_check=True)
    with pytest.raises(ValueError, match="another size"):
        prepare_observations(mine, replace(TINY, input_size=(32, 32)))
    env = PointNavEnv(EnvConfig(sensors=("depth", "pointgoal_with_gps_compass")), scenes=[scene])
    with pytest.raises(ValueError, match=r"\['rgb'\] missing"):
        PolicyImages(env, (16, 16))
    with pytest.raises(ValueError, match="size"):
        PolicyImages(env, (0, 16), parts=("depth",))


def test_compiled_area_mean_has_the_bits_of_the_policys_pool():
    """The compiled average behind `PolicyImages` (`hybridnav.sim.kernels.area_mean_*`)
    against `image_part`'s torch path: the same bits on random frames, for square and
    oblong windows, both cameras' sizes, depth with NaN, 0 and values past 1; sizes that
    do not divide the frame and other dtypes go to the torch path (None)."""
    from hybridnav.planners.neural.images import _area_mean
    from hybridnav.planners.neural.policy import image_part

    rng = np.random.default_rng(5)
    cases = [((120, 160), (30, 40)), ((120, 160), (60, 80)), ((256, 256), (64, 64)),
             ((120, 160), (40, 40)), ((120, 160), (120, 160))]  # fmt: skip
    for (h, w), size in cases:
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = (rng.random((h, w, 1), dtype=np.float32) * 1.3).astype(np.float32)
        depth[rng.random((h, w, 1)) < 0.05] = 0.0
        depth[0, :3, 0] = np.nan
        for part, frame in (("rgb", rgb), ("depth", depth), ("depth", depth[..., 0])):
            got = _area_mean(frame, part, size)
            assert got is not None, (part, size)
            want = image_part({part: frame[None]}, part, size)[0].numpy()
            assert got.shape == want.shape and got.dtype == np.float32
            np.testing.assert_array_equal(got, want)  # NaN where torch has NaN, bit for bit
            assert got.tobytes() == want.tobytes()
    frame = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    assert _area_mean(frame, "rgb", (16, 16)) is None  # 120 / 16: area interpolation
    assert _area_mean(frame.astype(np.float32), "rgb", (30, 40)) is None
    assert _area_mean(rng.random((120, 160)), "depth", (30, 40)) is None  # float64
