"""Planning with the trained diffusion model: DDPM / DDIM sampling through diffusers schedulers
(trailing timestep spacing), inpainting of start and goal, joint-limit clamping and collision guidance;
then the samples go through the refinement chain (`pipeline.refine.Refiner`: projection, limit passes,
static-torque repair, collision screen and, in the batches, escape moves for wedged ends and covariant
collision avoidance, timing at the payload) and every candidate is validated (SPEC 6) and checked for
execution at 1 kHz (SPEC 8), slowed down uniformly where that makes it executable: sample -> refine ->
validate. Candidates are screened with the uniform timing; the one being accepted is timed
time-optimally by default (`diffusion_refine_config`). The network reads the conditioning that
training built (`conditioning.planning_conditioning`): a checkpoint with a set encoder plans with the
task's boxes.

`DiffusionPlanner.plan` escalates, cheapest first: single-sample unguided tries with few steps (through
the checkpoint's sibling network that predicts the clean trajectory, `<name>-x0.pt`, when there is one),
then guided best-of-K batches (the planner's own network, or the first tries' where
`SamplerConfig.batch_network` says so: by default for a scene model); every candidate is validated and the
first valid, executable one returned. The
first tries' default schedule is a single DDIM step to alpha_bar = 1, whose update is the clipped x0
prediction: the planner confirms that against diffusers' own step when it is built, then applies it
directly (`_single_step_is_clipped_x0`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.robot import Q_MAX, Q_MIN
from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost_and_grad
from pipeline.core.tasks import Task
from pipeline.diffusion.checkpoint import load_checkpoint
from pipeline.diffusion.conditioning import planning_conditioning
from pipeline.diffusion.encodings import base_encoding, inference_encoding, normalize
from pipeline.planners.base import PlanOutcome, Planner, endpoint_payload_failure
from pipeline.refine import RefineConfig, Refiner

DEFAULT_MODELS = Path(__file__).resolve().parents[2] / "models"
BATCH_NETWORKS = ("auto", "own", "first")  # SamplerConfig.batch_network
ROLES = ("first", "batch", "own")  # what a denoising call samples for, each with its network, schedule and
# conditioning (`DiffusionPlanner._role`): the single-sample first tries, the guided best-of-K batches, and
# the batches of the planner's own network after those (`SamplerConfig.own_batches`)


def task_seed(seed: int, task: Task) -> int:
    """The noise seed of one plan: a function of the planner's seed and the task's id and payload alone, so
    that a task plans the same whether it is planned alone or after others, in any order or chunking."""
    key = f"{int(seed)}\0{task.id}\0{float(task.payload_kg)!r}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "little")


def default_checkpoint(encoding: str, models: Path = DEFAULT_MODELS) -> Path:
    """The network `supernominal plan --method diffusion-*` plans with by default: the scene model
    `<models>/<encoding>-scene.pt` when it exists and reads the box set (`scene_encoder = "set"`; its
    `-scene-x0` sibling then makes the first tries), else the scene-blind `<models>/<encoding>.pt`."""
    base = base_encoding(encoding)
    scene = Path(models) / f"{base}-scene.pt"
    if scene.exists():
        _, mcfg, _, _ = load_checkpoint(scene)
        if mcfg.scene_encoder == "set" and base_encoding(mcfg.encoding) == base:
            return scene
    return Path(models) / f"{base}.pt"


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


def sampled_durations(raw: np.ndarray) -> np.ndarray:
    """The durations (B,) a sampled batch (B, N, 22) asks for: the exponential of its mean log-duration channel."""
    return np.exp(np.mean(raw[..., 21], axis=-1))


@functools.lru_cache(maxsize=32)
def _payload_code(encoding: str, payload_kg: float) -> np.ndarray:
    """The network's normalized payload encoding, float32 (a handful of payloads per run; read-only)."""
    code = np.asarray(normalize(inference_encoding(encoding, payload_kg)), dtype=np.float32)
    code.flags.writeable = False
    return code


def diffusion_refine_config() -> RefineConfig:
    """The diffusion planner's refinement chain by default: the time-optimal timing of the candidate
    being accepted (the others screened with the uniform timing). Measured on 40 tabletop tasks x 3 / 6 /
    9 kg, budget 2 s (benchmarks/motion_time.py, reports/motion_time.json): the same 83 / 120 solved,
    median duration 1.11 s against 1.71 s uniform, plan + execute 1.19 s against 1.72 s, for a median
    plan time of 12.8 ms against 6.6 ms (toppra-torque-jerk: 0.89 s, 0.92 s, 21.8 ms)."""
    return RefineConfig(timing="time-optimal")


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
    guidance_beta: float = 0.0  # collision-guidance step of the batches' denoising on normalized positions
    # (0 = off). The guidance pushes single rows of a noise-like sample, which the projection then averages
    # away (0.05 to 0.5 gave identical results): the refiner's covariant avoidance is what frees colliding
    # candidates. Side by side, off and at 0.05 (benchmarks/scene_inference.py, reports/guidance_*.json): 300
    # held-out procedural scene tasks, 249 and 248 solved, median plan time on the 248 both solve 79 ms
    # against 134 ms, median duration 1.55 s against 1.57 s; 120 tabletop tasks, the same 87, durations alike
    first_guidance: bool = False  # guide the first tries too (measured: no more valid first samples, 2.4 ms slower)
    guidance_margin_m: float = 0.02  # clearance the denoising's collision guidance asks for (the avoidance's
    # is `refine.avoid_margin_m`)
    torque_beta: float = 0.0  # torque-guidance step (0 = off): pushes samples inside the torque limits
    torque_static_only: bool = True  # guide on the static (gravity + payload) torque only
    first_checkpoint: str = "auto"  # network of the first tries: "auto" = the checkpoint's sibling
    # <name>-x0.pt when there is one (a network that predicts the clean trajectory: its samples are the data's
    # own, mostly near-straight paths, valid first more often: 176 / 115 / 62 of 200 / 144 / 78 at 3 / 6 / 9 kg
    # against 150 / 106 / 52), "" = the planner's own network, or a path.
    batch_network: str = "auto"  # network of the batches: "own" = the planner's own (the paper's noise predictor,
    # whose noise-like samples explore: docs/design.md, "What carries the success"), "first" = the first tries'
    # network, "auto" = "first" when the planner's network reads the scene's box set (a scene model: its noise
    # predictor barely reads the scene, `reports/predicted_collisions.json`; its x0 sibling, sampled in 5 DDIM
    # steps from noise, solves more held-out scene tasks, `reports/scene_batch_network.json`), else "own"
    own_batches: int = 8  # when the batches sample with the first tries' network (`batch_network`), this many
    # batches of the planner's own network after them, while the budget lasts (0 = none): the noise predictor's
    # noise-like samples explore where the x0 network's near-straight ones have all failed (a tabletop task at
    # 6 kg whose 66 x0 candidates cannot hold the payload; on 300 held-out procedural scene tasks 245 solved
    # with and without them, `reports/scene_batch_network.json`, variant no-own-batches-after)
    first_avoid_s: float = 0.0  # time the refiner's collision avoidance (and escape moves) may spend on each
    # colliding first try (0 = none: a colliding first try is dropped, and the batches take over). At 0.15 s,
    # on the 300 held-out scene tasks (variant first-avoid-0.15): as many solved, median plan time over the
    # tasks both solve 0.6x to 0.9x in four runs, median duration 1.0x to 1.06x (docs/design.md)
    refine: RefineConfig = field(default_factory=lambda: diffusion_refine_config())  # the chain from samples to
    # trajectories, by default with the time-optimal timing of the accepted candidate (`diffusion_refine_config`);
    # its `profile_scales` are replaced by the checkpoint's own normalization when the planner is built
    seed: int = 0  # each plan draws its noise from `task_seed(seed, task)`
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
        self.first_model, first_prediction = self._first_network(path)
        self.batch_model = self.first_model if self._batches_on_first_network() else self.model
        batch_prediction = first_prediction if self.batch_model is self.first_model else self.mcfg.prediction
        self.scheduler = make(**{**kw, "prediction_type": batch_prediction})  # the batches
        self.scheduler.set_timesteps(self.cfg.n_steps)
        self.own_scheduler = self.scheduler  # the batches of the planner's own network (`own_batches`)
        if self.batch_model is not self.model:
            self.own_scheduler = make(**kw)
            self.own_scheduler.set_timesteps(self.cfg.n_steps)
        self.first_scheduler = make(**{**kw, "prediction_type": first_prediction,
                                       **self._starting_at(self.cfg.first_start_step, self.cfg.n_first_steps)})
        self.first_scheduler.set_timesteps(self.cfg.n_first_steps)
        self.dynamics = PayloadDynamics()
        self.torch_panda = TorchPanda(torch.float32)
        self._torch_dyn = None
        self.generator = torch.Generator().manual_seed(self.cfg.seed)
        self._nets: dict[tuple[bool, int], torch.nn.Module] = {}  # (another network than the planner's own?, batch size)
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
        self.refiner = Refiner(replace(self.cfg.refine, profile_scales=self._scales), self.dynamics)
        self.validator = self.refiner.validator  # SPEC 6, the refiner's own acceptance check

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

    def _batches_on_first_network(self) -> bool:
        """Whether the batches sample with the first tries' network (`SamplerConfig.batch_network`)."""
        choice = self.cfg.batch_network
        if choice not in BATCH_NETWORKS:
            raise ValueError(f"batch_network must be one of {BATCH_NETWORKS}, got {choice!r}")
        return choice == "first" or (choice == "auto" and self.mcfg.scene_encoder == "set")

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
        super().prepare()
        torch.set_num_threads(1)  # one intra-op thread: latency is per-op overhead, and it never oversubscribes
        if self.cfg.first_batch:
            self._net(self.cfg.first_batch, "first")
        if self.cfg.candidates:
            self._net(self.cfg.candidates, "batch")
            if self._own_batch_count():
                self._net(self.cfg.candidates, "own")

    def _own_batch_count(self) -> int:
        """Batches of the planner's own network after the batches (`SamplerConfig.own_batches`): only
        when the batches sample with another network."""
        return self.cfg.own_batches if self.batch_model is not self.model else 0

    def _role(self, role: str):
        """The network and the scheduler that `role` (`ROLES`) samples with: the first tries' network and
        schedule, the batches' (`batch_network`), or the planner's own network and its schedule."""
        if role == "first":
            return self.first_model, self.first_scheduler
        if role == "batch":
            return self.batch_model, self.scheduler
        if role == "own":
            return self.model, self.own_scheduler
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")

    def _net(self, k: int, role: str = "batch"):
        """The network of `role` (`ROLES`) for batches of k: the module itself, or its frozen TorchScript
        trace (built once per network and batch size, outside any timed planning when `prepare` ran)."""
        model = self._role(role)[0]
        if not self.cfg.jit:
            return model
        key = (model is not self.model, k)  # one trace per network and batch size, shared where both are one
        if key not in self._nets:
            example = (torch.zeros(k, self.n, self.mcfg.channels), torch.zeros(k, dtype=torch.long),
                       torch.zeros(k, self.mcfg.global_cond_dim - self.mcfg.step_embed_dim))
            # TorchScript is deprecated in favour of torch.compile, whose first call compiles C++ for tens
            # of seconds: too slow for a command that plans one task. If tracing ever fails, run eager.
            try:
                with torch.no_grad(), warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    traced = torch.jit.freeze(torch.jit.trace(model.eval(), example, check_trace=False))
                    for _ in range(2):  # the profiling executor optimizes the graph on its first runs (90 ms)
                        traced(*example)
                self._nets[key] = traced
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

    def _conditioning(self, task: Task) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The task's inpainted rows (2, 21: normalized start and goal at rest) and, per role (`ROLES`), the
        conditioning vector (D,) of its network, float32 numpy, from `conditioning.planning_conditioning`
        (the builder training uses): payload code, endpoints, the fixed-slot boxes for `obstacle_cond`
        networks and, for a network with a set encoder (`scene_encoder = "set"`), its embedding of the
        task's boxes, computed here once per plan and network. A scene-blind network's vector is numpy only
        (each torch op costs several microseconds warm, more than twice that when the plan starts cold);
        roles that share a network share the same array."""
        start_n, goal_n = self.norm.normalize_q(np.vstack([task.start, task.goal])).astype(np.float32)
        ends = np.zeros((2, 21), dtype=np.float32)
        ends[:, :7] = (start_n, goal_n)
        ends[:, 7:] = self._zero_n
        code = _payload_code(self.encoding, float(task.payload_kg))
        boxes = list(task.obstacles)
        by_network: dict[int, np.ndarray] = {}
        vectors = {}
        for role in ROLES:
            network = self._role(role)[0]
            if id(network) not in by_network:
                by_network[id(network)] = planning_conditioning(network, self.norm, code, task.start, task.goal, boxes)
            vectors[role] = by_network[id(network)]
        return ends, vectors

    @torch.no_grad()  # not inference_mode: the guidance steps take gradients inside
    def _denoise(self, task: Task, k: int, guide: bool = True, role: str = "batch",
                 conditioning: tuple | None = None) -> np.ndarray:
        """k samples (k, N, C) unnormalized, drawn with the network, schedule and conditioning of `role`
        (`ROLES`); `conditioning`: `_conditioning(task)` when the caller has it."""
        _, scheduler = self._role(role)  # checks `role` before any work
        ends, vectors = conditioning or self._conditioning(task)
        cond = torch.from_numpy(np.repeat(vectors[role][None], k, axis=0))  # a stride-0 batch costs the frozen network 0.3 ms a pass
        x = torch.randn((k, self.n, self.mcfg.channels), generator=self.generator)
        x = self._inpaint(x, ends)
        guided = guide and self.cfg.guidance_beta > 0 and len(task.obstacles) > 0  # no boxes, nothing to avoid
        boxes = boxes_tensor(list(task.obstacles)) if guided else None
        net = self._net(k, role)
        clipped_x0 = role == "first" and self._first_step_is_clipped_x0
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
        q = (x[:, :, :7] + 1.0) * self._q_scale + torch.tensor(self.norm.lo[:7], dtype=torch.float32)
        _, grad = collision_cost_and_grad(self.torch_panda, q, boxes, self.cfg.guidance_margin_m)
        grad = grad * self._q_scale  # d cost / d normalized q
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

    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        tried, last = 0, "no sample"
        static = endpoint_payload_failure(task, self.dynamics)
        if static:
            return PlanOutcome(None, static, {"candidates": 0})
        self.generator.manual_seed(task_seed(self.cfg.seed, task))
        first = self.cfg.first_tries if self.cfg.first_batch else 0
        schedule = ([("first", self.cfg.first_batch)] * first + [("batch", self.cfg.candidates)] * self.cfg.batches
                    + [("own", self.cfg.candidates)] * self._own_batch_count())
        conditioning = self._conditioning(task)
        for batch, (role, size) in enumerate(schedule):
            now = time.perf_counter()
            if batch and now >= deadline:
                break
            raw = self._denoise(task, size, role != "first" or self.cfg.first_guidance, role, conditioning)
            avoid_until = deadline
            if role == "first":
                avoid_until = min(deadline, now + self.cfg.first_avoid_s) if self.cfg.first_avoid_s > 0 else None
            candidates = self.refiner.refine(task, raw[..., :7], raw[..., 7:14], raw[..., 14:21],
                                             sampled_durations(raw), avoid_until=avoid_until)
            for candidate in candidates:
                if batch and time.perf_counter() >= deadline:  # the first try is always judged; no batch after
                    break  # the deadline starts, nor does a candidate of one the deadline falls in
                tried += 1
                accepted = (candidate if isinstance(candidate, str)
                            else self.refiner.accept(task, candidate, self.clearance_m))
                if not isinstance(accepted, str):  # valid, and executable at 1 kHz
                    return PlanOutcome(accepted, "", {"candidates": tried})
                last = accepted
        return PlanOutcome(None, f"no valid sample of {tried} ({last})", {"candidates": tried})
