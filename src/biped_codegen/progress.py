"""A text progress bar for long work (runs, benchmark rounds), printed to stderr."""

from __future__ import annotations

import math


def bar(done: int, total: int, label: str, width: int = 30, failed: int | None = None,
        eta_s: float | None = None) -> str:
    """``[#########.....]  9/15 label`` with, when given, failures and the time left."""
    k = int(round(width * done / max(total, 1)))
    text = f"[{'#' * k}{'.' * (width - k)}] {done:>{len(str(total))}}/{total} {label}"
    if failed is not None:
        text += f", {failed} failed"
    if eta_s is not None and math.isfinite(eta_s):
        text += f", {eta_s:.0f} s left"
    return text
