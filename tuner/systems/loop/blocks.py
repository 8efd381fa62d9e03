"""The loop rebuilt from its blocks with python-control, for the independent verification:
the plant's rational part and the controller as transfer functions, never the optimiser's
formulas.

- A 2-DOF PID's set point enters through its own block, u = C_r·r - C·y: as
  u = C·e + F·r with F = C_r - C (python-control's algebra of the weighted terms), F's
  states driven by the step of r beside the loop's.
- Time responses: a fixed step h with the delay an exact number m of steps, both blocks'
  python-control realisations sampled by the exact zero-order hold, the delay a buffer of
  samples; h halved until the IAE moves by less than 0.1 %. A short delay (up to BUFFERED
  steps) keeps its samples as states of the sampled closed loop, whose powers give every
  step (so does no delay). Over a longer one, within any m consecutive steps the plant is
  driven by inputs already known (those one delay back), so the steps are taken a block at
  a time: the block's outputs are the sampled free motion plus the Markov parameters'
  convolution with its inputs (a Toeplitz matrix times them, by FFT from FFT_FROM steps).
  The zero-order hold's error is first order in h: Richardson's rule over the steps 2h, h
  and h/2 gives the integrals to about the cube of it. After a simulation cut short, the
  modes of the roots left undecayed, with their residues, continue the error exactly.
  A stiff loop (a PID's filter far below the delay) needs that step only over its first
  delays, where a jump passes the loop and excites the filter: the optimality check's
  simulations coarsen it after them (``Coarse``), where their Richardson value agrees
  with the uniform step's. On the coarse steps the controller is driven by the error
  interpolated linearly over each step and the plant by the controller's output averaged
  over it (``_Ramped``): held, the filter's kick to each jump would make the sampled loop
  unstable on steps far longer than Tf, and its lag would be lost (an error of order Tf
  that Richardson's rule does not remove).
- Frequency responses: the blocks' responses times e^{-jωL} on a dense grid, refined locally
  at the peaks of |S|, |T|, |C·S| and at the crossovers of the margins.
- Roots of χ = D·Dc + N·Nc·e^{-sL} from the blocks' polynomials: claimed roots refined by
  Newton's method, and the roots inside a circle from contour integrals of χ'/χ (smooth in
  the gains even at a multiple root).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.linalg import expm, toeplitz
from scipy.optimize import brentq

from tuner.systems.loop.frequency import Margins, grid, margins_of
from tuner.systems.loop.plant import AnyController, Controller, Plant
from tuner.verification import matrices, powers_applied, refined_peaks

__all__ = [
    "Blocks",
    "Circle",
    "Coarse",
    "Response",
    "blocks",
    "chi_of",
    "circles",
    "coarsened",
    "dense_grid",
    "extrapolated",
    "frequency",
    "gain_margin_at",
    "magnitude",
    "margins",
    "open_loop",
    "peaks",
    "phase_margin_at",
    "refined_roots",
    "roots_in",
    "simulate",
    "simulate_at",
    "tail",
]

REFINE_RTOL = 1e-3  # the step is halved until the IAE moves by less than this
MAX_HALVINGS = 8
FIRST_STEPS = 2000  # the first step: the horizon over this many
BUFFERED = 32  # a delay of at most this many steps simulated with its samples as states
BLOCK_MAX = 4096  # longer ones: steps taken at once (at most one delay's worth)
FFT_FROM = 512  # a block of at least this many steps: its forced outputs by FFT
POINTS_PER_DECADE = 300  # the dense grid's
CONTOUR_POINTS = 64
TAIL_SETTLED = 1e-14  # a response's tail after its simulation: followed until decayed to this
TAIL_POINTS = 20  # ... its sign changes sought this often a time constant of its fastest mode
TAIL_MAX_POINTS = 2**20
# a step coarsened after the head (Coarse): its Richardson value within this of the uniform
# step's (about the uniform step's own error on a stiff loop; as a bias that varies slowly
# with the gains, far below what moves the optimality check: relative gradients to 1e-3, a
# probe's 1e-7 over steps of 1e-3), the head at least this many delays, the step at least
# this many times coarser and, doubled, a delay over this many steps at least
COARSE_RTOL = 1e-5
COARSE_AFTER = 8
COARSE_MIN_RATIO = 8
COARSE_STEPS = 4
COARSE_MIN_STEPS = 2**16  # ... of a uniform simulation at least this long


@dataclass(frozen=True, eq=False)
class Blocks:
    """The plant's rational part and the controller as python-control transfer functions
    (with their polynomials N, D, Nc, Dc), the plant's dead time, and a 2-DOF controller's
    set-point block F = C_r - C (None: the set point enters through the error alone)."""

    plant: ct.TransferFunction
    controller: ct.TransferFunction
    delay: float
    time_unit: float
    N: np.ndarray
    D: np.ndarray
    Nc: np.ndarray
    Dc: np.ndarray
    setpoint: ct.TransferFunction | None = None

    def polynomials(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.N, self.D, self.Nc, self.Dc

    @functools.cached_property
    def realisations(self) -> dict[str, tuple[np.ndarray, ...]]:
        """(A, B, C, D) of each block's python-control state-space realisation, balanced
        (once: every step of the simulations samples them)."""
        out = {"plant": self.plant, "controller": self.controller, "setpoint": self.setpoint}
        return {name: matrices(ct.ss(tf)) for name, tf in out.items() if tf is not None}


def blocks(plant: Plant, controller: AnyController) -> Blocks:
    """The blocks of the loop, from their transfer functions."""
    P = ct.tf(list(plant.num), list(plant.den))
    C = ct.tf(list(controller.num), list(controller.den))
    coefficients = (np.asarray(g, dtype=float) for g in (P.num, P.den, C.num, C.den))
    N, D, Nc, Dc = (g.reshape(-1) for g in coefficients)
    F = None
    if isinstance(controller, Controller) and controller.weighted:
        c = controller
        s = ct.tf("s")
        integral = c.ki / s if c.ki else 0
        derivative = c.kd * s / (c.Tf * s + 1) if c.kd else 0
        C_r = c.kp * c.b + integral + c.c * derivative
        C_y = c.kp + integral + derivative
        F = ct.minreal(ct.tf(C_r - C_y), verbose=False)  # the integral terms cancel
    return Blocks(P, C, plant.delay, plant.time_unit, N, D, Nc, Dc, F)


# --- time responses ----------------------------------------------------------------------


@dataclass(frozen=True)
class Response:
    """A simulated step: time, error, controller output u and plant output y."""

    t: np.ndarray
    e: np.ndarray
    u: np.ndarray
    y: np.ndarray
    step: float
    coarse: Coarse | None = None  # the step coarsened after the head (see Coarse)

    def integrals(self) -> dict[str, float]:
        """IAE, ISE, ITAE (trapezoid, a sign change located within its step) and IE; inf
        or NaN for a diverging response."""
        with np.errstate(over="ignore", invalid="ignore"):
            return self._integrals()

    def _integrals(self) -> dict[str, float]:
        t, e = self.t, self.e
        a, b = e[:-1], e[1:]
        dt = np.diff(t)
        same = a * b >= 0
        # across a sign change |e| is two triangles meeting at the zero of the chord
        cross = np.where(same, 0.0, a / np.where(same, 1.0, a - b))
        iae = np.where(
            same,
            0.5 * (np.abs(a) + np.abs(b)) * dt,
            0.5 * dt * (np.abs(a) * cross + np.abs(b) * (1 - cross)),
        )
        ta, tb = t[:-1], t[1:]
        itae = np.where(same, 0.5 * (ta * np.abs(a) + tb * np.abs(b)) * dt, iae * 0.5 * (ta + tb))
        return {
            "iae": float(np.sum(iae)),
            "ise": float(np.trapezoid(e**2, t)),
            "itae": float(np.sum(itae)),
            "ie": abs(float(np.trapezoid(e, t))),
        }


@dataclass(frozen=True)
class _Sampled:
    """A block sampled with step h by exact zero-order hold: x' = A x + B w, z = C x + D w."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float

    @staticmethod
    def of(block: tuple[np.ndarray, ...], h: float) -> _Sampled:
        """The block's python-control realisation (``Blocks.realisations``) sampled: the
        exponential of [A·h, B·h; 0, 0] (python-control's and SciPy's zero-order hold,
        without their systems built anew for each step)."""
        A, B, C, D = block
        n = len(A)
        augmented = np.zeros((n + 1, n + 1))
        augmented[:n, :n], augmented[:n, n] = A * h, B[:, 0] * h
        E = expm(augmented)
        return _Sampled(E[:n, :n], E[:n, n], C[0], float(D[0, 0]))


_NONE = _Sampled(np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0)


@dataclass(frozen=True)
class _Ramped:
    """A block sampled with step h for an input that is linear over each step, w_k + Δ_k·τ
    (the first-order hold): its state x_(k+1) = A x_k + B w_k + B1 Δ_k, its output at the
    step's start and its output averaged over the step, each a ``_Sampled`` of the input
    w or of Δ. Driven so, a PID's filter lags the error by Tf as the continuous one does,
    on steps far longer than Tf; under a held error it passes on each jump at once."""

    held: _Sampled  # (A, B, C, D): the output at the start, from w
    ramp: _Sampled  # (A, B1, C, 0): ... from Δ
    mean_held: _Sampled  # (A, B, Cm, Dm): the output averaged over the step, from w
    mean_ramp: _Sampled  # (A, B1, Cm, Dm1): ... from Δ

    @staticmethod
    def of(block: tuple[np.ndarray, ...], h: float) -> _Ramped:
        """From the exponential of the block's generator with the input, its slope and the
        output's integral as further states (time in units of h)."""
        A, B, C, D = block
        n = len(A)
        G = np.zeros((n + 3, n + 3))
        G[:n, :n], G[:n, n] = A * h, B[:, 0] * h
        G[n, n + 1] = 1.0  # w' = Δ
        G[n + 2, :n], G[n + 2, n] = C[0] * h, D[0, 0] * h  # the output's integral
        E = expm(G)
        Phi, B0, B1 = E[:n, :n], E[:n, n], E[:n, n + 1]
        Cm, Dm, Dm1 = E[n + 2, :n] / h, float(E[n + 2, n]) / h, float(E[n + 2, n + 1]) / h
        return _Ramped(
            _Sampled(Phi, B0, C[0], float(D[0, 0])),
            _Sampled(Phi, B1, C[0], 0.0),
            _Sampled(Phi, B0, Cm, Dm),
            _Sampled(Phi, B1, Cm, Dm1),
        )


@dataclass(frozen=True)
class _Stepper:
    """``length`` steps of a sampled block at once, its inputs known in advance."""

    free: np.ndarray  # rows C·A^k: the outputs of the state at the start
    # the outputs forced by the inputs, from D, C·B, C·A·B, ...: a short block's lower
    # triangular Toeplitz matrix of them; a long one's (FFT_FROM steps or more) their real
    # FFT over 2·length points, the outputs their convolution with the inputs (the matrix
    # cost O(length) a step, and its memory traffic dominated)
    forced: np.ndarray
    reach: np.ndarray  # columns A^(length-1-k)·B: the state at the end from the inputs
    jump: np.ndarray  # A^length

    @staticmethod
    def of(block: _Sampled, length: int) -> _Stepper:
        n = len(block.A)
        if n:
            free = powers_applied(block.A.T, block.C, length).T
            markov = np.r_[block.D, free[:-1] @ block.B]
            reach = powers_applied(block.A, block.B, length)[:, ::-1]
        else:
            free, reach = np.zeros((length, 0)), np.zeros((0, length))
            markov = np.r_[block.D, np.zeros(length - 1)]
        if length >= FFT_FROM:
            forced = np.fft.rfft(markov, 2 * length)
        else:
            forced = toeplitz(markov, np.zeros(length))
        return _Stepper(free, forced, reach, np.linalg.matrix_power(block.A, length))

    def outputs(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        k = len(w)
        if self.forced.ndim == 2:
            forced = self.forced[:k, :k] @ w
        else:
            size = 2 * (len(self.forced) - 1)
            forced = np.fft.irfft(self.forced * np.fft.rfft(w, size), size)[:k]
        return np.asarray(self.free[:k] @ x + forced)

    def advance(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(self.jump @ x + self.reach @ w)


@dataclass(frozen=True)
class Coarse:
    """A simulation's step coarsened once the fast transients have died out: h over the
    first ``after`` delays, ``ratio``·h from there (a power of 2 that divides the steps of a
    delay). A jump of the set point or of the loop's signals passes the loop once a delay,
    and a PID's filter (a Tf far below the delay) or a fast pole is excited by it, each time
    more weakly: only those first delays need a step that resolves them."""

    ratio: int
    after: int


def simulate_at(
    b: Blocks, load: bool, horizon: float, h: float, coarse: Coarse | None = None
) -> Response:
    """The step at a fixed step h (the delay an exact number of steps), or at h coarsened
    (``coarse``); an unstable loop's response overflows to inf and NaN, quietly."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _simulated_at(b, load, horizon, h, coarse)


def _simulated_at(
    b: Blocks, load: bool, horizon: float, h: float, coarse: Coarse | None
) -> Response:
    m = round(b.delay / h)
    n = math.ceil(horizon / h) + 1
    blocks = b.realisations
    plant, controller = _Sampled.of(blocks["plant"], h), _Sampled.of(blocks["controller"], h)
    r, d = (0.0, 1.0) if load else (1.0, 0.0)
    # the set-point block, driven by r = 1 from t = 0 (none: a block without states or output)
    ff = _Sampled.of(blocks["setpoint"], h) if "setpoint" in blocks and r else _NONE
    t = h * np.arange(n)
    if m == 0:
        e, u = _undelayed(plant, controller, ff, r, d, n)
        return Response(t, e, u, r - e, h)
    head = n if coarse is None else min(n, coarse.after * m)
    if head == n and m <= BUFFERED:
        e, u = _buffered(plant, controller, ff, r, d, m, n)
        return Response(t, e, u, r - e, h)
    (f,), xf = _setpoint_outputs((ff,), np.zeros(len(ff.A)), head)
    v = np.zeros(m + head)  # the plant's input: v[k] at step k, v[m + k] = u_k + d
    x0 = np.zeros(len(plant.A)), np.zeros(len(controller.A))
    e, u, xp, xc = _delayed(plant, controller, f, r, d, v, *x0, ended=head < n)
    if head == n:
        return Response(t, e, u, r - e, h)
    # the rest at the coarse step: its plant inputs over the first delay are the head's
    # controller outputs one delay back, at the coarse step's ends (the zero-order hold)
    assert coarse is not None
    H, mr = coarse.ratio * h, m // coarse.ratio
    start = head * h
    nr = math.ceil((horizon - start) / H) + 1
    plant = _Sampled.of(blocks["plant"], H)
    # the set-point block under r = 1 (constant: its ramp terms are 0), at the steps' starts
    # and averaged over them
    ff_ramped = _Ramped.of(blocks["setpoint"], H) if "setpoint" in blocks and r else None
    ff_rest = (ff_ramped.held, ff_ramped.mean_held) if ff_ramped else (_NONE, _NONE)
    f_rest, _ = _setpoint_outputs(ff_rest, xf, nr)
    v = np.zeros(mr + nr)
    v[:mr] = u[head - m :: coarse.ratio] + d
    e_rest, u_rest = _ramped(
        plant, _Ramped.of(blocks["controller"], H), (f_rest[0], f_rest[1]), r, d, v, (xp, xc)
    )
    e, u = np.r_[e, e_rest], np.r_[u, u_rest]
    return Response(np.r_[t[:head], start + H * np.arange(nr)], e, u, r - e, h, coarse)


def _setpoint_outputs(
    outputs: tuple[_Sampled, ...], x0: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """The set-point block's outputs (a row for each of its sampled output maps, all on the
    same states: at the steps' starts, averaged over them) at n steps from the state x0
    under r = 1 (its state and the constant input as one free motion), and its state
    after them."""
    ff = outputs[0]
    nf = len(ff.A)
    if not nf:
        return np.array([np.full(n, o.D) for o in outputs]), x0
    drive = np.block([[ff.A, ff.B[:, None]], [np.zeros((1, nf)), np.ones((1, 1))]])
    motion = powers_applied(drive, np.r_[x0, 1.0], n + 1)
    rows = np.array([np.r_[o.C, o.D] for o in outputs])
    return rows @ motion[:, :n], motion[:nf, n]


def _delayed(
    plant: _Sampled,
    controller: _Sampled,
    f: np.ndarray,
    r: float,
    d: float,
    v: np.ndarray,
    xp: np.ndarray,
    xc: np.ndarray,
    ended: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(e, u) over len(f) steps of the loop with a delay of m = len(v) - len(f) steps, from
    the blocks' states xp, xc and the plant's inputs over the first delay v[:m] (v is
    filled in: v[m + k] = u_k + d), and (``ended``) the states after them. Within any m consecutive
    steps the plant is driven by inputs already known, so the steps go a block at a time."""
    n = len(f)
    m = len(v) - n
    length = min(m, BLOCK_MAX)
    p_steps, c_steps = _Stepper.of(plant, length), _Stepper.of(controller, length)
    e, u = np.empty(n), np.empty(n)
    for first in range(0, n, length):
        stop = min(first + length, n)
        w = v[first:stop]
        e[first:stop] = r - p_steps.outputs(xp, w)
        u[first:stop] = c_steps.outputs(xc, e[first:stop]) + f[first:stop]
        v[m + first : m + stop] = u[first:stop] + d
        if stop - first < length and ended:  # a last, shorter block
            k = stop - first
            p_steps, c_steps = _Stepper.of(plant, k), _Stepper.of(controller, k)
        if stop < n or ended:
            xp, xc = p_steps.advance(xp, w), c_steps.advance(xc, e[first:stop])
    return e, u, xp, xc


def _ramped(
    plant: _Sampled,
    controller: _Ramped,
    f: tuple[np.ndarray, np.ndarray],
    r: float,
    d: float,
    v: np.ndarray,
    x: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """(e, u) as ``_delayed`` gives them, the controller driven by the error interpolated
    linearly over each step and the plant by the controller's output averaged over it (and
    the set-point block's, ``f``: at the steps' starts and averaged): a block of steps'
    errors come first, from the plant's inputs already known, then the controller's."""
    n = len(f[0])
    m = len(v) - n
    length = min(m, BLOCK_MAX)
    p_steps = _Stepper.of(plant, length)
    held, ramp, mean_held, mean_ramp = (
        _Stepper.of(block, length)
        for block in (controller.held, controller.ramp, controller.mean_held, controller.mean_ramp)
    )
    xp, xc = x
    none = np.zeros(len(xc))
    e, u = np.empty(n), np.empty(n)
    for first in range(0, n, length):
        stop = min(first + length, n)
        w = v[first:stop]
        e[first:stop] = r - p_steps.outputs(xp, w)
        slope = np.zeros(stop - first)  # (the horizon's last step: its end is not needed)
        if stop < n:
            xp = p_steps.advance(xp, w)
            slope[:] = np.diff(np.r_[e[first:stop], r - plant.C @ xp - plant.D * v[stop]])
        else:
            slope[:-1] = np.diff(e[first:stop])
        ek = e[first:stop]
        u[first:stop] = held.outputs(xc, ek) + ramp.outputs(none, slope) + f[0][first:stop]
        mean = mean_held.outputs(xc, ek) + mean_ramp.outputs(none, slope)
        v[m + first : m + stop] = mean + f[1][first:stop] + d
        if stop < n:
            xc = held.advance(xc, ek) + ramp.advance(none, slope)
    return e, u


def _undelayed(
    plant: _Sampled, controller: _Sampled, ff: _Sampled, r: float, d: float, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """(e, u) of the loop without a delay: its sampled closed loop z' = F z + g from rest,
    z_k = z∞ - F^k z∞, z = (x_plant, x_controller, x_setpoint block); a feedthrough in both
    blocks is an algebraic loop, solved."""
    npl, nc, nf = len(plant.A), len(controller.A), len(ff.A)
    denominator = 1.0 + plant.D * controller.D
    # e_k = (r - Cp xp - Dp (Cc xc + Cf xf + Df r + d)) / (1 + Dp Dc) = a·z + a0
    a = np.r_[-plant.C, -plant.D * controller.C, -plant.D * ff.C] / denominator
    a0 = (r - plant.D * (ff.D * r + d)) / denominator
    # u_k = Cc xc + Dc e_k + Cf xf + Df r = c·z + c0
    c = np.r_[np.zeros(npl), controller.C, ff.C] + controller.D * a
    c0 = controller.D * a0 + ff.D * r
    F = np.zeros((npl + nc + nf, npl + nc + nf))
    F[:npl, :npl], F[npl : npl + nc, npl : npl + nc] = plant.A, controller.A
    F[npl + nc :, npl + nc :] = ff.A
    F = F + np.outer(np.r_[plant.B, np.zeros(nc + nf)], c)
    F = F + np.outer(np.r_[np.zeros(npl), controller.B, np.zeros(nf)], a)
    g = np.r_[plant.B * (c0 + d), controller.B * a0, ff.B * r]
    if not len(F):
        return np.full(n, a0), np.full(n, c0)
    z_inf = np.linalg.solve(np.eye(len(F)) - F, g)
    z = z_inf[:, None] - powers_applied(F, z_inf, n)
    return a @ z + a0, c @ z + c0


def _buffered(
    plant: _Sampled, controller: _Sampled, ff: _Sampled, r: float, d: float, m: int, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """(e, u) of the loop with a short delay (m steps): the last m plant inputs as states,
    z = (x_plant, x_controller, x_setpoint block, v_(k-1), ..., v_(k-m), 1),
    z_(k+1) = F z_k, the plant driven by v_(k-m)."""
    npl, nc, nf = len(plant.A), len(controller.A), len(ff.A)
    buffer = npl + nc + nf
    dim = buffer + m + 1
    w = buffer + m - 1  # the slot of v_(k-m)
    a = np.zeros(dim)  # e_k = a·z
    a[:npl], a[w], a[-1] = -plant.C, -plant.D, r
    c = controller.D * a  # u_k = c·z
    c[npl : npl + nc] += controller.C
    c[npl + nc : buffer] += ff.C
    c[-1] += ff.D * r
    F = np.zeros((dim, dim))
    F[:npl, :npl], F[:npl, w] = plant.A, plant.B
    F[npl : npl + nc, npl : npl + nc] = controller.A
    F[npl : npl + nc] += np.outer(controller.B, a)
    F[npl + nc : buffer, npl + nc : buffer] = ff.A
    F[npl + nc : buffer, -1] = ff.B * r
    F[buffer] = c
    F[buffer, -1] += d  # v_k = u_k + d
    for j in range(1, m):
        F[buffer + j, buffer + j - 1] = 1.0
    F[-1, -1] = 1.0
    z0 = np.zeros(dim)
    z0[-1] = 1.0
    z = powers_applied(F, z0, n)
    return a @ z, c @ z


def _first_step(b: Blocks, horizon: float) -> float:
    """horizon/FIRST_STEPS, shortened so that the delay is a whole number of steps."""
    h = horizon / FIRST_STEPS
    if b.delay:
        h = b.delay / max(1, round(b.delay / h))
    return h


def simulate(b: Blocks, load: bool, horizon: float) -> tuple[Response, Response]:
    """The load (or set-point) step, the step halved until the IAE moves by less than
    REFINE_RTOL: (the finest response, the one before it)."""
    h = _first_step(b, horizon)
    previous = simulate_at(b, load, horizon, h)
    finer = previous
    for _ in range(MAX_HALVINGS):
        h /= 2
        previous, finer = finer, simulate_at(b, load, horizon, h)
        old, new = previous.integrals()["iae"], finer.integrals()["iae"]
        if abs(new - old) <= REFINE_RTOL * abs(new):
            break
    return finer, previous


def extrapolated(
    b: Blocks,
    load: bool,
    horizon: float,
    h: float,
    name: str,
    known: tuple[Response, Response] | None = None,
    coarse: Coarse | None = None,
) -> float:
    """An integral from the steps 2h, h and h/2 (each coarsened alike by ``coarse``) by
    Richardson's rule: the zero-order hold's error a·h + b·h² + ... leaves c·h³ (inf where
    the loop diverges). ``known``: the responses at 2h and h already simulated
    (``simulate``'s pair, the finer first)."""
    if known is None:
        known = (
            simulate_at(b, load, horizon, h, coarse),
            simulate_at(b, load, horizon, 2 * h, coarse),
        )
    finer, rough = known
    J = [r.integrals()[name] for r in (rough, finer, simulate_at(b, load, horizon, h / 2, coarse))]
    value = (8.0 * J[2] - 6.0 * J[1] + J[0]) / 3.0
    return value if math.isfinite(value) else math.inf


def coarsened(
    b: Blocks, load: bool, horizon: float, h: float, name: str, uniform: float
) -> Coarse | None:
    """The coarsest step after the head (a power of 2 times h: its double a quarter of a
    delay at most) and the shortest head (COARSE_AFTER delays, doubled up to half the
    horizon) whose Richardson value agrees with the uniform step's (``uniform``, from
    ``extrapolated`` at h) within COARSE_RTOL; None where none does or too little would be
    saved (a short simulation, a step little coarser)."""
    m = round(b.delay / h)
    if m == 0 or horizon / h < COARSE_MIN_STEPS:  # (its tries would cost more than they save)
        return None
    ratio = 1
    while m % (4 * ratio) == 0 and 4 * ratio * h <= b.delay / COARSE_STEPS:
        ratio *= 2  # (2·ratio divides m: the coarse step of 2h is a whole part of a delay too)
    if ratio < COARSE_MIN_RATIO or not math.isfinite(uniform):
        return None
    after = COARSE_AFTER
    while after * b.delay <= horizon / 2:
        coarse = Coarse(ratio, after)
        if abs(extrapolated(b, load, horizon, h, name, coarse=coarse) - uniform) <= (
            COARSE_RTOL * abs(uniform)
        ):
            return coarse
        after *= 2
    return None


def tail(b: Blocks, roots: np.ndarray, load: bool, start: float) -> dict[str, float] | None:
    """The integrals (IAE, ISE, ITAE, IE, as ``Response.integrals``) of the continuous
    loop's error after ``start`` where only the given roots of χ are left undecayed (the
    others decayed before ``start``: the caller's count): e = Re Σ r_j·e^{p_j·t}, r_j the
    residues of E(s) at the roots, integrated in closed form between its sign changes
    (found on TAIL_POINTS samples per time constant of the fastest mode, until the
    slowest has decayed to TAIL_SETTLED, each refined by Brent's method). None where the
    step leaves a steady error (E has a pole at 0), or two roots are too close for their
    residues (a near double root)."""
    N, D, _, Dc = b.polynomials()
    _, slope = chi_of(b)(roots)
    apart = np.abs(roots[:, None] - roots[None, :])
    np.fill_diagonal(apart, np.inf)
    if np.any(apart <= 1e-6 * np.abs(roots)[:, None]) or np.any(slope == 0):
        return None

    def numerator(s: np.ndarray) -> np.ndarray:
        """E(s)·s·χ(s): the error's transform over the step 1/s, times χ."""
        delay = np.exp(-s * b.delay)
        if load:  # E = -P·e^{-sL}/(1 + L) · 1/s
            return -np.polyval(N, s) * np.polyval(Dc, s) * delay
        own = np.polyval(D, s)  # E = (1 - P·F·e^{-sL})/(1 + L) · 1/s
        if b.setpoint is not None:
            F = b.setpoint
            f = np.polyval(np.ravel(F.num), s) / np.polyval(np.ravel(F.den), s)
            own = own - np.polyval(N, s) * f * delay
        return np.polyval(Dc, s) * own

    if numerator(np.zeros(1))[0] != 0:  # (an integrator in Dc or D makes it exactly 0)
        return None
    r = numerator(roots) / (roots * slope)
    p = roots
    span = math.log(1 / TAIL_SETTLED) / float(np.min(-p.real))
    count = math.ceil(span * float(np.max(np.abs(p))) * TAIL_POINTS)
    if count > TAIL_MAX_POINTS:
        return None

    def e(t: float) -> float:
        return float((np.exp(p * t) @ r).real)

    def integral(a: float, z: float) -> float:  # ∫ e dt over [a, z]
        ends = np.exp(p * z) if math.isfinite(z) else 0.0
        return float((r * (ends - np.exp(p * a)) / p).sum().real)

    def moment(a: float, z: float) -> float:  # ∫ t·e dt over [a, z]
        def antiderivative(t: float) -> complex:
            return complex((r * np.exp(p * t) * (t / p - 1 / p**2)).sum())

        return (
            -antiderivative(a) if not math.isfinite(z) else antiderivative(z) - antiderivative(a)
        ).real

    t = start + np.linspace(0.0, span, count + 1)
    samples = (np.exp(np.outer(t, p)) @ r).real
    changes = np.flatnonzero(samples[:-1] * samples[1:] < 0)
    zeros = [brentq(e, t[k], t[k + 1], xtol=1e-15 * t[k + 1]) for k in changes]
    bounds = [start, *zeros, math.inf]
    pairs = list(itertools.pairwise(bounds))
    products = r[:, None] * r[None, :]
    sums = p[:, None] + p[None, :]
    return {
        "iae": sum(abs(integral(a, z)) for a, z in pairs),
        "ise": float((products * -np.exp(sums * start) / sums).sum().real),
        "itae": sum(abs(moment(a, z)) for a, z in pairs),
        "ie": integral(start, math.inf),
    }


# --- frequency responses -----------------------------------------------------------------


def frequency(b: Blocks, w: np.ndarray) -> dict[str, np.ndarray]:
    """L, S, T and C·S at jω from the blocks' responses, the delay exact."""
    s = 1j * np.asarray(w, dtype=float)
    N, D, Nc, Dc = b.polynomials()
    P = np.polyval(N, s) / np.polyval(D, s) * np.exp(-s * b.delay)
    C = np.polyval(Nc, s) / np.polyval(Dc, s)
    L = C * P
    S = 1.0 / (1.0 + L)
    return {"L": L, "S": S, "T": L * S, "CS": C * S}


def dense_grid(b: Blocks) -> np.ndarray:
    """frequency.grid's decades around 1/(the plant's time unit) at POINTS_PER_DECADE (twice
    the optimiser's), no coarser than its samples of the delay's ripple, then ten a decade
    up to 1e6 of it (where |C·S| of a derivative term reaches its value at infinity)."""
    return grid(b.time_unit, POINTS_PER_DECADE, delay=b.delay)


def magnitude(b: Blocks, kind: str) -> Callable[[np.ndarray], np.ndarray]:
    """ω -> |S|, |T|, |C·S| or |T|/|T(0)|."""
    if kind != "Md":
        return lambda w: np.abs(frequency(b, w)[kind])
    dc = abs(complex(frequency(b, np.array([1e-9 / b.time_unit]))["T"][0]))
    return lambda w: np.abs(frequency(b, w)["T"]) / dc


def peaks(b: Blocks, kind: str, ratio: float = 1.0) -> list[tuple[float, float]]:
    """The largest |S|, |T|, |C·S| or |T|/|T(0)| (and those within ``ratio`` of it) with
    their frequencies: a dense grid, refined."""
    return refined_peaks(magnitude(b, kind), dense_grid(b), ratio)


def open_loop(b: Blocks) -> Callable[[np.ndarray], np.ndarray]:
    return lambda w: frequency(b, w)["L"]


def gain_margin_at(b: Blocks, w: float) -> float:
    return -1.0 / complex(frequency(b, np.array([w]))["L"][0]).real


def phase_margin_at(b: Blocks, w: float) -> float:
    """Degrees: on the unit circle |1 + L| = 2 sin(PM/2), whatever the branch of the phase."""
    one_plus = abs(1.0 + complex(frequency(b, np.array([w]))["L"][0]))
    return math.degrees(2.0 * math.asin(min(one_plus / 2.0, 1.0)))


def margins(b: Blocks) -> Margins:
    """The least gain margin and the least phase margin over their crossovers."""
    return margins_of(open_loop(b), dense_grid(b))


# --- roots of the characteristic quasi-polynomial ----------------------------------------


def chi_of(b: Blocks) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """s -> (χ(s), χ'(s)) of χ = D·Dc + N·Nc·e^{-sL}, from the blocks' polynomials."""
    N, D, Nc, Dc = b.polynomials()
    P, Q = np.polymul(D, Dc), np.polymul(N, Nc)
    dP, dQ = np.polyder(P), np.polyder(Q)

    def chi(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        delay = np.exp(-s * b.delay)
        q = np.polyval(Q, s)
        return (
            np.polyval(P, s) + q * delay,
            np.polyval(dP, s) + (np.polyval(dQ, s) - b.delay * q) * delay,
        )

    return chi


def refined_roots(b: Blocks, seeds: tuple[complex, ...]) -> np.ndarray:
    """The claimed roots refined by Newton's method on the blocks' χ."""
    chi = chi_of(b)
    z = np.array(seeds, dtype=complex)
    for _ in range(30):
        value, slope = chi(z)
        step = np.where(slope != 0, value / np.where(slope != 0, slope, 1.0), 0.0)
        z = z - step
        if np.all(np.abs(step) <= 1e-15 * (np.abs(z) + 1.0 / b.time_unit)):
            break
    return z


@dataclass(frozen=True)
class Circle:
    centre: complex
    radius: float


def circles(
    roots: np.ndarray, others: np.ndarray, rate: float, least: float = 1e-3
) -> list[Circle]:
    """Circles around clusters of the roots (each with its conjugate), each clear of the
    other roots, of radius at least ``least``·(|centre| + rate) where they are clear."""
    everything = np.r_[roots, np.conj(roots)]
    groups: list[list[complex]] = []
    for r in everything:
        joined = [g for g in groups if any(abs(r - q) <= 3e-3 * (abs(q) + rate) for q in g)]
        groups = [g for g in groups if g not in joined] + [[r, *[q for g in joined for q in g]]]
    out: list[Circle] = []
    for g in groups:
        members = np.unique(np.array(g))
        centre = complex(np.mean(members))
        spread = float(np.max(np.abs(members - centre)))
        rest = np.array([x for x in np.r_[everything, others] if not np.any(x == members)])
        clear = float(np.min(np.abs(rest - centre))) if len(rest) else math.inf
        radius = min(max(4 * spread, least * (abs(centre) + rate)), 0.5 * clear)
        if not any(abs(c.centre - centre) < 1e-12 * rate for c in out):
            out.append(Circle(centre, radius))
    return out


def roots_in(chi: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], c: Circle) -> np.ndarray:
    """The roots of χ inside a circle, from the power sums (1/2πj)∮(z-c)^p χ'/χ dz by the
    trapezoidal rule and Newton's identities: smooth in χ even at a multiple root."""
    theta = 2 * np.pi * np.arange(CONTOUR_POINTS) / CONTOUR_POINTS
    offset = c.radius * np.exp(1j * theta)
    value, slope = chi(c.centre + offset)
    ratio = slope / value
    count = round(float(np.mean(ratio * offset).real))
    if count <= 0:
        return np.zeros(0, dtype=complex)
    sums = [np.mean(offset**p * ratio * offset) for p in range(1, count + 1)]
    coefficients = [1.0 + 0j]
    for k in range(1, count + 1):  # Newton's identities: k·e_k = Σ (-1)^(i-1) e_(k-i) p_i
        e_k = sum((-1) ** (i - 1) * coefficients[k - i] * sums[i - 1] for i in range(1, k + 1)) / k
        coefficients.append(e_k)
    poly = [(-1) ** k * coefficients[k] for k in range(count + 1)]
    return np.roots(poly) + c.centre
