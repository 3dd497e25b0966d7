"""The report's headline number: the mean return of the last 100 training episodes ("last100").

Below every layer that reports it (the trainer and its checkpoints, the live displays, `redq ls`,
the plots' default smoothing), so that each reads one definition; numpy only, no torch.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

RETURN_WINDOW = 100  # episodes: the report's "last-100" return and its curves' smoothing


def recent_mean(returns: Sequence[float]) -> Optional[float]:
    """Mean of the last RETURN_WINDOW episode returns (of all, when fewer); None before the first
    episode.

    The newest point of `trailing_mean(returns, RETURN_WINDOW)`, taken directly: the trainer, the
    live displays and `redq ls` all report this number as "last100".
    """
    tail = np.asarray(returns, dtype=np.float64)[-RETURN_WINDOW:]
    return float(np.mean(tail)) if len(tail) else None
