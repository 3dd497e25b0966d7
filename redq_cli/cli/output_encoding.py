"""Output for any terminal: what a stream's encoding cannot hold is written in ASCII, no traceback.

The tool prints "±", "…", "×", "α", "−", "≥" and rich's box lines; on an ASCII or other non-UTF
stdout (PYTHONIOENCODING=ascii, LC_ALL=C without UTF-8 mode, a latin-1 terminal) Python's strict
encoder raised UnicodeEncodeError mid-table. `make_output_safe()` runs first in `main`, once for
stdout and stderr, so every writer (print, rich, click's echo) goes through one mapping:

- a UTF-8, UTF-16 or UTF-32 stream is left as it is;
- any other stream gets the error handler "redq-ascii", which writes each character the encoding
  lacks in ASCII ("±" -> "+/-", "…" -> "...", "é" -> "e", else "?");
- an ASCII stream is switched to the codec "redq_ascii" (ASCII with that handler) because click
  treats a stream named "ascii" as misconfigured and writes UTF-8 bytes past it.
"""

from __future__ import annotations

import codecs
import sys
import unicodedata

ERROR_HANDLER = "redq-ascii"
ASCII_CODEC = "redq_ascii"
# The characters the tool prints, as ASCII readers write them; others fall back to their
# decomposition (NFKD: "é" -> "e", "µ" -> "u"), else "?".
ASCII_SPELLINGS = {
    "±": "+/-",
    "…": "...",
    "×": "x",
    "−": "-",
    "–": "-",
    "—": "--",
    "≥": ">=",
    "≤": "<=",
    "→": "->",
    "←": "<-",
    "α": "alpha",
    "β": "beta",
    "γ": "gamma",
    "τ": "tau",
    "σ": "sigma",
    "·": ".",
    "•": "*",
    "°": " deg",
    "‘": "'",
    "’": "'",
    "“": '"',
    "”": '"',
    "━": "-",
    "─": "-",
    "│": "|",
    "╸": "-",
    "╺": "-",
    "✓": "ok",
    "✗": "x",
}


def ascii_spelling(char: str) -> str:
    if char in ASCII_SPELLINGS:
        return ASCII_SPELLINGS[char]
    return unicodedata.normalize("NFKD", char).encode("ascii", "ignore").decode("ascii") or "?"


def _spell_in_ascii(error: UnicodeError) -> tuple[str, int]:
    if not isinstance(error, UnicodeEncodeError):
        raise error
    return "".join(map(ascii_spelling, error.object[error.start : error.end])), error.end


class _AsciiEncoder(codecs.IncrementalEncoder):
    def encode(self, text: str, final: bool = False) -> bytes:
        return text.encode("ascii", ERROR_HANDLER)


def _find_ascii_codec(name: str):
    if name != ASCII_CODEC:
        return None
    ascii_codec = codecs.lookup("ascii")
    return codecs.CodecInfo(
        name=ASCII_CODEC,
        encode=lambda text, errors="strict": (text.encode("ascii", ERROR_HANDLER), len(text)),
        decode=ascii_codec.decode,
        incrementalencoder=_AsciiEncoder,
        incrementaldecoder=ascii_codec.incrementaldecoder,
    )


def _register() -> None:
    codecs.register_error(ERROR_HANDLER, _spell_in_ascii)
    try:
        codecs.lookup(ASCII_CODEC)
    except LookupError:
        codecs.register(_find_ascii_codec)


def make_output_safe() -> None:
    """Give sys.stdout and sys.stderr the ASCII fallback where their encoding is not Unicode."""
    _register()
    for stream in (sys.stdout, sys.stderr):
        encoding = getattr(stream, "encoding", None)
        if not encoding or not hasattr(stream, "reconfigure"):
            continue  # a StringIO (tests, a caller's redirect) holds any character
        try:
            name = codecs.lookup(encoding).name
        except LookupError:
            continue
        if name.startswith("utf") or name == ASCII_CODEC:
            continue
        try:
            if name == "ascii":
                stream.reconfigure(encoding=ASCII_CODEC, errors=ERROR_HANDLER)
            else:
                stream.reconfigure(errors=ERROR_HANDLER)
        except (ValueError, OSError):  # a stream already read from or closed: leave it as it is
            continue
