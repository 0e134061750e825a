"""The CarLLaVA-style model: shapes per configuration, it can learn, the paper's size builds, and
pretrained CLIP weights load from a local file in both public layouts."""

from __future__ import annotations

import pytest
import torch

from datagen.errors import InputError
from model.clip import load_clip_vision
from model.model import RMSNorm, apply_rotary, build_model, count_parameters, model_config, rotary


def batch(n: int = 4, rear: bool = False, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, 20)
    bend = torch.rand(n, 1, generator=g) - 0.5
    path = torch.stack([t.expand(n, -1) * 19, bend * (t * 19) ** 2 / 10], dim=-1)
    out = {
        "image": torch.randint(0, 256, (n, 3, 256, 512), dtype=torch.uint8, generator=g),
        "image_prev": torch.randint(0, 256, (n, 3, 256, 512), dtype=torch.uint8, generator=g),
        "image_rear": torch.randint(0, 256, (n, 3, 128, 256), dtype=torch.uint8, generator=g),
        "target_points": torch.randn(n, 2, 2, generator=g) * 20,
        "speed": torch.rand(n, generator=g) * 10,
        "accel": torch.randn(n, generator=g),
        "path": path,
        "waypoints": path[:, :10] * 0.5,
    }
    return out


@pytest.mark.parametrize("configuration", ["C1T1", "C1T2", "C2T1"])
def test_outputs_are_points_in_the_ego_frame_for_every_configuration(configuration):
    model = build_model(model_config("tiny", configuration=configuration)).eval()
    out = model(batch())
    assert out["path"].shape == (4, 20, 2) and out["waypoints"].shape == (4, 10, 2)
    assert out["loss"] > 0 and torch.isfinite(out["loss"])


def test_the_second_view_changes_the_prediction():
    """C1T2 reads the previous frame: the same current frame with another previous one differs."""
    model = build_model(model_config("tiny", configuration="C1T2")).eval()
    a, b = batch(), batch()
    b["image_prev"] = torch.flip(b["image_prev"], dims=[3])
    assert not torch.allclose(model(a)["waypoints"], model(b)["waypoints"])


def test_image_tokens_carry_their_row_and_column():
    """A uniform image's tokens differ by where they sit only with `image_positions`: the CNN's
    features are alike everywhere but at the zero-padded borders, and the decoder's rotary embedding
    gives a place in the flattened sequence, not a row and a column of the image."""
    image = torch.full((1, 3, 256, 512), 128, dtype=torch.uint8)
    for positions in (False, True):
        model = build_model(model_config("tiny", encoder="cnn", image_positions=positions)).eval()
        if positions:  # as training leaves them (they start at zero)
            torch.nn.init.normal_(model.row_position)
            torch.nn.init.normal_(model.column_position)
        inner = model.image_tokens(image, model.cfg.tiles).view(8, 8, -1)[3:6, 2:7]  # off the borders
        assert torch.allclose(inner[0, 0], inner[1, 0], atol=1e-5) != positions  # rows
        assert torch.allclose(inner[0, 0], inner[0, 1], atol=1e-5) != positions  # columns


@pytest.mark.e2e  # trains
def test_tiny_model_overfits_one_batch():
    torch.manual_seed(0)
    model = build_model(model_config("tiny"))
    data = batch(8)
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3)
    first = None
    for _ in range(200):
        loss = model(data)["loss"]
        first = first if first is not None else loss.item()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert loss.item() < first / 10, (first, loss.item())


@pytest.mark.e2e  # trains
def test_cnn_encoder_gives_the_decoder_a_wider_feature_map_and_learns():
    """--encoder cnn: the whole image at 256 x 128 through a small ResNet, 16 x 8 features merged to
    64 tokens (the tiny ViT sees 128 x 64 as 16), and one batch is overfitted like the ViT's."""
    cfg = model_config("tiny", encoder="cnn")
    model = build_model(cfg)
    assert model.vit is None and model.image_tokens(batch()["image"], cfg.tiles).shape == (4, 64, cfg.dim)
    torch.manual_seed(0)
    data = batch(8)
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3)
    first = model(data)["loss"].item()
    for _ in range(100):
        loss = model(data)["loss"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert loss.item() < first / 10, (first, loss.item())
    with pytest.raises(ValueError, match="stride"):
        model_config("tiny", encoder="cnn", cnn_widths=(32,))
    with pytest.raises(ValueError, match="encoder"):
        model_config("tiny", encoder="resnet")


def test_waypoints_start_from_driving_on_at_the_measured_speed_and_acceleration():
    """With the prior an untrained model already predicts driving straight on at the measured
    acceleration (its increments start near zero), braking no further than a standstill; without
    `accel_prior`, at constant speed."""
    data = batch()
    data["speed"], data["accel"] = torch.tensor([0.0, 5.0, 10.0, 4.0]), torch.tensor([2.0, 0.0, 1.0, -2.0])
    torch.manual_seed(0)
    plain = build_model(model_config("tiny", speed_prior=False)).eval()
    ahead = torch.arange(1, 11) * 0.25
    drive = {  # the prior's travel along x at 0.25 ... 2.5 s; the last car stands after 2 s at 4 m
        True: torch.stack([ahead**2, 5 * ahead, 10 * ahead + ahead**2 / 2, 4 * ahead - ahead**2]),
        False: torch.stack([0 * ahead, 5 * ahead, 10 * ahead, 4 * ahead]),
    }
    drive[True][3, 8:] = 4.0
    for accel_prior, travel in drive.items():
        torch.manual_seed(0)
        model = build_model(model_config("tiny", accel_prior=accel_prior)).eval()
        with torch.no_grad():
            wp, base = model(data)["waypoints"], plain(data)["waypoints"]
        assert torch.allclose(wp[..., 0] - base[..., 0], travel, atol=1e-4)  # the prior, exactly
        assert torch.allclose(wp[..., 1], base[..., 1])


def test_a_sample_is_read_alike_whatever_else_is_in_its_batch():
    """The measurements are divided by fixed scales, not batch-normalised: in training mode a batch
    norm read one car's speed against its batch's mean and spread, so a speed of 4 m/s meant
    something else in every batch of 16 (about +-1 m/s of noise on the demo's data)."""
    model = build_model(model_config("tiny")).train()
    a, b = batch(n=4, seed=0), batch(n=4, seed=1)
    b["image"] = a["image"]  # the image encoder's own batch norm then sees the same batch
    b = {k: torch.cat([a[k][:1], b[k][1:]]) for k in a}
    with torch.no_grad():
        assert torch.allclose(model(a)["waypoints"][0], model(b)["waypoints"][0], atol=1e-5)
        old = build_model(model_config("tiny", fixed_scales=False)).train()
        assert not torch.allclose(old(a)["waypoints"][0], old(b)["waypoints"][0], atol=1e-5)


def test_the_acceleration_is_an_input_when_configured():
    """Two cars alike but for their acceleration get different waypoints only with `accel_input`
    (beyond the prior: the measurement token carries it to the decoder)."""
    for accel_input in (False, True):
        model = build_model(model_config("tiny", accel_input=accel_input, speed_prior=False)).eval()
        data = batch(n=2)
        data = {k: v[:1].expand(2, *v.shape[1:]) for k, v in data.items()}
        data["accel"] = torch.tensor([-3.0, 3.0])
        with torch.no_grad():
            wp = model(data)["waypoints"]
        assert torch.allclose(wp[0], wp[1]) != accel_input


def test_horizon_weighting_weighs_a_near_miss_more_than_a_far_one():
    """Point k's squared error weighs 1/k: the same 1 m miss costs 10x more at 0.25 s than at 2.5 s."""
    model = build_model(model_config("tiny"))
    true = torch.zeros(1, 10, 2)
    near, far = true.clone(), true.clone()
    near[0, 0, 0], far[0, 9, 0] = 1.0, 1.0
    assert model._squared_error(near, true) == pytest.approx(10 * model._squared_error(far, true).item())
    plain = build_model(model_config("tiny", horizon_weighting=False))
    assert plain._squared_error(near, true) == pytest.approx(plain._squared_error(far, true).item())
    assert plain._squared_error(near, true) == pytest.approx(1.0 / 20)  # the mean over 10 x 2 numbers


def test_the_waypoint_loss_weighs_a_near_miss_by_the_square_of_its_horizon():
    """Waypoint k's squared error weighs 1/k**2 (the default waypoint_power): a 1 m miss of the first
    waypoint costs 100x one of the tenth, so the far points do not drown the near ones the speed
    is read from; the path keeps 1/k. waypoint_power 1 weighs the waypoints as the path."""

    def loss_of_a_miss_at(model, k: int, output: str = "waypoints") -> float:
        b = batch()
        with torch.no_grad():
            label = model(b)[output].clone()
            label[:, k, 0] += 1.0  # the label 1 m off the prediction at point k, right on elsewhere
            return model(dict(b, **{output: label}))[f"loss_{output}"].item()

    for power, ratio in ((2.0, 100.0), (1.0, 10.0)):
        model = build_model(model_config("tiny", waypoint_power=power)).eval()
        assert loss_of_a_miss_at(model, 0) == pytest.approx(ratio * loss_of_a_miss_at(model, 9), rel=1e-4)
        last = model.cfg.path_points - 1  # the path: 1/k whatever the waypoints' power
        path_ratio = (last + 1) * loss_of_a_miss_at(model, last, "path") / loss_of_a_miss_at(model, 0, "path")
        assert path_ratio == pytest.approx(1.0, rel=1e-4)
    assert model_config("tiny").waypoint_power == 2.0


def test_waypoints_only_ablation_ignores_the_path_loss():
    model = build_model(model_config("tiny", path_loss=0.0)).eval()
    out = model(batch())
    assert torch.allclose(out["loss"], out["loss_waypoints"] + model.cfg.stand_loss * out["loss_stand"])


def test_same_seed_same_weights():
    a, b = build_model(model_config("tiny"), seed=3), build_model(model_config("tiny"), seed=3)
    assert all(
        torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True)
    )


def test_rmsnorm_and_rotary_by_hand():
    x = torch.tensor([[3.0, 4.0]])
    assert torch.allclose(RMSNorm(2, eps=0.0)(x), x / (12.5**0.5))
    cos, sin = rotary(3, 2, 10000.0, torch.device("cpu"))  # one channel pair, angle = position
    v = torch.tensor([1.0, 0.0]).expand(1, 1, 3, 2)
    turned = apply_rotary(v, cos, sin)[0, 0]
    assert torch.allclose(
        turned[2], torch.tensor([torch.cos(torch.tensor(2.0)), torch.sin(torch.tensor(2.0))])
    )
    # Relative positions: the dot product of two rotated vectors depends on their offset only.
    q = torch.randn(1, 1, 1, 2).expand(1, 1, 3, 2)
    r = apply_rotary(q, cos, sin)[0, 0]
    assert torch.allclose(r[0] @ r[1], r[1] @ r[2], atol=1e-5)


@pytest.mark.slow
def test_base_builds_and_runs_one_forward_pass_at_batch_1():
    model = build_model(model_config("base")).eval()
    assert 45e6 < count_parameters(model.blocks) < 55e6  # the paper's 50M LLaMA
    assert model.vit.grid == 24 and len(model.vit.blocks) == 24  # ViT-L/14 at 336 px
    with torch.no_grad():
        out = model({k: v[:1] for k, v in batch(1).items()})
    assert out["waypoints"].shape == (1, 10, 2) and torch.isfinite(out["path"]).all()


# -- pretrained CLIP weights -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hf_clip():
    transformers = pytest.importorskip("transformers")
    torch.manual_seed(1)
    config = transformers.CLIPVisionConfig(
        hidden_size=64,
        intermediate_size=256,
        num_hidden_layers=2,
        num_attention_heads=2,
        image_size=64,
        patch_size=16,
        hidden_act="quick_gelu",
    )
    return transformers.CLIPVisionModel(config).eval()


def hf_patch_features(hf, x):
    """What our ViT computes, from Hugging Face's model: the post-LayerNorm patch tokens."""
    hidden = hf(pixel_values=x).last_hidden_state
    return hf.post_layernorm(hidden[:, 1:]).unflatten(1, (4, 4))


def assert_loads_to_the_same_features(path, hf) -> None:
    vit = build_model(model_config("tiny", quick_gelu=True)).vit.eval()
    load_clip_vision(vit, path)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        assert torch.allclose(vit(x), hf_patch_features(hf, x), atol=1e-5)


def test_hugging_face_clip_weights_give_the_same_features(hf_clip, tmp_path):
    path = tmp_path / "clip.bin"
    torch.save({f"vision_model.{k}": v for k, v in hf_clip.state_dict().items()}, path)
    assert_loads_to_the_same_features(path, hf_clip)


def test_open_clip_layout_loads_the_same_weights(hf_clip, tmp_path):
    """The same weights written in open_clip's names (fused in_proj, c_fc/c_proj) load to the same
    features."""
    hf = hf_clip.state_dict()
    oc = {
        "visual.conv1.weight": hf["embeddings.patch_embedding.weight"],
        "visual.class_embedding": hf["embeddings.class_embedding"],
        "visual.positional_embedding": hf["embeddings.position_embedding.weight"],
        "visual.proj": torch.zeros(64, 32),
    }
    for ours, theirs in (("ln_pre", "pre_layrnorm"), ("ln_post", "post_layernorm")):
        for kind in ("weight", "bias"):
            oc[f"visual.{ours}.{kind}"] = hf[f"{theirs}.{kind}"]
    for i in range(2):
        a, b = f"visual.transformer.resblocks.{i}.", f"encoder.layers.{i}."
        for kind in ("weight", "bias"):
            oc[f"{a}attn.in_proj_{kind}"] = torch.cat([hf[f"{b}self_attn.{x}_proj.{kind}"] for x in "qkv"])
            oc[f"{a}attn.out_proj.{kind}"] = hf[f"{b}self_attn.out_proj.{kind}"]
            oc[f"{a}ln_1.{kind}"], oc[f"{a}ln_2.{kind}"] = (
                hf[f"{b}layer_norm1.{kind}"],
                hf[f"{b}layer_norm2.{kind}"],
            )
            oc[f"{a}mlp.c_fc.{kind}"], oc[f"{a}mlp.c_proj.{kind}"] = (
                hf[f"{b}mlp.fc1.{kind}"],
                hf[f"{b}mlp.fc2.{kind}"],
            )
    path = tmp_path / "open_clip.pt"
    torch.save({"state_dict": {f"module.{k}": v for k, v in oc.items()}}, path)
    assert_loads_to_the_same_features(path, hf_clip)


def test_positions_are_resized_to_another_tile_size(hf_clip, tmp_path):
    path = tmp_path / "clip.bin"
    torch.save(hf_clip.state_dict(), path)
    vit = build_model(model_config("tiny", tile=96, quick_gelu=True)).vit  # a 6 x 6 grid from 4 x 4
    load_clip_vision(vit, path)
    assert vit.positional_embedding.shape == (37, 64)


def test_missing_or_mismatched_weights_are_clear_errors(hf_clip, tmp_path):
    vit = build_model(model_config("tiny")).vit
    with pytest.raises(InputError, match="no such file"):
        load_clip_vision(vit, tmp_path / "absent.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable weights file"):
        load_clip_vision(vit, garbage)
    path = tmp_path / "clip.bin"
    torch.save(hf_clip.state_dict(), path)
    wide = build_model(model_config("tiny", vit_width=128)).vit
    with pytest.raises(InputError, match="the model needs"):
        load_clip_vision(wide, path)
    other = tmp_path / "other.pt"
    torch.save({"weight": torch.zeros(3)}, other)
    with pytest.raises(InputError, match="not a CLIP vision checkpoint"):
        load_clip_vision(vit, other)


def test_accel_queries_hand_the_acceleration_to_the_waypoints_past_the_measurement_token():
    """`--accel queries` (the ego-state study's shortcut): with the measurement token silenced, two
    cars alike but for their acceleration still get different waypoints, and only then."""
    for queries in (False, True):
        model = build_model(model_config("tiny", accel_queries=queries, speed_prior=False)).eval()
        torch.nn.init.zeros_(model.measurement[-1].weight)
        torch.nn.init.zeros_(model.measurement[-1].bias)
        data = {k: v[:1].expand(2, *v.shape[1:]) for k, v in batch(n=2).items()}
        data["accel"] = torch.tensor([-3.0, 3.0])
        with torch.no_grad():
            wp = model(data)["waypoints"]
        assert torch.allclose(wp[0], wp[1]) != queries
    with pytest.raises(ValueError, match="accel_queries needs accel_input"):
        model_config("tiny", accel_queries=True, accel_input=False)


@pytest.mark.parametrize(
    "config", [{}, {"configuration": "C1T2"}, {"configuration": "C2T1"}, {"accel_queries": True}]
)
def test_the_stand_head_reads_the_images_alone_and_learns_whether_the_expert_stands(config):
    """The stand query sits before the measurement token in a causal decoder: a car's own speed,
    acceleration and target points cannot reach it (what the agent's start overrules at a standstill
    has to come from what the camera sees), while the images and the query itself do. Its label is
    whether the expert's waypoints imply a speed under STOP_BELOW."""
    model = build_model(model_config("tiny", **config)).eval()
    b = batch()
    other_state = dict(b, speed=b["speed"] + 5.0, accel=-b["accel"], target_points=b["target_points"] + 3.0)
    other_image = dict(b, image=255 - b["image"])
    with torch.no_grad():
        out = model(b)
        assert torch.equal(out["stand"], model(other_state)["stand"])
        assert not torch.allclose(out["stand"], model(other_image)["stand"])
        assert not torch.allclose(out["waypoints"], model(other_state)["waypoints"])
        model.stand_query.add_(1.0)  # the logit is read at the stand query's own place
        assert not torch.allclose(out["stand"], model(b)["stand"])
        model.stand_query.sub_(1.0)
        standing = dict(b, waypoints=torch.zeros(4, 10, 2))  # the expert stays where it stands
        going = dict(b, waypoints=torch.linspace(0.1, 1.0, 10).view(1, 10, 1).expand(4, 10, 2))
        for labels, stands in ((standing, 1.0), (going, 0.0)):  # 0.28 m in 0.5 s is 0.57 m/s: going
            logit = model(labels)["stand"]
            expected = torch.nn.functional.binary_cross_entropy_with_logits(logit, torch.full((4,), stands))
            assert model(labels)["loss_stand"].item() == pytest.approx(expected.item())
    assert "stand" not in build_model(model_config("tiny", stand_loss=0.0))(b)


@pytest.mark.e2e  # trains
def test_the_stand_head_learns_to_tell_a_standing_scene_from_a_moving_one():
    """Two scenes the images tell apart, one where the expert stands and one where it goes, and the
    same speed for both: the stand head learns which is which, as a speed-only rule could not."""
    torch.manual_seed(0)
    model = build_model(model_config("tiny", encoder="cnn"))
    b = batch(n=8)
    b["speed"] = torch.zeros(8)
    b["accel"] = torch.zeros(8)
    b["image"][:4] = 40  # dark scenes: the expert stands
    b["image"][4:] = 200
    b["waypoints"] = torch.cat(
        [torch.zeros(4, 10, 2), torch.linspace(0.2, 2.0, 10).view(1, 10, 1).expand(4, 10, 2)]
    ).contiguous()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    for _ in range(60):
        optimizer.zero_grad()
        model(b)["loss"].backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        stand = model(b)["stand"]
    assert (stand[:4] > 0).all() and (stand[4:] < 0).all()
