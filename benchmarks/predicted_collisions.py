"""How far the clean trajectories that scene networks predict reach into their scenes' boxes, and how
much the networks read their scene at all: the training collision term
(`pipeline.train.box_set_penetration`, the arm's sphere model against each row's own boxes) of the
networks' x0, predicted from the dataset's validation rows noised to a few timesteps, beside the data's
own paths; and the same predictions made with another row's scene.

    python benchmarks/predicted_collisions.py [--data data/mix]
        [--checkpoints models/one-hot-scene-x0.pt models/collision/one-hot-scene-x0.pt ...]
        (default: the scene networks of data/mix, with and without the collision term; a network trained
        on other data may have trained on these rows)
        [--timesteps 5 30 60 90] [--stride 4] [--seed 0] [--out reports/predicted_collisions.json]

The rows are the validation rows that `supernominal train` holds out with seed 0 and the default
fraction (none of the networks trained on them); each network sees them normalized by its own
normalizer, with payload codes drawn for their labels as in training and one noise draw (`--seed`) per
timestep. Per network and timestep: the denoising loss, the mean term, the mean term times alpha_bar
(what training adds) and the share of rows whose predicted trajectory touches a box (term > 1e-6 m^2).

Scene use: the same noisy rows denoised with each row's scene replaced by another validation row's
(one fixed permutation, `--seed`), everything else (payload code, start, goal, noise) the row's own.
A network that reads its scene predicts worse with the wrong one: `shuffled_over_own` is the ratio of
the two denoising losses, over all rows and separately over the rows whose straight joint-space line
from start to goal the sphere model puts into one of their boxes (term > 1e-4 m^2 over 16 states:
`blocked`, where the path must depend on the scene) and the others (`free`); beside it the term and
touching share of the x0 predicted with the wrong scene, measured against the row's own boxes.
Writes the report, with the command, git commit and date, atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from _report import provenance  # benchmarks/_report.py, beside this script

TOUCH_M2 = 1e-6
BLOCKED_M2 = 1e-4  # the straight line's term above which a row counts as blocked
LINE_STATES = 16


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="data/mix")
    ap.add_argument("--checkpoints", nargs="+", default=["models/one-hot-scene-x0.pt", "models/one-hot-scene.pt",
                                                          "models/collision/one-hot-scene-x0.pt",
                                                          "models/collision/one-hot-scene.pt"])
    ap.add_argument("--timesteps", type=int, nargs="+", default=[5, 30, 60, 90])
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="reports/predicted_collisions.json")
    args = ap.parse_args()
    missing = [p for p in [args.data, *args.checkpoints] if not Path(p).exists()]
    if missing:
        print(f"predicted_collisions: not found: {missing} (dvc pull, or the stages that make them)", file=sys.stderr)
        return 2
    import torch
    from diffusers import DDPMScheduler

    from pipeline.core.spheres import TorchPanda
    from pipeline.core.tasks import write_atomic
    from pipeline.diffusion.checkpoint import load_checkpoint
    from pipeline.diffusion.conditioning import build_conditioning, network_conditioning
    from pipeline.diffusion.data import load_arrays, to_channels
    from pipeline.diffusion.encodings import normalize, training_encoding
    from pipeline.train import TrainConfig, box_set_penetration, split_rows

    torch.set_num_threads(1)
    arrays = load_arrays(args.data)
    defaults = TrainConfig()
    rows, _ = split_rows(np.random.default_rng(defaults.seed), len(arrays["t"]), defaults.val_fraction)
    rows = np.sort(rows)
    scene = arrays["scene_rows"][rows]
    boxes, mask = torch.from_numpy(scene.box_set), torch.from_numpy(scene.box_mask)
    channels = to_channels(arrays["t"][rows], arrays["q"][rows], arrays["qd"][rows], arrays["qdd"][rows])
    panda = TorchPanda(torch.float32)
    data_q = torch.from_numpy(np.asarray(arrays["q"][rows][:, ::args.stride], dtype=np.float32))
    data_term = box_set_penetration(panda, data_q, boxes, mask)
    start = np.asarray(arrays["start"][rows], dtype=np.float32)
    goal = np.asarray(arrays["goal"][rows], dtype=np.float32)
    line = start[:, None] + np.linspace(0.0, 1.0, LINE_STATES, dtype=np.float32)[None, :, None] * (goal - start)[:, None]
    blocked = box_set_penetration(panda, torch.from_numpy(line), boxes, mask) > BLOCKED_M2
    other = np.random.default_rng(args.seed).permutation(len(rows))
    report = {**provenance("predicted_collisions.py"), "data": args.data, "rows": len(rows), "stride": args.stride,
              "touch_m2": TOUCH_M2, "blocked_m2": BLOCKED_M2, "blocked_rows": int(blocked.sum()), "networks": {},
              "data_paths": {"term_mean_m2": round(float(data_term.mean()), 7),
                             "touching": round(float((data_term > TOUCH_M2).float().mean()), 3)}}
    for path in args.checkpoints:
        model, mcfg, norm, _ = load_checkpoint(path)
        model.eval()
        x0 = torch.from_numpy(norm.normalize(channels).astype(np.float32))
        scheduler = DDPMScheduler(num_train_timesteps=mcfg.num_train_timesteps, beta_schedule=mcfg.beta_schedule,
                                  prediction_type=mcfg.prediction, clip_sample=True)
        rng = np.random.default_rng(args.seed)
        code = normalize(training_encoding(mcfg.encoding, arrays["label"][rows], rng)).astype(np.float32)
        with torch.no_grad():
            cond, shuffled = (network_conditioning(model, *build_conditioning(mcfg, norm, code, start, goal, s))
                              for s in (scene, scene[other]))
        per_t = {}
        for t in args.timesteps:
            ts = torch.full((len(rows),), t)
            noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(args.seed + t))
            x_t = scheduler.add_noise(x0, noise, ts)
            a = scheduler.alphas_cumprod[ts].float()
            target = noise if mcfg.prediction == "epsilon" else x0
            with torch.no_grad():
                own, wrong = (_predicted(model, x_t, ts, c, target, a, mcfg.prediction, panda, norm, boxes, mask,
                                         args.stride) for c in (cond, shuffled))
            per_t[str(t)] = {"alpha_bar": round(float(a[0]), 4),
                             "denoising_loss": round(float(own[0].mean()), 6),
                             "term_mean_m2": round(float(own[1].mean()), 6),
                             "weighted_term_mean_m2": round(float((a * own[1]).mean()), 6),
                             "touching": round(float((own[1] > TOUCH_M2).float().mean()), 3),
                             "scene_use": _scene_use(own, wrong, blocked)}
            use = per_t[str(t)]["scene_use"]["shuffled_over_own"]
            print(f"{path:42s} t={t:3d} loss {per_t[str(t)]['denoising_loss']:.4f} "
                  f"term {per_t[str(t)]['term_mean_m2']:.5f} touching {per_t[str(t)]['touching']:.2f} | wrong scene: "
                  f"loss x{use['all']:.3f} (blocked x{use['blocked']:.3f}, free x{use['free']:.3f})")
        report["networks"][path] = {"prediction": mcfg.prediction, "timesteps": per_t}
    print(f"data's own paths: term {report['data_paths']['term_mean_m2']:.7f}, "
          f"touching {report['data_paths']['touching']:.2f}")
    write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
    print(f"wrote {args.out}")
    return 0


def _predicted(model, x_t, ts, cond, target, alpha_bar, prediction, panda, norm, boxes, mask, stride):
    """Per row: the denoising loss of the network's output for x_t under `cond`, and the collision term
    of the clean trajectory it stands for against the row's own boxes."""
    from pipeline.train import predicted_x0, trajectory_penetration

    pred = model(x_t, ts, cond)
    loss = ((pred - target) ** 2).mean(dim=(1, 2))
    return loss, trajectory_penetration(panda, predicted_x0(pred, x_t, alpha_bar, prediction), norm, boxes, mask, stride)


def _scene_use(own, wrong, blocked) -> dict:
    """Losses and terms with the rows' own scenes against another row's: ratios over all, blocked and
    free rows, and the wrong scene's term and touching share."""
    def ratio(rows):
        return round(float(wrong[0][rows].mean() / own[0][rows].mean()), 4) if rows.any() else None

    every = blocked | ~blocked
    return {"shuffled_over_own": {"all": ratio(every), "blocked": ratio(blocked), "free": ratio(~blocked)},
            "loss_own": {"blocked": round(float(own[0][blocked].mean()), 6), "free": round(float(own[0][~blocked].mean()), 6)},
            "shuffled_term_mean_m2": round(float(wrong[1].mean()), 6),
            "shuffled_touching": round(float((wrong[1] > TOUCH_M2).float().mean()), 3)}


if __name__ == "__main__":
    sys.exit(main())
