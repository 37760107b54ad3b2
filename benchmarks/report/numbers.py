"""How the report reads and prints numbers, shared so that every table agrees: JSON values to
floats (NaN for anything else), mean ± sample sd over seeds, and the cell formats."""

from __future__ import annotations

import math


def num(x: object) -> float:
    """A JSON number, or NaN for null / missing / non-numbers."""
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def finite(values: list[float]) -> list[float]:
    """The finite values: NaN marks a missing or failed number, which no mean may take in."""
    return [v for v in values if math.isfinite(v)]


def mean_std(values: list[float]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (n - 1; 0 for one value) and n over the finite values."""
    v = finite(values)
    if not v:
        return math.nan, math.nan, 0
    m = sum(v) / len(v)
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return m, s, len(v)


def number(x: float, digits: int) -> str:
    """A metric cell: ``digits`` decimals, 3 significant digits from 100 up (timings grow large)."""
    if not math.isfinite(x):
        return "n/a"
    return f"{x:.3g}" if abs(x) >= 100 else f"{x:.{digits}f}"


def pm(values: list[float], digits: int, expected: int | None = None) -> str:
    """'mean ± std' (n shown where it differs from ``expected``; non-finite runs counted)."""
    m, s, n = mean_std(values)
    if n == 0:
        return "n/a"
    text = number(m, digits) if n == 1 else f"{number(m, digits)} ± {number(s, digits)}"
    bad = len(values) - n
    if expected is not None and n != expected:
        text += f", n={n}"
    if bad:
        text += f", {bad} non-finite"
    return text


def pct(before: float, after: float) -> str:
    """The change against ``before`` as ' (+n %)', or nothing where it is undefined."""
    if not (math.isfinite(before) and math.isfinite(after)) or before == 0:
        return ""
    return f" ({100 * (after - before) / abs(before):+.0f} %)"


def span(vals: list[float], digits: int = 0) -> str:
    """'lo-hi' over runs (one value where they agree), for counts that should not vary by seed."""
    v = finite(vals)
    if not v:
        return "n/a"
    lo, hi = min(v), max(v)
    return f"{lo:.{digits}f}" if lo == hi else f"{lo:.{digits}f}-{hi:.{digits}f}"


def fmt(x: float | None, digits: int = 3) -> str:
    """A cell of the sections that report one run, no spread: JSON null or NaN is 'n/a'."""
    return "n/a" if x is None or x != x else f"{x:.{digits}f}"
