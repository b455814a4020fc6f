"""The ENP model: three variants from one config, frozen RGB backbone, pretrained initialisation."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torchvision

from enavi_policy.errors import PolicyError
from enavi_policy.model.configuration import MODALITIES, PolicyConfig, TrainConfig, load_config_file
from enavi_policy.model.modeling import (
    ACTION,
    OBS_EVENTS,
    OBS_RGB,
    OBS_RGB_FEATURES,
    ENPPolicy,
    build_policy,
    load_backbone_weights,
)

H, W = 48, 64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


SCALE = (0.5, 1.2)


def _config(modality: str, **changes) -> PolicyConfig:
    values = {"input_height": H, "input_width": W, "rgb_weights": "none", "action_scale": SCALE, **changes}
    return PolicyConfig(modality=modality, **values)


def _batch(batch_size: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return {
        OBS_RGB: torch.randint(0, 256, (batch_size, H, W, 3), generator=generator, dtype=torch.uint8),
        OBS_EVENTS: torch.randint(0, 6, (batch_size, H, W, 2), generator=generator).to(torch.uint16),
        ACTION: (torch.rand(batch_size, 2, generator=generator) - 0.5) * torch.tensor(SCALE),
    }


@pytest.mark.parametrize("modality", MODALITIES)
def test_each_variant_maps_raw_rows_to_bounded_physical_actions(modality: str) -> None:
    torch.manual_seed(0)
    model = ENPPolicy(_config(modality)).eval()
    tokens = model.tokens(_batch())
    assert tokens.shape == (4, 2 if modality == "fusion" else 1, 128)
    assert model.pos.shape == (1, 2, 128)  # the authors' two slots; one token takes slot 0
    action = model.select_action(_batch())
    assert action.shape == (4, 2) and action.dtype == torch.float32
    assert (action.abs() <= torch.tensor(SCALE)).all()
    loss, metrics = model.train()(_batch())
    assert loss.ndim == 0 and loss.requires_grad and 0 <= float(loss.detach()) <= 2
    assert metrics["abs_error_sum"].shape == (2,) and float(metrics["count"]) == 4
    top = {key.split(".")[0] for key in model.state_dict()}
    expected = {"pos", "encoder1", "norm", "policyhead"}
    expected |= {"rgb_encoder"} if modality != "event" else set()
    expected |= {"evt_encoder"} if modality != "rgb" else set()
    assert top == expected


def test_unused_modality_is_not_read() -> None:
    model = ENPPolicy(_config("event")).eval()
    batch = _batch()
    del batch[OBS_RGB]
    assert model.select_action(batch).shape == (4, 2)
    with pytest.raises(KeyError):
        ENPPolicy(_config("rgb")).eval().select_action({OBS_EVENTS: batch[OBS_EVENTS]})


@pytest.mark.parametrize("train_projection", [False, True])
def test_frozen_rgb_encoder_keeps_weights_and_batchnorm_statistics(train_projection: bool) -> None:
    torch.manual_seed(0)
    model = ENPPolicy(_config("fusion", train_rgb_projection=train_projection)).train()
    frozen_before = {k: v.clone() for k, v in model.rgb_encoder.features.state_dict().items()}
    events_before = {k: v.clone() for k, v in model.evt_encoder.state_dict().items()}
    projection_before = model.rgb_encoder.proj.weight.clone()
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-2)
    for seed in range(3):
        loss, _ = model(_batch(seed=seed))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert not model.rgb_encoder.features.training  # BatchNorm in eval mode although model.train()
    for key, value in model.rgb_encoder.features.state_dict().items():
        assert torch.equal(value, frozen_before[key]), key
    # The authors hard-freeze the projection too; training it is an option.
    assert torch.equal(model.rgb_encoder.proj.weight, projection_before) is not train_projection
    running_mean = next(k for k in events_before if k.endswith("running_mean"))
    assert not torch.equal(model.evt_encoder.state_dict()[running_mean], events_before[running_mean])


def test_cached_features_give_the_same_output_as_the_image() -> None:
    torch.manual_seed(0)
    model = ENPPolicy(_config("fusion")).eval()
    batch = _batch()
    features = model.rgb_backbone_features(batch[OBS_RGB])
    assert features.shape == (4, 576)
    cached = {OBS_RGB_FEATURES: features, OBS_EVENTS: batch[OBS_EVENTS]}
    torch.testing.assert_close(model.select_action(cached), model.select_action(batch), rtol=0, atol=1e-6)


def test_channels_last_gives_the_same_actions() -> None:
    torch.manual_seed(0)
    model = ENPPolicy(_config("fusion")).eval()
    batch = _batch()
    plain = model.select_action(batch)
    model.use_channels_last(True)
    torch.testing.assert_close(model.select_action(batch), plain, rtol=0, atol=1e-5)


def test_pretrained_file_initialises_both_encoders_event_conv_from_rgb_mean(tmp_path: Path) -> None:
    torch.manual_seed(3)
    reference = torchvision.models.mobilenet_v3_small(weights=None)
    path = tmp_path / "mobilenet_v3_small.pth"
    torch.save(reference.state_dict(), path)
    model, config = build_policy(_config("fusion", rgb_weights=str(path)))
    assert len(config.rgb_weights_sha256) == 64
    source = reference.features.state_dict()
    for key, value in model.rgb_encoder.features.state_dict().items():
        assert torch.equal(value, source[key]), key
    first = model.evt_encoder.features[0][0].weight
    assert first.shape == (16, 2, 3, 3)
    expected = source["0.0.weight"].mean(dim=1, keepdim=True).repeat(1, 2, 1, 1)
    assert torch.equal(first, expected)
    assert torch.equal(
        model.evt_encoder.features.state_dict()["1.block.0.0.weight"], source["1.block.0.0.weight"]
    )


def test_weight_files_that_are_not_mobilenet_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.pth"
    torch.save({"features.0.0.weight": torch.zeros(3, 3)}, path)
    with pytest.raises(PolicyError, match="not a torchvision MobileNetV3-Small"):
        load_backbone_weights(str(path))
    with pytest.raises(PolicyError, match="no such file"):
        load_backbone_weights(str(tmp_path / "missing.pth"))


def test_imagenet_weights_offline_is_one_line_never_random(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    try:
        state, sha256 = load_backbone_weights("imagenet")
    except PolicyError as error:  # this machine: no internet, no cached file
        message = str(error)
        assert "\n" not in message
        assert "--rgb-weights none" in message and str(tmp_path) in message
    else:  # a machine that could download it: then it is the real, hash-checked file
        assert state is not None and len(sha256) == 64


def test_bad_configuration_values_are_named() -> None:
    with pytest.raises(PolicyError, match="modality='lidar'"):
        PolicyConfig(modality="lidar")  # type: ignore[arg-type]
    with pytest.raises(PolicyError, match="num_heads=3"):
        PolicyConfig(num_heads=3)
    with pytest.raises(PolicyError, match="action_scale"):
        PolicyConfig(action_scale=(0.5, -1.0))
    with pytest.raises(PolicyError, match="batch_size=0"):
        TrainConfig(batch_size=0)
    with pytest.raises(PolicyError, match=r"unknown TrainConfig key.*lerning_rate"):
        TrainConfig.from_dict({"lerning_rate": 1e-3})
    round_trip = PolicyConfig.from_dict(_config("event").to_dict())
    assert round_trip == _config("event")


def test_config_file_sections(tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_text("model:\n  dropout: 0.0\ntrain:\n  learning_rate: 0.001\n")
    assert load_config_file(good) == ({"dropout": 0.0}, {"learning_rate": 0.001})
    bad = tmp_path / "bad.yaml"
    bad.write_text("optimizer:\n  lr: 1\n")
    with pytest.raises(PolicyError, match="unknown section"):
        load_config_file(bad)
