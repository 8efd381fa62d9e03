"""Plots of results (matplotlib, the optional extra ``tuner[plot]``): the verification's step
response with its settling band, the sine-program tracking and its error, the frequency
response with the M_d line, the simulated references of the tracking system, and the
stability region with the tuned point (the drive article's Fig. 3).

    result.plot("result.png")            # a TuneResult or an AnalyzeResult
    region.plot("region.svg")            # a StabilityRegionResult
    tuner plot RESULT.json --out out.png
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from tuner.models import AnalyzeResult, StabilityRegionResult, TuneResult

__all__ = ["plot_region", "plot_result"]


def _figure(panels: int) -> tuple[Figure, list[Any]]:
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 2.6 * panels), layout="constrained")
    return fig, list(fig.subplots(panels, 1, squeeze=False)[:, 0])


def plot_result(result: TuneResult | AnalyzeResult, path: str | Path | None = None) -> Figure:
    """The verification of a result as stacked panels; saved to ``path`` (PNG, SVG, PDF…)."""
    v = result.verification
    series = dict(v.series) if v is not None else {}
    tracking = getattr(result, "tracking", None)
    references = [r for r in tracking.responses if r.series] if tracking is not None else []
    kinds = [k for k in ("step", "sine", "reference") if k in series]
    panels = len(kinds) + len(references) + ("frequency" in series)
    if not panels:
        raise ValueError("nothing to plot: the result carries no series (options.series)")
    fig, axes = _figure(panels)
    ax = iter(axes)
    if "step" in series:
        _step_panel(next(ax), series["step"], v.step.settling_band if v and v.step else 0.05)
    if "sine" in series:
        a = next(ax)
        s = series["sine"]
        a.plot(s["t"], s["q_P"], label="program q_P")
        a.plot(s["t"], s["q"], label="output q")
        a.plot(s["t"], s["psi"], label="error ψ")
        a.set(title="sine program", xlabel="t, s")
        a.legend(loc="upper right")
    if "reference" in series:
        _tracking_panel(next(ax), series["reference"], "the objective's reference")
    for r in references:
        _tracking_panel(next(ax), r.series, r.reference.type)
    if "frequency" in series:
        a = next(ax)
        s = series["frequency"]
        a.semilogx(s["w"], s["gain"], label="|Φ(jω)|/|Φ(0)|")
        m_d = next((c.limit for c in result.constraints if c.name == "oscillation index M"), None)
        if m_d is not None:
            a.axhline(m_d, color="red", linestyle="--", label=f"M_d = {m_d:g}")
        a.set(title="frequency response", xlabel="ω, rad/s")
        a.legend(loc="upper right")
    if path is not None:
        fig.savefig(path)
    return fig


def _step_panel(a: Any, s: dict[str, list[float]], band: float) -> None:
    output = "q" if "q" in s else "x"
    final = 1.0 if output == "q" else s[output][-1]
    a.plot(s["t"], s[output], label=f"{output}(t)")
    for edge in (1 - band, 1 + band):
        a.axhline(final * edge, color="grey", linestyle=":", linewidth=0.8)
    if "u" in s:
        twin = a.twinx()
        twin.plot(s["t"], s["u"], color="tab:orange", linewidth=0.8, label="u(t)")
        twin.set_ylabel("u")
    a.set(title=f"step response (±{band:.0%} band)", xlabel="t, s")
    a.legend(loc="lower right")


def _tracking_panel(a: Any, s: dict[str, list[float]], name: str) -> None:
    a.plot(s["t"], s["reference"], label="reference")
    a.plot(s["t"], s["output"], label="output")
    a.plot(s["t"], s["error"], label="error")
    a.set(title=name, xlabel="t, s")
    a.legend(loc="upper left")


def plot_region(region: StabilityRegionResult, path: str | Path | None = None) -> Figure:
    """The drive's stable set in the (k, k1) plane, with the located point."""
    fig, (a,) = _figure(1)
    for r in region.regions:
        for curve in r.curves:
            a.plot(curve.k, curve.k1, label=f"η = {r.eta:g}: {curve.kind} boundary")
    if region.point is not None:
        a.plot([region.point["k"]], [region.point["k1"]], "ko", label="the gains")
    a.set(xlim=region.k_range, ylim=region.k1_range, xlabel="k", ylabel="k1")
    a.set(title="stability region (Fig. 3)")
    a.legend(loc="best", fontsize="small")
    if path is not None:
        fig.savefig(path)
    return fig
