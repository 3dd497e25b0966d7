"""Attack classes tried on a run folder beyond the test suite; prints held/broke per class
(docs/reliability.md).

Each attack damages a fresh copy of one small real run, runs one `redq`
command in a subprocess with a time limit, and counts as *held* when the
command exits 0 or 2, prints no traceback, finishes in time (no hang on a
FIFO), and leaves the `outside/` folder beside the run byte-identical.

    python bench/attacks.py [--json bench/results/attacks.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# One thread per attacked process: the attacks test behaviour, not speed, and on a small shared
# machine torch's default of one thread per core only makes the processes of one attack fight each
# other. Set before torch is imported, so that the forked children (bench/forked.py) inherit it too.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
os.environ.update(ONE_THREAD)
sys.path.insert(0, str(ROOT))  # testkit/, shared with the tests

from testkit.hostile import edit_json, lab, latest_checkpoint, make_small_run, snapshot  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))  # the sibling modules below, imported after it (E402)
from attack_checks import fifo  # noqa: E402
from attack_checks import relink as link  # noqa: E402
from attack_classes import ATTACKS as SECOND_PASS  # noqa: E402
from attack_classes import Attack, write_template_config  # noqa: E402
from attack_results import record  # noqa: E402
from attack_third_numbers import ATTACKS as THIRD_NUMBERS  # noqa: E402  issue 41 items 5 and 7
from attack_third_records import ATTACKS as THIRD_RECORDS  # noqa: E402  issue 41 items 1-4
from forked import Forked, warm  # noqa: E402

EVAL = ["eval", "{run}", "--episodes", "1", "--max-steps", "3"]
RESUME = ["resume", "{run}", "--steps", "400", "--quiet"]
RENDER = ["render", "{run}", "--max-steps", "3"]
LS = ["ls", "{runs}"]

ATTACKS = [
    ("FIFO as state.pt", lambda r, o: fifo(latest_checkpoint(r) / "state.pt"), EVAL),
    ("FIFO as meta.json", lambda r, o: fifo(latest_checkpoint(r) / "meta.json"), EVAL),
    ("FIFO as config.json", lambda r, o: fifo(r / "config.json"), EVAL),
    ("FIFO as the latest pointer", lambda r, o: fifo(r / "checkpoints" / "latest"), EVAL),
    (
        "FIFO as episodes.csv (ls)",
        lambda r, o: fifo(r / "episodes.csv"),
        LS,  # named, exit 1
        {
            "ok": (1,),
            "check": lambda r, o, res: (
                []
                if f"damaged run {r}" in res[0]["text"]
                and "error: 1 of 1 runs damaged" in res[0]["text"]
                else ["the damaged run is not named"]
            ),
        },
    ),
    ("FIFO as episodes.csv (resume)", lambda r, o: fifo(r / "episodes.csv"), RESUME),
    ("FIFO as status.json (resume)", lambda r, o: fifo(r / "status.json"), RESUME),
    (
        "state.pt -> /dev/zero",
        lambda r, o: link(latest_checkpoint(r) / "state.pt", Path("/dev/zero")),
        EVAL,
    ),
    (
        "state.pt -> a valid state.pt outside",
        lambda r, o: link(
            latest_checkpoint(r) / "state.pt", o / "ckpt" / "step-0000000100" / "state.pt"
        ),
        EVAL,
    ),
    ("checkpoints/ -> outside", lambda r, o: link(r / "checkpoints", o / "ckpt"), EVAL),
    ("checkpoints/ -> outside (resume)", lambda r, o: link(r / "checkpoints", o / "ckpt"), RESUME),
    (
        "a checkpoint folder -> outside",
        lambda r, o: link(r / "checkpoints" / "step-0000000300", o / "ckpt" / "step-0000000100"),
        EVAL,
    ),
    ("videos/ -> outside (render)", lambda r, o: link(r / "videos", o), RENDER),
    (
        "frames/ -> outside (render --frames)",
        lambda r, o: link(r / "frames", o),
        ["render", "{run}", "--frames", "--max-steps", "3"],
    ),
    (
        "eval_results.jsonl -> outside file",
        lambda r, o: link(r / "eval_results.jsonl", o / "notes.txt"),
        EVAL,
    ),
    (
        "episodes.csv -> outside file (resume)",
        lambda r, o: link(r / "episodes.csv", o / "notes.txt"),
        RESUME,
    ),
    (
        "status.json -> outside file (resume)",
        lambda r, o: link(r / "status.json", o / "notes.txt"),
        RESUME,
    ),
    (".lock -> outside file (resume)", lambda r, o: link(r / ".lock", o / "notes.txt"), RESUME),
    (
        "config.json of 20 MB",
        lambda r, o: (r / "config.json").write_text(" " * 20_000_000 + "{}"),
        EVAL,
    ),
    (
        "config.json nested 100000 deep",
        lambda r, o: (r / "config.json").write_text("[" * 100_000),
        EVAL,
    ),
    (
        "meta.json with a 5000-digit step",
        lambda r, o: (latest_checkpoint(r) / "meta.json").write_text(
            '{"step": ' + "9" * 5000 + "}"
        ),
        RESUME,
    ),
    (
        "env id naming a module to import",
        lambda r, o: (
            (r / "evilmod.py").write_text("open('/tmp/redq-attack-ran', 'w')\n"),
            edit_json(r / "config.json", env_id="evilmod:Evil-v0"),
        ),
        EVAL,
    ),
    (
        "env kwargs clash (render_mode)",
        lambda r, o: edit_json(r / "config.json", env_kwargs={"render_mode": "human"}),
        EVAL,
    ),
    ("config algo not a preset", lambda r, o: edit_json(r / "config.json", algo="../../x"), RESUME),
    (
        "config hidden as a huge layer",
        lambda r, o: edit_json(r / "config.json", **{widest_key(r): [2**40]}),
        EVAL,
    ),
    (
        "buffer_size shrunk below the saved buffer",
        lambda r, o: edit_json(r / "config.json", buffer_size=256, start_steps=256),
        RESUME,
    ),
    ("object array in episode.npz (pickle)", "object-npz", RESUME),
    (
        "--checkpoint with 11 digits",
        lambda r, o: None,
        ["eval", "{run}", "--checkpoint", "99999999999"],
    ),
    ("--checkpoint ../x", lambda r, o: None, ["eval", "{run}", "--checkpoint", "../x"]),
    (
        "--out into a file path that is a folder",
        lambda r, o: (r / "x.mp4").mkdir(),
        ["render", "{run}", "--out", "{run}/x.mp4", "--max-steps", "3"],
    ),
    (
        "train --name with a newline",
        lambda r, o: None,
        ["train", "Pendulum-v1", "--name", "a\nb", "--steps", "10", "--runs-dir", "{runs}"],
    ),
]


def widest_key(run: Path) -> str:
    """The key of the critics' layer widths in this config.json (`hidden` before it was split in
    two)."""
    return (
        "critic_hidden"
        if "critic_hidden" in json.loads((run / "config.json").read_text())
        else "hidden"
    )


def object_npz(run: Path, outside: Path) -> None:
    """episode.npz replaced by one holding an object array (needs pickle to load), checksum
    updated."""
    import hashlib
    import io

    import numpy as np

    ckpt = latest_checkpoint(run)
    buf = io.BytesIO()
    np.savez(buf, actions=np.array([{"x": 1}], dtype=object), obs=np.zeros(3, np.float32))
    (ckpt / "episode.npz").write_bytes(buf.getvalue())
    meta = json.loads((ckpt / "meta.json").read_text())
    meta["sha256"]["episode.npz"] = hashlib.sha256(buf.getvalue()).hexdigest()
    (ckpt / "meta.json").write_text(json.dumps(meta))


def _limits(limits: dict):
    """preexec_fn: resource limits for the attacked process (and ffmpeg under it); SIGXFSZ ignored
    so a write past RLIMIT_FSIZE fails with EFBIG as on a full disk instead of killing the
    process."""
    if not limits:
        return None

    def apply() -> None:
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        for key, value in limits.items():
            resource.setrlimit(getattr(resource, key), (value, value))

    return apply


FRESH = False  # --fresh: every command in a new interpreter (the imports paid each time)

# A start-up signal, sent by the command to itself at the CLI's import (an audit hook), with the
# handler a terminal's Python has: a runner started in the background (nohup, `&`) ignores SIGINT,
# and so did the commands it started, which ran to the end (exit 0) whenever they were signalled.
AT_CLI_IMPORT = """import os, runpy, signal, sys
signum = int(sys.argv.pop(1))
signal.signal(signum, signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL)
def hook(event, args, sent=[]):
    if event == "import" and args[0] == "redq_cli.cli" and not sent:
        sent.append(os.kill(os.getpid(), signum))
sys.addaudithook(hook)
runpy.run_module("redq_cli", run_name="__main__", alter_sys=True)
"""


def _start(argv: list[str], cwd: Path, spec: Attack):
    env = {**os.environ, **ONE_THREAD, **spec.env}
    if not (FRESH or argv[0] == "sweep" or (spec.signal_after or ("",))[0] == "start"):
        return Forked(argv, str(cwd), env, _limits(spec.limits))
    if argv[0] == "python":
        full = [sys.executable, "-c", argv[1], *argv[2:]]
    elif (spec.signal_after or ("",))[0] == "start":
        full = [sys.executable, "-c", AT_CLI_IMPORT, str(int(spec.signal_after[1])), *argv]
    else:
        full = [sys.executable, "-m", "redq_cli", *argv]
    # A session of its own, so that a hang is ended with everything it started (a sweep's workers
    # hold the output pipe too: killing the sweep alone would leave communicate() waiting for them).
    return subprocess.Popen(
        full,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        preexec_fn=_limits(spec.limits),
        start_new_session=True,
    )


def _signal_when(proc: subprocess.Popen, spec: Attack, runs: Path, timeout: float) -> None:
    when, signum = spec.signal_after
    deadline = time.monotonic() + timeout
    if when == "start":  # the command signals itself (AT_CLI_IMPORT)
        return
    # "folder": as soon as a new run folder holds its config.json
    while (
        time.monotonic() < deadline
        and proc.poll() is None
        and not list(runs.glob("new/*/config.json"))
    ):
        time.sleep(0.01)
    if proc.poll() is None:
        proc.send_signal(signum)


def _finish(proc: subprocess.Popen, timeout: float) -> dict:
    try:
        text, _ = proc.communicate(timeout=timeout)
        return {"exit": proc.returncode, "text": text}
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the process and whatever it started
        except ProcessLookupError:
            pass
        proc.kill()
        proc.communicate()
        return {"exit": None, "text": f"no answer within {timeout:.0f} s"}


def run_attack(template: Path, spec: Attack, timeout: float) -> dict:
    if (
        spec.command[0] == "sweep"
    ):  # a sweep trains in spawned workers, each a fresh interpreter: slower to answer
        timeout *= 3
    with tempfile.TemporaryDirectory() as tmp:
        run, outside = lab(template, Path(tmp))
        write_template_config(run)
        spec.setup(run, outside)
        before = snapshot(outside)

        def argv(command: list[str]) -> list[str]:
            newest = sorted(run.parent.glob("new/*"))
            values = dict(
                run=run, runs=run.parent, newest=newest[-1] if newest else run.parent / "new"
            )
            return (
                [command[0], command[1], str(run)]
                if command[0] == "python"
                else [a.format(**values) for a in command]
            )

        start = time.monotonic()
        procs = [_start(argv(spec.command), run, spec) for _ in range(spec.copies)]
        if spec.signal_after:
            _signal_when(procs[0], spec, run.parent, timeout)
        results = [_finish(proc, timeout) for proc in procs]
        if spec.then:
            results.append(_finish(_start(argv(spec.then), run, Attack("", "", None, [])), timeout))
        problems = []
        for r in results[: len(procs)]:
            if r["exit"] not in spec.ok:
                problems.append(f"exit {r['exit']}")
        if any("Traceback" in r["text"] for r in results):
            problems.append("traceback")
        if any(r["exit"] is None for r in results) and "exit None" not in problems:
            problems.append("hang")
        if snapshot(outside) != before:
            problems.append("outside changed")
        if os.path.exists("/tmp/redq-attack-ran"):
            os.unlink("/tmp/redq-attack-ran")
            problems.append("code from the run folder ran")
        if spec.check is not None:
            problems += spec.check(run, outside, results)
        text = "\n".join(r["text"] for r in results)
        lines = [line for line in text.splitlines() if line.strip()]
        said = [line for line in lines if line.startswith(("warning:", "error:"))]
        last = (said or lines)[-1:] or [""]
        return {
            "attack": spec.name,
            "class": spec.klass,
            "command": spec.command[0],
            "does": does(spec),
            "held": not problems,
            "problems": sorted(set(problems), key=problems.index),
            "exit": results[0]["exit"],
            "seconds": round(time.monotonic() - start, 1),
            "last_line": last[0].replace(str(Path(tmp)), "…")[:200],
        }


def does(spec: Attack) -> str:
    """What the attack runs, in words a reader can repeat: the command line (the API's code for the
    API)."""
    if spec.command[0] == "python":
        code = [line.strip() for line in spec.command[1].splitlines() if line.strip()]
        body = code[code.index("try:") + 1] if "try:" in code else code[-1]
        said = f"python: {body}"
    else:
        said = "redq " + " ".join(spec.command)
    extra = [f"{spec.copies} at once"] if spec.copies > 1 else []
    extra += [f"limits {spec.limits}"] if spec.limits else []
    extra += (
        [f"signal {signal.Signals(spec.signal_after[1]).name} at {spec.signal_after[0]}"]
        if spec.signal_after
        else []
    )
    extra += ["then redq " + " ".join(spec.then)] if spec.then else []
    return "; ".join([said, *extra])


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n", 1)[0].split()))
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument(
        "--label",
        default="after",
        help="record the results under this name in --json (e.g. 'before' for the unfixed code); "
        "'after' also sets the file's top-level held/broke/results",
    )
    parser.add_argument(
        "--only", default="", help="run only the attacks whose name or class contains this text"
    )
    parser.add_argument(
        "--second-pass",
        action="store_true",
        help="only the second pass's classes (docs/reliability.md)",
    )
    parser.add_argument(
        "--first", type=int, default=0, help="only the first N of the selected attacks (0: all)"
    )
    parser.add_argument(
        "--timeout", type=float, default=60.0, help="seconds per attack before it counts as a hang"
    )
    parser.add_argument(
        "--fresh",
        action="store_true",
        help="start every command in a new interpreter instead of forking a warmed one "
        "(bench/forked.py); slower by the imports, about 2 s an attack on an idle machine",
    )
    parser.add_argument(
        "--commit",
        default="",
        help="the attacked code's commit, where PYTHONPATH names an "
        "exported tree (git archive) rather than a checkout",
    )
    parser.add_argument(
        "--start-at", default="", help="skip the selected attacks before the one of this name"
    )
    parser.add_argument(
        "--merge",
        action="store_true",
        help="replace only these attacks' results in --json's "
        "pass (a rerun of some attacks keeps the others)",
    )
    args = parser.parse_args()
    global FRESH
    FRESH = args.fresh
    specs = (
        [
            Attack(
                name,
                "run folder as a sandbox (first pass)",
                object_npz if setup == "object-npz" else setup,
                command,
                **(extra[0] if extra else {}),
            )
            for name, setup, command, *extra in ATTACKS
        ]
        + SECOND_PASS
        + THIRD_RECORDS
        + THIRD_NUMBERS
    )
    specs = [
        s
        for s in specs
        if (args.only in s.name or args.only in s.klass)
        and not (args.second_pass and s.klass.endswith("(first pass)"))
    ]
    specs = specs[: args.first] if args.first else specs
    if args.start_at:
        specs = specs[[s.name for s in specs].index(args.start_at) :]
    with tempfile.TemporaryDirectory() as tmp:
        template = make_small_run(Path(tmp))
        warm()
        results = []
        for spec in specs:
            results.append(run_attack(template, spec, args.timeout))
            r = results[-1]
            print(
                f"{'held ' if r['held'] else 'BROKE'}  {r['attack']:<45} exit {r['exit']}  "
                f"{', '.join(r['problems'])}  | {r['last_line']}",
                flush=True,
            )
            if (
                args.json
            ):  # after each attack: a long campaign cut short still records what it found
                record(args.json, args.label, results, args.commit, args.merge)
    held = sum(r["held"] for r in results)
    print(f"{held} held, {len(results) - held} broke, of {len(results)} attacks")


if __name__ == "__main__":
    main()
