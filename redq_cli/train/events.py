"""The trainer's reporting interface: it knows nothing of rich or Typer.

train/progress.py renders these events for people, sweep/backends.py sends
them to the sweep's overview, train/tracking.py writes them to TensorBoard and
train/wandb_tracking.py to Weights & Biases.
Every method is optional (no-op default).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class TrainEvents:
    def run_started(self, run_dir: Path, cfg, start_step: int) -> None: ...

    def progress(self, step: int) -> None: ...

    def episode_finished(self, row: dict[str, Any]) -> None: ...

    def evaluated(self, row: dict[str, Any]) -> None: ...

    def restored(self, state: dict[str, Any]) -> None:
        """A resumed run's numbers at its checkpoint: step, episode, recent_returns, last_eval,
        best_eval, scalars."""

    def scalars(self, step: int, values: dict[str, float]) -> None: ...

    def live_scalars(self, step: int, values: dict[str, float]) -> None:
        """The latest training scalars at the display's refresh rate (for the live line; not for
        logging)."""

    def checkpoint_saved(self, step: int, path: Path) -> None: ...

    def video_saved(self, step: int, path: Path) -> None:
        """The --video-every mp4 of `step`, complete under its name (W&B tracking uploads it)."""

    def message(self, text: str) -> None: ...

    def run_finished(self, summary: dict[str, Any]) -> None: ...


class MultiEvents(TrainEvents):
    """Fan one stream of events out to several listeners."""

    def __init__(self, *listeners: TrainEvents) -> None:
        self.listeners = [listener for listener in listeners if listener is not None]

    def __getattribute__(self, name: str):
        if name.startswith("_") or name == "listeners":
            return object.__getattribute__(self, name)
        listeners = object.__getattribute__(self, "listeners")

        def fan_out(*args, **kwargs):
            for listener in listeners:
                getattr(listener, name)(*args, **kwargs)

        return fan_out
