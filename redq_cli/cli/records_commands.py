"""`redq records save|restore|progress`: a sweep's runs kept in a repository across machines
(sweep/record_keeping.py), and where a plan of them stands (sweep/plan_progress.py)."""

from __future__ import annotations

from pathlib import Path

import typer

from redq_cli.cli.app import app, guard

records_app = typer.Typer(
    no_args_is_help=True,
    rich_markup_mode=None,
    help=(
        "Keep a sweep's runs in a repository, across machines. It keeps records of finished "
        "runs (with their final policy) and the carried state of unfinished ones, in a folder a "
        "repository can hold."
    ),
)
app.add_typer(records_app, name="records")


@records_app.command("save")
def save(
    sweep_dir: Path = typer.Argument(..., help="Sweep folder whose runs are saved."),
    to: Path = typer.Option(
        ..., "--to", help="Records folder (one folder per run), e.g. docs/results/lunar/runs."
    ),
    ledger: Path = typer.Option(
        None,
        "--ledger",
        help=(
            "Carry ledger that caps the bytes all carries add. "
            "[default: <records folder>/../carry-ledger.json]"
        ),
    ),
    cap_mb: float = typer.Option(
        200.0,
        "--cap-mb",
        help=(
            "Most megabytes (as git stores them) that all carries in the ledger may add. "
            "[default: 200]"
        ),
    ),
    finished_only: bool = typer.Option(
        False,
        "--finished-only",
        help=(
            "Record the finished runs only, carrying none (while the sweep still trains). "
            "[default: off]"
        ),
    ),
    fall_back: bool = typer.Option(
        False,
        "--fall-back",
        help=(
            "Publish a finished run whose final checkpoint is damaged with the policy of its "
            "latest checkpoint that loads, said in the output and in record.json. "
            "[default: refuse it]"
        ),
    ),
    full_buffer: bool = typer.Option(
        False,
        "--full-buffer",
        help=(
            "Carry new replay-buffer segments as stored (216 bytes a BipedalWalker transition) "
            "instead of as their actions and episode seeds, which `records restore` replays and "
            "checks. [default: by replay where it replays exactly]"
        ),
    ),
):
    """Save a sweep's runs into a records folder.

    Finished runs -> records with their final policy; unfinished runs -> carried with their latest
    checkpoint and replay-buffer segments (within the ledger's cap), each kept as its actions and
    episode seeds where replaying them gives its rows back. Nothing finished is ever
    overwritten."""
    from redq_cli.sweep.record_keeping import save_records

    raise typer.Exit(
        guard(
            lambda: save_records(
                sweep_dir,
                to,
                ledger or to.parent / "carry-ledger.json",
                cap_mb,
                finished_only=finished_only,
                fall_back=fall_back,
                by_replay=not full_buffer,
            )
        )
    )


@records_app.command("restore")
def restore(
    records_dir: Path = typer.Argument(..., help="Records folder written by `redq records save`."),
    to: Path = typer.Option(
        ...,
        "--to",
        help=(
            "Sweep folder to restore into; the same `redq sweep` then skips the finished runs and "
            "resumes the carried ones."
        ),
    ),
):
    """Restore records into a sweep folder.

    Records -> a sweep folder (carried runs with their checkpoint, the replay buffer rebuilt by
    replay and checked against its checksums); a run already there is kept."""
    from redq_cli.sweep.record_keeping import restore_records

    raise typer.Exit(guard(lambda: restore_records(records_dir, to)))


@records_app.command("progress")
def progress(
    records_dir: Path = typer.Argument(
        ..., help="Records folder written by `redq records save`, e.g. docs/results/lunar/runs."
    ),
    plan: Path = typer.Option(
        ..., "--plan", help="The plan file its sweeps ran (`redq sweep --plan FILE`)."
    ),
    markdown: bool = typer.Option(
        False, "--markdown", help="A Markdown table instead of JSON. [default: JSON]"
    ),
    rates: Path = typer.Option(
        None,
        "--rates",
        help=(
            "Rate file (as for `redq plot --rates`) to add each part's core-hours left, from its "
            "carried steps. [default: none]"
        ),
    ),
):
    """Show where a plan stands, part by part.

    Each part's runs finished or carried, the CPUs and commits they ran on, and with --rates the
    core-hours left."""
    from redq_cli.sweep.plan_progress import progress_command

    raise typer.Exit(guard(lambda: progress_command(records_dir, plan, markdown, rates)))
