"""Every `--help` at 80 columns, the commands taken from the Typer app itself (a new command is
checked without being listed here): command lists show whole first sentences, no help text speaks
of another command's options or names a command where several commands show it, and every usage
line writes its arguments one way (RUN, [RUN], RUNS..., as click writes `COMMAND [ARGS]...`)."""

from __future__ import annotations

import re

import pytest
from conftest import redq

from redq_cli.cli.app import build_command


def _walk(command, path=()):
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from _walk(sub, (*path, name))


COMMANDS = list(_walk(build_command()))
GROUPS = [(path, command) for path, command in COMMANDS if hasattr(command, "commands")]
LEAVES = {
    path[-1]: command for path, command in COMMANDS if path and not hasattr(command, "commands")
}
COMMAND_NAMES = {path[-1] for path, _ in COMMANDS if path}
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
# A quoted mention of a command: `redq train`, `render --checkpoints`, `redq records save`.
REFERENCE = re.compile(r"`(?:redq )?([a-z]+)\b[^`]*`")
DEFAULT_PART = re.compile(r"\s*\[default:[^\]]*\]\s*$")


def _name(path) -> str:
    return " ".join(("redq", *path))


def help_at_80(path) -> str:
    return redq(*path, "--help", env={"COLUMNS": "80"}, check=True).stdout


def section(text: str, title: str) -> list[tuple[str, str]]:
    """(first column, second column) of each entry under `title:`, wrapped lines joined."""
    lines = text.split(f"\n{title}:\n", 1)[1].split("\n\n", 1)[0].splitlines()
    entries: list[tuple[str, str]] = []
    for line in lines:
        entry = re.match(r"^  (\S+(?: <[^>]*>)?)\s*(.*)$", line)
        if entry and not line.startswith("   "):
            entries.append((entry.group(1), entry.group(2)))
        else:
            entries[-1] = (entries[-1][0], f"{entries[-1][1]} {line.strip()}".strip())
    return entries


def first_sentence(help_text: str) -> str:
    words = " ".join(help_text.split("\n\n", 1)[0].split())
    return re.match(r"(.+?\.)(?:\s|$)", words).group(1)


def flags_of(command) -> set[str]:
    return {
        opt for p in command.params for opt in (*p.opts, *p.secondary_opts) if opt.startswith("--")
    }


def texts_of(command) -> list[str]:
    return [command.help or "", *[getattr(p, "help", None) or "" for p in command.params]]


@pytest.mark.parametrize("path,group", GROUPS, ids=[_name(p) for p, _ in GROUPS])
def test_a_command_list_shows_each_commands_whole_first_sentence(path, group):
    listed = dict(section(help_at_80(path), "Commands"))
    assert set(listed) == set(group.commands)
    for name, summary in listed.items():
        assert summary == first_sentence(group.commands[name].help), (
            f"`{_name(path)} --help` cuts the summary of {name}: {summary!r}"
        )


@pytest.mark.parametrize("path,command", COMMANDS, ids=[_name(p) for p, _ in COMMANDS])
def test_every_usage_line_writes_its_arguments_one_way(path, command):
    text = help_at_80(path)
    assert all(len(line) <= 80 for line in text.splitlines())
    usage = text.splitlines()[0]
    prefix = f"Usage: {_name(path)} [OPTIONS]"
    assert usage.startswith(prefix), usage
    pieces = usage[len(prefix) :].split()
    if hasattr(command, "commands"):
        assert pieces == ["COMMAND", "[ARGS]..."]
        return
    arguments = [p for p in command.params if p.param_type_name == "argument"]
    assert len(pieces) == len(arguments), usage
    shown_rows = [row.split()[0] for row, _ in section(text, "Arguments")] if arguments else []
    for piece, argument, row in zip(pieces, arguments, shown_rows or [None] * len(arguments)):
        form = re.fullmatch(r"(\[)?([A-Z][A-Z_]*)(\])?(\.\.\.)?", piece)
        assert form, f"{usage}: {piece!r} is not NAME, [NAME], NAME... or [NAME]..."
        opened, name, closed, repeated = form.groups()
        assert bool(opened) == bool(closed) == (not argument.required), f"{usage}: {piece}"
        assert bool(repeated) == (argument.nargs != 1), f"{usage}: {piece}"
        assert name in {argument.name.upper(), (argument.metavar or "").upper()}, usage
        assert row == name, f"{_name(path)} --help names {name} {row!r} under Arguments"


def test_no_help_text_speaks_of_an_option_its_command_lacks():
    """A flag that is not the command's own is named only after a quoted reference to a command
    that has it: "(for `render --checkpoints`)", "any other `redq train` option (e.g. --hidden)"."""
    wrong = []
    for path, command in COMMANDS:
        own = flags_of(command)
        for text in texts_of(command):
            references = list(REFERENCE.finditer(text))
            for flag in FLAG.finditer(text):
                if flag.group() in own:
                    continue
                before = [r for r in references if r.start() < flag.start()]
                owner = LEAVES.get(before[-1].group(1)) if before else None
                if owner is None or flag.group() not in flags_of(owner):
                    context = text[max(0, flag.start() - 60) : flag.end() + 30]
                    wrong.append(f"{_name(path)}: {flag.group()} in ...{context!r}...")
    assert not wrong, "\n".join(wrong)


def test_a_help_text_several_commands_show_names_no_command():
    """Text written once and shown by several commands (eval's, render's and watch's --seed;
    train's, resume's and bench's generated options) may not speak of one of them."""
    shown: dict[str, list[tuple[str, str]]] = {}  # help without default -> (option, whole help)
    for path, command in COMMANDS:
        for param in command.params:
            text = getattr(param, "help", None) or ""
            option = f"{_name(path)} {param.opts}"
            shown.setdefault(DEFAULT_PART.sub("", text), []).append((option, text))
    shared = [where for base, where in shown.items() if base and len(where) > 1]
    assert shared, "no help text is shared: this test checks nothing"
    wrong = []
    for where in shared:
        for option, text in where:
            bare = FLAG.sub("", REFERENCE.sub("", text))  # quoted references, flags: no names
            named = set(re.findall(r"[a-z]+", bare)) & COMMAND_NAMES
            if named:
                wrong.append(f"{option}: names {sorted(named)} in {text!r}")
    assert not wrong, "\n".join(wrong)
