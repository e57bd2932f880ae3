"""The short text and HTML summaries of the API's results (``repr`` and Jupyter's table)."""

from __future__ import annotations

import html

__all__ = ["text_summary", "html_summary"]


def text_summary(name: str, rows) -> str:
    """``<drumpiv.NAME`` then one ``key: value`` line per row."""
    body = "\n".join(f"  {k}: {v}" for k, v in rows)
    return f"<drumpiv.{name}\n{body}>"


def html_summary(caption: str, rows) -> str:
    """A two-column HTML table of ``(key, value)`` rows, escaped."""
    body = "".join(f"<tr><th style='text-align:left'>{html.escape(str(k))}</th>"
                   f"<td style='text-align:left'>{html.escape(str(v))}</td></tr>"
                   for k, v in rows)
    return f"<table><caption>{html.escape(caption)}</caption>{body}</table>"
