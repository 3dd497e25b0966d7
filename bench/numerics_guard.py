"""Numerics guard: the same fixed-seed short runs from an older checkout and from this tree,
compared bit for bit.

    python bench/numerics_guard.py --baseline ea8cad6            # `git archive` of that commit in
                                                                 # a temp dir, removed after
    python bench/numerics_guard.py --baseline-src /tmp/redq-old  # an existing checkout of an
                                                                 # older commit
    python bench/numerics_guard.py --baseline HEAD~1 --json      # one JSON document
    python bench/numerics_guard.py --print-pins                  # this tree only: the pins of
                                                                 # tests/test_numerics_pins.py

Every preset of either tree's `PRESETS` (so a preset added later is covered
without editing this file) trains once per tree under each implementation and
precision, named on the command line (`--kernels autograd` and `--kernels
fused` by default, any `--kernels` names with the guard's own --kernels, each with
`--precision fp32` and `--precision bf16`): Pendulum-v1, tiny networks,
a few hundred steps past the random warm-up, an evaluation halfway and at the
end, the final checkpoint. Each run is its own `redq train` subprocess with
PYTHONPATH at that tree and one torch thread. The guard then compares
episodes.csv and evals.csv (without wall-clock columns) and every tensor of
the final checkpoint's state.pt (agent state and torch RNG, read with
torch.load(weights_only=True) through the `latest` pointer file, so it works
whatever the store code of either version looks like) bit for bit.

One line per preset and implementation: identical, differs (the first file
or tensor that differs and by how much), refused by both (a usage error, exit
2, with the same message in both trees: `--kernels fused` where the fused
implementation does not apply), only in one tree (not compared, said so), or
error. Exit code 0 only when every run present in both trees is identical or
refused alike; 1 otherwise; 2 for bad arguments.

One module over 300 lines on purpose: it has to work against any older
checkout, so it imports nothing of redq_cli (or of bench/) and reads run
folders by their file layout alone.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Optional

import torch

ROOT = Path(__file__).resolve().parents[1]

# The short run: past the 200 random warm-up steps, so 400 env steps with updates and three whole
# episodes.
ENV_ID = "Pendulum-v1"
RUN_FLAGS = [
    "--seed",
    "0",
    "--steps",
    "600",
    "--start-steps",
    "200",
    "--batch-size",
    "32",
    "--hidden",
    "16,16",
    "--eval-every",
    "300",
    "--eval-episodes",
    "1",
    "--save-every",
    "0",
    "--alpha",
    "auto",
    "--device",
    "cpu",
    "--threads",
    "1",
    "--quiet",
]
# Ensemble shape capped so every preset stays a few seconds long; M stays the preset's own (capped
# at N).
MAX_CRITICS, MAX_UTD = 3, 2
# Each preset runs under every implementation and precision, named explicitly (never `auto`).
DEFAULT_KERNELS = ("autograd", "fused")
PRECISIONS = ("fp32", "bf16")


def implementations(kernels: tuple[str, ...] = DEFAULT_KERNELS) -> tuple[tuple[str, str], ...]:
    """(kernels, precision) of every run a preset gets."""
    return tuple((name, precision) for name in kernels for precision in PRECISIONS)


WALL_CLOCK_COLUMNS = {"time_s"}
COMPARED_CSVS = ("episodes.csv", "evals.csv")
RUNS_PLACEHOLDER = "<runs-dir>"  # in the recorded arguments: each tree's own runs folder
# Where a tree may define PRESETS (the flat layout first, then the layer folders).
PRESET_MODULES = (
    "redq_cli.config",
    "redq_cli.algo.config",
    "redq_cli.algo.presets",
    "redq_cli.algo",
)

# Run in the child with PYTHONPATH at one tree: refuses to train from any other copy of redq_cli.
_TRAIN_IN_TREE = """
import os, sys
tree = os.path.realpath(sys.argv[1])
import redq_cli
found = os.path.realpath(redq_cli.__file__)
if not found.startswith(tree + os.sep):
    sys.exit(f"redq_cli imported from {found}, not from {tree}")
from redq_cli.cli import main
sys.exit(main(sys.argv[2:]))
"""
_LIST_PRESETS = """
import importlib, json, sys
for name in sys.argv[1:]:
    try:
        presets = importlib.import_module(name).PRESETS
    except (ImportError, AttributeError):
        continue
    print(json.dumps({k: [p.n_critics, p.m_subset, p.utd] for k, p in presets.items()}))
    break
else:
    sys.exit("no PRESETS in " + ", ".join(sys.argv[1:]))
"""


# -------------------------------------------------------------------------- running one tree


def child_env(tree: Path) -> dict[str, str]:
    """The environment of a run from `tree`: its sources first on the path, one thread
    everywhere."""
    return {
        **os.environ,
        "PYTHONPATH": str(tree),
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "PYTHONHASHSEED": "0",
        "PYTHONDONTWRITEBYTECODE": "1",
    }


def list_presets(tree: Path) -> dict[str, tuple[int, int, int]]:
    """name -> (N, M, G) of the tree's presets, read in a child process of that tree."""
    proc = subprocess.run(
        [sys.executable, "-c", _LIST_PRESETS, *PRESET_MODULES],
        cwd=tempfile.gettempdir(),
        env=child_env(tree),
        capture_output=True,
        text=True,
        timeout=120,
    )
    if proc.returncode != 0:
        raise SystemExit(
            f"error: cannot read the presets of {tree}: {proc.stderr.strip().splitlines()[-1:]}"
        )
    return {name: tuple(shape) for name, shape in json.loads(proc.stdout).items()}


def train_args(
    preset: str,
    shape: tuple[int, int, int],
    runs_dir: Path,
    name: str,
    implementation: Optional[tuple[str, str]] = None,
) -> list[str]:
    """`redq train` arguments of a preset's short run (without the program name); `implementation`
    is (kernels, precision), else the tree's defaults (the pins' runs)."""
    n_critics, m_subset, utd = shape
    n_small = min(n_critics, MAX_CRITICS)
    chosen = (
        ["--kernels", implementation[0], "--precision", implementation[1]] if implementation else []
    )
    return [
        "train",
        ENV_ID,
        "--algo",
        preset,
        "-N",
        str(n_small),
        "-M",
        str(min(m_subset, n_small)),
        "-G",
        str(min(utd, MAX_UTD)),
        *RUN_FLAGS,
        *chosen,
        "--runs-dir",
        str(runs_dir),
        "--name",
        name,
    ]


def run_in_tree(tree: Path, args: list[str], workdir: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", _TRAIN_IN_TREE, str(tree), *args],
        cwd=workdir,
        env=child_env(tree),
        capture_output=True,
        text=True,
        timeout=900,
    )


# -------------------------------------------------------------------------- reading a run folder


def read_csv_without_wall_clock(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return [
            {k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS}
            for row in csv.DictReader(fh)
        ]


def final_checkpoint_dir(run_dir: Path) -> Path:
    """checkpoints/<name in the `latest` file>, else the step folder with the highest step (any
    digit padding)."""
    root = run_dir / "checkpoints"
    pointer = root / "latest"
    if pointer.is_file():
        return root / pointer.read_text().strip()
    steps = [
        p
        for p in root.iterdir()
        if p.is_dir() and p.name.startswith("step-") and p.name[5:].isdigit()
    ]
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {root}")
    return max(steps, key=lambda p: int(p.name[5:]))


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts / lists of a state.pt to {"agent/policy/trunk.0.weight": leaf, ...}."""
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, (list, tuple)):
        items = enumerate(value)
    else:
        return {prefix: value}
    out: dict[str, Any] = {}
    for key, item in items:
        out.update(flatten(item, f"{prefix}/{key}" if prefix else str(key)))
    return out


def final_state(run_dir: Path) -> dict[str, Any]:
    """Agent state and torch RNG of the final checkpoint, flattened (tensors and the optimizers'
    plain numbers)."""
    data = (final_checkpoint_dir(run_dir) / "state.pt").read_bytes()
    state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    return flatten({k: v for k, v in state.items() if k in ("agent", "torch_rng")})


# -------------------------------------------------------------------------- comparing two runs


def first_csv_difference(base_dir: Path, ours_dir: Path) -> Optional[str]:
    for name in COMPARED_CSVS:
        base, ours = (
            read_csv_without_wall_clock(base_dir / name),
            read_csv_without_wall_clock(ours_dir / name),
        )
        if len(base) != len(ours):
            return f"{name}: {len(base)} rows in the baseline, {len(ours)} in the working tree"
        for index, (row_base, row_ours) in enumerate(zip(base, ours)):
            for column in (
                row_base.keys() & row_ours.keys()
            ):  # a column only one version writes is no numerics
                if row_base[column] != row_ours[column]:
                    gap = abs(float(row_base[column]) - float(row_ours[column]))
                    return (
                        f"{name} row {index + 1} {column}: "
                        f"{row_base[column]} vs {row_ours[column]} "
                        f"(|diff| {gap:.3g})"
                    )
    return None


def tensor_gap(base: torch.Tensor, ours: torch.Tensor) -> str:
    if base.shape != ours.shape or base.dtype != ours.dtype:
        return f"{tuple(base.shape)} {base.dtype} vs {tuple(ours.shape)} {ours.dtype}"
    if not base.is_floating_point():
        return f"{int((base != ours).sum())} of {base.numel()} elements differ"
    gap = (base.double() - ours.double()).abs()
    scale = base.double().abs().max().clamp_min(1e-30)
    return (
        f"{int((gap > 0).sum())} of {base.numel()} elements differ, "
        f"max |diff| {gap.max().item():.3g} "
        f"(relative to max |value| {gap.max().item() / scale.item():.3g})"
    )


def first_state_difference(base_dir: Path, ours_dir: Path) -> Optional[str]:
    base, ours = final_state(base_dir), final_state(ours_dir)
    if base.keys() != ours.keys():
        only_base, only_ours = sorted(base.keys() - ours.keys()), sorted(ours.keys() - base.keys())
        return (
            f"state.pt keys differ: only in the baseline {only_base[:3]}, only here {only_ours[:3]}"
        )
    for key in base:
        b, o = base[key], ours[key]
        if isinstance(b, torch.Tensor) and isinstance(o, torch.Tensor):
            if b.shape != o.shape or b.dtype != o.dtype or not torch.equal(b, o):
                return f"state.pt {key}: {tensor_gap(b, o)}"
        elif b != o:
            return f"state.pt {key}: {b!r} vs {o!r}"
    return None


def compare_preset(
    preset: str,
    base_tree: Path,
    ours_tree: Path,
    args: list[str],
    workdir: Path,
    run_name: Optional[str] = None,
) -> dict:
    """Train `args` in both trees and compare; `run_name` is the run folder's name (--name), the
    preset's by default."""
    record = {"preset": run_name or preset, "args": args}
    run_dirs, refusals = {}, {}
    for side, tree in (("baseline", base_tree), ("working tree", ours_tree)):
        side_dir = workdir / side.replace(" ", "-")
        side_dir.mkdir(exist_ok=True)
        side_args = [a if a != RUNS_PLACEHOLDER else str(side_dir) for a in args]
        proc = run_in_tree(tree, side_args, workdir)
        tail = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-3:]
        if proc.returncode == 2:  # a usage error: compared as a message below
            refusals[side] = " | ".join(tail)
            continue
        if proc.returncode != 0:
            return {
                **record,
                "status": "error",
                "detail": f"{side} run exited {proc.returncode}: {' | '.join(tail)}",
            }
        run_dirs[side] = side_dir / (run_name or preset)
    if refusals:
        if len(refusals) == 2 and refusals["baseline"] == refusals["working tree"]:
            return {**record, "status": "refused by both", "detail": refusals["baseline"]}
        return {
            **record,
            "status": "differs",
            "detail": f"exit 2 in {' and '.join(refusals)} only: {refusals}",
        }
    difference = first_csv_difference(
        run_dirs["baseline"], run_dirs["working tree"]
    ) or first_state_difference(run_dirs["baseline"], run_dirs["working tree"])
    if difference is None:
        tensors = sum(
            isinstance(v, torch.Tensor) for v in final_state(run_dirs["working tree"]).values()
        )
        return {
            **record,
            "status": "identical",
            "detail": f"episodes.csv, evals.csv and {tensors} state.pt tensors bit for bit",
        }
    return {**record, "status": "differs", "detail": difference}


# -------------------------------------------------------------------------- pins for the test suite


def pin_statistics(run_dir: Path) -> dict[str, Any]:
    """The numbers tests/test_numerics_pins.py pins: returns and a few statistics of the final
    weights."""
    state = final_state(run_dir)
    episodes = read_csv_without_wall_clock(run_dir / "episodes.csv")
    evals = read_csv_without_wall_clock(run_dir / "evals.csv")

    def group(prefix: str) -> list[torch.Tensor]:
        return [
            v.double()
            for k, v in state.items()
            if k.startswith(prefix) and isinstance(v, torch.Tensor)
        ]

    stats: dict[str, Any] = {
        "episode_returns": [float(r["return"]) for r in episodes],
        "eval_returns": [float(r["mean_return"]) for r in evals],
        "log_alpha": state["agent/log_alpha"].item(),
    }
    for name in ("policy", "critic_ensemble", "target_ensemble"):
        tensors = group(f"agent/{name}/")
        stats[f"{name}_sum"] = sum(t.sum().item() for t in tensors)
        stats[f"{name}_sum_sq"] = sum(t.square().sum().item() for t in tensors)
    stats["policy_first_layer"] = (
        first_matrix(state, "agent/policy/").flatten()[[0, 5, 17, 40]].tolist()
    )
    stats["critic_first_layer"] = (
        first_matrix(state, "agent/critic_ensemble/").flatten()[[0, 9, 33, 70]].tolist()
    )
    return stats


def first_matrix(state: dict[str, torch.Tensor], prefix: str) -> torch.Tensor:
    """The first weight matrix of a network, in state-dict order (trunk.0 before trunk.2, weights.0
    before weights.1).

    A batch-renorm layer before it (CrossQ) has a weight of shape [1, width] (or [N, 1, width]): not
    a matrix.
    """
    return next(
        v
        for k, v in state.items()
        if k.startswith(prefix)
        and isinstance(v, torch.Tensor)
        and "weight" in k
        and v.dim() >= 2
        and v.shape[-2] > 1
    )


def pin_run_args(preset: str, shape: tuple[int, int, int], runs_dir: Path) -> list[str]:
    """The short run of a preset as the test suite trains it (the same run the guard compares)."""
    return train_args(preset, shape, runs_dir, preset)


def print_pins() -> int:
    presets = list_presets(ROOT)
    pins = {}
    with tempfile.TemporaryDirectory(prefix="numerics-pins-") as tmp:
        for preset, shape in presets.items():
            proc = run_in_tree(ROOT, pin_run_args(preset, shape, Path(tmp)), Path(tmp))
            if proc.returncode != 0:
                raise SystemExit(
                    f"error: {preset} run exited {proc.returncode}: {proc.stderr.strip()}"
                )
            pins[preset] = pin_statistics(Path(tmp) / preset)
    print(f"# python bench/numerics_guard.py --print-pins  (torch {torch.__version__})")
    print("PINS = {")
    for preset, stats in pins.items():
        print(f"    {preset!r}: {{")
        for key, value in stats.items():
            print(f"        {key!r}: {json.dumps(value)},")
        print("    },")
    print("}")
    return 0


# -------------------------------------------------------------------------- main


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n", 1)[0].split()))
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--baseline",
        metavar="REV",
        help="git revision to compare against; exported with "
        "`git archive` into a temp dir and removed after. [default: none]",
    )
    which.add_argument(
        "--baseline-src",
        type=Path,
        metavar="PATH",
        help=(
            "an existing checkout of the older version (its root, holding redq_cli/). "
            "[default: none]"
        ),
    )
    p.add_argument(
        "--presets",
        default=None,
        help="comma list of presets to compare. [default: every preset of either tree]",
    )
    p.add_argument(
        "--kernels",
        default=",".join(DEFAULT_KERNELS),
        help="comma list of `--kernels` implementations each preset runs under (compiled "
        "compiles for minutes per run). [default: %(default)s]",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON document instead of lines. [default: off]",
    )
    p.add_argument(
        "--print-pins",
        action="store_true",
        help=(
            "run this tree only and print the pins tests/test_numerics_pins.py uses. [default: off]"
        ),
    )
    p.add_argument(
        "--keep-runs",
        type=Path,
        default=None,
        help=(
            "write the run folders here and keep them (must not exist). "
            "[default: a temp dir, removed]"
        ),
    )
    args = p.parse_args(argv)
    if not args.print_pins and args.baseline is None and args.baseline_src is None:
        p.error("give --baseline REV or --baseline-src PATH (or --print-pins)")
    if (
        args.baseline_src is not None
        and not (args.baseline_src / "redq_cli" / "__init__.py").is_file()
    ):
        p.error(f"--baseline-src {args.baseline_src}: no redq_cli/ package there")
    if args.keep_runs is not None and args.keep_runs.exists():
        p.error(f"--keep-runs {args.keep_runs} already exists (nothing is overwritten)")
    return args


def usage_error(message: str) -> None:
    """Bad input: one line on stderr, exit code 2."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def export_revision(rev: str, parent: Path) -> Path:
    """The tracked files of `rev`, written under `parent` by `git archive` (the repository is only
    read)."""
    path = parent / "baseline-src"
    path.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev], capture_output=True
    )
    if archive.returncode != 0:
        usage_error(
            f"git archive {rev}: "
            f"{' '.join(archive.stderr.decode(errors='replace').strip().splitlines()[-1:])}"
        )
    subprocess.run(["tar", "-x", "-C", str(path)], input=archive.stdout, check=True)
    return path


def compare_trees(
    base_tree: Path,
    workdir: Path,
    only: Optional[list[str]],
    kernels: tuple[str, ...] = DEFAULT_KERNELS,
) -> list[dict]:
    base_presets, our_presets = list_presets(base_tree), list_presets(ROOT)
    names = list(dict.fromkeys([*our_presets, *base_presets]))
    if only is not None:
        unknown = [n for n in only if n not in names]
        if unknown:
            usage_error(f"--presets {','.join(unknown)}: in neither tree (have {', '.join(names)})")
        names = only
    results = []
    for preset in names:
        if preset not in base_presets or preset not in our_presets:
            where = "working tree" if preset in our_presets else "baseline"
            results.append(
                {
                    "preset": preset,
                    "status": f"only in {where}",
                    "detail": "not compared: the other tree has no such preset",
                }
            )
            continue
        for implementation, precision in implementations(kernels):
            name = f"{preset}-{implementation}-{precision}"
            args = train_args(
                preset,
                our_presets[preset],
                Path(RUNS_PLACEHOLDER),
                name,
                (implementation, precision),
            )
            results.append(compare_preset(preset, base_tree, ROOT, args, workdir, run_name=name))
            print(f"{name}: {results[-1]['status']}", file=sys.stderr, flush=True)
    return results


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.print_pins:
        return print_pins()
    with tempfile.TemporaryDirectory(prefix="numerics-guard-") as tmp:
        workdir = args.keep_runs or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        base_tree = (
            args.baseline_src.resolve()
            if args.baseline_src
            else export_revision(args.baseline, Path(tmp))
        )
        only = [n.strip() for n in args.presets.split(",")] if args.presets else None
        kernels = tuple(k.strip() for k in args.kernels.split(",") if k.strip())
        results = compare_trees(base_tree, workdir, only, kernels)
    compared = [r for r in results if not r["status"].startswith("only in")]
    ok = bool(compared) and all(r["status"] in ("identical", "refused by both") for r in compared)
    if args.json:
        print(
            json.dumps(
                {
                    "baseline": args.baseline or str(args.baseline_src),
                    "working_tree": str(ROOT),
                    "torch": torch.__version__,
                    "identical": ok,
                    "results": results,
                },
                indent=2,
            )
        )
    else:
        for r in results:
            print(f"{r['preset']:<22}{r['status']:<18}{r['detail']}")
        skipped = [r["preset"] for r in results if r["status"].startswith("only in")]
        verdict = (
            "all compared presets identical"
            if ok
            else "NOT identical"
            if compared
            else "nothing compared"
        )
        print(
            verdict
            + (f"; not compared (preset in one tree only): {', '.join(skipped)}" if skipped else "")
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
