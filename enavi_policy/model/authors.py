"""The authors' released ENP files: imported as eNavi checkpoints, and eNavi models written as them.

The paper's authors publish their network as the class ``ENPNav`` and twelve best-validation
state_dicts named ``<split>_<mode>_e<epoch>_val<mae>.pt`` (:data:`AUTHORS_FILE_NAME`): ``split``
one of ``p1``, ``p1_low``, ``all``, ``all_low`` (:data:`AUTHORS_SPLITS`), ``mode`` one of ``rgb``,
``event``, ``fusion``. :class:`~enavi_policy.model.modeling.ENPPolicy` is that network, with the same
module and parameter names, so a file maps onto it key for key.

What a file holds, whatever its mode: both encoders (``rgb_encoder.*`` and ``evt_encoder.*``,
each ``features.*``, ``proj.weight``, ``proj.bias``), ``pos`` (1, 2, 128), ``encoder1.*``,
``norm.*`` and ``policyhead.net.{0,1,4}.*``, BatchNorm statistics included. Their class always
builds both encoders and is called with the inputs of its mode only, so **the keys cannot tell
the mode**: :func:`load_authors_state_dict` takes it from ``modality`` (``--modality``), else from
the released file name, else refuses in one line. The encoder a single-input file carries but
never uses (``evt_encoder`` of an RGB file, ``rgb_encoder`` of an event file) is checked for shape,
reported and not loaded: an eNavi ENP-RGB / ENP-Event model has no such encoder.

The other way, :func:`to_authors_state_dict` writes an eNavi model as a plain state_dict that
``ENPNav().load_state_dict(state, strict=True)`` accepts; for a single-input model the encoder it
lacks is filled with a freshly initialised one (seed 0, never used by their forward pass with one
input) and reported.

**Preprocessing.** The authors have not published theirs. An imported file is assumed to expect
eNavi's (:mod:`enavi_policy.model.processor`): RGB ``(x / 255 - mean) / std`` per channel with
ImageNet's mean (0.485, 0.456, 0.406) and std (0.229, 0.224, 0.225), what torchvision's pretrained
MobileNetV3-Small (their frozen RGB encoder) was trained on; events ``log1p(min(n, 16)) /
log1p(16)`` of the ON and OFF counts. Where that guess is wrong, the import sets it:
``preprocessing`` (``--rgb-mean``, ``--rgb-std``, ``--event-transform log1p|linear|counts``,
``--event-clip-count``) is written into the checkpoint's ``config.json``, and from there into the
exported ONNX graph. An eNavi model written for their code expects the preprocessing in its own
``config.json`` (printed by ``enavi-export to-authors``).

**Action scale.** Their network ends in tanh; what multiplies it into m/s and rad/s is not in the
file, so an import is given ``action_scale`` (``--action-scale V_MAX_MPS OMEGA_MAX_RPS``), and an
export states the model's.

Foreign files are only ever opened with ``torch.load(..., weights_only=True)`` (or as
safetensors).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

from enavi_common.cli import atomic_output
from enavi_policy.errors import PolicyError
from enavi_policy.model.checkpoint import state_mismatches
from enavi_policy.model.configuration import MODALITIES, Modality, PolicyConfig
from enavi_policy.model.modeling import ENPPolicy, MobileNetV3SmallEncoder

__all__ = [
    "AUTHORS_FILE_NAME",
    "AUTHORS_SPLITS",
    "FILLER_SEED",
    "AuthorsExport",
    "AuthorsFileName",
    "AuthorsImport",
    "authors_reference_state",
    "load_authors_state_dict",
    "parse_authors_file_name",
    "read_authors_file",
    "save_authors_file",
    "to_authors_state_dict",
]

AUTHORS_SPLITS = {
    "p1": "single_normal",
    "p1_low": "single_mixed",
    "all": "multi_normal",
    "all_low": "multi_mixed",
}
"""The split part of the authors' file names -> eNavi's split names, as we read the names: ``p1``
the single path, ``all`` the three paths; ``_low`` adds the low-light episodes (mixed light)."""

AUTHORS_FILE_NAME = re.compile(
    r"(?P<split>p1_low|p1|all_low|all)_(?P<mode>rgb|event|fusion)_e(?P<epoch>\d+)"
    r"_val(?P<mae>\d+(?:\.\d+)?)\.pth?"
)
"""The authors' released file names, e.g. ``p1_low_fusion_e23_val0.0358.pt``."""

FILLER_SEED = 0
"""Seed of the encoder :func:`to_authors_state_dict` fills in for a single-input model."""

_ENCODERS = {"rgb": "rgb_encoder", "event": "evt_encoder"}
_WRAPPER_KEYS = ("state_dict", "model_state_dict", "model")
_PREFIXES = ("module.", "_orig_mod.")


@dataclasses.dataclass(frozen=True)
class AuthorsFileName:
    """What one of the authors' released file names says."""

    split: str
    """Their split (``p1``, ``p1_low``, ``all``, ``all_low``)."""
    modality: Modality
    """The mode the file was trained in."""
    epoch: int
    """The best validation epoch it was saved at."""
    val_mae: float
    """Its validation MAE."""

    @property
    def enavi_split(self) -> str:
        """The same split in eNavi's names (:data:`AUTHORS_SPLITS`)."""
        return AUTHORS_SPLITS[self.split]


def parse_authors_file_name(path: Path | str) -> AuthorsFileName | None:
    """The parts of a released file name (:data:`AUTHORS_FILE_NAME`), or ``None`` if it is not one."""
    match = AUTHORS_FILE_NAME.fullmatch(Path(path).name)
    if match is None:
        return None
    mode: Any = match["mode"]
    return AuthorsFileName(match["split"], mode, int(match["epoch"]), float(match["mae"]))


@dataclasses.dataclass
class AuthorsImport:
    """What :func:`load_authors_state_dict` did."""

    modality: Modality
    """The mode the file was imported as."""
    modality_from: str
    """Where the mode came from: ``"--modality"`` or ``"file name"``."""
    file_name: AuthorsFileName | None
    """What the file name says, when it is a released one."""
    loaded_keys: int
    """Tensors loaded into the model."""
    unused_encoder: str | None
    """The encoder the file carries but its mode never uses (not loaded), or ``None`` (fusion)."""
    unused_keys: int
    """Tensors of that encoder."""
    stripped_prefix: str
    """A ``module.`` (DDP) or ``_orig_mod.`` (torch.compile) prefix removed from every key, or ``""``."""


@dataclasses.dataclass
class AuthorsExport:
    """What :func:`to_authors_state_dict` did."""

    modality: Modality
    """The model's mode: their network is to be called with these inputs only."""
    keys: int
    """Tensors in the state_dict."""
    filled_encoder: str | None
    """The encoder a single-input model lacks, filled with fresh weights (:data:`FILLER_SEED`)."""


def read_authors_file(source: Path | str | Mapping[str, Any]) -> tuple[dict[str, torch.Tensor], str]:
    """A state_dict of tensors from a ``.pt``/``.pth`` (weights only) or ``.safetensors`` file.

    A ``state_dict`` / ``model_state_dict`` / ``model`` wrapper is unwrapped, and a ``module.``
    or ``_orig_mod.`` prefix on every key removed.

    Returns:
        ``(state, stripped_prefix)``.
    """
    if isinstance(source, Mapping):
        loaded: Any = source
        name = "state_dict"
    else:
        path = Path(source)
        name = str(path)
        if not path.is_file():
            msg = f"{path}: no such file"
            raise PolicyError(msg)
        try:
            if path.suffix == ".safetensors":
                loaded = safetensors.torch.load_file(str(path))
            else:
                loaded = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:
            reason = " ".join(str(error).split())[:200]
            msg = f"{path}: not loadable with weights_only=True (not a plain state_dict?): {reason}"
            raise PolicyError(msg) from error
    for key in _WRAPPER_KEYS:
        if isinstance(loaded, Mapping) and key in loaded and isinstance(loaded[key], Mapping):
            loaded = loaded[key]
    if not isinstance(loaded, Mapping) or not all(isinstance(v, torch.Tensor) for v in loaded.values()):
        msg = f"{name}: not a state_dict of tensors"
        raise PolicyError(msg)
    state = {str(k): v for k, v in loaded.items()}
    stripped = ""
    for prefix in _PREFIXES:
        if state and all(k.startswith(prefix) for k in state):
            state = {k.removeprefix(prefix): v for k, v in state.items()}
            stripped += prefix
    return state, stripped


def authors_reference_state(config: PolicyConfig) -> dict[str, torch.Tensor]:
    """The state_dict of the authors' network of ``config``'s sizes: every key a released file holds.

    That is an eNavi ENP-Fusion model's: both encoders, ``pos`` (1, 2, D) and the rest (its
    values are a random initialisation; the global RNG is left as it was).
    """
    with torch.random.fork_rng(devices=[]):
        return ENPPolicy(config.replace(modality="fusion", action_scale=None)).state_dict()


def _resolve_modality(name: str | None, modality: str | None) -> tuple[Modality, str, AuthorsFileName | None]:
    parsed = parse_authors_file_name(name) if name else None
    if modality is not None:
        if modality not in MODALITIES:
            msg = f"--modality {modality}: must be one of {', '.join(MODALITIES)}"
            raise PolicyError(msg)
        if parsed is not None and parsed.modality != modality:
            msg = (
                f"{Path(name or '').name}: the file name says ENP-{parsed.modality}, --modality says "
                f"ENP-{modality}; give the right one (the keys cannot tell)"
            )
            raise PolicyError(msg)
        chosen: Any = modality
        return chosen, "--modality", parsed
    if parsed is None:
        shown = Path(name).name if name else "the state_dict"
        msg = (
            f"{shown}: which ENP variant is it? The keys cannot tell (every released file holds both "
            "encoders); pass --modality rgb|event|fusion or keep the released name "
            "<split>_<mode>_e<epoch>_val<mae>.pt"
        )
        raise PolicyError(msg)
    return parsed.modality, "file name", parsed


def _size(state: Mapping[str, torch.Tensor], key: str, axis: int, default: int) -> int:
    tensor = state.get(key)
    return int(tensor.shape[axis]) if tensor is not None and tensor.ndim > axis else default


def load_authors_state_dict(
    source: Path | str | Mapping[str, Any],
    *,
    action_scale: tuple[float, float],
    modality: str | None = None,
    input_size: tuple[int, int] = (180, 320),
    preprocessing: Mapping[str, Any] | None = None,
) -> tuple[ENPPolicy, AuthorsImport]:
    """Build an :class:`~enavi_policy.model.modeling.ENPPolicy` from one of the authors' files.

    Every key of their network must be in the file with its shape, and nothing else (the error
    names what is missing, unexpected or of the wrong shape). The unused encoder of a
    single-input file is checked and left out (module docstring).

    Args:
        source: a ``.pt``/``.pth`` file (weights only), a ``.safetensors`` file or a mapping.
        action_scale: ``(v_max_mps, omega_max_rps)`` that the tanh output is multiplied by.
        modality: ``"rgb"``, ``"event"`` or ``"fusion"``; ``None`` takes it from the released file
            name and refuses a file (or mapping) without one.
        input_size: ``(height, width)`` of the inputs (the paper's 180x320).
        preprocessing: :class:`~enavi_policy.model.configuration.PolicyConfig` fields the file is
            assumed to expect instead of eNavi's defaults: ``rgb_mean``, ``rgb_std``,
            ``event_transform``, ``event_clip_count``.

    Returns:
        The model (eval mode, CPU) and what was done.
    """
    name = None if isinstance(source, Mapping) else str(source)
    chosen, chosen_from, parsed = _resolve_modality(name, modality)
    state, stripped = read_authors_file(source)
    allowed = {"rgb_mean", "rgb_std", "event_transform", "event_clip_count"}
    extra = dict(preprocessing or {})
    unknown = sorted(set(extra) - allowed)
    if unknown:
        msg = f"preprocessing: unknown field(s) {', '.join(unknown)} (known: {', '.join(sorted(allowed))})"
        raise PolicyError(msg)
    defaults = PolicyConfig()
    config = PolicyConfig(
        modality=chosen,
        input_height=input_size[0],
        input_width=input_size[1],
        token_dim=_size(state, "pos", 2, defaults.token_dim),
        mlp_dim=_size(state, "encoder1.mlp_block.mlp.0.weight", 0, defaults.mlp_dim),
        head_hidden_dim=_size(state, "policyhead.net.1.weight", 0, defaults.head_hidden_dim),
        rgb_weights="authors",
        action_scale=(float(action_scale[0]), float(action_scale[1])),
        **extra,
    )
    shown = Path(name).name if name else "state_dict"
    problems = state_mismatches(authors_reference_state(config), state)
    if problems:
        msg = f"{shown}: not the authors' ENPNav layout ({'; '.join(problems)})"
        raise PolicyError(msg)
    unused = {"rgb": _ENCODERS["event"], "event": _ENCODERS["rgb"]}.get(chosen)
    kept = {
        k: v.to(torch.float32) if v.is_floating_point() else v
        for k, v in state.items()
        if unused is None or not k.startswith(f"{unused}.")
    }
    model = ENPPolicy(config)
    model.load_state_dict(kept, strict=True)
    report = AuthorsImport(
        modality=chosen,
        modality_from=chosen_from,
        file_name=parsed,
        loaded_keys=len(kept),
        unused_encoder=unused,
        unused_keys=len(state) - len(kept),
        stripped_prefix=stripped,
    )
    return model.eval(), report


def to_authors_state_dict(model: ENPPolicy) -> tuple[dict[str, torch.Tensor], AuthorsExport]:
    """``model``'s weights as a plain state_dict of the authors' network (CPU, contiguous).

    Keys in the order of their network's state_dict; a single-input model's missing encoder
    filled with fresh weights (seed :data:`FILLER_SEED`; the global RNG is left as it was).
    """
    config = model.config
    ours = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    missing = {"rgb": ("event", 2), "event": ("rgb", 3)}.get(config.modality)
    filled: str | None = None
    if missing is not None:
        encoder_modality, channels = missing
        filled = _ENCODERS[encoder_modality]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(FILLER_SEED)
            filler = MobileNetV3SmallEncoder(channels, config.token_dim)
        for key, value in filler.state_dict().items():
            ours[f"{filled}.{key}"] = value.contiguous()
    reference = authors_reference_state(config)
    problems = state_mismatches(reference, ours)
    if problems:  # a model of this eNavi always fits; anything else is a bug worth naming
        msg = f"the model does not fit the authors' layout ({'; '.join(problems)})"
        raise PolicyError(msg)
    state = {key: ours[key] for key in reference}
    return state, AuthorsExport(config.modality, len(state), filled)


def save_authors_file(state: Mapping[str, torch.Tensor], out: Path | str, *, overwrite: bool = False) -> Path:
    """Write ``state`` with ``torch.save`` (a plain dict of tensors), atomically: complete or absent."""
    out = Path(out)
    if out.exists() and not overwrite:
        msg = f"{out} exists already (use --overwrite to replace it)"
        raise PolicyError(msg)
    with atomic_output(out, overwrite=overwrite) as temporary:
        torch.save(dict(state), temporary)
    return out
