"""Stage `train`: DDPM training of the payload-conditioned U-Net for one payload encoding.

The network predicts the noise (`prediction: epsilon`, the paper's) or the clean trajectory x0
(`sample`) from the noised trajectory, with diffusers' DDPMScheduler adding the noise; AdamW, cosine
schedule with warm-up, EMA weights (diffusers' EMAModel). The checkpoint holds the EMA weights, the
model config, the normalization and the training record; loss curves go to a CSV that DVC plots.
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

from pipeline.core.tasks import write_atomic
from pipeline.diffusion.checkpoint import save_checkpoint
from pipeline.diffusion.data import TrajectoryDataset, load_arrays
from pipeline.diffusion.encodings import ENCODINGS, base_encoding, cond_dim, normalize, training_encoding
from pipeline.diffusion.model import PREDICTIONS, ConditionalUnet1D, DiffusionConfig, count_parameters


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
    threads: int = 1  # one intra-op thread: oversubscribed OpenMP threads slow training by 10x or more here

    def __post_init__(self):
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"train: prediction must be one of {PREDICTIONS}, got {self.prediction!r}")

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
    enc = torch.from_numpy(normalize(training_encoding(encoding, labels.numpy(), rng)).astype(np.float32))
    return torch.cat([enc, ends], dim=-1) if endpoint_cond else enc


def train(encoding: str, dataset_dir: Path, out: Path, cfg: TrainConfig, loss_csv: Path | None = None,
          progress: bool = True) -> dict:
    from diffusers import DDPMScheduler
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel
    from tqdm import tqdm

    encoding = base_encoding(encoding)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    arrays = load_arrays(dataset_dir)
    n = len(arrays["t"])
    val_idx, train_idx = split_rows(rng, n, cfg.val_fraction)
    if cfg.obstacle_cond and not cfg.endpoint_cond:
        raise ValueError("params train: obstacle_cond needs endpoint_cond")
    full = TrajectoryDataset(arrays, obstacle_cond=cfg.obstacle_cond)
    model_cfg = DiffusionConfig(horizon=full.x.shape[1], channels=full.x.shape[2], encoding=encoding,
                                payload_dim=cond_dim(encoding), endpoint_cond=cfg.endpoint_cond,
                                obstacle_cond=cfg.obstacle_cond,
                                down_dims=cfg.down_dims, blocks=cfg.blocks, film=cfg.film, top_skip=cfg.top_skip,
                                prediction=cfg.prediction)
    model = ConditionalUnet1D(model_cfg)
    scheduler = DDPMScheduler(num_train_timesteps=model_cfg.num_train_timesteps, beta_schedule=model_cfg.beta_schedule,
                              prediction_type=model_cfg.prediction, clip_sample=True)
    target_noise = cfg.prediction == "epsilon"
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    lr_sched = get_cosine_schedule_with_warmup(opt, cfg.warmup_steps, cfg.steps)
    ema = EMAModel(model.parameters(), decay=cfg.ema_max_decay, use_ema_warmup=True, power=0.75)

    x_all, ends_all, label_all = full.x, full.ends, full.label
    xv, ev, lv = x_all[val_idx], ends_all[val_idx], label_all[val_idx]
    val_rng = np.random.default_rng(cfg.seed + 1)
    val_cond = make_cond(encoding, lv, ev, val_rng, cfg.endpoint_cond)
    val_noise = torch.randn(xv.shape, generator=torch.Generator().manual_seed(cfg.seed + 2))
    val_t = torch.randint(0, model_cfg.num_train_timesteps, (len(xv),), generator=torch.Generator().manual_seed(cfg.seed + 3))

    def val_loss() -> float:
        model.eval()
        with torch.no_grad():
            pred = model(scheduler.add_noise(xv, val_noise, val_t), val_t, val_cond)
            loss = torch.nn.functional.mse_loss(pred, val_noise if target_noise else xv).item()
        model.train()
        return loss

    log, t0 = [], time.perf_counter()
    gen = torch.Generator().manual_seed(cfg.seed)
    bar = tqdm(range(1, cfg.steps + 1), desc=f"train {encoding}", unit="step", disable=not progress)
    running, window = None, []
    for step in bar:
        idx = torch.from_numpy(rng.choice(train_idx, size=cfg.batch_size))
        x0, ends, labels = x_all[idx], ends_all[idx], label_all[idx]
        cond = make_cond(encoding, labels, ends, rng, cfg.endpoint_cond)
        noise = torch.randn(x0.shape, generator=gen)
        timesteps = torch.randint(0, model_cfg.num_train_timesteps, (cfg.batch_size,), generator=gen)
        pred = model(scheduler.add_noise(x0, noise, timesteps), timesteps, cond)
        loss = torch.nn.functional.mse_loss(pred, noise if target_noise else x0)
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
            bar.set_postfix(loss=f"{running:.4f}", val=f"{log[-1]['val_loss']:.4f}")
    bar.close()
    wall = time.perf_counter() - t0
    ema.copy_to(model.parameters())
    record = {"encoding": encoding, "dataset": str(dataset_dir), "train_rows": len(train_idx), "val_rows": len(val_idx),
              "steps": cfg.steps, "batch_size": cfg.batch_size, "epochs": round(cfg.steps * cfg.batch_size / len(train_idx), 2),
              "wall_s": round(wall, 1), "params": count_parameters(model), "final_loss": log[-1]["loss"],
              "final_val_loss_ema": round(val_loss(), 6), "train_config": {k: (list(v) if isinstance(v, tuple) else v)
                                                                           for k, v in asdict(cfg).items()}}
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
    p.add_argument("--out", required=True)
    p.add_argument("--loss-csv")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args) -> int:
    from pipeline.params import load_params, section

    raw = dict(section(load_params(args.params), args.section, args.params))
    if args.steps is not None:
        raw["steps"] = args.steps
    cfg = TrainConfig.from_dict(raw)
    rec = train(args.encoding, Path(args.data), Path(args.out), cfg, Path(args.loss_csv) if args.loss_csv else None)
    print(json.dumps({k: rec[k] for k in ("encoding", "train_rows", "epochs", "wall_s", "params", "final_val_loss_ema")}))
    return 0
