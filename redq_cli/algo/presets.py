"""The named algorithms (sac, redq, droq, crossq) and how an experiment id names a run's
settings."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from redq_cli.algo.option_values import format_alpha


@dataclass(frozen=True)
class Preset:
    """Ensemble shape, architecture and optimizer settings of a named algorithm."""

    n_critics: int  # N: size of the critic ensemble
    m_subset: int  # M: critics minimised over in the target
    utd: int  # G: critic updates per environment step (update-to-data ratio)
    dropout: float = 0.0  # DroQ: dropout rate in each critic hidden layer
    layer_norm: bool = False  # DroQ: LayerNorm after each critic hidden layer
    policy_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    adam_betas: tuple[float, float] = (
        0.9,
        0.999,
    )  # policy and critic optimizers (alpha's keeps torch's default)
    policy_delay: int = 1  # CrossQ: critic steps per policy (and alpha) step
    batch_renorm: bool = (
        False  # CrossQ: Batch Renormalization in policy and critics, no target networks
    )
    # RunConfig fields whose value, where it differs from this preset's, the experiment id names.
    # Empty for sac/redq/droq: their ids are the report's Table 1 names and never named widths or
    # rates.
    id_fields: tuple[str, ...] = ()

    def settings(self) -> dict[str, Any]:
        """The RunConfig fields this preset sets, by name."""
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "id_fields"
        }


PRESETS: dict[str, Preset] = {
    # Soft Actor-Critic with clipped double Q (Haarnoja et al. 2018).
    "sac": Preset(n_critics=2, m_subset=2, utd=1),
    # REDQ paper defaults (Chen et al. 2021).
    "redq": Preset(n_critics=10, m_subset=2, utd=20),
    # Dropout Q-functions (Hiraoka et al. 2022).
    "droq": Preset(n_critics=2, m_subset=2, utd=20, dropout=0.01, layer_norm=True),
    # CrossQ (Bhatt et al. 2024), as the authors' code sets it up (updates/crossq.py), except the
    # critic width: 1024 (as the SBX port), not the paper's 2048, which costs as much as REDQ N10
    # G20 here (docs/performance.md).
    "crossq": Preset(
        n_critics=2,
        m_subset=2,
        utd=1,
        critic_hidden=(1024, 1024),
        lr=1e-3,
        adam_betas=(0.5, 0.999),
        policy_delay=3,
        batch_renorm=True,
        id_fields=("critic_hidden", "policy_hidden", "lr", "policy_delay", "renorm_warmup"),
    ),
}
# How the experiment id names a field that differs from the preset, e.g.
# CROSSQ_alphaauto_critic2048x2048.
ID_LABELS = {
    "critic_hidden": "critic",
    "policy_hidden": "policy",
    "lr": "lr",
    "policy_delay": "delay",
    "renorm_warmup": "warmup",
}
DEFAULT_RENORM_WARMUP = (
    100_000  # CrossQ: training-mode calls of a layer with plain batch statistics
)


def experiment_id(cfg: Any) -> str:
    """Table 1 naming of a RunConfig: SAC_alpha0.05, REDQ_alpha0.05_N5_G5_M2, DROQ_alphaauto,
    CROSSQ_alphaauto.

    A preset run with its own N, G, M keeps the short name; any override adds
    the _N_G_M suffix so two different configurations never share an id.
    REDQ always carries the suffix, as in the report. A preset's `id_fields`
    (CrossQ's widths, lr, policy delay and warm-up) are named where they
    differ from the preset: CROSSQ_alphaauto_critic2048x2048.
    """
    name = f"{cfg.algo.upper()}_alpha{format_alpha(cfg.alpha)}"
    preset = PRESETS[cfg.algo]
    shape_changed = (cfg.n_critics, cfg.utd, cfg.m_subset) != (
        preset.n_critics,
        preset.utd,
        preset.m_subset,
    )
    if cfg.algo == "redq" or shape_changed:
        name += f"_N{cfg.n_critics}_G{cfg.utd}_M{cfg.m_subset}"
    for field_name in preset.id_fields:
        value = getattr(cfg, field_name)
        if value != _preset_value(preset, type(cfg), field_name):
            shown = "x".join(map(str, value)) if isinstance(value, tuple) else f"{value:g}"
            name += f"_{ID_LABELS[field_name]}{shown}"
    return name


def _preset_value(preset: Preset, config_class: type, field_name: str) -> Any:
    """The preset's value of a RunConfig field; the RunConfig default where the preset does not set
    it."""
    if hasattr(preset, field_name):
        return getattr(preset, field_name)
    return next(f.default for f in dataclasses.fields(config_class) if f.name == field_name)
