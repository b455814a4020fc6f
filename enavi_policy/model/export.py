"""``enavi-export``: a checkpoint as one self-contained ONNX (or TorchScript) file for the robot.

::

    enavi-export --checkpoint CKPT --format onnx --out policy.onnx [--overwrite]

The graph takes the raw rows, batch 1, static shapes: ``rgb`` uint8 (1, H, W, 3) and/or
``events`` uint16 (1, H, W, 2) (only the inputs the modality uses, in that order), and returns
``action`` float32 (1, 2) ``[v m/s, omega rad/s]``: the preprocessing and the output scaling are
inside (:class:`ExportedPolicy`). ONNX uses torch's dynamo exporter at opset 18, and the file's
``metadata_props`` carry ``enavi.modality``, ``enavi.input_height``, ``enavi.input_width``,
``enavi.action_scale`` (JSON ``[v_max_mps, omega_max_rps]``), ``enavi.software``,
``enavi.checkpoint_sha256`` and ``enavi.opset`` (docs/CONTRACTS.md).

Before the file is put in place the export is checked: on fixed random observations (sparse,
realistic event counts, plus all-zero and saturated ones) ONNX Runtime's (or TorchScript's)
output must equal eager torch's within 1e-4 (max abs difference); otherwise nothing is written
and the command fails with the measured difference. The policy node then needs only onnxruntime.

The authors' released state_dicts become checkpoints first::

    enavi-export import-authors --state-dict enp_fusion.pt --action-scale 0.35 1.0 --out CKPT

(:func:`enavi_policy.model.checkpoint.load_authors_state_dict` documents the layout it assumes; every
key must match, and the ones that do not are named.)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from enavi_common.cli import atomic_output, check_output, command
from enavi_common.version import software_version
from enavi_policy.errors import PolicyError
from enavi_policy.model.checkpoint import (
    checkpoint_sha256,
    load_authors_state_dict,
    load_model,
    resolve_checkpoint,
    save_checkpoint,
)
from enavi_policy.model.modeling import OBS_EVENTS, OBS_RGB, ENPPolicy

__all__ = [
    "ONNX_OPSET",
    "TOLERANCE",
    "ExportedPolicy",
    "export_metadata",
    "export_onnx",
    "export_torchscript",
    "main",
    "sample_observations",
]

ONNX_OPSET = 18
"""The ONNX opset of exported files."""
TOLERANCE = 1e-4
"""Largest allowed |exported - eager| of the action, in physical units."""


class ExportedPolicy(nn.Module):
    """The exported function: raw rows in, physical action out, batch 1.

    Args:
        model: the trained policy (eval mode).
    """

    def __init__(self, model: ENPPolicy) -> None:
        super().__init__()
        self.model = model.eval()
        self.uses_rgb = model.config.uses_rgb
        self.uses_events = model.config.uses_events
        self.eval()

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """``(rgb uint8 (1,H,W,3))?, (events uint16 (1,H,W,2))?`` -> ``action`` float32 (1, 2)."""
        batch: dict[str, torch.Tensor] = {}
        position = 0
        if self.uses_rgb:
            batch[OBS_RGB] = inputs[position]
            position += 1
        if self.uses_events:
            batch[OBS_EVENTS] = inputs[position]
        return self.model.processor.unnormalise_action(self.model.predict_normalised(batch))


def input_names(model: ENPPolicy) -> list[str]:
    """The graph's input names for this model's modality, in order."""
    return [
        name
        for name, used in ((OBS_RGB, model.config.uses_rgb), (OBS_EVENTS, model.config.uses_events))
        if used
    ]


def sample_observations(model: ENPPolicy, count: int = 4, seed: int = 0) -> list[dict[str, npt.NDArray[Any]]]:
    """Observations to compare backends on: random, all-zero and saturated rows (batch 1)."""
    rng = np.random.default_rng(seed)
    height, width = model.config.input_height, model.config.input_width
    samples: list[dict[str, npt.NDArray[Any]]] = []
    for index in range(count):
        rgb = rng.integers(0, 256, (1, height, width, 3), dtype=np.uint8)
        events = (rng.poisson(0.5, (1, height, width, 2)) * (rng.random((1, height, width, 2)) < 0.3)).astype(
            np.uint16
        )
        if index == 1:
            rgb[:] = 0
            events[:] = 0
        if index == 2:
            rgb[:] = 255
            events[:] = 65535
        sample: dict[str, npt.NDArray[Any]] = {OBS_RGB: rgb, OBS_EVENTS: events}
        samples.append(sample)
    names = input_names(model)
    return [{k: v for k, v in s.items() if k in names} for s in samples]


def export_metadata(checkpoint: Path, model: ENPPolicy) -> dict[str, str]:
    """The ``metadata_props`` of an exported file (docs/CONTRACTS.md)."""
    config = model.config
    assert config.action_scale is not None
    return {
        "enavi.modality": config.modality,
        "enavi.input_height": str(config.input_height),
        "enavi.input_width": str(config.input_width),
        "enavi.action_scale": json.dumps([float(s) for s in config.action_scale]),
        "enavi.software": software_version(),
        "enavi.checkpoint_sha256": checkpoint_sha256(checkpoint),
        "enavi.opset": str(ONNX_OPSET),
        "enavi.inputs": json.dumps(input_names(model)),
    }


def _eager(module: ExportedPolicy, sample: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.float32]:
    with torch.inference_mode():
        return module(*(torch.from_numpy(sample[k]) for k in sample)).numpy()  # type: ignore[no-any-return]


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the exporter's progress prints (they would interleave with the command's output)."""
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        yield


def _check(differences: list[float], backend: str) -> float:
    worst = max(differences)
    if not worst <= TOLERANCE:
        msg = f"{backend} export differs from torch by {worst:.3g} (> {TOLERANCE:g}); nothing written"
        raise PolicyError(msg)
    return worst


def export_onnx(checkpoint: Path | str, out: Path | str, *, overwrite: bool = False) -> float:
    """Export a checkpoint to ONNX (module docstring); return the max abs difference measured."""
    import onnx  # noqa: PLC0415 - the export extra
    import onnxruntime  # noqa: PLC0415

    checkpoint = resolve_checkpoint(checkpoint)
    model = load_model(checkpoint)
    module = ExportedPolicy(model)
    samples = sample_observations(model)
    names = input_names(model)
    example = tuple(torch.from_numpy(samples[0][k]) for k in names)
    with atomic_output(Path(out), overwrite=overwrite) as temporary:
        with tempfile.TemporaryDirectory() as scratch:
            raw = Path(scratch) / "raw.onnx"
            try:
                with _quiet():
                    program = torch.onnx.export(
                        module,
                        example,
                        dynamo=True,
                        opset_version=ONNX_OPSET,
                        input_names=names,
                        output_names=["action"],
                    )
                    assert program is not None
                    program.save(str(raw))
            except Exception as error:
                msg = (
                    f"torch.onnx.export failed: {type(error).__name__}: {' '.join(str(error).split())[:300]}"
                )
                raise PolicyError(msg) from error
            graph = onnx.load(str(raw))
        for key, value in export_metadata(checkpoint, model).items():
            entry = graph.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.save(graph, str(temporary))
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 2
        session = onnxruntime.InferenceSession(str(temporary), options, providers=["CPUExecutionProvider"])
        differences = [
            float(np.abs(session.run(["action"], sample)[0] - _eager(module, sample)).max())
            for sample in samples
        ]
        return _check(differences, "ONNX")


def export_torchscript(checkpoint: Path | str, out: Path | str, *, overwrite: bool = False) -> float:
    """Export a checkpoint to TorchScript (traced); return the max abs difference measured.

    The metadata travels as the extra file ``enavi_metadata.json`` in the archive. torch 2.14
    marks TorchScript deprecated in favour of ``torch.export``; its warnings are silenced here,
    since ONNX is the format the robot runs.
    """
    checkpoint = resolve_checkpoint(checkpoint)
    model = load_model(checkpoint)
    module = ExportedPolicy(model)
    samples = sample_observations(model)
    example = tuple(torch.from_numpy(samples[0][k]) for k in input_names(model))
    with atomic_output(Path(out), overwrite=overwrite) as temporary, warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        try:
            with torch.no_grad(), _quiet():
                traced = torch.jit.trace(module, example, check_trace=False)  # type: ignore[no-untyped-call]
        except Exception as error:
            msg = f"torch.jit.trace failed: {type(error).__name__}: {' '.join(str(error).split())[:300]}"
            raise PolicyError(msg) from error
        extra = {"enavi_metadata.json": json.dumps(export_metadata(checkpoint, model), indent=1)}
        torch.jit.save(traced, str(temporary), _extra_files=extra)
        loaded = torch.jit.load(str(temporary))  # type: ignore[no-untyped-call]
        differences = []
        for sample in samples:
            with torch.inference_mode():
                got = loaded(*(torch.from_numpy(sample[k]) for k in sample)).numpy()
            differences.append(float(np.abs(got - _eager(module, sample)).max()))
        return _check(differences, "TorchScript")


@command("enavi-export")
def main(argv: list[str] | None = None) -> int:
    """Export a checkpoint for the robot (or ``import-authors``); see the module docstring."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "import-authors":
        return _import_authors(argv[1:])
    parser = argparse.ArgumentParser(
        prog="enavi-export", description="Export an ENP checkpoint (batch 1, raw rows in)."
    )
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint or training run folder")
    parser.add_argument("--format", choices=("onnx", "torchscript"), default="onnx")
    parser.add_argument("--out", type=Path, required=True, help="the file to write (.onnx / .pt)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing file")
    args = parser.parse_args(argv)
    check_output(args.out, overwrite=args.overwrite)
    exporter = export_onnx if args.format == "onnx" else export_torchscript
    worst = exporter(args.checkpoint, args.out, overwrite=args.overwrite)
    opset = f", opset {ONNX_OPSET}" if args.format == "onnx" else ""
    print(f"{args.out}: {args.format}{opset}, max abs difference to torch {worst:.2g}")
    return 0


def _import_authors(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="enavi-export import-authors",
        description="Turn one of the authors' released state_dicts into an eNavi checkpoint folder.",
    )
    parser.add_argument(
        "--state-dict", type=Path, required=True, help=".pt/.pth (weights_only) or .safetensors"
    )
    parser.add_argument(
        "--action-scale",
        type=float,
        nargs=2,
        required=True,
        metavar=("V_MAX_MPS", "OMEGA_MAX_RPS"),
        help="what the model's tanh output is multiplied by (the file does not say)",
    )
    parser.add_argument("--input-size", type=int, nargs=2, default=(180, 320), metavar=("HEIGHT", "WIDTH"))
    parser.add_argument("--out", type=Path, required=True, help="the checkpoint folder to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    args = parser.parse_args(argv)
    check_output(args.out, overwrite=args.overwrite)
    model, report = load_authors_state_dict(
        args.state_dict,
        action_scale=(args.action_scale[0], args.action_scale[1]),
        input_size=(args.input_size[0], args.input_size[1]),
    )
    save_checkpoint(
        args.out, model, overwrite=args.overwrite, metrics={"imported_from": str(args.state_dict)}
    )
    renamed = f", {len(report.renamed)} renamed" if report.renamed else ""
    filled = f", {len(report.filled)} BatchNorm counters filled" if report.filled else ""
    print(f"{args.out}: ENP-{report.modality}, {len(report.matched)} keys matched{renamed}{filled}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
