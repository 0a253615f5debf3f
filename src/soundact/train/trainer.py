"""Behaviour cloning of a spec on an episode dataset.

AdamW, a cosine schedule with warm-up and an EMA of the weights (diffusers' implementations, as Diffusion
Policy and ManiWAV use), gradient clipping, bf16 autocast where the spec's precision resolves to it (``auto``: where the device runs bf16 natively), a CSV loss log, and
atomic checkpoints every ``checkpoint_every`` steps. The data order is a seeded permutation per epoch, so a
resumed run sees exactly the batches the interrupted one would have. Under ``torchrun`` each process takes
its share of every batch permutation and the model is wrapped in DistributedDataParallel (gloo on CPU,
nccl on GPU); only rank 0 writes.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from ..checkpoint import MODEL_FILE, STATE_FILE, check_run_dir, clear_run_dir, save_policy, save_train_state
from ..data.store import EpisodeStore
from ..data.windows import ObservationWindows
from ..errors import TrainingError
from ..policy import SoundActPolicy
from ..precision import choose_precision
from ..specs import PolicySpec, dump_spec, same_spec

log = logging.getLogger(__name__)
METRICS_FILE = "metrics.csv"
SPEC_FILE = "spec.yaml"


@dataclass
class TrainResult:
    run_dir: Path
    steps: int
    final_loss: float
    seconds: float
    policy: SoundActPolicy | None = None  # the trained (raw, not EMA) policy, still in memory


def _dist_info() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def fit_normalizer(policy: SoundActPolicy, dataset: ObservationWindows) -> None:
    policy.normalizer.fit({k: torch.from_numpy(v) for k, v in dataset.lowdim_arrays().items()})


def train(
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
) -> TrainResult:
    """Train ``spec`` on the dataset at ``data``; checkpoints and logs go to ``run_dir`` (resumed if present).

    ``overwrite`` starts afresh over whatever run ``run_dir`` holds; without it a run of another spec, or a
    trained model without its training state, is refused (:class:`~soundact.errors.TrainingError`)."""
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
        raise TrainingError(f"max_steps must be an int >= 1 (or None for the spec's epochs), got {max_steps!r}")
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel
    from tqdm.auto import tqdm

    rank, world, local_rank = _dist_info()
    distributed = world > 1
    if device is None:
        device = f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if distributed and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    run_dir = Path(run_dir)
    # "auto" is decided here, by this device, and the decision is what the run's resolved spec records
    choice = choose_precision(spec.training.precision, dev)
    if rank == 0:
        log.info("%s", choice.describe())
        if progress:
            print(choice.describe())
    if choice.precision != spec.training.precision:
        spec = spec.model_copy(deep=True)
        spec.training.precision = choice.precision
    t = spec.training
    _seed_everything(t.seed + rank)
    # before the data is read: a run folder that cannot be used is refused first, and nothing is touched
    state = check_run_dir(run_dir, dump_spec(spec), overwrite=overwrite, same=lambda saved: same_spec(saved, spec))

    store = EpisodeStore.open(data)
    dataset = ObservationWindows(store, spec.observation, spec.action, in_memory=_fits_in_memory(store),
                                 silent_audio=spec.audio_encoder is None)  # only a policy that hears needs sound
    policy = SoundActPolicy(spec)
    fit_normalizer(policy, dataset)
    policy.to(dev)

    per_rank_batch = max(1, t.batch_size // world)
    steps_per_epoch = max(1, len(dataset) // (per_rank_batch * world))
    total_steps = t.epochs * steps_per_epoch
    if max_steps is not None:
        total_steps = min(total_steps, max_steps)

    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=t.lr, betas=t.betas, weight_decay=t.weight_decay)
    schedule = get_cosine_schedule_with_warmup(optimizer, min(t.warmup_steps, total_steps // 2), total_steps)
    ema = EMAModel(params, decay=t.ema_max_decay, use_ema_warmup=True, power=t.ema_power, inv_gamma=1.0)

    step = 0
    state_path = run_dir / STATE_FILE
    if state is not None:
        policy.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        ema.load_state_dict(state["ema"])
        ema.shadow_params = [p.to(dev) for p in ema.shadow_params]
        step = int(state["step"])
        torch.set_rng_state(state["rng"]["torch"])
        if rank == 0:
            log.info("resumed %s at step %d", run_dir, step)
    elif rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        if overwrite:
            clear_run_dir(run_dir, (METRICS_FILE,))
        (run_dir / SPEC_FILE).write_text(dump_spec(spec))

    model = policy
    if distributed:
        model = torch.nn.parallel.DistributedDataParallel(
            policy, device_ids=[dev.index] if dev.type == "cuda" else None, find_unused_parameters=False
        )
    use_bf16 = choice.bf16

    def checkpoint() -> None:
        if rank != 0:
            return
        save_train_state(state_path, {
            "spec": dump_spec(spec), "step": step, "model": policy.state_dict(),
            "optimizer": optimizer.state_dict(), "schedule": schedule.state_dict(),
            "ema": ema.state_dict(), "rng": {"torch": torch.get_rng_state()},
        })
        ema.store(params)
        ema.copy_to(params)
        save_policy(run_dir / MODEL_FILE, policy, extra={"step": step, "ema": True})
        ema.restore(params)

    metrics_path = run_dir / METRICS_FILE
    if rank == 0 and step and metrics_path.exists():
        _drop_rows_after(metrics_path, step)  # rows logged after the checkpoint we resumed from
    new_log = rank == 0 and (not metrics_path.exists() or metrics_path.stat().st_size == 0)
    log_fh = open(metrics_path, "a", newline="") if rank == 0 else None
    writer = csv.writer(log_fh) if log_fh else None
    if new_log and writer:
        writer.writerow(["step", "epoch", "loss", "lr", "seconds"])
        log_fh.flush()  # the header is on disk now, even if the run is killed before its first row

    start = time.time()
    last_loss = float("nan")
    bar = tqdm(total=total_steps, initial=step, disable=not progress or rank != 0, desc=f"train {spec.name}",
               unit="step", dynamic_ncols=True)
    policy.train()
    try:
        while step < total_steps:
            epoch = step // steps_per_epoch
            order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(t.seed * 100003 + epoch))
            order = order[: steps_per_epoch * per_rank_batch * world].view(steps_per_epoch, world, per_rank_batch)
            skip = step - epoch * steps_per_epoch  # batches of this epoch already done before a resume
            mine = order[skip:, rank].reshape(-1).tolist()
            loader = DataLoader(Subset(dataset, mine), batch_size=per_rank_batch, shuffle=False,
                                num_workers=num_workers, drop_last=True)
            for batch in loader:
                batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
                with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=use_bf16):
                    loss = model(batch)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, t.grad_clip)
                optimizer.step()
                schedule.step()
                ema.step(params)
                step += 1
                last_loss = float(loss.detach())
                if not math.isfinite(last_loss):
                    raise FloatingPointError(f"loss became {last_loss} at step {step}; lower training.lr?")
                bar.update(1)
                bar.set_postfix(loss=f"{last_loss:.4f}", epoch=epoch)
                if writer and (step % log_every == 0 or step == total_steps):
                    writer.writerow([step, epoch, f"{last_loss:.6f}", f"{schedule.get_last_lr()[0]:.3e}",
                                     f"{time.time() - start:.1f}"])
                    log_fh.flush()
                if step % t.checkpoint_every == 0 or step == total_steps:
                    checkpoint()
                if step >= total_steps:
                    break
    finally:
        bar.close()
        if log_fh:
            log_fh.close()
    if distributed:
        torch.distributed.barrier()
    return TrainResult(run_dir, step, last_loss, time.time() - start, policy)


def _fits_in_memory(store: EpisodeStore, limit_bytes: float = 4 * 2**30) -> bool:
    """Small datasets (every simulated one) are read once into RAM: no per-item decompression."""
    h, w = store.image_shape or (0, 0)
    size = store.num_steps * h * w * 3 + store.num_audio_samples * (store.audio_channels or 0) * 4
    return size < limit_bytes


def _drop_rows_after(path: Path, step: int) -> None:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    kept = rows[:1] + [r for r in rows[1:] if r and int(r[0]) <= step]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        csv.writer(fh).writerows(kept)
    os.replace(tmp, path)
