"""The measured series of bench_scaling.py and scaling_parts.py (:class:`Curve`) and the timer they share, in a module
of their own so that the two scripts do not import each other."""
from __future__ import annotations

import timeit
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Curve", "time_us"]


@dataclass
class Curve:
    """One measured series: ``y`` (in ``unit``) against ``x``; ``ours`` marks rbot's side of a comparison."""

    name: str
    x: list[float]
    y: list[float]
    unit: str = "us"
    xunit: str = "unit"  # what x counts (joint, point, fiducial, MB): the line's slope is per one of these
    ours: bool = True
    group: str = ""  # curves of one group are compared with each other (e.g. "chain", "tree")
    higher_is_better: bool = False  # throughputs (MB/s); times and memory are better lower
    notes: list[str] = field(default_factory=list)

    def exponent(self) -> float:
        """b of the least-squares fit ``log y = a + b log x``."""
        return float(np.polyfit(np.log(self.x), np.log(self.y), 1)[0])

    def line(self) -> tuple[float, float]:
        """``(t0, c)`` of the least-squares fit ``y = t0 + c x``."""
        c, t0 = np.polyfit(self.x, self.y, 1)
        return float(t0), float(c)


def time_us(fn, repeat: int, budget_s: float = 0.002) -> float:
    """Best time per call in µs over ``repeat`` runs of about ``budget_s`` each.

    The best run, not the median: on a shared machine the other processes only ever add time, and a curve's
    shape is what matters here (bench_kinematics gives medians).
    """
    timer = timeit.Timer(fn)
    number, elapsed = timer.autorange()
    number = max(1, int(number * budget_s / max(elapsed, 1e-9)))
    return min(timer.repeat(repeat=repeat, number=number)) / number * 1e6
