"""Stage `train`: DDPM training of the payload-conditioned U-Net for one payload encoding.

The network predicts the noise (`prediction: epsilon`, the paper's) or the clean trajectory x0
(`sample`) from the noised trajectory, with diffusers' DDPMScheduler adding the noise; AdamW, cosine
schedule with warm-up, EMA weights (diffusers' EMAModel). The checkpoint holds the EMA weights, the
model config, the normalization and the training record; loss curves go to a CSV that DVC plots.
Each batch's conditioning comes from `conditioning.build_conditioning`, the planner's own builder
(with `scene_encoder: set`, the set encoder trains with the U-Net). `device` picks CPU or CUDA; the
random draws (rows, noise, timesteps, payload codes) are made on the CPU either way, and the checkpoint
is written from CPU tensors.

With `collision_weight > 0` a collision term joins the denoising loss: how deep the sphere model of the
arm (`pipeline.core.spheres`) goes into each row's own boxes along the clean trajectory the network
predicts (`predicted_x0`, `box_set_penetration`), weighted by alpha_bar of the row's timestep. The
denoising loss alone barely rewards reading the scene (a trajectory is mostly decided by its start and
goal: the set encoder's validation loss is within 1% of a scene-blind network's); the term's gradient
reaches the set encoder through what the boxes change in the predicted path. The data's own paths are
free under the exact meshes, so the term is close to 0 on them (the spheres are conservative), and it
grows where a prediction cuts through a shelf board or a cage wall.
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.core.spheres import TorchPanda
from pipeline.core.tasks import write_atomic
from pipeline.diffusion.checkpoint import save_checkpoint
from pipeline.diffusion.conditioning import SCENE_ENCODERS, build_conditioning, network_conditioning
from pipeline.diffusion.data import TrajectoryDataset, load_arrays
from pipeline.diffusion.encodings import ENCODINGS, base_encoding, cond_dim, normalize, training_encoding
from pipeline.diffusion.model import PREDICTIONS, ConditionalUnet1D, DiffusionConfig, count_parameters


DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """The torch device of TrainConfig.device: "auto" is CUDA when torch sees a GPU, else the CPU."""
    if name not in DEVICES:
        raise ValueError(f"train: device must be one of {DEVICES}, got {name!r}")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("train: device 'cuda' requested, but torch sees no CUDA GPU (use --device cpu or auto)")
    return torch.device(name)


@dataclass
class TrainConfig:
    steps: int = 3000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-6
    warmup_steps: int = 200
    ema_max_decay: float = 0.999
    seed: int = 0
    val_fraction: float = 0.05
    log_every: int = 50
    down_dims: tuple[int, ...] = (48, 96, 192)
    blocks: int = 2  # residual blocks per U-Net level (DiffusionConfig.blocks)
    film: bool = True
    top_skip: bool = False  # DiffusionConfig.top_skip
    prediction: str = "epsilon"  # DiffusionConfig.prediction: "epsilon" (the noise, the paper's) or "sample" (x0)
    endpoint_cond: bool = True
    obstacle_cond: bool = False  # condition on the scene's boxes as well (needs endpoint_cond)
    scene_encoder: str = "none"  # DiffusionConfig.scene_encoder: "set" = the whole box set through the set encoder
    scene_dim: int = 32  # DiffusionConfig.scene_dim (the scene embedding's width)
    scene_hidden: int = 64  # DiffusionConfig.scene_hidden (the per-box MLP's width)
    scene_zero_init: bool = False  # DiffusionConfig.scene_zero_init (the set encoder's output starts at zero)
    max_boxes: int | None = None  # boxes per row in the box sets (the nearest the base); None = all
    collision_weight: float = 0.0  # weight of the collision term (`box_set_penetration`): the sphere model's
    # squared penetration of the row's boxes along the predicted clean trajectory, times alpha_bar of the
    # row's timestep (0 = off: the denoising loss alone, the paper's)
    collision_rows: int = 32  # the first this many rows of each batch carry the term (the rows are random)
    collision_stride: int = 4  # every this-many-th state of their predicted trajectories is checked
    collision_margin_m: float = 0.0  # clearance the term asks of the spheres
    threads: int = 1  # one intra-op thread: oversubscribed OpenMP threads slow training by 10x or more here
    device: str = "cpu"  # "cpu", "cuda" or "auto" (CUDA when torch sees a GPU); the CPU by default, so that a
    # params section trains the same weights on any machine unless it (or `train --device`) asks otherwise

    def __post_init__(self):
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"train: prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.scene_encoder not in SCENE_ENCODERS:
            raise ValueError(f"train: scene_encoder must be one of {SCENE_ENCODERS}, got {self.scene_encoder!r}")
        if self.device not in DEVICES:
            raise ValueError(f"train: device must be one of {DEVICES}, got {self.device!r}")
        if self.max_boxes is not None and self.max_boxes < 0:
            raise ValueError(f"train: max_boxes must be non-negative or null, got {self.max_boxes!r}")
        if self.scene_dim < 1 or self.scene_hidden < 1:
            raise ValueError("train: scene_dim and scene_hidden must be positive")
        if self.collision_weight < 0 or self.collision_rows < 1 or self.collision_stride < 1 \
                or self.collision_margin_m < 0:
            raise ValueError("train: collision_weight and collision_margin_m must be >= 0, collision_rows and "
                             "collision_stride >= 1")

    @classmethod
    def from_dict(cls, raw: dict) -> "TrainConfig":
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"params train: unknown key(s) {unknown}; known: {sorted(known)}")
        raw = dict(raw)
        if "down_dims" in raw:
            raw["down_dims"] = tuple(raw["down_dims"])
        cfg = cls(**raw)
        if cfg.steps < 1 or cfg.batch_size < 1 or cfg.lr <= 0:
            raise ValueError("params train: steps, batch_size and lr must be positive")
        return cfg


def split_rows(rng: np.random.Generator, n: int, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(validation rows, training rows) of n: a permutation by `rng`, its first fraction held out."""
    perm = rng.permutation(n)
    n_val = max(1, int(n * val_fraction))
    return perm[:n_val], perm[n_val:]


def make_cond(encoding: str, labels: torch.Tensor, ends: torch.Tensor, rng: np.random.Generator,
              endpoint_cond: bool) -> torch.Tensor:
    """The conditioning of a network without a set encoder from precomputed ends (TrajectoryDataset.ends)."""
    enc = torch.from_numpy(normalize(training_encoding(encoding, labels.numpy(), rng)).astype(np.float32))
    return torch.cat([enc, ends], dim=-1) if endpoint_cond else enc


def batch_conditioning(model: ConditionalUnet1D, data: TrajectoryDataset, rows: np.ndarray, labels: np.ndarray,
                       rng: np.random.Generator) -> torch.Tensor:
    """The cond of `rows` (on the model's device): payload codes drawn for their labels (p ~ U(0, m_i),
    `encodings.training_encoding`), then `build_conditioning` and `network_conditioning`, as in planning."""
    code = normalize(training_encoding(model.cfg.encoding, labels, rng)).astype(np.float32)
    return network_conditioning(model, *build_conditioning(model.cfg, data.normalizer, code, data.start[rows],
                                                           data.goal[rows], data.scene_rows[rows]))


def predicted_x0(pred: torch.Tensor, x_t: torch.Tensor, alpha_bar: torch.Tensor, prediction: str) -> torch.Tensor:
    """The clean trajectory that a network's output stands for (normalized, clipped to [-1, 1] as the
    sampler clips it): the output itself for `prediction = "sample"`, else (x_t - sqrt(1 - a) eps) / sqrt(a)
    with a = alpha_bar (B,) of each row's timestep."""
    if prediction == "sample":
        return pred.clamp(-1.0, 1.0)
    a = alpha_bar.view(-1, 1, 1)
    return ((x_t - (1.0 - a).sqrt() * pred) / a.sqrt()).clamp(-1.0, 1.0)


def box_set_penetration(panda_t: TorchPanda, q: torch.Tensor, box_set: torch.Tensor, box_mask: torch.Tensor,
                        margin_m: float = 0.0) -> torch.Tensor:
    """Sum over states, spheres and boxes of relu(radius + margin - signed distance)^2 per row: q (B, N, 7)
    in radians, box_set (B, M, 12) and box_mask (B, M) as `conditioning.SceneRows` holds them -> (B,),
    in m^2. Masked boxes add 0; a row without boxes costs 0."""
    if box_set.shape[1] == 0:
        return q.new_zeros(q.shape[0])
    pts = panda_t.spheres(q)  # (B, N, S, 3)
    center, half = box_set[..., 0:3], box_set[..., 3:6]
    a0, a1 = box_set[..., 6:9], box_set[..., 9:12]
    axes = torch.stack([a0, a1, torch.linalg.cross(a0, a1, dim=-1)], dim=-2)  # (B, M, 3 axes, xyz)
    rel = pts.unsqueeze(-2) - center[:, None, None]  # (B, N, S, M, 3)
    local = torch.einsum("bnsmk,bmik->bnsmi", rel, axes)
    d = local.abs() - half[:, None, None]
    outside = (torch.clamp(d, min=0.0).square().sum(-1) + 1e-12).sqrt()
    inside = torch.clamp(d.amax(dim=-1), max=0.0)
    reach = panda_t.sphere_radius.to(q.dtype)[None, None, :, None] + margin_m
    pen = torch.relu(reach - outside - inside) * box_mask[:, None, None, :].to(q.dtype)
    return pen.square().sum(dim=(1, 2, 3))


def trajectory_penetration(panda_t: TorchPanda, x: torch.Tensor, normalizer, box_set: torch.Tensor,
                           box_mask: torch.Tensor, stride: int = 1, margin_m: float = 0.0) -> torch.Tensor:
    """`box_set_penetration` (B,) of normalized trajectories x (B, N, C) (`data.to_channels` channels
    under `normalizer`'s map), every `stride`-th state, their positions unnormalized to radians."""
    lo = torch.tensor(normalizer.lo[:7], dtype=x.dtype)
    span = torch.tensor(normalizer.hi[:7] - normalizer.lo[:7], dtype=x.dtype)
    q = (x[:, ::stride, :7] + 1.0) * 0.5 * span + lo
    return box_set_penetration(panda_t, q, box_set, box_mask, margin_m)


def _config_record(cfg: TrainConfig) -> dict:
    """The training settings a checkpoint records; the collision term's only when it is on, so that a
    network trained without it records what it did before the term existed."""
    record = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    if cfg.collision_weight == 0:
        record = {k: v for k, v in record.items() if not k.startswith("collision_")}
    return record


def _collision_term(cfg: TrainConfig, model_cfg: DiffusionConfig, data: TrajectoryDataset, scheduler,
                    device: torch.device):
    """The batch's collision term as a function of (pred, x_t, timesteps, rows): the penetration
    (`trajectory_penetration`, every `collision_stride`-th state) of the first `collision_rows` rows'
    predicted clean trajectories into their own scenes' boxes, each row's weighted by alpha_bar of its
    timestep, averaged over the rows."""
    panda_t = TorchPanda(torch.float32)  # on the CPU: the few rows' term is small; autograd crosses devices
    alpha_bar = scheduler.alphas_cumprod.to(dtype=torch.float32)
    k = cfg.collision_rows

    def term(pred: torch.Tensor, x_t: torch.Tensor, timesteps: torch.Tensor, rows: np.ndarray) -> torch.Tensor:
        a = alpha_bar[timesteps[:k].cpu()]
        x0 = predicted_x0(pred[:k].cpu(), x_t[:k].cpu(), a, model_cfg.prediction)
        boxes = torch.from_numpy(data.scene_rows.box_set[rows[:k]])
        mask = torch.from_numpy(data.scene_rows.box_mask[rows[:k]])
        penetration = trajectory_penetration(panda_t, x0, data.normalizer, boxes, mask, cfg.collision_stride,
                                             cfg.collision_margin_m)
        return (a * penetration).mean().to(device)

    return term


def train(encoding: str, dataset_dir: Path, out: Path, cfg: TrainConfig, loss_csv: Path | None = None,
          progress: bool = True) -> dict:
    from diffusers import DDPMScheduler
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel
    from tqdm import tqdm

    encoding = base_encoding(encoding)
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    arrays = load_arrays(dataset_dir, max_boxes=cfg.max_boxes)
    n = len(arrays["t"])
    val_idx, train_idx = split_rows(rng, n, cfg.val_fraction)
    if cfg.obstacle_cond and not cfg.endpoint_cond:
        raise ValueError("params train: obstacle_cond needs endpoint_cond")
    full = TrajectoryDataset(arrays, obstacle_cond=cfg.obstacle_cond)
    model_cfg = DiffusionConfig(horizon=full.x.shape[1], channels=full.x.shape[2], encoding=encoding,
                                payload_dim=cond_dim(encoding), endpoint_cond=cfg.endpoint_cond,
                                obstacle_cond=cfg.obstacle_cond, scene_encoder=cfg.scene_encoder,
                                scene_dim=cfg.scene_dim, scene_hidden=cfg.scene_hidden,
                                scene_zero_init=cfg.scene_zero_init,
                                down_dims=cfg.down_dims, blocks=cfg.blocks, film=cfg.film, top_skip=cfg.top_skip,
                                prediction=cfg.prediction)
    model = ConditionalUnet1D(model_cfg).to(device)
    scheduler = DDPMScheduler(num_train_timesteps=model_cfg.num_train_timesteps, beta_schedule=model_cfg.beta_schedule,
                              prediction_type=model_cfg.prediction, clip_sample=True)
    target_noise = cfg.prediction == "epsilon"
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    lr_sched = get_cosine_schedule_with_warmup(opt, cfg.warmup_steps, cfg.steps)
    ema = EMAModel(model.parameters(), decay=cfg.ema_max_decay, use_ema_warmup=True, power=0.75)

    x_all, label_all = full.x.to(device), full.label.numpy()
    xv = x_all[torch.from_numpy(val_idx).to(device)]
    val_rng = np.random.default_rng(cfg.seed + 1)
    val_code = normalize(training_encoding(encoding, label_all[val_idx], val_rng)).astype(np.float32)
    val_inputs = build_conditioning(model_cfg, full.normalizer, val_code, full.start[val_idx], full.goal[val_idx],
                                    full.scene_rows[val_idx])
    val_noise = torch.randn(xv.shape, generator=torch.Generator().manual_seed(cfg.seed + 2)).to(device)
    val_t = torch.randint(0, model_cfg.num_train_timesteps, (len(xv),),
                          generator=torch.Generator().manual_seed(cfg.seed + 3)).to(device)

    def val_loss() -> float:
        model.eval()
        with torch.no_grad():
            val_cond = network_conditioning(model, *val_inputs)  # the set encoder's current weights
            pred = model(scheduler.add_noise(xv, val_noise, val_t), val_t, val_cond)
            loss = torch.nn.functional.mse_loss(pred, val_noise if target_noise else xv).item()
        model.train()
        return loss

    collision = _collision_term(cfg, model_cfg, full, scheduler, device) if cfg.collision_weight > 0 else None
    window_collision: list[float] = []
    log, t0 = [], time.perf_counter()
    gen = torch.Generator().manual_seed(cfg.seed)
    bar = tqdm(range(1, cfg.steps + 1), desc=f"train {encoding}", unit="step", disable=not progress)
    running, window = None, []
    for step in bar:
        rows = rng.choice(train_idx, size=cfg.batch_size)
        x0 = x_all[torch.from_numpy(rows).to(device)]
        cond = batch_conditioning(model, full, rows, label_all[rows], rng)
        noise = torch.randn(x0.shape, generator=gen).to(device)
        timesteps = torch.randint(0, model_cfg.num_train_timesteps, (cfg.batch_size,), generator=gen).to(device)
        x_t = scheduler.add_noise(x0, noise, timesteps)
        pred = model(x_t, timesteps, cond)
        loss = torch.nn.functional.mse_loss(pred, noise if target_noise else x0)
        if collision is not None:
            term = collision(pred, x_t, timesteps, rows)
            loss = loss + cfg.collision_weight * term
            window_collision.append(term.item())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        lr_sched.step()
        ema.step(model.parameters())
        window.append(loss.item())
        if step % cfg.log_every == 0 or step == cfg.steps:
            running, window = float(np.mean(window)), []
            log.append({"step": step, "loss": round(running, 6), "val_loss": round(val_loss(), 6),
                        "lr": opt.param_groups[0]["lr"], "seconds": round(time.perf_counter() - t0, 1)})
            if collision is not None:  # the term's mean over the window, before its weight (`loss` includes it)
                log[-1]["collision"] = round(float(np.mean(window_collision)), 6)
                window_collision = []
            bar.set_postfix(loss=f"{running:.4f}", val=f"{log[-1]['val_loss']:.4f}")
    bar.close()
    wall = time.perf_counter() - t0
    ema.copy_to(model.parameters())
    final_val = val_loss()
    model.cpu()
    record = {"encoding": encoding, "dataset": str(dataset_dir), "train_rows": len(train_idx), "val_rows": len(val_idx),
              "steps": cfg.steps, "batch_size": cfg.batch_size, "epochs": round(cfg.steps * cfg.batch_size / len(train_idx), 2),
              "wall_s": round(wall, 1), "device": device.type, "params": count_parameters(model), "final_loss": log[-1]["loss"],
              "final_val_loss_ema": round(final_val, 6), "train_config": _config_record(cfg)}
    save_checkpoint(out, model, model_cfg, full.normalizer, record)
    if loss_csv is not None:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(log[0]))
        writer.writeheader()
        writer.writerows(log)
        write_atomic(loss_csv, buf.getvalue().encode())
    return record


def register_cli(sub) -> None:
    p = sub.add_parser("train", help="train the diffusion model for one payload encoding")
    p.add_argument("--encoding", required=True, choices=list(ENCODINGS))
    p.add_argument("--data", default="datasets/panda-tabletop")
    p.add_argument("--params", default="params.yaml")
    p.add_argument("--section", default="train", help="params.yaml section with the TrainConfig (default: train)")
    p.add_argument("--steps", type=int, help="override the section's steps")
    p.add_argument("--device", choices=list(DEVICES), help="override the section's device (auto = CUDA when available)")
    p.add_argument("--out", required=True)
    p.add_argument("--loss-csv")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args) -> int:
    from pipeline.params import load_params, section

    raw = dict(section(load_params(args.params), args.section, args.params))
    if args.steps is not None:
        raw["steps"] = args.steps
    if args.device is not None:
        raw["device"] = args.device
    cfg = TrainConfig.from_dict(raw)
    rec = train(args.encoding, Path(args.data), Path(args.out), cfg, Path(args.loss_csv) if args.loss_csv else None)
    print(json.dumps({k: rec[k] for k in ("encoding", "train_rows", "epochs", "wall_s", "params", "final_val_loss_ema")}))
    return 0
