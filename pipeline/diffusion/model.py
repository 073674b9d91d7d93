"""Chi et al. (2023) style conditional 1D temporal U-Net with FiLM global conditioning.

Global conditioning = [diffusion-step embedding, payload encoding, start, goal, (boxes)] (the paper
uses the first two; start and goal are also inpainted; the boxes with `obstacle_cond`). Each residual block applies FiLM (per-channel scale
and bias) from it, or a bias only with `film=False` (additive conditioning).

Chi et al.'s up path joins the skips of every level but the first: the full-resolution features only
reach the output through the stride-2 bottleneck. At this project's small widths (32 channels at full
resolution for 22 predicted ones) the noise-predicting network stays worse than the trivial guess
eps = x_t from t = 30 on (`benchmarks/sample_quality.py`). `top_skip` joins the first skip too (one
more residual block at full resolution), and `prediction = "sample"` has the network predict the
clean trajectory, which is smooth, instead of the noise.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass
class DiffusionConfig:
    horizon: int = 64
    channels: int = 22  # q (7), dq/dtau (7), d2q/dtau2 (7), log duration (1)
    encoding: str = "one-hot"
    payload_dim: int = 19
    endpoint_cond: bool = True  # start and goal in the global conditioning
    obstacle_cond: bool = False  # the boxes of the scene too (encodings.scene_features), after start and goal
    down_dims: tuple[int, ...] = (64, 128, 256)
    blocks: int = 2  # residual blocks per level and in the middle (Chi et al.: 2); at batch 1 on a CPU the
    # pass costs per layer more than per channel
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    film: bool = True
    top_skip: bool = False  # also join the full-resolution skip in the up path (see ConditionalUnet1D)
    prediction: str = "epsilon"  # what the network predicts: "epsilon" (the noise) or "sample" (the clean x0);
    # the defaults here are those of checkpoints written before either field existed
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "DiffusionConfig":
        d = dict(d)
        d["down_dims"] = tuple(d["down_dims"])
        return cls(**d)

    @property
    def global_cond_dim(self) -> int:
        from pipeline.diffusion.encodings import BOX_FEATURES, SCENE_SLOTS

        return (self.step_embed_dim + self.payload_dim + (14 if self.endpoint_cond else 0)
                + (SCENE_SLOTS * BOX_FEATURES if self.obstacle_cond else 0))


PREDICTIONS = ("sample", "epsilon")


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=x.device) * -(math.log(10000) / (half - 1)))
        emb = x.float()[:, None] * freq[None, :]
        return torch.cat([emb.sin(), emb.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
                                   nn.GroupNorm(groups, c_out), nn.Mish())

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, film: bool):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, kernel, groups), Conv1dBlock(c_out, c_out, kernel, groups)])
        self.film, self.c_out = film, c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, c_out * (2 if film else 1)))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        emb = self.cond_encoder(cond).unsqueeze(-1)
        if self.film:
            scale, bias = emb[:, : self.c_out], emb[:, self.c_out:]
            out = scale * out + bias
        else:
            out = out + emb
        out = self.blocks[1](out)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.cfg = cfg
        dims = [cfg.channels, *cfg.down_dims]
        cd, k, g, film = cfg.global_cond_dim, cfg.kernel_size, cfg.n_groups, cfg.film
        e = cfg.step_embed_dim
        self.step_encoder = nn.Sequential(SinusoidalPosEmb(e), nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e))
        pairs = list(zip(dims[:-1], dims[1:]))
        nb = cfg.blocks
        if nb < 1:
            raise ValueError(f"blocks must be at least 1, got {nb}")
        self.down = nn.ModuleList()  # per level: its residual blocks, then the downsampling
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                ConditionalResidualBlock1D(a, b, cd, k, g, film),
                *(ConditionalResidualBlock1D(b, b, cd, k, g, film) for _ in range(nb - 1)),
                nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity()]))
        mid = dims[-1]
        self.mid = nn.ModuleList([ConditionalResidualBlock1D(mid, mid, cd, k, g, film) for _ in range(nb)])
        self.up = nn.ModuleList()
        for i, (a, b) in enumerate(reversed(pairs[1:])):
            self.up.append(nn.ModuleList([
                ConditionalResidualBlock1D(b * 2, a, cd, k, g, film),
                *(ConditionalResidualBlock1D(a, a, cd, k, g, film) for _ in range(nb - 1)),
                nn.ConvTranspose1d(a, a, 4, 2, 1)]))
        top = cfg.down_dims[0]
        self.top = ConditionalResidualBlock1D(2 * top, top, cd, k, g, film) if cfg.top_skip else None
        self.final = nn.Sequential(Conv1dBlock(cfg.down_dims[0], cfg.down_dims[0], k, g),
                                   nn.Conv1d(cfg.down_dims[0], cfg.channels, 1))

    def forward(self, x: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x: (B, horizon, channels); timestep: (B,) or scalar; cond: (B, payload_dim [+14])."""
        x = x.transpose(1, 2)
        if timestep.ndim == 0:
            timestep = timestep.expand(x.shape[0])
        g = torch.cat([self.step_encoder(timestep), cond], dim=-1)
        skips = []
        for *blocks, downsample in self.down:
            for block in blocks:
                x = block(x, g)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, g)
        for *blocks, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            for block in blocks:
                x = block(x, g)
            x = upsample(x)
        if self.top is not None:
            x = self.top(torch.cat([x, skips.pop()], dim=1), g)
        return self.final(x).transpose(1, 2)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
