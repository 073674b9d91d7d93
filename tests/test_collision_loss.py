"""The training collision term: the sphere model's penetration of padded box sets, equal to the
avoidance's per-scene cost, differentiable into the prediction, and off by default."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.core.scene import Box
from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost
from pipeline.diffusion.conditioning import SceneRows
from pipeline.train import TrainConfig, box_set_penetration, predicted_x0, train


def _scenes(rng: np.random.Generator, counts) -> list[list[Box]]:
    rows = []
    for n in counts:
        quats = rng.normal(size=(n, 4))
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
        rows.append([Box(tuple(c), tuple(h), tuple(q)) for c, h, q in
                     zip(rng.uniform(-0.5, 0.6, (n, 3)), rng.uniform(0.02, 0.3, (n, 3)), quats)])
    return rows


@pytest.fixture(scope="module")
def panda64():
    return TorchPanda(torch.float64)


def test_padded_box_sets_cost_what_each_scene_costs_alone(panda64):
    rng = np.random.default_rng(0)
    rows = _scenes(rng, [0, 1, 4, 7])  # different counts: padded and masked to 7
    scene = SceneRows.from_boxes(rows)
    q = torch.tensor(rng.uniform(-1.5, 1.5, (4, 12, 7)))
    got = box_set_penetration(panda64, q, torch.tensor(scene.box_set, dtype=torch.float64),
                              torch.tensor(scene.box_mask), margin_m=0.02)
    assert got[0] == 0.0
    for i in range(1, 4):  # the float32 box features against the boxes themselves
        want = collision_cost(panda64, q[i:i + 1], boxes_tensor(rows[i], torch.float64), margin=0.02)[0]
        assert got[i] == pytest.approx(float(want), rel=1e-4, abs=1e-9)
    assert float(got.sum()) > 0.0  # these random arms do reach into their boxes


def test_a_gradient_step_on_the_term_moves_the_arm_out(panda64):
    rng = np.random.default_rng(1)
    q = torch.tensor(rng.uniform(-1.0, 1.0, (1, 8, 7)), requires_grad=True)
    with torch.no_grad():
        hand = panda64.spheres(q)[0, :, -1].mean(dim=0).numpy()  # a box where the hand is
    scene = SceneRows.from_boxes([[Box(tuple(hand), (0.1, 0.1, 0.1))]])
    boxes, mask = torch.tensor(scene.box_set, dtype=torch.float64), torch.tensor(scene.box_mask)
    cost = box_set_penetration(panda64, q, boxes, mask)
    (grad,) = torch.autograd.grad(cost.sum(), q)
    before = cost.detach()
    after = box_set_penetration(panda64, (q - 0.05 * grad / grad.abs().max()).detach(), boxes, mask)
    assert float(before) > 0.0 and float(after) < 0.9 * float(before)


def test_the_clean_trajectory_of_a_noise_prediction_inverts_the_noising():
    gen = torch.Generator().manual_seed(0)
    x0 = torch.rand((3, 8, 22), generator=gen) * 1.6 - 0.8
    eps = torch.randn((3, 8, 22), generator=gen)
    a = torch.tensor([0.9, 0.5, 0.1])
    x_t = a.sqrt().view(-1, 1, 1) * x0 + (1 - a).sqrt().view(-1, 1, 1) * eps
    assert torch.allclose(predicted_x0(eps, x_t, a, "epsilon"), x0, atol=1e-5)
    assert torch.equal(predicted_x0(x0 * 2.0, x_t, a, "sample"), (x0 * 2.0).clamp(-1.0, 1.0))


def test_training_with_the_term_off_is_untouched_by_its_settings(tiny_dataset, tmp_path):
    data = tiny_dataset
    common = dict(steps=20, batch_size=8, warmup_steps=2, log_every=10, down_dims=(16, 32), blocks=1,
                  val_fraction=0.3, scene_encoder="set", scene_dim=8, scene_hidden=16, prediction="sample")
    off = train("one-hot", data, tmp_path / "off.pt", TrainConfig(**common), tmp_path / "off.csv", progress=False)
    off_again = train("one-hot", data, tmp_path / "off2.pt", TrainConfig(**common, collision_rows=2, collision_stride=1),
                      tmp_path / "off2.csv", progress=False)
    on = train("one-hot", data, tmp_path / "on.pt", TrainConfig(**common, collision_weight=100.0, collision_rows=4),
               tmp_path / "on.csv", progress=False)
    weights = {name: torch.load(tmp_path / f"{name}.pt", weights_only=True)["state_dict"] for name in ("off", "off2", "on")}
    assert all(torch.equal(weights["off"][k], weights["off2"][k]) for k in weights["off"])  # no draw, no change
    assert not all(torch.equal(weights["off"][k], weights["on"][k]) for k in weights["off"])
    assert off["train_config"] == off_again["train_config"]
    assert not any(k.startswith("collision") for k in off["train_config"])
    assert (tmp_path / "off.csv").read_text().splitlines()[0] == "step,loss,val_loss,lr,seconds"
    assert on["train_config"]["collision_weight"] == 100.0 and on["train_config"]["collision_rows"] == 4
    header, *rows = (tmp_path / "on.csv").read_text().splitlines()
    assert header.split(",")[-1] == "collision" and len(rows) == 2
    with pytest.raises(ValueError, match="collision"):
        TrainConfig(collision_weight=-1.0)
