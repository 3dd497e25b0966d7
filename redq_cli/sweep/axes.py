"""The grid axes of `redq sweep`: which RunConfig fields a sweep crosses as comma lists, each with
its flag and help (cli/flags.py makes the sweep's options from them; grid.py plans with them)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Optional

from redq_cli.algo.config import RunConfig
from redq_cli.algo.option_values import PARSERS, SHOWN


@dataclass(frozen=True)
class Axis:
    """One grid axis: the sweep's flags for it and the help of its comma-list option."""

    flags: tuple[str, ...]
    help: str
    parse: Optional[Callable[[Any, str], Any]] = None  # the field's parser, where it has one
    show: Optional[Callable[[Any], str]] = None  # a value as the flag writes it

    @property
    def long_flag(self) -> str:
        return next(flag for flag in self.flags if flag.startswith("--"))

    axis_flag = long_flag  # the flag a message names

    def text(self, value: Any) -> Any:
        return self.show(value) if self.show is not None else value


_AXES = {
    "env": (("--env",), "Comma list of envs, e.g. lunar,bipedal."),
    "algo": (("--algo",), "Comma list of presets (sac, redq, droq, crossq)."),
    "n_critics": (("-N", "--n-critics"), "Comma list of N."),
    "m_subset": (("-M", "--m-subset"), "Comma list of M (a point with M > N refuses the sweep)."),
    "utd": (("-G", "--utd"), "Comma list of G."),
    "alpha": (("--alpha",), "Comma list of alphas, numbers or auto."),
    "seed": (("--seeds",), "Seeds: a range 0-3, a list 0,5,9 or both 0-2,7."),
}
# The grid's axes in the order a point names them, and each one's Axis and field type.
AXES = tuple(_AXES)
_TYPES = {f.name: f.type for f in dataclasses.fields(RunConfig)}
AXIS_SPECS = {
    name: (Axis(flags, text, PARSERS.get(name), SHOWN.get(name)), _TYPES[name])
    for name, (flags, text) in _AXES.items()
}
