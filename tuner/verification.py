"""Shared machinery of the independent verification: every family rebuilds its loop from
its blocks with python-control and checks the optimiser's claims on it with these helpers.

Batched frequency responses of state-space models in a balanced realisation, peaks of a
response on a dense grid refined locally, sampled free motions, step metrics, the checks
that compare a claim with its measurement, and the pieces the optimality check is built
from (poles near the stability-degree line, peaks followed from their frequency or time,
sampled peaks).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import control as ct
import numpy as np
from scipy import ndimage
from scipy.linalg import lapack, matrix_balance
from scipy.optimize import minimize_scalar

from tuner.criteria import lienard_chipart
from tuner.optimality import Piece
from tuner.vocabulary import Check, StepMetrics

__all__ = [
    "CLUSTER_RTOL",
    "GRID_POINTS",
    "M_RTOL",
    "OBJECTIVE_PIECE_RTOL",
    "PIECE_RTOL",
    "SERIES_POINTS",
    "SIMULATION_RTOL",
    "STEP_POINTS",
    "Realisation",
    "degree_check",
    "followed",
    "frequency_grid",
    "frequency_response",
    "frequency_series",
    "local_max",
    "major_peaks",
    "matrices",
    "measured_peak",
    "measured_peaks",
    "peak_check",
    "peak_pieces",
    "peak_samples",
    "pole_pieces",
    "powers_applied",
    "refined_peaks",
    "sample_pieces",
    "sampled",
    "simulated_check",
    "state_scaling",
    "step_metrics",
]

M_RTOL = 1e-3  # measured M against claimed M and M_d (0.1 %)


GRID_POINTS = 4000
NEAR_PEAKS = 1.01  # sampled peaks this close to the largest are refined too
MAX_REFINED = 8  # ... at most this many, the largest


SERIES_POINTS = 400


STEP_POINTS = 4001


Realisation = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # (A, B, C, D)


def matrices(loop: ct.StateSpace) -> Realisation:
    """(A, B, C, D) of a state-space model as float arrays, :func:`balanced`."""
    return balanced(loop.A, loop.B, loop.C, loop.D)


def balanced(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, scale: np.ndarray | None = None
) -> Realisation:
    """(A, B, C, D) as float arrays in a diagonally balanced realisation: a loop assembled
    in seconds mixes entries of 1 (q' = q̇, or the object's phase variables x, x', x'')
    with rates up to 1/unit^3, and unbalanced those sizes, not the dynamics, would decide
    the rounding of its solves and matrix exponentials.

    Balancing fixes the states' sizes up to a common factor; that one makes B and C equally
    large (B of 1e47 beside C of 1e-35 would overflow python-control's exponential of
    [A*dt, B*dt; 0, I]).

    ``scale``: the :func:`state_scaling` of the same loop at nearby gains, applied instead of
    balancing again (a probe point's loop is the tuned one's, perturbed by 1e-3; balancing
    each one was a sixth of the drive's optimality check)."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (A, B, C, D))
    if not len(A):
        return A, B, C, D
    if scale is None:
        scale = state_scaling(A, B, C)
    return A * scale[None, :] / scale[:, None], B / scale[:, None], C * scale[None, :], D


def state_scaling(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The diagonal similarity of :func:`balanced`: x = diag(scale) x_balanced."""
    with np.errstate(invalid="ignore"):  # scipy casts scalings past 2^63 to int, unused
        _, (scale, _) = matrix_balance(np.asarray(A, dtype=float), permute=False, separate=True)
    B, C = B / scale[:, None], C * scale[None, :]
    b, c = float(np.max(np.abs(B))), float(np.max(np.abs(C)))
    common = 2.0 ** round(0.5 * math.log2(b / c)) if b > 0 and c > 0 else 1.0
    return np.asarray(scale * common, dtype=float)


def frequency_response(loop: ct.StateSpace | Realisation, s: np.ndarray) -> np.ndarray:
    """H(s) = C (sI - A)^-1 B + D at every s at once, shape (len(s), outputs, inputs).

    python-control evaluates a state-space system point by point; one batched solve is
    ~50 times faster on a dense grid and gives the same numbers. A search that asks for one
    frequency at a time passes the loop's :func:`matrices` once made (balancing the loop
    again at every frequency was a third of the drive's optimality check).
    """
    A, B, C, D = loop if isinstance(loop, tuple) else matrices(loop)
    s = np.atleast_1d(s)
    if s.size == 1 and len(A):  # a search's one frequency: LAPACK's gesv, as numpy's solve
        # calls it, without numpy's checks and broadcasting (half the time of a 4-state solve)
        _, _, x, info = lapack.zgesv(s[0] * np.eye(len(A)) - A, B)
        if info:
            raise np.linalg.LinAlgError(f"a pole at s = {s[0]}: sI - A is singular")
        return np.asarray(C @ x + D)[None]
    pencil = s[:, None, None] * np.eye(len(A)) - A
    return np.asarray(C @ np.linalg.solve(pencil, B[None]) + D)


def powers_applied(phi: np.ndarray, x0: np.ndarray, n: int) -> np.ndarray:
    """Columns phi^k x0 for k = 0 .. n-1: the samples of a linear system's free motion,
    in about 2*sqrt(n) matrix products rather than n."""
    block = max(1, math.isqrt(n - 1) + 1)
    head = [np.asarray(x0, dtype=float)]
    for _ in range(block - 1):
        head.append(phi @ head[-1])
    columns = [np.column_stack(head)]
    jump = np.linalg.matrix_power(phi, block)
    for _ in range(1, -(-n // block)):  # the blocks after the first, up to n columns
        columns.append(jump @ columns[-1])
    return np.hstack(columns)[:, :n]


def refined_peaks(
    response: Callable[[np.ndarray], np.ndarray], w: np.ndarray, ratio: float = 1.0
) -> list[tuple[float, float]]:
    """The local maxima (|H|, w) of |response| on the grid w that come within ``ratio`` of
    its largest, each refined locally in log w; the largest first.

    Sampled maxima within NEAR_PEAKS of the largest are refined too (the MAX_REFINED
    largest): of two nearly equal peaks (the ripples of a delay loop) the grid may favour
    the lower one. They are ranked by the vertex of the parabola through each one's three
    samples (in log w), not by the sample: of a delay loop's many ripples of nearly equal
    height, the highest sample is the one the grid happens to hit nearest its top."""
    mag = np.abs(response(w))
    padded = np.r_[-np.inf, mag, -np.inf]
    peaks = np.flatnonzero((mag >= padded[:-2]) & (mag >= padded[2:]))
    height = _vertex_heights(np.log(w), mag, peaks)
    keep = height * max(ratio, NEAR_PEAKS) >= height.max()
    peaks, height = peaks[keep], height[keep]
    out = []
    for i in peaks[np.argsort(-height)[:MAX_REFINED]]:
        lo, hi = math.log(w[max(i - 1, 0)]), math.log(w[min(i + 1, len(w) - 1)])
        best, where = float(mag[i]), float(w[i])
        if hi > lo:
            res = minimize_scalar(
                lambda lw: -float(np.abs(response(np.array([math.exp(lw)]))[0])),
                bounds=(lo, hi),
                method="bounded",
                options={"xatol": 1e-12},
            )
            if -float(res.fun) > best:
                best, where = -float(res.fun), math.exp(float(res.x))
        out.append((best, where))
    largest = max(value for value, _ in out)
    return sorted(((v, x) for v, x in out if v * ratio >= largest), reverse=True)


def _vertex_heights(x: np.ndarray, y: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """The top of the parabola through the samples about each local maximum; the sample
    itself at either end of the grid, where the three are not concave, or where they are
    not about evenly spaced (a parabola over a long step and a short one overshoots)."""
    inner = (peaks > 0) & (peaks < len(y) - 1)
    i = peaks[inner]
    x0, x1, x2, y0, y1, y2 = x[i - 1], x[i], x[i + 1], y[i - 1], y[i], y[i + 1]
    left, right = (y1 - y0) / (x1 - x0), (y2 - y1) / (x2 - x1)
    curvature = (right - left) / (x2 - x0)  # the parabola's leading coefficient
    slope = left + curvature * (x1 - x0)  # its slope at the middle sample
    with np.errstate(divide="ignore", invalid="ignore"):
        even = np.maximum(x1 - x0, x2 - x1) <= 2 * np.minimum(x1 - x0, x2 - x1)
        top = np.where(even & (curvature < 0), y1 - slope**2 / (4 * curvature), y1)
    out = np.array(y[peaks], dtype=float)
    out[inner] = top
    return out


def measured_peaks(
    response: Callable[[np.ndarray], np.ndarray], poles: np.ndarray, ratio: float = 1.0
) -> list[tuple[float, float]]:
    """The peaks (|H(jw)|/|H(0)|, w) within ``ratio`` of the largest, the largest (M) first:
    a dense log grid around the poles, then a local refinement of each. The grid holds the
    poles' own frequencies |Im p| too: the resonance of a pair damped by 3e-3 is narrower
    than the grid's step over twelve decades."""
    w = np.union1d(frequency_grid(poles, GRID_POINTS), np.abs(poles.imag[poles.imag > 0]))
    dc = abs(response(np.array([1e-6 * w[0]]))[0])  # 1e-9 of the slowest pole
    return [(value / dc, where) for value, where in refined_peaks(response, w, ratio)]


def measured_peak(
    response: Callable[[np.ndarray], np.ndarray], poles: np.ndarray
) -> tuple[float, float]:
    """(M, its frequency) of :func:`measured_peaks`."""
    return measured_peaks(response, poles)[0]


def frequency_grid(poles: np.ndarray, points: int) -> np.ndarray:
    """Log-spaced frequencies from 1e-3 of the slowest pole to 100 times the fastest."""
    scale = np.abs(poles[np.abs(poles) > 0]) if np.any(np.abs(poles) > 0) else np.array([1.0])
    return np.logspace(math.log10(scale.min()) - 3, math.log10(scale.max()) + 2, points)


def frequency_series(
    response: Callable[[np.ndarray], np.ndarray], poles: np.ndarray
) -> dict[str, list[float]]:
    """|H(jw)|/|H(0)| on SERIES_POINTS frequencies, for the plots."""
    w = frequency_grid(poles, SERIES_POINTS)
    dc = abs(response(np.array([1e-3 * w[0]]))[0])
    return {"w": w.tolist(), "gain": (np.abs(response(w)) / dc).tolist()}


# the fourth root of rounding: eigenvalues scattered no wider than this (relative) around
# their centroid are the members of one numerically multiple pole, not distinct poles
MULTIPLE_SCATTER = 1.2e-4


def degree_check(poles: np.ndarray, claimed: float, eta: float | None, rate: float) -> Check:
    """-max Re(pole) of the block diagram against the claim, to 1e-6 of it (or of a
    thousandth of the system's own rate, 1/its time unit, when the degree is smaller), and
    against eta to the same precision. A multiple pole on the line (where a tuned degree
    often ends) comes out of the eigenvalue solver as a cluster scattered by the m-th root of
    rounding; its centroid is accurate, its members are not, so their scatter is added to
    the tolerance."""
    degree = float(-np.max(poles.real))
    rightmost = poles[np.argmax(poles.real)]
    near = poles[np.abs(poles - rightmost) <= MULTIPLE_SCATTER * 2 * abs(rightmost)]
    scatter = float(np.max(np.abs(near - near.mean()))) if near.size > 1 else 0.0
    if scatter > MULTIPLE_SCATTER * abs(rightmost):
        scatter = 0.0  # distinct poles, each accurate
    tolerance = 1e-6 * max(1e-3 * rate, abs(degree)) + scatter
    return Check(
        name="stability degree",
        passed=bool(abs(degree - claimed) <= tolerance)
        and (eta is None or degree > eta - tolerance),
        claimed=claimed,
        measured=degree,
        tolerance=tolerance / max(1e-3 * rate, abs(degree)),
        detail="-max Re(pole) of the block diagram"
        + (f"; a multiple pole, its eigenvalues scattered by {scatter:.2g}" if scatter else "")
        + ("" if eta is None else f"; required > η = {eta:g} (to the tolerance)"),
    )


def peak_check(
    response: Callable[[np.ndarray], np.ndarray],
    poles: np.ndarray,
    claimed: float,
    M_d: float | None,
    what: str,
    measured: tuple[float, float] | None = None,
) -> tuple[Check, float, float]:
    """The measured M against the claim (and M_d), with the peak and where it is
    (``measured``: (M, w) of :func:`measured_peak` when the caller has it already)."""
    stable = bool(np.max(poles.real) < 0)
    if not stable:
        M, w_M = math.inf, math.nan
    else:
        M, w_M = measured or measured_peak(response, poles)
    check = Check(
        name="oscillation index M",
        passed=stable
        and abs(M - claimed) <= M_RTOL * claimed
        and (M_d is None or M <= M_d * (1 + M_RTOL)),
        claimed=claimed,
        measured=M if math.isfinite(M) else None,
        tolerance=M_RTOL,
        detail=f"peak of {what} on a dense grid, refined locally"
        + ("" if M_d is None else f"; required <= M_d = {M_d:g}"),
    )
    return check, M, w_M


def step_metrics(t: np.ndarray, y: np.ndarray, final: float, band: float) -> StepMetrics:
    """Overshoot over ``final``, the last exit from the band around it, and the peak time."""
    outside = np.nonzero(np.abs(y - final) > band * abs(final))[0]
    if not len(outside):
        settled: float | None = 0.0
    elif outside[-1] == len(t) - 1:
        settled = None  # not settled within the simulated time
    else:
        settled = float(t[outside[-1] + 1])
    i = int(np.argmax(y * np.sign(final)))
    return StepMetrics(
        overshoot_pct=max(0.0, float((y[i] - final) / final) * 100.0),
        settling_time=settled,
        settling_band=band,
        peak_time=float(t[i]),
    )


def sampled(t: np.ndarray, **columns: np.ndarray) -> dict[str, list[float]]:
    idx = np.linspace(0, len(t) - 1, SERIES_POINTS).astype(int)
    return {"t": t[idx].tolist(), **{name: v[idx].tolist() for name, v in columns.items()}}


PIECE_RTOL = 1e-5  # a peak within this (relative) of the limit or of the largest is active


CLUSTER_RTOL = 3e-2  # poles this close (relative) are one cluster: a split multiple pole


def pole_pieces(
    poles_at: Callable[[np.ndarray], np.ndarray],
    poles: np.ndarray,
    eta: float,
    gap: float,
    rate: float,
) -> list[Piece]:
    """The stability degree as smooth pieces: the poles within ``gap`` of the line
    Re = -eta, in clusters (a conjugate pair, and poles closer than CLUSTER_RTOL relative: a
    multiple pole that the solver's tolerance split, by about the square root of it);
    ``rate`` (1/s) is the plant's natural rate.

    A lone real pole or pair gives its real part against -eta. A larger cluster is not
    smooth pole by pole, but the polynomial whose roots are its poles shifted by eta has
    coefficients smooth in the gains, and every root lies left of the line exactly when its
    Liénard–Chipart expressions are positive: each is a piece (active, >= 0). ``poles``
    are those at the gains x, ``poles_at`` gives them at any gains.
    """
    near = [p for p in poles if -p.real - eta <= gap]
    # a pole that close to a near one is in its cluster even if itself farther from the line:
    # the near ones alone would not be a smooth factor of the polynomial
    near += [
        p
        for p in poles
        if -p.real - eta > gap and any(abs(p - q) <= CLUSTER_RTOL * abs(q) for q in near)
    ]
    clusters: list[list[complex]] = []
    for p in near:
        joined = [
            c
            for c in clusters
            if any(
                abs(p - q) <= CLUSTER_RTOL * max(abs(p), abs(q)) or p == q.conjugate() for q in c
            )
        ]
        merged = [p, *[q for c in joined for q in c]]
        clusters = [c for c in clusters if c not in joined] + [merged]
    pieces = []
    for cluster in clusters:
        members = np.array(cluster)

        def nearest(y: np.ndarray, members: np.ndarray = members) -> np.ndarray:
            """The poles at y that the cluster's members have moved to."""
            here = poles_at(y)
            distance = np.min(np.abs(here[:, None] - members[None, :]), axis=1)
            return here[np.argsort(distance)[: len(members)]]

        size = len(cluster)
        pair = size == 2 and abs(cluster[0] - cluster[1].conjugate()) <= 1e-12 * rate
        if size == 1 or (pair and abs(cluster[0].imag) > CLUSTER_RTOL * abs(cluster[0])):

            def degree(y: np.ndarray, nearest: Callable[..., np.ndarray] = nearest) -> float:
                return float(-np.max(nearest(y).real))

            pieces.append(Piece("stability degree", degree, eta, False, rate, gap))
            continue

        def expressions(members: np.ndarray, shift: float) -> list[float]:
            coefficients = np.real(np.poly(members + shift))
            return [float(e) for e in lienard_chipart(list(coefficients))]

        # d(expression)/d(eta), for the shadow price of eta
        h = 1e-6 * rate
        slopes = (
            np.array(expressions(members, eta + h)) - np.array(expressions(members, eta - h))
        ) / (2 * h)

        def expression(y: np.ndarray, k: int, near: Callable[..., np.ndarray]) -> float:
            return expressions(near(y), eta)[k]

        for k, slope in enumerate(slopes):
            pieces.append(
                Piece(
                    "stability degree",
                    functools.partial(expression, k=k, near=nearest),
                    0.0,
                    False,
                    1.0,
                    math.inf,
                    limit_slope=float(slope),
                )
            )
    return pieces


PEAK_SPAN = 0.02  # a peak followed through a perturbation: searched within 2 % of it


def local_max(f: Callable[[float], float], where: float, lo: float, hi: float) -> float:
    """The largest f near ``where`` (within PEAK_SPAN, inside [lo, hi]), by Brent's method on
    log-frequency (or log-time): a peak followed as the gains move."""
    a = math.log(max(where / (1 + PEAK_SPAN), lo))
    b = math.log(min(where * (1 + PEAK_SPAN), hi))
    res = minimize_scalar(
        lambda lw: -f(math.exp(lw)), bounds=(a, b), method="bounded", options={"xatol": 1e-12}
    )
    return max(-float(res.fun), f(where) if lo <= where <= hi else -math.inf)


def peak_pieces(
    name: str,
    peaks: list[tuple[float, float]],
    response_at: Callable[[np.ndarray], Callable[[float], float]],
    limit: float,
    span: tuple[float, float] = (0.0, math.inf),
) -> list[Piece]:
    """A peak constraint as pieces: each peak within PIECE_RTOL of the limit, followed from
    its frequency (or time) within ``span`` as the gains move (its gradient is that at the
    frozen frequency, by Danskin's theorem; its value stays the true peak's).
    ``response_at(x)`` is the function of frequency (or time) at the gains x."""
    gap = PIECE_RTOL * limit

    def follow(x: np.ndarray, where: float) -> float:
        return local_max(response_at(x), where, *span)

    return [
        Piece(name, functools.partial(follow, where=w), limit, True, limit, gap)
        for value, w in peaks
        if abs(value - limit) <= gap
    ]


SIMULATION_RTOL = 1e-2  # simulated ISE against claimed (1 %)


def simulated_check(name: str, claimed: float, measured: float, detail: str) -> Check:
    """A formula's value against its value from the simulation (1 %)."""
    return Check(
        name=name,
        passed=abs(measured - claimed) <= SIMULATION_RTOL * abs(claimed),
        claimed=claimed,
        measured=measured,
        tolerance=SIMULATION_RTOL,
        detail=detail,
    )


OBJECTIVE_PIECE_RTOL = 1e-4  # a largest error within this of the largest is a piece: the


# optimiser samples 20 points a period, this simulation 25
SAMPLE_SPAN = 3  # a peak of a sampled response followed over this many samples either side


def sample_pieces(samples: np.ndarray, rtol: float) -> list[int]:
    """Indices of the local maxima of ``samples`` within rtol of the largest."""
    padded = np.r_[-np.inf, samples, -np.inf]
    peaks = np.flatnonzero((samples >= padded[:-2]) & (samples >= padded[2:]))
    floor = float(samples.max()) * (1 - rtol)
    return [int(i) for i in peaks if samples[i] >= floor]


def major_peaks(samples: np.ndarray, rtol: float, spacing: int) -> list[int]:
    """Indices of the samples within rtol of the largest that are the largest within
    ``spacing`` samples either side: the peaks of a sampled response, not the ripple between
    its sampling instants."""
    neighbourhood = ndimage.maximum_filter1d(samples, 2 * spacing + 1, mode="nearest")
    floor = float(samples.max()) * (1 - rtol)
    return [int(i) for i in np.flatnonzero((samples >= neighbourhood) & (samples >= floor))]


def peak_samples(peaks: list[int], n: int) -> list[np.ndarray]:
    """The samples within SAMPLE_SPAN of the peaks, as runs of consecutive samples (windows
    that overlap are one run): a sampled largest-of as smooth pieces for a solver, one a
    sample (an epigraph over them has no kink where two samples trade places), the largest
    of each run its peak followed."""
    near = np.add.outer(np.asarray(peaks, dtype=int), np.arange(-SAMPLE_SPAN, SAMPLE_SPAN + 1))
    samples = np.unique(near[(near >= 0) & (near < n)])
    return np.split(samples, np.flatnonzero(np.diff(samples) > 1) + 1) if samples.size else []


def followed(samples: np.ndarray, i: int) -> float:
    """The largest sample near i: a sampled peak followed as the gains move."""
    return float(np.max(samples[max(i - SAMPLE_SPAN, 0) : i + SAMPLE_SPAN + 1]))
