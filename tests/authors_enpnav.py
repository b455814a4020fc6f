"""The authors' released network ``ENPNav``, re-created for the tests from its published facts.

Written for eNavi's test suite only (never imported by the library) from what the authors' model
file is known to contain: the module names, parameter shapes, dropouts, freezing and the forward
pass. It is built here independently of :mod:`enavi_policy.model.modeling`, so that a test comparing
the two would notice where eNavi's network drifts from theirs. Random initialisation only (no
weight downloads); the facts:

- both encoders always: ``features`` of torchvision's MobileNetV3-Small, ``pool`` (global average
  pool), ``proj`` = Linear(576, 128); the event encoder's first convolution takes 2 channels, has
  no bias and starts from the mean of the 3-channel filters, repeated;
- the RGB encoder hard-frozen (every parameter, ``proj`` included) and its BatchNorm put in eval
  mode once, at construction; ``model.train()`` later sets it back to training mode;
- ``pos`` (1, 2, 128); one transformer block ``encoder1`` (``msa_block``: LayerNorm, 4-head
  attention with dropout 0.1, batch first; ``mlp_block``: LayerNorm, Linear 128->256, GELU,
  Dropout 0.1, Linear 256->128, Dropout 0.1; each residual); mean over tokens; ``norm``; the head
  ``policyhead.net`` = LayerNorm, Linear 128->32, GELU, Dropout 0.1, Linear 32->2; tanh;
- called as ``model(rgb_img=...)``, ``model(evt_img=...)`` or with both; tokens RGB first, and
  ``T`` tokens take ``pos[:, :T]``.
"""

from __future__ import annotations

import torch
import torchvision
from torch import nn

WIDTH = 128


class Encoder(nn.Module):
    """MobileNetV3-Small features, global pool, Linear(576, 128)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.features = torchvision.models.mobilenet_v3_small(weights=None).features
        if channels != 3:
            rgb_conv = self.features[0][0]
            conv = nn.Conv2d(channels, 16, kernel_size=3, stride=2, padding=1, bias=False)
            with torch.no_grad():
                averaged = rgb_conv.weight.mean(dim=1, keepdim=True)  # (16, 1, 3, 3)
                conv.weight.copy_(averaged.expand(-1, channels, -1, -1))
            self.features[0][0] = conv
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.proj = nn.Linear(576, WIDTH)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.proj(self.pool(self.features(image)).flatten(1))


class SelfAttention(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.layer_norm = nn.LayerNorm(WIDTH)
        self.multihead_attn = nn.MultiheadAttention(WIDTH, 4, dropout=0.1, batch_first=True)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        normed = self.layer_norm(tokens)
        return self.multihead_attn(normed, normed, normed, need_weights=False)[0]


class FeedForward(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.layer_norm = nn.LayerNorm(WIDTH)
        self.mlp = nn.Sequential(
            nn.Linear(WIDTH, 256), nn.GELU(), nn.Dropout(0.1), nn.Linear(256, WIDTH), nn.Dropout(0.1)
        )

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.layer_norm(tokens))


class Block(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.msa_block = SelfAttention()
        self.mlp_block = FeedForward()

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        tokens = tokens + self.msa_block(tokens)
        return tokens + self.mlp_block(tokens)


class Head(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(WIDTH), nn.Linear(WIDTH, 32), nn.GELU(), nn.Dropout(0.1), nn.Linear(32, 2)
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)


class ENPNav(nn.Module):
    """The authors' network, all three modes in one class."""

    def __init__(self) -> None:
        super().__init__()
        self.rgb_encoder = Encoder(3)
        self.evt_encoder = Encoder(2)
        for parameter in self.rgb_encoder.parameters():
            parameter.requires_grad = False
        for module in self.rgb_encoder.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.eval()
        self.pos = nn.Parameter(0.02 * torch.randn(1, 2, WIDTH))
        self.encoder1 = Block()
        self.norm = nn.LayerNorm(WIDTH)
        self.policyhead = Head()

    def forward(
        self, rgb_img: torch.Tensor | None = None, evt_img: torch.Tensor | None = None
    ) -> torch.Tensor:
        tokens = []
        if rgb_img is not None:
            tokens.append(self.rgb_encoder(rgb_img))
        if evt_img is not None:
            tokens.append(self.evt_encoder(evt_img))
        x = torch.stack(tokens, dim=1)
        x = x + self.pos[:, : x.shape[1]]
        x = self.encoder1(x)
        x = self.norm(x.mean(dim=1))
        return torch.tanh(self.policyhead(x))
