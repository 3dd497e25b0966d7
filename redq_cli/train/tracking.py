"""TensorBoard scalars as one more listener of the trainer's events (optional extra
`[tensorboard]`).

The CSV files stay the source of truth for plots and resume; these event
files are for watching runs live with `tensorboard --logdir runs/`.
"""

from __future__ import annotations

import atexit
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import ConfigError
from redq_cli.runs.paths import RunPaths
from redq_cli.train.events import TrainEvents

TB_SUBDIR = "tensorboard"


# The tags of each event, shared with W&B (train/wandb_tracking.py): both log the same scalars.
def episode_scalars(row: dict[str, Any]) -> dict[str, Any]:
    return {"train/episode_return": row["return"], "train/episode_length": row["length"]}


def eval_scalars(row: dict[str, Any]) -> dict[str, Any]:
    return {"eval/mean_return": row["mean_return"], "eval/std_return": row["std_return"]}


def training_scalars(values: dict[str, float]) -> dict[str, float]:
    # critic_loss, policy_loss, mean_q, alpha, steps_per_s
    return {f"train/{key}": value for key, value in values.items()}


def require_tensorboard() -> None:
    """Fail before a run starts, not after, when the extra is missing."""
    try:
        import tensorboard  # noqa: F401
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        raise ConfigError(
            "--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'"
        ) from None


class TensorBoardEvents(TrainEvents):
    """Writes episode returns, evaluations, losses, alpha, mean Q and steps/s under
    <run>/tensorboard/."""

    def __init__(self, flush_secs: int = 10) -> None:
        self.flush_secs = flush_secs
        self.writer = None

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        from torch.utils.tensorboard import SummaryWriter

        # purge_step drops events a killed session wrote after the checkpoint we resume from,
        # so a resumed curve has no doubled segment.
        self.writer = SummaryWriter(
            log_dir=str(RunPaths(run_dir).folder(TB_SUBDIR)),
            flush_secs=self.flush_secs,
            purge_step=start_step if start_step > 0 else None,
        )
        atexit.register(self.close)  # a failed run never reaches run_finished
        self.writer.add_text(
            "config/experiment_id",
            f"{cfg.experiment_id} on {cfg.env_id}, seed {cfg.seed}",
            start_step,
        )

    def _scalars(self, tagged: dict[str, Optional[float]], step: int) -> None:
        for tag, value in tagged.items():
            if self.writer is not None and value is not None:
                self.writer.add_scalar(tag, float(value), int(step))

    def episode_finished(self, row: dict[str, Any]) -> None:
        self._scalars(episode_scalars(row), row["step"])

    def evaluated(self, row: dict[str, Any]) -> None:
        self._scalars(eval_scalars(row), row["step"])

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self._scalars(training_scalars(values), step)

    def run_finished(self, summary: dict[str, Any]) -> None:
        self.close()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
            self.writer = None
