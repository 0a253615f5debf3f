"""A run's loss log: ``metrics.csv`` (one row every few steps), TensorBoard's events when it is installed, the
progress bar, and ``loss.png`` at the end.

A resumed run keeps the rows up to the checkpoint it resumes from and drops the ones a killed run wrote after it
(TensorBoard's ``purge_step`` does the same for its events), so the log reads as one uninterrupted run.
"""

from __future__ import annotations

import csv
import logging
import os
import time
from pathlib import Path
from typing import Any

from ..errors import TrainingError
from .run_folder import METRICS_FILE, TENSORBOARD_DIR

log = logging.getLogger(__name__)
METRICS_HEADER = ["step", "epoch", "loss", "lr", "seconds", "val_loss"]


class MetricsLog:
    """The progress bar for every process; the CSV and TensorBoard for the one that writes (``writer``)."""

    def __init__(self, run_dir: Path, *, name: str, total_steps: int, step: int, writer: bool, progress: bool,
                 tensorboard: bool | None):
        from tqdm.auto import tqdm

        self._bar = tqdm(total=total_steps, initial=step, disable=not progress or not writer,
                         desc=f"train {name}", unit="step", dynamic_ncols=True)
        self._fh: Any = None
        self._csv: Any = None
        self._tb: Any = None
        self._start = time.time()
        if not writer:
            return
        path = run_dir / METRICS_FILE
        if path.exists() and path.stat().st_size > 0:
            rewrite_rows(path, step)  # rows after the checkpoint we resume from go; an older header is updated
        new_log = not path.exists() or path.stat().st_size == 0
        self._fh = open(path, "a", newline="")  # noqa: SIM115 (open for the whole run; close() closes it)
        self._csv = csv.writer(self._fh)
        if new_log:
            self._csv.writerow(METRICS_HEADER)
            self._fh.flush()  # the header is on disk now, even if the run is killed before its first row
        self._tb = _open_tensorboard(run_dir, step, tensorboard)

    def update(self, *, step: int, epoch: int, loss: float, lr: float, val_loss: float | None, row: bool) -> None:
        """The progress bar; with ``row``, a metrics row (and TensorBoard scalars) for ``step``."""
        self._bar.update(1)
        self._bar.set_postfix(loss=f"{loss:.4f}", epoch=epoch)
        if self._csv is None or not row:
            return
        self._csv.writerow([step, epoch, f"{loss:.6f}", f"{lr:.3e}", f"{time.time() - self._start:.1f}",
                            "" if val_loss is None else f"{val_loss:.6f}"])
        self._fh.flush()
        if self._tb is not None:
            self._tb.add_scalar("loss/train", loss, step)
            self._tb.add_scalar("lr", lr, step)
            if val_loss is not None:
                self._tb.add_scalar("loss/val", val_loss, step)

    def close(self) -> None:
        self._bar.close()
        if self._fh is not None:
            self._fh.close()
            self._fh = self._csv = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def _open_tensorboard(run_dir: Path, step: int, wanted: bool | None):
    if wanted is False:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # optional: pip install 'soundact[tensorboard]'
        if wanted:
            raise TrainingError("tensorboard=True but TensorBoard is not installed: pip install "
                                "'soundact[tensorboard]' (or leave tensorboard unset)") from None
        return None
    # purge_step: events a killed run wrote after the checkpoint we resume from are dropped
    return SummaryWriter(str(run_dir / TENSORBOARD_DIR), purge_step=step or None)


def rewrite_rows(path: Path, step: int) -> None:
    """Keep the rows up to ``step`` under the current header (rows of an older header are padded; a row a kill
    cut short is dropped), written atomically."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0] if rows else []
    kept = [METRICS_HEADER]
    for r in rows[1:]:
        if len(r) != len(header) or not r[0].isdigit() or int(r[0]) > step:
            continue
        rec = dict(zip(header, r))
        kept.append([rec.get(k, "") for k in METRICS_HEADER])
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", newline="") as fh:
        csv.writer(fh).writerows(kept)
    os.replace(tmp, path)


def read_metrics(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """``{"loss": [(step, value), ...], "val_loss": [...]}`` from a run's metrics.csv (empty cells skipped)."""
    out: dict[str, list[tuple[int, float]]] = {"loss": [], "val_loss": []}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            for key in out:
                value = row.get(key) or ""
                if value.strip():
                    out[key].append((int(row["step"]), float(value)))
    return out


def plot_losses(metrics: str | Path, out: str | Path, title: str = "") -> Path | None:
    """``loss.png``: the training loss and (where there is one) the validation loss against the step.
    matplotlib's Agg canvas, no display needed; without matplotlib, a log line and no plot."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        log.warning("matplotlib is not installed: no %s", out)
        return None
    series = read_metrics(metrics)
    fig = Figure(figsize=(6, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for key, label, style in (("loss", "train (batch)", "-"), ("val_loss", "validation (EMA, held-out)", "o-")):
        if series[key]:
            steps, values = zip(*series[key])
            ax.plot(steps, values, style, label=label, markersize=3, linewidth=1)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if all(v > 0 for _, v in series["loss"] + series["val_loss"]) and series["loss"]:
        ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if series["loss"] or series["val_loss"]:
        ax.legend()
    fig.tight_layout()
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}.png")
    fig.savefig(tmp)
    os.replace(tmp, out)
    return out
