"""Loading and running exported policies: the ONNX contract, providers, image conversion, torch."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import onnx
import pytest

from enavi_policy.runtime.policy_runner import (
    OnnxPolicyRunner,
    PolicyRunnerError,
    TorchPolicyRunner,
    image_to_array,
    load_runner,
    resolve_providers,
)
from enavi_testing.tiny_onnx import build_tiny_policy, tiny_policy_reference

RNG = np.random.default_rng(7)


@pytest.mark.parametrize("modality", ["rgb", "event", "fusion"])
def test_tiny_models_run_and_match_their_reference(tmp_path: Path, modality: str) -> None:
    weights = {"rgb": [[0.8, -1.2]], "event": [[0.5, 0.1], [-0.4, 0.3]], "fusion": [[1, 0], [0, 1], [-1, 1]]}
    path = build_tiny_policy(
        tmp_path / "p.onnx", modality=modality, height=9, width=16, weights=weights[modality]
    )
    runner = OnnxPolicyRunner(path)
    assert runner.modality == modality
    assert runner.input_hw == (9, 16)
    assert runner.action_scale == (0.5, 1.5)
    assert runner.providers == ["CPUExecutionProvider"]
    for _ in range(3):
        rgb = RNG.integers(0, 256, (9, 16, 3), dtype=np.uint8)
        events = RNG.integers(0, 4, (9, 16, 2), dtype=np.uint16)
        got = runner.predict(rgb if modality != "event" else None, events if modality != "rgb" else None)
        want = tiny_policy_reference(rgb, events, modality=modality, weights=weights[modality])
        assert got.dtype == np.float32
        assert got.shape == (2,)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_a_missing_input_is_a_clear_error(tmp_path: Path) -> None:
    runner = OnnxPolicyRunner(build_tiny_policy(tmp_path / "f.onnx", modality="fusion"))
    with pytest.raises(PolicyRunnerError, match="the fusion model needs 'events'"):
        runner.predict(np.zeros((18, 32, 3), np.uint8), None)


def _edit(path: Path, edit: str) -> Path:
    model = onnx.load(str(path))
    if edit == "no modality":
        del model.metadata_props[:]
    elif edit == "bad modality":
        for prop in model.metadata_props:
            if prop.key == "enavi.modality":
                prop.value = "thermal"
    elif edit == "wrong size":
        for prop in model.metadata_props:
            if prop.key == "enavi.input_width":
                prop.value = "64"
    elif edit == "float rgb":
        model.graph.input[0].type.tensor_type.elem_type = onnx.TensorProto.FLOAT
        model.graph.node[0].op_type = "Identity"
        del model.graph.node[0].attribute[:]
    elif edit == "renamed output":
        model.graph.output[0].name = "velocity"
        model.graph.node[-1].output[0] = "velocity"
    out = path.with_name(f"{edit.replace(' ', '_')}.onnx")
    onnx.save(model, str(out))
    return out


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        ("no modality", "metadata enavi.modality is None, not one of rgb, event, fusion"),
        ("bad modality", "metadata enavi.modality is 'thermal'"),
        ("wrong size", "input 'rgb' is tensor(uint8) [1, 18, 32, 3], expected tensor(uint8) [1, 18, 64, 3]"),
        ("float rgb", "input 'rgb' is tensor(float) [1, 18, 32, 3], expected tensor(uint8)"),
        ("renamed output", "no output 'action' float32 [1, 2]"),
    ],
)
def test_models_that_break_the_contract_are_refused_at_load(tmp_path: Path, edit: str, reason: str) -> None:
    broken = _edit(build_tiny_policy(tmp_path / "rgb.onnx", modality="rgb"), edit)
    with pytest.raises(PolicyRunnerError) as refused:
        OnnxPolicyRunner(broken)
    text = str(refused.value)
    assert text.startswith(f"model_path {broken}: ")
    assert reason in text
    assert "\n" not in text


def test_unreadable_and_missing_files_are_refused(tmp_path: Path) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(PolicyRunnerError, match="onnxruntime cannot load it"):
        OnnxPolicyRunner(junk)
    with pytest.raises(PolicyRunnerError, match="no such file"):
        load_runner(str(tmp_path / "absent.onnx"))
    with pytest.raises(PolicyRunnerError, match="parameter model_path = ''"):
        load_runner("")


def test_providers_resolve_aliases_and_report_missing_ones() -> None:
    available = ["CPUExecutionProvider"]
    assert resolve_providers(["tensorrt", "cuda", "cpu"], available) == (
        ["CPUExecutionProvider"],
        ["TensorrtExecutionProvider", "CUDAExecutionProvider"],
    )
    with pytest.raises(PolicyRunnerError, match=r"none of the execution providers \['cuda'\] is available"):
        resolve_providers(["cuda"], available)


def test_torch_backend_is_a_one_line_error_without_checkpoint_support(tmp_path: Path) -> None:
    checkpoint = tmp_path / "ckpt"
    checkpoint.mkdir()
    if importlib.util.find_spec("enavi_policy.model.checkpoint") is None:
        with pytest.raises(PolicyRunnerError, match=r"enavi_policy\.checkpoint is not available") as refused:
            load_runner(str(checkpoint))  # a folder: the torch backend
        assert "enavi-export --format onnx" in str(refused.value)
    else:  # once checkpoint support is installed, an empty folder is still refused in one line
        with pytest.raises(Exception) as refused:  # its error type belongs to that module
            TorchPolicyRunner(checkpoint)
        assert "\n" not in str(refused.value)


def test_image_to_array_handles_padding_and_byte_order() -> None:
    pixels = RNG.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    padded = np.zeros((4, 20), np.uint8)
    padded[:, :15] = pixels.reshape(4, 15)
    out = image_to_array(
        encoding="rgb8", height=4, width=5, step=20, is_bigendian=False, data=padded.tobytes()
    )
    np.testing.assert_array_equal(out, pixels)
    counts = RNG.integers(0, 65535, (3, 2, 2), dtype=np.uint16)
    big = counts.astype(">u2").tobytes()
    out = image_to_array(encoding="16UC2", height=3, width=2, step=8, is_bigendian=True, data=big)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, counts)
    unpadded = counts.tobytes()
    view = image_to_array(encoding="16UC2", height=3, width=2, step=8, is_bigendian=False, data=unpadded)
    np.testing.assert_array_equal(view, counts)
    with pytest.raises(PolicyRunnerError, match="encoding 'bgr8'"):
        image_to_array(encoding="bgr8", height=1, width=1, step=3, is_bigendian=False, data=b"abc")
    with pytest.raises(PolicyRunnerError, match="do not hold it"):
        image_to_array(encoding="rgb8", height=2, width=2, step=6, is_bigendian=False, data=b"\0" * 6)


@pytest.mark.slow
def test_a_torch_module_exported_with_dynamo_follows_the_contract(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")

    class Steer(torch.nn.Module):  # preprocessing and output scaling inside the graph
        def __init__(self) -> None:
            super().__init__()
            self.head = torch.nn.Linear(5, 2)
            self.register_buffer("scale", torch.tensor([0.5, 1.5]))

        def forward(self, rgb: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
            rgb_features = rgb.float().mean(dim=(1, 2)) / 255.0  # (1, 3)
            event_features = events.float().mean(dim=(1, 2))  # (1, 2)
            return torch.tanh(self.head(torch.cat([rgb_features, event_features], dim=1))) * self.scale

    torch.manual_seed(0)
    module = Steer().eval()
    rgb = torch.randint(0, 256, (1, 12, 20, 3), dtype=torch.uint8)
    events = torch.randint(0, 5, (1, 12, 20, 2), dtype=torch.int32).to(torch.uint16)
    program = torch.onnx.export(
        module, (rgb, events), input_names=["rgb", "events"], output_names=["action"], dynamo=True
    )
    model = program.model_proto
    props = {
        "enavi.modality": "fusion",
        "enavi.input_height": "12",
        "enavi.input_width": "20",
        "enavi.action_scale": json.dumps([0.5, 1.5]),
        "enavi.software": "test",
        "enavi.checkpoint_sha256": "",
    }
    onnx.helper.set_model_props(model, props)
    path = tmp_path / "steer.onnx"
    onnx.save(model, str(path))
    runner = OnnxPolicyRunner(path)
    with torch.no_grad():
        expected = module(rgb, events).numpy()[0]
    got = runner.predict(rgb.numpy()[0], events.numpy()[0])
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
