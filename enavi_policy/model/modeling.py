"""The ENP model (section 4 of the paper), layer for layer the authors' released ``ENPNav``.

One class, :class:`ENPPolicy`, builds all three variants from a
:class:`~enavi_policy.model.configuration.PolicyConfig`:

======================  ====================================================================
stage                   what it does (shapes for the default 180x320 input, B = batch)
======================  ====================================================================
preprocessing           raw ``rgb`` uint8 (B,180,320,3) / ``events`` uint16 (B,180,320,2)
                        -> float (B,3,180,320) / (B,2,180,320) (:mod:`enavi_policy.model.processor`)
``rgb_encoder``         :class:`MobileNetV3SmallEncoder`: torchvision MobileNetV3-Small
                        ``features``, ``pool`` (global average) -> (B,576), ``proj`` =
                        Linear(576, 128) -> the RGB token (B,128). ImageNet-pretrained and
                        hard-frozen, ``proj`` included (``train_rgb_projection`` trains
                        ``proj``); kept in eval mode, so its BatchNorm statistics stay fixed
``evt_encoder``         the same encoder with a 2-channel first convolution (no bias; from
                        ImageNet weights, the mean of the RGB filters over their 3 input
                        channels, repeated), all trainable
``pos``                 learned positional embedding (1, 2, 128); T tokens (T = 2 for fusion,
                        RGB first, else 1) take ``pos[:, :T]``: a single token takes slot 0,
                        for ENP-Event too
``encoder1``            one pre-LayerNorm transformer block: ``msa_block`` (LayerNorm, 4-head
                        self-attention, attention dropout 0.1) and ``mlp_block`` (LayerNorm,
                        Linear 128->256, GELU, Dropout 0.1, Linear 256->128, Dropout 0.1),
                        each with a residual connection
mean over tokens        (B,T,128) -> (B,128)
``norm``                LayerNorm(128)
``policyhead``          ``net`` = LayerNorm(128), Linear(128,32), GELU, Dropout 0.1,
                        Linear(32,2); then tanh -> normalised (v, omega) in [-1, 1]; times
                        ``action_scale`` -> m/s, rad/s
======================  ====================================================================

Module and parameter names are the authors' (``rgb_encoder.features.*``, ``rgb_encoder.proj.*``,
``evt_encoder.*``, ``pos``, ``encoder1.msa_block.*``, ``encoder1.mlp_block.*``, ``norm.*``,
``policyhead.net.{0,1,4}.*``), so :mod:`enavi_policy.model.authors` maps their files one to one, both
ways. The authors' class always builds both encoders; ours builds the ones the variant uses
(:class:`ENPPolicy` says what else differs, and why it does not change an action).

The API follows lerobot's policies: ``forward(batch) -> (loss, metrics)`` for training,
``select_action(batch)`` (no grad) for acting, ``reset()`` between episodes. Batches are dicts
with the keys :data:`OBS_RGB`, :data:`OBS_EVENTS`, :data:`OBS_RGB_FEATURES` (the frozen RGB
backbone's cached pooled features, instead of the image) and :data:`ACTION`.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
import torchvision
from torch import nn

from enavi_policy.errors import PolicyError
from enavi_policy.model.configuration import PolicyConfig
from enavi_policy.model.processor import ENPProcessor

__all__ = [
    "ACTION",
    "BACKBONE_FEATURES",
    "IMAGENET_WEIGHTS_FILE",
    "OBS_EVENTS",
    "OBS_RGB",
    "OBS_RGB_FEATURES",
    "POS_SLOTS",
    "ENPPolicy",
    "MLPBlock",
    "MSABlock",
    "MobileNetV3SmallEncoder",
    "PolicyHead",
    "TransformerEncoderBlock",
    "build_policy",
    "imagenet_weights_path",
    "load_backbone_weights",
]

OBS_RGB = "rgb"
"""Batch key: raw RGB rows, uint8 (B, H, W, 3)."""
OBS_EVENTS = "events"
"""Batch key: raw event histograms, uint16 (B, H, W, 2), channel 0 ON, 1 OFF."""
OBS_RGB_FEATURES = "rgb_features"
"""Batch key: the frozen RGB backbone's pooled features, float32 (B, 576), instead of OBS_RGB."""
ACTION = "action"
"""Batch key: expert actions in physical units, float32 (B, 2) ``[v m/s, omega rad/s]``."""

BACKBONE_FEATURES = 576
"""Channels of MobileNetV3-Small's last feature map (after global pooling: the feature vector)."""
POS_SLOTS = 2
"""Slots of the positional embedding ``pos`` in every variant (the authors' shape (1, 2, D))."""
IMAGENET_WEIGHTS_FILE = "mobilenet_v3_small-047dcff4.pth"
"""torchvision's IMAGENET1K_V1 MobileNetV3-Small file name, as cached under ``$TORCH_HOME/hub``."""


class MSABlock(nn.Module):
    """Pre-LayerNorm multi-head self-attention (no residual; the encoder block adds it).

    Args:
        dim: token width.
        num_heads: attention heads.
        attention_dropout: dropout on the attention weights.
    """

    def __init__(self, dim: int, num_heads: int, attention_dropout: float) -> None:
        super().__init__()
        self.layer_norm = nn.LayerNorm(dim)
        self.multihead_attn = nn.MultiheadAttention(
            dim, num_heads, dropout=attention_dropout, batch_first=True
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, D) -> (B, T, D)."""
        x = self.layer_norm(x)
        out: torch.Tensor = self.multihead_attn(x, x, x, need_weights=False)[0]
        return out


class MLPBlock(nn.Module):
    """Pre-LayerNorm MLP: LayerNorm, Linear(D, H), GELU, Dropout, Linear(H, D), Dropout.

    Args:
        dim: token width.
        hidden_dim: hidden width.
        dropout: dropout after each linear layer.
    """

    def __init__(self, dim: int, hidden_dim: int, dropout: float) -> None:
        super().__init__()
        self.layer_norm = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, hidden_dim),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden_dim, dim),
            nn.Dropout(dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, D) -> (B, T, D)."""
        return self.mlp(self.layer_norm(x))  # type: ignore[no-any-return]


class TransformerEncoderBlock(nn.Module):
    """One pre-LayerNorm transformer encoder block: ``x + msa(x)``, then ``x + mlp(x)``.

    Args:
        dim: token width.
        num_heads: attention heads.
        mlp_dim: hidden width of the MLP.
        dropout: MLP dropout.
        attention_dropout: dropout on the attention weights.
    """

    def __init__(
        self, dim: int, num_heads: int, mlp_dim: int, dropout: float, attention_dropout: float
    ) -> None:
        super().__init__()
        self.msa_block = MSABlock(dim, num_heads, attention_dropout)
        self.mlp_block = MLPBlock(dim, mlp_dim, dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, D) -> (B, T, D)."""
        x = self.msa_block(x) + x
        return self.mlp_block(x) + x  # type: ignore[no-any-return]


class PolicyHead(nn.Module):
    """The control head: LayerNorm(D), Linear(D, H), GELU, Dropout, Linear(H, 2) (tanh follows).

    The keys are ``net.0`` (the LayerNorm), ``net.1`` and ``net.4`` (the two linear layers), as in
    the authors' released files.

    Args:
        dim: input width.
        hidden_dim: hidden width.
        dropout: dropout after the hidden layer.
    """

    def __init__(self, dim: int, hidden_dim: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(dim),
            nn.Linear(dim, hidden_dim),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden_dim, 2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (B, 2), before tanh."""
        return self.net(x)  # type: ignore[no-any-return]


class MobileNetV3SmallEncoder(nn.Module):
    """One modality's encoder: MobileNetV3-Small ``features``, ``pool``, ``proj`` -> a token.

    ``features`` is torchvision's ``mobilenet_v3_small().features`` (its keys as torchvision
    names them), ``pool`` a global average pool (no weights) and ``proj`` = Linear(576, D). There
    is no ``classifier``. With ``in_channels != 3`` the first convolution takes that many channels
    (no bias); given ``backbone_state`` it starts from the mean of the pretrained 3-channel filters
    over their input channels, repeated (the authors' rule). Without it, it keeps torchvision's
    random initialisation: repeating one random filter would only make the ON and OFF channels
    start out identical, which measurably slows learning from scratch.

    Args:
        in_channels: 3 for RGB, 2 for the ON/OFF event histogram.
        token_dim: width of the token ``proj`` gives (D).
        backbone_state: ``features.*`` tensors of a 3-channel MobileNetV3-Small to start from
            (see :func:`load_backbone_weights`), or ``None`` for torchvision's random init.
    """

    def __init__(
        self, in_channels: int, token_dim: int, backbone_state: Mapping[str, torch.Tensor] | None = None
    ) -> None:
        super().__init__()
        self.features = torchvision.models.mobilenet_v3_small(weights=None).features
        if backbone_state is not None:
            state = {k.removeprefix("features."): v for k, v in backbone_state.items()}
            self.features.load_state_dict(state, strict=True)
        if in_channels != 3:
            first = self.features[0][0]  # Conv2d(3, 16, 3, stride 2, padding 1, bias=False)
            conv = nn.Conv2d(
                in_channels,
                first.out_channels,
                kernel_size=first.kernel_size,
                stride=first.stride,
                padding=first.padding,
                bias=False,
            )
            if backbone_state is not None:
                with torch.no_grad():
                    conv.weight.copy_(first.weight.mean(dim=1, keepdim=True).repeat(1, in_channels, 1, 1))
            self.features[0][0] = conv
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.proj = nn.Linear(BACKBONE_FEATURES, token_dim)

    def pooled(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) network input -> the pooled backbone features (B, 576)."""
        return torch.flatten(self.pool(self.features(x)), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) network input -> the token (B, D)."""
        return self.proj(self.pooled(x))  # type: ignore[no-any-return]


def imagenet_weights_path() -> Path:
    """Where torchvision caches the IMAGENET1K_V1 MobileNetV3-Small weights (``$TORCH_HOME/hub``)."""
    return Path(torch.hub.get_dir()) / "checkpoints" / IMAGENET_WEIGHTS_FILE


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_backbone_weights(spec: str) -> tuple[dict[str, torch.Tensor] | None, str]:
    """Resolve ``--rgb-weights``: ``"imagenet"``, ``"none"`` or a path to a MobileNetV3-Small file.

    ``"imagenet"`` loads torchvision's cached file (:func:`imagenet_weights_path`) or lets
    torchvision download it; offline with no cached file that is a :class:`PolicyError` saying so:
    a frozen encoder must never silently be a random one. A path may be a torchvision ``.pth``
    state_dict (loaded with ``weights_only=True``) or a ``.safetensors`` file.

    Returns:
        ``(backbone_state, sha256)``: the ``features.*`` tensors of the state_dict (``None`` for
        ``"none"``) and the SHA-256 of the file they came from (``""`` for ``"none"``).
    """
    if spec == "none":
        return None, ""
    if spec == "imagenet":
        path = imagenet_weights_path()
        if not path.is_file():
            try:
                weights = torchvision.models.MobileNet_V3_Small_Weights.IMAGENET1K_V1
                weights.get_state_dict(progress=False, check_hash=True)
            except Exception as error:
                reason = f"{type(error).__name__}: {error}"
                msg = (
                    f"--rgb-weights imagenet: torchvision's ImageNet weights are not cached at {path} and "
                    f"could not be downloaded ({reason}); copy {IMAGENET_WEIGHTS_FILE} there, pass "
                    "--rgb-weights PATH, or --rgb-weights none for a random (not pretrained) encoder"
                )
                raise PolicyError(" ".join(msg.split())) from error
        return _load_weight_file(path), _sha256(path)
    path = Path(spec)
    if not path.is_file():
        msg = (
            f"--rgb-weights {spec}: no such file (use 'imagenet', 'none' or a MobileNetV3-Small weight file)"
        )
        raise PolicyError(msg)
    return _load_weight_file(path), _sha256(path)


def _load_weight_file(path: Path) -> dict[str, torch.Tensor]:
    if path.suffix == ".safetensors":
        import safetensors.torch  # noqa: PLC0415 - only needed for this file type

        state = safetensors.torch.load_file(str(path))
    else:
        try:
            loaded = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:
            msg = f"{path}: not a weights-only PyTorch state_dict ({type(error).__name__}: {error})"
            raise PolicyError(msg) from error
        if not isinstance(loaded, Mapping):
            msg = f"{path}: holds a {type(loaded).__name__}, not a state_dict"
            raise PolicyError(msg)
        state = dict(loaded)
    features = {k: v for k, v in state.items() if k.startswith("features.")}
    reference = torchvision.models.mobilenet_v3_small(weights=None).features.state_dict()
    expected = {f"features.{k}": v.shape for k, v in reference.items()}
    missing = sorted(set(expected) - set(features))
    wrong = sorted(k for k in expected if k in features and features[k].shape != expected[k])
    if missing or wrong:
        detail = f"missing {', '.join(missing[:5])}" if missing else f"wrong shape {', '.join(wrong[:5])}"
        msg = f"{path}: not a torchvision MobileNetV3-Small state_dict ({detail})"
        raise PolicyError(msg)
    return {k: v.to(torch.float32) if v.is_floating_point() else v for k, v in features.items()}


class ENPPolicy(nn.Module):
    """The ENP policy (RGB, Event or Fusion by ``config.modality``): the authors' network.

    Its modules, parameter names and shapes, dropouts and freezing are those of the authors'
    released ``ENPNav`` (the module docstring lists them). Two choices are eNavi's:

    - A single-input variant builds only the encoder it uses; the authors' class always builds
      both and leaves one unused. ``pos`` keeps the authors' two slots in every variant, and one
      token takes slot 0, whichever modality it comes from (as their code does), so that their
      files of every mode import with the same numbers.
    - A frozen RGB encoder stays in eval mode (BatchNorm statistics fixed) through
      ``model.train()``; the authors' code puts it in eval mode once, at construction, and their
      ``model.train()`` sets its BatchNorm layers back to training mode. In eval mode, where a
      policy acts, the two are the same network.

    Args:
        config: the model configuration.
        backbone_state: ``features.*`` tensors of a pretrained MobileNetV3-Small to start both
            encoders from (see :func:`load_backbone_weights`); ``None`` keeps torchvision's
            random initialisation. Trained checkpoints are loaded over a model built without it.
    """

    def __init__(
        self, config: PolicyConfig, backbone_state: Mapping[str, torch.Tensor] | None = None
    ) -> None:
        super().__init__()
        self.config = config
        self.processor = ENPProcessor(config)
        dim = config.token_dim
        self.rgb_encoder: MobileNetV3SmallEncoder | None = None
        self.evt_encoder: MobileNetV3SmallEncoder | None = None
        if config.uses_rgb:
            self.rgb_encoder = MobileNetV3SmallEncoder(3, dim, backbone_state)
        if config.uses_events:
            self.evt_encoder = MobileNetV3SmallEncoder(2, dim, backbone_state)
        self.pos = nn.Parameter(torch.zeros(1, POS_SLOTS, dim))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.encoder1 = TransformerEncoderBlock(
            dim, config.num_heads, config.mlp_dim, config.dropout, config.attention_dropout
        )
        self.norm = nn.LayerNorm(dim)
        self.policyhead = PolicyHead(dim, config.head_hidden_dim, config.head_dropout)
        if self.rgb_encoder is not None and config.freeze_rgb:
            self.rgb_encoder.features.requires_grad_(False)
            self.rgb_encoder.proj.requires_grad_(config.train_rgb_projection)
            self.rgb_encoder.eval()
        self._channels_last = False

    @property
    def modality(self) -> str:
        """``"rgb"``, ``"event"`` or ``"fusion"``."""
        return self.config.modality

    def train(self, mode: bool = True) -> ENPPolicy:
        """Set training mode; a frozen RGB encoder stays in eval mode (its BatchNorm statistics fixed).

        (The authors' ``model.train()`` puts that encoder's BatchNorm back into training mode; see
        the class docstring.)
        """
        super().train(mode)
        if self.rgb_encoder is not None and self.config.freeze_rgb:
            self.rgb_encoder.eval()
        return self

    def use_channels_last(self, enabled: bool = True) -> ENPPolicy:
        """Run the convolutions in channels-last memory format (weights and inputs), or not."""
        self._channels_last = enabled
        self.to(memory_format=torch.channels_last if enabled else torch.contiguous_format)
        return self

    def _image_layout(self, x: torch.Tensor) -> torch.Tensor:
        # The processor's permute already gives channels-last strides.
        return x.contiguous(
            memory_format=torch.channels_last if self._channels_last else torch.contiguous_format
        )

    def rgb_backbone_features(self, rgb: torch.Tensor) -> torch.Tensor:
        """Raw RGB uint8 (B, H, W, 3) -> the backbone's pooled features (B, 576)."""
        assert self.rgb_encoder is not None, "this model has no RGB encoder"
        x = self._image_layout(self.processor.rgb(rgb))  # (B, 3, H, W)
        return self.rgb_encoder.pooled(x)  # (B, 576)

    def tokens(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The modality tokens plus positional embedding, (B, T, D), RGB first; they take ``pos[:, :T]``."""
        tokens = []
        if self.rgb_encoder is not None:
            if OBS_RGB_FEATURES in batch:
                features = batch[OBS_RGB_FEATURES]  # (B, 576)
            else:
                features = self.rgb_backbone_features(batch[OBS_RGB])  # (B, 576)
            tokens.append(self.rgb_encoder.proj(features))  # (B, D)
        if self.evt_encoder is not None:
            events = self._image_layout(self.processor.events(batch[OBS_EVENTS]))  # (B, 2, H, W)
            tokens.append(self.evt_encoder(events))  # (B, D)
        x = torch.stack(tokens, dim=1)  # (B, T, D)
        return x + self.pos[:, : x.shape[1]]

    def predict_normalised(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The network's output: normalised ``[v, omega]`` in [-1, 1], (B, 2)."""
        x = self.encoder1(self.tokens(batch))  # (B, T, D)
        x = self.norm(x.mean(dim=1))  # (B, D)
        return torch.tanh(self.policyhead(x))  # (B, 2)

    def forward(self, batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Behaviour-cloning loss: L1 between normalised prediction and normalised expert action.

        Returns:
            ``(loss, metrics)``: the mean L1 loss (scalar, with grad) and detached metrics
            ``abs_error_sum`` (2,) in physical units summed over the batch and ``count``.
        """
        predicted = self.predict_normalised(batch)  # (B, 2)
        target = self.processor.normalise_action(batch[ACTION])  # (B, 2)
        loss = torch.nn.functional.l1_loss(predicted.float(), target)
        with torch.no_grad():
            error = (self.processor.unnormalise_action(predicted.float()) - batch[ACTION]).abs()  # (B, 2)
            metrics = {
                "abs_error_sum": error.sum(dim=0),
                "count": torch.tensor(float(error.shape[0]), device=error.device),
            }
        return loss, metrics

    @torch.no_grad()
    def select_action(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Actions in physical units, (B, 2) ``[v m/s, omega rad/s]`` (call ``eval()`` first)."""
        return self.processor.unnormalise_action(self.predict_normalised(batch))

    def reset(self) -> None:
        """Start a new episode. ENP acts on the current frame alone, so there is nothing to clear."""

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimiser updates: all but a frozen RGB encoder's (see ``freeze_rgb``)."""
        return [p for p in self.parameters() if p.requires_grad]


def build_policy(
    config: PolicyConfig, *, note: Callable[[str], None] | None = None
) -> tuple[ENPPolicy, PolicyConfig]:
    """Build a model for training from ``config.rgb_weights`` (``imagenet``, ``none`` or a path).

    Args:
        config: the model configuration.
        note: receives the one-line note that the encoders start from random weights
            (default: printed to stderr).

    Returns:
        The model and the configuration with ``rgb_weights_sha256`` filled in.
    """
    state, sha256 = load_backbone_weights(config.rgb_weights)
    if state is None:
        frozen = " and frozen" if config.uses_rgb and config.freeze_rgb else ""
        line = f"note: --rgb-weights none: the encoders start from random weights{frozen}, not ImageNet"
        if note is None:
            print(line, file=sys.stderr)
        else:
            note(line)
    config = config.replace(rgb_weights_sha256=sha256)
    return ENPPolicy(config, backbone_state=state), config
