"""The third pass's records classes (issue 41 items 1-4, docs/reliability.md), run by
bench/attacks.py.

Publishing and carrying records: a save that destroys what it saves, a result that is not what it
says, a damaged neighbour that condemns healthy files, and silence or tracebacks from `records
restore` and `records chapters`. The lab's run (`{runs}/run`, finished at step 300) is the sweep;
records go to `{runs}/../kept`, restores to `{runs}/../fresh`. Kills and races are injected at exact
points by testkit/fault_points.py (audit hooks in a child process), never by timing.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from attack_checks import nothing
from attack_classes import Attack

from testkit.cli_runner import redq

KLASS = "records (third pass): "
SAVE = ["records", "save", "{runs}", "--to", "{runs}/../kept"]
RESTORE = ["records", "restore", "{runs}/../kept", "--to", "{runs}/../fresh"]
# `records progress` of the study's LunarLander plan (it names STUDY_RUN), as `records chapters
# --env lunar` read the study's chapters before they became a plan file
PLAN = str(Path(__file__).resolve().parents[1] / "study" / "plans" / "lunar.toml")
CHAPTERS = ["records", "progress", "{runs}/../kept", "--plan", PLAN]
STUDY_RUN = "SAC_alpha0.05-LunarLander-s0"
USER_FILES = ("videos/episode-0.mp4", "frames/0000.png", "eval_results.jsonl", "notes.txt")


def _user_files(folder: Path) -> None:
    for rel in USER_FILES:
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text("made by the user\n")


def _kept(run: Path) -> Path:
    return run.parent.parent / "kept"


def _interrupted(run: Path, step: int = 200) -> None:
    """The run stopped at `step` with its earlier checkpoints (a live run, not a record)."""
    for later in (run / "checkpoints").glob("step-*"):
        if int(later.name.split("-")[1]) > step:
            shutil.rmtree(later)
    (run / "checkpoints" / "latest").write_text(f"step-{step:010d}")
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(json.dumps({**status, "state": "interrupted", "step": step}))


def _saved(run: Path, *extra: str) -> None:
    redq("records", "save", run.parent, "--to", _kept(run), *extra, check=True)


def _user_files_kept(run: Path, outside: Path, results: list) -> list[str]:
    return [f"{rel} deleted" for rel in USER_FILES if not (run / rel).is_file()]


def _swapped(run: Path, outside: Path) -> None:
    _interrupted(run)
    _user_files(run)
    _saved(run)


def _run_untouched(run: Path, outside: Path, results: list) -> list[str]:
    held = sorted(p.name for p in (run / "checkpoints").glob("step-*"))
    return _user_files_kept(run, outside, results) + (
        []
        if held == ["step-0000000100", "step-0000000150", "step-0000000200"]
        else [f"checkpoints now {held}"]
    )


def _carried_then_finished(run: Path, outside: Path) -> None:
    """`run` carried at step 100 into kept/ (with the user's files put there), then finished
    again."""
    backup = run.parent.parent / "finished-copy"
    shutil.copytree(run, backup, symlinks=True)
    _interrupted(run, 100)
    _saved(run)
    _user_files(_kept(run) / "run")
    shutil.rmtree(run)
    os.rename(backup, run)


KILL = """
import sys
from pathlib import Path
from testkit.fault_points import KILL_AT_RENAME, child
run = Path(sys.argv[1]); kept = run.parent.parent / "kept"
ran = child(KILL_AT_RENAME, {mode!r}, {where}, 1, "records", "save", run.parent, "--to", kept)
print(f"killed: exit {{ran.returncode}}")
"""


def _restored_whole(run: Path, outside: Path, results: list) -> list[str]:
    fresh, kept = run.parent.parent / "fresh", _kept(run)
    problems = [] if (fresh / "run").is_dir() else ["the record is gone after the kill"]
    problems += [f"{rel} deleted" for rel in USER_FILES if not (kept / "run" / rel).is_file()]
    left = sorted(p.name for p in kept.iterdir() if p.name.startswith("."))
    return problems + (
        [f"an interrupted save's {left} left behind, never finished or rolled back"] if left else []
    )


def _ledger_counts_the_carry(run: Path, outside: Path, results: list) -> list[str]:
    carries = json.loads((run.parent.parent / "carry-ledger.json").read_text())["carries"]
    return [] if carries and carries[0]["bytes"] > 1000 else ["the ledger does not count the carry"]


TWO_SAVES = """
import json, shutil, sys
from pathlib import Path
from testkit.fault_points import two_saves_at_once
run = Path(sys.argv[1]); lab = run.parent.parent
ledger = lab / "ledger.json"
ledger.write_text(json.dumps({"carries": [{"run": "earlier", "bytes": 10}]}))
sweeps = []
for side in ("a", "b"):
    sweep = lab / side
    shutil.copytree(run, sweep / f"run-{side}", symlinks=True)
    status = json.loads((sweep / f"run-{side}" / "status.json").read_text())
    status["state"] = "interrupted"
    (sweep / f"run-{side}" / "status.json").write_text(json.dumps(status))
    sweeps.append(sweep)
results = two_saves_at_once(ledger, [sweeps[0], "--to", lab / "kept-a"],
                            [sweeps[1], "--to", lab / "kept-b"], lab)
runs = sorted(c["run"] for c in json.loads(ledger.read_text())["carries"])
print("ledger:", runs, [code for code, _ in results])
sys.exit(0 if runs == ["earlier", "run-a", "run-b"] else 1)
"""


def _damaged_final(run: Path, outside: Path) -> None:
    state = run / "checkpoints" / "step-0000000300" / "state.pt"
    state.write_bytes(state.read_bytes()[:-100])


def _not_published(name: str):
    def check(run: Path, outside: Path, results: list) -> list[str]:
        return [f"{name} published"] if (_kept(run) / name).exists() else []

    return check


def _text_says(*words: str):
    def check(run: Path, outside: Path, results: list) -> list[str]:
        text = "\n".join(r["text"] for r in results)
        return [f"never says {w!r}" for w in words if w not in text]

    return check


def _a_record_without(lost: str):
    def setup(run: Path, outside: Path) -> None:
        _saved(run)
        (_kept(run) / "run" / lost).unlink()

    return setup


def _not_restored(run: Path, outside: Path, results: list) -> list[str]:
    return ["restored anyway"] if (run.parent.parent / "fresh" / "run").exists() else []


def _a_study_record(run: Path, outside: Path, lost: str = "") -> None:
    _saved(run)
    os.rename(_kept(run) / "run", _kept(run) / STUDY_RUN)
    if lost:
        (_kept(run) / STUDY_RUN / lost).unlink()


def _second_run(name: str, damage):
    def setup(run: Path, outside: Path) -> None:
        other = Path(shutil.copytree(run, run.parent / name, symlinks=True))
        damage(other, outside)

    return setup


def _damage_csv(run: Path, outside: Path) -> None:
    with open(run / "episodes.csv", "ab") as fh:
        fh.write(b"300,2," + b"9" * 200_000 + b",200,1.0\n")
        fh.write(b"300,3,\xff\xfe-1.0,200,1.0\n")


def _none_set_aside(run: Path, outside: Path, results: list) -> list[str]:
    aside = sorted(p.name for p in (run / "checkpoints").glob("corrupt-*"))
    return [f"healthy checkpoints set aside: {aside}"] if aside else []


def _linked_episodes(run: Path, outside: Path) -> None:
    (run / "episodes.csv").unlink()
    (run / "episodes.csv").symlink_to(outside / "notes.txt")


def _unreadable_records(run: Path, outside: Path) -> None:
    _saved(run)
    kept = _kept(run)
    shutil.copytree(kept / "run", outside / "linked")
    (kept / "linked").symlink_to(outside / "linked", target_is_directory=True)
    (kept / "empty").mkdir()


def _linked_study_record(run: Path, outside: Path) -> None:
    _a_study_record(run, outside)
    kept = _kept(run)
    shutil.copytree(kept / STUDY_RUN, outside / STUDY_RUN)
    shutil.rmtree(kept / STUDY_RUN)
    (kept / STUDY_RUN).symlink_to(outside / STUDY_RUN, target_is_directory=True)


def _status_a_list(run: Path, outside: Path) -> None:
    _a_study_record(run, outside)
    (_kept(run) / STUDY_RUN / "status.json").write_text('["not", "an", "object"]')


def _a_file_as(path: str):
    def setup(run: Path, outside: Path) -> None:
        _saved(run)
        (run.parent.parent / path).write_text("a file of the user's\n")

    return setup


def _no_errno(run: Path, outside: Path, results: list) -> list[str]:
    said = "\n".join(r["text"] for r in results)
    return ["a raw OSError reached the user"] if "Errno" in said else []


D = KLASS + "a save that destroys what it saves"
R = KLASS + "a result that is not what it says"
N = KLASS + "a damaged neighbour condemns healthy files"
S = KLASS + "silence and tracebacks"

ATTACKS = [
    Attack(
        "records save into its own sweep folder",
        D,
        lambda r, o: _user_files(r),
        ["records", "save", "{runs}", "--to", "{runs}"],
        ok=(2,),
        check=_user_files_kept,
    ),
    Attack(
        "records save into a folder inside its sweep",
        D,
        lambda r, o: _user_files(r),
        ["records", "save", "{runs}", "--to", "{runs}/kept"],
        ok=(2,),
        check=_user_files_kept,
    ),
    Attack(
        "records save into the folder that holds its sweep",
        D,
        lambda r, o: _user_files(r),
        ["records", "save", "{runs}", "--to", "{runs}/.."],
        ok=(2,),
        check=_user_files_kept,
    ),
    Attack(
        "records restore into its own records folder",
        D,
        lambda r, o: _saved(r),
        ["records", "restore", "{runs}/../kept", "--to", "{runs}/../kept"],
        ok=(2,),
    ),
    Attack(
        "records save with the folders swapped (a live run as the target)",
        D,
        _swapped,
        ["records", "save", "{runs}/../kept", "--to", "{runs}"],
        ok=(1,),
        check=_run_untouched,
    ),
    Attack(
        "kill -9 between the renames that replace a record",
        D,
        _carried_then_finished,
        ["python", KILL.format(mode="folder", where="kept")],
        ok=(0,),
        then=RESTORE,
        check=_restored_whole,
    ),
    Attack(
        "kill -9 before the ledger is written",
        D,
        lambda r, o: _interrupted(r, 100),
        ["python", KILL.format(mode="onto", where='run.parent.parent / "carry-ledger.json"')],
        ok=(0,),
        then=SAVE,
        check=_ledger_counts_the_carry,
    ),
    Attack("two saves sharing a ledger at once", D, nothing, ["python", TWO_SAVES], ok=(0,)),
    Attack(
        "a finished run whose final checkpoint is damaged",
        R,
        _damaged_final,
        SAVE,
        ok=(1,),
        check=lambda r, o, res: (
            _not_published("run")(r, o, res) + _text_says("step-0000000300")(r, o, res)
        ),
    ),
    Attack(
        "a damaged final checkpoint published with --fall-back",
        R,
        _damaged_final,
        [*SAVE, "--fall-back"],
        ok=(0,),
        check=_text_says("step-0000000300", "policy of step 200"),
    ),
    *[
        Attack(
            f"a record without {lost} restored",
            R,
            _a_record_without(lost),
            RESTORE,
            ok=(1,),
            check=lambda r, o, res, lost=lost: (
                _not_restored(r, o, res) + _text_says(lost)(r, o, res)
            ),
        )
        for lost in ("episodes.csv", "policy.pt", "status.json")
    ],
    Attack(
        "a record without episodes.csv read by chapters",
        R,
        lambda r, o: _a_study_record(r, o, "episodes.csv"),
        CHAPTERS,
        ok=(1,),
        check=_text_says("episodes.csv"),
    ),
    Attack(
        "a run with a damaged config.json saved",
        R,
        _second_run(
            "0-damaged", lambda other, o: (other / "config.json").write_text('{"env_id": 5')
        ),
        SAVE,
        ok=(1,),
        check=_not_published("0-damaged"),
    ),
    Attack(
        "a CSV with a 200 KB field and non-UTF-8 bytes (resume)",
        N,
        _damage_csv,
        ["resume", "{run}", "--steps", "400", "--quiet"],
        ok=(0,),
        check=_none_set_aside,
    ),
    Attack(
        "a CSV with a 200 KB field and non-UTF-8 bytes (ls)",
        N,
        _second_run("damaged", _damage_csv),
        ["ls", "{runs}"],
        ok=(0,),
        check=_text_says("damaged/episodes.csv", "run"),
    ),
    Attack(
        "a CSV with a 200 KB field and non-UTF-8 bytes (plot)",
        N,
        _second_run("damaged", _damage_csv),
        ["plot", "{runs}", "--out", "{runs}/../curves.png", "--json"],
        ok=(0,),
        check=_text_says("damaged/episodes.csv"),
    ),
    Attack(
        "one bad run among the runs records save saves",
        N,
        _second_run("0-bad", _linked_episodes),
        SAVE,
        ok=(1,),
        check=lambda r, o, res: (
            ["the healthy run was not saved"]
            if not (_kept(r) / "run" / "policy.pt").is_file()
            else []
        ),
    ),
    Attack(
        "records restore of unreadable records (a link, an empty folder)",
        S,
        _unreadable_records,
        RESTORE,
        ok=(1,),
        check=_text_says("refused linked", "refused empty"),
    ),
    Attack("records chapters of a missing folder", S, nothing, CHAPTERS, ok=(2,)),
    Attack(
        "records chapters of a file",
        S,
        lambda r, o: (r.parent.parent / "kept").write_text("x\n"),
        CHAPTERS,
        ok=(2,),
    ),
    Attack(
        "records progress of a plan file that does not exist",
        S,
        lambda r, o: _saved(r),
        ["records", "progress", "{runs}/../kept", "--plan", "{runs}/../no-plan.toml"],
        ok=(2,),
    ),
    Attack(
        "records chapters through a linked record",
        S,
        _linked_study_record,
        CHAPTERS,
        ok=(1,),
        check=_text_says("symbolic link"),
    ),
    Attack(
        "records chapters of a status.json that is a list",
        S,
        _status_a_list,
        CHAPTERS,
        ok=(1,),
        check=_text_says("status.json"),
    ),
    *[
        Attack(f"records save --cap-mb {cap}", S, nothing, [*SAVE, "--cap-mb", cap], ok=(2,))
        for cap in ("nan", "inf", "-1")
    ],
    Attack(
        "records restore --to a file",
        S,
        _a_file_as("a-file"),
        ["records", "restore", "{runs}/../kept", "--to", "{runs}/../a-file"],
        ok=(2,),
    ),
    Attack(
        "records save of a run with a 250-byte name",
        S,
        _second_run("x" * 250, lambda other, o: None),
        SAVE,
        ok=(1,),
        check=_no_errno,
    ),
]
