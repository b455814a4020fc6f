"""Run a trained policy on one observation: an exported ONNX model, or a checkpoint through torch.

No ROS here. :func:`load_runner` returns a :class:`PolicyRunner`: ``predict(rgb, events)`` with
the raw observation rows (``rgb`` (H, W, 3) uint8, ``events`` (H, W, 2) uint16, either None when
the modality does not use it) returns ``[v m/s, omega rad/s]`` as float32 (2,).

ONNX (:class:`OnnxPolicyRunner`) follows the export contract in docs/CONTRACTS.md ("Trained
policies"): inputs ``rgb`` uint8 (1, H, W, 3) and/or ``events`` uint16 (1, H, W, 2), output
``action`` float32 (1, 2) in physical units, ``metadata_props`` ``enavi.modality``,
``enavi.input_height``, ``enavi.input_width``, ``enavi.action_scale`` and friends. A file that does
not follow it is refused when it is loaded, with one line naming what is wrong, rather than
failing on the first observation. It needs onnxruntime alone (no torch import), with the
execution providers asked for (``cpu``, ``cuda``, ``tensorrt`` or ONNX Runtime's own names), in
that order of preference; those this onnxruntime build does not have are skipped and reported.

Torch (:class:`TorchPolicyRunner`) loads a checkpoint folder with
``enavi_policy.model.checkpoint.load_policy`` (imported only when asked for). Where that module is not
installed, the request is refused in one line that says to export the model to ONNX instead.

:func:`image_to_array` turns ``sensor_msgs/Image`` fields into the arrays above (zero-copy when
the rows are not padded).
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from enavi_common.cli import EnaviError

__all__ = [
    "MODALITY_INPUTS",
    "PROVIDER_ALIASES",
    "OnnxPolicyRunner",
    "PolicyRunner",
    "PolicyRunnerError",
    "TorchPolicyRunner",
    "image_to_array",
    "load_runner",
]

MODALITY_INPUTS = {"rgb": ("rgb",), "event": ("events",), "fusion": ("rgb", "events")}
"""The model inputs each ``enavi.modality`` uses."""

PROVIDER_ALIASES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
}
"""Short names accepted for ONNX Runtime execution providers."""

_INPUT_SPECS = {"rgb": ("tensor(uint8)", 3), "events": ("tensor(uint16)", 2)}
_ENCODINGS: dict[str, tuple[np.dtype[Any], int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "16UC2": (np.dtype(np.uint16), 2),
}


class PolicyRunnerError(EnaviError):
    """A model that cannot be loaded or run as asked."""


class PolicyRunner(Protocol):
    """What the policy node needs from a loaded model."""

    @property
    def modality(self) -> str:
        """``"rgb"``, ``"event"`` or ``"fusion"``."""
        ...

    @property
    def input_hw(self) -> tuple[int, int] | None:
        """(height, width) of the observation arrays it expects, or None if it does not say."""
        ...

    @property
    def description(self) -> str:
        """One line for logs and /diagnostics (file, backend, providers)."""
        ...

    def predict(
        self, rgb: npt.NDArray[np.uint8] | None, events: npt.NDArray[np.uint16] | None
    ) -> npt.NDArray[np.float32]:
        """The action ``[v m/s, omega rad/s]`` (float32, shape (2,)) for one observation."""
        ...


def resolve_providers(requested: Sequence[str], available: Sequence[str]) -> tuple[list[str], list[str]]:
    """Map requested provider names to ONNX Runtime's, keeping the available ones in order.

    Args:
        requested: names as the user gave them (``cpu``, ``cuda``, ``tensorrt`` or full names).
        available: ``onnxruntime.get_available_providers()``.

    Returns:
        The providers to use, and the requested ones this build does not have.

    Raises:
        PolicyRunnerError: none of the requested providers is available.
    """
    chosen: list[str] = []
    missing: list[str] = []
    for name in requested:
        full = PROVIDER_ALIASES.get(name.lower(), name)
        (chosen if full in available else missing).append(full)
    if not chosen:
        msg = (
            f"none of the execution providers {list(requested)} is available in this onnxruntime "
            f"(it has {list(available)})"
        )
        raise PolicyRunnerError(msg)
    return list(dict.fromkeys(chosen)), missing


class OnnxPolicyRunner:
    """An exported eNavi policy run with ONNX Runtime.

    Args:
        path: the ``.onnx`` file.
        providers: execution providers in order of preference (see module docstring).
        threads: intra-op threads for the CPU provider (0: ONNX Runtime's default).
        spin_wait: let ONNX Runtime's worker threads spin between operators (its default). Off,
            they sleep: a little slower on an idle machine, much less CPU taken from the drivers
            and the sync node beside it on a busy one.
        tensorrt_cache_dir: where the TensorRT provider keeps its built engines (empty: no cache;
            an engine build takes minutes on a Jetson).

    Raises:
        PolicyRunnerError: the file is missing, not ONNX, or does not follow the export contract.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        providers: Sequence[str] = ("cpu",),
        threads: int = 2,
        spin_wait: bool = False,
        tensorrt_cache_dir: str = "",
    ) -> None:
        import onnxruntime as ort  # noqa: PLC0415 - only the ONNX backend needs it

        self.path = Path(path)
        if not self.path.is_file():
            msg = f"model_path {self.path}: no such file"
            raise PolicyRunnerError(msg)
        chosen, self.missing_providers = resolve_providers(providers, ort.get_available_providers())
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin_wait else "0")
        provider_options: list[dict[str, Any]] = []
        for provider in chosen:
            if provider == "TensorrtExecutionProvider" and tensorrt_cache_dir:
                Path(tensorrt_cache_dir).expanduser().mkdir(parents=True, exist_ok=True)
                provider_options.append(
                    {"trt_engine_cache_enable": True, "trt_engine_cache_path": tensorrt_cache_dir}
                )
            else:
                provider_options.append({})
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=options, providers=chosen, provider_options=provider_options
            )
        except Exception as error:  # onnxruntime raises its own exception types for bad files
            first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            msg = f"model_path {self.path}: onnxruntime cannot load it ({first_line})"
            raise PolicyRunnerError(msg) from error
        self.providers = list(self.session.get_providers())
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self.modality, self.input_hw = self._check_contract()
        self.action_scale = self._action_scale()
        self.description = f"{self.path.name} (onnx, {self.modality}, {', '.join(self.providers)})"

    def _fail(self, reason: str) -> PolicyRunnerError:
        return PolicyRunnerError(f"model_path {self.path}: {reason} (see docs/CONTRACTS.md, ONNX export)")

    def _check_contract(self) -> tuple[str, tuple[int, int]]:
        modality = self.metadata.get("enavi.modality")
        if modality not in MODALITY_INPUTS:
            raise self._fail(f"metadata enavi.modality is {modality!r}, not one of rgb, event, fusion")
        try:
            height = int(self.metadata["enavi.input_height"])
            width = int(self.metadata["enavi.input_width"])
        except (KeyError, ValueError) as error:
            raise self._fail(
                "metadata enavi.input_height / enavi.input_width missing or not integers"
            ) from error
        inputs = {i.name: i for i in self.session.get_inputs()}
        if sorted(inputs) != sorted(MODALITY_INPUTS[modality]):
            raise self._fail(f"inputs {sorted(inputs)} do not match modality {modality!r}")
        for name, node in inputs.items():
            dtype, channels = _INPUT_SPECS[name]
            if node.type != dtype or list(node.shape) != [1, height, width, channels]:
                expected = f"{dtype} [1, {height}, {width}, {channels}]"
                raise self._fail(f"input {name!r} is {node.type} {list(node.shape)}, expected {expected}")
        outputs = {o.name: o for o in self.session.get_outputs()}
        action = outputs.get("action")
        if action is None or action.type != "tensor(float)" or list(action.shape) != [1, 2]:
            found = {name: (o.type, list(o.shape)) for name, o in outputs.items()}
            raise self._fail(f"no output 'action' float32 [1, 2] (outputs: {found})")
        return modality, (height, width)

    def _action_scale(self) -> tuple[float, float] | None:
        text = self.metadata.get("enavi.action_scale")
        if text is None:
            return None
        try:
            v_max, omega_max = (float(x) for x in json.loads(text))
        except (ValueError, TypeError) as error:
            raise self._fail(f"metadata enavi.action_scale {text!r} is not a JSON pair of numbers") from error
        return v_max, omega_max

    def predict(
        self, rgb: npt.NDArray[np.uint8] | None, events: npt.NDArray[np.uint16] | None
    ) -> npt.NDArray[np.float32]:
        """The action for one observation (the arrays the modality uses must be given).

        Raises:
            PolicyRunnerError: an input the model needs is missing.
        """
        feed: dict[str, npt.NDArray[Any]] = {}
        for name, array in (("rgb", rgb), ("events", events)):
            if name in MODALITY_INPUTS[self.modality]:
                if array is None:
                    msg = f"the {self.modality} model needs {name!r} and the observation has none"
                    raise PolicyRunnerError(msg)
                feed[name] = array[np.newaxis]  # (1, H, W, C), a view
        (action,) = self.session.run(["action"], feed)
        return np.asarray(action, dtype=np.float32).reshape(2)


class TorchPolicyRunner:
    """A checkpoint folder run with torch through ``enavi_policy.model.checkpoint.load_policy``.

    Args:
        path: the checkpoint folder (``model.safetensors``, ``config.json``, ...).
        device: torch device, e.g. ``"cpu"`` or ``"cuda"``.

    Raises:
        PolicyRunnerError: the checkpoint module is not installed, or the checkpoint cannot be
            loaded.
    """

    def __init__(self, path: str | Path, *, device: str = "cpu") -> None:
        self.path = Path(path)
        try:
            checkpoint = importlib.import_module("enavi_policy.model.checkpoint")
        except ImportError as error:
            msg = (
                f"backend torch: enavi_policy.model.checkpoint is not available in this installation "
                f"({error}); export the model with enavi-export --format onnx and use backend onnx"
            )
            raise PolicyRunnerError(msg) from error
        if not self.path.is_dir():
            msg = f"model_path {self.path}: not a checkpoint folder"
            raise PolicyRunnerError(msg)
        try:
            self.policy = checkpoint.load_policy(self.path, device=device)
        except EnaviError:
            raise
        except (OSError, ValueError, KeyError, RuntimeError) as error:
            msg = f"model_path {self.path}: cannot load the checkpoint ({error})"
            raise PolicyRunnerError(msg) from error
        self.modality = str(self.policy.modality)
        self.input_hw: tuple[int, int] | None = None
        self.description = f"{self.path.name} (torch, {self.modality}, {device})"

    def predict(
        self, rgb: npt.NDArray[np.uint8] | None, events: npt.NDArray[np.uint16] | None
    ) -> npt.NDArray[np.float32]:
        """The action for one observation."""
        return np.asarray(self.policy.predict(rgb, events), dtype=np.float32).reshape(2)


def load_runner(
    model_path: str,
    *,
    backend: str = "auto",
    providers: Sequence[str] = ("cpu",),
    threads: int = 2,
    spin_wait: bool = False,
    tensorrt_cache_dir: str = "",
    torch_device: str = "cpu",
    baseline_detector: str = "hog",
    yolo_weights: str = "yolov8n.pt",
) -> PolicyRunner:
    """Load the model at ``model_path`` with the backend asked for.

    Args:
        model_path: an ``.onnx`` file or a checkpoint folder (backend ``baseline``: an
            ``enavi-eval`` report folder or a gains JSON file).
        backend: ``"onnx"``, ``"torch"``, ``"baseline"`` (the detector+PID baseline,
            :class:`enavi_policy.model.baseline.BaselineRunner`) or ``"auto"`` (a folder: torch; a file:
            onnx).
        providers: ONNX Runtime execution providers, in order of preference.
        threads: ONNX Runtime intra-op threads.
        spin_wait: whether ONNX Runtime's threads spin between operators.
        tensorrt_cache_dir: TensorRT engine cache folder (ONNX backend).
        torch_device: torch device (torch backend).
        baseline_detector: ``hog``, ``yolo`` or ``oracle`` (baseline backend; the oracle is
            fed by the policy node from enavi-sim-node's ground truth).
        yolo_weights: the YOLO weight file (baseline backend with ``yolo``).

    Returns:
        The loaded runner.

    Raises:
        PolicyRunnerError: nothing to load, or the model cannot be loaded as asked.
    """
    if not model_path:
        msg = "parameter model_path = '': name an exported .onnx file or a checkpoint folder"
        raise PolicyRunnerError(msg)
    if backend == "baseline":
        baseline = importlib.import_module("enavi_policy.model.baseline")
        runner: PolicyRunner = baseline.BaselineRunner(
            model_path, detector=baseline_detector, yolo_weights=yolo_weights
        )
        return runner
    if backend == "auto":
        backend = "torch" if Path(model_path).is_dir() else "onnx"
    if backend == "torch":
        return TorchPolicyRunner(model_path, device=torch_device)
    return OnnxPolicyRunner(
        model_path, providers=providers, threads=threads, tensorrt_cache_dir=tensorrt_cache_dir
    )


def image_to_array(
    *, encoding: str, height: int, width: int, step: int, is_bigendian: bool, data: Any
) -> npt.NDArray[Any]:
    """The (H, W, C) array of a ``sensor_msgs/Image`` with encoding ``rgb8`` or ``16UC2``.

    Args:
        encoding: ``Image.encoding``.
        height: ``Image.height``.
        width: ``Image.width``.
        step: ``Image.step`` (bytes per row, padding included).
        is_bigendian: ``Image.is_bigendian`` (matters for 16UC2).
        data: ``Image.data`` (any buffer).

    Returns:
        The pixels, native byte order; a view of ``data`` when rows are not padded.

    Raises:
        PolicyRunnerError: unknown encoding, or sizes that do not add up.
    """
    if encoding not in _ENCODINGS:
        msg = f"image encoding {encoding!r} is not one of {sorted(_ENCODINGS)}"
        raise PolicyRunnerError(msg)
    dtype, channels = _ENCODINGS[encoding]
    row_bytes = width * channels * dtype.itemsize
    buffer = np.frombuffer(data, dtype=np.uint8)
    if step < row_bytes or buffer.size < step * height or height <= 0 or width <= 0:
        msg = f"{encoding} image {width}x{height}: step {step} and {buffer.size} bytes do not hold it"
        raise PolicyRunnerError(msg)
    rows = buffer[: step * height].reshape(height, step)[:, :row_bytes]
    wire = dtype.newbyteorder(">" if is_bigendian else "<") if dtype.itemsize > 1 else dtype
    pixels: npt.NDArray[Any] = np.ascontiguousarray(rows).view(wire).reshape(height, width, channels)
    return pixels.astype(dtype, copy=False)
