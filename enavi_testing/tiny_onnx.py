"""Tiny ONNX policies that follow the export contract, for testing what consumes exported models.

A trained ENP model is large and slow to make; the policy node, replay and closed-loop tests need
only a real model with the contract's interface (docs/CONTRACTS.md, "Trained policies") and an
output they can predict. :func:`build_tiny_policy` writes one, built node by node with ``onnx``
(no torch), and :func:`tiny_policy_reference` computes the same function in numpy:

    features = [mean(rgb) / 255]            (rgb, fusion)
             + [mean(events ON), mean(events OFF)]   (event, fusion)
    action   = tanh(features @ weights + bias) * action_scale      # [v m/s, omega rad/s]

ONNX Runtime runs it in microseconds, so timings measured with it are the consumer's overhead.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from enavi_policy.runtime.policy_runner import MODALITY_INPUTS

__all__ = ["build_tiny_policy", "feature_count", "tiny_policy_reference"]

_OPSET = 18


def feature_count(modality: str) -> int:
    """Number of features the tiny policy computes for ``modality``."""
    return {"rgb": 1, "event": 2, "fusion": 3}[modality]


def build_tiny_policy(
    path: str | Path,
    *,
    modality: str = "fusion",
    height: int = 18,
    width: int = 32,
    weights: Sequence[Sequence[float]] | None = None,
    bias: Sequence[float] = (0.0, 0.0),
    action_scale: tuple[float, float] = (0.5, 1.5),
) -> Path:
    """Write a tiny contract-following ONNX policy to ``path``.

    Args:
        path: the ``.onnx`` file to write.
        modality: ``"rgb"``, ``"event"`` or ``"fusion"``: which inputs the model takes.
        height: observation height (``enavi.input_height``).
        width: observation width (``enavi.input_width``).
        weights: (features, 2) matrix; default: each feature drives v and omega by 1.
        bias: the two biases.
        action_scale: ``[v_max m/s, omega_max rad/s]`` multiplying the tanh output.

    Returns:
        ``path``.
    """
    import onnx  # noqa: PLC0415 - the export extra; the policy node itself never needs it
    from onnx import TensorProto, helper  # noqa: PLC0415

    n = feature_count(modality)
    matrix = np.ones((n, 2), np.float32) if weights is None else np.asarray(weights, np.float32)
    if matrix.shape != (n, 2):
        msg = f"weights must be ({n}, 2) for modality {modality!r}, got {matrix.shape}"
        raise ValueError(msg)
    inputs, nodes, parts = [], [], []
    initializers = [
        helper.make_tensor("weights", TensorProto.FLOAT, [n, 2], matrix.ravel().tolist()),
        helper.make_tensor("bias", TensorProto.FLOAT, [2], [float(b) for b in bias]),
        helper.make_tensor("scale", TensorProto.FLOAT, [2], [float(s) for s in action_scale]),
    ]
    if "rgb" in MODALITY_INPUTS[modality]:
        initializers += [
            helper.make_tensor("all_axes", TensorProto.INT64, [3], [1, 2, 3]),
            helper.make_tensor("inv255", TensorProto.FLOAT, [], [1.0 / 255.0]),
        ]
        inputs.append(helper.make_tensor_value_info("rgb", TensorProto.UINT8, [1, height, width, 3]))
        nodes += [
            helper.make_node("Cast", ["rgb"], ["rgb_f"], to=TensorProto.FLOAT),
            helper.make_node("ReduceMean", ["rgb_f", "all_axes"], ["rgb_mean"], keepdims=1),  # (1,1,1,1)
            helper.make_node("Mul", ["rgb_mean", "inv255"], ["rgb_unit"]),
            helper.make_node("Flatten", ["rgb_unit"], ["rgb_feature"], axis=1),  # (1, 1)
        ]
        parts.append("rgb_feature")
    if "events" in MODALITY_INPUTS[modality]:
        initializers.append(helper.make_tensor("pixel_axes", TensorProto.INT64, [2], [1, 2]))
        inputs.append(helper.make_tensor_value_info("events", TensorProto.UINT16, [1, height, width, 2]))
        nodes += [
            helper.make_node("Cast", ["events"], ["events_f"], to=TensorProto.FLOAT),
            helper.make_node(
                "ReduceMean", ["events_f", "pixel_axes"], ["events_feature"], keepdims=0
            ),  # (1, 2)
        ]
        parts.append("events_feature")
    nodes += [
        helper.make_node("Concat", parts, ["features"], axis=1),  # (1, n)
        helper.make_node("MatMul", ["features", "weights"], ["mixed"]),
        helper.make_node("Add", ["mixed", "bias"], ["logits"]),
        helper.make_node("Tanh", ["logits"], ["unit_action"]),
        helper.make_node("Mul", ["unit_action", "scale"], ["action"]),
    ]
    graph = helper.make_graph(
        nodes,
        f"enavi_tiny_{modality}",
        inputs,
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, 2])],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", _OPSET)])
    model.ir_version = 9  # readable by every ONNX Runtime >= 1.16
    metadata = {
        "enavi.modality": modality,
        "enavi.input_height": str(height),
        "enavi.input_width": str(width),
        "enavi.action_scale": json.dumps([float(action_scale[0]), float(action_scale[1])]),
        "enavi.software": "enavi tiny_onnx",
        "enavi.checkpoint_sha256": "",
    }
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    path = Path(path)
    path.write_bytes(model.SerializeToString())
    return path


def tiny_policy_reference(
    rgb: npt.NDArray[np.uint8] | None,
    events: npt.NDArray[np.uint16] | None,
    *,
    modality: str = "fusion",
    weights: Sequence[Sequence[float]] | None = None,
    bias: Sequence[float] = (0.0, 0.0),
    action_scale: tuple[float, float] = (0.5, 1.5),
) -> npt.NDArray[np.float32]:
    """What :func:`build_tiny_policy`'s model outputs for one observation, computed with numpy."""
    features: list[float] = []
    if "rgb" in MODALITY_INPUTS[modality]:
        assert rgb is not None
        features.append(float(rgb.astype(np.float64).mean()) / 255.0)
    if "events" in MODALITY_INPUTS[modality]:
        assert events is not None
        features += [float(v) for v in events.astype(np.float64).mean(axis=(0, 1))]
    n = feature_count(modality)
    matrix = np.ones((n, 2)) if weights is None else np.asarray(weights, np.float64)
    logits = np.asarray(features) @ matrix + np.asarray(bias, np.float64)
    action: npt.NDArray[np.float32] = (np.tanh(logits) * np.asarray(action_scale)).astype(np.float32)
    return action
