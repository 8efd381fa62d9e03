"""The loop family's plant and controller: any proper rational plant with an input dead time,
P(s) = N(s)/D(s)·e^{-sL}, under a PID-family controller in parallel form,
C(s) = kp + ki/s + kd·s/(Tf·s + 1) (with set-point weights b and c on its proportional and
derivative terms: a 2-DOF PID), or under any proper rational controller Nc(s)/Dc(s) (a lead-lag,
a fixed-order controller), closed by unity feedback from the output.

Polynomials are coefficient tuples in descending powers of s (as numpy and python-control).
The load enters at the plant input (y = P·(u + d), so it is delayed with u), the set point
at the comparison (e = r - y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["AnyController", "Controller", "Plant", "Rational"]


def _trim(p: tuple[float, ...]) -> tuple[float, ...]:
    """Without leading zeros (at least one coefficient)."""
    i = 0
    while i < len(p) - 1 and p[i] == 0.0:
        i += 1
    return tuple(float(c) for c in p[i:])


@dataclass(frozen=True)
class Plant:
    """N(s)/D(s)·e^{-s·delay}, proper (deg N <= deg D), D's leading coefficient nonzero."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "num", _trim(self.num))
        object.__setattr__(self, "den", _trim(self.den))

    @property
    def poles(self) -> np.ndarray:
        return np.roots(self.den) if len(self.den) > 1 else np.zeros(0, dtype=complex)

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(self.num) if len(self.num) > 1 else np.zeros(0, dtype=complex)

    @property
    def integrators(self) -> int:
        """Poles at s = 0 (exact zero trailing coefficients of D)."""
        count = 0
        for c in reversed(self.den):
            if c != 0.0:
                break
            count += 1
        return count

    @property
    def static_gain(self) -> float:
        """P(0) (inf with an integrator)."""
        if self.integrators:
            return math.inf
        return float(self.num[-1] / self.den[-1])

    def rational(self, s: np.ndarray | complex) -> np.ndarray:
        """N(s)/D(s)."""
        return np.asarray(np.polyval(self.num, s) / np.polyval(self.den, s))

    def response(self, s: np.ndarray | complex) -> np.ndarray:
        """P(s) = N(s)/D(s)·e^{-s·delay}, the delay exact."""
        return np.asarray(self.rational(s) * np.exp(-np.asarray(s) * self.delay))

    @property
    def time_unit(self) -> float:
        """A natural time scale of the plant: its delay plus the time constants of its
        nonzero poles and zeros (1 for a pure gain)."""
        times = [1.0 / abs(p) for p in (*self.poles, *self.zeros) if abs(p) > 0]
        unit = self.delay + sum(times)
        return unit if unit > 0 else 1.0


@dataclass(frozen=True)
class Controller:
    """kp + ki/s + kd·s/(Tf·s + 1): a P, PI, PD or PID in parallel form (absent terms 0),
    acting on the error; with set-point weights b and c (1: none) the set point reaches it as
    u = kp·(b·r - y) + ki/s·(r - y) + kd·s/(Tf·s + 1)·(c·r - y). The weights leave the
    feedback C(s) (``num``, ``den``, ``response``) alone."""

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    Tf: float = 0.0
    b: float = 1.0
    c: float = 1.0

    @property
    def weighted(self) -> bool:
        return self.b != 1.0 or (self.c != 1.0 and bool(self.kd))

    @property
    def num(self) -> tuple[float, ...]:
        """The numerator over s·(Tf·s + 1) (or over its factors that are present)."""
        lag = (self.Tf, 1.0) if self.kd else (1.0,)
        proportional = np.polymul([self.kp], lag)
        out = np.polymul(proportional, [1.0, 0.0]) if self.ki else proportional
        if self.ki:
            out = np.polyadd(out, np.polymul([self.ki], lag))
        if self.kd:
            out = np.polyadd(out, [self.kd, 0.0, 0.0] if self.ki else [self.kd, 0.0])
        return _trim(tuple(float(c) for c in out))

    @property
    def den(self) -> tuple[float, ...]:
        den = np.array([1.0])
        if self.ki:
            den = np.polymul(den, [1.0, 0.0])
        if self.kd:
            den = np.polymul(den, [self.Tf, 1.0])
        return _trim(tuple(float(c) for c in den))

    def response(self, s: np.ndarray | complex) -> np.ndarray:
        s = np.asarray(s, dtype=complex)
        out = self.kp + 0j * s
        if self.ki:
            out = out + self.ki / s
        if self.kd:
            out = out + self.kd * s / (self.Tf * s + 1.0)
        return np.asarray(out)


@dataclass(frozen=True)
class Rational:
    """Nc(s)/Dc(s), proper (deg Nc <= deg Dc), acting on the error: a lead-lag or a
    fixed-order controller."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "num", _trim(self.num))
        object.__setattr__(self, "den", _trim(self.den))

    def response(self, s: np.ndarray | complex) -> np.ndarray:
        return np.asarray(np.polyval(self.num, s) / np.polyval(self.den, s))


AnyController = Controller | Rational
