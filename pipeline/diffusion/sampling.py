"""Planning with the trained diffusion model: DDPM / DDIM sampling through diffusers schedulers
(trailing timestep spacing), inpainting of start and goal, joint-limit clamping, collision guidance,
then the steps that turn a sample into a trajectory a robot can execute:

1. projection onto the integration and boundary constraints (`core.projection`), in normalized time,
   with the derivatives re-derived from the projected positions and projected again (paths pushed
   past a joint limit clipped and derived again);
2. a static-torque repair of the paths that cannot hold the payload at rest somewhere inside;
3. a collision screen of the path (SPEC 6.7 on the positions, which the time scaling leaves alone;
   remembered, so the validator does not repeat it); in the batches, the colliding paths are then moved
   out of collision by covariant gradient descent on the sphere model's penetration (CHOMP's smoothed
   gradient, `SamplerConfig.avoid_steps`) and screened again;
4. one uniform time scaling: the duration is the model's own (its log-duration channel) unless
   velocity, acceleration or torque at the target payload need more (`core.retime.minimal_duration`).

`DiffusionPlanner.plan` escalates, cheapest first: single-sample unguided tries with few steps (through
the checkpoint's sibling network that predicts the clean trajectory, `<name>-x0.pt`, when there is one),
then guided best-of-K batches; every candidate is validated and the first valid one returned. The
first tries' default schedule is a single DDIM step to alpha_bar = 1, whose update is the clipped x0
prediction: the planner confirms that against diffusers' own step when it is built, then applies it
directly (`_single_step_is_clipped_x0`).
"""

from __future__ import annotations

import contextlib
import functools
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.projection import project_profile, project_rederived, rederive_profile
from pipeline.core.retime import minimal_duration
from pipeline.core.robot import Q_MAX, Q_MIN, TAU_MAX
from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator, first_collision
from pipeline.diffusion.checkpoint import load_checkpoint
from pipeline.diffusion.encodings import base_encoding, inference_encoding, normalize, scene_features
from pipeline.planners.base import PlanOutcome, Planner, Trajectory, endpoint_payload_failure

DEFAULT_MODELS = Path(__file__).resolve().parents[2] / "models"
STATIC_TORQUE_FAILURE = "static torque above the limit along the sampled path"
REPAIR_LIMIT_SCALE = 0.985  # the static-torque repair works on the excess above this fraction of the limits
# (0.97 with the earlier fixed-step repair)


@contextlib.contextmanager
def _mkldnn(enabled: bool):
    """torch.backends.mkldnn.enabled for one block, restored after (torch's own `flags` context also
    resets TF32 settings and warns on CPU builds)."""
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = enabled
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


@functools.lru_cache(maxsize=32)
def _payload_code(encoding: str, payload_kg: float) -> np.ndarray:
    """The network's normalized payload encoding, float32 (a handful of payloads per run; read-only)."""
    code = np.asarray(normalize(inference_encoding(encoding, payload_kg)), dtype=np.float32)
    code.flags.writeable = False
    return code


@dataclass
class SamplerConfig:
    scheduler: str = "ddim"  # ddim | ddpm
    steps: int | None = None  # steps of the best-of-K batches: default 5 for DDIM, 25 for DDPM (the paper's)
    first_steps: int | None = None  # steps of the first single-sample tries: default 1 for DDIM (latency), DDPM as `steps`
    timestep_spacing: str = "trailing"  # diffusers' spacing of the batches' schedule: "trailing" starts it at
    # the last training step t=99, "leading" 5 DDIM steps at t=80
    first_start: int | None = None  # timestep the first tries' schedule starts at: default 30 for DDIM,
    # -1 = the spacing's own (DDPM's default: its 25 ancestral steps start near the end).
    # The pure noise they start from is denoised as if it were x_t at this step. At t=99 (alpha_bar 2.4e-7)
    # epsilon prediction gives x0 = (x - sqrt(1 - alpha_bar) eps) / sqrt(alpha_bar): any error in eps is
    # amplified 2,000x and the clipped sample is noise. Valid first samples at 3 / 6 / 9 kg, two seeds, of
    # 200 / 144 / 78 (benchmarks/first_try.py): from t = 99 133 / 75 / 33, t = 60 147 / 101 / 50, t = 30
    # 150 / 106 / 52. models/one-hot-x0.pt (the first tries' network by default), which predicts x0 and has no
    # such amplification: t = 99 168 / 112 / 61, t = 60 174 / 116 / 61, t = 30 176 / 115 / 62
    candidates: int = 8  # K samples per batch (best-of-K)
    batches: int = 8  # batches of K tried before giving up (within the time budget)
    first_batch: int = 1  # size of the first tries: single samples, at batch-1 latency (0 = skip them)
    first_tries: int = 2  # first tries before the batches: most tasks end here (the network's batch-1 pass
    # takes 1.3 ms, batch 2 4.2 ms: two sequential singles are the cheapest best-of-2)
    guidance_beta: float = 0.05  # collision-guidance step on normalized positions
    first_guidance: bool = False  # guide the first tries too (measured: no more valid first samples, 2.4 ms slower)
    guidance_margin_m: float = 0.02
    torque_beta: float = 0.0  # torque-guidance step (0 = off): pushes samples inside the torque limits
    torque_static_only: bool = True  # guide on the static (gravity + payload) torque only
    repair_steps: int = 30  # Gauss-Newton steps on the sampled path's static torque excess (0 = off)
    repair_overshoot: float = 1.5  # each step this many times the linearized step to the threshold
    repair_step_rad: float = 0.3  # largest joint change of a state per repair step
    repair_joint_weights: tuple[float, ...] = (0.1, 0.1, 0.3, 0.3, 1.0, 1.0, 1.0)  # how readily each joint
    # moves in the repair (the metric W^-1 of its steps): a shoulder step swings the hand about 3x as far
    # as a wrist step. Valid first samples at 9 kg, 3 seeds x 39 tasks: 84 of 117 with these, 66 with
    # equal weights (which bent the elbow and put the fingers into the table); 6 kg 164 / 163 of 216
    limit_scale: float = 0.995  # fraction of the limits the time scaling aims at
    time_scaling_rounds: int = 3  # grid rounds of the time scaling's search (each 8x finer): durations at most
    # 0.2% above the shortest (6 rounds: 4e-6), 0.06 ms a 9 kg try sooner
    project: bool = True
    rederive: bool = True  # after the projection, derivatives from the projected positions, projected again
    limit_passes: int = 3  # then paths past a position limit clipped and derived again, at most this often
    retime: bool = True
    screen_collisions: bool = True  # check each candidate's path for collisions before timing it
    avoid_steps: int = 60  # steps of the batches' collision avoidance (0 = off): a candidate whose path
    # collides descends the sphere model's penetration (`guidance_margin_m`) along the covariant gradient
    # (CHOMP's: the gradient smoothed by the inverse of the paths' squared second differences, so a step
    # bends the whole path, not single states) until its re-derived path is free (checked exactly) or the
    # steps run out. The guidance inside the denoising pushes single rows of a noise-like sample, which the
    # projection then averages away (guidance_beta 0.05 to 0.5 gave identical results)
    avoid_step_rad: float = 0.03  # largest joint change of any state per avoidance step
    avoid_check_every: int = 10  # re-derivation and exact collision check of the paths still moving, every this many steps
    first_checkpoint: str = "auto"  # network of the first tries: "auto" = the checkpoint's sibling
    # <name>-x0.pt when there is one (a network that predicts the clean trajectory: its samples are the data's
    # own, mostly near-straight paths, valid first more often: 176 / 115 / 62 of 200 / 144 / 78 at 3 / 6 / 9 kg
    # against 150 / 106 / 52), "" = the planner's own network, or a path. The batches always use the planner's
    # own network, whose noise-like samples explore (README, "What carries the success").
    seed: int = 0
    jit: bool = True  # run the network as a frozen TorchScript trace (one per batch size): 1.2 ms against 2.3 ms eager
    mkldnn: bool = False  # oneDNN convolutions: measured slower at these sizes (batch 8: 11.8 ms a pass against
    # 7.7 ms with PyTorch's own im2col convolution; batch 1 takes the latter either way)

    @property
    def n_steps(self) -> int:
        return self.steps or (5 if self.scheduler == "ddim" else 25)

    @property
    def n_first_steps(self) -> int:
        return self.first_steps or (1 if self.scheduler == "ddim" else self.n_steps)

    @property
    def first_start_step(self) -> int | None:
        if self.first_start is None:
            return 30 if self.scheduler == "ddim" else None
        return None if self.first_start < 0 else self.first_start


@functools.lru_cache(maxsize=4)
def _covariant_metric(n: int) -> torch.Tensor:
    """CHOMP's smoothing of a gradient on the N - 2 interior states of a path: the inverse of the
    squared second-difference matrix (endpoints fixed), scaled to a largest entry of 1."""
    second = np.zeros((n, n))
    for i in range(1, n - 1):
        second[i, i - 1:i + 2] = (1.0, -2.0, 1.0)
    inv = np.linalg.inv((second.T @ second)[1:-1, 1:-1] + 1e-3 * np.eye(n - 2))
    return torch.tensor(inv / np.abs(inv).max(), dtype=torch.float32)


class DiffusionPlanner(Planner):
    def __init__(self, checkpoint: str | Path | None = None, encoding: str = "one-hot",
                 config: SamplerConfig | None = None, time_budget_s: float = 10.0):
        from diffusers import DDIMScheduler, DDPMScheduler

        self.encoding = encoding
        self.cfg = config or SamplerConfig()
        if self.cfg.scheduler not in ("ddim", "ddpm"):
            raise ValueError(f"scheduler must be ddim or ddpm, got {self.cfg.scheduler!r}")
        path = Path(checkpoint) if checkpoint else DEFAULT_MODELS / f"{base_encoding(encoding)}.pt"
        self.model, self.mcfg, self.norm, self.record = load_checkpoint(path)
        if base_encoding(self.mcfg.encoding) != base_encoding(encoding):
            raise ValueError(f"checkpoint {path} was trained for encoding {self.mcfg.encoding!r}, not {encoding!r}")
        self.name = f"diffusion-{self.cfg.scheduler}/{encoding}"
        self.time_budget_s = time_budget_s
        kw = dict(num_train_timesteps=self.mcfg.num_train_timesteps, beta_schedule=self.mcfg.beta_schedule,
                  prediction_type=self.mcfg.prediction, clip_sample=True, timestep_spacing=self.cfg.timestep_spacing)
        make = DDIMScheduler if self.cfg.scheduler == "ddim" else DDPMScheduler
        self.scheduler = make(**kw)  # the batches
        self.scheduler.set_timesteps(self.cfg.n_steps)
        self.first_model, first_prediction = self._first_network(path)
        self.first_scheduler = make(**{**kw, "prediction_type": first_prediction,
                                       **self._starting_at(self.cfg.first_start_step, self.cfg.n_first_steps)})
        self.first_scheduler.set_timesteps(self.cfg.n_first_steps)
        self.dynamics = PayloadDynamics()
        self.validator = Validator(self.dynamics)
        self.torch_panda = TorchPanda(torch.float32)
        self._repair_metric = np.asarray(self.cfg.repair_joint_weights, dtype=float)
        if self._repair_metric.shape != (7,) or not np.all(self._repair_metric > 0):
            raise ValueError(f"repair_joint_weights must be 7 positive numbers, got {self.cfg.repair_joint_weights!r}")
        self._torch_dyn = None
        self.generator = torch.Generator().manual_seed(self.cfg.seed)
        self._nets: dict[tuple[bool, int], torch.nn.Module] = {}  # (the first tries' own network?, batch size)
        n = self.mcfg.horizon
        self.n = n
        lo, hi = self.norm.lo, self.norm.hi
        self._zero_n = (2.0 * (0.0 - lo[7:21]) / (hi[7:21] - lo[7:21]) - 1.0).astype(np.float32)
        self._qlo_n = self.norm.normalize_q(Q_MIN).astype(np.float32)
        self._qhi_n = self.norm.normalize_q(Q_MAX).astype(np.float32)
        self._first_step_is_clipped_x0 = self._single_step_is_clipped_x0(self.first_scheduler)
        self._q_scale = torch.tensor(0.5 * (hi[:7] - lo[:7]), dtype=torch.float32)
        # typical magnitudes of q, q', q'' for the projection weights
        self._scales = tuple(float(np.mean(0.5 * (hi[a:b] - lo[a:b]))) for a, b in ((0, 7), (7, 14), (14, 21)))

    def _single_step_is_clipped_x0(self, scheduler) -> bool:
        """True when `scheduler`'s schedule is one DDIM step from a network that predicts x0, ending
        at alpha_bar = 1 (diffusers' `set_alpha_to_one`): its update x_prev = sqrt(alpha_bar_prev) x0 +
        sqrt(1 - alpha_bar_prev - sigma^2) eps is then x0 itself, clipped to [-1, 1] (the first tries'
        default, which then skip the step's two dozen tensor operations). Decided by running diffusers'
        own step once on random inputs and requiring the clipped x0 bit for bit."""
        from diffusers import DDIMScheduler

        if not isinstance(scheduler, DDIMScheduler) or len(scheduler.timesteps) != 1:
            return False
        if scheduler.config.prediction_type != "sample" or not scheduler.config.clip_sample:
            return False
        gen = torch.Generator().manual_seed(0)
        x, pred = (3.0 * torch.randn((2, self.n, self.mcfg.channels), generator=gen) for _ in range(2))
        step = scheduler.step(pred.clone(), scheduler.timesteps[0], x, return_dict=False)[0]
        return bool(torch.equal(step, pred.clamp(-1.0, 1.0)))

    def _starting_at(self, start: int | None, steps: int) -> dict:
        """Scheduler settings whose `steps`-step schedule starts at timestep `start`: diffusers' leading
        spacing (t = k * T // steps) shifted by `steps_offset`."""
        if start is None:
            return {}
        ratio = self.mcfg.num_train_timesteps // steps
        offset = start - (steps - 1) * ratio
        if not 0 <= offset or not start < self.mcfg.num_train_timesteps:
            raise ValueError(f"a {steps}-step schedule cannot start at timestep {start} "
                             f"(needs {(steps - 1) * ratio} <= start < {self.mcfg.num_train_timesteps})")
        return {"timestep_spacing": "leading", "steps_offset": offset}

    def _first_network(self, path: Path) -> tuple[torch.nn.Module, str]:
        """The first tries' network (`SamplerConfig.first_checkpoint`) and what it predicts. It must read
        the same conditioning and normalization as the planner's own."""
        choice = self.cfg.first_checkpoint
        first = path.with_name(f"{path.stem}-x0.pt") if choice == "auto" else (Path(choice) if choice else None)
        if first is None or (choice == "auto" and not first.exists()) or first.resolve() == path.resolve():
            return self.model, self.mcfg.prediction
        model, mcfg, norm, _ = load_checkpoint(first)
        same = (base_encoding(mcfg.encoding) == base_encoding(self.mcfg.encoding) and mcfg.horizon == self.mcfg.horizon
                and mcfg.channels == self.mcfg.channels and mcfg.global_cond_dim == self.mcfg.global_cond_dim
                and np.allclose(norm.lo, self.norm.lo) and np.allclose(norm.hi, self.norm.hi))
        if not same:
            raise ValueError(f"first-try checkpoint {first} does not match {path} (encoding, horizon, channels, "
                             f"conditioning and normalization must be the same)")
        return model, mcfg.prediction

    def randomize_weights(self, seed: int = 0, std: float = 0.05) -> None:
        """Both networks' weights drawn from N(0, std^2) (torch's global generator seeded with `seed`):
        the same pipeline around untrained networks, the measure of what training adds
        (`benchmarks/first_try.py --untrained`, `benchmarks/latency.py --levers`, a test). Frozen
        traces of the trained weights are dropped."""
        torch.manual_seed(seed)
        networks = [self.model] if self.first_model is self.model else [self.model, self.first_model]
        for network in networks:
            for prm in network.parameters():
                torch.nn.init.normal_(prm, std=std)
        self._nets.clear()

    def prepare(self) -> None:
        torch.set_num_threads(1)  # one intra-op thread: latency is per-op overhead, and it never oversubscribes
        if self.cfg.first_batch:
            self._net(self.cfg.first_batch, first=True)
        if self.cfg.candidates:
            self._net(self.cfg.candidates)

    def _net(self, k: int, first: bool = False):
        """The network for batches of k (the first tries' one with `first`): the module itself, or its
        frozen TorchScript trace (built once per network and batch size, outside any timed planning when
        `prepare` ran)."""
        model = self.first_model if first else self.model
        if not self.cfg.jit:
            return model
        key = (model is not self.model, k)  # one trace per network: without a sibling both are the same
        if key not in self._nets:
            example = (torch.zeros(k, self.n, self.mcfg.channels), torch.zeros(k, dtype=torch.long),
                       torch.zeros(k, self.mcfg.global_cond_dim - self.mcfg.step_embed_dim))
            # TorchScript is deprecated in favour of torch.compile, whose first call compiles C++ for tens
            # of seconds: too slow for a command that plans one task. If tracing ever fails, run eager.
            try:
                with torch.no_grad(), warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    self._nets[key] = torch.jit.freeze(torch.jit.trace(model.eval(), example, check_trace=False))
            except Exception as exc:  # noqa: BLE001 - any tracing failure leaves the exact eager module
                warnings.warn(f"TorchScript tracing failed ({type(exc).__name__}: {exc}); running the network eager")
                self._nets[key] = model
        return self._nets[key]

    # ------------------------------------------------------------------ sampling
    def _inpaint(self, x: torch.Tensor, ends: np.ndarray) -> torch.Tensor:
        """In place: start and goal at rest at both ends (`ends`: (2, 21) normalized q, q', q''), then
        every position clamped to the joint limits (through x's numpy view: a tensor without gradient
        shares its memory)."""
        xn = x.numpy()
        xn[:, [0, -1], :21] = ends
        np.clip(xn[:, :, :7], self._qlo_n, self._qhi_n, out=xn[:, :, :7])
        return x

    def _conditioning(self, task: Task) -> tuple[np.ndarray, np.ndarray]:
        """The task's inpainted rows (2, 21: normalized start and goal at rest) and the network's
        conditioning vector (D,), float32 numpy (a plan's few small arrays are built in numpy: each torch
        op costs several microseconds warm, and more than twice that when the plan starts cold)."""
        start_n, goal_n = self.norm.normalize_q(np.vstack([task.start, task.goal])).astype(np.float32)
        ends = np.zeros((2, 21), dtype=np.float32)
        ends[:, :7] = (start_n, goal_n)
        ends[:, 7:] = self._zero_n
        parts = [_payload_code(self.encoding, float(task.payload_kg))]
        if self.mcfg.endpoint_cond:
            parts += [start_n, goal_n]
        if self.mcfg.obstacle_cond:
            parts.append(np.asarray(scene_features(task.obstacles), dtype=np.float32))
        return ends, np.concatenate(parts)

    @torch.no_grad()  # not inference_mode: the guidance steps take gradients inside
    def _denoise(self, task: Task, k: int, guide: bool = True, first: bool = False,
                 conditioning: tuple | None = None) -> np.ndarray:
        ends, cond = conditioning or self._conditioning(task)
        cond = torch.from_numpy(np.repeat(cond[None], k, axis=0))  # a stride-0 batch costs the frozen network 0.3 ms a pass
        x = torch.randn((k, self.n, self.mcfg.channels), generator=self.generator)
        x = self._inpaint(x, ends)
        guided = guide and self.cfg.guidance_beta > 0 and len(task.obstacles) > 0  # no boxes, nothing to avoid
        boxes = boxes_tensor(list(task.obstacles)) if guided else None
        net = self._net(k, first)
        scheduler = self.first_scheduler if first else self.scheduler
        clipped_x0 = first and self._first_step_is_clipped_x0
        for ts in scheduler.timesteps:
            with _mkldnn(self.cfg.mkldnn):
                pred = net(x, ts.expand(k), cond)  # the noise or x0, as the scheduler's prediction_type says
            if clipped_x0:  # diffusers' step, which this schedule reduces to (checked when the planner is built)
                x = pred.clamp_(-1.0, 1.0)
            else:
                x = scheduler.step(pred, ts, x, generator=self.generator, return_dict=False)[0]
            if boxes is not None:
                x = self._guide(x, boxes)
            if self.cfg.torque_beta > 0:
                x = self._guide_torque(x, task.payload_kg)
            x = self._inpaint(x, ends)
        return self.norm.unnormalize(x.numpy().astype(np.float64))

    def _guide(self, x: torch.Tensor, boxes) -> torch.Tensor:
        with torch.enable_grad():
            qn = x[:, :, :7].clone().requires_grad_(True)
            q = (qn + 1.0) * self._q_scale + torch.tensor(self.norm.lo[:7], dtype=torch.float32)
            cost = collision_cost(self.torch_panda, q, boxes, self.cfg.guidance_margin_m).sum()
            (grad,) = torch.autograd.grad(cost, qn)
        x = x.clone()
        x[:, :, :7] -= self.cfg.guidance_beta * grad.clamp(-10.0, 10.0)
        return x

    def _guide_torque(self, x: torch.Tensor, payload_kg: float) -> torch.Tensor:
        """Gradient step on the torque-limit violation at the target payload, evaluated with the
        sample's own duration; its static part pulls the path into configurations that can hold
        the payload, which no time scaling can fix afterwards."""
        from pipeline.core.torch_dynamics import torque_violation_cost

        if self._torch_dyn is None:
            from pipeline.core.torch_dynamics import TorchPayloadDynamics

            self._torch_dyn = TorchPayloadDynamics(torch.float32)
        lo = torch.tensor(self.norm.lo, dtype=torch.float32)
        span = torch.tensor(self.norm.hi - self.norm.lo, dtype=torch.float32)
        with torch.enable_grad():
            xn = x.clone().requires_grad_(True)
            raw = (xn + 1.0) * 0.5 * span + lo
            q = raw[..., :7]
            if self.cfg.torque_static_only:  # gravity + payload at rest: what no time scaling can fix
                zero = torch.zeros_like(q)
                cost = torque_violation_cost(self._torch_dyn, q, zero, zero, torch.ones(q.shape[0]), payload_kg,
                                             limit_scale=0.95).sum()
            else:
                dur = torch.exp(raw[..., 21].mean(dim=-1))
                cost = torque_violation_cost(self._torch_dyn, q, raw[..., 7:14], raw[..., 14:21], dur,
                                             payload_kg, limit_scale=0.95).sum()
            (grad,) = torch.autograd.grad(cost, xn)
        return x - self.cfg.torque_beta * grad.clamp(-10.0, 10.0)

    # ------------------------------------------------------------------ to trajectories
    def _repair(self, q: np.ndarray, task: Task, tau: np.ndarray) -> np.ndarray:
        """Move the interior states of each sampled path (B, N, 7) whose static torque (gravity and
        payload at rest, `tau` from the caller's check) exceeds REPAIR_LIMIT_SCALE x the limits, until
        none does: a path that cannot hold the payload at rest cannot be made valid by slowing down.
        Each step is a Gauss-Newton step per state on r = ||excess / tau_max|| in the metric
        `repair_joint_weights` (the smallest weighted step that would zero r if the torque were linear
        in q), lengthened by `repair_overshoot` and at most `repair_step_rad` on any joint: two steps at
        9 kg where a fixed 0.1 rad gradient step took four (repair 0.54 -> 0.41 ms a 9 kg try).
        (The same with the sphere-model obstacle penetration added made results worse: 26/30 against
        29/30 valid at 3 kg, by pushing paths into self-collision, which the spheres do not model; as
        a second chance for colliding candidates only, it cost seconds and rescued none.)"""
        m = float(task.payload_kg)
        q = np.array(q, dtype=float)
        flat = q.reshape(-1, 7)  # a view: rows of flat are states of q
        tau = np.array(tau, dtype=float).reshape(-1, 7)
        inside = np.ones(q.shape[:2], dtype=bool)
        inside[:, [0, -1]] = False  # the task fixes the endpoints
        inside = inside.reshape(-1, 1)
        for step in range(self.cfg.repair_steps):
            excess = np.maximum(np.abs(tau) - REPAIR_LIMIT_SCALE * TAU_MAX, 0.0) * inside
            rows = np.flatnonzero(excess.any(axis=1))
            if len(rows) == 0:
                break
            # f = sum_j (excess_j / tau_max_j)^2 = r^2; its gradient g is the static torque's Jacobian
            # applied to the weights, and the step -r W^-1 grad r / (grad r . W^-1 grad r) = -2 f W^-1 g / (g . W^-1 g)
            e = excess[rows]
            weight = 2.0 * e * np.sign(tau[rows]) / TAU_MAX**2
            grad = self.dynamics.static_torque_gradient(flat[rows], weight, m, tau[rows])
            f = np.sum((e / TAU_MAX) ** 2, axis=1, keepdims=True)
            w_grad = self._repair_metric * grad
            dq = self.cfg.repair_overshoot * 2.0 * f * w_grad / np.maximum(np.sum(grad * w_grad, axis=1, keepdims=True), 1e-300)
            dq *= np.minimum(1.0, self.cfg.repair_step_rad / np.maximum(np.abs(dq).max(axis=1, keepdims=True), 1e-300))
            flat[rows] = np.clip(flat[rows] - dq, Q_MIN, Q_MAX)
            if step + 1 < self.cfg.repair_steps:  # only the states that moved change their torque
                tau[rows] = self.dynamics.static_torque(flat[rows], m)
        return q

    def _avoid(self, q: np.ndarray, task: Task, deadline: float = np.inf):
        """The paths q (B, N, 7) moved out of collision where the descent finds a way (`avoid_steps`),
        as re-derived profiles (q, q', q''): covariant gradient steps on the sphere model's penetration
        of the boxes, each scaled so that no joint of any state moves more than `avoid_step_rad`,
        endpoints fixed, positions clamped to the joint limits. Every `avoid_check_every` steps the
        paths are re-derived (`_rederived`, which moves positions slightly) and those whose re-derived
        path is free (SPEC 6.7, exact) stop moving. Stops early at `deadline` (time.perf_counter)."""
        q = np.array(q, dtype=float)
        if self.cfg.avoid_steps == 0:  # the planner never asks; a direct call stays well defined
            return self._rederived(task, q)
        out = [np.empty_like(q) for _ in range(3)]
        boxes = boxes_tensor(list(task.obstacles))
        smooth = _covariant_metric(self.n)
        lo, hi = torch.tensor(Q_MIN, dtype=torch.float32), torch.tensor(Q_MAX, dtype=torch.float32)
        active = np.arange(len(q))
        inner = torch.tensor(q[:, 1:-1], dtype=torch.float32)
        ends = torch.tensor(q[:, [0, -1]], dtype=torch.float32)
        for step in range(self.cfg.avoid_steps):
            with torch.enable_grad():
                x = inner[active].requires_grad_(True)
                path = torch.cat([ends[active, :1], x, ends[active, 1:]], dim=1)
                cost = collision_cost(self.torch_panda, path, boxes, self.cfg.guidance_margin_m).sum()
                (grad,) = torch.autograd.grad(cost, x)
            move = torch.einsum("ij,bjk->bik", smooth, grad)
            move *= self.cfg.avoid_step_rad / move.abs().amax(dim=(1, 2), keepdim=True).clamp(min=1e-12)
            inner[active] = torch.maximum(torch.minimum(x.detach() - move, hi), lo)
            last = step + 1 == self.cfg.avoid_steps or time.perf_counter() >= deadline
            if last or (step + 1) % self.cfg.avoid_check_every == 0:
                q[active, 1:-1] = inner[active].numpy()
                profiles = self._rederived(task, q[active])
                for o, p in zip(out, profiles):
                    o[active] = p
                active = active[[first_collision(task, path) >= 0 for path in profiles[0]]]
                if len(active) == 0 or last:
                    break
        return tuple(out)

    def to_trajectories(self, task: Task, raw: np.ndarray, avoid_until: float | None = None) -> Iterator[Trajectory | str]:
        """The candidates of a sampled batch as trajectories, in order, or why a candidate was dropped:
        projection and the repair run on the whole batch at once; each candidate's path is screened for
        collisions (SPEC 6.7, remembered for the validator) and timed only when the caller reaches it.
        With `avoid_until` (a time.perf_counter deadline) the colliding candidates come last, moved out of
        collision by `_avoid` first."""
        q, dq, ddq, log_t = raw[..., :7], raw[..., 7:14], raw[..., 14:21], raw[..., 21]
        durations = np.exp(np.mean(log_t, axis=-1))
        if self.cfg.project:
            project = project_rederived if self.cfg.rederive else project_profile  # the first is both in one product
            q, dq, ddq = project(q, dq, ddq, task.start, task.goal, self._scales)
            if self.cfg.rederive:
                for _ in range(self.cfg.limit_passes):  # paths the projection pushed past a joint limit:
                    out = np.flatnonzero(((q < Q_MIN) | (q > Q_MAX)).any(axis=(1, 2)))  # clip, derive again
                    if len(out) == 0:
                        break
                    q, dq, ddq = q.copy(), dq.copy(), ddq.copy()
                    q[out], dq[out], ddq[out] = self._rederived(task, np.clip(q[out], Q_MIN, Q_MAX))
        if self.cfg.repair_steps:
            q, dq, ddq = self._repaired_profiles(task, q, dq, ddq)
        if avoid_until is None or not self.cfg.avoid_steps or not len(task.obstacles):
            return (self._timed(task, q[i], dq[i], ddq[i], durations[i]) for i in range(len(q)))
        return self._avoiding(task, q, dq, ddq, durations, avoid_until)

    def _avoiding(self, task: Task, q, dq, ddq, durations, deadline: float) -> Iterator[Trajectory | str]:
        """`to_trajectories` with collision avoidance: the candidates whose path is free first, then,
        only when none of them was taken, the colliding ones moved out of collision (`_avoid`)."""
        colliding = []
        for i in range(len(q)):
            if first_collision(task, q[i]) >= 0:
                colliding.append(i)
            else:
                yield self._timed(task, q[i], dq[i], ddq[i], durations[i])
        if colliding:
            moved = self._avoid(q[colliding], task, deadline)
            for j, i in enumerate(colliding):
                yield self._timed(task, moved[0][j], moved[1][j], moved[2][j], durations[i])

    def _repaired_profiles(self, task: Task, q, dq, ddq):
        """Repair only the candidates whose static torque exceeds REPAIR_LIMIT_SCALE x the limits inside
        (one batched Pinocchio RNEA decides; most candidates at moderate payloads skip the repair)."""
        tau = self.dynamics.static_torque(q.reshape(-1, 7), task.payload_kg).reshape(q.shape)
        excess = np.abs(tau[:, 1:-1]) > REPAIR_LIMIT_SCALE * TAU_MAX  # the task fixes the endpoints
        rows = np.flatnonzero(excess.any(axis=(1, 2)))
        if len(rows) == 0:
            return q, dq, ddq
        q, dq, ddq = q.copy(), dq.copy(), ddq.copy()
        q[rows], dq[rows], ddq[rows] = self._rederived(task, self._repair(q[rows], task, tau[rows]))
        return q, dq, ddq

    def _rederived(self, task: Task, q):
        """Velocities and accelerations of the paths q (B, N, 7) by central differences, projected
        again: the projection then barely moves the positions, which keeps the network's path (and
        its clearance) where the sampled velocity channels disagree with it."""
        return rederive_profile(q, task.start, task.goal, self._scales)

    def _timed(self, task: Task, q, dq, ddq, duration: float) -> Trajectory | str:
        """One profile in normalized time -> a trajectory: the model's duration unless the limits at
        the target payload need longer (`retime`). Instead the reason when its path collides (checked
        first: a time scaling cannot change that) or even rest violates the torque limits."""
        if self.cfg.screen_collisions and first_collision(task, q) >= 0:
            return "SPEC 6.7: collision along the sampled path"
        dur = float(duration)
        if self.cfg.retime:
            t_min = minimal_duration(q, dq, ddq, task.payload_kg, self.dynamics, self.cfg.limit_scale,
                                     rounds=self.cfg.time_scaling_rounds)
            if not np.isfinite(t_min):
                return STATIC_TORQUE_FAILURE
            dur = max(dur, t_min)
        t = np.linspace(0.0, dur, self.n)
        return Trajectory(t, q, dq / dur, ddq / dur**2)

    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        tried, last = 0, "no sample"
        static = endpoint_payload_failure(task, self.dynamics)
        if static:
            return PlanOutcome(None, static, {"candidates": 0})
        first = [self.cfg.first_batch] * (self.cfg.first_tries if self.cfg.first_batch else 0)
        sizes = first + [self.cfg.candidates] * self.cfg.batches
        conditioning = self._conditioning(task)
        for batch, size in enumerate(sizes):
            if batch and time.perf_counter() >= deadline:
                break
            is_first = batch < len(first)
            guide = not is_first or self.cfg.first_guidance
            raw = self._denoise(task, size, guide, is_first, conditioning)
            for traj in self.to_trajectories(task, raw, avoid_until=None if is_first else deadline):
                tried += 1
                if isinstance(traj, str):
                    last = traj
                    continue
                verdict = self.validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
                if verdict.valid:
                    return PlanOutcome(traj, "", {"candidates": tried})
                last = f"SPEC 6.{verdict.condition}: {verdict.reason}"
        return PlanOutcome(None, f"no valid sample of {tried} ({last})", {"candidates": tried})
