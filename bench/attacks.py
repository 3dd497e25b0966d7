"""Attack classes tried on a run folder beyond the test suite; prints held/broke per class (docs/reliability.md).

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
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from hostile import edit_json, lab, latest_checkpoint, make_small_run, snapshot  # noqa: E402


def fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


def link(path: Path, target: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        for child in sorted(path.rglob("*"), reverse=True):
            child.rmdir() if child.is_dir() else child.unlink()
        path.rmdir()
    else:
        path.unlink(missing_ok=True)
    path.symlink_to(target)


EVAL = ["eval", "{run}", "--episodes", "1", "--max-steps", "3"]
RESUME = ["resume", "{run}", "--steps", "400", "--quiet"]
RENDER = ["render", "{run}", "--max-steps", "3"]
LS = ["ls", "{runs}"]

ATTACKS = [
    ("FIFO as state.pt", lambda r, o: fifo(latest_checkpoint(r) / "state.pt"), EVAL),
    ("FIFO as meta.json", lambda r, o: fifo(latest_checkpoint(r) / "meta.json"), EVAL),
    ("FIFO as config.json", lambda r, o: fifo(r / "config.json"), EVAL),
    ("FIFO as the latest pointer", lambda r, o: fifo(r / "checkpoints" / "latest"), EVAL),
    ("FIFO as episodes.csv (ls)", lambda r, o: fifo(r / "episodes.csv"), LS),
    ("FIFO as episodes.csv (resume)", lambda r, o: fifo(r / "episodes.csv"), RESUME),
    ("FIFO as status.json (resume)", lambda r, o: fifo(r / "status.json"), RESUME),
    ("state.pt -> /dev/zero", lambda r, o: link(latest_checkpoint(r) / "state.pt", Path("/dev/zero")), EVAL),
    ("state.pt -> a valid state.pt outside",
     lambda r, o: link(latest_checkpoint(r) / "state.pt", o / "ckpt" / "step-0000000100" / "state.pt"), EVAL),
    ("checkpoints/ -> outside", lambda r, o: link(r / "checkpoints", o / "ckpt"), EVAL),
    ("checkpoints/ -> outside (resume)", lambda r, o: link(r / "checkpoints", o / "ckpt"), RESUME),
    ("a checkpoint folder -> outside", lambda r, o: link(r / "checkpoints" / "step-0000000300",
                                                          o / "ckpt" / "step-0000000100"), EVAL),
    ("videos/ -> outside (render)", lambda r, o: link(r / "videos", o), RENDER),
    ("frames/ -> outside (render --frames)", lambda r, o: link(r / "frames", o),
     ["render", "{run}", "--frames", "--max-steps", "3"]),
    ("eval_results.jsonl -> outside file", lambda r, o: link(r / "eval_results.jsonl", o / "notes.txt"), EVAL),
    ("episodes.csv -> outside file (resume)", lambda r, o: link(r / "episodes.csv", o / "notes.txt"), RESUME),
    ("status.json -> outside file (resume)", lambda r, o: link(r / "status.json", o / "notes.txt"), RESUME),
    (".lock -> outside file (resume)", lambda r, o: link(r / ".lock", o / "notes.txt"), RESUME),
    ("config.json of 20 MB", lambda r, o: (r / "config.json").write_text(" " * 20_000_000 + "{}"), EVAL),
    ("config.json nested 100000 deep", lambda r, o: (r / "config.json").write_text("[" * 100_000), EVAL),
    ("meta.json with a 5000-digit step", lambda r, o: (latest_checkpoint(r) / "meta.json").write_text(
        '{"step": ' + "9" * 5000 + "}"), RESUME),
    ("env id naming a module to import",
     lambda r, o: ((r / "evilmod.py").write_text("open('/tmp/redq-attack-ran', 'w')\n"),
                   edit_json(r / "config.json", env_id="evilmod:Evil-v0")), EVAL),
    ("env kwargs clash (render_mode)", lambda r, o: edit_json(r / "config.json", env_kwargs={"render_mode": "human"}),
     EVAL),
    ("config algo not a preset", lambda r, o: edit_json(r / "config.json", algo="../../x"), RESUME),
    ("config hidden as a huge layer", lambda r, o: edit_json(r / "config.json", hidden=[2**40]), EVAL),
    ("buffer_size shrunk below the saved buffer",
     lambda r, o: edit_json(r / "config.json", buffer_size=256, start_steps=256), RESUME),
    ("object array in episode.npz (pickle)", "object-npz", RESUME),
    ("--checkpoint with 11 digits", lambda r, o: None, ["eval", "{run}", "--checkpoint", "99999999999"]),
    ("--checkpoint ../x", lambda r, o: None, ["eval", "{run}", "--checkpoint", "../x"]),
    ("--out into a file path that is a folder", lambda r, o: (r / "x.mp4").mkdir(),
     ["render", "{run}", "--out", "{run}/x.mp4", "--max-steps", "3"]),
    ("train --name with a newline", lambda r, o: None,
     ["train", "Pendulum-v1", "--name", "a\nb", "--steps", "10", "--runs-dir", "{runs}"]),
]


def object_npz(run: Path, outside: Path) -> None:
    """episode.npz replaced by one holding an object array (needs pickle to load), checksum updated."""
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


def attack(template: Path, name: str, setup, command: list[str], timeout: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        run, outside = lab(template, Path(tmp))
        (object_npz if setup == "object-npz" else setup)(run, outside)
        before = snapshot(outside)
        args = [a.format(run=run, runs=run.parent) for a in command]
        start = time.monotonic()
        try:
            proc = subprocess.run([sys.executable, "-m", "redq_cli", *args], cwd=run, capture_output=True,
                                  text=True, timeout=timeout)
            code, text = proc.returncode, proc.stdout + proc.stderr
        except subprocess.TimeoutExpired:
            code, text = None, f"no answer within {timeout:.0f} s"
        problems = []
        if code not in (0, 2):
            problems.append(f"exit {code}")
        if "Traceback" in text:
            problems.append("traceback")
        if snapshot(outside) != before:
            problems.append("outside changed")
        if os.path.exists("/tmp/redq-attack-ran"):
            os.unlink("/tmp/redq-attack-ran")
            problems.append("code from the run folder ran")
        lines = [line for line in text.splitlines() if line.strip()]
        said = [line for line in lines if line.startswith(("warning:", "error:"))]
        last = (said or lines)[-1:] or [""]
        return {"attack": name, "command": command[0], "held": not problems, "problems": problems, "exit": code,
                "seconds": round(time.monotonic() - start, 1), "last_line": last[0][:200]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds per attack before it counts as a hang")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        template = make_small_run(Path(tmp))
        results = [attack(template, name, setup, command, args.timeout) for name, setup, command in ATTACKS]
    for r in results:
        print(f"{'held ' if r['held'] else 'BROKE'}  {r['attack']:<45} exit {r['exit']}  {', '.join(r['problems'])}"
              f"  | {r['last_line']}")
    held = sum(r["held"] for r in results)
    print(f"{held} held, {len(results) - held} broke, of {len(results)} attack classes")
    if args.json:
        args.json.write_text(json.dumps({"held": held, "broke": len(results) - held, "results": results}, indent=1))


if __name__ == "__main__":
    main()
