"""ACT: action chunking with transformers (Zhao et al. 2023), as a conditional VAE.

The layout follows the reference design (tonyzhaozh/act, LeRobot's `modeling_act.py`; notes in
../shared/notes/act-lerobot.md §1):

    CVAE encoder (training only)  [CLS, pose, a_1..a_k] + sinusoidal positions -> transformer -> (mu, log var)
    encoder                       [z, pose, wrench, image tokens] -> transformer
    decoder                       k learned queries attend to the encoder memory -> Linear -> k actions
    loss                          masked L1(actions) + kl_weight * KL(N(mu, var) || N(0, I))

At inference z = 0 and the CVAE encoder is skipped. Differences from the reference, on purpose:
- the image backbone is a small CNN written here (no pretrained ResNet-18 is reachable offline, and
  a 2-core CPU has to train it in minutes); it ends in stride-16 feature maps, one token per cell;
- the wrench is its own encoder token beside the pose (LeRobot would fold it into
  `observation.state` or `environment_state`; notes §1.2);
- the sizes are small (d_model 128, 4 + 1 layers) so that one chunk takes a few ms on this CPU; the
  decoder has 1 layer, as LeRobot builds it to match what the original actually used (notes §1.1).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class ActConfig:
    pose_dim: int = 6  # translation + rotation vector
    wrench_dim: int = 6
    action_dim: int = 6
    image_size: tuple[int, int] = (96, 128)  # (H, W) the policy sees
    chunk_size: int = 50
    d_model: int = 128
    n_heads: int = 8
    dim_feedforward: int = 512
    n_encoder_layers: int = 4
    n_decoder_layers: int = 1
    n_vae_encoder_layers: int = 4
    latent_dim: int = 32
    dropout: float = 0.1
    kl_weight: float = 10.0
    cnn_channels: tuple[int, ...] = (32, 64, 96, 128)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> ActConfig:
        d = dict(d)
        d["image_size"] = tuple(d["image_size"])
        d["cnn_channels"] = tuple(d["cnn_channels"])
        return ActConfig(**d)


class SmallCnn(nn.Module):
    """Four stride-2 conv blocks (3x3, GroupNorm, ReLU): (B, 3, H, W) -> (B, C, H/16, W/16).
    GroupNorm rather than BatchNorm: batches are small and inference is one image at a time."""

    def __init__(self, channels: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(8, c), nn.ReLU(inplace=True)]
            layers += [nn.Conv2d(c, c, 3, padding=1), nn.GroupNorm(8, c), nn.ReLU(inplace=True)]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.out_channels = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def sinusoid_1d(n: int, dim: int) -> torch.Tensor:
    """(n, dim) fixed sinusoidal positions (the CVAE encoder's, as in the reference)."""
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(n, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe


def sinusoid_2d(h: int, w: int, dim: int) -> torch.Tensor:
    """(h*w, dim) 2-D sine positions for the image tokens: half the channels for y, half for x."""
    half = dim // 2
    ys = sinusoid_1d(h, half)[:, None, :].expand(h, w, half)
    xs = sinusoid_1d(w, half)[None, :, :].expand(h, w, half)
    return torch.cat([ys, xs], dim=-1).reshape(h * w, dim)


class Act(nn.Module):
    def __init__(self, config: ActConfig) -> None:
        super().__init__()
        self.config = c = config
        d = c.d_model

        def encoder(layers: int) -> nn.TransformerEncoder:
            layer = nn.TransformerEncoderLayer(d, c.n_heads, c.dim_feedforward, c.dropout, batch_first=True)
            return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

        # CVAE encoder: [CLS, pose, actions...] -> latent distribution.
        self.vae_cls = nn.Embedding(1, d)
        self.vae_pose_proj = nn.Linear(c.pose_dim, d)
        self.vae_action_proj = nn.Linear(c.action_dim, d)
        self.vae_encoder = encoder(c.n_vae_encoder_layers)
        self.latent_proj = nn.Linear(d, 2 * c.latent_dim)
        self.register_buffer("vae_pos", sinusoid_1d(c.chunk_size + 2, d), persistent=False)

        # Observation encoder.
        self.backbone = SmallCnn(c.cnn_channels)
        self.image_proj = nn.Conv2d(self.backbone.out_channels, d, 1)
        fh, fw = c.image_size[0] // 16, c.image_size[1] // 16
        self.register_buffer("image_pos", sinusoid_2d(fh, fw, d), persistent=False)
        self.latent_in = nn.Linear(c.latent_dim, d)
        self.pose_in = nn.Linear(c.pose_dim, d)
        self.wrench_in = nn.Linear(c.wrench_dim, d)
        self.token_pos = nn.Embedding(3, d)  # learned positions of the z, pose and wrench tokens
        self.encoder = encoder(c.n_encoder_layers)

        # Decoder: chunk_size queries.
        self.query_pos = nn.Embedding(c.chunk_size, d)
        dec_layer = nn.TransformerDecoderLayer(d, c.n_heads, c.dim_feedforward, c.dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(dec_layer, c.n_decoder_layers, norm=nn.LayerNorm(d))
        self.action_head = nn.Linear(d, c.action_dim)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        for name, p in self.named_parameters():
            if p.dim() > 1 and "backbone" not in name:
                nn.init.xavier_uniform_(p)

    def encode_latent(self, pose: torch.Tensor, actions: torch.Tensor, pad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar) of z from the observed pose and the target chunk (pad: True = past the end)."""
        b = pose.shape[0]
        tokens = torch.cat(
            [self.vae_cls.weight[None].expand(b, -1, -1), self.vae_pose_proj(pose)[:, None], self.vae_action_proj(actions)], dim=1
        )
        tokens = tokens + self.vae_pos[None]
        key_pad = torch.cat([torch.zeros(b, 2, dtype=torch.bool, device=pad.device), pad], dim=1)
        out = self.vae_encoder(tokens, src_key_padding_mask=key_pad)
        mu, logvar = self.latent_proj(out[:, 0]).chunk(2, dim=-1)
        return mu, logvar

    def forward(
        self,
        image: torch.Tensor,
        pose: torch.Tensor,
        wrench: torch.Tensor,
        actions: torch.Tensor | None = None,
        pad: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """image (B, 3, H, W) float in [0, 1] normalised; pose, wrench (B, 6) normalised; actions
        (B, k, 6) normalised targets (training). Returns (predicted chunk (B, k, 6), mu, logvar)."""
        b = pose.shape[0]
        if actions is not None:
            if pad is None:
                pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
            mu, logvar = self.encode_latent(pose, actions, pad)
            z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        else:
            mu = logvar = None
            z = torch.zeros(b, self.config.latent_dim, device=pose.device)
        feat = self.image_proj(self.backbone(image))  # (B, d, h, w)
        img_tokens = feat.flatten(2).transpose(1, 2) + self.image_pos[None]
        state = torch.stack([self.latent_in(z), self.pose_in(pose), self.wrench_in(wrench)], dim=1) + self.token_pos.weight[None]
        memory = self.encoder(torch.cat([state, img_tokens], dim=1))
        queries = self.query_pos.weight[None].expand(b, -1, -1)
        out = self.decoder(torch.zeros_like(queries) + queries, memory)
        return self.action_head(out), mu, logvar


def act_loss(
    pred: torch.Tensor, target: torch.Tensor, pad: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor, kl_weight: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """L1 over the valid (unpadded) chunk entries, as LeRobot averages it, plus the weighted KL."""
    valid = (~pad).unsqueeze(-1).float()
    l1 = (F.l1_loss(pred, target, reduction="none") * valid).sum() / (valid.sum() * pred.shape[-1]).clamp(min=1.0)
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
    loss = l1 + kl_weight * kl
    return loss, {"loss": loss.item(), "l1": l1.item(), "kl": kl.item()}


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
