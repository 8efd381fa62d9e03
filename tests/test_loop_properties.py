"""The general loop over wide random well-posed problems: the strategy (stable first- and
second-order plants with delays L/T from 0.01 to 100, integrating plants, unstable
first-order ones with L well below T, where a stabilising PI/PID exists; PI and PID; the IAE
of a load or a set-point step; Ms from 1.2 to 2.0), and a first-order PI optimum of a load
step that a brute force on an independent simulation (tests/independent.py) does not beat.

Every problem of the strategy should be a verified optimum or an infeasible with a proven
cause; `bench/loop_properties.py` counts the answers. It is not yet a test because it does
not hold yet at the default budget. The stiff loops (a PID's Tf twenty times below a short
delay on an unstable plant, e.g. Tf 0.001 on 3.07·e^{-0.021s}/(s-1), set point, Ms 1.444)
no longer time out before any solve: their objective grids are graded (simulation.grid), and
that request is a verified optimum in about 20 s, beyond the default 10 s. Of the first 40
problems, on a loaded machine: 38 optimal, the other two timeouts or (problem 8, when its
rescue has no time left) failed (issue 17; 36 optimal, 3 failed, 1 timeout before the peaks
among a delay's ripples were found: the README's note). The brute-force test below keeps a
60 s budget: its answer is what it tests, and a loaded machine has taken 7 s over a PI tune
with L = 100.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

import tuner
from tests.independent import fotd_iae, fotd_ms

BUDGET = 60.0  # s (the most a request may ask)
BRUTE_RTOL = 2e-3  # the brute force's grid


@st.composite
def loops(draw: st.DrawFn) -> dict[str, Any]:
    """A request: the plant K·e^{-Ls}/((1 + Ts)(1 + aTs)) (a = 0: first order), K·e^{-Ls}/s
    or K·e^{-Ls}/(Ts - 1) with T = 1, under a PI or a PID (Tf a twentieth of the faster of
    T and L)."""
    kind = draw(st.sampled_from(["first order", "second order", "integrating", "unstable"]))
    K = draw(st.floats(0.2, 5.0))
    if kind == "unstable":
        L = 10 ** draw(st.floats(-2.0, -1.0))  # e^{-0.1s}/(s-1) reaches Ms 1.4 (the batch's)
        den = [1.0, -1.0]
        Ms = draw(st.floats(1.4, 2.0))
    else:
        L = 10 ** draw(st.floats(-2.0, 2.0))
        Ms = draw(st.floats(1.2, 2.0))
        if kind == "integrating":
            den = [1.0, 0.0]
        elif kind == "first order":
            den = [1.0, 1.0]
        else:
            a = draw(st.floats(0.1, 1.0))
            den = [a, 1.0 + a, 1.0]
    form = draw(st.sampled_from(["pi", "pid"]))
    controller: dict[str, Any] = {"form": form}
    if form == "pid":
        controller["Tf"] = 0.05 * min(1.0, L)
    return {
        "system": {
            "type": "loop",
            "plant": {"num": [K], "den": den, "delay": L},
            "controller": controller,
        },
        "objective": {"name": "iae", "input": draw(st.sampled_from(["load", "setpoint"]))},
        "constraints": {"Ms": Ms},
    }


def _brute_force_not_better(request: dict[str, Any], result: tuner.TuneResult) -> None:
    """The least IAE of the independent simulation over a grid of (kp, ki) about the optimum
    (0 to twice each gain), zoomed in about its best point, with Ms (dense grid) within the
    limit: not below the optimum's own IAE in that simulation."""
    plant = request["system"]["plant"]
    K, L, Ms = plant["num"][0], plant["delay"], request["constraints"]["Ms"]
    horizon = 40.0 * (1.0 + L)
    h = L / max(1, round(L / min(L / 8, horizon / 4000)))
    assert result.gains is not None
    kp0, ki0 = result.gains["kp"], result.gains["ki"]
    mine = float(fotd_iae(K, 1.0, L, np.array(kp0), np.array(ki0), h, horizon))
    kp_span, ki_span = (0.0, 2.0 * kp0), (0.0, 2.0 * ki0)
    best = np.inf
    for _ in range(3):
        kp, ki = np.meshgrid(np.linspace(*kp_span, 31), np.linspace(*ki_span, 31))
        iae = fotd_iae(K, 1.0, L, kp, ki, h, horizon)
        ms = fotd_ms(K, 1.0, L, kp, ki)
        iae = np.where(ms <= Ms, iae, np.inf)
        i = np.unravel_index(np.argmin(iae), iae.shape)
        best = min(best, float(iae[i]))
        dp, di = (kp_span[1] - kp_span[0]) / 10, (ki_span[1] - ki_span[0]) / 10
        kp_span = (max(0.0, kp[i] - dp), kp[i] + dp)
        ki_span = (max(0.0, ki[i] - di), ki[i] + di)
    assert mine <= best * (1 + BRUTE_RTOL), (mine, best)


def _tuned(request: dict[str, Any]) -> tuner.TuneResult:
    # a budget that no load of the machine exhausts: the answer is what is tested here (a
    # wall-clock time is never asserted); the default budget's timeouts are bench/'s
    options = {"max_wall_time": BUDGET}
    return tuner.tune(tuner.TuneRequest.model_validate(request | {"options": options}))


def _assert_verified_optimum(request: dict[str, Any], result: tuner.TuneResult) -> None:
    assert result.status == "optimal", (request, result.status, result.message)
    assert result.verification is not None and result.verification.passed, result.verification
    optimality = result.verification.optimality
    assert optimality is not None and optimality.passed, optimality


@settings(max_examples=4, derandomize=True, deadline=None, phases=[Phase.generate])
@given(st.floats(0.2, 5.0), st.floats(-2.0, 2.0), st.floats(1.2, 2.0))
def test_a_first_order_pi_optimum_is_not_beaten_by_a_brute_force(
    K: float, log_L: float, Ms: float
) -> None:
    request = {
        "system": {
            "type": "loop",
            "plant": {"num": [K], "den": [1.0, 1.0], "delay": 10**log_L},
            "controller": {"form": "pi"},
        },
        "objective": {"name": "iae", "input": "load"},
        "constraints": {"Ms": Ms},
    }
    result = _tuned(request)
    _assert_verified_optimum(request, result)
    _brute_force_not_better(request, result)
