"""The loop's frequency response, the dead time exact: the open loop L = C·P, the sensitivity
S = 1/(1 + L), T = L/(1 + L) and the noise gain C·S; their peaks (a dense grid refined
locally); the margins from the phase and gain crossovers; and the same quantities as generic
expressions of the gains for the NLP.

Frequencies are in units of 1/``unit``, the plant's time unit, wherever a grid is chosen.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from tuner.criteria import eval_jw
from tuner.systems.loop.plant import AnyController, Plant
from tuner.verification import refined_peaks

__all__ = [
    "GRID_DECADES",
    "Margins",
    "closed_loop",
    "crossovers",
    "grid",
    "margins",
    "margins_of",
    "open_loop",
    "peaks",
    "sx_controller",
    "sx_open_loop",
    "sx_rational",
]

GRID_DECADES = (-4.0, 3.0)  # around 1/unit: where the loop's features can lie
POINTS_PER_DECADE = 150
TAIL_END = 6.0
WORTH = 1.05  # phase crossovers located: sampled gain margin within this of the least
RIPPLE_POINTS = 8  # a delay's ripple (period 2π/delay in ω) sampled this often


def grid(unit: float, points_per_decade: int = POINTS_PER_DECADE, delay: float = 0.0) -> np.ndarray:
    """Log-spaced frequencies over GRID_DECADES around 1/unit, and a sparse tail to
    TAIL_END: |C·S| of a derivative term climbs to its value at infinity there. With a
    delay, the dense part is no coarser than RIPPLE_POINTS a period of its ripple: e^{-jωL}
    makes |S|, |T|, |C·S| ripple with period 2π/L, and a log grid coarser than that aliases
    them (|C·S| of e^{-4s}/(1 + s) under a PID peaked at 18.77 between samples that saw
    18.67 at most)."""
    lo, hi = GRID_DECADES
    dense = np.logspace(lo, hi, round((hi - lo) * points_per_decade) + 1) / unit
    tail = np.logspace(hi, TAIL_END, round((TAIL_END - hi) * 10) + 1)[1:] / unit
    if delay > 0:
        step = 2.0 * math.pi / delay / RIPPLE_POINTS
        above = step / (10 ** (1.0 / points_per_decade) - 1.0)  # the log steps exceed it
        if above < dense[-1]:
            linear = np.r_[np.arange(above, dense[-1], step), dense[-1]]
            dense = np.union1d(dense[dense < above], linear)
    return np.asarray(np.r_[dense, tail])


def open_loop(plant: Plant, controller: AnyController, w: np.ndarray) -> np.ndarray:
    """L(jω) = C(jω)·P(jω)."""
    s = 1j * np.asarray(w, dtype=float)
    return np.asarray(controller.response(s) * plant.response(s))


def closed_loop(plant: Plant, controller: AnyController, w: np.ndarray) -> dict[str, np.ndarray]:
    """|S|, |T| and |C·S| at jω."""
    s = 1j * np.asarray(w, dtype=float)
    C = controller.response(s)
    L = C * plant.response(s)
    S = 1.0 / (1.0 + L)
    return {"S": np.abs(S), "T": np.abs(L * S), "CS": np.abs(C * S)}


def peaks(
    plant: Plant, controller: AnyController, name: str, ratio: float = 1.0
) -> list[tuple[float, float]]:
    """The local maxima (value, ω) of |S|, |T| or |C·S| within ``ratio`` of the largest, each
    refined locally; the largest first."""

    def magnitude(w: np.ndarray) -> np.ndarray:
        return closed_loop(plant, controller, w)[name]

    return refined_peaks(magnitude, grid(plant.time_unit, delay=plant.delay), ratio)


@dataclass(frozen=True)
class Margins:
    """The gain margin (1/|L| where the phase crosses -180°; inf when it never does) and the
    phase margin (degrees, 180° + ∠L where |L| = 1; inf without a crossover), with their
    frequencies (the worst crossing of each)."""

    gain: float
    gain_frequency: float
    phase: float
    phase_frequency: float


def crossovers(
    L: Callable[[np.ndarray], np.ndarray], w: np.ndarray
) -> tuple[list[float], list[float]]:
    """The loop's crossovers on the grid w, each located by Brent's method: (the phase
    crossovers, Im L = 0 with Re L < 0, least gain margin first; the gain crossovers,
    |L| = 1, least phase margin first). ``L`` is vectorised over frequencies.

    With a delay the phase crosses -180° again and again as |L| falls off; only the
    crossings whose sampled gain margin is within WORTH of the least are located."""
    values = L(w)

    def at(x: float) -> complex:
        return complex(L(np.array([x]))[0])

    def located(f: Callable[[float], float], intervals: np.ndarray) -> list[float]:
        return [float(brentq(f, w[i], w[i + 1], xtol=1e-14 * w[i + 1])) for i in intervals]

    im = values.imag
    turns = np.flatnonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0) & (values.real[:-1] < 0))
    if len(turns):
        sampled_margin = -1.0 / np.minimum(values.real[turns], values.real[turns + 1])
        turns = turns[sampled_margin <= WORTH * sampled_margin.min()]
    phase = [x for x in located(lambda x: at(x).imag, turns) if at(x).real < 0]
    phase.sort(key=lambda x: at(x).real)  # the most negative Re L first: the least margin
    size = np.abs(values) - 1.0
    unit = np.flatnonzero(np.sign(size[:-1]) * np.sign(size[1:]) < 0)
    gain = located(lambda x: abs(at(x)) - 1.0, unit)
    gain.sort(key=lambda x: abs(1.0 + at(x)))  # the closest to -1 first
    return phase, gain


def margins_of(L: Callable[[np.ndarray], np.ndarray], w: np.ndarray) -> Margins:
    """The least gain and phase margins of the open loop ``L`` (vectorised) on the grid w."""
    phase, gain = crossovers(L, w)
    out = Margins(math.inf, math.nan, math.inf, math.nan)
    if phase:
        out = replace(
            out, gain=-1.0 / complex(L(np.array(phase[:1]))[0]).real, gain_frequency=phase[0]
        )
    if gain:
        # on the unit circle |1 + L| = 2 sin(PM/2), whatever the branch of the phase
        one_plus = abs(1.0 + complex(L(np.array(gain[:1]))[0]))
        margin = math.degrees(2.0 * math.asin(min(one_plus / 2.0, 1.0)))
        out = replace(out, phase=margin, phase_frequency=gain[0])
    return out


def margins(plant: Plant, controller: AnyController) -> Margins:
    """The gain and phase margins of the loop."""
    w = grid(plant.time_unit, delay=plant.delay)
    return margins_of(lambda w: open_loop(plant, controller, w), w)


# --- generic (CasADi) expressions -------------------------------------------------------------


def sx_controller(gains: dict[str, Any], w: Any) -> tuple[Any, Any]:
    """Re and Im of C(jω) = kp + ki/(jω) + kd·jω/(Tf·jω + 1) for the gains present."""
    re: Any = gains.get("kp", 0.0)
    im: Any = 0.0
    if "ki" in gains:
        im = im - gains["ki"] / w
    if "kd" in gains:
        Tf = gains["Tf"]
        denominator = 1.0 + (Tf * w) ** 2
        re = re + gains["kd"] * Tf * w**2 / denominator
        im = im + gains["kd"] * w / denominator
    return re, im


def sx_rational(num: list[Any], den: list[Any], w: Any) -> tuple[Any, Any]:
    """Re and Im of num(jω)/den(jω) (generic)."""
    n_re, n_im = eval_jw(num, w)
    d_re, d_im = eval_jw(den, w)
    d2 = d_re**2 + d_im**2
    return (n_re * d_re + n_im * d_im) / d2, (n_im * d_re - n_re * d_im) / d2


def sx_open_loop(
    num: list[Any], den: list[Any], delay: Any, controller: tuple[Any, Any], w: Any
) -> tuple[Any, Any]:
    """Re and Im of L(jω) = C(jω)·N(jω)/D(jω)·e^{-jω·delay} (generic), C(jω) given by its
    Re and Im."""
    p_re, p_im = sx_rational(num, den, w)
    cos, sin = ca.cos(w * delay), ca.sin(w * delay)
    p_re, p_im = p_re * cos + p_im * sin, p_im * cos - p_re * sin
    c_re, c_im = controller
    return c_re * p_re - c_im * p_im, c_re * p_im + c_im * p_re
