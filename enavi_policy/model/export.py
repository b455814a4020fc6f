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
output must equal eager torch's within 1e-4 (max abs difference) plus torch's own float32
rounding error on that observation (its distance to the same model run in float64; it matters
only on inputs far outside the training data, such as the saturated one, where a trained network
can amplify float32 rounding to a few 1e-4); otherwise nothing is written and the command fails
with the measured difference. The policy node then needs only onnxruntime.

The authors' released ENPNav state_dicts become checkpoints first, and checkpoints become
files for their code (:mod:`enavi_policy.model.authors` documents both, the preprocessing an imported
file is assumed to expect included)::

    enavi-export import-authors --state-dict p1_fusion_e19_val0.0388.pt --action-scale 0.35 1.0 \
        --out CKPT [--modality rgb|event|fusion] [--rgb-mean R G B] [--rgb-std R G B] \
        [--event-transform log1p|linear|counts] [--event-clip-count N] [--input-size H W]
    enavi-export to-authors --checkpoint CKPT --out FILE.pt [--overwrite]

The mode of an imported file comes from ``--modality``, else from its released name
``<split>_<mode>_e<epoch>_val<mae>.pt``; the keys cannot tell. Both write atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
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
from enavi_policy.model.authors import (
    FILLER_SEED,
    load_authors_state_dict,
    parse_authors_file_name,
    save_authors_file,
    to_authors_state_dict,
)
from enavi_policy.model.checkpoint import (
    checkpoint_sha256,
    load_model,
    resolve_checkpoint,
    save_checkpoint,
)
from enavi_policy.model.configuration import EVENT_TRANSFORMS, MODALITIES, PolicyConfig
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
"""Largest allowed |exported - eager| of the action, in physical units, beyond torch's own float32
rounding error on the same observation (module docstring)."""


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


def _differences(
    module: ExportedPolicy, samples: list[dict[str, npt.NDArray[Any]]], run: Any
) -> list[tuple[float, float]]:
    """Per sample: ``(|exported - eager float32|, allowed)``, allowed = TOLERANCE + torch's float32 error."""
    exact = ExportedPolicy(copy.deepcopy(module.model).double())
    result = []
    for sample in samples:
        eager = _eager(module, sample)
        rounding = float(np.abs(eager - _eager(exact, sample)).max())
        result.append((float(np.abs(run(sample) - eager).max()), TOLERANCE + rounding))
    return result


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the exporter's progress prints (they would interleave with the command's output)."""
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        yield


def _check(differences: list[tuple[float, float]], backend: str) -> float:
    for difference, allowed in differences:
        if not difference <= allowed:
            msg = (
                f"{backend} export differs from torch by {difference:.3g} (> {allowed:.3g}); nothing written"
            )
            raise PolicyError(msg)
    return max(difference for difference, _ in differences)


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
        differences = _differences(module, samples, lambda sample: session.run(["action"], sample)[0])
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

        def run(sample: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.float32]:
            with torch.inference_mode():
                return loaded(*(torch.from_numpy(sample[k]) for k in sample)).numpy()  # type: ignore[no-any-return]

        return _check(_differences(module, samples, run), "TorchScript")


@command("enavi-export")
def main(argv: list[str] | None = None) -> int:
    """Export a checkpoint for the robot (or ``import-authors``, ``to-authors``); see the module docstring."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "import-authors":
        return _import_authors(argv[1:])
    if argv and argv[0] == "to-authors":
        return _to_authors(argv[1:])
    parser = argparse.ArgumentParser(
        prog="enavi-export",
        description="Export an ENP checkpoint (batch 1, raw rows in). Also: enavi-export import-authors "
        "--help, enavi-export to-authors --help.",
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
    defaults = PolicyConfig()
    parser = argparse.ArgumentParser(
        prog="enavi-export import-authors",
        description="Turn one of the authors' released ENPNav state_dicts into an eNavi checkpoint folder. "
        "The mode comes from --modality, else from the released file name "
        "<split>_<mode>_e<epoch>_val<mae>.pt (the keys cannot tell). The preprocessing the file expects "
        "is not published: eNavi's is assumed (ImageNet mean/std for RGB, log1p(min(n,16))/log1p(16) for "
        "the event counts) unless set here.",
    )
    parser.add_argument(
        "--state-dict", type=Path, required=True, help=".pt/.pth (weights_only) or .safetensors"
    )
    parser.add_argument(
        "--modality", choices=MODALITIES, help="rgb, event or fusion (default: from the file name)"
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
    parser.add_argument(
        "--rgb-mean",
        type=float,
        nargs=3,
        default=defaults.rgb_mean,
        metavar=("R", "G", "B"),
        help="subtracted from RGB in [0, 1] (default ImageNet's)",
    )
    parser.add_argument(
        "--rgb-std",
        type=float,
        nargs=3,
        default=defaults.rgb_std,
        metavar=("R", "G", "B"),
        help="RGB in [0, 1] is divided by it (default ImageNet's)",
    )
    parser.add_argument(
        "--event-transform",
        choices=EVENT_TRANSFORMS,
        default=defaults.event_transform,
        help="log1p (default), linear (min(n, clip) / clip) or counts (raw counts as floats)",
    )
    parser.add_argument(
        "--event-clip-count",
        type=float,
        default=defaults.event_clip_count,
        help=f"where log1p/linear saturate (default {defaults.event_clip_count:g})",
    )
    parser.add_argument("--out", type=Path, required=True, help="the checkpoint folder to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    args = parser.parse_args(argv)
    check_output(args.out, overwrite=args.overwrite)
    if args.out.exists() and not args.overwrite:
        msg = f"{args.out} exists already (use --overwrite to replace it)"
        raise PolicyError(msg)
    model, report = load_authors_state_dict(
        args.state_dict,
        modality=args.modality,
        action_scale=(args.action_scale[0], args.action_scale[1]),
        input_size=(args.input_size[0], args.input_size[1]),
        preprocessing={
            "rgb_mean": tuple(args.rgb_mean),
            "rgb_std": tuple(args.rgb_std),
            "event_transform": args.event_transform,
            "event_clip_count": args.event_clip_count,
        },
    )
    metrics: dict[str, Any] = {"imported_from": args.state_dict.name, "modality_from": report.modality_from}
    if report.file_name is not None:
        metrics |= {
            "authors_split": report.file_name.split,
            "split": report.file_name.enavi_split,
            "epoch": report.file_name.epoch,
            "val_mae_total": report.file_name.val_mae,
        }
    save_checkpoint(args.out, model, overwrite=args.overwrite, metrics=metrics)
    unused = (
        f"; {report.unused_encoder} ({report.unused_keys} tensors) is in the file but unused by "
        f"ENP-{report.modality}: not loaded"
        if report.unused_encoder
        else ""
    )
    print(
        f"{args.out}: ENP-{report.modality} (from the {report.modality_from}), "
        f"{report.loaded_keys} tensors loaded{unused}"
    )
    return 0


def _to_authors(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="enavi-export to-authors",
        description="Write an eNavi checkpoint as a plain state_dict that the authors' "
        "ENPNav().load_state_dict(state, strict=True) accepts. Call their network with the inputs of "
        "the checkpoint's modality only, preprocessed as its config.json says; its tanh output times "
        "the printed action scale is eNavi's action.",
    )
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint or training run folder")
    parser.add_argument("--out", type=Path, required=True, help="the .pt file to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing file")
    args = parser.parse_args(argv)
    if args.out.exists() and not args.overwrite:
        msg = f"{args.out} exists already (use --overwrite to replace it)"
        raise PolicyError(msg)
    model = load_model(args.checkpoint)
    named = parse_authors_file_name(args.out)
    if named is not None and named.modality != model.config.modality:
        msg = (
            f"{args.out.name}: the name says ENP-{named.modality}, the checkpoint is "
            f"ENP-{model.config.modality} (their code would call it with the wrong inputs)"
        )
        raise PolicyError(msg)
    state, report = to_authors_state_dict(model)
    save_authors_file(state, args.out, overwrite=args.overwrite)
    config = model.config
    assert config.action_scale is not None
    filled = (
        f"; {report.filled_encoder} filled with fresh weights (seed {FILLER_SEED}, unused)"
        if report.filled_encoder
        else ""
    )
    inputs = {"rgb": "rgb_img", "event": "evt_img", "fusion": "rgb_img and evt_img"}[config.modality]
    print(
        f"{args.out}: {report.keys} tensors, ENP-{config.modality} (call with {inputs} only){filled}; "
        f"action = tanh output * [{config.action_scale[0]:.6g} m/s, {config.action_scale[1]:.6g} rad/s]; "
        f"preprocessing: RGB mean {list(config.rgb_mean)} std {list(config.rgb_std)}, events "
        f"{config.event_transform} clip {config.event_clip_count:g}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
