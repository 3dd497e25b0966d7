"""The third pass's number and process classes (issue 41 items 5 and 7), run by bench/attacks.py.

Numbers that are not numbers: option values of 10**12, NaN or out of range, a policy of NaN weights,
NaN or infinite returns in a run's CSVs, training time that goes back, damaged rates in the sweep
estimate's cache (`true`, `Infinity`, 1e-300) and a cache that cannot be written; the second pass's
leftovers (the API's policy on observations that are not numbers, `--config` from a pipe); and a
sweep killed with SIGKILL, whose workers must stop with it. tests/test_hardening_numbers.py holds
the same classes as tests.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from attack_checks import nothing
from attack_classes import Attack, api_call

from testkit.cli_runner import redq
from testkit.hostile import poison_policy

KLASS = "numbers (third pass): "
BIG = str(10**12)
EVAL = ["eval", "{run}", "--episodes", "1", "--max-steps", "5"]
PLOT = ["plot", "{runs}", "--json", "--out", "{runs}/../figures/c.png"]
DRY = [
    "sweep",
    "--algo",
    "sac",
    "--env",
    "Pendulum-v1",
    "--seeds",
    "3",
    "--steps",
    "3000",
    "--name",
    "sw",
    "--workers",
    "1",
    "--threads",
    "1",
    "--dry-run",
    "--runs-dir",
    "{runs}",
]


def _nan_policy(run: Path, outside: Path) -> None:
    """The latest checkpoint's policy weights NaN, its checksum made to match (a diverged run)."""
    poison_policy(run)


def _column(name: str, column: str, value: str):
    def setup(run: Path, outside: Path) -> None:
        lines = list(csv.reader(open(run / name, newline="")))
        i = lines[0].index(column)
        for line in lines[1:]:
            line[i] = value
        with open(run / name, "w", newline="") as fh:
            csv.writer(fh).writerows(lines)

    return setup


def _time_set_back(run: Path, outside: Path) -> None:
    status = json.loads((run / "status.json").read_text())
    status.pop("train_time_s", None)
    status["sessions"][0]["ended_at"] = "2020-01-01T00:00:00Z"
    (run / "status.json").write_text(json.dumps(status))
    for name in ("episodes.csv", "evals.csv"):
        _column(name, "time_s", "-18000.0")(run, outside)


def _damaged_rate(value: str):
    def setup(run: Path, outside: Path) -> None:
        redq(*[a.format(runs=run.parent) for a in DRY], check=True)  # a real cache, timed here
        cache = run.parent / "sw" / "rates.json"
        data = json.loads(cache.read_text())
        text = cache.read_text()
        for entry in data["rates"].values():
            text = text.replace(
                f'"env_steps_per_s": {json.dumps(entry["env_steps_per_s"])}',
                f'"env_steps_per_s": {value}',
            )
        cache.write_text(text)

    return setup


def _said(*fragments: str):
    def check(run: Path, outside: Path, results: list) -> list[str]:
        text = results[0]["text"]
        return [f"does not say {f!r}" for f in fragments if f not in text]

    return check


def _no_nan(run: Path, outside: Path, results: list) -> list[str]:
    # JSON's "key": NaN, or the table's "nan ± nan" (an error message may name NaN in words)
    said = (": NaN", ": Infinity", ": -Infinity", "nan ±")
    problems = [f"{word!r} in the output" for word in said if word in results[0]["text"]]
    results_file = run / "eval_results.jsonl"
    if results_file.exists() and "NaN" in results_file.read_text():
        problems.append("NaN in eval_results.jsonl")
    return problems


def _not_negative(run: Path, outside: Path, results: list) -> list[str]:
    text = results[0]["text"]
    problems = ["negative hours"] if '_hours": -' in text else []
    if "set back" not in text or "goes back" not in text:
        problems.append("time going back is not flagged")
    return problems


PIPE = (
    "import os; r, w = os.pipe(); os.write(w, b'steps = 1234\\n'); os.close(w)\n    "
    "from redq_cli.cli import main\n    "
    "code = main(['train', 'Pendulum-v1', '--config', f'/dev/fd/{r}', '--print-config'])\n    "
    "sys.exit(code)"
)

# A real sweep with two workers, killed with SIGKILL once both train: its workers must be gone soon.
SIGKILL_SWEEP = """
import json, os, signal, subprocess, sys, tempfile, time
from pathlib import Path
runs = Path(tempfile.mkdtemp())
args = ["sweep", "--algo", "sac", "--env", "Pendulum-v1", "--seeds", "0,1", "--steps", "100000",
        "--start-steps", "256", "--batch-size", "64", "--hidden", "32,32", "--eval-every", "0",
        "--save-every", "100000", "--name", "sw", "--workers", "2", "--threads", "1",
        "--no-estimate", "--runs-dir", str(runs)]
sweep = subprocess.Popen([sys.executable, "-m", "redq_cli", *args], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
def alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in "ZX"
    except OSError:
        return False
def running():
    states = [json.loads(p.read_text()).get("state") if p.stat().st_size else None
              for p in runs.glob("sw/*/status.json")]
    return states.count("running")
deadline = time.monotonic() + 240
while running() < 2 and time.monotonic() < deadline and sweep.poll() is None:
    time.sleep(0.5)
workers = [int(c) for t in Path(f"/proc/{sweep.pid}/task").glob("*")
           for c in (t / "children").read_text().split()
           if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
sweep.send_signal(signal.SIGKILL)
sweep.wait()
deadline = time.monotonic() + 30
while any(alive(p) for p in workers) and time.monotonic() < deadline:
    time.sleep(0.2)
left = [p for p in workers if alive(p)]
for p in left:
    os.kill(p, signal.SIGKILL)
print(f"{len(workers)} workers, {len(left)} left running after the sweep's SIGKILL")
sys.exit(1 if left or len(workers) != 2 else 0)
"""

ATTACKS = [
    Attack(
        "plot --points 10^12",
        KLASS + "options in range",
        nothing,
        [*PLOT, "--points", BIG],
        ok=(2,),
    ),
    Attack(
        "plot --smooth 10^12",
        KLASS + "options in range",
        nothing,
        [*PLOT, "--smooth", BIG],
        ok=(2,),
    ),
    Attack(
        "eval --episodes 10^12",
        KLASS + "options in range",
        nothing,
        [*EVAL, "--episodes", BIG],
        ok=(2,),
        limits={"RLIMIT_AS": 3 * 2**30},
    ),
    Attack("eval --seed -5", KLASS + "options in range", nothing, [*EVAL, "--seed", "-5"], ok=(2,)),
    Attack(
        "sweep --workers 10^12 --dry-run",
        KLASS + "options in range",
        nothing,
        [*DRY, "--workers", BIG],
        ok=(2,),
    ),
    Attack(
        "sweep --cpus-per-run nan --dry-run",
        KLASS + "options in range",
        nothing,
        [*DRY, "--cpus-per-run", "nan"],
        ok=(2,),
    ),
    Attack(
        "eval of a NaN policy",
        KLASS + "not a number",
        _nan_policy,
        [*EVAL, "--json"],
        ok=(1,),
        check=_no_nan,
    ),
    Attack(
        "plot --json with NaN returns",
        KLASS + "not a number",
        _column("evals.csv", "mean_return", "nan"),
        [*PLOT, "--metric", "eval"],
        ok=(0, 2),
        check=_no_nan,
    ),
    Attack(
        "ls --json with inf returns",
        KLASS + "not a number",
        _column("episodes.csv", "return", "inf"),
        ["ls", "{runs}", "--json"],
        ok=(0,),
        check=_no_nan,
    ),
    Attack(
        "a clock set back (ls --json)",
        KLASS + "time going back",
        _time_set_back,
        ["ls", "{runs}", "--json"],
        ok=(0,),
        check=_not_negative,
    ),
    Attack(
        "rates.json rate true",
        KLASS + "rate cache",
        _damaged_rate("true"),
        DRY,
        ok=(0,),
        check=_said("1 rate(s) timed now"),
    ),
    Attack(
        "rates.json rate Infinity",
        KLASS + "rate cache",
        _damaged_rate("Infinity"),
        DRY,
        ok=(0,),
        check=_said("1 rate(s) timed now"),
    ),
    Attack(
        "rates.json rate 1e-300",
        KLASS + "rate cache",
        _damaged_rate("1e-300"),
        DRY,
        ok=(0,),
        check=_said("1 rate(s) timed now"),
    ),
    Attack(
        "rates.json a folder",
        KLASS + "rate cache",
        lambda r, o: (r.parent / "sw" / "rates.json").mkdir(parents=True),
        DRY,
        ok=(0,),
        check=_said("cannot keep the measured rates"),
    ),
    Attack(
        "api policy('a string')",
        KLASS + "python api",
        nothing,
        api_call("api.load_policy(run)('a string')"),
        ok=(2,),
    ),
    Attack(
        "api policy({'obs': 1})",
        KLASS + "python api",
        nothing,
        api_call("api.load_policy(run)({'obs': 1})"),
        ok=(2,),
    ),
    Attack(
        "api policy(ragged list)",
        KLASS + "python api",
        nothing,
        api_call("api.load_policy(run)([[0.0, 1.0, 2.0], [1.0]])"),
        ok=(2,),
    ),
    Attack(
        "--config <(printf ...) (a pipe)",
        KLASS + "hangs and tracebacks",
        nothing,
        api_call(PIPE),
        ok=(0,),
        check=_said("steps = 1234"),
    ),
    Attack(
        "sweep killed with SIGKILL",
        KLASS + "processes left behind",
        nothing,
        ["python", SIGKILL_SWEEP],
        ok=(0,),
    ),
]


__all__ = ["ATTACKS"]
