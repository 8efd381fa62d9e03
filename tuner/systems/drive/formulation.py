"""The drive's NLP for the exchange method: the dimensionless gains in logarithms, stability
with a degree by Liénard–Chipart, M at finite and tracked frequencies, K_E at one frequency
or over a band; the scan of the box that seeds it and the least-M search of the diagnosis.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import OptimizeResult, minimize

from tuner.criteria import (
    lienard_chipart,
    max_real_part,
    peak_gain,
    poly_shift,
)
from tuner.solver import (
    RESOLVE_OPTIONS,
    NlpSpec,
    log_gain2,
    peak_rows,
    rational_log_gain2,
    resonances,
    stability_margins,
)
from tuner.systems.drive.loop import ClosedLoop, Scaled, closed_loop

Kind = str  # "efficiency" | "efficiency_band" | "degree" (largest stability degree)


class DriveFormulation:
    """The drive's NLP in x = (log(tau*alpha), log(1 + beta)[, t], tracked log-frequencies).

    Every stable loop has alpha > 0 and 1 + beta > 0 (all coefficients of D positive), so
    the logarithms lose nothing and keep the NLP equally well scaled near the stability
    boundary, where a slow pole makes tau*alpha or 1 + beta tiny. The methods that are not
    about the NLP (scan, least-M search) work in the plain (tau*alpha, beta) = "ab".

    kind "efficiency": min log K_E(w);  "efficiency_band": min t, log K_E(w_i) <= t;
    "degree": max sigma with D(mu - sigma) Hurwitz (the largest stability degree).
    The efficiency kinds keep every pole left of -eta and |Phi(jw_i)| <= M_d on the M set.
    """

    def __init__(
        self,
        sc: Scaled,
        kind: Kind,
        eta: float,
        M_d: float,
        lo: tuple[float, float],
        hi: tuple[float, float],
        omega: tuple[float, float] = (1.0, 1.0),
        margin: float | None = None,
        max_iter: int | None = None,
    ) -> None:
        self.sc, self.kind = sc, kind
        self.max_iter = max_iter  # IPOPT's iterations per solve, when capped
        self.eta_required = eta * sc.tau
        self.margin = stability_margins(eta * sc.tau)[0] if margin is None else margin
        self.eta = eta * sc.tau + self.margin
        self.M_d = M_d
        self.w_lo, self.w_hi = omega[0] * sc.tau, omega[1] * sc.tau
        self.lo = np.array(lo, dtype=float)
        self.hi = np.array(hi, dtype=float)

    def with_margin(self, margin: float) -> DriveFormulation:
        return self._with(margin, self.max_iter)

    def capped(self, max_iter: int) -> DriveFormulation:
        """The same NLP whose solves give up after ``max_iter`` IPOPT iterations."""
        return self._with(self.margin, max_iter)

    def _with(self, margin: float, max_iter: int | None) -> DriveFormulation:
        return DriveFormulation(
            self.sc,
            self.kind,
            self.eta_required / self.sc.tau,
            self.M_d,
            tuple(self.lo),
            tuple(self.hi),
            (self.w_lo / self.sc.tau, self.w_hi / self.sc.tau),
            margin,
            max_iter,
        )

    @property
    def extra(self) -> bool:
        return self.kind != "efficiency"

    def key(self, sizes: tuple[int, ...]) -> Hashable:
        return ("drive", self.kind, self.sc.pi > 0, sizes, self.max_iter)

    @property
    def n_base(self) -> int:
        """Variables before the tracked peak frequencies: the gains [, t]."""
        return 3 if self.extra else 2

    def build(self, sizes: tuple[int, ...]) -> NlpSpec:
        n_m, n_e, n_t = sizes
        x = ca.SX.sym("x", self.n_base + n_t)
        rho, pi, eta, log_md2, w_obj = (ca.SX.sym(n) for n in ("rho", "pi", "eta", "log_md2", "w"))
        w_m, w_e = ca.SX.sym("w_m", n_m), ca.SX.sym("w_e", n_e)
        p = ca.vertcat(rho, pi, eta, log_md2, w_obj, w_m, w_e)
        loop = closed_loop(1.0, rho, pi if self.sc.pi > 0 else 0.0, ca.exp(x[0]), ca.exp(x[1]) - 1)
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []

        def add(expr: Any, lower: float, upper: float) -> None:
            g.append(expr)
            lbg.append(lower)
            ubg.append(upper)

        shift = x[2] if self.kind == "degree" else eta
        for cond in lienard_chipart(poly_shift(loop.den, shift)):
            if ca.depends_on(cond, x):
                add(cond, 0.0, ca.inf)
        for i in range(n_e):
            log_ke2 = log_gain2(loop.efficiency_num, w_e[i]) - log_gain2(loop.den, w_e[i])
            add(0.5 * log_ke2 - x[2], -ca.inf, 0.0)
        z = [x[self.n_base + j] for j in range(n_t)]
        for row in peak_rows(rational_log_gain2(loop.num, loop.den), log_md2, w_m, z):
            add(*row)
        if self.kind == "efficiency":
            f = 0.5 * (log_gain2(loop.efficiency_num, w_obj) - log_gain2(loop.den, w_obj))
        elif self.kind == "degree":
            f = -x[2]
        else:
            f = x[2]
        options = {} if self.max_iter is None else {"ipopt.max_iter": self.max_iter}
        # the band's re-solves start IPOPT with a small barrier (solver.RESOLVE_OPTIONS): with
        # its default start, a re-solve from beside the optimum, the frequency just added
        # violated, left for another local optimum (a random band drive answered "optimal" at
        # K_E 2.033 where 1.028 exists, every start alike; another 1.0233 where 1.0104 does)
        resolve = RESOLVE_OPTIONS if self.kind == "efficiency_band" else {}
        return NlpSpec(x, p, f, ca.vertcat(*g), np.array(lbg), np.array(ubg), options, resolve)

    def params(self, sets: tuple[list[float], ...]) -> np.ndarray:
        w_m, w_e, _ = sets
        head = [self.sc.rho, self.sc.pi, self.eta, 2.0 * math.log(self.M_d), self.w_lo]
        return np.array(head + list(w_m) + list(w_e), dtype=float)

    def x_bounds(self, n_t: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = list(_to_log(self.lo, TINY)), list(_to_log(self.hi, TINY))
        if self.extra:
            lo, hi = [*lo, -ca.inf], [*hi, ca.inf]
        grid = self.m_grid()
        return (
            np.array(lo + [math.log(grid[0])] * n_t),
            np.array(hi + [math.log(grid[-1])] * n_t),
        )

    def m_grid(self) -> list[float]:
        """Frequencies (units of 1/tau) where a resonance can lie: from well below the
        mechanical pole 1/rho to well above the motor's 1/tau, six a decade."""
        low = math.log10(min(1e-4, 1e-2 / self.sc.rho))
        return [float(w) for w in np.logspace(low, 2.5, round((2.5 - low) * 6) + 1)]

    def stable_point_possible(self) -> bool:
        """The necessary conditions alpha > 0 and 1 + beta > 0 leave room within the bounds."""
        return bool(self.hi[0] > 0 and self.hi[1] > -1)

    @staticmethod
    def ab(x: np.ndarray) -> np.ndarray:
        """(tau*alpha, beta) of an NLP point."""
        return np.array([math.exp(x[0]), math.expm1(x[1])])

    def _loop(self, x: np.ndarray) -> ClosedLoop:
        a, b = self.ab(x)
        return self.sc.loop(float(a), float(b))

    def tracked(self, x: np.ndarray) -> list[float]:
        """The resonances worth tracking at x: local maxima of |Phi| near or above M_d."""
        if self.kind == "degree":
            return []
        grid = self.m_grid()
        loop = self._loop(x)
        return resonances(loop.num, loop.den, self.M_d, (grid[0], grid[-1]))

    def refresh(self, x: np.ndarray) -> np.ndarray:
        return x

    def scan_starts(self, n: int, least_M: bool = False) -> tuple[list[ScanPoint], int]:
        """Start points from a scan of the whole box, best first, in distinct places, with
        their values on the scan, and how many of its points pass its test.

        Each grid point gets its exact stability test (Liénard–Chipart on the shifted
        polynomial) and M and K_E on a coarse frequency grid; the best points that pass
        (or, if none passes, the least violating ones) start the local solves. Cheap in two
        variables, and it finds the thin feasible slivers that fixed starts miss (the least
        violating points are kept even when some pass: a sliver the grid steps over may lie
        next to them). Where points pass, the grid is laid again over the cells around them:
        the first grid, log-spaced over decades, can step over the part of a thin feasible
        band where the optimum lies (one of 80 random drives ended 1.8x worse from the first
        grid's starts alone).
        With ``least_M`` (and for the "degree" kind) the stable points with the least M come
        first.
        """
        if n <= 0:
            return [], 0
        scan = self._scan(WHOLE_SPAN, WHOLE_SPAN, least_M)
        if scan.ok.any():
            passing_at = np.nonzero(scan.ok.reshape(scan.shape))
            zoom_a, zoom_b = (
                _around(i, points) for i, points in zip(passing_at, scan.shape, strict=True)
            )
            if (zoom_a, zoom_b) != (WHOLE_SPAN, WHOLE_SPAN):
                scan = self._scan(zoom_a, zoom_b, least_M)
        passing = int(np.count_nonzero(scan.ok))
        order = np.lexsort((scan.M, scan.key))
        ia, ib = np.divmod(order, scan.shape[1])
        # the best point, then in turn the best one more than SCAN_SPACING steps from all
        # chosen before it
        free = np.ones(order.size, dtype=bool)
        chosen: list[int] = []
        while len(chosen) < n and free.any():
            k = int(np.argmax(free))
            chosen.append(int(order[k]))
            free &= np.abs(ia - ia[k]) + np.abs(ib - ib[k]) > SCAN_SPACING
        points = [
            ScanPoint((float(scan.A[i]), float(scan.B[i])), math.log(scan.key[i])) for i in chosen
        ]
        return points, passing

    def _scan(
        self, span_a: tuple[float, float], span_b: tuple[float, float], least_M: bool
    ) -> _Scan:
        """The scan's values on the grid over the given spans of the first grid's indices:
        the test's key (the objective where a point passes, else inf) and M (inf where
        unstable)."""
        a = _scan_axis(self.lo[0], self.hi[0], span_a)
        b = _scan_axis(self.lo[1], self.hi[1], span_b)
        A, B = (g.ravel() for g in np.meshgrid(a, b, indexing="ij"))
        loop = closed_loop(1.0, self.sc.rho, self.sc.pi, A, B)
        stable = _hurwitz_mask(loop.den, self.eta, A.shape)
        gain_free = self.sc.loop(0.0, 0.0)

        # M and the objective only where the poles pass (often a tenth of the grid): the
        # others rank last whatever their values
        where = np.flatnonzero(stable)
        A_s, B_s = A[where], B[where]

        def squared_gains(poly: list[Any], w: np.ndarray, with_gains: bool) -> np.ndarray:
            """|poly(jw) + beta*jw + alpha|^2 (or |poly(jw)|^2) for every stable grid point,
            in real arithmetic: the gains enter D and the numerator of Phi only as
            beta*s + alpha."""
            value = np.polyval(np.asarray(poly, dtype=float), 1j * w)
            if not with_gains:
                return np.asarray(np.abs(value) ** 2)[None, :]
            re = value.real[None, :] + A_s[:, None]
            im = value.imag[None, :] + B_s[:, None] * w[None, :]
            return np.asarray(re * re + im * im)

        w_m = SCAN_FREQUENCIES
        M = np.full(A.shape, np.inf)
        M[where] = np.sqrt(
            np.max(
                squared_gains(gain_free.num, w_m, True) / squared_gains(gain_free.den, w_m, True),
                axis=1,
            )
        )
        if least_M or self.kind == "degree":
            objective = M
        else:
            w = (
                np.geomspace(self.w_lo, self.w_hi, 16)
                if self.kind == "efficiency_band"
                else np.array([self.w_lo])
            )
            ratio = squared_gains(gain_free.efficiency_num, w, False) / squared_gains(
                gain_free.den, w, True
            )
            objective = np.full(A.shape, np.inf)
            objective[where] = np.sqrt(np.max(ratio, axis=1))
        limit = np.inf if least_M or self.kind == "degree" else self.M_d
        ok = stable & (M <= limit)
        # rank: points that pass first (by objective), then the rest by how far M is over
        return _Scan((len(a), len(b)), A, B, np.where(ok, objective, np.inf), M, ok)

    def rating(self, a: float, b: float) -> float:
        """The exact counterpart of a scan point's value at (tau*alpha, beta): the log
        objective (log M for the "degree" kind) where every pole is left of -eta (with the
        NLP's margin) and M <= M_d, else inf."""
        ev = self.evaluate(self.initial_x(a, b)[:2])
        if not (ev.max_real < -self.eta and ev.M <= self.M_d):
            return math.inf
        return math.log(ev.M) if self.kind == "degree" else ev.objective

    def least_M(
        self, starts: list[tuple[float, float]], enough: float = 0.0
    ) -> tuple[np.ndarray, float]:
        """The least M over the gains with every pole left of -eta, within the bounds, or
        the first point found whose M is below ``enough``.

        M is a max over frequency, so it is not smooth where two peaks trade places: a
        derivative-free local search (Nelder–Mead on the exact M) from the best scan points
        is sturdier here than an NLP. Points that fail the stability test count as +inf.
        """

        def m_of(x: np.ndarray) -> float:
            loop = self.sc.loop(float(x[0]), float(x[1]))
            conditions = lienard_chipart(poly_shift(loop.den, self.eta))
            if min(conditions) <= 0:
                return math.inf
            return peak_gain(loop.num, loop.den)[0]

        def stop_below(intermediate_result: OptimizeResult) -> None:
            if intermediate_result.fun < enough:
                raise StopIteration

        best_x, best_m = np.array(starts[0]), math.inf
        for a, b in starts:
            if best_m < enough:
                break
            x0 = np.clip([a, b], self.lo, self.hi)
            if not math.isfinite(m_of(x0)):
                continue
            step = 0.2 * np.maximum(np.abs(x0), 1e-6)
            simplex = np.array([x0, x0 + np.array([step[0], 0.0]), x0 + np.array([0.0, step[1]])])
            res = minimize(
                m_of,
                x0,
                method="Nelder-Mead",
                bounds=list(zip(self.lo, self.hi, strict=True)),
                options={
                    "initial_simplex": np.clip(simplex, self.lo, self.hi),
                    "xatol": 1e-10,
                    "fatol": 1e-10,
                    "maxfev": 2000,
                },
                callback=stop_below,
            )
            if float(res.fun) < best_m:
                best_x, best_m = np.asarray(res.x, dtype=float), float(res.fun)
        return best_x, best_m

    def initial_x(self, a: float, b: float) -> np.ndarray:
        """The NLP point of (tau*alpha, beta), with the epigraph variable set to its value."""
        a, b = float(np.clip(a, self.lo[0], self.hi[0])), float(np.clip(b, self.lo[1], self.hi[1]))
        x = np.array([math.log(max(a, TINY)), math.log(max(1.0 + b, TINY))])
        if not self.extra:
            return x
        ev = self.evaluate(np.append(x, 0.0))
        t = ev.objective if self.kind == "efficiency_band" else -ev.max_real
        return np.append(x, t if math.isfinite(t) else 0.0)

    def initial_sets(self, x0: np.ndarray) -> tuple[list[float], ...]:
        """The M grid (so that the exchange only has to refine), the band's ends, and the
        resonances to track at x0."""
        if self.kind == "degree":
            return ([], [], [])
        w_e = [self.w_lo, self.w_hi] if self.kind == "efficiency_band" else []
        return (self.m_grid(), w_e, self.tracked(x0))

    def _peak(self, x: np.ndarray) -> tuple[float, float]:
        loop = self._loop(x)
        return peak_gain(loop.num, loop.den)

    def evaluate(self, x: np.ndarray) -> Evaluation:
        """Exact values at x: log K_E (worst in the band), M and the largest pole real part."""
        loop = self._loop(x)
        ke, _ = peak_gain(loop.efficiency_num, loop.den, self.w_lo, self.w_hi)
        return Evaluation(
            objective=math.log(ke) if ke > 0 else -math.inf,
            M=peak_gain(loop.num, loop.den)[0],
            max_real=max_real_part(np.asarray(loop.den, dtype=float)),
        )

    def worst(self, x: np.ndarray) -> tuple[float | None, ...]:
        if self.kind == "degree":
            return (None, None)
        m, w_m = self._peak(x)
        add_m = w_m if m > self.M_d * (1 + EXCHANGE_TOL) and math.isfinite(w_m) else None
        add_e = None
        if self.kind == "efficiency_band":
            loop = self._loop(x)
            ke, w_ke = peak_gain(loop.efficiency_num, loop.den, self.w_lo, self.w_hi)
            if math.log(ke) > x[2] + EXCHANGE_TOL:
                add_e = w_ke
        return (add_m, add_e)


@dataclass(frozen=True)
class ScanPoint:
    """A start of the local solves: a scan point, or one given (value -inf: solved first)."""

    ab: tuple[float, float]  # (tau*alpha, beta)
    value: float  # the log of the scan's objective where the point passes its test, else inf


TINY = 1e-30  # stands for 0 in the logarithm of tau*alpha or 1 + beta


SCAN_POINTS = 40  # per axis
WHOLE_SPAN = (0.0, SCAN_POINTS - 1.0)  # the first grid's indices, all of them


SCAN_SPACING = 6  # chosen starts lie more than this many grid steps apart (L1)


SCAN_FREQUENCIES = np.logspace(-4, 2.5, 120)  # in units of 1/tau


def _scan_axis(lo: float, hi: float, span: tuple[float, float]) -> np.ndarray:
    """SCAN_POINTS points on [lo, hi], log-spaced in the distance from lo (optima crowd the
    lower edge), over the span of the first grid's indices (WHOLE_SPAN: all)."""
    if hi - lo <= 0:
        return np.array([lo])
    decades = -9.0 + 9.0 * np.linspace(*span, SCAN_POINTS) / (SCAN_POINTS - 1)
    return lo + (hi - lo) * 10.0**decades


def _around(indices: np.ndarray, points: int) -> tuple[float, float]:
    """The span of first-grid indices one cell beyond the given ones on either side (on an
    axis of one point, the whole span: it is that point whatever the span)."""
    if points == 1:
        return WHOLE_SPAN
    return float(max(indices.min() - 1, 0)), float(min(indices.max() + 1, SCAN_POINTS - 1))


@dataclass(frozen=True)
class _Scan:
    """The scan's grid points (flattened) and their values."""

    shape: tuple[int, int]  # points on the tau*alpha and beta axes
    A: np.ndarray  # tau*alpha
    B: np.ndarray  # beta
    key: np.ndarray  # the objective where the point passes the test, else inf
    M: np.ndarray  # the peak on the scan's frequencies, inf where unstable
    ok: np.ndarray  # passes the test


def _to_log(ab: np.ndarray, floor: float) -> np.ndarray:
    """(tau*alpha, beta) -> (log tau*alpha, log(1 + beta)), with values <= 0 at the floor."""
    return np.log(np.maximum([ab[0], 1.0 + ab[1]], floor))


def _hurwitz_mask(den: list[Any], eta: float, shape: tuple[int, ...]) -> np.ndarray:
    """Per grid point: every pole has Re < -eta (the conditions are arrays or constants)."""
    conditions = lienard_chipart(poly_shift(den, eta))
    return np.asarray(
        np.all([np.broadcast_to(np.asarray(c) > 0, shape) for c in conditions], axis=0)
    )


EXCHANGE_TOL = 1e-7  # relative: far below the 0.1 % to which M and K_E are verified


@dataclass(frozen=True)
class Evaluation:
    objective: float  # log K_E (at w, or the worst in the band)
    M: float
    max_real: float  # largest pole real part, in units of 1/tau
