"""Diffusion planner: encodings, projection, inpainting, a short overfit, and `plan` on two tasks."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from pipeline.core.projection import project_profile, project_rederived, rederive_profile
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.data.generate import generate
from pipeline.data.stages import DataParams
from pipeline.diffusion import encodings as enc
from pipeline.diffusion.checkpoint import CheckpointError, load_checkpoint
from pipeline.diffusion.data import load_arrays
from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig, sampled_durations
from pipeline.refine import RefineConfig
from pipeline.train import TrainConfig, train


def refined(planner: DiffusionPlanner, task: Task, raw: np.ndarray, **kw):
    """A sampled batch through the planner's refiner, as `plan` sends it: candidates or reasons."""
    return planner.refiner.refine(task, raw[..., :7], raw[..., 7:14], raw[..., 14:21], sampled_durations(raw), **kw)


def test_encodings_follow_the_paper():
    assert enc.one_hot(5.2).tolist() == [1.0 if j == 6 else 0.0 for j in range(19)]  # ceil
    assert enc.one_hot(6.0).argmax() == 6
    assert enc.less_than(2.5).tolist() == [1.0 if j <= 3 else 0.0 for j in range(19)]
    assert enc.numeric(9.0).tolist() == [0.5]
    assert enc.inference_encoding("supported-range/one-hot", 4.1).argmax() == 5
    assert enc.inference_encoding("supported-range", 4.1).sum() == 6  # less-than reading by default
    rng = np.random.default_rng(0)
    labels = np.array([7.3, 0.4, 12.0])
    sr = enc.training_encoding("supported-range", labels, rng)
    assert sr.sum(axis=1).tolist() == [9, 2, 13]  # ones for j <= ceil(m_i)
    oh = enc.training_encoding("one-hot", np.full(2000, 7.3), rng)
    idx = oh.argmax(axis=1)
    assert idx.min() == 1 and idx.max() == 8 and len(np.unique(idx)) == 8  # p ~ U(0, m_i), ceil
    lt = enc.training_encoding("less-than", np.full(50, 3.0), rng)
    assert np.all(lt[:, 0] == 1) and np.all(lt[:, 4:] == 0)
    assert enc.normalize(np.array([0.0, 1.0])).tolist() == [-1.0, 1.0]
    with pytest.raises(enc.EncodingError, match="bogus"):
        enc.check_encoding("bogus")


def test_projection_satisfies_integration_and_boundaries():
    rng = np.random.default_rng(1)
    n = 64
    start, goal = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    q = np.linspace(start, goal, n)[None] + rng.normal(0, 0.05, (3, n, 7))
    dq, ddq = rng.normal(0, 1, (3, n, 7)), rng.normal(0, 5, (3, n, 7))
    pq_, pdq, pddq = project_profile(q, dq, ddq, start, goal, (1.0, 1.0, 5.0))
    h = 1 / (n - 1)
    assert np.allclose(np.diff(pq_, axis=1), h / 2 * (pdq[:, 1:] + pdq[:, :-1]), atol=1e-10)
    assert np.allclose(np.diff(pdq, axis=1), h / 2 * (pddq[:, 1:] + pddq[:, :-1]), atol=1e-10)
    assert np.allclose(pq_[:, 0], start) and np.allclose(pq_[:, -1], goal)
    assert np.allclose(pdq[:, [0, -1]], 0) and np.allclose(pddq[:, [0, -1]], 0)
    # a profile that already satisfies the constraints is left as it is
    again = project_profile(pq_, pdq, pddq, start, goal, (1.0, 1.0, 5.0))
    assert np.allclose(again[0], pq_) and np.allclose(again[2], pddq)


def test_rederivation_and_the_fused_projection_equal_their_steps_in_turn():
    """`rederive_profile` (derivatives by numpy.gradient, then the projection) and `project_rederived`
    (the projection, then its positions re-derived) are single precomputed matrices; they agree with
    the steps done one after the other to rounding, and their output meets the constraints."""
    rng = np.random.default_rng(3)
    n, scales = 64, (0.8, 1.7, 9.0)
    start, goal = rng.uniform(-1, 1, (2, 7))
    q = np.linspace(start, goal, n)[None] + rng.normal(0, 0.1, (5, n, 7))
    dq, ddq = rng.normal(0, 1, (5, n, 7)), rng.normal(0, 5, (5, n, 7))

    def in_turn(p):
        v = np.gradient(p, 1 / (n - 1), axis=1)
        return project_profile(p, v, np.gradient(v, 1 / (n - 1), axis=1), start, goal, scales)

    pairs = [(rederive_profile(q, start, goal, scales), in_turn(q)),
             (project_rederived(q, dq, ddq, start, goal, scales), in_turn(project_profile(q, dq, ddq, start, goal, scales)[0]))]
    for got, want in pairs:
        for g, w in zip(got, want):
            assert g.shape == w.shape == (5, n, 7)
            assert np.max(np.abs(g - w)) <= 1e-11 * np.max(np.abs(w))
        assert np.allclose(got[0][:, 0], start, atol=1e-12) and np.allclose(got[0][:, -1], goal, atol=1e-12)
        assert np.allclose(got[1][:, [0, -1]], 0, atol=1e-9) and np.allclose(got[2][:, [0, -1]], 0, atol=1e-9)
    # a re-derivation changes what the sampled velocities said: the result is not the plain projection
    assert np.max(np.abs(pairs[1][0][1] - project_profile(q, dq, ddq, start, goal, scales)[1])) > 0.1


@pytest.fixture(scope="module")
def overfit(tmp_path_factory):
    """A tiny generated dataset and a small model trained on it until it overfits."""
    root = tmp_path_factory.mktemp("diff")
    generate(DataParams(seed=21, n_tasks=2, shard_size=2, workers=1), root / "ds", progress=False)
    cfg = TrainConfig(steps=250, batch_size=16, lr=3e-3, warmup_steps=10, log_every=25, down_dims=(16, 32, 64),
                      val_fraction=0.5, threads=2)
    record = train("one-hot", root / "ds", root / "m.pt", cfg, root / "loss.csv", progress=False)
    return root, record


def test_training_loss_falls_and_checkpoint_round_trips(overfit):
    root, record = overfit
    rows = (root / "loss.csv").read_text().splitlines()[1:]
    losses = [float(r.split(",")[1]) for r in rows]
    # a model that does not learn stays at ~1.0 (the variance of the noise it predicts)
    assert losses[-1] < 0.85 * losses[0] and losses[-1] < 0.9, losses
    assert all(b < a + 0.05 for a, b in zip(losses, losses[1:])), losses  # falls steadily
    model, cfg, norm, rec = load_checkpoint(root / "m.pt")
    assert cfg.encoding == "one-hot" and cfg.payload_dim == 19 and rec["steps"] == 250
    bad = root / "bad.pt"
    bad.write_bytes((root / "m.pt").read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="bad.pt"):
        load_checkpoint(bad)


def test_training_again_on_the_same_data_gives_the_same_weights(overfit, tmp_path):
    """The same data, configuration and seed train the same network, weight for weight: a training
    stage that DVC records as made by its deps is made again by them (the checkpoint file itself
    differs in its wall time)."""
    root, _ = overfit
    cfg = TrainConfig(steps=30, batch_size=8, lr=3e-3, warmup_steps=5, log_every=10, down_dims=(16, 32),
                      val_fraction=0.5, threads=2)
    weights = []
    for name in ("a.pt", "b.pt"):
        train("one-hot", root / "ds", tmp_path / name, cfg, progress=False)
        weights.append(load_checkpoint(tmp_path / name)[0].state_dict())
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    train("one-hot", root / "ds", tmp_path / "c.pt", dataclasses.replace(cfg, seed=cfg.seed + 1), progress=False)
    other = load_checkpoint(tmp_path / "c.pt")[0].state_dict()
    assert not all(torch.equal(weights[0][k], other[k]) for k in other)


def test_inpainting_holds_endpoints(overfit):
    root, _ = overfit
    arrays = load_arrays(root / "ds")
    from pipeline.core.tasks import Task
    from pipeline.task_sampler import TABLE

    task = Task("x", arrays["start"][0], arrays["goal"][0], 0.5 * arrays["label"][0], [TABLE])
    planner = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(candidates=4, guidance_beta=0.0,
                                                                        refine=RefineConfig(project=False, retime=False)))
    raw = planner._denoise(task, 4)
    assert np.allclose(raw[:, 0, :7], task.start, atol=1e-5) and np.allclose(raw[:, -1, :7], task.goal, atol=1e-5)
    assert np.allclose(raw[:, [0, -1], 7:21], 0.0, atol=1e-5)


SHIPPED = Path(__file__).resolve().parents[1] / "models" / "one-hot.pt"
EVAL_TASKS = Path(__file__).resolve().parents[1] / "reports" / "eval" / "tasks.json"


X0_MODEL = SHIPPED.parent / "one-hot-x0.pt"


def test_first_try_network_is_the_sibling_x0_checkpoint_when_there_is_one(overfit, tmp_path):
    """`first_checkpoint="auto"` takes <name>-x0.pt beside the checkpoint, "" the planner's own network,
    a path that file; a network that reads another conditioning or normalization is refused by name."""
    root, _ = overfit
    own = DiffusionPlanner(root / "m.pt", "one-hot")  # no sibling
    assert own.first_model is own.model and own.first_scheduler.config.prediction_type == "epsilon"
    assert own._net(1, "first") is own._net(1)  # one network, one trace
    small = dict(steps=5, batch_size=4, warmup_steps=1, log_every=5, down_dims=(16, 32), blocks=1, val_fraction=0.5)
    (tmp_path / "m.pt").write_bytes((root / "m.pt").read_bytes())
    train("one-hot", root / "ds", tmp_path / "m-x0.pt", TrainConfig(**small, prediction="sample"), progress=False)
    paired = DiffusionPlanner(tmp_path / "m.pt", "one-hot")
    assert paired.first_model is not paired.model
    assert paired.first_scheduler.config.prediction_type == "sample" and paired.scheduler.config.prediction_type == "epsilon"
    paired.prepare()
    assert paired._net(1, "first") is not paired._net(1)
    arrays = load_arrays(root / "ds")
    task = Task("x", arrays["start"][0], arrays["goal"][0], 1.0, [])
    assert paired.plan(task, time.perf_counter() + 10).info["candidates"] >= 1
    unpaired = DiffusionPlanner(tmp_path / "m.pt", "one-hot", SamplerConfig(first_checkpoint=""))
    assert unpaired.first_model is unpaired.model
    train("numeric", root / "ds", tmp_path / "numeric.pt", TrainConfig(**small), progress=False)
    with pytest.raises(ValueError, match="numeric.pt"):
        DiffusionPlanner(tmp_path / "m.pt", "one-hot", SamplerConfig(first_checkpoint=str(tmp_path / "numeric.pt")))


def test_the_x0_network_samples_smoother_first_tries_than_the_noise_predictor():
    """Raw samples (the first tries' one DDIM step, unguided, 4 a task) on the unseen benchmark tasks:
    the network trained to predict x0 (models/one-hot-x0.pt) samples far smoother paths than the
    noise predictor of the same training (models/one-hot.pt), and the projection moves them far less,
    the order for which the planner takes its first tries from it; a retrained pair must keep it.
    (The shipped noise predictor's samples are noise that the projection replaces: a mean row-to-row
    change of 0.65 in normalized positions, 0.005 in the training data, moved 1.1 rad on average;
    the x0 network's change 0.017 a row and move 0.07 rad.)"""
    from pipeline.core.tasks import load_tasks

    def measured(checkpoint):
        planner = DiffusionPlanner(checkpoint, "one-hot", SamplerConfig(seed=0, first_checkpoint=""))
        rough, moved = [], []
        for task in load_tasks(EVAL_TASKS)[:30]:
            raw = planner._denoise(task, 4, guide=False, role="first")
            rough.append(np.abs(np.diff(planner.norm.normalize_q(raw[..., :7]), axis=1)).mean())
            q = project_profile(raw[..., :7], raw[..., 7:14], raw[..., 14:21], task.start, task.goal,
                                planner.refiner.config.profile_scales)[0]
            moved.append(np.abs(q - raw[..., :7]).mean())
        return float(np.mean(rough)), float(np.mean(moved))

    noise_rough, noise_moved = measured(SHIPPED)
    x0_rough, x0_moved = measured(X0_MODEL)
    assert x0_rough < 0.25 * noise_rough, (x0_rough, noise_rough)
    assert x0_moved < 0.5 * noise_moved, (x0_moved, noise_moved)


@pytest.fixture(scope="module")
def wedged_task():
    """e2025-00022 of the benchmark at 3 kg: its start sits between two boxes (5% of straight 0.2 rad moves
    from it are free), and the batches' sampled paths all collide within the first 15% of the path."""
    from pipeline.core.tasks import load_tasks

    return next(t for t in load_tasks(EVAL_TASKS) if t.id == "e2025-00022").with_payload(3.0)


def _sampled_paths(task, k: int):
    """k of the shipped network's samples for the task, projected and re-derived as the refiner's
    avoidance receives them, with the planner's refinement settings and sphere model."""
    from pipeline.refine import rederived

    planner = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(seed=0))
    cfg, panda = planner.refiner.config, planner.refiner.sphere_model
    raw = planner._denoise(task, k)
    q = rederived(task, project_profile(raw[..., :7], raw[..., 7:14], raw[..., 14:21], task.start,
                                        task.goal, cfg.profile_scales)[0], cfg.profile_scales)[0]
    return q, cfg, panda


def test_collision_avoidance_moves_colliding_paths_out_and_leaves_the_endpoints(wedged_task):
    from pipeline.core.robot import Q_MAX, Q_MIN
    from pipeline.core.validity import first_collision
    from pipeline.refine import avoid_collisions, covariant_metric

    task = wedged_task
    q, cfg, panda = _sampled_paths(task, 32)
    assert all(first_collision(task, path) >= 0 for path in q)
    moved, dq, ddq = avoid_collisions(task, q, cfg, panda)
    assert np.allclose(moved[:, 0], task.start) and np.allclose(moved[:, -1], task.goal)
    assert np.allclose(dq[:, [0, -1]], 0) and np.allclose(ddq[:, [0, -1]], 0)
    assert np.all(moved >= Q_MIN) and np.all(moved <= Q_MAX)
    free = sum(first_collision(task, path) < 0 for path in moved)
    assert free > 0, free  # of 32 paths that all collided
    one_step = avoid_collisions(task, q, cfg, panda, deadline=0.0)[0]  # a passed deadline: one step, then stop
    assert np.abs(one_step - q).max() < 3 * cfg.avoid_step_rad
    assert sum(first_collision(task, path) < 0 for path in one_step) < free
    # the covariant step bends the whole path: a push on one state moves its neighbours smoothly
    bump = covariant_metric(64).numpy()[:, 20]
    assert bump.argmax() == 20 and bump[10] > 0.3 * bump[20] and np.all(np.abs(np.diff(bump, 2)) < 0.05)


def test_avoided_paths_come_out_as_they_are_freed_and_a_caller_can_stop_the_descent(wedged_task, monkeypatch):
    import pipeline.refine.avoid as avoid
    from pipeline.core.validity import first_collision

    task = wedged_task
    q, cfg, panda = _sampled_paths(task, 16)
    steps = []
    real = avoid.collision_cost_and_grad
    monkeypatch.setattr(avoid, "collision_cost_and_grad", lambda *a, **k: steps.append(1) or real(*a, **k))
    groups = list(avoid.avoided_paths(task, q, cfg, panda))
    full_descent = len(steps)
    rows = np.concatenate([r for r, _ in groups])
    assert sorted(rows) == list(range(len(q)))  # every path given out once
    free = [[first_collision(task, path) < 0 for path in profiles[0]] for _, profiles in groups]
    assert len(groups) > 1 and all(all(f) for f in free[:-1]) and any(free[0])  # the free ones first
    del steps[:]
    first_rows, first_profiles = next(avoid.avoided_paths(task, q, cfg, panda))
    assert len(steps) < full_descent  # taken the first free path, the descent stops there
    assert np.array_equal(first_rows, groups[0][0]) and np.array_equal(first_profiles[0], groups[0][1][0])


def test_batches_solve_the_wedged_start_only_with_collision_avoidance(wedged_task):
    """Without the avoidance (and the escape moves) the planner's 66 candidates all collide (measured: 0 valid of 2,400 batch
    samples at seed 5); with it the task is solved at each seed tried (4 of 4, within 5-14 candidates),
    and the trajectory is valid and collision-free by the exhaustive pair check."""
    from pipeline.core.scene import cached_scene, densify

    task = wedged_task
    validator = Validator()
    for seed in (0, 1):
        off = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(seed=seed, refine=RefineConfig(avoid_steps=0, escape_m=0.0))).plan(task, time.perf_counter() + 60)
        assert off.trajectory is None and "6.7" in off.failure, off.failure
        on = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(seed=seed)).plan(task, time.perf_counter() + 60)
        traj = on.trajectory
        assert traj is not None, on.failure
        assert validator.check(task, traj.t, traj.q, traj.qd, traj.qdd).valid
        assert not cached_scene(tuple(task.obstacles)).in_collision_batch_exhaustive(densify(traj.q)).any()


def test_single_step_first_tries_apply_diffusers_ddim_update_as_the_clipped_x0():
    """The first tries' schedule (one DDIM step from t=30 of the x0 network, ending at alpha_bar = 1)
    reduces diffusers' update to the clipped x0 prediction; the planner checks that against diffusers'
    own step when it is built and then skips the step. Samples are bit for bit those of the step; every
    other schedule keeps calling diffusers."""
    from pipeline.core.tasks import load_tasks

    task = load_tasks(EVAL_TASKS)[0].with_payload(3.0)
    fast = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(seed=4))
    stepped = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(seed=4))
    assert fast._first_step_is_clipped_x0
    stepped._first_step_is_clipped_x0 = False
    a, b = (p._denoise(task, 3, guide=False, role="first") for p in (fast, stepped))
    assert np.array_equal(a, b) and not np.array_equal(a[0], a[1])
    assert not fast._single_step_is_clipped_x0(fast.scheduler)  # the batches: 5 steps of the noise network
    assert not DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(first_steps=2, first_start=-1))._first_step_is_clipped_x0
    assert not DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(first_checkpoint=""))._first_step_is_clipped_x0


def test_prediction_type_travels_with_the_checkpoint(overfit, tmp_path):
    """What the network predicts (the noise by default, or the clean sample) and whether it joins the
    full-resolution skip are part of its checkpoint and set the planner's schedulers; checkpoints
    written before either field existed are noise predictors without that skip, and load as such."""
    root, _ = overfit
    planner = DiffusionPlanner(root / "m.pt", "one-hot")
    assert planner.mcfg.prediction == "epsilon" and not planner.mcfg.top_skip and planner.model.top is None
    assert planner.scheduler.config.prediction_type == planner.first_scheduler.config.prediction_type == "epsilon"
    small = dict(steps=5, batch_size=4, warmup_steps=1, log_every=5, down_dims=(16, 32), blocks=1, val_fraction=0.5)
    train("one-hot", root / "ds", tmp_path / "x0.pt", TrainConfig(**small, top_skip=True, prediction="sample"),
          progress=False)
    x0 = DiffusionPlanner(tmp_path / "x0.pt", "one-hot")
    assert x0.mcfg.top_skip and x0.model.top is not None
    assert x0.scheduler.config.prediction_type == x0.first_scheduler.config.prediction_type == "sample"
    arrays = load_arrays(root / "ds")
    raw = x0._denoise(Task("x", arrays["start"][0], arrays["goal"][0], 1.0, []), 2)  # through the extra block
    assert raw.shape == (2, x0.n, x0.mcfg.channels) and np.all(np.isfinite(raw))
    train("one-hot", root / "ds", tmp_path / "eps.pt", TrainConfig(**small), progress=False)
    blob = torch.load(tmp_path / "eps.pt", weights_only=True)
    del blob["config"]["prediction"], blob["config"]["top_skip"]  # as an older checkpoint
    torch.save(blob, tmp_path / "old.pt")
    old = DiffusionPlanner(tmp_path / "old.pt", "one-hot")
    assert old.mcfg.prediction == "epsilon" and not old.mcfg.top_skip and old.model.top is None
    with pytest.raises(ValueError, match="prediction"):
        TrainConfig.from_dict({"prediction": "v_prediction"})


def test_planned_trajectories_are_validated(overfit):
    root, _ = overfit
    arrays = load_arrays(root / "ds")
    from pipeline.core.tasks import Task
    from pipeline.task_sampler import TABLE

    planner = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(candidates=4))
    task = Task("x", arrays["start"][0], arrays["goal"][0], 2.0, [TABLE])
    out = planner.plan(task, time.perf_counter() + 20)
    assert out.trajectory is not None, out.failure
    assert Validator().check(task, out.trajectory.t, out.trajectory.q, out.trajectory.qd, out.trajectory.qdd).valid
    from pipeline.core.execution import check_executable

    verdict = check_executable(task, out.trajectory.t, out.trajectory.q, out.trajectory.qd, out.trajectory.qdd)
    assert verdict.executable, verdict.reason  # accepted only when executable at 1 kHz (SPEC 8)
    heavy = planner.plan(task.with_payload(40.0), time.perf_counter() + 20)  # beyond any static capacity
    assert heavy.trajectory is None and "static torque" in heavy.failure and heavy.info["candidates"] == 0


def test_plan_cli_on_two_tasks(overfit, tmp_path, capsys):
    """`supernominal plan` in its own process on a task file; the task file, the re-validation and the
    refused encoding through the same entry point in this process."""
    from pipeline.cli import main

    root, _ = overfit
    tasks = tmp_path / "tasks.json"
    assert main(["tasks", "--n", "2", "--seed", "8", "--out", str(tasks)]) == 0
    out = tmp_path / "out.parquet"
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "plan", str(tasks), "--method", "diffusion-ddim",
                          "--checkpoint", str(root / "m.pt"), "--budget", "2", "--out", str(out)], capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stderr
    table = pq.read_table(out)
    assert table.num_rows == 2 and table.column("method").to_pylist() == ["diffusion-ddim/one-hot"] * 2
    assert all(t >= 0 for t in table.column("plan_time_s").to_pylist())
    capsys.readouterr()
    assert main(["validate", str(tasks), str(out)]) == 0, capsys.readouterr()  # every successful row re-validates
    assert main(["plan", str(tasks), "--method", "diffusion-ddim", "--encoding", "bogus",
                 "--out", str(tmp_path / "x.parquet")]) == 2
    assert "bogus" in capsys.readouterr().err
    assert not (tmp_path / "x.parquet").exists()


def test_frozen_network_matches_the_module(overfit):
    """The TorchScript trace that planning runs gives the module's own noise prediction."""
    root, _ = overfit
    planner = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig())
    gen = torch.Generator().manual_seed(0)
    cond_dim = planner.mcfg.global_cond_dim - planner.mcfg.step_embed_dim
    for k in (1, 3):
        x = torch.randn((k, planner.n, planner.mcfg.channels), generator=gen)
        cond = torch.randn((k, cond_dim), generator=gen)
        for ts in planner.scheduler.timesteps:
            with torch.no_grad():
                ref = planner.model(x, ts.expand(k), cond)
                out = planner._net(k)(x, ts.expand(k), cond)
            assert torch.allclose(out, ref, atol=1e-5), float((out - ref).abs().max())
    assert planner._net(1) is not planner.model and SamplerConfig(jit=False).jit is False


@pytest.mark.parametrize("steps", [1, 2, 5])
def test_ddim_schedules_start_where_configured(overfit, steps):
    """The batches' few-step DDIM starts at the last training step (trailing spacing); the first tries
    start at `first_start` (t = 30 by default: one real denoising step, neither a pass at t = 0, which
    leading spacing gives a 1-step schedule, nor the degenerate t = 99); starts a schedule cannot
    reach are refused."""
    root, _ = overfit
    planner = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(steps=steps, first_steps=steps, first_start=90))
    last = planner.mcfg.num_train_timesteps - 1
    ts = planner.scheduler.timesteps.tolist()
    assert len(ts) == steps and ts[0] == last and ts == sorted(ts, reverse=True)
    first = planner.first_scheduler.timesteps.tolist()
    assert len(first) == steps and first[0] == 90 and first == sorted(first, reverse=True) and first[-1] >= 0
    assert DiffusionPlanner(root / "m.pt", "one-hot").first_scheduler.timesteps.tolist() == [30]
    assert DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(first_start=-1)).first_scheduler.timesteps.tolist() == [last]
    with pytest.raises(ValueError, match="cannot start"):
        DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(first_steps=5, first_start=40))


def test_scene_features_describe_the_boxes_not_the_table():
    from pipeline.core.scene import Box
    from pipeline.task_sampler import TABLE

    box = Box((0.5, -0.2, 0.1), (0.05, 0.08, 0.1), (0.0, 0.0, float(np.sin(0.3)), float(np.cos(0.3))))  # yaw 0.6
    feats = enc.scene_features([TABLE, box]).reshape(enc.SCENE_SLOTS, enc.BOX_FEATURES)
    assert np.allclose(feats[0], [1, 0.5, -0.2, 0.1, 0.05, 0.08, 0.1, np.cos(1.2), np.sin(1.2)])
    assert not feats[1:].any()  # empty slots
    turned = Box(box.center, box.half_extents, (0.0, 0.0, float(np.sin(0.3 + np.pi / 2)), float(np.cos(0.3 + np.pi / 2))))
    assert np.allclose(enc.scene_features([turned]), enc.scene_features([box]))  # 180 degrees: the same box
    many = enc.scene_features([box] * (enc.SCENE_SLOTS + 2)).reshape(enc.SCENE_SLOTS, -1)
    assert many[:, 0].all()  # extra boxes beyond the slots are dropped, not an error


def test_scene_conditioned_model_trains_and_plans(overfit, tmp_path):
    """obstacle_cond: the boxes of each training row reach the network, the checkpoint remembers it,
    and planning feeds the task's boxes (a wrong conditioning width would fail the forward pass)."""
    root, _ = overfit
    arrays = load_arrays(root / "ds")
    assert arrays["scene"].shape == (len(arrays["t"]), enc.SCENE_SLOTS * enc.BOX_FEATURES)
    cfg = TrainConfig(steps=30, batch_size=8, warmup_steps=5, log_every=10, down_dims=(16, 32, 64),
                      val_fraction=0.5, threads=2, obstacle_cond=True)
    train("one-hot", root / "ds", tmp_path / "scene.pt", cfg, progress=False)
    _, mcfg, _, _ = load_checkpoint(tmp_path / "scene.pt")
    assert mcfg.obstacle_cond and mcfg.global_cond_dim == mcfg.step_embed_dim + 19 + 14 + 36
    from pipeline.core.tasks import Task
    from pipeline.task_sampler import TABLE

    planner = DiffusionPlanner(tmp_path / "scene.pt", "one-hot", SamplerConfig(candidates=2, batches=1))
    task = Task("x", arrays["start"][0], arrays["goal"][0], 1.0, [TABLE])
    raw = planner._denoise(task, 2)
    assert raw.shape == (2, planner.n, mcfg.channels) and np.all(np.isfinite(raw))
    vectors = planner._conditioning(task)[1]  # the slots follow payload code and endpoints, as trained
    cond = vectors["batch"]
    ends = planner.norm.normalize_q(np.vstack([task.start, task.goal])).astype(np.float32)
    by_hand = np.concatenate([enc.normalize(enc.one_hot(1.0)), *ends, enc.scene_features([TABLE])]).astype(np.float32)
    assert np.array_equal(cond, by_hand) and vectors["first"] is cond


def test_scene_blind_planning_conditioning_is_the_papers_bit_for_bit(overfit):
    """A scene-blind network plans on [payload code, start, goal], normalized, float32, bit for bit
    whatever boxes the task holds (it does not read them), so its plans are the same as before the
    set encoder: same conditioning, same random stream, same trajectory."""
    from pipeline.core.scene import Box
    from pipeline.task_sampler import TABLE

    root, _ = overfit
    arrays = load_arrays(root / "ds")
    planner = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(candidates=2, batches=1))
    task = Task("x", arrays["start"][0], arrays["goal"][0], 2.0, [TABLE, Box((0.5, 0.3, 0.4), (0.05, 0.1, 0.2))])
    ends, vectors = planner._conditioning(task)
    cond = vectors["batch"]
    norm_ends = planner.norm.normalize_q(np.vstack([task.start, task.goal])).astype(np.float32)
    by_hand = np.concatenate([enc.normalize(enc.one_hot(2.0)).astype(np.float32), *norm_ends])
    assert cond.dtype == np.float32 and np.array_equal(cond, by_hand) and vectors["first"] is cond and vectors["own"] is cond
    assert np.array_equal(ends[:, :7], norm_ends)
    blind = Task("x", task.start, task.goal, 2.0, [TABLE])
    assert np.array_equal(planner._conditioning(blind)[1]["batch"], cond)
    a = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(candidates=2, batches=1, seed=3))
    b = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(candidates=2, batches=1, seed=3))
    assert np.array_equal(a._denoise(task, 2, conditioning=(ends, dict.fromkeys(("first", "batch", "own"), by_hand))), b._denoise(task, 2))


def test_set_encoder_checkpoint_plans_with_the_tasks_boxes(overfit, tmp_path):
    """A checkpoint with `scene_encoder = "set"` (trained a few steps here) plans with the task's boxes:
    its conditioning is the scene-blind part followed by the network's own embedding of the task's box
    set, different for a different scene. `default_checkpoint` takes <encoding>-scene.pt only when it
    reads the box set, else <encoding>.pt; `supernominal plan --random-weights` plans with random weights."""
    from pipeline.cli import main
    from pipeline.core.scene import Box
    from pipeline.diffusion.conditioning import box_set_features
    from pipeline.diffusion.sampling import default_checkpoint
    from pipeline.task_sampler import TABLE

    root, _ = overfit
    small = dict(steps=5, batch_size=4, warmup_steps=1, log_every=5, down_dims=(16, 32), blocks=1, val_fraction=0.5)
    train("one-hot", root / "ds", tmp_path / "one-hot-scene.pt", TrainConfig(**small, scene_encoder="set"), progress=False)
    planner = DiffusionPlanner(tmp_path / "one-hot-scene.pt", "one-hot", SamplerConfig(candidates=2, batches=1))
    assert planner.mcfg.scene_encoder == "set"
    arrays = load_arrays(root / "ds")
    shelf = [TABLE, Box((0.5, 0.0, 0.3), (0.2, 0.3, 0.01))]
    task = Task("x", arrays["start"][0], arrays["goal"][0], 2.0, shelf)
    cond = planner._conditioning(task)[1]["batch"]
    with torch.no_grad():
        embedding = planner.model.encode_scene(torch.from_numpy(box_set_features(shelf)[None]),
                                               torch.ones(1, len(shelf), dtype=torch.bool))[0].numpy()
    blind_part = cond[:-planner.mcfg.scene_dim]
    assert cond.shape == (planner.mcfg.global_cond_dim - planner.mcfg.step_embed_dim,)
    assert np.allclose(cond[-planner.mcfg.scene_dim:], embedding, atol=1e-6)
    other = planner._conditioning(Task("x", task.start, task.goal, 2.0, [TABLE]))[1]["batch"]
    assert np.array_equal(other[:-planner.mcfg.scene_dim], blind_part) and not np.allclose(other, cond)
    planner.prepare()
    outcome = planner.plan(task, time.perf_counter() + 5)
    assert outcome.info["candidates"] >= 1
    # the default network: the scene model only when it reads the box set
    (tmp_path / "one-hot.pt").write_bytes((root / "m.pt").read_bytes())
    assert default_checkpoint("one-hot", tmp_path) == tmp_path / "one-hot-scene.pt"
    assert default_checkpoint("supported-range/one-hot", tmp_path) == tmp_path / "supported-range.pt"
    (tmp_path / "one-hot-scene.pt").write_bytes((root / "m.pt").read_bytes())  # scene-blind under that name
    assert default_checkpoint("one-hot", tmp_path) == tmp_path / "one-hot.pt"
    tasks = tmp_path / "tasks.json"
    assert main(["tasks", "--n", "1", "--seed", "8", "--out", str(tasks)]) == 0
    out = tmp_path / "random.parquet"
    args = ["plan", str(tasks), "--method", "diffusion-ddim", "--checkpoint", str(root / "m.pt"), "--budget", "0.5",
            "--random-weights", "4", "--out", str(out)]
    assert main(args) == 0 and pq.read_table(out).num_rows == 1
    assert main(["plan", str(tasks), "--method", "toppra-torque", "--random-weights", "4", "--out",
                 str(tmp_path / "x.parquet")]) == 2 and not (tmp_path / "x.parquet").exists()


def test_a_scene_models_batches_sample_with_its_x0_sibling(overfit, tmp_path):
    """`batch_network="auto"`: a scene model (set encoder) samples its batches with the first tries'
    network, its x0 sibling, with that network's conditioning and an x0 schedule; "own" keeps the
    noise predictor; a scene-blind network keeps its own (the paper's configuration); anything else is
    refused by name. `own_batches` adds batches of the noise predictor after the x0 ones, for a scene
    model only."""
    from pipeline.task_sampler import TABLE

    root, _ = overfit
    small = dict(steps=5, batch_size=4, warmup_steps=1, log_every=5, down_dims=(16, 32), blocks=1, val_fraction=0.5)
    for name, prediction in (("s.pt", "epsilon"), ("s-x0.pt", "sample")):
        train("one-hot", root / "ds", tmp_path / name, TrainConfig(**small, scene_encoder="set", prediction=prediction),
              progress=False)
    auto = DiffusionPlanner(tmp_path / "s.pt", "one-hot", SamplerConfig(candidates=2, batches=1))
    assert auto.batch_model is auto.first_model is not auto.model
    assert auto.scheduler.config.prediction_type == "sample" and len(auto.scheduler.timesteps) == 5
    arrays = load_arrays(root / "ds")
    task = Task("x", arrays["start"][0], arrays["goal"][0], 2.0, [TABLE])
    vectors = auto._conditioning(task)[1]
    assert vectors["batch"] is vectors["first"] and vectors["own"] is not vectors["batch"]  # one network for both tries; the noise predictor its own
    auto.prepare()
    assert auto._net(2) is auto._net(2, "first")
    assert auto.plan(task, time.perf_counter() + 5).info["candidates"] >= 1
    own = DiffusionPlanner(tmp_path / "s.pt", "one-hot", SamplerConfig(batch_network="own"))
    assert own.batch_model is own.model and own.scheduler.config.prediction_type == "epsilon"
    vectors = own._conditioning(task)[1]
    assert not np.allclose(vectors["batch"][-own.mcfg.scene_dim:], vectors["first"][-own.mcfg.scene_dim:])  # two set encoders
    # `own_batches`: after the x0 batches, batches of the noise predictor, exactly as "own" samples them
    after = DiffusionPlanner(tmp_path / "s.pt", "one-hot", SamplerConfig(own_batches=1, seed=3))
    own_seeded = DiffusionPlanner(tmp_path / "s.pt", "one-hot", SamplerConfig(batch_network="own", seed=3))
    assert after._own_batch_count() == 1 and after.own_scheduler.config.prediction_type == "epsilon"
    assert np.array_equal(after._denoise(task, 2, role="own"), own_seeded._denoise(task, 2))
    for extra in (0, 1):  # no first tries, no x0 batches: the noise predictor's batch is the only one
        only = DiffusionPlanner(tmp_path / "s.pt", "one-hot", SamplerConfig(candidates=2, first_tries=0, batches=0,
                                                                          own_batches=extra))
        assert (only.plan(task, time.perf_counter() + 5).info["candidates"] >= 1) == bool(extra)
    blind = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(own_batches=1))
    assert blind.batch_model is blind.model and blind.first_model is not blind.model
    assert blind._own_batch_count() == 0 and blind.own_scheduler is blind.scheduler  # its batches are its own
    first = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(batch_network="first"))
    assert first.batch_model is first.first_model and first.scheduler.config.prediction_type == "sample"
    with pytest.raises(ValueError, match="batch_network"):
        DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(batch_network="x0"))


def test_a_task_plans_the_same_alone_or_after_other_tasks():
    """Each plan draws its noise from the planner's seed and the task (`task_seed`): a task planned after
    others, by a planner that has planned them, gets the trajectory it gets planned first; another seed,
    another payload or another id of the same motion draw other noise."""
    from pipeline.core.tasks import load_tasks
    from pipeline.diffusion.sampling import task_seed

    tasks = [t.with_payload(3.0) for t in load_tasks(EVAL_TASKS)[:3]]
    deadline = lambda: time.perf_counter() + 30  # noqa: E731 - no plan here nears it

    def planned(seed: int, order):
        planner = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig(seed=seed))
        return [planner.plan(t, deadline()).trajectory for t in order][-1]

    alone, after = planned(0, tasks[2:]), planned(0, tasks)
    assert alone is not None and np.array_equal(alone.q, after.q) and np.array_equal(alone.t, after.t)
    assert not np.array_equal(planned(1, tasks[2:]).q, alone.q)
    seeds = {task_seed(0, tasks[2]), task_seed(1, tasks[2]), task_seed(0, tasks[2].with_payload(6.0)),
             task_seed(0, dataclasses.replace(tasks[2], id="other"))}
    assert len(seeds) == 4 and task_seed(0, tasks[2]) == task_seed(0, dataclasses.replace(tasks[2]))


def test_no_candidate_is_judged_after_the_deadline():
    """The first try is judged whatever the deadline; after it, no candidate whose acceptance would start
    past the deadline is judged, so a plan ends about one acceptance after its deadline, not after the
    rest of the batch the deadline fell in (here every acceptance takes 20 ms and refuses)."""
    from pipeline.core.tasks import load_tasks

    task = load_tasks(EVAL_TASKS)[0].with_payload(3.0)
    planner = DiffusionPlanner(SHIPPED, "one-hot", SamplerConfig())
    planner.prepare()
    starts = []

    def refuse(task, candidate, clearance_m):
        starts.append(time.perf_counter())
        time.sleep(0.02)
        return "refused"

    planner.refiner.accept = refuse
    assert planner.plan(task, time.perf_counter() - 1.0).trajectory is None and len(starts) == 1
    starts.clear()
    deadline = time.perf_counter() + 0.3
    outcome = planner.plan(task, deadline)
    assert outcome.trajectory is None and len(starts) > planner.cfg.first_tries  # batches were judged
    assert max(starts) < deadline


def test_paths_past_a_position_limit_are_clipped_and_derived_again(overfit):
    """Samples whose projected positions leave the joint range (here joint 4 pushed above its upper
    limit mid-path) come back inside it, still consistent (SPEC 6.4 holds after the time scaling)."""
    from pipeline.core.robot import Q_MAX, Q_MIN
    from pipeline.core.tasks import Task
    from pipeline.task_sampler import TABLE

    root, _ = overfit
    arrays = load_arrays(root / "ds")
    task = Task("x", arrays["start"][0], arrays["goal"][0], 2.0, [TABLE])
    cfg = dict(screen_collisions=False, repair_steps=0)
    raw = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(refine=RefineConfig(**cfg)))._denoise(task, 4)
    n = raw.shape[1]
    bump = np.linspace(task.start, task.goal, n)
    lift = Q_MAX[3] + 0.3 - min(task.start[3], task.goal[3])
    bump[:, 3] += lift * np.sin(np.linspace(0.0, np.pi, n)) ** 2  # joint 4 past its upper limit mid-path
    raw[..., :7] = bump
    raw[..., 7:14] = np.gradient(bump, 1.0 / (n - 1), axis=0)  # consistent derivatives: the projection keeps it
    raw[..., 14:21] = np.gradient(raw[0, :, 7:14], 1.0 / (n - 1), axis=0)

    def excess(planner):
        trajs = [tr for tr in refined(planner, task, raw.copy()) if not isinstance(tr, str)]
        assert len(trajs) == 4
        return trajs, max(float(np.max(np.maximum(tr.q - Q_MAX, Q_MIN - tr.q))) for tr in trajs)

    _, before = excess(DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(refine=RefineConfig(limit_passes=0, **cfg))))
    trajs, after = excess(DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(refine=RefineConfig(**cfg))))
    assert before > 0.1 and after <= 0.0, (before, after)
    validator = Validator()
    for tr in trajs:
        v = validator.check(task, tr.t, tr.q, tr.qd, tr.qdd)
        assert v.valid or v.condition >= 6, v


def test_onednn_setting_is_scoped_to_the_network(overfit):
    """The sampler turns oneDNN convolutions off around its network passes only: the process-wide
    setting is what it was before, after sampling with either choice."""
    from pipeline.core.tasks import Task
    from pipeline.task_sampler import TABLE

    root, _ = overfit
    arrays = load_arrays(root / "ds")
    task = Task("x", arrays["start"][0], arrays["goal"][0], 2.0, [TABLE])
    before = torch.backends.mkldnn.enabled
    for choice in (False, True):
        raw = DiffusionPlanner(root / "m.pt", "one-hot", SamplerConfig(mkldnn=choice))._denoise(task, 2)
        assert raw.shape[0] == 2 and np.all(np.isfinite(raw))
        assert torch.backends.mkldnn.enabled == before


def test_static_torque_repair_moves_the_wrist_before_the_shoulder():
    """A straight joint-space path whose middle cannot hold 9 kg at rest (the wrist at 1.8x its limit)
    is brought under 0.985 x the limits (a threshold the endpoints keep below) by a few Gauss-Newton steps, mostly of the wrist
    (the repair's joint metric; with equal weights the shoulder moved as far as the wrist, 0.3 rad);
    the endpoints and the states that were already inside stay put."""
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.core.robot import TAU_MAX
    from pipeline.core.tasks import Task
    from pipeline.refine import repair_static_torque
    from pipeline.task_sampler import TABLE

    start = np.array([-0.3269, -0.1707, -0.375, -2.6584, -0.1037, 2.4966, 0.8852])
    goal = np.array([-2.6095, -1.7628, 1.384, -1.403, 1.7936, 1.4224, -1.2976])
    task = Task("repair", start, goal, 9.0, [TABLE])
    dynamics = PayloadDynamics()
    q = np.linspace(start, goal, 64)[None]
    tau = dynamics.static_torque(q[0], 9.0)
    scale = 0.985
    over = np.any(np.abs(tau) > scale * TAU_MAX, axis=1)
    assert np.max(np.abs(tau) / TAU_MAX) > 1.7 and over.sum() > 10
    repaired = repair_static_torque(q, task, tau[None], dynamics, RefineConfig(repair_steps=6, repair_limit_scale=scale))[0]
    after = np.abs(dynamics.static_torque(repaired, 9.0)) / TAU_MAX
    assert np.max(after) <= scale, np.max(after)
    assert np.array_equal(repaired[~over], q[0][~over])  # the endpoints among them
    moved = np.max(np.abs(repaired - q[0]), axis=0)
    assert moved[:2].max() < 0.5 * moved[4:].max(), moved
    with pytest.raises(ValueError, match="repair_joint_weights"):
        RefineConfig(repair_joint_weights=(1.0, 0.0, 1.0))
