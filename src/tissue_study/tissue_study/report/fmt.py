"""Number formatting shared by the summary's check details and the report text."""
from __future__ import annotations

from collections.abc import Iterable, Sequence


def f(x: float | None, digits: int = 4) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def pct(x: float | None, digits: int = 1, sign: bool = False) -> str:
    return "n/a" if x is None else f"{100 * x:{'+' if sign else ''}.{digits}f}%"


def p(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def ci(interval: Sequence[float] | None) -> str:
    return "" if interval is None else f" [{interval[0]:.4f}, {interval[1]:.4f}]"


def table(header: list[str], rows: Iterable[list[str]]) -> list[str]:
    """A Markdown table, followed by a blank line."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + [""]
