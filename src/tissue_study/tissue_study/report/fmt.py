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


def pct_ci(interval: Sequence[float] | None, undefined: object = None) -> str:
    """A share's interval in brackets: '' if there is none; 'degenerate' with the count of
    undefined resamples where the bootstrap had some (``stats.ratio_ci``)."""
    if isinstance(undefined, int) and undefined:
        return f" [degenerate: {undefined} resamples without oracle improvement]"
    return "" if interval is None else f" [{pct(interval[0])}, {pct(interval[1])}]"


def search(candidates: int, samples: int) -> str:
    """A planning search in words: candidates x posterior samples (and top_k, equal)."""
    return f"{candidates:,} x {samples}"


def table(header: list[str], rows: Iterable[list[str]]) -> list[str]:
    """A Markdown table, followed by a blank line."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + [""]
