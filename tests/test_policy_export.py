"""enavi-export: ONNX (opset 18) and TorchScript files that take raw rows and return m/s, rad/s."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import pytest
import torch

from benchmarks.policy import main as bench_main
from enavi_policy.model import export as export_module
from enavi_policy.model.checkpoint import checkpoint_sha256, load_policy, save_checkpoint
from enavi_policy.model.configuration import MODALITIES, PolicyConfig
from enavi_policy.model.export import export_torchscript, main
from enavi_policy.model.modeling import ENPPolicy
from enavi_sync.formats import episode_file as ef
from enavi_testing.policy_episodes import write_blob_episode

H, W = 32, 48


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def rows(tmp_path_factory: pytest.TempPathFactory) -> tuple[np.ndarray, np.ndarray]:
    path = tmp_path_factory.mktemp("episode") / "ep.h5"
    write_blob_episode(path, frames=4, height=H, width=W)
    with ef.open_episode(path) as episode:
        return episode[ef.RGB][:], episode[ef.EVENTS][:]


def _checkpoint(folder: Path, modality: str) -> Path:
    torch.manual_seed(1)
    config = PolicyConfig(
        modality=modality, input_height=H, input_width=W, rgb_weights="none", action_scale=(0.4, 0.9)
    )  # type: ignore[arg-type]
    return save_checkpoint(folder, ENPPolicy(config))


@pytest.mark.slow
@pytest.mark.parametrize("modality", MODALITIES)
def test_onnx_export_matches_load_policy_on_real_rows(
    tmp_path: Path, modality: str, rows: tuple[np.ndarray, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint = _checkpoint(tmp_path / "ckpt", modality)
    out = tmp_path / "policy.onnx"
    assert main(["--checkpoint", str(checkpoint), "--format", "onnx", "--out", str(out)]) == 0
    assert "opset 18" in capsys.readouterr().out
    model = onnx.load(str(out))
    assert {o.domain: o.version for o in model.opset_import}[""] == 18
    inputs = {i.name: i.type.tensor_type for i in model.graph.input}
    expected = [name for name, used in (("rgb", modality != "event"), ("events", modality != "rgb")) if used]
    assert list(inputs) == expected
    dtypes = {"rgb": onnx.TensorProto.UINT8, "events": onnx.TensorProto.UINT16}
    channels = {"rgb": 3, "events": 2}
    for name, tensor in inputs.items():
        assert tensor.elem_type == dtypes[name]
        assert [d.dim_value for d in tensor.shape.dim] == [1, H, W, channels[name]]
    assert [o.name for o in model.graph.output] == ["action"]
    metadata = {p.key: p.value for p in model.metadata_props}
    assert metadata["enavi.modality"] == modality
    assert (metadata["enavi.input_height"], metadata["enavi.input_width"]) == (str(H), str(W))
    assert json.loads(metadata["enavi.action_scale"]) == pytest.approx([0.4, 0.9])
    assert metadata["enavi.checkpoint_sha256"] == checkpoint_sha256(checkpoint)
    assert metadata["enavi.software"].startswith("enavi ")
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    policy = load_policy(checkpoint)
    rgb, events = rows
    for i in range(len(rgb)):
        feed = {"rgb": rgb[i : i + 1], "events": events[i : i + 1]}
        (action,) = session.run(["action"], {k: feed[k] for k in expected})
        assert action.shape == (1, 2) and action.dtype == np.float32
        reference = policy.predict(
            rgb[i] if "rgb" in expected else None, events[i] if "events" in expected else None
        )
        np.testing.assert_allclose(action[0], reference, rtol=0, atol=1e-4)


_TORCHLESS_RUNNER = """
import json, sys
sys.modules["torch"] = None  # any import of torch now fails
import numpy as np
import enavi_policy.runtime.policy_node  # the node module loads without torch
from enavi_policy.runtime.policy_runner import load_runner
runner = load_runner(sys.argv[1], backend="auto", threads=1)
rows = np.load(sys.argv[2])
actions = [runner.predict(rgb, events).tolist() for rgb, events in zip(rows["rgb"], rows["events"])]
print(json.dumps({"modality": runner.modality, "actions": actions, "torch": "torch" in sys.modules
    and sys.modules["torch"] is not None}))
"""


@pytest.mark.slow
def test_an_exported_policy_runs_where_torch_cannot_be_imported(
    tmp_path: Path, rows: tuple[np.ndarray, np.ndarray]
) -> None:
    checkpoint = _checkpoint(tmp_path / "ckpt", "fusion")
    out = tmp_path / "fusion.onnx"
    assert main(["--checkpoint", str(checkpoint), "--format", "onnx", "--out", str(out)]) == 0
    rgb, events = rows
    np.savez(tmp_path / "rows.npz", rgb=rgb, events=events)
    script = tmp_path / "torchless.py"
    script.write_text(_TORCHLESS_RUNNER)
    done = subprocess.run(
        [sys.executable, str(script), str(out), str(tmp_path / "rows.npz")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["modality"] == "fusion" and result["torch"] is False
    policy = load_policy(checkpoint)
    expected = np.stack([policy.predict(rgb[i], events[i]) for i in range(len(rgb))])
    np.testing.assert_allclose(np.asarray(result["actions"]), expected, rtol=0, atol=1e-4)


def test_torchscript_export_round_trips(tmp_path: Path, rows: tuple[np.ndarray, np.ndarray]) -> None:
    checkpoint = _checkpoint(tmp_path / "ckpt", "fusion")
    out = tmp_path / "policy.pt"
    worst = export_torchscript(checkpoint, out)
    assert worst <= 1e-4
    extra = {"enavi_metadata.json": ""}
    with pytest.warns(FutureWarning):  # torch 2.14 deprecates TorchScript
        loaded = torch.jit.load(str(out), _extra_files=extra)
    assert json.loads(extra["enavi_metadata.json"])["enavi.modality"] == "fusion"
    rgb, events = rows
    with torch.inference_mode():
        action = loaded(torch.from_numpy(rgb[:1]), torch.from_numpy(events[:1]))
    np.testing.assert_allclose(
        action[0].numpy(), load_policy(checkpoint).predict(rgb[0], events[0]), atol=1e-5
    )


def test_export_refuses_to_overwrite_and_bad_checkpoints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "taken.onnx"
    out.write_bytes(b"keep me")
    assert main(["--checkpoint", str(tmp_path), "--out", str(out)]) == 1
    assert "exists already" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert main(["--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path / "new.onnx")]) == 1
    assert capsys.readouterr().err.strip() == f"enavi-export: {tmp_path / 'none'}: no such checkpoint"
    assert not (tmp_path / "new.onnx").exists()


def test_bench_prints_both_tables(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["policy", "--height", str(H), "--width", str(W), "--threads", "1", "--repeats", "2"]
    argv += ["--variants", "event", "--backends", "eager,channels_last", "--batch-size", "4"]
    argv += ["--train-steps", "1", "--train-repeats", "1", "--num-workers", "0", "--loader-batches", "2"]
    argv += ["--loader-compressions", "as-written,deflate"]
    assert bench_main(argv) == 0
    out = capsys.readouterr().out
    assert "| variant | eager | channels_last |" in out and "| event |" in out
    assert "| variant | loader alone | training (loader-fed) | training (batch in memory) |" in out
    assert "| compression | MB per 1000 rows | fusion rows/s | events-only rows/s |" in out
    assert "| as written |" in out and "| deflate |" in out


def test_an_export_outside_the_tolerance_is_refused_and_nothing_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint = _checkpoint(tmp_path / "ckpt", "event")
    monkeypatch.setattr(export_module, "TOLERANCE", -1.0)  # no difference can be within it
    out = tmp_path / "policy.pt"
    assert main(["--checkpoint", str(checkpoint), "--format", "torchscript", "--out", str(out)]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("enavi-export: TorchScript export differs from torch by ")
    assert error.endswith("nothing written") and "\n" not in error
    assert not out.exists() and list(tmp_path.iterdir()) == [tmp_path / "ckpt"]
