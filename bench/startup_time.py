"""Start-up time of `redq` from an older checkout and from this tree, side by side, and whether
torch was imported.

    git archive b057e68 | tar -x -C /tmp/redq-old     # any older checkout
    python bench/startup_time.py --baseline-src /tmp/redq-old --rounds 5

Each command runs as `python -m redq_cli ...` with PYTHONPATH at one tree, the two trees
interleaved, `--rounds` times; the table gives the best wall time of each (start, imports, parsing,
the error or the help text, exit). A second run of each command through `main(argv)` says whether it
imported torch.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = (
    "import sys; from redq_cli.cli import main; main(sys.argv[1:]); "
    "print('torch' in sys.modules, file=sys.stderr)"
)


def commands(empty: Path) -> list[list[str]]:
    return [
        ["--help"],
        ["--version"],
        ["train", "--help"],
        ["ls", str(empty)],
        ["ls", str(empty), "--json"],
        ["train", "--algo", "nope"],
        ["resume", str(empty / "missing")],
        ["bench", "--steps", "0"],
    ]


def run(tree: Path, argv: list[str], cwd: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "redq_cli", *argv],
        env=env,
        cwd=cwd,
        capture_output=True,
        timeout=300,
    )
    return time.perf_counter() - start


def imports_torch(tree: Path, argv: list[str], cwd: Path) -> bool:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        env={**os.environ, "PYTHONPATH": str(tree)},
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc.stderr.strip().splitlines()[-1:] == ["True"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n", 1)[0].split()))
    p.add_argument(
        "--baseline-src",
        type=Path,
        required=True,
        help="an older checkout (a folder holding redq_cli/)",
    )
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args(argv)
    trees = {"baseline": args.baseline_src.resolve(), "this tree": ROOT}
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        (cwd / "empty").mkdir()
        print("| command | baseline | this tree |\n| --- | --- | --- |")
        for cmd in commands(cwd / "empty"):
            best = {name: float("inf") for name in trees}
            for _ in range(
                args.rounds
            ):  # interleaved, so a busy moment of the machine hits both trees
                for name, tree in trees.items():
                    best[name] = min(best[name], run(tree, cmd, cwd))
            torch = {
                name: "torch" if imports_torch(tree, cmd, cwd) else "no torch"
                for name, tree in trees.items()
            }
            shown = " ".join(cmd).replace(str(cwd), "$TMP")
            print(
                f"| `redq {shown}` | {best['baseline']:.2f} s ({torch['baseline']}) | "
                f"{best['this tree']:.2f} s ({torch['this tree']}) |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
