"""Checkpoint = EMA weights (float16) + model config + normalization + training record, one file.

The weights are written from CPU tensors whatever device trained them, so a checkpoint loads on a
CPU-only machine; loading gives the float16 values back as float32, bit for bit."""

from __future__ import annotations

import io
from pathlib import Path

import torch

from pipeline.core.tasks import write_atomic
from pipeline.diffusion.data import Normalizer
from pipeline.diffusion.model import ConditionalUnet1D, DiffusionConfig

FORMAT = "supernominal-diffusion/1"


class CheckpointError(ValueError):
    pass


def save_checkpoint(path: Path, model: ConditionalUnet1D, cfg: DiffusionConfig, normalizer: Normalizer, record: dict) -> None:
    state = {k: (v.detach().cpu().to(torch.float16) if v.is_floating_point() else v.detach().cpu())
             for k, v in model.state_dict().items()}
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "config": cfg.to_dict(), "normalizer": normalizer.to_dict(),
                "record": record, "state_dict": state}, buf)
    write_atomic(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> tuple[ConditionalUnet1D, DiffusionConfig, Normalizer, dict]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path}: not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated or foreign files
        raise CheckpointError(f"checkpoint {path}: cannot be read ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a {FORMAT} file")
    try:
        cfg = DiffusionConfig.from_dict(blob["config"])
        model = ConditionalUnet1D(cfg)
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()})
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path}: weights do not match its config ({str(exc)[:160]})") from None
    model.eval()
    return model, cfg, Normalizer.from_dict(blob["normalizer"]), blob.get("record", {})
