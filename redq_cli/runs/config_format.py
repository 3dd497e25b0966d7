"""config.json's format: reading a record of any earlier version (its migrations) and refusing one a
newer redq-cli wrote (the version check), beside the keys a record holds that are not settings."""

from __future__ import annotations

from typing import Any, Optional

from redq_cli import __version__
from redq_cli.algo.config import RunConfig, field_names
from redq_cli.errors import ConfigError, NewerFormat

# Keys config.json holds beside the fields: derived or provenance, never read back into a RunConfig.
RECORD_KEYS = {"experiment_id", "command", "versions", "created_at", "resume_overrides"}


def migrate_config_json(data: dict[str, Any]) -> dict[str, Any]:
    """A config.json (or checkpoint meta config) of an earlier version, in the current field names.

    Before CrossQ, one `hidden` list gave the widths of policy and critics alike.
    """
    data = dict(data)
    hidden = data.pop("hidden", None)
    if hidden is not None:
        data.setdefault("policy_hidden", hidden)
        data.setdefault("critic_hidden", hidden)
    return data


def newer_writer(data: dict[str, Any]) -> Optional[str]:
    """The redq-cli version a config.json records (`versions`) if newer than this one, else None."""
    versions = data.get("versions")
    recorded = versions.get("redq-cli") if isinstance(versions, dict) else None

    def parts(text: Any) -> Optional[tuple[int, ...]]:
        numbers = str(text).split("+")[0].split(".")
        if all(n.isascii() and n.isdigit() for n in numbers):
            return tuple(int(n) for n in numbers)
        return None

    mine, theirs = parts(__version__), parts(recorded)
    return str(recorded) if mine and theirs and theirs > mine else None


def config_from_record(data: Any, source: str = "config.json") -> RunConfig:
    """The RunConfig of a config.json record of this or an earlier version, migrated; a record of a
    newer redq-cli (keys unknown here) raises NewerFormat, any other problem ConfigError, each
    naming `source`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source} is damaged: expected a JSON object, got {type(data).__name__}")
    if "hidden" in data and {"policy_hidden", "critic_hidden"} & set(data):
        raise ConfigError(
            f"{source} is damaged: both the old key hidden and its successors "
            "policy_hidden/critic_hidden"
        )
    data = migrate_config_json(data)
    unknown = set(data) - set(field_names()) - RECORD_KEYS
    if unknown:
        keys = ", ".join(sorted(unknown))
        written_by = newer_writer(data)
        if written_by:
            raise NewerFormat(
                f"{source}: it was written by redq-cli {written_by}, newer than this "
                f"{__version__} (unknown key(s) {keys}); upgrade redq-cli to use this run"
            )
        raise ConfigError(f"{source} is damaged: unknown key(s) {keys}")
    settings = {k: v for k, v in data.items() if k not in RECORD_KEYS - {"experiment_id"}}
    return RunConfig.from_json(settings, source)
