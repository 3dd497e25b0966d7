"""A study's runs kept in a repository across machines: records of finished runs, carried state of
the others.

A study takes longer than the life of the machine that trains it, so what
must outlive it goes into the repository as *records*, one folder per run
(`redq records save SWEEP RECORDS`):

- a finished run: config.json, status.json, episodes.csv, evals.csv and its
  published final policy (runs/published.py): a few hundred KB, enough for
  `redq ls`, `plot`, `eval`, `render` and `watch`;
- an unfinished run is *carried*: the same files plus its latest complete
  checkpoint (meta.json, state.pt, episode.npz, the `latest` pointer) and
  the replay-buffer segments that checkpoint names. Segments are
  append-only files named by the transitions they hold, so a later carry of
  the same run adds only its new segments and state. Each is kept as its
  actions and episode seeds where replaying them gives its rows back
  (sweep/replay_carry.py; `records restore` rebuilds and checks it), else as
  stored, compressed where that makes it smaller (np.load reads both forms).
  Once the run has finished and its record is saved, the carried state is
  removed from the record.

`redq records restore RECORDS SWEEP` (sweep/record_restore.py) puts them back
into a sweep folder, where the same `redq sweep` command skips the finished runs and resumes the
carried ones from their checkpoint. A resume on another CPU is a legitimate
continuation, not a bit-exact one; status.json names each session's machine.

Carries are capped: a ledger (carry-ledger.json) adds up the bytes every
carry wrote, as git stores them (zlib), and a carry that would pass the cap
keeps only the record and policy: the run restarts later.

Every file copied is a regular file read without following links. A record
is published whole (sweep/record_folder.py: staged, one rename, a replaced
record set aside and recovered by the next command after a kill), the ledger
is updated under a lock in the same step (runs/carry_ledger.py), and a save
never writes where it reads. A command over many runs goes on past a bad one,
names it, and exits 1 at the end.
"""

from __future__ import annotations

import os
import secrets
import shutil
import sys
from pathlib import Path
from typing import Callable, Optional

from redq_cli.checks import is_integer
from redq_cli.errors import ConfigError, RunError
from redq_cli.formatting import now_iso
from redq_cli.runs.carry_ledger import DEFAULT_CAP_MB, Ledger, cap_bytes
from redq_cli.runs.lock import folders_locked
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.reading import read_json, run_config_record
from redq_cli.runs.records import RunStatus
from redq_cli.sweep.record_files import (
    PolicyPick,
    carry_files,
    json_bytes,
    new_bytes,
    published_policy,
    regular_bytes,
    stored_size,
    write_tree,
)
from redq_cli.sweep.record_folder import (
    MANIFEST,
    RECORD_FILES,
    name_problem,
    publish_record,
    record_entries,
    recover,
    refuse_overlap,
    run_step,
    same_run,
    stage_path,
)

Say = Callable[[str], None]


def _complain(text: str) -> None:
    print(f"error: {text}", file=sys.stderr)


def run_folders(sweep_dir: Path) -> list[Path]:
    """The run folders directly in a sweep (or records) folder: real folders with a config.json, by
    name."""
    if not sweep_dir.is_dir() or sweep_dir.is_symlink():
        raise ConfigError(f"{sweep_dir} is not a folder")
    return [
        p
        for p in sorted(sweep_dir.iterdir())
        if p.is_dir()
        and not p.is_symlink()
        and not p.name.startswith(".")
        and (p / "config.json").is_file()
    ]


def _state(run: Path) -> RunStatus:
    return RunStatus.read_or_empty(RunPaths(run).status, lambda text: None, "")


def _manifests(records_dir: Path) -> list[tuple[str, dict]]:
    """(name, record.json) of every record in `records_dir` that has a readable manifest."""
    found = []
    for record in record_entries(records_dir):
        file = record / MANIFEST
        if record.is_dir() and not record.is_symlink() and file.is_file() and not file.is_symlink():
            try:
                data = read_json(file)
            except RunError:
                continue
            if isinstance(data, dict):
                found.append((record.name, data))
    return found


def save_records(
    sweep_dir: Path,
    records_dir: Path,
    ledger_path: Path,
    cap_mb: float = DEFAULT_CAP_MB,
    say: Say = print,
    finished_only: bool = False,
    fall_back: bool = False,
    complain: Say = _complain,
    by_replay: bool = True,
) -> int:
    """Record every finished run of `sweep_dir` and carry every unfinished one (module docstring);
    the exit code. `by_replay`: keep a carry's new buffer segments as replay files where they
    replay exactly (sweep/replay_carry.py), else as stored."""
    cap_bytes(cap_mb)
    runs = run_folders(sweep_dir)
    refuse_overlap(sweep_dir, records_dir, "records save")
    refuse_overlap(sweep_dir, ledger_path, "records save --ledger")
    if records_dir.is_symlink():
        raise ConfigError(
            f"{records_dir} is a symbolic link; records are written into a real folder only"
        )
    if records_dir.exists() and not records_dir.is_dir():
        raise ConfigError(f"--to {records_dir} is not a folder")
    records_dir.mkdir(parents=True, exist_ok=True)
    ledger_path.parent.mkdir(parents=True, exist_ok=True)
    failed = []
    with folders_locked(records_dir, ledger_path.parent):  # two saves sharing a ledger take turns
        recover(records_dir, say)
        ledger = Ledger.read(ledger_path, cap_mb)
        ledger.reconcile(_manifests(records_dir), say)
        for run in runs:
            try:
                saved = _save_run(
                    run, records_dir, ledger, say, finished_only, fall_back, by_replay
                )
            except (RunError, ConfigError, OSError) as exc:
                reason = str(exc) if not isinstance(exc, OSError) else f"{exc.strerror or exc}"
                say(f"refused {run.name}: {reason}; nothing written")
                saved = False
            if not saved:
                failed.append(run.name)
    if failed:
        complain(f"{len(failed)} of {len(runs)} runs not saved ({', '.join(failed)}): see above")
    return 1 if failed else 0


def _not_a_record(previous: Path, run: Path) -> Optional[str]:
    """Why the folder a save would replace is a run's own folder or further on than the run: never
    a record to replace."""
    checkpoints = previous / "checkpoints"
    held = (
        [p for p in checkpoints.iterdir() if p.name.startswith(("step-", "corrupt-"))]
        if checkpoints.is_dir() and not checkpoints.is_symlink()
        else []
    )
    if (
        os.path.lexists(previous / ".lock")
        or len(held) > 1
        or os.path.lexists(checkpoints / "best")
    ):
        return (
            f"{previous} is a run folder (locked, or with more checkpoints than a record), "
            "not a record"
        )
    if run_step(previous) > run_step(run):
        return f"{previous} is at step {run_step(previous)}, past the run's step {run_step(run)}"
    return None


def _refusal(run: Path, target: Path) -> Optional[str]:
    """Why `run` is not saved over what `target` holds ("kept" for the same finished record), or
    None to go on; a damaged config.json or status.json raises (refused by name)."""
    problem = name_problem(run.name)
    if problem:
        return f"refused {run.name}: {problem}; nothing written"
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        return f"refused {run.name}: {target} is not a plain folder; nothing written"
    run_config_record(run)  # a damaged config.json is refused, never published
    if not target.is_dir():
        return None
    if _state(target).get("state") == "finished":
        same = all(regular_bytes(run / f) == regular_bytes(target / f) for f in RECORD_FILES)
        return (
            f"kept {run.name} (finished record already there)"
            if same
            else f"refused {run.name}: its finished record in {target.parent} differs; "
            "nothing overwritten"
        )
    if not same_run(target, run):
        return (
            f"refused {run.name}: the record in {target.parent} has another config.json; "
            "nothing overwritten"
        )
    why = _not_a_record(target, run)
    return f"refused {run.name}: {why}; nothing overwritten" if why else None


def _save_run(
    run: Path,
    records_dir: Path,
    ledger: Ledger,
    say: Say,
    finished_only: bool,
    fall_back: bool,
    by_replay: bool = True,
) -> bool:
    """Save or carry one run (save_records); False when it was refused (and named)."""
    target = records_dir / run.name
    refusal = _refusal(run, target)
    if refusal is not None:
        say(refusal)
        return refusal.startswith("kept ")
    status = RunStatus.parse(read_json(RunPaths(run).status), RunPaths(run).status).data
    state, final_step = status.get("state"), status.get("step")
    final_step = final_step if is_integer(final_step) else None
    tag = secrets.token_hex(3)
    staging = stage_path(records_dir, run.name, tag)
    staging.mkdir()
    try:
        pick = published_policy(staging, run)
        if state != "finished" and (pick is None or finished_only):
            why = (
                "--finished-only"
                if pick is not None
                else "without a checkpoint yet, nothing to carry"
            )
            say(f"left out {run.name}: unfinished and {why}")
            return True
        if pick is None:
            raise RunError("it is finished but has no checkpoint to publish a policy from")
        if state == "finished" and (
            pick.passed_over or (final_step is not None and pick.step < final_step)
        ):
            damaged = "; ".join(pick.passed_over) or f"no checkpoint at its final step {final_step}"
            if not fall_back:
                say(
                    f"refused {run.name}: its final checkpoint is damaged ({damaged}); nothing "
                    f"written (--fall-back publishes the policy of {pick.checkpoint.name} instead)"
                )
                return False
            say(
                f"warning: {run.name}: its final checkpoint is damaged ({damaged}); publishing "
                f"the policy of step {pick.step} instead (--fall-back)"
            )
        files = {f: regular_bytes(run / f) for f in RECORD_FILES}
        manifest = {
            "format": 1,
            "state": state,
            "step": final_step,
            "policy_step": None,
            "carry": None,
        }
        if state == "finished":
            action = _as_finished(files, manifest, pick, run.name)
        else:
            action = _as_carried(files, manifest, pick, run, records_dir, ledger, tag, by_replay)
        manifest["files"] = sorted(files)
        write_tree(staging, {**files, MANIFEST: json_bytes(manifest)})
        publish_record(staging, target, tag)
        if manifest["carry"] is not None:  # the same step, under the same lock (carry_ledger.py)
            ledger.add(manifest["carry"])
        say(action)
        return True
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _as_finished(files: dict, manifest: dict, pick: PolicyPick, name: str) -> str:
    """A record with the published policy instead of checkpoints; what the save says."""
    files.update(pick.files)
    manifest["policy_step"] = pick.step
    return f"saved {name} (policy of step {pick.step})"


def _as_carried(
    files: dict,
    manifest: dict,
    pick: PolicyPick,
    run: Path,
    records_dir: Path,
    ledger: Ledger,
    tag: str,
    by_replay: bool = True,
) -> str:
    """A carry with the checkpoint and its segments, or (over the cap) a record with the policy
    only; what the save says."""
    previous = records_dir / run.name if (records_dir / run.name).is_dir() else None
    notes: list[str] = []
    carried = carry_files(run, pick.checkpoint, previous, by_replay, notes)
    added = new_bytes({**files, **carried}, previous)
    if ledger.total + added > ledger.cap_bytes:
        _as_finished(files, manifest, pick, run.name)
        return (
            f"saved without state: carrying it would bring the carries to "
            f"{(ledger.total + added) / 1e6:.1f} MB, over the cap of "
            f"{ledger.cap_bytes / 1e6:.0f} MB ({ledger.path}); it restarts from step 0 "
            f"later (policy of step {pick.step}): {run.name}"
        )
    files.update(carried)
    manifest["carry"] = {
        "run": run.name,
        "records": str(records_dir),
        "step": pick.step,
        "bytes": added,
        "at": now_iso(),
        "cpu": _cpu_of(run),
        "id": tag,
    }
    manifest["files"] = sorted(files)
    added = _counting_the_manifest(added, manifest)
    action = (
        f"carried at step {pick.step} ({added / 1e6:.1f} MB added, "
        f"{(ledger.total + added) / 1e6:.1f} MB in all): {run.name}"
    )
    if pick.passed_over:
        action += f" (from {pick.checkpoint.name}: " + "; ".join(pick.passed_over) + ")"
    return "".join(f"note: {run.name}: {note}\n" for note in notes) + action


def _counting_the_manifest(added: int, manifest: dict) -> int:
    """A carry's bytes with its own record.json, which holds that count: iterated to a fixed
    point."""
    base = added
    for _ in range(8):
        manifest["carry"]["bytes"] = added
        counted = base + stored_size(json_bytes(manifest))
        if counted == added:
            break
        added = counted
    manifest["carry"]["bytes"] = added
    return added


def _cpu_of(run: Path) -> Optional[str]:
    sessions = _state(run).get("sessions") or []
    return (
        (sessions[-1].get("machine") or {}).get("cpu")
        if sessions and isinstance(sessions[-1], dict)
        else None
    )


from redq_cli.sweep.record_restore import restore_records  # noqa: E402 (its own module)

__all__ = ["DEFAULT_CAP_MB", "Ledger", "restore_records", "run_folders", "same_run", "save_records"]
