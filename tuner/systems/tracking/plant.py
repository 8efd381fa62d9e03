"""Seed 003: a digital tracking system with pure delay and combined (feed-forward) control.

The continuous part K*R(p)/(p*Q(p)) (R(0) = Q(0) = 1, so K is the velocity gain; the
article's example is Q = (T1*p + 1)(T2*p + 1), R = 1) sits behind a zero-order hold of
period T; the error e_k = v_k - y(kT) reaches it delayed by exactly l periods, and the loop
is driven by the reference through the feed-forward filter, v = (1 + phi(z))*theta_in:

    phi = c1*(1 - z^-1) + c2*(1 - z^-1)^2

with c1 = c2 = 0 (none), c1 = 1/(K*T) (velocity, eq. 4), and c2 = (tau + T + q1 - r1)/(K*T^2)
as well (acceleration, eqs. 25/27); q1, r1 are the coefficients of p in Q and R.

Everything here is exact for the discrete model: the loop W(z) = K*z^-l*N(z)/D(z) from the
matrix exponential of the continuous part, its critical gain from the phase crossings of
W on the unit circle, M on a dense grid of the unit circle refined locally, and the output
between the samples from the same matrix exponential over fractions of a period.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.linalg import expm
from scipy.optimize import brentq

from tuner.criteria import companion
from tuner.systems.tracking.roots import delay_roots

__all__ = [
    "Plant",
    "Response",
    "closed_loop_poles",
    "critical_gain",
    "differences",
    "feedforward",
    "local_peak",
    "loop_output",
    "m_d_from_overshoot",
    "open_loop",
    "open_loop_on_circle",
    "oscillation_index",
    "paper_values",
    "peaks",
    "per_period",
    "periods",
    "reference",
    "reference_samples",
    "sample_times",
    "simulate",
    "unit_circle",
]

SUBSTEPS = 20  # output samples per period between the sampling instants
GRID_PER_ORDER = 64  # unit-circle points per order of the loop (the phase winds l times)


@dataclass(frozen=True)
class Plant:
    """The continuous part R(p)/(p*Q(p)) (coefficients in descending powers, constant terms
    1), the period T and the delay of l periods."""

    R: tuple[float, ...]
    Q: tuple[float, ...]
    T: float
    l: int

    @property
    def tau(self) -> float:
        return self.l * self.T

    @property
    def r1(self) -> float:
        return self.R[-2] if len(self.R) > 1 else 0.0

    @property
    def q1(self) -> float:
        return self.Q[-2] if len(self.Q) > 1 else 0.0

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) of the continuous part per period, R(p)/(p*Q(p))/T (dimensionless),
        in seconds: the controllable canonical form with time in periods (p' = p*T), read
        as x' = (A'/T) x + (B'/T) u, y = C' x.

        Scale-free whatever T: in seconds the canonical form's entries would span T^-n (its
        matrix exponential then loses the slow modes, and scipy's tf2ss drops numerator
        coefficients below 1e-14); in periods they are ratios of the time constants to T.
        The factor T is left out of the output because a numerator from ss2tf,
        poly(A - B C) - poly(A), would lose a small output gain to cancellation.
        """
        R, Q = per_period(self.R, self.T), per_period(self.Q, self.T)
        A, C = companion(R, [*Q, 0.0])  # p*Q(p)
        B = np.zeros(len(C))
        B[-1] = 1.0
        return np.array(A) / self.T, B / self.T, np.array(C)

    @functools.cache  # noqa: B019 - plants are small, immutable and few
    def sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A_d, B_d, C_sub, D_sub): one period of the held input, and the output per period
        (y/T) at the SUBSTEPS fractions j/SUBSTEPS of the period, C_sub x_k + D_sub u_k."""
        A, B, C = self.continuous()
        n = len(B)
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n] = A, B
        C_sub, D_sub = np.empty((SUBSTEPS, n)), np.empty(SUBSTEPS)
        for j in range(SUBSTEPS):
            E = expm(aug * self.T * j / SUBSTEPS)
            C_sub[j], D_sub[j] = C @ E[:n, :n], C @ E[:n, n]
        E = expm(aug * self.T)
        return E[:n, :n], E[:n, n], C_sub, D_sub

    @functools.cache  # noqa: B019
    def fraction_matrix(self) -> np.ndarray:
        """Numerators N_j over D of the output at the fractions j/SUBSTEPS of a period, as
        rows (SUBSTEPS, len(D)) of coefficients of z^0, z^-1, ... (after dividing by z^n)."""
        A_d, B_d, C_sub, D_sub = self.sampled()
        rows = np.zeros((SUBSTEPS, len(B_d) + 1))
        for j in range(SUBSTEPS):
            num, _ = signal.ss2tf(A_d, B_d[:, None], C_sub[j : j + 1], [[D_sub[j]]])
            num = np.asarray(num).ravel()
            rows[j, rows.shape[1] - len(num) :] = num
        return rows * self.T

    @functools.cache  # noqa: B019
    def poles_per_period(self) -> np.ndarray:
        """sT at the poles s of R(p)/(p*Q(p)): 0 and the roots of Q per period (complex)."""
        return np.asarray(np.r_[0.0, np.roots(per_period(self.Q, self.T))], dtype=complex)

    @functools.cache  # noqa: B019
    def expm1_poles(self) -> np.ndarray:
        """e^{sT} - 1 at the poles s of R(p)/(p*Q(p)) (:meth:`poles_per_period`)."""
        return np.asarray(np.expm1(self.poles_per_period()))

    @functools.cache  # noqa: B019
    def pulse_transfer(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, D) in descending powers of z: W_c(z) = N/D for K = 1, without the delay."""
        A_d, B_d, C_sub, _ = self.sampled()
        num, den = signal.ss2tf(A_d, B_d[:, None], C_sub[:1], np.zeros((1, 1)))
        return np.trim_zeros(np.asarray(num).ravel(), "f") * self.T, np.asarray(den).ravel()


def per_period(poly: tuple[float, ...], T: float) -> list[float]:
    """A polynomial in p (descending powers) as one in p' = p*T, time in periods."""
    return [c * T ** -(len(poly) - 1 - i) for i, c in enumerate(poly)]


def feedforward(kind: str, plant: Plant, K: float) -> tuple[float, float]:
    """(c1, c2) of the article's filters."""
    if kind == "none":
        return 0.0, 0.0
    c1 = 1.0 / (K * plant.T)
    if kind == "velocity":
        return c1, 0.0
    if kind == "acceleration":
        return c1, (plant.tau + plant.T + plant.q1 - plant.r1) / (K * plant.T**2)
    raise ValueError(f"unknown feed-forward {kind!r}")


def open_loop(plant: Plant, theta: np.ndarray) -> np.ndarray:
    """W(e^{j theta}) for K = 1, delay included. D (monic) as the product of z - e^{sT} over
    the continuous part's poles s, each factor expm1(j theta) - expm1(sT): near z = 1, where
    slow poles crowd, D's coefficients sum to D(z) with a relative rounding of ~eps/|D(z)|
    (4e-5 of |Phi^k| at a stiff loop's resonance, T1 = 1e6 T, theta ~ 6e-7)."""
    N, _ = plant.pulse_transfer()
    z = np.exp(1j * theta)
    D = np.prod(np.expm1(1j * theta)[..., None] - plant.expm1_poles(), axis=-1)
    return np.asarray(np.polyval(N, z) / D * z ** (-plant.l))


def unit_circle(plant: Plant) -> np.ndarray:
    """theta in (0, pi]: GRID_PER_ORDER points per order of the loop."""
    order = plant.l + len(plant.Q) + 1
    return np.linspace(1e-9, math.pi, GRID_PER_ORDER * order + 1)


def critical_gain(plant: Plant) -> tuple[float, float]:
    """(K_cr, omega_cr): the smallest K that puts a closed-loop pole on the unit circle, where
    K*W(e^{j omega T}) = -1 (W real and negative), and that frequency ((inf, nan) if none)."""
    theta = unit_circle(plant)
    W = open_loop(plant, theta)
    candidates = []
    if W[-1].real < 0:  # at theta = pi, W is real: the last candidate, z = -1
        candidates.append((-1.0 / float(W[-1].real), math.pi / plant.T))
    for i in np.flatnonzero(np.sign(W.imag[:-1]) * np.sign(W.imag[1:]) < 0):

        def im(t: float) -> float:
            return float(open_loop(plant, np.array([t]))[0].imag)

        t = brentq(im, theta[i], theta[i + 1], xtol=1e-15)
        w = open_loop(plant, np.array([t]))[0]
        if w.real < 0:
            candidates.append((-1.0 / w.real, t / plant.T))
    return min(candidates) if candidates else (math.inf, math.nan)


@functools.lru_cache(maxsize=64)  # a K's reports, stability test and filter moves share them
def closed_loop_poles(plant: Plant, K: float) -> np.ndarray:
    """Roots of z^l*D(z) + K*N(z) (read-only: they are shared)."""
    N, D = plant.pulse_transfer()
    poles = delay_roots(D, N, plant.l, K)
    poles.setflags(write=False)
    return poles


@functools.lru_cache(maxsize=16)  # ~1 MB a plant at l = 1000: a few, not every plant seen
def open_loop_on_circle(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """The unit-circle grid and W(e^{j theta}) on it: the same for every K and filter."""
    theta = unit_circle(plant)
    return theta, open_loop(plant, theta)


def _combined(K: float, c: tuple[float, float], theta: np.ndarray, W1: np.ndarray) -> np.ndarray:
    """Phi^k = (1 + phi)*Phi on e^{j theta}, from the open loop W1 there for K = 1."""
    W = K * W1
    d = 1.0 - np.exp(-1j * theta)
    return np.asarray((1.0 + c[0] * d + c[1] * d**2) * W / (1.0 + W))


ZOOM_POINTS = 33  # per zoom of the peak search; each zoom narrows the bracket 16-fold
ZOOMS = 6  # 16^6 ~ 1.7e7: from the grid's step ~1e-3 to ~1e-10 rad
# A local maximum of the grid more than 5 % below its best could only overtake it if the grid
# missed 5 % of a peak: a pole within ~1e-3 of the unit circle, where M is in the hundreds.
PEAK_RIVALS = 1.05
# A peak narrower than this many grid steps (its half-width, from the curvature of its three
# samples) can hide more than ~5e-4 of its height between them, more than a delay loop's
# ripples differ by: a lightly damped pole near z = 1 (at l = 300, T = 1 a resonance 7 steps
# wide, its samples 1e-3 below its top, lay among dozens of ripples within 1e-4 of theirs).
# A closed-loop pole whose resonance (half-width -ln|z|) is that narrow gets a zoom of its
# own: its samples may all lie far outside it (at l = 1, K -> K_cr one 5e-13 wide, 1.2e5 high
# where a filter zero nearly cancelled the pole, between samples ~1).
NARROW_STEPS = 16
FOLLOWED_STEPS = 8


def oscillation_index(plant: Plant, K: float, c: tuple[float, float]) -> tuple[float, float]:
    """(M, omega_M): the peak of |Phi^k| on the unit circle (|Phi^k(1)| = 1), the largest of
    :func:`peaks`."""
    best, where = peaks(plant, K, c)[0]
    return best, where / plant.T


def peaks(plant: Plant, K: float, c: tuple[float, float]) -> list[tuple[float, float]]:
    """(|Phi^k|, theta) at the peaks of a dense grid, the largest first: |Phi^k(1)|, each
    of the grid's local maxima within PEAK_RIVALS of its best, zoomed in on (a whole
    sub-grid at a time) — the three highest samples, and every narrow one — and the
    resonance of each closed-loop pole narrower than NARROW_STEPS steps, zoomed in on about
    its angle (3 half-widths either side)."""
    theta, W1 = open_loop_on_circle(plant)
    mag = np.abs(_combined(K, c, theta, W1))
    rivals = _rivals(mag)
    spans = [(theta[max(i - 1, 0)], theta[min(i + 1, len(theta) - 1)]) for i in rivals]
    zoomed = _zoomed(plant, K, c, spans + _resonances(plant, K))
    for k, i in enumerate(rivals):  # a rival's zoom never reports below its own sample
        zoomed[k] = max((float(mag[i]), float(theta[i])), zoomed[k])
    return sorted([(float(mag[0]), float(theta[0])), *zoomed], reverse=True)


def _resonances(plant: Plant, K: float) -> list[tuple[float, float]]:
    """The spans of 3 half-widths about the angle of each closed-loop pole whose resonance
    (half-width -ln|z|) is narrower than NARROW_STEPS grid steps."""
    grid = unit_circle(plant)
    z = closed_loop_poles(plant, K)
    z = z[(np.abs(z) > 0) & (z.imag >= 0)]
    width, angle = -np.log(np.abs(z)), np.angle(z)
    narrow = (width > 0) & (width < NARROW_STEPS * (grid[1] - grid[0]))
    return [
        (max(a - 3.0 * w, grid[0]), min(a + 3.0 * w, grid[-1]))
        for w, a in zip(width[narrow], angle[narrow], strict=True)
    ]


def local_peak(plant: Plant, K: float, c: tuple[float, float], theta: float) -> float:
    """The largest |Phi^k| within FOLLOWED_STEPS steps of the grid of theta: a peak followed
    as the gains move (a delay loop's next ripple is ~2*GRID_PER_ORDER steps away), and
    there the narrow resonances of the closed-loop poles (a zoom about theta alone would
    pass over them)."""
    grid = unit_circle(plant)
    half = FOLLOWED_STEPS * (grid[1] - grid[0])
    lo, hi = max(theta - half, grid[0]), min(theta + half, grid[-1])
    spans = [(lo, hi)] + [(a, b) for a, b in _resonances(plant, K) if a <= hi and b >= lo]
    return max(best for best, _ in _zoomed(plant, K, c, spans))


def _zoomed(
    plant: Plant, K: float, c: tuple[float, float], spans: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    """(|Phi^k|, theta) at the largest of ZOOMS sub-grids of each span (lo, hi), each about
    the last one's best: the spans side by side, one evaluation of the loop per zoom."""
    if not spans:
        return []
    lo, hi = (np.array(ends, dtype=float) for ends in zip(*spans, strict=True))
    best, where = np.full(len(spans), -math.inf), lo.copy()
    rows, steps = np.arange(len(spans)), np.arange(ZOOM_POINTS)
    for _ in range(ZOOMS):
        # (spans, ZOOM_POINTS): numpy's linspace, sample for sample, without its checks
        sub = steps * ((hi - lo) / (ZOOM_POINTS - 1))[:, None] + lo[:, None]
        sub[:, -1] = hi
        sub_mag = np.abs(_combined(K, c, sub, open_loop(plant, sub)))
        j = np.argmax(sub_mag, axis=-1)
        top, at = sub_mag[rows, j], sub[rows, j]
        higher = top > best
        best[higher], where[higher] = top[higher], at[higher]
        lo, hi = sub[rows, np.maximum(j - 1, 0)], sub[rows, np.minimum(j + 1, ZOOM_POINTS - 1)]
    return [(float(b), float(w)) for b, w in zip(best, where, strict=True)]


def _rivals(mag: np.ndarray) -> np.ndarray:
    """The uniform grid's local maxima to zoom in on: within PEAK_RIVALS of the best, the
    three highest samples and every one narrower than NARROW_STEPS steps (half-width
    sqrt(-m/m'') in steps, m'' the second difference of its samples)."""
    padded = np.r_[-np.inf, mag, -np.inf]
    peaks = np.flatnonzero((mag >= padded[:-2]) & (mag >= padded[2:]))
    peaks = peaks[mag[peaks] >= mag.max() / PEAK_RIVALS]
    inner = peaks[(peaks > 0) & (peaks < len(mag) - 1)]
    bend = 2.0 * mag[inner] - mag[inner - 1] - mag[inner + 1]  # -m'' in steps^-2
    narrow = inner[bend * NARROW_STEPS**2 > mag[inner]]
    return np.union1d(peaks[np.argsort(mag[peaks])[-3:]], narrow)


def reference(kind: str, size: float, t: np.ndarray) -> np.ndarray:
    """Step of height ``size``, ramp of rate ``size``, parabola of acceleration ``size``."""
    if kind == "step":
        return np.full_like(t, size)
    if kind == "ramp":
        return size * t
    if kind == "parabola":
        return 0.5 * size * t**2
    raise ValueError(f"unknown reference {kind!r}")


@dataclass(frozen=True)
class Response:
    t: np.ndarray  # SUBSTEPS points a period
    reference: np.ndarray
    output: np.ndarray

    @property
    def error(self) -> np.ndarray:
        return np.asarray(self.reference - self.output)


def periods(plant: Plant, horizon: float) -> int:
    """The periods that cover the horizon: horizon/T rounded up, except that a ratio that is
    an integer to rounding is that integer (2e25 s / 1e20 s gives 200000.00000000003)."""
    return math.ceil(horizon / plant.T * (1 - 1e-12))


def sample_times(plant: Plant, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """(sampling instants kT, the fine grid of SUBSTEPS points a period) over the horizon."""
    samples = periods(plant, horizon)
    k = np.arange(samples)
    fine = plant.T * (k[:, None] + np.arange(SUBSTEPS)[None, :] / SUBSTEPS)
    return plant.T * k, fine.ravel()


BLOCKS_FROM = 150  # delays from which a block at a time is faster (measured: from ~120)


def loop_output(plant: Plant, K: float, v: np.ndarray) -> np.ndarray:
    """The output on the fine grid for the loop input v_k from rest (v of shape (n,), or
    (m, n) for m inputs at once: an output per row).

    The held input is u = K*D/(z^l*D + K*N) v (the error v_k - y(kT) delayed l periods),
    and the output at the fraction j/SUBSTEPS of each period is H_j(z) u, H_j from the
    exact state transition over that fraction. The H_j share D, so everything follows from
    w = u/D = K*z^-l/(z^l*D + K*N) v: then each numerator is a short moving sum.
    """
    w = _loop_state(plant, K, v)
    nums = plant.fraction_matrix()
    past = np.lib.stride_tricks.sliding_window_view(
        np.concatenate([np.zeros((*w.shape[:-1], nums.shape[1] - 1)), w], axis=-1),
        nums.shape[1],
        axis=-1,
    )
    # window k: w_k, w_(k-1), ...
    return np.asarray(past[..., ::-1] @ nums.T).reshape(*w.shape[:-1], -1)


def _loop_state(plant: Plant, K: float, v: np.ndarray) -> np.ndarray:
    """w of D w = K*z^-l (v - N w), N w being the sampled output.

    One recursion of order l + len(D) - 1 costs l operations a sample; past BLOCKS_FROM the
    sparsity pays: the output delayed l periods is known a whole block of l + 1 samples
    ahead (N has no z^0 term), so each block is a short recursion in D alone.
    """
    N, D = plant.pulse_transfer()
    l, n = plant.l, v.shape[-1]
    if l < BLOCKS_FROM:
        closed = np.polyadd(np.r_[D, np.zeros(l)], K * N)
        return np.asarray(signal.lfilter(np.r_[np.zeros(l), K], closed, v, axis=-1))
    if v.ndim > 1:
        return np.stack([_loop_state(plant, K, row) for row in v])
    order = len(D) - 1
    N_pad = np.r_[np.zeros(len(D) - len(N)), N]  # N_pad[i] multiplies z^-i; N_pad[0] = 0
    w = np.zeros(n + order)  # w[order + k] is w_k: zeros before the start
    state = np.zeros(order)
    for start in range(0, n, l + 1):
        stop = min(start + l + 1, n)
        first = max(start - l, 0)  # the delayed samples of the block, from rest before 0
        rhs = np.zeros(stop - start)
        if stop - l > first:
            past = w[first : stop - l + order]  # w_(first - order) ... w_(stop - l - 1)
            y = np.convolve(past, N_pad, mode="valid")  # y_first ... y_(stop - l - 1)
            rhs[first - (start - l) :] = K * (v[first : stop - l] - y)
        w[order + start : order + stop], state = signal.lfilter([1.0], D, rhs, zi=state)
    return w[order:]


def differences(r_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 - z^-1) r and (1 - z^-1)^2 r, from rest."""
    d1 = signal.lfilter([1.0, -1.0], [1.0], r_k)
    return d1, signal.lfilter([1.0, -1.0], [1.0], d1)


# the same references for every K of a search (its objective's and the step); up to 64 MB
# each at the longest horizon, so only the last two
@functools.lru_cache(maxsize=2)
def reference_samples(
    plant: Plant, kind: str, size: float, horizon: float
) -> tuple[np.ndarray, ...]:
    """(t, r(t)) on the fine grid, and r_k with its differences at the samples (read-only)."""
    t_k, t = sample_times(plant, horizon)
    r_k = reference(kind, size, t_k)
    arrays = (t, reference(kind, size, t), r_k, *differences(r_k))
    for a in arrays:
        a.setflags(write=False)
    return arrays


def simulate(
    plant: Plant, K: float, c: tuple[float, float], kind: str, size: float, horizon: float
) -> Response:
    """The response to a reference through v = (1 + phi) r."""
    t, r, r_k, d1, d2 = reference_samples(plant, kind, size, horizon)
    return Response(t, r, loop_output(plant, K, r_k + c[0] * d1 + c[1] * d2))


def paper_values(plant: Plant, M: float) -> dict[str, float]:
    """The article's approximations for the example form Q = (T1 p + 1)(T2 p + 1): lambda_cr
    and K_cr, and the largest K of eq. 15 for oscillation index M (lambda_c = 1/tau)."""
    T1, T2 = _time_constants(plant)
    lam = math.pi / (2.0 * (plant.tau + T1 + T2 + plant.T / 2.0))
    k_cr = (
        lam
        * math.sqrt(1 + (lam * T1) ** 2)
        * math.sqrt(1 + (lam * T2) ** 2)
        / math.sqrt(1 + (lam * plant.T / 2) ** 2)
    )
    k_max = (1.0 / plant.tau) * (M - 1.0) / M if plant.tau > 0 else math.inf  # no delay: none
    return {"lambda_cr": lam, "K_cr": k_cr, "K_max_eq15": k_max}


def _time_constants(plant: Plant) -> tuple[float, float]:
    """T1, T2 of Q = (T1 p + 1)(T2 p + 1) (a first-order Q: T2 = 0)."""
    roots = np.roots(list(plant.Q)) if len(plant.Q) > 1 else np.array([])
    times = [*sorted((float(-1.0 / r.real) for r in roots), reverse=True), 0.0, 0.0]
    return times[0], times[1]


def m_d_from_overshoot(sigma: float) -> float:
    """Eq. 17: M_d = sqrt(1 + sigma)/(2 - sqrt(1 + sigma))."""
    s = math.sqrt(1.0 + sigma)
    return s / (2.0 - s)
