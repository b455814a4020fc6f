"""Checkpoints of the ENP policies: safetensors + JSON, no pickles.

A checkpoint is a folder (docs/CONTRACTS.md, "Trained policies")::

    CKPT/
        model.safetensors     every weight of the model, BatchNorm statistics included
        config.json           {"format": "enavi-policy", "format_version": 2, "software": ...,
                               "model": PolicyConfig (modality, input size, action_scale,
                               preprocessing, architecture sizes)}
        train_config.json     TrainConfig of the run that produced it (absent for imports)
        metrics.json          what training measured for it (epoch, validation MAE; optional)

It is written through :func:`enavi_common.cli.atomic_output` as a whole folder: it exists complete
or not at all. :func:`load_policy` returns a :class:`LoadedPolicy` whose ``predict(rgb, events)``
takes the raw rows of an episode file (``rgb`` uint8 (H, W, 3), ``events`` uint16 (H, W, 2)) and
returns ``[v m/s, omega rad/s]``. A training run folder (``OUT/`` of ``enavi-train``) may be given
instead of ``OUT/best``.

The resume state of a run (``OUT/last/``) is the same folder plus ``optimizer.safetensors`` (the
optimiser's tensors and the RNG states) and ``trainer_state.json``.

Format version 2 is the authors' exact network (:mod:`enavi_policy.model.modeling`). Version 1
checkpoints, of eNavi's earlier approximation of it (a ``classifier`` projection, no LayerNorm in the
head, a one-slot ``pos`` for single-input variants), are refused with a one-line reason: their
head cannot be rewritten into the new one without changing its actions, so they are retrained,
not converted.

The authors' released state_dicts (plain PyTorch files) are read and written by
:mod:`enavi_policy.model.authors`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import safetensors.torch
import torch

from enavi_common.cli import atomic_output
from enavi_common.version import software_version
from enavi_policy.errors import PolicyError
from enavi_policy.model.configuration import PolicyConfig, TrainConfig
from enavi_policy.model.modeling import OBS_EVENTS, OBS_RGB, ENPPolicy

__all__ = [
    "CONFIG_FILE",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "METRICS_FILE",
    "OLD_LAYOUT_VERSION",
    "TRAIN_CONFIG_FILE",
    "WEIGHTS_FILE",
    "LoadedPolicy",
    "checkpoint_sha256",
    "load_model",
    "load_policy",
    "load_training_state",
    "read_policy_config",
    "resolve_checkpoint",
    "save_checkpoint",
    "save_training_state",
    "state_mismatches",
]

FORMAT_NAME = "enavi-policy"
FORMAT_VERSION = 2
"""The checkpoint format this eNavi writes and reads (2: the authors' exact network)."""
OLD_LAYOUT_VERSION = 1
"""The format of eNavi's earlier approximation of the network: refused, never converted."""
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
TRAIN_CONFIG_FILE = "train_config.json"
METRICS_FILE = "metrics.json"
OPTIMIZER_FILE = "optimizer.safetensors"
TRAINER_STATE_FILE = "trainer_state.json"


def _write_json(path: Path, document: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(document, indent=2, sort_keys=False) + "\n", encoding="utf-8")


def _state_for_saving(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    # safetensors wants contiguous tensors (channels-last weights are not).
    return {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}


def _write_model_files(
    folder: Path,
    model: ENPPolicy,
    train_config: TrainConfig | None,
    metrics: Mapping[str, Any] | None,
) -> None:
    config = model.config
    if config.action_scale is None:
        msg = "cannot save a model whose action_scale is not set"
        raise PolicyError(msg)
    safetensors.torch.save_file(
        _state_for_saving(model),
        str(folder / WEIGHTS_FILE),
        metadata={"format": FORMAT_NAME, "modality": config.modality, "software": software_version()},
    )
    _write_json(
        folder / CONFIG_FILE,
        {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "software": software_version(),
            "model": config.to_dict(),
        },
    )
    if train_config is not None:
        _write_json(folder / TRAIN_CONFIG_FILE, train_config.to_dict())
    if metrics is not None:
        _write_json(folder / METRICS_FILE, dict(metrics))


def save_checkpoint(
    folder: Path | str,
    model: ENPPolicy,
    *,
    train_config: TrainConfig | None = None,
    metrics: Mapping[str, Any] | None = None,
    overwrite: bool = True,
) -> Path:
    """Write ``model`` as a checkpoint folder, atomically (complete or absent). Returns its path."""
    folder = Path(folder)
    with atomic_output(folder, directory=True, overwrite=overwrite) as temporary:
        _write_model_files(temporary, model, train_config, metrics)
    return folder


def resolve_checkpoint(path: Path | str) -> Path:
    """The checkpoint folder ``path`` names: itself, or ``path/best`` for a training run folder."""
    path = Path(path)
    if (path / CONFIG_FILE).is_file():
        return path
    if (path / "best" / CONFIG_FILE).is_file():
        return path / "best"
    if not path.exists():
        msg = f"{path}: no such checkpoint"
    else:
        msg = (
            f"{path}: not an eNavi checkpoint (no {CONFIG_FILE}; a training run keeps its best one in best/)"
        )
    raise PolicyError(msg)


def read_policy_config(path: Path | str) -> PolicyConfig:
    """The :class:`PolicyConfig` of the checkpoint at ``path`` (a checkpoint or run folder)."""
    folder = resolve_checkpoint(path)
    config_path = folder / CONFIG_FILE
    try:
        document = json.loads(config_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        msg = f"{config_path}: unreadable ({error})"
        raise PolicyError(msg) from error
    if not isinstance(document, dict) or document.get("format") != FORMAT_NAME:
        msg = f"{config_path}: not an eNavi policy config (format {document.get('format')!r})"
        raise PolicyError(msg)
    if document.get("format_version") == OLD_LAYOUT_VERSION:
        msg = (
            f"{config_path}: an eNavi policy of format version 1 (the old ENP layout: classifier "
            "projection, no head LayerNorm), which this eNavi cannot run or convert without changing its "
            "actions; retrain it with enavi-train"
        )
        raise PolicyError(msg)
    if document.get("format_version") != FORMAT_VERSION:
        msg = (
            f"{config_path}: policy format version {document.get('format_version')}, "
            f"this eNavi reads version {FORMAT_VERSION}"
        )
        raise PolicyError(msg)
    try:
        config = PolicyConfig.from_dict(document["model"])
    except (KeyError, TypeError) as error:
        msg = f"{config_path}: malformed ({error})"
        raise PolicyError(msg) from error
    except PolicyError as error:
        msg = f"{config_path}: {error}"
        raise PolicyError(msg) from error
    if config.action_scale is None:
        msg = f"{config_path}: no action_scale (a trained checkpoint always has one)"
        raise PolicyError(msg)
    return config


def checkpoint_sha256(path: Path | str) -> str:
    """SHA-256 of the checkpoint's ``model.safetensors`` (its identity in exported files)."""
    weights = resolve_checkpoint(path) / WEIGHTS_FILE
    digest = hashlib.sha256()
    with weights.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def state_mismatches(expected: Mapping[str, torch.Tensor], state: Mapping[str, torch.Tensor]) -> list[str]:
    """How ``state`` fails to fit ``expected`` (a model's state_dict), as short phrases; [] if it fits.

    E.g. ``["missing 2: a.weight, a.bias", "wrong shape 1: pos (1, 1, 128) (model (1, 2, 128))"]``
    (at most four keys named per phrase).
    """
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(
        f"{k} {tuple(state[k].shape)} (model {tuple(expected[k].shape)})"
        for k in expected
        if k in state and state[k].shape != expected[k].shape
    )
    problems = []
    if missing:
        problems.append(f"missing {len(missing)}: {', '.join(missing[:4])}")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)}: {', '.join(unexpected[:4])}")
    if wrong:
        problems.append(f"wrong shape {len(wrong)}: {', '.join(wrong[:4])}")
    return problems


def _match_state(
    model: torch.nn.Module, state: Mapping[str, torch.Tensor], source: str
) -> dict[str, torch.Tensor]:
    problems = state_mismatches(model.state_dict(), state)
    if problems:
        msg = f"{source}: weights do not fit the model its config describes ({'; '.join(problems)})"
        raise PolicyError(msg)
    return dict(state)


def load_model(
    path: Path | str, *, device: str | torch.device = "cpu", expect_modality: str | None = None
) -> ENPPolicy:
    """Rebuild the model of a checkpoint, in eval mode on ``device``.

    Args:
        path: a checkpoint folder or a training run folder.
        device: where to put it.
        expect_modality: refuse a checkpoint of another modality (``"rgb"``, ``"event"``,
            ``"fusion"``) with a :class:`PolicyError`.
    """
    folder = resolve_checkpoint(path)
    config = read_policy_config(folder)
    if expect_modality is not None and config.modality != expect_modality:
        msg = f"{folder}: an ENP-{config.modality} checkpoint, but ENP-{expect_modality} was asked for"
        raise PolicyError(msg)
    weights = folder / WEIGHTS_FILE
    if not weights.is_file():
        msg = f"{weights}: missing"
        raise PolicyError(msg)
    try:
        state = safetensors.torch.load_file(str(weights))
    except Exception as error:
        msg = f"{weights}: not a readable safetensors file ({error})"
        raise PolicyError(msg) from error
    model = ENPPolicy(config)
    model.load_state_dict(_match_state(model, state, str(weights)), strict=True)
    return model.to(device).eval()


class LoadedPolicy:
    """A trained policy ready to act: raw observation rows in, ``[v m/s, omega rad/s]`` out.

    Args:
        model: the model (put in eval mode).
        checkpoint: the folder it was loaded from.
    """

    def __init__(self, model: ENPPolicy, checkpoint: Path) -> None:
        self.model = model.eval()
        self.config = model.config
        self.checkpoint = checkpoint
        self.device = next(model.parameters()).device
        self.modality = model.config.modality

    @property
    def input_shape(self) -> tuple[int, int]:
        """``(height, width)`` of the images the policy takes."""
        return self.config.input_height, self.config.input_width

    def _tensor(
        self, name: str, array: npt.NDArray[Any] | None, channels: int, dtype: type[np.generic], batched: bool
    ) -> torch.Tensor:
        if array is None:
            msg = f"an ENP-{self.modality} policy needs '{name}' ({np.dtype(dtype).name})"
            raise PolicyError(msg)
        array = np.asarray(array)
        height, width = self.input_shape
        shape = (height, width, channels)
        got = array.shape[1:] if batched else array.shape
        if got != shape or (batched and array.ndim != 4):
            want = f"(B, {height}, {width}, {channels})" if batched else str(shape)
            msg = f"'{name}' has shape {array.shape}, this policy takes {want}"
            raise PolicyError(msg)
        if array.dtype != dtype:
            msg = f"'{name}' is {array.dtype}, this policy takes the raw {np.dtype(dtype).name} rows"
            raise PolicyError(msg)
        tensor = torch.from_numpy(np.ascontiguousarray(array))
        return (tensor if batched else tensor.unsqueeze(0)).to(self.device)

    def _batch(
        self, rgb: npt.NDArray[Any] | None, events: npt.NDArray[Any] | None, batched: bool
    ) -> dict[str, torch.Tensor]:
        batch = {}
        if self.config.uses_rgb:
            batch[OBS_RGB] = self._tensor("rgb", rgb, 3, np.uint8, batched)
        if self.config.uses_events:
            batch[OBS_EVENTS] = self._tensor("events", events, 2, np.uint16, batched)
        return batch

    def predict(
        self, rgb: npt.NDArray[Any] | None, events: npt.NDArray[Any] | None
    ) -> npt.NDArray[np.float32]:
        """One observation -> ``float32 (2,)`` ``[v m/s, omega rad/s]``.

        Args:
            rgb: uint8 (H, W, 3), or ``None`` for an ENP-Event policy.
            events: uint16 (H, W, 2) ON/OFF counts, or ``None`` for an ENP-RGB policy.
        """
        with torch.inference_mode():
            action = self.model.select_action(self._batch(rgb, events, batched=False))
        result: npt.NDArray[np.float32] = action[0].float().cpu().numpy()
        return result

    def predict_batch(
        self, rgb: npt.NDArray[Any] | None, events: npt.NDArray[Any] | None
    ) -> npt.NDArray[np.float32]:
        """A batch of observations, (B, H, W, 3) / (B, H, W, 2) -> ``float32 (B, 2)``."""
        with torch.inference_mode():
            action = self.model.select_action(self._batch(rgb, events, batched=True))
        return action.float().cpu().numpy()


def load_policy(path: Path | str, device: str | torch.device = "cpu") -> LoadedPolicy:
    """Load a checkpoint for acting (docs/CONTRACTS.md, "Trained policies")."""
    folder = resolve_checkpoint(path)
    return LoadedPolicy(load_model(folder, device=device), folder)


# --- resume state -----------------------------------------------------------------------------


def save_training_state(
    folder: Path | str,
    model: ENPPolicy,
    optimizer: torch.optim.Optimizer,
    *,
    train_config: TrainConfig,
    trainer_state: Mapping[str, Any],
    scaler_state: Mapping[str, Any] | None = None,
) -> None:
    """Write everything a run needs to resume after its last finished epoch, atomically."""
    optimizer_state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {"rng.torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        for index, rng_state in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng.cuda.{index}"] = rng_state
    for param_id, param_state in optimizer_state["state"].items():
        for name, value in param_state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{param_id}.{name}"] = value.detach().cpu().contiguous()
            else:
                tensors[f"state.{param_id}.{name}"] = torch.tensor(value)
    with atomic_output(Path(folder), directory=True, overwrite=True) as temporary:
        _write_model_files(temporary, model, train_config, None)
        safetensors.torch.save_file(tensors, str(temporary / OPTIMIZER_FILE))
        _write_json(
            temporary / TRAINER_STATE_FILE,
            {
                "trainer": dict(trainer_state),
                "param_groups": optimizer_state["param_groups"],
                "scaler": dict(scaler_state) if scaler_state else None,
            },
        )


def load_training_state(
    folder: Path | str, model: ENPPolicy, optimizer: torch.optim.Optimizer
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Restore model, optimiser and RNG states saved by :func:`save_training_state`.

    Returns:
        ``(trainer_state, scaler_state)`` as they were saved.
    """
    folder = Path(folder)
    state_path = folder / TRAINER_STATE_FILE
    try:
        document = json.loads(state_path.read_text(encoding="utf-8"))
        tensors = safetensors.torch.load_file(str(folder / OPTIMIZER_FILE))
        weights = safetensors.torch.load_file(str(folder / WEIGHTS_FILE))
    except (OSError, json.JSONDecodeError) as error:
        msg = f"{folder}: cannot resume from it ({error})"
        raise PolicyError(msg) from error
    model.load_state_dict(_match_state(model, weights, str(folder / WEIGHTS_FILE)), strict=True)
    per_param: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("state."):
            _, param_id, name = key.split(".", 2)
            per_param.setdefault(int(param_id), {})[name] = value
    optimizer.load_state_dict({"state": per_param, "param_groups": document["param_groups"]})
    torch.set_rng_state(tensors["rng.torch"])
    cuda_states = [tensors[k] for k in sorted(tensors) if k.startswith("rng.cuda.")]
    if cuda_states and torch.cuda.is_available() and len(cuda_states) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda_states)
    return dict(document["trainer"]), document.get("scaler")
