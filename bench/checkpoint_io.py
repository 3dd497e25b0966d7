"""Checkpoint save time and disk size as the replay buffer fills (BipedalWalker shapes).

Fills a 1M-slot buffer in chunks of `--every` transitions up to `--total`, saving a
full checkpoint (REDQ N=10 agent with optimizers + buffer) after each chunk, and
prints the time of each save and the bytes it wrote. Incremental segments mean the
save time stays flat as the buffer grows.

    python bench/checkpoint_io.py --total 500000 --every 50000
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import numpy as np
import torch
from common import make_parser, results_document

from redq_cli.algo.buffer import ReplayBuffer
from redq_cli.algo.config import resolve_config
from redq_cli.algo.make_agent import make_agent
from redq_cli.runs.store import CheckpointStore

OBS, ACT = 24, 4  # BipedalWalker-v3


def dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def file_sizes(path: Path) -> dict[Path, int]:
    return {f: f.stat().st_size for f in path.rglob("*") if f.is_file()} if path.exists() else {}


def main() -> None:
    parser = make_parser(__doc__)
    parser.add_argument(
        "--total", type=int, default=500_000, help="transitions at the end [default: 500000]"
    )
    parser.add_argument(
        "--every", type=int, default=50_000, help="transitions between saves [default: 50000]"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON document [default: off]"
    )
    args = parser.parse_args()

    cfg = resolve_config("redq", alpha=None)
    agent = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    buffer = ReplayBuffer(1_000_000, OBS, ACT)
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        store = CheckpointStore(Path(tmp), keep=3)
        episode = {"actions": np.zeros((0, ACT), np.float32), "obs": np.zeros(OBS, np.float32)}
        for upto in range(args.every, args.total + 1, args.every):
            n = upto - buffer.added
            chunk = {
                "obs": rng.normal(size=(n, OBS)).astype(np.float32),
                "act": rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32),
                "rew": rng.normal(size=n).astype(np.float32),
                "next_obs": rng.normal(size=(n, OBS)).astype(np.float32),
                "terminated": (rng.random(n) < 0.01).astype(np.float32),
            }
            buffer.put_rows(buffer.added, chunk)
            before = file_sizes(store.paths.checkpoints)
            start = time.perf_counter()
            store.save(upto, {"step": upto}, {"agent": agent.state_dict()}, episode, buffer)
            seconds = time.perf_counter() - start
            rows.append(
                {
                    "buffer": upto,
                    "save_s": round(seconds, 3),
                    "written_mb": round(
                        sum(
                            size
                            for f, size in file_sizes(store.paths.checkpoints).items()
                            if f not in before
                        )
                        / 2**20,
                        1,
                    ),
                    "disk_mb": round(dir_bytes(store.paths.checkpoints) / 2**20, 1),
                }
            )
        start = time.perf_counter()
        loaded = store.load(store.resolve("latest"))
        fresh = ReplayBuffer(1_000_000, OBS, ACT)
        store.restore_buffer(loaded, fresh)
        load_s = time.perf_counter() - start
        assert fresh.added == buffer.added and np.array_equal(
            fresh.data["obs"][: buffer.added], buffer.data["obs"][: buffer.added]
        )
    if args.json:
        print(json.dumps(results_document(vars(args), saves=rows, load_s=round(load_s, 3))))
        return
    print(f"{'buffer':>8} {'save s':>7} {'written MB':>11} {'checkpoints/ MB':>16}")
    for r in rows:
        print(
            f"{r['buffer']:>8} {r['save_s']:>7.3f} {r['written_mb']:>11.1f} {r['disk_mb']:>16.1f}"
        )
    print(f"load + restore of the {buffer.added}-transition buffer: {load_s:.2f} s")


if __name__ == "__main__":
    main()
