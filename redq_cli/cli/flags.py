"""The command line of the hyperparameters: each RunConfig field's flag, help panel and default as
`--help` shows it, and its role in a sweep. A field's flag is made from it (`my_option` is
`--my-option` under "Algorithm", its help the field's `:param:` text); this table lists only where
a flag differs from that, or a field has none."""

from __future__ import annotations

import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any, Optional

from redq_cli.algo.config import RunConfig, field_names, resolve_config
from redq_cli.algo.kernel_choice import resolve_kernels
from redq_cli.algo.option_values import NONE_MEANS, PARSERS, SHORTHANDS, applies_to
from redq_cli.algo.presets import DEFAULT_RENORM_WARMUP, PRESETS
from redq_cli.sweep.axes import AXES, AXIS_SPECS

FROM_ALGO = "from --algo"
# Fields config.json holds that no flag sets (the preset's, or the read-out interval).
NO_FLAG = ("env_id", "dropout", "layer_norm", "adam_betas", "batch_renorm", "log_every")
POSITIONAL = ("env",)  # redq train's ENV argument
SHORT_FLAGS = {"n_critics": "-N", "m_subset": "-M", "utd": "-G"}
LONG_FLAGS = {"env_kwargs": "--env-kwarg"}  # one key=value pair a flag, repeatable
REPEATABLE = ("env_kwargs",)
# The help panel of each flag; a flag not listed is under "Algorithm".
PANEL_OF = {
    **dict.fromkeys(("env", "env_kwargs"), "Environment"),
    **dict.fromkeys(("hidden", "policy_hidden", "critic_hidden"), "Networks"),
    **dict.fromkeys(("batch_size", "buffer_size", "start_steps", "steps", "seed"), "Training"),
    **dict.fromkeys(
        ("eval_every", "eval_episodes", "save_every", "keep", "milestone_every", "video_every"),
        "Evaluation and checkpoints",
    ),
    **dict.fromkeys(("device", "threads", "precision", "compile", "kernels"), "Execution"),
}
# The order of the help groups in `--help`; options without a group come last, under "Options".
PANELS = (
    "Environment",
    "Algorithm",
    "Networks",
    "Training",
    "Evaluation and checkpoints",
    "Execution",
    "Output",
)
# What --help shows as the default of a flag whose own default is None ("not given": the value then
# comes from the preset or the env).
DEFAULT_TEXTS = {
    "env_kwargs": "none",
    "n_critics": FROM_ALGO,
    "m_subset": FROM_ALGO,
    "utd": FROM_ALGO,
    "alpha": "auto",
    "hidden": "256,256; crossq: see --policy-hidden, --critic-hidden",
    "policy_hidden": "256,256",
    "critic_hidden": "256,256; crossq 1024,1024 (the paper: 2048,2048)",
    "lr": "3e-4; crossq 1e-3",
    "policy_delay": "3",
    "renorm_warmup": str(DEFAULT_RENORM_WARMUP),
    "steps": "200000 lunar, 500000 bipedal, 100000 other",
}
# The help of the options that are not fields.
SHORTHAND_HELP = {"hidden": "Hidden layer widths of policy and critics alike, e.g. 256,256."}
# Fields a sweep has options of its own for (--steps, --threads); every other flag but the grid
# axes (sweep/axes.py) is passed through to each run.
SWEEP_OWN = ("steps", "threads")


def param_docs(cls: type = RunConfig) -> dict[str, str]:
    """Each `:param name: text` of a class's docstring, its lines joined."""
    docs: dict[str, str] = {}
    name = None
    for line in inspect.cleandoc(cls.__doc__ or "").splitlines():
        found = re.match(r":param (\w+): (.*)", line.strip())
        if found:
            name, docs[found[1]] = found[1], found[2]
        elif name and line.startswith(" ") and line.strip():
            docs[name] += " " + line.strip()
        else:
            name = None
    return docs


def kernels_default() -> str:
    """`--kernels`' default and what it runs for each preset (algo/kernel_choice.py's choice)."""
    runs: dict[str, list[str]] = {}
    for algo in PRESETS:
        runs.setdefault(resolve_kernels(resolve_config(algo)).ran, []).append(algo)
    runs.setdefault("autograd", []).append("with --compile")
    said = "; ".join(
        f"{ran} for {', '.join(algos[:-1])} and {algos[-1]}"
        if len(algos) > 1
        else f"{ran} for {algos[0]}"
        for ran, algos in runs.items()
    )
    return f"auto ({said}; status.json says which ran and why)"


@dataclass(frozen=True)
class Flag:
    """How one setting appears on the command line. `flags` empty: no flag (config.json only)."""

    name: str
    flags: tuple[str, ...] = ()  # click declarations, e.g. ("-N", "--n-critics")
    help: str = ""
    panel: str = ""
    default_text: Optional[str] = None  # set: the flag's own default is None ("not given")
    multiple: bool = False
    positional: bool = False

    @property
    def long_flag(self) -> str:
        longs = [flag.split("/")[0] for flag in self.flags if flag.startswith("--")]
        return longs[0] if longs else ""

    @property
    def takes_text(self) -> bool:
        return self.name in PARSERS

    @property
    def none_means(self) -> str:
        return NONE_MEANS.get(self.name, "")

    def applies_to(self, algo: str) -> bool:
        return applies_to(self.name, algo)


HINTS = typing.get_type_hints(RunConfig)


def _flag(name: str, docs: dict[str, str]) -> Flag:
    if name in NO_FLAG:
        return Flag(name)
    long = LONG_FLAGS.get(name, "--" + name.replace("_", "-"))
    if HINTS.get(name) is bool:
        long = f"{long}/--no-{long[2:]}"
    flags = () if name in POSITIONAL else (*filter(None, [SHORT_FLAGS.get(name)]), long)
    return Flag(
        name,
        flags,
        help=SHORTHAND_HELP.get(name) or docs.get(name, ""),
        panel=PANEL_OF.get(name, "Algorithm"),
        default_text=DEFAULT_TEXTS.get(name),
        multiple=name in REPEATABLE,
        positional=name in POSITIONAL,
    )


def _options() -> dict[str, Flag]:
    docs = param_docs()
    return {name: _flag(name, docs) for name in (*field_names(), *SHORTHANDS)}


# Every option that sets RunConfig fields, by name: the fields, then the shorthands.
OPTIONS: dict[str, Flag] = _options()
# The grid axes by RunConfig field name, and those a sweep has its own option for.
AXIS_FIELDS = AXES
SWEEP_OWN_FIELDS = SWEEP_OWN
# A train option given to a sweep where the sweep's axis has another flag: the flag to use instead.
AXIS_HINTS = {
    name: AXIS_SPECS[name][0].long_flag
    for name in AXES
    if OPTIONS[name].long_flag != AXIS_SPECS[name][0].long_flag
}


def is_flag(name: str) -> bool:
    spec = OPTIONS[name]
    return bool(spec.flags or spec.positional)


def passthrough_names() -> tuple[str, ...]:
    """`redq train` options a sweep passes on to every run, by parameter name."""
    return tuple(
        name
        for name, spec in OPTIONS.items()
        if spec.flags and name not in AXES and name not in SWEEP_OWN
    )


def shown(value: Any) -> str:
    """A default as --help shows it: on/off for switches, none for nothing."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if value is None or value == [] or value == {}:
        return "none"
    return str(value)


def shown_default(name: str, default: Any) -> str:
    """The default of an option (its flag's `default`) as its `--help` line ends:
    `[default: ...]`'s text."""
    spec = OPTIONS[name]
    if spec.default_text is not None:
        return spec.default_text
    if name == "kernels" and default == "auto":
        return kernels_default()
    return shown(default)
