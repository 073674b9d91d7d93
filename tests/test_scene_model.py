"""The scene-conditioned network: box-set features, the set encoder, training and checkpoints with it,
and the scene-blind checkpoints unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from pipeline.core.scene import Box
from pipeline.diffusion.checkpoint import load_checkpoint, save_checkpoint
from pipeline.diffusion.conditioning import (BOX_SET_FEATURES, SceneRows, box_set_features, build_conditioning,
                                             network_conditioning, planning_conditioning)
from pipeline.diffusion.data import Normalizer, load_arrays
from pipeline.diffusion.encodings import normalize, one_hot
from pipeline.diffusion.model import ConditionalUnet1D, DiffusionConfig
from pipeline.train import TrainConfig, resolve_device, train

MODELS = Path(__file__).resolve().parents[1] / "models"


def _yaw(center, half, angle) -> Box:
    return Box(tuple(center), tuple(half), (0.0, 0.0, float(np.sin(angle / 2)), float(np.cos(angle / 2))))


def _random_boxes(rng: np.random.Generator, n: int) -> list[Box]:
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return [Box(tuple(c), tuple(h), tuple(q)) for c, h, q in
            zip(rng.uniform(-1, 1, (n, 3)), rng.uniform(0.01, 0.3, (n, 3)), quats)]


def _set_model(seed: int = 0, **kw) -> ConditionalUnet1D:
    torch.manual_seed(seed)
    cfg = DiffusionConfig(down_dims=(16, 32), blocks=1, scene_encoder="set", **kw)
    return ConditionalUnet1D(cfg).eval()


def _normalizer() -> Normalizer:
    return Normalizer(np.full(22, -3.0), np.full(22, 3.0))


def test_box_features_are_canonical_and_keep_every_box():
    """Equivalent boxes (turned by 180 degrees, axes relabelled with their half extents, an axis flipped)
    give equal rows; different boxes do not; the table is a box like the others."""
    from pipeline.task_sampler import TABLE

    base = _yaw((0.5, -0.2, 0.1), (0.05, 0.08, 0.1), 0.6)
    turned = _yaw(base.center, base.half_extents, 0.6 + np.pi)
    relabelled = _yaw(base.center, (0.08, 0.05, 0.1), 0.6 + np.pi / 2)  # x and y axes swapped
    flipped = Box(base.center, base.half_extents, tuple(_compose_x180(base.quaternion_xyzw)))  # 180 about its x
    rows = box_set_features([base, turned, relabelled, flipped])
    assert rows.shape == (4, BOX_SET_FEATURES) and rows.dtype == np.float32
    for other in rows[1:]:
        assert np.allclose(other, rows[0], atol=1e-6), (other, rows[0])
    assert np.allclose(rows[0, 3:6], [0.1, 0.08, 0.05])  # half extents largest first
    other = box_set_features([_yaw(base.center, base.half_extents, 0.9)])
    assert not np.allclose(other, rows[:1], atol=1e-3)
    with_table = box_set_features([TABLE, base])
    assert len(with_table) == 2 and np.allclose(with_table[0, :3], TABLE.center)
    assert box_set_features([]).shape == (0, BOX_SET_FEATURES)
    far = _yaw((3.0, 0.0, 0.0), (0.1, 0.1, 0.1), 0.0)
    kept = box_set_features([far, base, TABLE], max_boxes=2)  # the nearest to the base, in their order
    assert np.allclose(kept, box_set_features([base, TABLE]))


def _compose_x180(quat_xyzw) -> np.ndarray:
    """quat * (180 degrees about x), xyzw."""
    x, y, z, w = quat_xyzw
    bx, by, bz, bw = 1.0, 0.0, 0.0, 0.0
    return np.array([w * bx + x * bw + y * bz - z * by, w * by - x * bz + y * bw + z * bx,
                     w * bz + x * by - y * bx + z * bw, w * bw - x * bx - y * by - z * bz])


def test_set_encoder_is_permutation_invariant_and_reads_the_boxes():
    model = _set_model()
    rng = np.random.default_rng(0)
    boxes = _random_boxes(rng, 12)
    feats = torch.from_numpy(box_set_features(boxes).copy())[None]
    mask = torch.ones(1, 12, dtype=torch.bool)
    with torch.no_grad():
        ref = model.encode_scene(feats, mask)
        perm = torch.from_numpy(rng.permutation(12))
        assert torch.allclose(model.encode_scene(feats[:, perm], mask), ref, rtol=1e-6, atol=1e-6)
        padded = torch.cat([feats, torch.randn(1, 5, BOX_SET_FEATURES)], dim=1)  # masked rows are ignored
        padded_mask = torch.cat([mask, torch.zeros(1, 5, dtype=torch.bool)], dim=1)
        assert torch.allclose(model.encode_scene(padded, padded_mask), ref, rtol=1e-6, atol=1e-6)
        fewer = model.encode_scene(feats[:, :11], mask[:, :11])
        moved = feats.clone()
        moved[0, 3, :3] += 0.2
        assert (fewer - ref).abs().max() > 1e-4 and (model.encode_scene(moved, mask) - ref).abs().max() > 1e-4


def test_the_planners_numpy_encoder_follows_the_torch_one_and_its_weights():
    """BoxSetEncoder.embed_one (numpy, one scene) equals forward, for 0, 1 and 300 boxes, and again after
    the weights change in place."""
    encoder = _set_model().scene_encoder
    rng = np.random.default_rng(3)
    for m in (0, 1, 300):
        feats = box_set_features(_random_boxes(rng, m))
        with torch.no_grad():
            ref = encoder(torch.from_numpy(feats.copy())[None], torch.ones(1, m, dtype=torch.bool))[0].numpy()
        assert np.allclose(encoder.embed_one(feats), ref, atol=1e-6)
    before = encoder.embed_one(feats)
    with torch.no_grad():
        torch.nn.init.normal_(encoder.head[1].weight, std=0.1)
        ref = encoder(torch.from_numpy(feats.copy())[None], torch.ones(1, 300, dtype=torch.bool))[0].numpy()
    after = encoder.embed_one(feats)
    assert np.allclose(after, ref, atol=1e-6) and not np.allclose(after, before, atol=1e-3)


def test_empty_and_large_scenes_condition_the_network():
    """0 boxes and 300 boxes give a finite cond of the traced width, and the forward pass runs on it."""
    model = _set_model()
    norm = _normalizer()
    code = normalize(one_hot(3.0)).astype(np.float32)
    start, goal = np.zeros(7), np.full(7, 0.3)
    conds = [planning_conditioning(model, norm, code, start, goal, boxes)
             for boxes in ([], _random_boxes(np.random.default_rng(1), 300))]
    width = model.cfg.global_cond_dim - model.cfg.step_embed_dim
    for cond in conds:
        assert cond.shape == (width,) and cond.dtype == np.float32 and np.all(np.isfinite(cond))
        with torch.no_grad():
            out = model(torch.zeros(1, 64, 22), torch.tensor([5]), torch.from_numpy(cond)[None])
        assert out.shape == (1, 64, 22) and torch.isfinite(out).all()
    assert not np.allclose(conds[0], conds[1])
    rows = SceneRows.from_boxes([[], []])  # a batch whose rows have no boxes at all (M = 0)
    glob, box_set, mask = build_conditioning(model.cfg, norm, np.stack([code, code]), np.stack([start, start]),
                                             np.stack([goal, goal]), rows)
    assert box_set.shape == (2, 0, BOX_SET_FEATURES)
    batch = network_conditioning(model, glob, box_set, mask)
    assert torch.allclose(batch[0], torch.from_numpy(conds[0]), atol=1e-6)


def test_training_and_planning_build_the_same_conditioning(tiny_dataset):
    """A dataset row's cond (the training path: SceneRows from the Parquet column) equals the cond the
    planner builds from the row's boxes."""
    from pipeline.core.scene import Box as SceneBox

    arrays = load_arrays(tiny_dataset)
    model = _set_model()
    norm = _normalizer()
    raw = pq.read_table(next(tiny_dataset.glob("*.parquet")), columns=["obstacles"]).column("obstacles").to_pylist()
    codes = normalize(one_hot(np.arange(len(raw)) % 10)).astype(np.float32)
    batch = network_conditioning(model, *build_conditioning(model.cfg, norm, codes, arrays["start"], arrays["goal"],
                                                            arrays["scene_rows"]))
    for i, doc in enumerate(raw):
        boxes = [SceneBox.from_json(b) for b in json.loads(doc)]
        single = planning_conditioning(model, norm, codes[i], arrays["start"][i], arrays["goal"][i], boxes)
        assert np.allclose(batch[i].detach().numpy(), single, atol=1e-6)


def test_scene_model_trains_and_its_checkpoint_round_trips(tiny_dataset, tmp_path):
    cfg = TrainConfig(steps=80, batch_size=16, lr=3e-3, warmup_steps=5, log_every=20, down_dims=(16, 32), blocks=1,
                      val_fraction=0.3, threads=1, scene_encoder="set", scene_dim=8, scene_hidden=16, device="cpu",
                      prediction="sample")
    torch.manual_seed(0)
    untrained = ConditionalUnet1D(DiffusionConfig(down_dims=(16, 32), blocks=1, scene_encoder="set", scene_dim=8,
                                                  scene_hidden=16))
    record = train("one-hot", tiny_dataset, tmp_path / "scene.pt", cfg, tmp_path / "loss.csv", progress=False)
    losses = [float(r.split(",")[1]) for r in (tmp_path / "loss.csv").read_text().splitlines()[1:]]
    assert losses[-1] < 0.5 * losses[0], losses  # x0 prediction on a few rows: it falls fast
    assert record["device"] == "cpu"
    model, mcfg, norm, _ = load_checkpoint(tmp_path / "scene.pt")
    assert mcfg.scene_encoder == "set" and mcfg.scene_dim == 8
    before = untrained.scene_encoder.per_box[0].weight
    assert (model.scene_encoder.per_box[0].weight - before).abs().max() > 1e-3  # the encoder trained too
    save_checkpoint(tmp_path / "again.pt", model, mcfg, norm, {})
    first = torch.load(tmp_path / "scene.pt", weights_only=True)["state_dict"]
    again = torch.load(tmp_path / "again.pt", weights_only=True)["state_dict"]
    assert first.keys() == again.keys() and all(torch.equal(first[k], again[k]) for k in first)
    assert all(v.device.type == "cpu" for v in first.values())
    for name, value in model.state_dict().items():  # loaded = stored float16 values, bit for bit
        assert torch.equal(value, first[name].float() if first[name].is_floating_point() else first[name])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_a_gpu_trained_checkpoint_loads_on_the_cpu(tiny_dataset, tmp_path):
    cfg = TrainConfig(steps=10, batch_size=8, warmup_steps=2, log_every=5, down_dims=(16, 32), blocks=1,
                      scene_encoder="set", device="cuda")
    assert train("one-hot", tiny_dataset, tmp_path / "gpu.pt", cfg, progress=False)["device"] == "cuda"
    model, *_ = load_checkpoint(tmp_path / "gpu.pt")
    stored = torch.load(tmp_path / "gpu.pt", weights_only=True, map_location="cpu")["state_dict"]
    assert all(torch.equal(v, stored[k].float()) for k, v in model.state_dict().items() if v.is_floating_point())


def test_device_choice_is_checked():
    assert resolve_device("cpu").type == "cpu" and TrainConfig().device == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device"):
        TrainConfig(device="tpu")
    with pytest.raises(ValueError, match="scene_encoder"):
        TrainConfig(scene_encoder="points")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA"):
            resolve_device("cuda")


def test_scene_blind_checkpoint_plans_as_before():
    """models/one-hot.pt loads as a scene-blind network; the conditioning built for it is the paper's
    [one-hot, start, goal], bit for bit, whatever boxes the task has; and the network it plans with
    is the checkpoint's: loaded again, the same input gives the same output, bit for bit (no output
    recorded from one training, so a retrained checkpoint passes as well)."""
    model, cfg, norm, record = load_checkpoint(MODELS / "one-hot.pt")
    assert cfg.scene_encoder == "none" and model.scene_encoder is None
    assert sum(p.numel() for p in model.parameters()) == record["params"]
    start, goal = np.linspace(-0.5, 0.5, 7), np.linspace(0.4, -0.3, 7)
    by_hand = np.concatenate([normalize(one_hot(4.0)), norm.normalize_q(start), norm.normalize_q(goal)]).astype(np.float32)
    cond = planning_conditioning(model, norm, normalize(one_hot(4.0)).astype(np.float32), start, goal,
                                 _random_boxes(np.random.default_rng(2), 5))
    assert cond.dtype == np.float32 and np.array_equal(cond, by_hand)
    x = torch.randn(2, 64, 22, generator=torch.Generator().manual_seed(7))
    steps, batch_cond = torch.tensor([10, 60]), torch.from_numpy(np.repeat(cond[None], 2, 0))
    again, *_ = load_checkpoint(MODELS / "one-hot.pt")
    with torch.no_grad():
        out = model(x, steps, batch_cond)
        assert out.shape == x.shape and torch.isfinite(out).all()
        assert torch.equal(again(x, steps, batch_cond), out)
        assert not torch.equal(model(x, steps.flip(0), batch_cond), out)


def test_a_zero_initialized_set_encoder_starts_scene_blind():
    """scene_zero_init: before training, every scene embeds to zeros (the network's output cannot depend
    on the boxes yet); the per-box MLP is initialized as usual, so the head still gets gradients."""
    model = _set_model(scene_zero_init=True)
    feats = box_set_features(_random_boxes(np.random.default_rng(4), 9)).copy()
    with torch.no_grad():
        emb = model.encode_scene(torch.from_numpy(feats)[None], torch.ones(1, 9, dtype=torch.bool))
    assert torch.equal(emb, torch.zeros_like(emb))
    out = model.encode_scene(torch.from_numpy(feats)[None], torch.ones(1, 9, dtype=torch.bool)).sum()
    out.backward()
    assert model.scene_encoder.head[1].weight.grad.abs().max() > 0
