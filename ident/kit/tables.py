"""The one table formatter of dynid's text outputs (``ident show``, the Markdown report,
``daq traj check``'s limit table).

:func:`format_table` lays out a header and rows either as plain text (columns padded to
their widest cell, numbers right-aligned, text left-aligned, a dashed rule under the
header) or as a GitHub-flavoured Markdown table. Cells: ``None`` is shown as ``-``,
floats through ``float_format`` (default: 4 significant digits), anything else with
``str``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["format_table"]


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float)  # bool too (shown as True/False)


def format_table(
    header: Sequence[str],
    rows: Sequence[Sequence[Any]],
    *,
    markdown: bool = False,
    float_format: str | None = None,
) -> str:
    """``header`` (k,) and ``rows`` (each k cells) as one string without a final newline.

    A column is numeric (right-aligned in plain text) when every cell of it is a number
    or ``None`` and there is at least one row. In Markdown, ``|`` inside a text cell is
    escaped. ``float_format`` (``str.format`` spec, e.g. ``"{:.1f}"``) for every float;
    by default 4 significant digits, in plain text as ``d.ddde+XX`` from 1e5 up.
    """

    def cell(x: Any) -> str:
        if x is None:
            return "-"
        if isinstance(x, float):
            if float_format is not None:
                return float_format.format(x)
            return f"{x:.4g}" if markdown or abs(x) < 1e5 else f"{x:.3e}"
        text = str(x)
        return text.replace("|", "\\|") if markdown else text

    body = [[cell(x) for x in r] for r in rows]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in body]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h)
              for i, h in enumerate(header)]
    numeric = [bool(rows) and all(_is_number(r[i]) or r[i] is None for r in rows)
               for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        out = [c.rjust(w) if num else c.ljust(w)
               for c, w, num in zip(cells, widths, numeric, strict=True)]
        return "  ".join(out).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths]), *(line(r) for r in body)])
