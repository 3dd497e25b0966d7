"""The kind of CPU a rate, a cached choice or a run's session belongs to, read from /proc/cpuinfo.

Runs repeat bit for bit, and rates hold, only on one kind of CPU, and the model name does not tell
kinds apart: every AMD machine the study met calls itself "AMD EPYC", Zen 3 with AVX2 only and Zen 5
with AVX-512 alike. The kind is the vendor, the family and the features that choose the fast
matrix-product paths (AVX2, AVX-512, AVX-512 BF16, AMX). Torch-free: the CLI's cheap layers use it.
"""

from __future__ import annotations

import platform
from typing import Any

# The flags that decide which matrix-product code a CPU runs (MKL, oneDNN, bf16), in /proc/cpuinfo's
# names.
KIND_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def read_cpuinfo(text: str) -> dict[str, Any]:
    """The first processor's vendor, family, model name and kind flags from /proc/cpuinfo's text."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block is enough: the cores of one machine are alike
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    return {
        "vendor": fields.get("vendor_id", ""),
        "family": fields.get("cpu family", ""),
        "model_name": fields.get("model name", ""),
        "flags": [flag for flag in KIND_FLAGS if flag in flags],
    }


def cpu_kind() -> dict[str, Any]:
    """This machine's CPU kind (read_cpuinfo), with `label`, the string caches are keyed by."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            kind = read_cpuinfo(fh.read())
    except OSError:
        kind = {
            "vendor": "",
            "family": "",
            "model_name": platform.processor() or platform.machine(),
            "flags": [],
        }
    return {**kind, "label": kind_label(kind)}


def kind_label(kind: dict[str, Any]) -> str:
    """'AMD EPYC (family 25; avx2)': the model name a person knows, with what tells the kinds
    apart."""
    flags = "+".join(kind["flags"]) or "no avx2"
    family = f"family {kind['family']}; " if kind["family"] else ""
    return f"{kind['model_name'] or kind['vendor'] or 'unknown CPU'} ({family}{flags})"
