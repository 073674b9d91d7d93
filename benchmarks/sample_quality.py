"""How well a checkpoint denoises, and how much of a sampled trajectory is the network's.

    python benchmarks/sample_quality.py [--checkpoints models/one-hot.pt ...] [--data data/train-12k]
                                        [--n 256] [--samples 64] [--out FILE]

For each checkpoint, on held-out rows of its training data (the training run's own 5% split):
- the epsilon-prediction MSE at timesteps 1, 10, 30, 60 and 99, beside the trivial predictor
  eps = x_t (nearly exact at t = 99, where x_t is almost pure noise), and the mean absolute error of
  the implied clean positions x0 (normalized; for a network that predicts x0, its own output);
- how rough the positions are: mean |q[i+1] - q[i]| over rows, in normalized units, for the data,
  for the network's raw samples (the first tries' 1 DDIM step from t = 30, and the batches'
  5 trailing steps), and for the same samples after the planner's projection and re-derivation;
- how far that projection moves the sampled positions (mean absolute change, rad).
Raw samples as rough as noise, which the projection then smooths, mean that the trajectory's
shape comes from the network only at low frequencies.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def held_out(record: dict, n_rows: int) -> np.ndarray:
    """Row indices of the training run's validation split (`pipeline.train.split_rows` with its seed)."""
    from pipeline.train import split_rows

    cfg = record.get("train_config", {})
    return split_rows(np.random.default_rng(cfg.get("seed", 0)), n_rows, cfg.get("val_fraction", 0.05))[0]


def roughness(q: np.ndarray) -> float:
    return float(np.abs(np.diff(q, axis=-2)).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoints", nargs="+", default=["models/one-hot.pt"])
    ap.add_argument("--data", default="data/train-12k")
    ap.add_argument("--n", type=int, default=256, help="held-out rows for the MSE")
    ap.add_argument("--samples", type=int, default=64, help="sampled trajectories per schedule")
    ap.add_argument("--out")
    args = ap.parse_args()

    from diffusers import DDPMScheduler

    from pipeline.core.tasks import Task
    from pipeline.diffusion.checkpoint import load_checkpoint
    from pipeline.diffusion.data import TrajectoryDataset, load_arrays
    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig
    from pipeline.train import make_cond

    torch.set_num_threads(1)
    arrays = load_arrays(args.data, verify=False)
    report = {"data": args.data, "checkpoints": []}
    for path in args.checkpoints:
        model, mcfg, norm, record = load_checkpoint(path)
        ds = TrajectoryDataset(arrays, normalizer=norm, obstacle_cond=mcfg.obstacle_cond)
        val_rows = held_out(record, len(ds))
        rows = torch.from_numpy(val_rows[: args.n])
        x0, ends, labels = ds.x[rows], ds.ends[rows], ds.label[rows]
        cond = make_cond(mcfg.encoding, labels, ends, np.random.default_rng(0), mcfg.endpoint_cond)
        sched = DDPMScheduler(num_train_timesteps=mcfg.num_train_timesteps, beta_schedule=mcfg.beta_schedule,
                              prediction_type=mcfg.prediction, clip_sample=True)  # add_noise and alphas only
        gen = torch.Generator().manual_seed(0)
        mse = {}
        for t in (1, 10, 30, 60, 99):
            noise = torch.randn(x0.shape, generator=gen)
            ts = torch.full((len(x0),), t)
            xt = sched.add_noise(x0, noise, ts)
            with torch.no_grad():
                out = model(xt, ts, cond)
            a = sched.alphas_cumprod[t]
            if mcfg.prediction == "sample":  # the same two numbers for a network that predicts x0
                x0_hat, eps = out, (xt - a.sqrt() * out) / (1 - a).sqrt()
            else:
                eps, x0_hat = out, (xt - (1 - a).sqrt() * out) / a.sqrt()
            mse[t] = {"network": round(float(((eps - noise) ** 2).mean()), 4),
                      "eps_equals_x_t": round(float(((xt - noise) ** 2).mean()), 4),
                      "x0_error_q": round(float((x0_hat.clamp(-1, 1) - x0)[..., :7].abs().mean()), 4)}

        # raw samples for the held-out tasks' own start and goal, through the planner's sampler
        planner = DiffusionPlanner(checkpoint=path, encoding=record.get("encoding", mcfg.encoding),
                                   config=SamplerConfig(seed=0))
        planner.prepare()
        picks = val_rows[: args.samples]
        sampled = {"first tries (1 step from t=30)": True, "batches (5 trailing steps)": False}
        rough = {"data": round(roughness(ds.x[torch.from_numpy(picks)][..., :7].numpy()), 4)}
        moved = {}
        for name, first in sampled.items():
            raw_n, proj_n, shift = [], [], []
            for i in picks:
                task = Task(f"row-{i}", arrays["start"][i], arrays["goal"][i], float(arrays["label"][i]), [])
                raw = planner._denoise(task, 1, guide=False, role="first" if first else "batch")
                q, _, _ = _projected(planner, task, raw)
                raw_n.append(norm.normalize_q(raw[0, :, :7]))
                proj_n.append(norm.normalize_q(q[0]))
                shift.append(float(np.abs(q[0] - raw[0, :, :7]).mean()))
            rough[name] = {"raw": round(roughness(np.array(raw_n)), 4), "projected": round(roughness(np.array(proj_n)), 4)}
            moved[name] = round(float(np.mean(shift)), 3)
        entry = {"checkpoint": path, "params": record.get("params"), "steps": record.get("steps"),
                 "final_val_loss_ema": record.get("final_val_loss_ema"), "eps_mse": mse,
                 "roughness_normalized": rough, "projection_moves_q_rad": moved}
        report["checkpoints"].append(entry)
        print(json.dumps(entry))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


def _projected(planner, task, raw):
    """The planner's projection and re-derivation of one raw sample (the refiner's first stage, before
    its limit passes and repair)."""
    from pipeline.core.projection import project_profile, project_rederived

    cfg = planner.refiner.config
    project = project_rederived if cfg.rederive else project_profile
    return project(raw[..., :7], raw[..., 7:14], raw[..., 14:21], task.start, task.goal, cfg.profile_scales)


if __name__ == "__main__":
    main()
