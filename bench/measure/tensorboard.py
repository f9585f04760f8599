"""A run's metrics as TensorBoard scalars: one event-file directory per run, named by its run id.

``RunScalars(root, run_id).write(step, row)`` writes every finite number of a metrics row (the row a
trainer evaluation produces, or one stored in the database) as the scalar ``<group>/<name>`` at
``step``, so TensorBoard's tag filter shows related curves together::

    return/      eval_return, eval_return_std, train_return, eval_length
    q/           q_mean, q_eval_mean, target_mean, backup_<k>
    bias/        bias_*, mc_*                 (Q − G against Monte-Carlo returns)
    gaps/        diag_*, exp_*                (k-step backup gaps, online and offline expansion)
    loss/        critic_loss, actor_loss, model_loss
    speed/       sps, ms_per_*, flops_per_env_step, instr_seconds
    sac/         alpha, entropy
    other/       everything else (episodes, updates, model errors, …)

Writing needs the optional ``tensorboard`` package (``pip install -e '.[tensorboard]'``), which
``torch.utils.tensorboard`` uses; :func:`require` says so in one line where it is missing. A run resumed
from step M opens its directory with ``purge_step=M``, so TensorBoard drops the events a killed process
wrote after M (the database replaces those rows too).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

GROUPS: list[tuple[str, str]] = [
    (r"eval_return|eval_return_std|train_return|eval_length", "return"),
    (r"q_mean|q_eval_mean|target_mean|backup_\d+", "q"),
    (r"(bias|mc)_.*", "bias"),
    (r"(diag|exp)_.*", "gaps"),
    (r".*_loss", "loss"),
    (r"sps|ms_per_.*|flops_per_env_step|instr_seconds", "speed"),
    (r"alpha|entropy", "sac"),
]
"""(full-match pattern of a metric name, its tag group), tried in order; the rest go to ``other``."""


class TensorBoardMissing(RuntimeError):
    """The optional ``tensorboard`` package is not installed."""


def tag_for(name: str) -> str:
    """The TensorBoard tag of metric ``name``: ``<group>/<name>`` (module docstring)."""
    for pattern, group in GROUPS:
        if re.fullmatch(pattern, name):
            return f"{group}/{name}"
    return f"other/{name}"


def require():
    """``torch.utils.tensorboard.SummaryWriter``, or :class:`TensorBoardMissing` with the install line."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        raise TensorBoardMissing("TensorBoard output needs the tensorboard package: "
                                 "pip install -e '.[tensorboard]'") from exc
    return SummaryWriter


def run_dir(root: str | Path, run_id: str) -> Path:
    """The event-file directory of ``run_id`` under ``root``."""
    return Path(root) / run_id


class RunScalars:
    """The event files of one run (``purge_step``: drop earlier-written events from that step on)."""

    def __init__(self, root: str | Path, run_id: str, purge_step: int | None = None):
        writer = require()
        self.writer = writer(log_dir=str(run_dir(root, run_id)), purge_step=purge_step, flush_secs=30)

    def write(self, step: int, row: dict) -> int:
        """Every finite float of ``row`` as a scalar at ``step``; returns how many were written."""
        written = 0
        for name, value in sorted(row.items()):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                continue
            self.writer.add_scalar(tag_for(name), float(value), global_step=int(step))
            written += 1
        return written

    def close(self) -> None:
        self.writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
