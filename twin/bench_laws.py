"""The bench's laws: the study's power laws for its melting time and its first escapes.

The study measured, on its 30 × 30 bench (900 dice, 5 realizations per Γ_f):

    τ_m     = A (Γ_f − Γ_c)^(−ν)        A 2.5 s,  Γ_c 3.225,  ν 1.8
    τ_{N_c} = a (Γ_f − γ)^(−ν_{N_c})    N_c = 1: a 1.4 s, γ 3.245, ν_1 1.35
                                         N_c = 6: a 1.8 s, γ 3.24,  ν_6 1.6

Each is the median time at Γ_f (the runs scatter log-normally about it, twin.fits). Below its
threshold a law's time is infinite: the crystal does not melt, the cubes do not leave.

Units: times in s from the quench; Γ dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PowerLaw:
    """t(Γ_f) = scale_s (Γ_f − threshold)^(−exponent); infinite at or below the threshold."""

    scale_s: float
    threshold: float
    exponent: float

    def at(self, gamma_f: float) -> float:
        """The law's median time at ``gamma_f``, s (inf at or below the threshold)."""
        d = float(gamma_f) - self.threshold
        return math.inf if d <= 0 else self.scale_s * d ** -self.exponent


TAU_M = PowerLaw(2.5, 3.225, 1.8)
"""The bench's melting time."""

TAU_NC = {1: PowerLaw(1.4, 3.245, 1.35), 6: PowerLaw(1.8, 3.24, 1.6)}
"""The bench's time of the N_c-th escape, for the N_c the study gives."""

CALIBRATION_GAMMA_F = (3.45, 3.6, 3.75, 3.9, 4.05, 4.2)
"""The Γ_f grid a calibration compares on by default: far enough above Γ_c (3.225) for runs of a
minute or less (τ_m 37 s at 3.45, 2.6 s at 4.2)."""


__all__ = ["CALIBRATION_GAMMA_F", "TAU_M", "TAU_NC", "PowerLaw"]
