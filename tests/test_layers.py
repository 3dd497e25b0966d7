"""The package folders are its layers: a module imports only its own layer or lower ones.

Layer order, lowest first: errors, formatting, returns, checks < algo (with algo/kernels)
< runs < train < analysis < sweep < cli and api (cli may use api). Every import in every module
(top level and inside functions) is read with `ast`, so a lazy import cannot hide a layer break.
The second check keeps the cheap layers cheap: algo/ and runs/ load no rendering, plotting,
video or cluster library at import time, and the modules the torch-free start goes through
(`redq --help`, `redq ls`, option errors, `import redq_cli.api`) import no torch at top level.
The third finds no import circle among the modules, lazy imports inside functions included.
Inside algo/ the modules are layers too (ALGO_RANK): the settings, the networks, the update's parts,
the agent, the updates, the faster implementations, make_agent.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path
from typing import Optional

PACKAGE = Path(__file__).resolve().parents[1] / "redq_cli"

# Rank of each layer; a module may import a module of equal or lower rank.
LAYER_RANK = {
    "errors": 0,
    "formatting": 0,
    "returns": 0,
    "checks": 0,
    "cpu_kind": 0,
    "number_limits": 0,
    "user_cache": 0,
    "algo": 1,
    "runs": 2,
    "train": 3,
    "analysis": 4,
    "sweep": 5,
    "api": 6,
    "cli": 7,
}
# redq_cli/__init__.py holds only the version (lowest); redq_cli/__main__.py starts the CLI (top).
ROOT_RANK = 0
MAIN_RANK = 8


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_rank(module: str) -> int:
    """Rank of a redq_cli module named by its dotted name ("redq_cli.train.trainer")."""
    parts = module.split(".")
    if len(parts) == 1:
        return ROOT_RANK
    if parts[1] == "__main__":
        return MAIN_RANK
    return LAYER_RANK[parts[1]]


def imports_of(path: Path, top_level_only: bool = False) -> list[tuple[int, str]]:
    """(line, imported module) for every import in a package file; relative imports resolved."""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    return imports_in(path.read_text(), package, top_level_only, filename=str(path))


def imports_in(
    source: str, package: list[str], top_level_only: bool = False, filename: str = "<source>"
) -> list[tuple[int, str]]:
    """(line, imported module) for the imports of `source`, a module of the dotted package
    `package`."""
    tree = ast.parse(source, filename=filename)
    if top_level_only:
        # Everything outside function and class bodies runs at import time (try / if blocks
        # included), except the body of `if TYPE_CHECKING:`.
        nodes = [
            n
            for top in tree.body
            if not isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and not is_type_checking_block(top)
            for n in ast.walk(top)
        ]
    else:
        nodes = list(ast.walk(tree))
    found = []
    for node in nodes:
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            found.append((node.lineno, base))
            # `from redq_cli.cli import train` imports the module redq_cli.cli.train.
            if base == "redq_cli" or base.startswith("redq_cli."):
                folder = PACKAGE.parent.joinpath(*base.split("."))
                found += [
                    (node.lineno, f"{base}.{alias.name}")
                    for alias in node.names
                    if (folder / f"{alias.name}.py").exists() or (folder / alias.name).is_dir()
                ]
    return found


def is_type_checking_block(node: ast.stmt) -> bool:
    test = getattr(node, "test", None) if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def package_modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_every_layer_is_known():
    for path in package_modules():
        layer_rank(module_name(path))  # KeyError names an unlisted folder


def test_no_module_imports_a_higher_layer():
    breaks = []
    for path in package_modules():
        own = layer_rank(module_name(path))
        for line, target in imports_of(path):
            if target.startswith("redq_cli.") and layer_rank(target) > own:
                breaks.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}")
    assert not breaks, "imports of a higher layer:\n" + "\n".join(breaks)


def top_level_breaks(paths, banned_prefixes) -> list[str]:
    breaks = []
    for path in paths:
        for line, target in imports_of(path, top_level_only=True):
            if any(target == p or target.startswith(p + ".") for p in banned_prefixes):
                breaks.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}")
    return breaks


def test_algo_and_runs_load_no_rendering_plotting_video_or_cluster_library():
    paths = sorted((PACKAGE / "algo").rglob("*.py")) + sorted((PACKAGE / "runs").rglob("*.py"))
    banned = [
        "gymnasium.wrappers.rendering",
        "gymnasium.utils.save_video",
        "pygame",
        "matplotlib",
        "moviepy",
        "imageio",
        "ray",
    ]
    breaks = top_level_breaks(paths, banned)
    assert not breaks, "heavy imports at top level:\n" + "\n".join(breaks)


TORCH_FREE = [
    "algo/kernels/__init__.py",
    "algo/config.py",
    "runs/records.py",
    "runs/paths.py",
    "runs/durable.py",
    "runs/reading.py",
    "runs/folders.py",
    "runs/csv_logs.py",
    "analysis/listing.py",
    "api.py",
    *sorted(str(p.relative_to(PACKAGE)) for p in (PACKAGE / "cli").glob("*.py")),
]


def test_the_torch_free_start_imports_no_torch_at_top_level():
    breaks = top_level_breaks([PACKAGE / rel for rel in TORCH_FREE], ["torch"])
    assert not breaks, "torch at top level on the torch-free start:\n" + "\n".join(breaks)


def test_wandb_loads_only_inside_the_tracking_listener():
    """`--track`'s wandb takes seconds to import: no module loads it at import time, and only the
    W&B listener (train/wandb_tracking.py) imports it at all, inside its functions."""
    assert not top_level_breaks(package_modules(), ["wandb"])
    importers = {
        str(path.relative_to(PACKAGE))
        for path in package_modules()
        if any(target.split(".")[0] == "wandb" for _, target in imports_of(path))
    }
    assert importers == {"train/wandb_tracking.py"}


def test_the_scanner_sees_in_function_relative_and_top_level_imports():
    """An empty list of breaks means something only if the scanner finds every kind of import."""
    source = (
        "import torch\n"
        "try:\n    import matplotlib\nexcept ImportError:\n    pass\n"
        "def f():\n    from ..sweep import command\n    import redq_cli.cli.app\n"
        "from redq_cli import api, __version__\n"
        "if TYPE_CHECKING:\n    from redq_cli.analysis.policy import Policy\n"
    )
    package = ["redq_cli", "train"]
    assert sorted(imports_in(source, package)) == [
        (1, "torch"),
        (3, "matplotlib"),
        (7, "redq_cli.sweep"),
        (7, "redq_cli.sweep.command"),
        (8, "redq_cli.cli.app"),
        (9, "redq_cli"),
        (9, "redq_cli.api"),
        (11, "redq_cli.analysis.policy"),
    ]
    assert sorted(imports_in(source, package, top_level_only=True)) == [
        (1, "torch"),
        (3, "matplotlib"),
        (9, "redq_cli"),
        (9, "redq_cli.api"),
    ]
    assert layer_rank("redq_cli.sweep") > layer_rank("redq_cli.train.trainer")
    assert (
        layer_rank("redq_cli.cli.app")
        > layer_rank("redq_cli.api")
        > layer_rank("redq_cli.sweep.command")
    )


def import_graph(paths) -> dict[str, set[str]]:
    """redq_cli module -> the redq_cli modules it imports anywhere (in functions and TYPE_CHECKING
    blocks too)."""
    modules = {module_name(path): path for path in paths}
    return {
        name: {target for _, target in imports_of(path) if target in modules and target != name}
        for name, path in modules.items()
    }


def import_cycle(graph: dict[str, set[str]]) -> Optional[list[str]]:
    """One import circle of `graph` (its modules, the first repeated at the end), or None."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as error:
        return list(error.args[1])
    return None


def test_no_import_circle_even_through_imports_inside_functions():
    cycle = import_cycle(import_graph(package_modules()))
    assert cycle is None, "an import circle: " + " -> ".join(cycle or [])


# Rank of each module inside algo/, lowest first; an algo module imports only algo modules of equal
# or lower rank. The torch-free settings (config, presets, checks, the --kernels choice) lie lowest.
ALGO_RANK = {
    "networks": ("batch_renorm", "nets", "buffer"),
    "parts": ("updates.parts",),
    "agent": ("agent",),
    "updates": ("updates", "updates.redq", "updates.crossq"),
    "implementations": ("kernels",),
    "make_agent": ("make_agent",),
}


def algo_rank(module: str) -> int:
    """0 for the settings; else the rank of the ALGO_RANK row naming the module or its package."""
    inside = module.removeprefix("redq_cli.algo").lstrip(".")
    for rank, names in enumerate(ALGO_RANK.values(), 1):
        if any(inside == name or inside.startswith(name + ".") for name in names):
            return rank
    return 0


def test_no_algo_module_imports_an_upper_one_or_closes_a_circle():
    paths = sorted((PACKAGE / "algo").rglob("*.py"))
    breaks = [
        f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
        for path in paths
        for line, target in imports_of(path)
        if target.startswith("redq_cli.algo") and algo_rank(target) > algo_rank(module_name(path))
    ]
    assert not breaks, "upward imports inside algo/:\n" + "\n".join(breaks)
    cycle = import_cycle(import_graph(paths))
    assert cycle is None, "an import circle inside algo/: " + " -> ".join(cycle or [])
    assert algo_rank("redq_cli.algo.kernels.speed") > algo_rank("redq_cli.algo.agent") > 0
    assert algo_rank("redq_cli.algo.kernel_choice") == algo_rank("redq_cli.algo.config") == 0


def test_the_readable_updates_know_no_faster_implementation():
    """algo/updates/ (one file per algorithm) imports nothing of algo/kernels/: the implementations
    wrap its parts from outside (make_agent.py), never the other way round; and agent.py imports
    only kernels modules that import no agent, update or implementation back."""
    updates = sorted((PACKAGE / "algo" / "updates").glob("*.py"))
    assert {path.name for path in updates} >= {"redq.py", "crossq.py"}
    found = [
        f"{path.name}:{line} imports {target}"
        for path in updates
        for line, target in imports_of(path)
        if target.startswith("redq_cli.algo.kernels")
    ]
    assert found == []
    kernels_of_agent = [
        target
        for _, target in imports_of(PACKAGE / "algo" / "agent.py")
        if target.startswith("redq_cli.algo.kernels")
    ]
    assert kernels_of_agent == []  # the choice it records is algo/kernel_choice.py's


def test_the_circle_check_finds_a_lazy_import_circle():
    """The check means something only if it sees a circle closed by an import inside a function."""
    agent = "from redq_cli.algo.buffer import Batch\n"
    buffer = "def sample():\n    from redq_cli.algo.agent import Agent\n"
    graph = {
        "redq_cli.algo.agent": {t for _, t in imports_in(agent, ["redq_cli", "algo"])},
        "redq_cli.algo.buffer": {t for _, t in imports_in(buffer, ["redq_cli", "algo"])},
    }
    assert sorted(import_cycle(graph)[:-1]) == ["redq_cli.algo.agent", "redq_cli.algo.buffer"]
    assert (
        import_cycle(
            {"redq_cli.algo.agent": {"redq_cli.algo.buffer"}, "redq_cli.algo.buffer": set()}
        )
        is None
    )


# ---------------------------------------------------------------------------- tests/ and bench/

REPO = PACKAGE.parent
# Test modules that test a bench script's own functions in-process (the only imports across the
# two).
TESTS_OF_BENCH_SCRIPTS = {
    "test_bench_scripts.py": {
        "bf16_learning",
        "common",
        "floor",
        "peers",
        "peers_worker",
        "phases",
        "whole_update",
    },
    "test_numerics_pins.py": {"numerics_guard"},
    "test_attack_runner.py": {"attack_results", "forked"},
}


def cross_imports(folder: Path, other: Path) -> list[str]:
    """'file:line: module' for each import in `folder`'s modules of a module of `other` (top-level
    names of its .py files), and each line putting `other` on sys.path; testkit/ is what both may
    share."""
    mine, theirs = {p.stem for p in folder.glob("*.py")}, {p.stem for p in other.glob("*.py")}
    found = []
    for path in sorted(p for p in folder.glob("*.py") if p != Path(__file__).resolve()):
        source = path.read_text()
        allowed = TESTS_OF_BENCH_SCRIPTS.get(path.name, set()) if folder.name == "tests" else set()
        for line, name in imports_in(source, [], filename=str(path)):
            top = name.split(".")[0]
            if top in theirs and top not in mine and top not in allowed:
                found.append(f"{path.name}:{line}: {name}")
        for number, text in enumerate(source.splitlines(), 1):
            if "sys.path" in text and f'"{other.name}"' in text and not allowed:
                found.append(f"{path.name}:{number}: puts {other.name}/ on sys.path")
    return found


def test_tests_and_bench_do_not_import_each_other():
    """What both need (the reference implementation, the redq runner, the hostile-run toolkit) is in
    testkit/."""
    assert cross_imports(REPO / "bench", REPO / "tests") == []
    assert cross_imports(REPO / "tests", REPO / "bench") == []


def test_the_cross_import_check_sees_an_import_and_a_path(tmp_path):
    (tmp_path / "bench").mkdir()
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "helpers.py").write_text("X = 1\n")
    (tmp_path / "bench" / "tool.py").write_text(
        'import sys\nsys.path.insert(0, str(ROOT / "tests"))\ndef f():\n    from helpers import X\n'
    )
    assert cross_imports(tmp_path / "bench", tmp_path / "tests") == [
        "tool.py:4: helpers",
        "tool.py:2: puts tests/ on sys.path",
    ]


def test_no_test_module_imports_another():
    """Helpers two test modules share live in tests/helpers.py (or conftest.py), never in a test
    module."""
    found = [
        f"{path.name}:{line}: {name}"
        for path in sorted((REPO / "tests").glob("*.py"))
        for line, name in imports_in(path.read_text(), [], filename=str(path))
        if name.startswith("test_")
    ]
    assert found == []
