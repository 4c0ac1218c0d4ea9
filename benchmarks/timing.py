"""The one table every benchmark prints: median milliseconds and the ratio to a baseline row."""

from __future__ import annotations

import statistics


def print_ratio_table(title: str, times: dict[str, list[float]], baseline: str, label: str) -> None:
    """``times`` maps a row name to its measured seconds; ratios are medians over ``baseline``'s."""
    base = statistics.median(times[baseline])
    print(title)
    print(f"{label:<30}{'ms (median)':>12}{'x ' + baseline.split(' ')[0]:>14}")
    for name, samples in times.items():
        median = statistics.median(samples)
        print(f"{name:<30}{median * 1000:>12.1f}{median / base:>14.2f}")
