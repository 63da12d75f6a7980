"""Numbers as the reports print them."""
from __future__ import annotations

import math

__all__ = ["fmt"]


def fmt(x: float, decimals: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    if abs(x) >= 1e5 or (abs(x) < 10 ** -decimals and x != 0):
        return f"{x:.3g}"
    return f"{x:.{decimals}f}"
