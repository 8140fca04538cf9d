"""The calibration's loss: how far a setting's times lie from a target's, censoring respected.

Every time a calibration compares — the first escape τ_1, the sixth τ_6, the melting time τ_m at one
Γ_f, or the ratio τ_6 / τ_m — is held as an interval of its natural logarithm, ``LogInterval(lo, hi)``:

- a measured median is a point (lo = hi);
- a run that did not escape (or melt) by its end says only that its time is at least what it covered:
  [ln t_end, +∞). It is a bound, never a value;
- the median of several realizations, some of them bounds, lies between the median of the lower ends
  and the median of the upper ends (the median is monotone in every value): :func:`median_interval`.

The loss term of one time is the squared gap, in ln, between the setting's interval and the target's
(0 where they overlap): for two points it is the squared log-ratio (ln τ_twin − ln τ_bench)²; for a run
censored at 10 s against a bench time of 2 s it is at least (ln 5)², whatever the run would have
reached later.

A censored run's bound is the same for every setting that loses no cube, so a search among such
settings would see a flat loss. The **peak height** tells them apart: the highest any cube got above its
local base of the layer after the quench, in d (twin.observables.peak_height), against the escape
height that defines an escape (1.2 d, at least; a resting cube is at 0.5 d). Its term,
(ln 1.2 d − ln h_peak)², is 0 for a run that loses a cube (its cube rose above 1.2 d), and for a
setting that loses none it grows as its cubes stay lower: a few hundredths, against the τ terms' units.

The loss of a trial is the mean of its terms (:func:`loss`), so that stages with more
terms stay on the same scale.

Units: times in s (their logarithms in ln s); ratios dimensionless; heights in d.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

OBSERVABLES = ("tau_1", "tau_6", "tau_m", "ratio_6m", "peak_height")
"""What a term compares: the first and sixth escapes, the melting time, τ_6 / τ_m, and the peak height
(in d, not s)."""


@dataclass(frozen=True)
class LogInterval:
    """[lo, hi] of a time's natural logarithm (ln s; hi may be +inf: a lower bound only)."""

    lo: float
    hi: float

    def __post_init__(self) -> None:
        if math.isnan(self.lo) or math.isnan(self.hi) or self.lo > self.hi or self.lo == math.inf:
            raise ValueError(f"LogInterval({self.lo!r}, {self.hi!r}): need lo ≤ hi, lo finite or −inf")

    @classmethod
    def point(cls, t_s: float) -> LogInterval:
        """A measured time, s (> 0)."""
        return cls(_ln(t_s), _ln(t_s))

    @classmethod
    def at_least(cls, t_s: float) -> LogInterval:
        """A time known only to exceed ``t_s`` (s): a run that ended before it happened."""
        return cls(_ln(t_s), math.inf)

    @property
    def exact(self) -> bool:
        return self.lo == self.hi

    def seconds(self) -> tuple[float, float | None]:
        """(lower end, upper end or None) in s (or dimensionless, for a ratio)."""
        return math.exp(self.lo), (math.exp(self.hi) if math.isfinite(self.hi) else None)

    def to_dict(self) -> dict:
        lo, hi = self.seconds()
        return {"lo": lo, "hi": hi, "exact": self.exact}

    @classmethod
    def from_dict(cls, data: Mapping) -> LogInterval:
        """The inverse of :meth:`to_dict` (a lower end of 0 is −inf in ln: a ratio with no lower end)."""
        lo, hi = data["lo"], data.get("hi")
        return cls(-math.inf if lo == 0 else _ln(lo), math.inf if hi is None else _ln(hi))


def _ln(t: float) -> float:
    t = float(t)
    if not (t > 0 and math.isfinite(t)):
        raise ValueError(f"time {t!r}: must be a positive finite number (s)")
    return math.log(t)


def median_interval(times_s: Iterable[float], censored: Iterable[bool]) -> LogInterval:
    """The median over realizations of a time, as an interval: ``times_s`` (s) are measured values or,
    where ``censored``, the times the runs reached without the event (lower bounds)."""
    t = np.asarray(list(times_s), dtype=float)
    c = np.asarray(list(censored), dtype=bool)
    if t.size == 0 or t.shape != c.shape:
        raise ValueError(f"median_interval: {t.size} times and {c.size} censoring flags; need the same "
                         "number, at least one")
    if not np.all(np.isfinite(t) & (t > 0)):
        raise ValueError(f"median_interval: times {t.tolist()} must be positive finite numbers (s)")
    lo = float(np.median(t))
    hi = float(np.median(np.where(c, np.inf, t)))
    return LogInterval(math.log(lo), math.log(hi) if math.isfinite(hi) else math.inf)


def ratio_interval(num: LogInterval, den: LogInterval) -> LogInterval:
    """num / den as an interval: [lo_num − hi_den, hi_num − lo_den] in ln."""
    lo = num.lo - den.hi  # −inf where the denominator has no upper end
    hi = num.hi - den.lo
    return LogInterval(lo, hi)


def gap(a: LogInterval, b: LogInterval) -> float:
    """The distance in ln between two intervals, 0 where they overlap."""
    return max(0.0, a.lo - b.hi, b.lo - a.hi)


def term(trial: LogInterval, target: LogInterval) -> float:
    """One loss term: the squared log gap (for two points the squared log-ratio)."""
    return gap(trial, target) ** 2


Measured = Mapping[str, Mapping[float, LogInterval]]
"""observable → Γ_f → interval."""


def terms(trial: Measured, target: Measured, wanted: Iterable[tuple[str, float]]) -> list[dict]:
    """The loss terms of ``wanted`` (observable, Γ_f) pairs: each with both intervals and its value.
    A pair the trial did not measure is an error (the stage that measures it did not run)."""
    out = []
    for obs, g in wanted:
        if obs not in OBSERVABLES:
            raise ValueError(f"observable {obs!r}: allowed {', '.join(OBSERVABLES)}")
        try:
            x, y = _at(trial[obs], g), _at(target[obs], g)
        except KeyError:
            raise ValueError(f"{obs} at Γ_f {g:g}: not measured (trial has "
                             f"{sorted(trial.get(obs, {}))}, target {sorted(target.get(obs, {}))})") from None
        out.append({"observable": obs, "gamma_f": g, "trial": x.to_dict(), "target": y.to_dict(),
                    "term": term(x, y)})
    return out


def _at(by_gamma: Mapping[float, LogInterval], gamma_f: float) -> LogInterval:
    """The interval at ``gamma_f``, keys matched to 1e-9 (3.3 + 2·0.15 is the 3.6 a user typed)."""
    for g, v in by_gamma.items():
        if abs(float(g) - float(gamma_f)) <= 1e-9:
            return v
    raise KeyError(gamma_f)


def loss(items: list[dict]) -> float:
    """The mean of the terms' values (dimensionless, in ln² units)."""
    if not items:
        raise ValueError("loss: no terms")
    return float(sum(i["term"] for i in items) / len(items))


__all__ = ["OBSERVABLES", "LogInterval", "Measured", "gap", "loss", "median_interval", "ratio_interval",
           "term", "terms"]
