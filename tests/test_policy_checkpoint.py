"""Checkpoints: safetensors + JSON round trips and load_policy's contract (the authors' files: elsewhere)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from enavi_policy.errors import PolicyError
from enavi_policy.model.checkpoint import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    load_model,
    load_policy,
    save_checkpoint,
)
from enavi_policy.model.configuration import MODALITIES, PolicyConfig, TrainConfig
from enavi_policy.model.modeling import OBS_EVENTS, OBS_RGB, ENPPolicy

H, W = 48, 64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(modality: str, seed: int = 0) -> ENPPolicy:
    torch.manual_seed(seed)
    config = PolicyConfig(
        modality=modality, input_height=H, input_width=W, rgb_weights="none", action_scale=(0.4, 0.9)
    )  # type: ignore[arg-type]
    model = ENPPolicy(config)
    # Non-default BatchNorm statistics, so that a round trip that dropped them would show.
    model.train()
    with torch.no_grad():
        model(_batch_tensors(8) | {"action": torch.zeros(8, 2)})
    return model.eval()


def _rows(count: int = 3, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (count, H, W, 3), dtype=np.uint8)
    events = rng.poisson(1.0, (count, H, W, 2)).astype(np.uint16)
    return rgb, events


def _batch_tensors(count: int) -> dict[str, torch.Tensor]:
    rgb, events = _rows(count)
    return {OBS_RGB: torch.from_numpy(rgb), OBS_EVENTS: torch.from_numpy(events)}


@pytest.mark.parametrize("modality", MODALITIES)
def test_round_trip_is_exact_and_predict_follows_the_contract(tmp_path: Path, modality: str) -> None:
    model = _model(modality)
    folder = save_checkpoint(tmp_path / "ckpt", model, train_config=TrainConfig(split="multi_mixed"))
    assert sorted(p.name for p in folder.iterdir()) == [CONFIG_FILE, WEIGHTS_FILE, "train_config.json"]
    loaded = load_model(folder)
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    policy = load_policy(folder)
    assert policy.modality == modality
    rgb, events = _rows()
    action = policy.predict(rgb[0] if modality != "event" else None, events[0] if modality != "rgb" else None)
    assert action.shape == (2,) and action.dtype == np.float32
    expected = model.select_action({k: v[:1] for k, v in _batch_tensors(3).items()})[0].numpy()
    np.testing.assert_array_equal(action, expected)
    batch = policy.predict_batch(rgb, events)
    assert batch.shape == (3, 2)
    np.testing.assert_allclose(batch[0], action, atol=1e-6)


def test_a_training_run_folder_resolves_to_its_best_checkpoint(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "run" / "best", _model("event"))
    assert load_policy(tmp_path / "run").checkpoint == tmp_path / "run" / "best"
    with pytest.raises(PolicyError, match="no such checkpoint"):
        load_policy(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolicyError, match="not an eNavi checkpoint"):
        load_policy(tmp_path / "empty")


def test_bad_observations_are_refused_with_the_expected_form(tmp_path: Path) -> None:
    policy = load_policy(save_checkpoint(tmp_path / "ckpt", _model("fusion")))
    rgb, events = _rows(1)
    with pytest.raises(PolicyError, match="needs 'events'"):
        policy.predict(rgb[0], None)
    with pytest.raises(PolicyError, match=r"'rgb' has shape \(64, 48, 3\), this policy takes \(48, 64, 3\)"):
        policy.predict(rgb[0].transpose(1, 0, 2), events[0])
    with pytest.raises(PolicyError, match="'events' is float32, this policy takes the raw uint16 rows"):
        policy.predict(rgb[0], events[0].astype(np.float32))


def test_wrong_modality_or_shape_is_a_clear_error(tmp_path: Path) -> None:
    folder = save_checkpoint(tmp_path / "ckpt", _model("event"))
    with pytest.raises(PolicyError, match="an ENP-event checkpoint, but ENP-fusion was asked for"):
        load_model(folder, expect_modality="fusion")
    document = json.loads((folder / CONFIG_FILE).read_text())
    document["model"]["modality"] = "fusion"
    (folder / CONFIG_FILE).write_text(json.dumps(document))
    with pytest.raises(PolicyError, match=r"missing \d+: rgb_encoder\.") as caught:
        load_model(folder)
    assert "wrong shape" not in str(caught.value)  # pos has its two slots in every variant
    document["model"]["modality"] = "event"
    document["model"]["token_dim"] = 64
    (folder / CONFIG_FILE).write_text(json.dumps(document))
    with pytest.raises(PolicyError, match="wrong shape"):
        load_model(folder)
    document["format_version"] = 99
    (folder / CONFIG_FILE).write_text(json.dumps(document))
    with pytest.raises(PolicyError, match="format version 99"):
        load_model(folder)


def test_a_failed_save_leaves_no_checkpoint(tmp_path: Path) -> None:
    model = _model("event")
    model.config = model.config.replace(action_scale=None)
    with pytest.raises(PolicyError, match="action_scale is not set"):
        save_checkpoint(tmp_path / "ckpt", model)
    assert list(tmp_path.iterdir()) == []
