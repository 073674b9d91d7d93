"""Chi et al. (2023) style conditional 1D temporal U-Net with FiLM global conditioning.

Global conditioning = [diffusion-step embedding, payload encoding, start, goal, (boxes), (scene embedding)]
(the paper uses the first two; start and goal are also inpainted; the boxes with `obstacle_cond`, a fixed
four-slot encoding; the scene embedding with `scene_encoder = "set"`, below). Each residual block applies
FiLM (per-channel scale and bias) from it, or a bias only with `film=False` (additive conditioning).
The order and the builder of everything after the step embedding is `conditioning.py`'s.

The set encoder (`BoxSetEncoder`) reads the scene as a set of boxes, any number of them: one MLP with
shared weights per box (`conditioning.box_set_features` rows), masked max- and mean-pooling over the
boxes, and a linear head to `scene_dim` numbers. It is permutation-invariant (exactly for the max, up
to float rounding for the mean) and runs once per plan (`encode_scene`), outside the traced
`forward(x, t, cond)`, whose cond already holds its output.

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

import numpy as np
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
    scene_encoder: str = "none"  # "set": the scene's box set through BoxSetEncoder, last in the conditioning
    scene_dim: int = 32  # width of the set encoder's output (the scene embedding)
    scene_hidden: int = 64  # width of its per-box MLP
    scene_zero_init: bool = False  # start the set encoder's head at zero: the untrained network is scene-blind
    # (on data/mix, train_scene's settings: validation loss 0.390 / 0.0068 at step 1,750 for noise / x0
    # prediction, against 0.389 / 0.0059 at step 1,700 with the default initialization: no help)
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

    def __post_init__(self):
        from pipeline.diffusion.conditioning import SCENE_ENCODERS

        if self.scene_encoder not in SCENE_ENCODERS:
            raise ValueError(f"scene_encoder must be one of {SCENE_ENCODERS}, got {self.scene_encoder!r}")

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
                + (SCENE_SLOTS * BOX_FEATURES if self.obstacle_cond else 0)
                + (self.scene_dim if self.scene_encoder == "set" else 0))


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


class BoxSetEncoder(nn.Module):
    """(B, M, F) box features with a (B, M) mask -> (B, out) scene embedding: a shared per-box MLP,
    masked max- and mean-pooling, log(1 + box count), a linear head. Rows without boxes (M = 0, or all
    masked) pool to zeros."""

    def __init__(self, features: int, hidden: int, out: int):
        super().__init__()
        self.per_box = nn.Sequential(nn.Linear(features, hidden), nn.Mish(), nn.Linear(hidden, hidden), nn.Mish(),
                                     nn.Linear(hidden, hidden))
        self.head = nn.Sequential(nn.Mish(), nn.Linear(2 * hidden + 1, out))

    def forward(self, boxes: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, m, _ = boxes.shape
        hidden = self.head[1].in_features // 2
        if m == 0:
            pooled = boxes.new_zeros((b, 2 * hidden))
            count = boxes.new_zeros((b, 1))
        else:
            h = self.per_box(boxes)
            keep = mask.unsqueeze(-1)
            count = keep.sum(dim=1).to(h.dtype)
            mean = torch.where(keep, h, 0.0).sum(dim=1) / count.clamp(min=1.0)
            top = torch.where(keep, h, float("-inf")).amax(dim=1)
            top = torch.where(count > 0, top, 0.0)
            pooled = torch.cat([top, mean], dim=-1)
        return self.head(torch.cat([pooled, torch.log1p(count)], dim=-1))

    def embed_one(self, boxes: np.ndarray) -> np.ndarray:
        """`forward` for one scene's (M, F) box features, no padding, in float32 numpy: a plan's handful
        of tiny products costs a few microseconds each in numpy against several times that in torch.
        The weights are copied out once and again only after they change (torch's in-place version
        counters: training steps, load_state_dict, re-initialization)."""
        if getattr(self, "_numpy_params", None) is None:
            self._numpy_params = list(self.parameters())  # module traversal costs ~100 us under load: once
        versions = tuple(p._version for p in self._numpy_params)
        if getattr(self, "_numpy_versions", None) != versions:
            self._numpy_weights = [p.detach().cpu().numpy().astype(np.float32).T if p.ndim == 2 else
                                   p.detach().cpu().numpy().astype(np.float32) for p in self._numpy_params]
            self._numpy_versions = versions
        w1, b1, w2, b2, w3, b3, wh, bh = self._numpy_weights
        if len(boxes):
            h = _mish(_mish(boxes @ w1 + b1) @ w2 + b2) @ w3 + b3
            count = np.float32(len(boxes))
            pooled = np.concatenate([h.max(axis=0), h.sum(axis=0) / count, [np.log1p(count)]])
        else:
            pooled = np.zeros(wh.shape[0], dtype=np.float32)
        return (_mish(pooled) @ wh + bh).astype(np.float32, copy=False)


def _mish(x: np.ndarray) -> np.ndarray:
    """torch.nn.Mish in numpy: x tanh(softplus(x)) = x n / (n + 2) with n = e^x (e^x + 2), one exponential
    (numpy's logaddexp costs 30x as much at these sizes); above x = 20 the factor is 1 in float32."""
    e = np.exp(np.minimum(x, 20.0))
    n = e * (e + 2.0)
    return x * n / (n + 2.0)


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
        if cfg.scene_encoder == "set":  # created last: the U-Net's initial weights do not depend on it
            from pipeline.diffusion.conditioning import BOX_SET_FEATURES

            self.scene_encoder = BoxSetEncoder(BOX_SET_FEATURES, cfg.scene_hidden, cfg.scene_dim)
            if cfg.scene_zero_init:
                nn.init.zeros_(self.scene_encoder.head[1].weight)
                nn.init.zeros_(self.scene_encoder.head[1].bias)
        else:
            self.scene_encoder = None

    def encode_scene(self, box_set: torch.Tensor, box_mask: torch.Tensor) -> torch.Tensor:
        """(B, M, F) box sets and (B, M) masks (`conditioning.build_conditioning`) -> (B, scene_dim), the
        last part of forward's cond; once per task (`conditioning.planning_conditioning`)."""
        if self.scene_encoder is None:
            raise ValueError("this network has no set encoder (scene_encoder is 'none')")
        return self.scene_encoder(box_set, box_mask)

    def forward(self, x: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x: (B, horizon, channels); timestep: (B,) or scalar; cond: (B, global_cond_dim - step_embed_dim),
        built by `conditioning.py`."""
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
