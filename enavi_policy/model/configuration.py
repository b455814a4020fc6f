"""Configurations of the ENP policies and of their training, as validated dataclasses.

:class:`PolicyConfig` is everything needed to rebuild a trained model and to feed it: the
modality, the input size, the architecture's sizes, the preprocessing and the action scales. It is
saved as the checkpoint's ``config.json`` and read back by :func:`enavi_policy.model.checkpoint.load_policy`
and the exporter, so that training, evaluation and the robot cannot disagree.

:class:`TrainConfig` is the optimisation recipe of section 5.A of the paper (AdamW, lr 2e-4,
weight decay 3e-4, batch 64, L1 loss, early stopping with patience 8, at most 50 epochs) plus the
knobs of this implementation (seed, workers, RGB feature caching, AMP, devices). It is saved as
``train_config.json`` beside the weights. :data:`RECIPES` names whole recipes (``authors``: the
authors' own runs, batch 64 for 50 epochs without AMP or early stopping).

Both validate themselves in ``__post_init__``: a bad value raises :class:`PolicyError` naming the
field and the value. ``from_dict`` refuses unknown keys by name, so a typo in a ``--config`` file
is an error, not a silently ignored setting.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, cast

import yaml

from enavi_policy.errors import PolicyError

__all__ = [
    "EVENT_TRANSFORMS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "MODALITIES",
    "RECIPES",
    "Modality",
    "PolicyConfig",
    "TrainConfig",
    "load_config_file",
]

Modality = Literal["rgb", "event", "fusion"]
MODALITIES: tuple[Modality, ...] = ("rgb", "event", "fusion")
"""The paper's three architecture variants: ENP-RGB, ENP-Event, ENP-Fusion."""
EVENT_TRANSFORMS = ("log1p", "linear", "counts")
"""The values of :attr:`PolicyConfig.event_transform`."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
"""Per-channel mean of ImageNet RGB in [0, 1], which torchvision's pretrained weights expect."""
IMAGENET_STD = (0.229, 0.224, 0.225)
"""Per-channel standard deviation of ImageNet RGB in [0, 1]."""

_ConfigT = TypeVar("_ConfigT", bound="_Config")


def _fail(field: str, value: object, reason: str) -> PolicyError:
    return PolicyError(f"{field}={value!r}: {reason}")


class _Config:
    """Shared JSON round trip of the config dataclasses."""

    _tuple_fields: ClassVar[tuple[str, ...]] = ()

    def to_dict(self) -> dict[str, Any]:
        """The configuration as plain JSON types."""
        document = dataclasses.asdict(cast(Any, self))
        return {k: list(v) if isinstance(v, tuple) else v for k, v in document.items()}

    @classmethod
    def from_dict(cls: type[_ConfigT], document: Mapping[str, Any]) -> _ConfigT:
        """Build from a mapping; unknown keys and bad values are :class:`PolicyError`."""
        names = {f.name for f in dataclasses.fields(cast(Any, cls))}
        unknown = sorted(set(document) - names)
        if unknown:
            msg = f"unknown {cls.__name__} key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}"
            raise PolicyError(msg)
        values = {
            k: tuple(v) if k in cls._tuple_fields and isinstance(v, list) else v for k, v in document.items()
        }
        try:
            return cls(**values)
        except TypeError as error:
            msg = f"{cls.__name__}: {error}"
            raise PolicyError(msg) from error

    def replace(self: _ConfigT, **changes: Any) -> _ConfigT:
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(cast(Any, self), **changes)  # type: ignore[no-any-return]


def _check_positive_int(name: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise _fail(name, value, "must be a positive integer")


def _check_fraction(name: str, value: object) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool) or not 0.0 <= float(value) < 1.0:
        raise _fail(name, value, "must be a number in [0, 1)")


@dataclasses.dataclass(frozen=True)
class PolicyConfig(_Config):
    """How an ENP model is built and fed (saved as the checkpoint's ``config.json``).

    Attributes:
        modality: ``"rgb"`` (ENP-RGB), ``"event"`` (ENP-Event) or ``"fusion"`` (ENP-Fusion).
        input_height: image rows the model takes (the episode files' output height).
        input_width: image columns the model takes.
        token_dim: width of each modality's token after the 576 -> token projection ``proj`` (128).
        num_heads: attention heads of the fusion transformer block (4).
        mlp_dim: hidden width of the transformer block's MLP (256).
        dropout: dropout inside the transformer block's MLP (0.1).
        attention_dropout: dropout on the attention weights (0.1, as the authors' block).
        head_hidden_dim: hidden width of the policy head, token_dim -> head_hidden_dim -> 2 (32).
        head_dropout: dropout inside the policy head (0.1).
        rgb_weights: where the RGB encoder's weights came from when the model was first built:
            ``"imagenet"`` (torchvision's IMAGENET1K_V1), ``"none"`` (random init) or a file path.
            Provenance only once trained: a checkpoint holds all weights itself.
        rgb_weights_sha256: SHA-256 of the pretrained weight file used ("" for random init).
        freeze_rgb: hard-freeze the RGB encoder (the paper's and the authors' choice): no weight of
            it is trained, its 576 -> token projection ``proj`` included, and it stays in eval
            mode, so its BatchNorm statistics stay fixed too. ``false`` trains all of it.
        train_rgb_projection: with ``freeze_rgb``, train the RGB encoder's ``proj`` all the same
            (eNavi's earlier recipe; the authors keep it frozen). Off by default.
        event_transform: how event counts become network input: ``"log1p"``
            (``log1p(min(n, clip)) / log1p(clip)``) or ``"linear"`` (``min(n, clip) / clip``),
            both in [0, 1], or ``"counts"``: the raw counts as floats (no clip, no scaling; for
            imported networks trained on raw histograms).
        event_clip_count: the count at which the event transform saturates.
        rgb_mean: per-channel mean subtracted from RGB in [0, 1] (ImageNet's).
        rgb_std: per-channel standard deviation RGB in [0, 1] is divided by (ImageNet's).
        action_scale: ``(v_max_mps, omega_max_rps)``: the network's tanh output times this is the
            action in physical units. ``None`` until training measures it on the training split.
    """

    _tuple_fields: ClassVar[tuple[str, ...]] = ("rgb_mean", "rgb_std", "action_scale")

    modality: Modality = "fusion"
    input_height: int = 180
    input_width: int = 320
    token_dim: int = 128
    num_heads: int = 4
    mlp_dim: int = 256
    dropout: float = 0.1
    attention_dropout: float = 0.1
    head_hidden_dim: int = 32
    head_dropout: float = 0.1
    rgb_weights: str = "imagenet"
    rgb_weights_sha256: str = ""
    freeze_rgb: bool = True
    train_rgb_projection: bool = False
    event_transform: Literal["log1p", "linear", "counts"] = "log1p"
    event_clip_count: float = 16.0
    rgb_mean: tuple[float, float, float] = IMAGENET_MEAN
    rgb_std: tuple[float, float, float] = IMAGENET_STD
    action_scale: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        """Validate every field; raise :class:`PolicyError` naming the first bad one."""
        if self.modality not in MODALITIES:
            raise _fail("modality", self.modality, f"must be one of {', '.join(MODALITIES)}")
        for name in ("input_height", "input_width", "token_dim", "num_heads", "mlp_dim", "head_hidden_dim"):
            _check_positive_int(name, getattr(self, name))
        if self.input_height < 32 or self.input_width < 32:
            raise _fail(
                "input_height/input_width",
                (self.input_height, self.input_width),
                "MobileNetV3 needs at least 32x32 pixels",
            )
        if self.token_dim % self.num_heads:
            raise _fail("num_heads", self.num_heads, f"must divide token_dim={self.token_dim}")
        for name in ("dropout", "attention_dropout", "head_dropout"):
            _check_fraction(name, getattr(self, name))
        if not isinstance(self.rgb_weights, str) or not self.rgb_weights:
            raise _fail("rgb_weights", self.rgb_weights, "must be 'imagenet', 'none' or a file path")
        for name in ("freeze_rgb", "train_rgb_projection"):
            if not isinstance(getattr(self, name), bool):
                raise _fail(name, getattr(self, name), "must be true or false")
        self._check_preprocessing()

    def _check_preprocessing(self) -> None:
        if self.event_transform not in EVENT_TRANSFORMS:
            raise _fail("event_transform", self.event_transform, "must be 'log1p', 'linear' or 'counts'")
        if not isinstance(self.event_clip_count, int | float) or not self.event_clip_count > 0:
            raise _fail("event_clip_count", self.event_clip_count, "must be a positive number")
        for name in ("rgb_mean", "rgb_std"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or len(value) != 3:
                raise _fail(name, value, "must be three numbers")
        if any(not s > 0 for s in self.rgb_std):
            raise _fail("rgb_std", self.rgb_std, "must be positive")
        scale = self.action_scale
        if scale is not None and (
            not isinstance(scale, tuple)
            or len(scale) != 2
            or not all(isinstance(s, int | float) and math.isfinite(s) and s > 0 for s in scale)
        ):
            raise _fail(
                "action_scale", scale, "must be two positive finite numbers [v_max_mps, omega_max_rps]"
            )

    @property
    def uses_rgb(self) -> bool:
        """Whether the model reads the RGB image."""
        return self.modality in ("rgb", "fusion")

    @property
    def uses_events(self) -> bool:
        """Whether the model reads the event histogram."""
        return self.modality in ("event", "fusion")

    @property
    def num_tokens(self) -> int:
        """Tokens entering the transformer block: one per modality used (``pos`` has 2 slots always)."""
        return int(self.uses_rgb) + int(self.uses_events)


@dataclasses.dataclass(frozen=True)
class TrainConfig(_Config):
    """How an ENP model is trained (saved as ``train_config.json`` beside the weights).

    Attributes:
        split: the dataset manifest's split to train on (``single_normal``, ``single_mixed``,
            ``multi_normal``, ``multi_mixed``); its ``train`` part is fitted, ``val`` decides
            early stopping and the best epoch.
        learning_rate: AdamW learning rate (2e-4).
        weight_decay: AdamW weight decay (3e-4).
        batch_size: global batch size, summed over all processes under DDP (64).
        max_epochs: the most epochs to run (50).
        early_stopping_patience: stop after this many epochs without a better validation MAE (8);
            0 never stops early (every epoch up to ``max_epochs`` runs).
        seed: seeds weights, shuffling and dropout.
        num_workers: loader threads per training process that read the next batches while the
            model trains (:class:`~enavi_policy.training.data.BatchLoader`; 0: read each batch when it is
            needed). Default 2, the cores of a small machine; the decoding releases the GIL.
        cache_rgb_features: ``"auto"`` caches the frozen RGB backbone's pooled features once when
            nothing changes the images (frozen backbone, no augmentation), ``"on"`` insists (an
            error when impossible), ``"off"`` never caches.
        augment_hflip: mirror each training sample left-right with probability 0.5 and negate its
            angular velocity.
        amp: mixed precision on CUDA (bfloat16 where supported, else float16 with loss scaling);
            ignored on the CPU.
        device: ``"auto"`` (CUDA when present), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        grad_clip_norm: clip the gradients' global norm to this (0: no clipping).
        action_scale_margin: the action scales are the training split's largest absolute
            ``v`` and ``omega`` times this margin, so that tanh never has to saturate.
        max_batches_per_epoch: stop each epoch after this many batches (0: the whole split);
            for smoke runs and benchmarks.
        channels_last: run the convolutions in channels-last memory format (faster on CPUs).
        batchnorm_momentum: momentum of the trained encoders' BatchNorm running statistics
            (``None``: torchvision's 0.01 for MobileNetV3, which needs a few hundred steps to
            settle; short runs on small data want ~0.1).
    """

    split: str = "single_normal"
    learning_rate: float = 2e-4
    weight_decay: float = 3e-4
    batch_size: int = 64
    max_epochs: int = 50
    early_stopping_patience: int = 8
    seed: int = 0
    num_workers: int = 2
    cache_rgb_features: Literal["auto", "on", "off"] = "auto"
    augment_hflip: bool = False
    amp: bool = True
    device: str = "auto"
    grad_clip_norm: float = 0.0
    action_scale_margin: float = 1.1
    max_batches_per_epoch: int = 0
    channels_last: bool = True
    batchnorm_momentum: float | None = None
    sync_batchnorm: bool = True

    def __post_init__(self) -> None:
        """Validate every field; raise :class:`PolicyError` naming the first bad one."""
        if not isinstance(self.split, str) or not self.split:
            raise _fail("split", self.split, "must name a split of the dataset manifest")
        for name in ("learning_rate",):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not (math.isfinite(value) and value > 0):
                raise _fail(name, value, "must be a positive number")
        for name in ("weight_decay", "grad_clip_norm"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not (math.isfinite(value) and value >= 0):
                raise _fail(name, value, "must be a non-negative number")
        for name in ("batch_size", "max_epochs"):
            _check_positive_int(name, getattr(self, name))
        for name in ("seed", "num_workers", "max_batches_per_epoch", "early_stopping_patience"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise _fail(name, value, "must be a non-negative integer")
        self._check_options()

    def _check_options(self) -> None:
        if self.cache_rgb_features not in ("auto", "on", "off"):
            raise _fail("cache_rgb_features", self.cache_rgb_features, "must be 'auto', 'on' or 'off'")
        for name in ("augment_hflip", "amp", "channels_last", "sync_batchnorm"):
            if not isinstance(getattr(self, name), bool):
                raise _fail(name, getattr(self, name), "must be true or false")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise _fail("device", self.device, "must be 'auto', 'cpu', 'cuda' or 'cuda:N'")
        momentum = self.batchnorm_momentum
        if momentum is not None and (not isinstance(momentum, int | float) or not 0.0 < momentum <= 1.0):
            raise _fail("batchnorm_momentum", momentum, "must be null or a number in (0, 1]")
        margin = self.action_scale_margin
        if not isinstance(margin, int | float) or not (math.isfinite(margin) and margin >= 1.0):
            raise _fail("action_scale_margin", margin, "must be a number >= 1")


RECIPES: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors": {"batch_size": 64, "max_epochs": 50, "amp": False, "early_stopping_patience": 0},
}
"""Named training recipes, as :class:`TrainConfig` fields over the defaults.

``paper``: the defaults, section 5.A (AdamW lr 2e-4, weight decay 3e-4, batch 64, at most 50
epochs, early stopping with patience 8; AMP on CUDA). ``authors``: what the authors' published
training logs ran (``--batch 64 --epochs 50 --no_amp``): batch 64, all 50 epochs (no early
stopping; the best validation epoch is still kept), no mixed precision.
"""


def load_config_file(path: Path | str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a ``--config`` file (JSON or YAML) with optional ``model`` and ``train`` sections.

    Returns:
        ``(model_overrides, train_overrides)``: the two sections as mappings, not yet validated
        (command-line flags are applied over them before the dataclasses are built).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        msg = f"{path}: cannot read the config file ({error.strerror})"
        raise PolicyError(msg) from error
    try:
        document = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as error:
        msg = f"{path}: not valid {'JSON' if path.suffix == '.json' else 'YAML'} ({error})"
        raise PolicyError(msg) from error
    document = document or {}
    if not isinstance(document, dict):
        msg = f"{path}: the config file must be a mapping with 'model' and/or 'train' sections"
        raise PolicyError(msg)
    unknown = sorted(set(document) - {"model", "train"})
    if unknown:
        msg = f"{path}: unknown section(s) {', '.join(unknown)} (expected 'model' and/or 'train')"
        raise PolicyError(msg)
    model = document.get("model") or {}
    train = document.get("train") or {}
    if not isinstance(model, dict) or not isinstance(train, dict):
        msg = f"{path}: 'model' and 'train' must be mappings"
        raise PolicyError(msg)
    return model, train
