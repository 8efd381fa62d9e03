"""Seed 003: the digital tracking system against the article's table, an independent root
computation of K_cr, and random plants."""

from __future__ import annotations

import math
from decimal import Decimal
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal
from scipy.optimize import brentq, minimize

from tests.examples import RAMP_ERROR, TRACKING
from tests.independent import (
    _held,
    _tracking_cascade,
    tracking_open_loop_partial_fractions,
    tracking_phi_partial_fractions,
)
from tuner.models import AnalyzeRequest, TuneRequest
from tuner.systems.tracking import plant as tr
from tuner.systems.tracking import tuning as tracking_tuning
from tuner.systems.tracking.models import MAX_SAMPLES, DigitalTrackingSystem
from tuner.systems.tracking.tuning import default_horizon
from tuner.tuning import analyze, tune

PLANT = tr.Plant((1.0,), tuple(np.polymul([0.1, 1.0], [0.02, 1.0])), 0.02, 30)
REFERENCES = [
    {"type": "step"},
    {"type": "ramp", "rate": 30},
    {"type": "parabola", "acceleration": 30},
]


def agrees(ours: float | None, article: str, time: bool) -> bool:
    """Within 1 % (times: 0.02 s), or half a unit of the article's last printed digit."""
    assert ours is not None
    printed = Decimal(article)
    half_unit = 0.5 * 10.0 ** printed.as_tuple().exponent  # type: ignore[operator]
    tolerance = max(0.02 if time else 0.01 * abs(float(printed)), half_unit)
    return abs(ours - float(printed)) <= tolerance


def responses(feedforward: str, K: float) -> dict[str, Any]:
    request = AnalyzeRequest.model_validate(
        {
            "system": TRACKING | {"feedforward": feedforward},
            "gains": {"K": K},
            "references": REFERENCES,
            "tolerance": 0.5,
            "options": {"series": False, "verify": False},
        }
    )
    result = analyze(request)
    assert result.tracking is not None
    return {r.reference.type: r for r in result.tracking.responses}


# (feedforward, K, reference, metric, the article's value); the two velocity-compensation
# "below 0.5° after" times are left out (README: the article quotes them inconsistently)
TABLE = [
    ("velocity", 0.2895, "step", "overshoot_pct", "21"),
    ("velocity", 0.2895, "step", "settling_time", "5.8"),
    ("velocity", 0.2895, "ramp", "max_error", "21.805"),
    ("velocity", 0.6, "step", "overshoot_pct", "42.6"),
    ("velocity", 0.6, "step", "settling_time", "3.7"),
    ("velocity", 0.6, "ramp", "max_error", "21.6"),
    ("none", 0.5525, "step", "overshoot_pct", "0"),
    ("none", 0.5525, "step", "settling_time", "3.4"),
    ("none", 0.5525, "ramp", "final_error", "54.3"),
    ("acceleration", 0.5525, "step", "overshoot_pct", "415.9"),
    ("acceleration", 0.5525, "step", "settling_time", "3.43"),
    ("acceleration", 0.5525, "step", "peak_time", "0.665"),
    ("acceleration", 0.05525, "step", "settling_time", "1.21"),
    ("acceleration", 0.5525, "ramp", "max_error", "18.82"),
    ("acceleration", 0.5525, "ramp", "max_error_time", "0.6315"),
    ("acceleration", 0.5525, "ramp", "below_tolerance_after", "4.165"),
    ("acceleration", 0.05525, "ramp", "max_error", "18.82"),
    ("acceleration", 0.05525, "ramp", "below_tolerance_after", "1.006"),
    ("acceleration", 0.5525, "parabola", "max_error", "8.1426"),
    ("acceleration", 0.5525, "parabola", "max_error_time", "0.9924"),
    ("acceleration", 0.5525, "parabola", "below_tolerance_after", "3.82"),
    ("acceleration", 0.05525, "parabola", "max_error", "8.242"),
    ("acceleration", 0.05525, "parabola", "max_error_time", "1.141"),
    ("acceleration", 0.05525, "parabola", "below_tolerance_after", "50"),
]


@pytest.mark.parametrize("row", TABLE, ids=["-".join(str(x) for x in r[:4]) for r in TABLE])
def test_the_articles_table(row: tuple[str, float, str, str, str]) -> None:
    feedforward, K, reference, metric, article = row
    ours = getattr(responses(feedforward, K)[reference], metric)
    assert agrees(ours, article, time=metric.endswith(("time", "after"))), (ours, article)


def test_critical_gain_and_the_articles_approximations() -> None:
    K_cr, w_cr = tr.critical_gain(PLANT)
    assert agrees(K_cr, "2.210", time=False) and agrees(w_cr, "2.172", time=False)
    paper = tr.paper_values(PLANT, 1.21)
    assert agrees(paper["lambda_cr"], "2.1518", time=False)
    assert agrees(paper["K_cr"], "2.2026", time=False)
    assert agrees(paper["K_max_eq15"], "0.2893", time=False)
    assert agrees(tr.m_d_from_overshoot(0.2), "1.21", time=False)
    assert agrees(tr.feedforward("velocity", PLANT, 0.2895)[0], "172.71", time=False)


def independent_radius(T1: float, T2: float, T: float, l: int, K: float) -> float:
    """Largest |root| of z^l*den + K*num, the ZOH sampling done by scipy's cont2discrete."""
    num, den, _ = signal.cont2discrete(([1.0], np.polymul([T1 * T2, T1 + T2, 1.0], [1.0, 0.0])), T)
    char = np.polyadd(np.polymul(den, np.r_[1.0, np.zeros(l)]), K * np.trim_zeros(num.ravel(), "f"))
    return float(np.max(np.abs(np.roots(char))))


@settings(max_examples=8, deadline=None)
@given(
    T1=st.floats(0.01, 1.0),
    T2=st.floats(0.001, 0.1),
    T=st.floats(0.005, 0.1),
    l=st.integers(0, 60),
)
def test_critical_gain_is_where_a_root_leaves_the_unit_circle(
    T1: float, T2: float, T: float, l: int
) -> None:
    plant = tr.Plant((1.0,), tuple(np.polymul([T1, 1.0], [T2, 1.0])), T, l)
    K_cr, _ = tr.critical_gain(plant)
    assert independent_radius(T1, T2, T, l, K_cr * (1 - 1e-6)) < 1.0
    assert independent_radius(T1, T2, T, l, K_cr * (1 + 1e-6)) > 1.0


def tune_example(feedforward: str, reference: dict[str, Any], **constraints: Any) -> Any:
    return tune(
        TuneRequest.model_validate(
            {
                "system": TRACKING | {"feedforward": feedforward},
                "objective": {"name": "tracking_error", "reference": reference, "measure": "max"},
                "constraints": {"sigma_d": 0.2} | constraints,
                # the optimised filter's search (~70 convex problems) may need more than the
                # default budget on a busy machine
                "options": {"series": False, "max_wall_time": 30.0},
            }
        )
    )


def test_the_design_example_ends_where_M_reaches_M_d() -> None:
    r = tune_example("velocity", {"type": "ramp", "rate": 30})
    assert r.status == "optimal", r.message
    K = r.gains["K"]
    M_d = tr.m_d_from_overshoot(0.2)
    c = tr.feedforward("velocity", PLANT, K)
    assert abs(tr.oscillation_index(PLANT, K, c)[0] - M_d) <= 1e-9 * M_d
    # a larger K breaks M <= M_d and the ramp error falls with K: K is the exact boundary
    assert tr.oscillation_index(PLANT, K * 1.001, c)[0] > M_d
    assert r.paper is not None and abs(r.paper.gains["K"] - 0.2904) < 1e-4  # eq. 15 at M_d
    assert r.verification is not None and r.verification.passed


def test_optimised_feedforward_beats_the_articles_filters_on_their_trade_off() -> None:
    parabola = {"type": "parabola", "acceleration": 30}
    best = tune_example("optimised", parabola, overshoot_max=20.0)
    assert best.status == "optimal", best.message
    assert best.verification is not None and best.verification.passed
    step = best.verification.step
    assert step is not None and step.overshoot_pct <= 20.0 + 1e-2
    # under the same limits the article's full compensation has no admissible K at all, and
    # velocity compensation tracks the parabola worse
    assert tune_example("acceleration", parabola, overshoot_max=20.0).status == "infeasible"
    velocity = tune_example("velocity", parabola, overshoot_max=20.0)
    assert velocity.status == "optimal"
    assert best.objective.value < 0.8 * velocity.objective.value


@pytest.mark.parametrize("l", [300])
def test_long_delays_work(l: int) -> None:
    system = TRACKING | {"l": l, "feedforward": "velocity"}
    r = tune(
        TuneRequest.model_validate(
            {
                "system": system,
                "objective": {
                    "name": "tracking_error",
                    "reference": {"type": "ramp", "rate": 1},
                    "measure": "max",
                },
                "constraints": {"M_d": 1.3},
                "options": {"series": False},
            }
        )
    )
    assert r.status == "optimal", r.message
    K = r.gains["K"]
    assert independent_radius(0.1, 0.02, 0.02, l, K) < 1.0
    assert math.isfinite(r.objective.value)


def test_no_delay_has_its_critical_gain_at_z_minus_one() -> None:
    """l = 0 and no lag: W = K*T/(z - 1); the pole -1 + K*T reaches z = -1 at K = 2/T."""
    plant = tr.Plant((1.0,), (1.0,), 0.01, 0)
    K_cr, w_cr = tr.critical_gain(plant)
    assert abs(K_cr - 200.0) < 1e-9 * 200 and abs(w_cr - math.pi / 0.01) < 1e-9
    result = analyze(
        AnalyzeRequest.model_validate(
            {
                "system": {"type": "digital_tracking", "T": 0.01, "l": 0, "T1": 0.0},
                "gains": {"K": 50.0},
            }
        )
    )
    assert result.stable and result.verification is not None and result.verification.passed


def test_a_looser_M_d_never_makes_the_optimised_filter_infeasible() -> None:
    parabola = {"type": "parabola", "acceleration": 30}
    values = []
    for M_d in (1.3, 2.5):
        r = tune(
            TuneRequest.model_validate(
                {
                    "system": TRACKING | {"feedforward": "optimised"},
                    "objective": {
                        "name": "tracking_error",
                        "reference": parabola,
                        "measure": "max",
                    },
                    "constraints": {"M_d": M_d, "overshoot_max": 30.0},
                    "options": {"series": False, "max_wall_time": 30.0},
                }
            )
        )
        assert r.status == "optimal", r.message
        values.append(r.objective.value)
    assert values[1] <= values[0] * (1 + 1e-6)


@pytest.mark.parametrize(
    ("feedforward", "reference", "measure", "M_d"),
    [
        ("velocity", {"type": "ramp", "rate": 30}, "max", 1.21),
        ("none", {"type": "ramp", "rate": 30}, "ise", 1.5),
        ("acceleration", {"type": "parabola", "acceleration": 30}, "max", 4.0),
        ("velocity", {"type": "step"}, "ise", 1.1),
    ],
)
def test_no_K_of_a_dense_scan_beats_the_tuned_one(
    feedforward: str, reference: dict[str, Any], measure: str, M_d: float
) -> None:
    """The scan-and-refine search against every admissible K of a dense geometric grid."""
    plant = tr.Plant(PLANT.R, PLANT.Q, PLANT.T, 10)
    horizon = 30.0
    r = tune(
        TuneRequest.model_validate(
            {
                "system": TRACKING | {"l": plant.l, "feedforward": feedforward},
                "objective": {
                    "name": "tracking_error",
                    "reference": reference,
                    "measure": measure,
                    "horizon": horizon,
                },
                "constraints": {"M_d": M_d},
                "options": {"series": False},
            }
        )
    )
    assert r.status == "optimal", r.message
    kind = reference["type"]
    size = float(reference.get("rate", reference.get("acceleration", 1.0)))
    K_cr, _ = tr.critical_gain(plant)
    best = math.inf
    for K in np.geomspace(1e-4 * K_cr, K_cr * (1 - 1e-6), 1500):
        c = tr.feedforward(feedforward, plant, float(K))
        if tr.oscillation_index(plant, float(K), c)[0] > M_d:
            continue
        response = tr.simulate(plant, float(K), c, kind, size, horizon)
        e = response.error
        value = np.max(np.abs(e)) if measure == "max" else np.trapezoid(e**2, response.t)
        best = min(best, float(value))
    assert math.isfinite(best)
    assert r.objective.value is not None and r.objective.value <= best * (1 + 1e-9)


def test_the_time_budget_ends_the_search_with_status_timeout() -> None:
    r = tune(
        TuneRequest.model_validate(
            {
                "system": TRACKING | {"l": 300, "feedforward": "velocity"},
                "objective": {"name": "tracking_error", "reference": {"type": "ramp"}},
                "options": {"max_wall_time": 0.05, "series": False},
            }
        )
    )
    assert r.status == "timeout" and not r.gains and "0.05 s" in r.message


def test_the_default_horizon_is_at_most_max_samples_periods() -> None:
    """A lag of 9e5 periods would ask for 100·9e5 periods of simulation: capped."""
    system = DigitalTrackingSystem.model_validate(
        {"type": "digital_tracking", "T": 0.001, "l": 2, "T1": 900.0}
    )
    assert default_horizon(system) == MAX_SAMPLES * 0.001
    small = DigitalTrackingSystem.model_validate(TRACKING)
    assert default_horizon(small) == pytest.approx(100 * (30 * 0.02 + 0.02 + 0.12))


@pytest.mark.parametrize("l", [0, 3, 200])
def test_the_block_recursion_equals_the_whole_one(l: int, monkeypatch: pytest.MonkeyPatch) -> None:
    plant = tr.Plant(PLANT.R, PLANT.Q, PLANT.T, l)
    v = 30.0 * PLANT.T * np.arange(4000) + 1.0
    whole = tr.loop_output(plant, 0.1, v)
    monkeypatch.setattr(tr, "BLOCKS_FROM", 0)
    blocks = tr.loop_output(plant, 0.1, v)
    assert np.max(np.abs(blocks - whole)) <= 1e-11 * np.max(np.abs(whole))


@pytest.mark.parametrize("feedforward", ["velocity", "optimised"])
def test_the_evaluator_bounds_every_gain(feedforward: str) -> None:
    """The robust solve and the rescue of a stopped-short tune clip every gain to the
    evaluator's box: c1 and c2 of the optimised filter are in it, free (a KeyError in both
    before, a 500 through the API)."""
    request = TuneRequest.model_validate(
        {
            "system": {**TRACKING, "feedforward": feedforward},
            "objective": RAMP_ERROR,
            "constraints": {"M_d": 1.5},
        }
    )
    assert isinstance(request.system, DigitalTrackingSystem)
    bounds = tracking_tuning.evaluator(request, {"K": 1.0, "c1": 0.0, "c2": 0.0}).bounds
    names = ("K", "c1", "c2") if feedforward == "optimised" else ("K",)
    assert tuple(bounds) == names
    assert all(bounds[n] == (-math.inf, math.inf) for n in names[1:])


def test_an_optimised_filter_that_cannot_meet_M_d_is_infeasible_with_its_cause() -> None:
    """Near K_cr no (c1, c2) brings M down to M_d (a Nelder-Mead over c from five starts
    agrees at the box's ends): "infeasible", naming M_d, not the "M >= inf" it said before
    (the least M of a K without a filter was never measured)."""
    system = {"type": "digital_tracking", "T": 1.0, "l": 7, "T1": 0.177, "T2": 0.0}
    plant = tracking_tuning.plant_of(DigitalTrackingSystem.model_validate(system))
    K_cr = tr.critical_gain(plant)[0]
    box = (0.97 * K_cr, K_cr)
    for K in (box[0], 0.999 * K_cr):

        def M(c: np.ndarray, K: float = K) -> float:
            return tr.oscillation_index(plant, K, (c[0] / K, c[1] / K))[0]

        starts = ([0, 0], [1, 0], [1, 8], [-1, 0], [0, -4])
        least = min(minimize(M, s, method="Nelder-Mead").fun for s in starts)
        assert least > 2.85 * 1.2, (K, least)
    r = tune(
        {
            "system": {**system, "feedforward": "optimised"},
            "objective": RAMP_ERROR,
            "constraints": {"M_d": 2.85},
            "bounds": {"K": list(box)},
            "options": {"series": False, "max_wall_time": 60.0},  # the answer's test, not speed
        }
    )
    assert r.status == "infeasible", r.message
    assert "M <= M_d = 2.85" in r.message and "inf" not in r.message.replace("infeasible", "")


# an integrator K/p at l = 300, T = 1 with K boxed near K_cr: the optimum (K at the box's
# lower end) puts M = M_d both on the ripples at θ = π and on a resonance at θ ≈ 0.0045 seven
# grid steps wide, whose samples lie 1e-3 below its top among dozens of ripples within 1e-4
RESONANT: dict[str, Any] = {
    "system": {"type": "digital_tracking", "T1": 0.0, "T2": 0.0, "T": 1.0, "l": 300}
    | {"feedforward": "optimised"},
    "objective": {"name": "tracking_error", "reference": {"type": "ramp", "rate": 30}}
    | {"measure": "max"},
    "constraints": {"M_d": 3.0},
    "bounds": {"K": [0.0034, 1e6]},
    "options": {"series": False, "max_wall_time": 60},
}


def integrator_M(l: int, K: float, c: tuple[float, float]) -> float:
    """max |Φ^k| written out for K/p behind a hold of period 1 (W = K/(z - 1)·z^-l): a grid of
    256 points per order, and 2e6 points over the loop's band θ < 0.05."""
    theta = np.r_[np.linspace(1e-9, math.pi, 256 * (l + 2) + 1), np.linspace(1e-9, 0.05, 2_000_001)]
    z = np.exp(1j * theta)
    W = K / (z - 1.0) * z ** (-l)
    d = 1.0 - 1.0 / z
    return float(np.max(np.abs((1.0 + c[0] * d + c[1] * d**2) * W / (1.0 + W))))


def test_a_narrow_resonance_among_the_ripples_is_held_at_M_d() -> None:
    r = tune(TuneRequest.model_validate(RESONANT))
    assert r.status == "optimal" and r.verification is not None and r.verification.passed
    K, c = r.gains["K"], (r.gains["c1"], r.gains["c2"])
    assert K == 0.0034
    M = integrator_M(300, K, c)
    assert M <= 3.0 * (1 + 1e-9), M  # the grid alone left the resonance 2.1e-8 above M_d
    assert M >= 3.0 * (1 - 1e-9)


def dense_phi(
    system: dict[str, Any], K: float, c: tuple[float, float], theta: np.ndarray
) -> np.ndarray:
    """|Φ^k(e^{jθ})| written out: the lags' cascade sampled with its hold (tests/independent)."""
    A, B = _tracking_cascade(system["T1"], system["T2"], system["T"])
    Ad, Bd = _held(A, B, 1.0)
    n = len(B)
    z = np.exp(1j * theta)
    G = np.array([np.linalg.solve(zk * np.eye(n) - Ad, Bd)[-1] for zk in z]) * z ** (-system["l"])
    d = 1.0 - 1.0 / z
    return np.abs((1.0 + c[0] * d + c[1] * d**2) * K * G / (1.0 + K * G))


def test_the_evaluator_follows_each_peak_of_M_near_its_limit() -> None:
    """At the robust optimum over T1 = 0.08, 0.1, 0.12 s (ramp max error, σ_d = 20 %), the
    T1 = 0.08 loop has M = M_d at two peaks (ωT ≈ 0.248 and 0.378): their largest has a kink
    where they cross, on which the robust solve stalled ("did not converge"). The evaluator
    holds each peak as its own piece, the local maximum of a written-out dense grid, also
    where the gains move."""
    system = TRACKING | {"T1": 0.08, "feedforward": "optimised"}
    request = TuneRequest.model_validate(
        {"system": system, "objective": RAMP_ERROR, "constraints": {"sigma_d": 0.2}}
    )
    gains = {"K": 0.17809743463637656, "c1": 302.08422785741425, "c2": 1440.56290516586}
    evaluate = tracking_tuning.evaluator(request, gains).evaluate
    for moved in (gains, gains | {"c2": gains["c2"] * 1.001}, gains | {"K": gains["K"] * 0.999}):
        pieces = evaluate(moved).pieces
        assert pieces is not None
        followed = [p.value for p in pieces if p.name == "oscillation index M"]
        c = (moved["c1"], moved["c2"])
        dense = [
            float(np.max(dense_phi(system, moved["K"], c, np.linspace(w - 0.05, w + 0.05, 20001))))
            for w in (0.248, 0.378)
        ]
        assert len(followed) >= 2  # (and a third, 0.5 % below M_d)
        for value, expected in zip(sorted(followed)[-2:], sorted(dense), strict=True):
            assert value is not None and abs(value - expected) <= 1e-8 * expected, (value, expected)


def _analysed_M(system: dict[str, Any], gains: dict[str, float]) -> float:
    """The verification's M (and the analysis' own) at the gains."""
    result = analyze(
        AnalyzeRequest.model_validate(
            {"system": system, "gains": gains, "options": {"series": False}}
        )
    )
    assert result.verification is not None and result.verification.M is not None
    assert result.M is not None
    return min(result.M, result.verification.M)


def test_a_resonance_between_the_grid_points_counts_in_M() -> None:
    """The property test's l = 1, T = 1.9e-4 s, T2 = 0.193 s (step ISE, M_d = 2.8649) tuned
    (before) to K -> K_cr with a filter zero beside a pole 5e-13 inside the unit circle:
    |Φ^k| stayed ~1 on every grid point and the zooms of the optimiser and the verification,
    yet at the pole's angle it is ~1.2e5. The pole from np.roots of the written-out
    characteristic polynomial, |Φ^k| there from the hold's partial fractions."""
    system = {"type": "digital_tracking", "T1": 0.0, "T2": 0.19332621160421604}
    system |= {"T": 0.00019278368594029922, "l": 1, "feedforward": "optimised"}
    K, c = 3459.064873745366, (-0.9999975797709248, 1505.0616433401508)
    A, B = _tracking_cascade(system["T1"], system["T2"], system["T"])
    Ad, Bd = _held(A, B, 1.0)
    num, den = signal.ss2tf(Ad, Bd[:, None], np.eye(len(B))[-1:], np.zeros((1, 1)))
    characteristic = np.polyadd(np.polymul(den, [1.0, 0.0]), K * num[0])  # z·den + K·num
    pole = max(np.roots(characteristic), key=lambda z: abs(z))
    assert 1 - 1e-10 < abs(pole) < 1
    theta = abs(float(np.angle(pole))) * (1 + np.linspace(-1e-9, 1e-9, 2001))
    there = float(
        np.max(tracking_phi_partial_fractions(0.0, system["T2"], system["T"], 1, K, c, theta))
    )
    assert there > 1e5
    plant = tracking_tuning.plant_of(DigitalTrackingSystem.model_validate(system))
    # the height of a resonance 5e-13 wide is computable to ~1e-4 in double precision
    assert abs(tr.oscillation_index(plant, K, c)[0] - there) <= 1e-3 * there
    M = _analysed_M(system, {"K": K, "c1": c[0], "c2": c[1]})
    assert abs(M - there) <= 1e-3 * there, (M, there)


def test_M_and_K_cr_of_a_stiff_loop_near_z_1() -> None:
    """test_scale_free's stiff loop (T = 1, T1 = 1e6, T2 = 1e-6, l = 7) at the K tuned for it
    before: its resonance lies at θ ~ 6e-7, where the pulse transfer's coefficients round
    |Φ^k| to ~4e-5 (the optimiser had M = M_d = 1.3 on a rounding spike, python-control's
    loop 1.2999975; the true M is 1.2999499) and K_cr to 1.4e-5. Against the hold's partial
    fractions on a dense grid, and their phase crossing."""
    system = {"type": "digital_tracking", "T": 1.0, "T1": 1e6, "T2": 1e-6, "l": 7}
    K = 5.653138107007437e-07
    c = (1.0 / K, 0.0)  # the velocity filter
    theta = np.r_[np.linspace(1e-9, math.pi, 200_001), np.linspace(1e-8, 3e-6, 300_001)]
    dense = float(np.max(tracking_phi_partial_fractions(1e6, 1e-6, 1.0, 7, K, c, theta)))
    plant = tracking_tuning.plant_of(
        DigitalTrackingSystem.model_validate(system | {"feedforward": "velocity"})
    )
    M = tr.oscillation_index(plant, K, c)[0]
    assert abs(M - dense) <= 1e-8 * dense, (M, dense)
    M = _analysed_M(system | {"feedforward": "velocity"}, {"K": K})
    assert abs(M - dense) <= 1e-8 * dense, (M, dense)

    def imag_W(t: float) -> float:
        return float(tracking_open_loop_partial_fractions(1e6, 1e-6, 1.0, 7, np.array([t]))[0].imag)

    K_cr, w_cr = tr.critical_gain(plant)
    theta_cr = w_cr * plant.T
    crossing = brentq(imag_W, theta_cr * (1 - 1e-3), theta_cr * (1 + 1e-3), xtol=1e-16)
    exact = -1.0 / float(
        tracking_open_loop_partial_fractions(1e6, 1e-6, 1.0, 7, np.array([crossing]))[0].real
    )
    assert abs(K_cr - exact) <= 1e-9 * exact, (K_cr, exact)


def test_the_evaluator_follows_a_narrow_resonance() -> None:
    """At the l = 1 optimum held at M_d by a resonance 2.4e-8 wide (the property example), and
    with the gains moved, the robust solve's evaluator follows M there: the resonance of the
    written-out characteristic polynomial's pole, from the hold's partial fractions on a
    dense grid about its angle."""
    system = {"type": "digital_tracking", "T1": 0.0, "T2": 0.19332621160421604}
    system |= {"T": 0.00019278368594029922, "l": 1, "feedforward": "optimised"}
    request = TuneRequest.model_validate(
        {
            "system": system,
            "objective": {"name": "tracking_error", "reference": {"type": "step"}},
            "constraints": {"M_d": 2.864919712705209},
        }
    )
    gains = {"K": 3458.89945927753, "c1": -0.9999261683344647, "c2": 1505.1335090543819}
    evaluate = tracking_tuning.evaluator(request, gains).evaluate
    A, B = _tracking_cascade(0.0, system["T2"], system["T"])
    Ad, Bd = _held(A, B, 1.0)
    num, den = signal.ss2tf(Ad, Bd[:, None], np.eye(len(B))[-1:], np.zeros((1, 1)))
    for moved in (
        gains,
        gains | {"K": gains["K"] * (1 - 1e-7)},
        gains | {"c2": gains["c2"] * 1.001},
    ):
        pieces = evaluate(moved).pieces
        assert pieces is not None
        followed = max(p.value or 0.0 for p in pieces if p.name == "oscillation index M")
        K, c = moved["K"], (moved["c1"], moved["c2"])
        characteristic = np.polyadd(np.polymul(den, [1.0, 0.0]), K * num[0])
        pole = max(np.roots(characteristic), key=lambda z: abs(z))
        width, angle = -math.log(abs(pole)), abs(float(np.angle(pole)))
        theta = angle + width * np.linspace(-3.0, 3.0, 60001)
        dense = float(
            np.max(tracking_phi_partial_fractions(0.0, system["T2"], system["T"], 1, K, c, theta))
        )
        assert dense > 2.0  # the resonance: ~1 elsewhere
        assert abs(followed - dense) <= 1e-6 * dense, (moved, followed, dense)
