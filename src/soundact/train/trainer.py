"""Behaviour cloning of a spec on an episode dataset: :class:`Trainer` (and :func:`train`, its one-call form).

AdamW, a cosine schedule with warm-up and an EMA of the weights (diffusers' implementations, as Diffusion
Policy and ManiWAV use), gradient clipping, bf16 autocast where the spec's precision resolves to it (``auto``:
where the device runs bf16 natively), a CSV loss log (and TensorBoard's, when it is installed), a validation
loss on held-out episodes, a loss plot at the end, and atomic checkpoints every ``checkpoint_every`` steps.

Resuming is exact: the data order is a seeded permutation per epoch, and every random state the run draws
from (Python's, NumPy's, torch's CPU and CUDA generators, which the augmentations and the diffusion noise use)
is saved with each checkpoint and restored, so a run killed at any moment and resumed ends with the weights an
uninterrupted run of the same spec and seed ends with, bit for bit (on one device; CUDA kernels that are not
deterministic are outside this). DataLoader workers take their seeds from (seed, epoch, step), never from the
global generator. Under ``torchrun`` each process takes its share of every batch permutation and the model is
wrapped in DistributedDataParallel (gloo on CPU, nccl on GPU); only rank 0 writes.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from torch.utils.data._utils.collate import default_collate

from ..accel import prepare_for_cpu_training
from ..checkpoint import MODEL_FILE, STATE_FILE, remove_stale_temps, save_policy, save_train_state
from ..data.identity import dataset_identity
from ..data.store import EpisodeStore
from ..data.windows import ObservationWindows
from ..devices import usable_device
from ..errors import TrainingError
from ..policy import SoundActPolicy
from ..precision import PrecisionChoice, choose_precision
from ..specs import PolicySpec, SpecError, dump_spec, resolve_spec, same_spec
from .auto_precision import saved_precision, timed_choice
from .distill import DistillationError, ReflowObjective, prepare_student, teacher_sampler_steps
from .metrics_log import MetricsLog, plot_losses
from .run_folder import (
    METRICS_FILE,
    PLOT_FILE,
    SPEC_FILE,
    check_resume_plan,
    check_run_dir,
    clear_run_dir,
    write_run_record,
)
from .seeding import EpochItems, mix_seed, rng_state, seed_everything, set_rng_state
from .step import make_ema, make_optimizer, match_state_layouts, optimizer_step

log = logging.getLogger(__name__)
AUTO_VAL_EPISODES, AUTO_VAL_MIN_DATASET = 3, 10  # training.val_episodes: auto
VAL_ITEMS = 64  # windows of the held-out episodes each validation loss averages over
VAL_SEED = 0x5EED  # the diffusion noise and timesteps of every validation loss: the same draws at every step


@dataclass
class TrainResult:
    run_dir: Path
    steps: int
    final_loss: float
    seconds: float
    policy: SoundActPolicy | None = None  # the trained (raw, not EMA) policy, still in memory
    val_loss: float | None = None  # the last validation loss (EMA weights), None without held-out episodes


class DivergedError(TrainingError, FloatingPointError):
    """The training loss became NaN or infinite (still a FloatingPointError, as it was before)."""


def training_device(name: str | None, local_rank: int, distributed: bool) -> torch.device:
    """The device a training process uses (:func:`soundact.devices.usable_device`); the bench checks with it too."""
    return usable_device(name, local_rank, distributed)


def _dist_info() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def fit_normalizer(policy: SoundActPolicy, dataset: ObservationWindows) -> None:
    policy.normalizer.fit({k: torch.from_numpy(v) for k, v in dataset.lowdim_arrays().items()})


def validation_episodes(setting: str | int, num_episodes: int, where: str = "the dataset") -> list[int]:
    """The held-out episodes ``training.val_episodes`` asks for: spread evenly over the dataset, so they do
    not all come from its start or end (collection order can follow the scenarios)."""
    if setting == "auto":
        k = AUTO_VAL_EPISODES if num_episodes >= AUTO_VAL_MIN_DATASET else 0
    else:
        k = int(setting)
        if k >= num_episodes:
            raise TrainingError(f"training.val_episodes = {k} leaves no episode to train on: {where} has "
                                f"{num_episodes} episode(s); use fewer, or 0 for no validation loss")
    return sorted({int((i + 0.5) * num_episodes / k) for i in range(k)}) if k else []


def _same_run_spec(saved: str, spec: PolicySpec) -> bool:
    """Whether a run folder's saved spec is ``spec``; the saved one is resolved first, so a run written before a
    field with a default existed still matches the spec that has it."""
    import yaml

    if same_spec(saved, spec):
        return True
    try:
        return same_spec(resolve_spec(yaml.safe_load(saved), "the run's saved spec"), spec)
    except (SpecError, yaml.YAMLError, TypeError, ValueError):
        return False


class Trainer:
    """One training run: ``Trainer(spec, data, run_dir, ...).run()``; :func:`train` documents the arguments.

    The parts: :meth:`setup` (device, run folder, data, model, optimizer; resumes via :meth:`resume`),
    :meth:`batches`, :meth:`step` (one optimizer step), :meth:`validate`, :meth:`checkpoint`, :meth:`log`,
    :meth:`finish` (log files closed, loss plot written)."""

    def __init__(
        self,
        spec: PolicySpec,
        data: str | Path,
        run_dir: str | Path,
        *,
        device: str | None = None,
        max_steps: int | None = None,
        num_workers: int = 0,
        progress: bool = True,
        log_every: int = 10,
        overwrite: bool = False,
        tensorboard: bool | None = None,
        teacher: SoundActPolicy | None = None,
        teacher_steps: int | None = None,
    ):
        """``teacher`` (with ``teacher_steps``): distil that trained policy into ``spec`` instead of cloning the
        dataset's actions (:mod:`.distill`): the student starts as the teacher and learns its samples."""
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
            raise TrainingError(f"max_steps must be an int >= 1 (or None for the spec's epochs), got {max_steps!r}")
        self.spec, self.data, self.run_dir = spec, data, Path(run_dir)
        self.device_name, self.max_steps, self.num_workers = device, max_steps, num_workers
        self.progress, self.log_every, self.overwrite = progress, log_every, overwrite
        self.tensorboard = tensorboard
        self.teacher = teacher
        # checked now, before anything is written: a refused distillation leaves no run folder behind
        self.teacher_steps = None if teacher is None else teacher_sampler_steps(teacher.head, teacher_steps)
        self.steps_done = 0
        self.last_loss = float("nan")
        self.last_val: float | None = None
        self._log: MetricsLog | None = None  # opened at the end of setup()

    # -- setup ---------------------------------------------------------------------------------------------
    def setup(self) -> None:
        """Everything before the first step, in order: the device and precision, the run folder's check (a folder
        that cannot be used is refused before data is read), the data and model, the step plan and optimizer,
        then the run folder is started or resumed, and the logs opened."""
        self.rank, self.world, local_rank = _dist_info()
        self.distributed = self.world > 1
        self.dev = training_device(self.device_name, local_rank, self.distributed)
        self._start_processes()
        self._resolve_precision()
        seed_everything(self.spec.training.seed + self.rank)
        state = check_run_dir(self.run_dir, dump_spec(self.spec), overwrite=self.overwrite,
                              same=lambda saved: _same_run_spec(saved, self.spec))
        store = EpisodeStore.open(self.data)
        self._build_data_and_model(store, state)
        self._plan_steps(store)
        self._build_optimization()
        self._start_or_resume(store, state)
        self._wrap_model()
        self._log = MetricsLog(self.run_dir, name=self.spec.name, total_steps=self.total_steps, step=self.steps_done,
                               writer=self.rank == 0, progress=self.progress, tensorboard=self.tensorboard)

    def _start_processes(self) -> None:
        dev = self.dev
        if dev.type == "cuda":
            # the current device is where NCCL's object collectives (the checkpoint's RNG gather) put their tensors;
            # left at GPU 0, every rank would share it
            torch.cuda.set_device(dev)
        if self.distributed and not torch.distributed.is_initialized():
            if dev.type == "cuda":
                torch.distributed.init_process_group(backend="nccl", device_id=dev)
            else:
                torch.distributed.init_process_group(backend="gloo")

    def _resolve_precision(self) -> None:
        """"auto" is decided here, by this device, and the decision is what the run's resolved spec records."""
        dev = self.dev
        choice = choose_precision(self.spec.training.precision, dev)
        if choice.requested == "auto" and choice.bf16 and dev.type == "cpu":
            saved = None if self.overwrite else saved_precision(self.run_dir / SPEC_FILE)
            if saved is not None:  # a resume keeps what the run chose, whatever a new timing would say
                choice = PrecisionChoice("auto", saved, "the run being resumed chose it")
            elif not self.distributed:  # (ranks timing at once on one machine would time each other)
                choice = timed_choice(self.spec, dev, choice)
        if self.rank == 0:
            log.info("%s", choice.describe())
            if self.progress:
                print(choice.describe())
        if choice.precision != self.spec.training.precision:
            self.spec = self.spec.model_copy(deep=True)
            self.spec.training.precision = choice.precision
        self.use_bf16 = choice.bf16

    def _build_data_and_model(self, store: EpisodeStore, state: dict[str, Any] | None) -> None:
        spec, dev = self.spec, self.dev
        # a resumed run keeps the split it started with (a state from before validation existed: none)
        if state is not None:
            self.val_episodes = [int(e) for e in state.get("val_episodes", [])]
        else:
            self.val_episodes = validation_episodes(spec.training.val_episodes, store.num_episodes, str(store.path))
        train_episodes = [e for e in range(store.num_episodes) if e not in set(self.val_episodes)]
        silent = spec.audio_encoder is None  # only a policy that hears needs sound
        self.dataset = ObservationWindows(store, spec.observation, spec.action, in_memory=_fits_in_memory(store),
                                          episodes=train_episodes if self.val_episodes else None, silent_audio=silent)
        self.policy = SoundActPolicy(spec)
        if self.policy.memory is not None:  # each window then carries the history the memory is unrolled over
            self.dataset.attach_memory(self.policy.memory)
        if self.teacher is not None:
            prepare_student(self.policy, self.teacher, str(self.run_dir))  # its weights and normaliser
            self.teacher.to(dev)
        else:
            fit_normalizer(self.policy, self.dataset)  # on the training episodes only
        self.policy.to(dev)
        if dev.type == "cpu" and prepare_for_cpu_training(self.policy, self.use_bf16):
            log.info("ResNet encoders laid out channels-last for fp32 training on this CPU")
        self.val_batches = self._val_batches(store, silent) if self.val_episodes else []

    def _plan_steps(self, store: EpisodeStore) -> None:
        t = self.spec.training
        self.per_rank_batch = max(1, t.batch_size // self.world)
        if len(self.dataset) < self.per_rank_batch * self.world:
            raise TrainingError(
                f"training.batch_size {t.batch_size} is larger than the {len(self.dataset)} training windows of "
                f"{store.path} (after {len(self.val_episodes)} held-out episodes): lower --batch-size, or record more"
            )
        self.steps_per_epoch = max(1, len(self.dataset) // (self.per_rank_batch * self.world))
        self.total_steps = t.epochs * self.steps_per_epoch
        if self.max_steps is not None:
            self.total_steps = min(self.total_steps, self.max_steps)

    def _build_optimization(self) -> None:
        from diffusers.optimization import get_cosine_schedule_with_warmup

        t = self.spec.training
        self.params = [p for p in self.policy.parameters() if p.requires_grad]
        self.optimizer = make_optimizer(self.params, t)
        self.schedule = get_cosine_schedule_with_warmup(self.optimizer, min(t.warmup_steps, self.total_steps // 2),
                                                        self.total_steps)
        self.ema = make_ema(self.params, t)

    def _start_or_resume(self, store: EpisodeStore, state: dict[str, Any] | None) -> None:
        # what a resume must keep (run_folder's rules), checked before anything is written
        plan = {"data": dataset_identity(store), "total_steps": self.total_steps}
        recorded = state is not None and check_resume_plan(self.run_dir, plan)
        if self.rank == 0 and self.run_dir.is_dir():
            for stale in remove_stale_temps(self.run_dir):
                log.info("removed %s, a checkpoint a killed run was writing", stale)
        if state is not None:
            self.resume(state)
            if self.rank == 0 and not recorded:  # a run from before run.json: record its plan from now on
                write_run_record(self.run_dir, plan)
        elif self.rank == 0:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if self.overwrite:
                clear_run_dir(self.run_dir)
            write_run_record(self.run_dir, plan)  # first: the marker that makes this folder a run's
            (self.run_dir / SPEC_FILE).write_text(dump_spec(self.spec))

    def _wrap_model(self) -> None:
        self.model: torch.nn.Module = self.policy  # the DDP wrapper under torchrun
        if self.teacher is not None:
            if self.distributed:
                raise DistillationError("distillation runs in one process: run soundact distill without torchrun")
            assert self.teacher_steps is not None  # set with the teacher
            self.model = ReflowObjective(self.policy, self.teacher, self.teacher_steps)
        elif self.distributed:
            dev = self.dev
            self.model = torch.nn.parallel.DistributedDataParallel(
                self.policy, device_ids=[dev.index] if dev.type == "cuda" else None, find_unused_parameters=False
            )

    def resume(self, state: dict[str, Any]) -> None:
        """Continue from a training state: weights, optimizer, schedule, EMA, step and every random state."""
        self.policy.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        match_state_layouts(self.optimizer)
        self.schedule.load_state_dict(state["schedule"])
        self.ema.load_state_dict(state["ema"])
        self.ema.shadow_params = [p.to(self.dev) for p in self.ema.shadow_params]
        self.steps_done = int(state["step"])
        ranks = state.get("rng_ranks")
        rng = ranks[self.rank] if ranks and len(ranks) == self.world else state["rng"]
        set_rng_state(rng, self.dev)
        if self.rank == 0:
            log.info("resumed %s at step %d", self.run_dir, self.steps_done)

    def _val_batches(self, store: EpisodeStore, silent: bool) -> list[dict[str, torch.Tensor]]:
        """A fixed set of held-out windows (read once), in batches on the device."""
        val = ObservationWindows(store, self.spec.observation, self.spec.action, episodes=self.val_episodes,
                                 verify=False, silent_audio=silent)  # the store was verified once, above
        if self.policy.memory is not None:
            val.attach_memory(self.policy.memory)
        n = min(VAL_ITEMS, len(val))
        picks = np.linspace(0, len(val) - 1, n).round().astype(int).tolist()
        size = max(1, self.spec.training.batch_size)
        return [{k: v.to(self.dev) for k, v in default_collate([val[i] for i in picks[j:j + size]]).items()}
                for j in range(0, n, size)]

    # -- the loop --------------------------------------------------------------------------------------------
    def batches(self) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """(epoch, batch) from the current step to the end, each epoch a seeded permutation."""
        t, world, rank, per_rank = self.spec.training, self.world, self.rank, self.per_rank_batch
        while self.steps_done < self.total_steps:
            epoch = self.steps_done // self.steps_per_epoch
            skip = self.steps_done - epoch * self.steps_per_epoch  # batches of this epoch done before a resume
            if skip == 0:
                # the one draw a DataLoader used to take from the global generator at each epoch's start: kept so
                # runs give the numbers they gave before loaders had their own generator (a resume mid-epoch
                # made that draw again, which broke exact resuming)
                torch.empty((), dtype=torch.int64).random_()
            order = torch.randperm(len(self.dataset), generator=torch.Generator().manual_seed(t.seed * 100003 + epoch))
            order = order[: self.steps_per_epoch * per_rank * world].view(self.steps_per_epoch, world, per_rank)
            mine = order[skip:, rank].reshape(-1).tolist()
            items = EpochItems(self.dataset, mine, t.seed + rank, epoch, skip * per_rank)
            # pinned batches copy to a GPU asynchronously (step()'s non_blocking copies)
            loader = DataLoader(items, batch_size=per_rank, shuffle=False, num_workers=self.num_workers,
                                drop_last=True, pin_memory=self.dev.type == "cuda",
                                generator=torch.Generator().manual_seed(mix_seed(t.seed, rank, epoch, skip)))
            for batch in loader:
                yield epoch, batch
                if self.steps_done >= self.total_steps:
                    return

    def step(self, batch: dict[str, torch.Tensor]) -> float:
        """One optimizer step on ``batch``; returns its loss."""
        batch = {k: v.to(self.dev, non_blocking=True) for k, v in batch.items()}
        loss = optimizer_step(self.model, batch, optimizer=self.optimizer, params=self.params, ema=self.ema,
                              grad_clip=self.spec.training.grad_clip, bf16=self.use_bf16, schedule=self.schedule)
        self.steps_done += 1
        self.last_loss = float(loss.detach())
        if not math.isfinite(self.last_loss):
            raise DivergedError(f"loss became {self.last_loss} at step {self.steps_done}; the run diverged (lower "
                                "training.lr, or check the data with `soundact data verify`); the last checkpoint "
                                "is from before it")
        return self.last_loss

    @torch.no_grad()
    def validate(self) -> float:
        """The loss of the EMA weights on the held-out windows, with the same noise and timesteps every time
        (so values are comparable across steps); the training generators are left as they were."""
        policy, ema = self.policy, self.ema
        ema.store(self.params)
        ema.copy_to(self.params)
        policy.eval()  # no augmentation, norm statistics untouched
        devices = [self.dev] if self.dev.type == "cuda" else []
        try:
            with torch.random.fork_rng(devices=devices):
                torch.manual_seed(VAL_SEED)
                total, n = 0.0, 0
                for batch in self.val_batches:
                    with torch.autocast(self.dev.type, dtype=torch.bfloat16, enabled=self.use_bf16):
                        loss = policy(batch)
                    b = len(batch["action"])
                    total, n = total + float(loss) * b, n + b
        finally:
            ema.restore(self.params)
            policy.train()
        self.last_val = total / n
        return self.last_val

    def checkpoint(self) -> None:
        """Training state, then the EMA policy, each written atomically (a kill leaves the previous file)."""
        rng = rng_state(self.dev)
        ranks: list[Any] | None = None
        if self.distributed:  # every process's generators, so each resumes its own
            ranks = [None] * self.world
            torch.distributed.all_gather_object(ranks, rng)
        if self.rank != 0:
            return
        state = {"spec": dump_spec(self.spec), "step": self.steps_done, "model": self.policy.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "schedule": self.schedule.state_dict(),
                 "ema": self.ema.state_dict(), "rng": rng, "val_episodes": list(self.val_episodes)}
        if ranks is not None:
            state["rng_ranks"] = ranks
        save_train_state(self.run_dir / STATE_FILE, state)
        self.ema.store(self.params)
        self.ema.copy_to(self.params)
        save_policy(self.run_dir / MODEL_FILE, self.policy, extra={"step": self.steps_done, "ema": True})
        self.ema.restore(self.params)

    # -- logs ------------------------------------------------------------------------------------------------
    def log(self, epoch: int, val_loss: float | None = None, row: bool = True) -> None:
        """The progress bar; with ``row``, a metrics row (and TensorBoard scalars) for the current step."""
        assert self._log is not None, "log() before setup()"
        self._log.update(step=self.steps_done, epoch=epoch, loss=self.last_loss,
                         lr=float(self.schedule.get_last_lr()[0]), val_loss=val_loss, row=row)

    def finish(self, completed: bool) -> None:
        """Close the logs; after a completed run, plot the losses."""
        if self._log is not None:
            self._log.close()
            self._log = None
        if completed and self.rank == 0:
            plot_losses(self.run_dir / METRICS_FILE, self.run_dir / PLOT_FILE, title=self.spec.name)

    def run(self) -> TrainResult:
        self.setup()
        t = self.spec.training
        start = time.time()
        completed = False
        self.policy.train()
        try:
            for epoch, batch in self.batches():
                self.step(batch)
                step, last = self.steps_done, self.steps_done == self.total_steps
                due = self.val_batches and self.rank == 0 and (step % t.val_every == 0 or last)
                val = self.validate() if due else None
                self.log(epoch, val, row=step % self.log_every == 0 or last or val is not None)
                if step % t.checkpoint_every == 0 or last:
                    self.checkpoint()
            completed = True
        finally:
            self.finish(completed)
        if self.distributed:
            torch.distributed.barrier()
        return TrainResult(self.run_dir, self.steps_done, self.last_loss, time.time() - start, self.policy,
                           self.last_val)


def train(spec: PolicySpec, data: str | Path, run_dir: str | Path, **options: Any) -> TrainResult:
    """Train ``spec`` on the dataset at ``data``; checkpoints and logs go to ``run_dir`` (resumed if present).
    ``options`` are :class:`Trainer`'s: ``overwrite`` starts afresh over whatever run ``run_dir`` holds; without it
    a run of another spec, or a trained model without its training state, is refused
    (:class:`~soundact.errors.TrainingError`). ``tensorboard``: None logs to ``run_dir/tensorboard`` when
    TensorBoard is installed, False never, True requires it. ``max_steps`` caps the optimizer steps (default: the
    spec's epochs)."""
    return Trainer(spec, data, run_dir, **options).run()


def _fits_in_memory(store: EpisodeStore, limit_bytes: float = 4 * 2**30) -> bool:
    """Small datasets (every simulated one) are read once into RAM: no per-item decompression."""
    h, w = store.image_shape or (0, 0)
    size = store.num_steps * h * w * 3 + store.num_audio_samples * (store.audio_channels or 0) * 4
    return size < limit_bytes
