"""Preprocessing and action normalisation of the ENP policies, in one place.

Everything between a raw observation row and the network, and between the network's tanh output
and a velocity command, lives in :class:`ENPProcessor`. It is an ``nn.Module`` without learned
state, built from :class:`~enavi_policy.model.configuration.PolicyConfig` alone, and it is part of the
model, so it is inside every exported graph too:

- RGB: ``uint8 (B, H, W, 3)`` -> ``float (B, 3, H, W)``, ``(x / 255 - mean) / std`` with
  ImageNet's statistics (what the pretrained MobileNetV3 expects).
- Events: ``uint16 (B, H, W, 2)`` ON/OFF counts -> ``float (B, 2, H, W)`` in [0, 1], through
  ``log1p(min(n, clip)) / log1p(clip)`` (or ``min(n, clip) / clip``). Counts per pixel and frame
  are heavy-tailed (a few edge pixels fire dozens of times while most fire once or not at all);
  the log keeps the faint structure visible and bounds the input. ``event_transform: counts``
  passes the raw counts on as floats instead (for imported networks trained that way).
- Actions: physical ``[v m/s, omega rad/s]`` <-> normalised ``[-1, 1]`` by the per-dimension
  ``action_scale``; the network predicts the normalised action through tanh.

The layout change HWC -> CHW is a ``permute``: the result has channels-last strides, which is the
memory format the CPU convolutions are fastest in, at no copying cost.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from enavi_policy.errors import PolicyError
from enavi_policy.model.configuration import PolicyConfig

__all__ = ["ENPProcessor"]


class ENPProcessor(nn.Module):
    """Raw rows -> network inputs, and tanh outputs <-> physical actions.

    Args:
        config: the model configuration; ``action_scale`` may still be ``None`` while a model is
            being set up for training (the action mapping is unusable until it is set).
    """

    rgb_gain: torch.Tensor
    rgb_offset: torch.Tensor
    action_scale: torch.Tensor

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        # Non-persistent buffers: they follow .to(device) but are not weights; config.json is
        # their one source, so a checkpoint cannot carry two disagreeing copies.
        mean = torch.tensor(config.rgb_mean, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(config.rgb_std, dtype=torch.float32).view(1, 3, 1, 1)
        # (x / 255 - mean) / std == x * rgb_gain + rgb_offset
        self.register_buffer("rgb_gain", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("rgb_offset", -mean / std, persistent=False)
        self.event_transform = config.event_transform
        self.event_clip_count = float(config.event_clip_count)
        norms = {"log1p": 1.0 / math.log1p(self.event_clip_count), "linear": 1.0 / self.event_clip_count}
        self._event_norm = norms.get(config.event_transform, 1.0)
        scale = config.action_scale if config.action_scale is not None else (math.nan, math.nan)
        self.register_buffer("action_scale", torch.tensor(scale, dtype=torch.float32), persistent=False)
        self.has_action_scale = config.action_scale is not None

    def rgb(self, rgb: torch.Tensor) -> torch.Tensor:
        """``uint8 (B, H, W, 3)`` -> normalised ``float32 (B, 3, H, W)`` (channels-last strides).

        (In the buffers' dtype: float64 after ``model.double()``, as the export check uses it.)
        """
        x = rgb.permute(0, 3, 1, 2).to(self.rgb_gain.dtype)  # (B, 3, H, W)
        return x * self.rgb_gain + self.rgb_offset

    def events(self, events: torch.Tensor) -> torch.Tensor:
        """``uint16 (B, H, W, 2)`` counts -> ``float32 (B, 2, H, W)``, in [0, 1] unless ``counts``."""
        x = events.permute(0, 3, 1, 2).to(self.rgb_gain.dtype)  # (B, 2, H, W)
        if self.event_transform == "counts":
            return x
        x = torch.clamp(x, max=self.event_clip_count)
        if self.event_transform == "log1p":
            x = torch.log1p(x)
        return x * self._event_norm

    def _require_scale(self) -> None:
        if not self.has_action_scale:
            msg = "the model's action_scale is not set (it is measured on the training split)"
            raise PolicyError(msg)

    def normalise_action(self, action: torch.Tensor) -> torch.Tensor:
        """Physical ``(B, 2)`` ``[v, omega]`` -> normalised ``(B, 2)`` (clamped to [-1, 1])."""
        self._require_scale()
        return torch.clamp(action / self.action_scale, -1.0, 1.0)

    def unnormalise_action(self, normalised: torch.Tensor) -> torch.Tensor:
        """Normalised ``(B, 2)`` (the tanh output) -> physical ``(B, 2)`` ``[v m/s, omega rad/s]``."""
        self._require_scale()
        return normalised * self.action_scale
