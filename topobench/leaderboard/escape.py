"""Names in rendered outputs are data, never markup.

Every name a table, a figure or the report shows (method, descriptor, FF3D model, dataset, query, a grouping
field's value) comes from stored results or from a plugin, so it may hold anything. Each output escapes it for
its format before it is written: HTML gets entities, markdown backslash escapes (so ``|`` cannot split a cell),
LaTeX its ten special characters as commands, CSV a leading ``'`` on a cell that a spreadsheet would read as a
formula (OWASP's CSV-injection rule: cells starting ``= + - @``), matplotlib an escaped ``$`` (no mathtext).
In every text format, control characters (a newline, an ANSI escape sequence that would drive a terminal),
bidirectional overrides (which reorder what the reader sees) and zero-width characters (which make ``ours\u200b``
look like ``ours``) are shown as ``\\xNN`` / ``\\uNNNN`` escapes.
"""

from __future__ import annotations

import html
import re
from typing import Any

__all__ = ["visible", "cell", "csv_cell", "latex", "markdown", "mathtext", "FORMATS"]

#: the formats :func:`cell` knows; any other is treated as plain text
FORMATS = ("plain", "markdown", "latex", "html", "csv")

_HIDDEN = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200b-\u200f\u2028-\u202e\u2060-\u2069\ufeff]")
_MARKDOWN = str.maketrans({c: "\\" + c for c in "\\`*_[]<>|~&"})
_LATEX = str.maketrans({"\\": r"\textbackslash{}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
                        "<": r"\textless{}", ">": r"\textgreater{}", "|": r"\textbar{}",
                        **{c: "\\" + c for c in "&%$#_{}"}})
_FORMULA = ("=", "+", "-", "@")


def _code(m: re.Match[str]) -> str:
    o = ord(m.group())
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}"


def visible(text: Any) -> str:
    """``str(text)`` with control, bidirectional-override and zero-width characters written as escapes."""
    return _HIDDEN.sub(_code, str(text))


def markdown(text: Any) -> str:
    """A markdown (GitHub table) cell: backslash escapes for the characters that make markup or split cells."""
    return visible(text).translate(_MARKDOWN)


def latex(text: Any) -> str:
    r"""A LaTeX text-mode string: ``\ & % $ # _ { } ~ ^`` (and ``< > |``, wrong glyphs in OT1) as commands."""
    return visible(text).translate(_LATEX)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def csv_cell(value: Any) -> Any:
    """A CSV cell: a string a spreadsheet would evaluate (starting ``= + - @``) gets a leading ``'``; a plain
    number (``-3.5``) and the placeholder ``-`` stay as they are; non-strings are returned unchanged."""
    if not isinstance(value, str):
        return value
    text = visible(value)
    if text.startswith(_FORMULA) and text != "-" and not _is_number(text):
        return "'" + text
    return text


def cell(text: Any, fmt: str) -> str:
    """``text`` escaped for ``fmt`` (one of :data:`FORMATS`; anything else: plain)."""
    if fmt == "html":
        return html.escape(visible(text), quote=True)
    if fmt == "markdown":
        return markdown(text)
    if fmt == "latex":
        return latex(text)
    if fmt == "csv":
        return str(csv_cell(str(text)))
    return visible(text)


#: figure text longer than this is cut (with "…"): a figure cannot show more, and drawing 100,000 glyphs takes
#: a minute
MAX_FIGURE_TEXT = 200


def mathtext(text: Any) -> str:
    """Text for a matplotlib label or title: ``$`` escaped (an odd one crashes mathtext, a pair would typeset
    math), control characters shown, a leading ``_`` guarded (matplotlib drops such legend labels), and cut to
    :data:`MAX_FIGURE_TEXT` characters."""
    out = visible(text)
    out = (out if len(out) <= MAX_FIGURE_TEXT else out[:MAX_FIGURE_TEXT - 1] + "…").replace("$", r"\$")
    return "\u2009" + out if out.startswith("_") else out
