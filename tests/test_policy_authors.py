"""The authors' ENPNav and eNavi's ENP are one network: their files run in eNavi, ours in theirs.

``authors_enpnav.ENPNav`` is a re-creation of their class from its published facts (random
weights); every comparison calls it as their code does, with the inputs of its mode only, on the
tensors eNavi's preprocessing makes of the same raw rows.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from authors_enpnav import ENPNav

from enavi_policy.errors import PolicyError
from enavi_policy.model.authors import (
    AUTHORS_SPLITS,
    load_authors_state_dict,
    parse_authors_file_name,
    to_authors_state_dict,
)
from enavi_policy.model.checkpoint import CONFIG_FILE, load_model, load_policy, save_checkpoint
from enavi_policy.model.configuration import MODALITIES, PolicyConfig
from enavi_policy.model.export import main as export_main
from enavi_policy.model.modeling import OBS_EVENTS, OBS_RGB, ENPPolicy
from enavi_policy.model.processor import ENPProcessor

H, W = 48, 64
SCALE = (0.4, 0.9)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _rows(count: int = 4, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Scenes that differ from row to row: a shaded background, a bright blob, events on its edge."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    rgb = np.zeros((count, H, W, 3), np.uint8)
    events = np.zeros((count, H, W, 2), np.uint16)
    for i in range(count):
        cx, cy, radius = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(5, 15)
        blob = (xx - cx) ** 2 + (yy - cy) ** 2 < radius**2
        colour = rng.uniform(20, 230, 3)
        image = colour * (0.5 + 0.5 * xx[..., None] / W)
        image[blob] = 255 - colour
        rgb[i] = np.clip(image + rng.normal(0, 10, image.shape), 0, 255)
        edge = blob ^ np.roll(blob, 1, axis=1)
        events[i, ..., 0] = edge * rng.poisson(3, (H, W))
        events[i, ..., 1] = np.roll(edge, 2, axis=0) * rng.poisson(2, (H, W))
    return rgb, events


def _their_inputs(
    modality: str, rgb: np.ndarray, events: np.ndarray, **config: object
) -> dict[str, torch.Tensor]:
    """The keyword arguments their code passes: the preprocessed tensors of its mode's inputs."""
    processor = ENPProcessor(PolicyConfig(modality=modality, input_height=H, input_width=W, **config))  # type: ignore[arg-type]
    inputs = {}
    if modality != "event":
        inputs["rgb_img"] = processor.rgb(torch.from_numpy(rgb)).contiguous()  # (B, 3, H, W)
    if modality != "rgb":
        inputs["evt_img"] = processor.events(torch.from_numpy(events)).contiguous()  # (B, 2, H, W)
    return inputs


def _their_actions(network: ENPNav, modality: str, **config: object) -> np.ndarray:
    rgb, events = _rows()
    with torch.no_grad():
        return (
            network.eval()(**_their_inputs(modality, rgb, events, **config)) * torch.tensor(SCALE)
        ).numpy()


def _our_actions(policy_dir: Path) -> np.ndarray:
    policy = load_policy(policy_dir)
    rgb, events = _rows()
    return policy.predict_batch(
        rgb if policy.config.uses_rgb else None, events if policy.config.uses_events else None
    )


def _calibrated(network: torch.nn.Module, forward: Callable[[], object]) -> None:
    """BatchNorm statistics of real activations (every BatchNorm, frozen or not), as training leaves them.

    Random weights with torchvision's default statistics give a network whose output hardly
    depends on its input; with these, the actions differ from row to row, so that the
    comparisons below can fail.
    """
    batchnorms = [m for m in network.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    for module in batchnorms:
        module.momentum = None  # the plain average over the calibration batch
        module.train()
    with torch.no_grad():
        forward()
    network.eval()


def _input_dependent(actions: np.ndarray) -> np.ndarray:
    assert np.ptp(actions, axis=0).min() > 1e-2, actions  # the rows give different actions
    return actions


def _their_file(folder: Path, modality: str, seed: int = 0, name: str | None = None) -> tuple[Path, ENPNav]:
    torch.manual_seed(seed)
    network = ENPNav()
    rgb, events = _rows(16, seed=seed + 100)
    _calibrated(network, lambda: network(**_their_inputs("fusion", rgb, events)))
    path = folder / (name or f"p1_low_{modality}_e23_val0.0358.pt")
    torch.save(network.state_dict(), path)
    return path, network


def _import(path: Path, out: Path, *extra: str) -> int:
    argv = ["import-authors", "--state-dict", str(path), "--action-scale", *map(str, SCALE)]
    argv += ["--input-size", str(H), str(W), "--out", str(out), *extra]
    return export_main(argv)


def test_the_networks_have_the_same_parameters_dropouts_and_freezing() -> None:
    theirs = ENPNav()
    their_shapes = {k: v.shape for k, v in theirs.state_dict().items()}
    their_grad = {k: p.requires_grad for k, p in theirs.named_parameters()}
    unused = {"rgb": "evt_encoder.", "event": "rgb_encoder.", "fusion": "-"}
    for modality in MODALITIES:
        ours = ENPPolicy(PolicyConfig(modality=modality, input_height=H, input_width=W, rgb_weights="none"))
        expected = {k: v for k, v in their_shapes.items() if not k.startswith(unused[modality])}
        assert {k: v.shape for k, v in ours.state_dict().items()} == expected
        assert {k: p.requires_grad for k, p in ours.named_parameters()} == {
            k: v for k, v in their_grad.items() if k in expected
        }
        assert ours.pos.shape == (1, 2, 128)
    assert not any(their_grad[k] for k in their_grad if k.startswith("rgb_encoder."))  # proj frozen too
    ours = ENPPolicy(PolicyConfig(modality="fusion", input_height=H, input_width=W, rgb_weights="none"))
    dropouts = {n: m.p for n, m in ours.named_modules() if isinstance(m, torch.nn.Dropout)}
    dropouts["attention"] = ours.encoder1.msa_block.multihead_attn.dropout
    theirs_dropouts = {n: m.p for n, m in theirs.named_modules() if isinstance(m, torch.nn.Dropout)}
    theirs_dropouts["attention"] = theirs.encoder1.msa_block.multihead_attn.dropout
    assert dropouts == theirs_dropouts
    assert set(dropouts.values()) == {0.1}
    assert [type(m).__name__ for m in ours.policyhead.net] == [
        "LayerNorm",
        "Linear",
        "GELU",
        "Dropout",
        "Linear",
    ]


def test_our_frozen_encoder_keeps_its_batchnorm_in_eval_mode_theirs_does_not() -> None:
    ours = ENPPolicy(
        PolicyConfig(modality="fusion", input_height=H, input_width=W, rgb_weights="none")
    ).train()
    theirs = ENPNav().train()
    batchnorm = torch.nn.BatchNorm2d
    assert not any(m.training for m in ours.rgb_encoder.modules() if isinstance(m, batchnorm))
    assert all(m.training for m in ours.evt_encoder.modules() if isinstance(m, batchnorm))
    # Their model.train() sets the frozen encoder's BatchNorm back to training mode (documented).
    assert all(m.training for m in theirs.rgb_encoder.modules() if isinstance(m, batchnorm))


@pytest.mark.parametrize("modality", MODALITIES)
def test_their_file_imports_and_acts_as_their_network(
    tmp_path: Path, modality: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path, network = _their_file(tmp_path, modality)
    assert _import(path, tmp_path / "ckpt") == 0  # the mode from the released file name
    out = capsys.readouterr().out.strip()
    assert out.startswith(f"{tmp_path / 'ckpt'}: ENP-{modality} (from the file name), ")
    unused = {"rgb": "evt_encoder", "event": "rgb_encoder"}.get(modality)
    if unused:
        assert f"{unused} (" in out and "unused by ENP-" in out and out.endswith("not loaded")
        assert not any(k.startswith(unused) for k in load_model(tmp_path / "ckpt").state_dict())
    else:
        assert "unused" not in out
    np.testing.assert_allclose(
        _our_actions(tmp_path / "ckpt"), _their_actions(network, modality), rtol=0, atol=1e-5
    )
    metrics = json.loads((tmp_path / "ckpt" / "metrics.json").read_text())
    assert (
        metrics["split"] == "single_mixed" and metrics["epoch"] == 23 and metrics["val_mae_total"] == 0.0358
    )
    # The same with the mode given and a name that says nothing.
    plain = tmp_path / "enp.pt"
    plain.write_bytes(path.read_bytes())
    assert _import(plain, tmp_path / "ckpt2", "--modality", modality) == 0
    np.testing.assert_allclose(
        _our_actions(tmp_path / "ckpt2"), _our_actions(tmp_path / "ckpt"), rtol=0, atol=0
    )


@pytest.mark.parametrize("modality", MODALITIES)
def test_our_checkpoint_loads_strictly_into_their_network_and_acts_the_same(
    tmp_path: Path, modality: str, capsys: pytest.CaptureFixture[str]
) -> None:
    config = PolicyConfig(
        modality=modality, input_height=H, input_width=W, rgb_weights="none", action_scale=SCALE
    )
    torch.manual_seed(3)
    ours = ENPPolicy(config)
    rgb, events = _rows(16, seed=103)
    _calibrated(
        ours,
        lambda: ours.predict_normalised(
            {OBS_RGB: torch.from_numpy(rgb), OBS_EVENTS: torch.from_numpy(events)}
        ),
    )
    save_checkpoint(tmp_path / "ckpt", ours)
    out = tmp_path / f"all_{modality}_e7_val0.0500.pt"
    argv = ["to-authors", "--checkpoint", str(tmp_path / "ckpt"), "--out", str(out)]
    assert export_main(argv) == 0
    printed = capsys.readouterr().out.strip()
    assert "action = tanh output * [0.4 m/s, 0.9 rad/s]" in printed and "\n" not in printed
    assert ("filled with fresh weights" in printed) == (modality != "fusion")
    state = torch.load(out, weights_only=True)
    assert type(state) is dict and all(isinstance(v, torch.Tensor) for v in state.values())
    theirs = ENPNav()
    theirs.load_state_dict(state, strict=True)
    np.testing.assert_allclose(
        _their_actions(theirs, modality), _our_actions(tmp_path / "ckpt"), rtol=0, atol=1e-5
    )
    # And back: the file imports into the same weights (the filled encoder left out again).
    assert _import(out, tmp_path / "back") == 0
    back = load_model(tmp_path / "back").state_dict()
    assert back.keys() == ours.state_dict().keys()
    for key, value in ours.state_dict().items():
        assert torch.equal(back[key], value), key


def test_the_preprocessing_an_import_assumes_can_be_set(tmp_path: Path) -> None:
    path, network = _their_file(tmp_path, "fusion", seed=4)
    raw = {"rgb_mean": (0.0, 0.0, 0.0), "rgb_std": (1.0, 1.0, 1.0), "event_transform": "counts"}
    extra = ["--rgb-mean", "0", "0", "0", "--rgb-std", "1", "1", "1", "--event-transform", "counts"]
    assert _import(path, tmp_path / "ckpt", *extra) == 0
    config = load_model(tmp_path / "ckpt").config
    assert (config.rgb_mean, config.rgb_std, config.event_transform) == (
        (0.0, 0.0, 0.0),
        (1.0, 1.0, 1.0),
        "counts",
    )
    rgb, events = _rows()
    inputs = _their_inputs("fusion", rgb, events, **raw)
    torch.testing.assert_close(inputs["evt_img"], torch.from_numpy(events).permute(0, 3, 1, 2).float())
    torch.testing.assert_close(inputs["rgb_img"], torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255)
    np.testing.assert_allclose(
        _our_actions(tmp_path / "ckpt"), _their_actions(network, "fusion", **raw), rtol=0, atol=1e-5
    )
    # With the default (ImageNet, log1p) assumption the same file acts differently on these rows.
    assert _import(path, tmp_path / "default") == 0
    assert np.abs(_our_actions(tmp_path / "default") - _our_actions(tmp_path / "ckpt")).max() > 1e-4


def _fails_in_one_line(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert export_main(argv) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("enavi-export: ") and "\n" not in error
    return error


def test_a_file_without_its_mode_or_of_the_wrong_mode_fails_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = _their_file(tmp_path, "event", name="enp_policy.pt")
    base = [
        "import-authors",
        "--state-dict",
        str(path),
        "--action-scale",
        "0.4",
        "0.9",
        "--out",
        str(tmp_path / "c"),
    ]
    error = _fails_in_one_line(capsys, base)
    assert "keys cannot tell" in error and "--modality" in error
    named, _ = _their_file(tmp_path, "event", name="p1_event_e29_val0.0393.pt")
    argv = [
        "import-authors",
        "--state-dict",
        str(named),
        "--action-scale",
        "0.4",
        "0.9",
        "--modality",
        "fusion",
    ]
    error = _fails_in_one_line(capsys, [*argv, "--out", str(tmp_path / "c")])
    assert "the file name says ENP-event, --modality says ENP-fusion" in error
    assert not (tmp_path / "c").exists()
    # The reverse: a checkpoint written under a released name of another mode.
    config = PolicyConfig(
        modality="fusion", input_height=H, input_width=W, rgb_weights="none", action_scale=SCALE
    )
    save_checkpoint(tmp_path / "fusion", ENPPolicy(config))
    wrong = tmp_path / "p1_rgb_e48_val0.0548.pt"
    error = _fails_in_one_line(
        capsys, ["to-authors", "--checkpoint", str(tmp_path / "fusion"), "--out", str(wrong)]
    )
    assert "the name says ENP-rgb, the checkpoint is ENP-fusion" in error
    assert not wrong.exists() and sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_a_file_of_the_wrong_shape_fails_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, network = _their_file(tmp_path, "fusion", name="all_fusion_e21_val0.0402.pt")
    state = network.state_dict()
    state["pos"] = torch.zeros(1, 1, 128)  # eNavi's old single-input layout
    torch.save(state, path)
    error = _fails_in_one_line(
        capsys,
        [
            "import-authors",
            "--state-dict",
            str(path),
            "--action-scale",
            "1",
            "1",
            "--out",
            str(tmp_path / "c"),
        ],
    )
    assert error.endswith(
        "not the authors' ENPNav layout (wrong shape 1: pos (1, 1, 128) (model (1, 2, 128)))"
    )
    # The head of eNavi's old layout (no LayerNorm): what the issue saw, the other way round.
    state = network.state_dict()
    state["policyhead.net.0.weight"] = torch.zeros(32, 128)
    state["policyhead.net.3.weight"] = state.pop("policyhead.net.4.weight")
    state["policyhead.net.3.bias"] = state.pop("policyhead.net.4.bias")
    del state["policyhead.net.1.weight"], state["policyhead.net.1.bias"]
    with pytest.raises(
        PolicyError,
        match=(
            r"missing 4: policyhead\.net\.1\.bias, policyhead\.net\.1\.weight, policyhead\.net\.4\.bias, "
            r"policyhead\.net\.4\.weight; "
            r"unexpected 2: policyhead\.net\.3\.bias, policyhead\.net\.3\.weight; "
            r"wrong shape 1: policyhead\.net\.0\.weight \(32, 128\)"
        ),
    ):
        load_authors_state_dict(state, modality="fusion", action_scale=(1.0, 1.0), input_size=(H, W))
    state = network.state_dict()
    state["encoder1.extra_gate.weight"] = torch.zeros(3)
    del state["policyhead.net.4.bias"]
    with pytest.raises(
        PolicyError, match=r"missing 1: policyhead\.net\.4\.bias; unexpected 1: encoder1\.extra_gate"
    ):
        load_authors_state_dict(state, modality="rgb", action_scale=(1.0, 1.0), input_size=(H, W))
    assert not (tmp_path / "c").exists()


def test_wrappers_and_prefixes_are_removed_and_pickles_refused(tmp_path: Path) -> None:
    _, network = _their_file(tmp_path, "rgb")
    wrapped = {"state_dict": {f"module.{k}": v for k, v in network.state_dict().items()}}
    model, report = load_authors_state_dict(wrapped, modality="rgb", action_scale=SCALE, input_size=(H, W))
    assert report.stripped_prefix == "module." and report.unused_encoder == "evt_encoder"
    assert report.loaded_keys == len(model.state_dict())
    path = tmp_path / "evil.pt"
    with path.open("wb") as stream:
        pickle.dump({"rgb_encoder.x": _NotATensor()}, stream, protocol=2)
    with pytest.raises(PolicyError, match="not loadable with weights_only=True"):
        load_authors_state_dict(path, modality="rgb", action_scale=SCALE)


class _NotATensor:
    """Anything a pickle could smuggle in."""


def test_released_file_names_are_read() -> None:
    parsed = parse_authors_file_name("all_low_event_e10_val0.0416.pt")
    assert parsed is not None
    assert (parsed.split, parsed.modality, parsed.epoch, parsed.val_mae) == ("all_low", "event", 10, 0.0416)
    assert parsed.enavi_split == "multi_mixed"
    assert parse_authors_file_name("p1_fusion_e19_val0.0388.pt").enavi_split == "single_normal"  # type: ignore[union-attr]
    assert parse_authors_file_name("p2_fusion_e19_val0.0388.pt") is None
    assert parse_authors_file_name("p1_fusion.pt") is None
    assert set(AUTHORS_SPLITS.values()) == {"single_normal", "single_mixed", "multi_normal", "multi_mixed"}


def test_an_old_layout_checkpoint_is_refused_in_one_line(tmp_path: Path) -> None:
    config = PolicyConfig(
        modality="event", input_height=H, input_width=W, rgb_weights="none", action_scale=SCALE
    )
    folder = save_checkpoint(tmp_path / "ckpt", ENPPolicy(config))
    document = json.loads((folder / CONFIG_FILE).read_text())
    document["format_version"] = 1
    (folder / CONFIG_FILE).write_text(json.dumps(document))
    with pytest.raises(PolicyError, match="format version 1 \\(the old ENP layout") as caught:
        load_policy(folder)
    assert "\n" not in str(caught.value) and "retrain" in str(caught.value)


def test_to_authors_fills_the_missing_encoder_reproducibly_without_moving_the_rng() -> None:
    config = PolicyConfig(
        modality="event", input_height=H, input_width=W, rgb_weights="none", action_scale=SCALE
    )
    model = ENPPolicy(config)
    torch.manual_seed(11)
    before = torch.get_rng_state()
    first, report = to_authors_state_dict(model)
    assert torch.equal(torch.get_rng_state(), before)
    second, _ = to_authors_state_dict(model)
    assert report.filled_encoder == "rgb_encoder" and report.keys == len(ENPNav().state_dict())
    assert all(torch.equal(first[k], second[k]) for k in first)
    assert list(first) == list(ENPNav().state_dict())


@pytest.mark.slow
def test_an_imported_file_exports_to_onnx_and_the_runner_acts_as_their_network(tmp_path: Path) -> None:
    from enavi_policy.model.export import export_onnx
    from enavi_policy.runtime.policy_runner import OnnxPolicyRunner

    for modality in ("event", "fusion"):
        path, network = _their_file(tmp_path, modality, seed=7)
        assert _import(path, tmp_path / f"ckpt_{modality}") == 0
        onnx_path = tmp_path / f"{modality}.onnx"
        assert export_onnx(tmp_path / f"ckpt_{modality}", onnx_path) <= 1e-4
        runner = OnnxPolicyRunner(onnx_path)
        assert runner.modality == modality and runner.action_scale == pytest.approx(SCALE)
        rgb, events = _rows()
        got = np.stack(
            [runner.predict(rgb[i] if modality != "event" else None, events[i]) for i in range(len(rgb))]
        )
        np.testing.assert_allclose(got, _their_actions(network, modality), rtol=0, atol=1e-4)


@pytest.mark.slow
@pytest.mark.ros
def test_the_policy_node_drives_with_an_imported_file(
    tmp_path: Path, ros_context: object, ros_executor: object, make_node: object, spin: object
) -> None:
    pytest.importorskip("rclpy")
    from enavi_msgs.msg import SyncedObservation
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from enavi_policy.model.export import export_onnx
    from enavi_policy.runtime.policy_node import PolicyNode

    path, network = _their_file(tmp_path, "fusion", seed=9)
    assert _import(path, tmp_path / "ckpt") == 0
    export_onnx(tmp_path / "ckpt", tmp_path / "fusion.onnx")
    answers: list = []
    policy = PolicyNode(
        context=ros_context,
        parameter_overrides={
            "model_path": str(tmp_path / "fusion.onnx"),
            "require_teleop": False,
            "start_enabled": True,
        },
        answer_listener=answers.append,
    )
    ros_executor.add_node(policy)  # type: ignore[attr-defined]
    try:
        feed = make_node("authors_feed")  # type: ignore[operator]
        publisher = feed.create_publisher(
            SyncedObservation,
            "/enavi/observation",
            QoSProfile(depth=2, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        rgb, events = _rows(1)
        message = SyncedObservation()
        message.rgb.height, message.rgb.width, message.rgb.encoding, message.rgb.step = H, W, "rgb8", W * 3
        message.rgb.data = rgb[0].tobytes()
        message.events.height, message.events.width, message.events.encoding = H, W, "16UC2"
        message.events.step, message.events.data = W * 4, events[0].tobytes()

        def publish() -> None:
            message.header.stamp = feed.get_clock().now().to_msg()
            publisher.publish(message)

        feed.create_timer(1 / 30, publish)
        assert spin(lambda: len(answers) >= 3, timeout_s=15.0)  # type: ignore[operator]
        with torch.no_grad():
            expected = (network.eval()(**_their_inputs("fusion", rgb, events)) * torch.tensor(SCALE))[
                0
            ].numpy()
        for answer in answers:
            np.testing.assert_allclose(answer.action, expected, rtol=0, atol=1e-4)
    finally:
        ros_executor.remove_node(policy)  # type: ignore[attr-defined]
        policy.destroy_node()
