"""Worked example: lifetimes simulated from the experiment's law, fitted back, plotted.

    .venv/bin/python tools/melting_time_fit_example.py

Writes docs/melting_time_fit_example.md (the text with this run's numbers), the figure
docs/figures/melting_time_fit.svg (drawn here, no plotting library needed) and an interactive
docs/figures/melting_time_fit.html (plotly; loads plotly.js from its CDN when opened).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from twin.fits import fit_melting_time, simulate_melting_times

HERE = Path(__file__).resolve().parents[1] / "docs"  # the example and its figures are documents
TRUE = {"A": 2.5, "gamma_c": 3.225, "nu": 1.8}  # the experiment's fit (physics.md)
SIGMA = 0.3  # our choice: the study does not report the run-to-run scatter
T_MAX = 220.0  # s, the study's longest runs
LEVELS = [3.20, 3.24, 3.26, 3.28, 3.30, 3.33, 3.36, 3.40, 3.45, 3.50, 3.60]
REALIZATIONS = 5  # per Γ_f, as in the study
SEED = 2026


def svg_figure(fit, g, tau, cens, grid, curve, path: Path) -> None:
    """τ against Γ_f − on a log τ axis: runs, the fitted law with its band, the true law."""
    w, h, ml, mr, mt, mb = 720, 460, 70, 20, 20, 55
    x_lo, x_hi = 3.18, 3.62
    y_lo, y_hi = 1.0, 3000.0

    def px(x):
        return ml + (x - x_lo) / (x_hi - x_lo) * (w - ml - mr)

    def py(y):
        y = min(max(y, y_lo), y_hi)
        return mt + (math.log10(y_hi) - math.log10(y)) / (math.log10(y_hi) - math.log10(y_lo)) * (h - mt - mb)

    def poly(xs, ys, **attrs):
        pts = " ".join(f"{px(a):.1f},{py(b):.1f}" for a, b in zip(xs, ys, strict=True) if np.isfinite(b))
        extra = " ".join(f'{k.replace("_", "-")}="{v}"' for k, v in attrs.items())
        return f'<polyline points="{pts}" fill="none" {extra}/>'

    tau_fit, lo, hi = curve
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" '
             f'font-size="12"><rect width="{w}" height="{h}" fill="white"/>']
    # band: finite part of the upper edge, clipped at the top of the plot
    band = [(x, a, b) for x, a, b in zip(grid, lo, hi, strict=True) if np.isfinite(a)]
    if band:
        up = " ".join(f"{px(x):.1f},{py(b if np.isfinite(b) else y_hi):.1f}" for x, _, b in band)
        down = " ".join(f"{px(x):.1f},{py(a):.1f}" for x, a, _ in reversed(band))
        parts.append(f'<polygon points="{up} {down}" fill="#9ecae1" fill-opacity="0.5" stroke="none"/>')
    true_tau = [TRUE["A"] * (x - TRUE["gamma_c"]) ** (-TRUE["nu"]) if x > TRUE["gamma_c"] else np.inf
                for x in grid]
    parts.append(poly(grid, true_tau, stroke="#444", stroke_width="1.5", stroke_dasharray="6,4"))
    parts.append(poly(grid, tau_fit, stroke="#08519c", stroke_width="2.5"))
    parts.append(f'<line x1="{ml}" x2="{w - mr}" y1="{py(T_MAX):.1f}" y2="{py(T_MAX):.1f}" stroke="#999" '
                 'stroke-dasharray="2,3"/>')
    for x, t, c in zip(g, tau, cens, strict=True):
        if c:  # a lower bound: an open triangle pointing up
            cx, cy = px(x), py(t)
            parts.append(f'<polygon points="{cx:.1f},{cy - 6:.1f} {cx - 5:.1f},{cy + 3:.1f} {cx + 5:.1f},'
                         f'{cy + 3:.1f}" fill="white" stroke="#d95f02" stroke-width="1.5"/>')
        else:
            parts.append(f'<circle cx="{px(x):.1f}" cy="{py(t):.1f}" r="3.5" fill="#d95f02" '
                         'fill-opacity="0.8"/>')
    for gc, colour in ((TRUE["gamma_c"], "#444"), (fit.gamma_c, "#08519c")):
        parts.append(f'<line x1="{px(gc):.1f}" x2="{px(gc):.1f}" y1="{mt}" y2="{h - mb}" stroke="{colour}" '
                     'stroke-width="1" stroke-dasharray="1,3"/>')
    # axes, ticks, labels
    parts.append(f'<rect x="{ml}" y="{mt}" width="{w - ml - mr}" height="{h - mt - mb}" fill="none" '
                 'stroke="black"/>')
    for x in np.arange(3.2, 3.61, 0.05):
        parts.append(f'<line x1="{px(x):.1f}" x2="{px(x):.1f}" y1="{h - mb}" y2="{h - mb + 5}" '
                     f'stroke="black"/><text x="{px(x):.1f}" y="{h - mb + 18}" '
                     f'text-anchor="middle">{x:.2f}</text>')
    for y in (1, 10, 100, 1000):
        parts.append(f'<line x1="{ml - 5}" x2="{ml}" y1="{py(y):.1f}" y2="{py(y):.1f}" stroke="black"/>'
                     f'<text x="{ml - 8}" y="{py(y) + 4:.1f}" text-anchor="end">{y}</text>')
    parts.append(f'<text x="{(ml + w - mr) / 2}" y="{h - 12}" text-anchor="middle">Γ_f</text>')
    parts.append(f'<text x="18" y="{(mt + h - mb) / 2}" text-anchor="middle" '
                 f'transform="rotate(-90 18 {(mt + h - mb) / 2})">melting time τ_m (s)</text>')
    legend = [("#08519c", "fit A(Γ_f−Γ_c)^−ν, 95 % band"), ("#444", "true law (Γ_c=3.225, ν=1.8, A=2.5)"),
              ("#d95f02", "melted run  ○ / △ censored at 220 s")]
    for i, (colour, text) in enumerate(legend):
        y = mt + 18 + 18 * i
        parts.append(f'<line x1="{w - 300}" x2="{w - 275}" y1="{y - 4}" y2="{y - 4}" stroke="{colour}" '
                     f'stroke-width="2.5"/><text x="{w - 268}" y="{y}">{text}</text>')
    parts.append("</svg>")
    path.write_text("\n".join(parts) + "\n")


def html_figure(fit, g, tau, cens, grid, curve, path: Path) -> None:
    import plotly.graph_objects as go

    tau_fit, lo, hi = curve
    top = np.where(np.isfinite(hi), hi, np.nan)
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=grid, y=top, mode="lines", line={"width": 0}, showlegend=False))
    fig.add_trace(go.Scatter(x=grid, y=lo, mode="lines", line={"width": 0}, fill="tonexty",
                             fillcolor="rgba(158,202,225,0.5)", name="95 % band"))
    fig.add_trace(go.Scatter(x=grid, y=tau_fit, mode="lines", name="fit", line={"color": "#08519c"}))
    gap = grid - TRUE["gamma_c"]
    true_tau = np.where(gap > 0, TRUE["A"] * np.abs(gap) ** (-TRUE["nu"]), np.nan)
    fig.add_trace(go.Scatter(x=grid, y=true_tau, mode="lines", name="true law", line={"dash": "dash"}))
    fig.add_trace(go.Scatter(x=g[~cens], y=tau[~cens], mode="markers", name="melted"))
    fig.add_trace(go.Scatter(x=g[cens], y=tau[cens], mode="markers", name="censored (lower bound)",
                             marker={"symbol": "triangle-up-open", "size": 10}))
    fig.update_layout(xaxis_title="Γ_f", yaxis_title="τ_m (s)", yaxis_type="log", template="plotly_white")
    fig.write_html(path, include_plotlyjs="cdn")


def coverage_text() -> str:
    """The coverage study's summary, read from its committed results."""
    path = HERE.parent / "benchmarks" / "results" / "fit_coverage.json"
    if not path.exists():
        return "Run `benchmarks/fit_coverage.py` for the coverage and bias study."
    s = json.loads(path.read_text())["summary"]
    cg, cn = s["coverage_gamma_c"], s["coverage_nu"]

    def way(name):
        w = s[name]
        return (f"ν bias {w['bias_nu']:+.2f} (median {w['median_bias_nu']:+.2f}), "
                f"Γ_c bias {w['bias_gamma_c']:+.3f} (median {w['median_bias_gamma_c']:+.3f})")

    return (
        f"`benchmarks/fit_coverage.py` repeats a campaign like this one (9 Γ_f from 3.20 to 3.50, 5 runs "
        f"each, t_max = 220 s, σ = 0.3) {s['fitted']} times (`benchmarks/results/fit_coverage.json`). "
        "The 95 % "
        f"profile-likelihood intervals held the true Γ_c in {100 * cg['fraction']:.1f} % "
        f"(Wilson 95 %: {100 * cg['wilson95'][0]:.1f}–{100 * cg['wilson95'][1]:.1f} %) and the true ν in "
        f"{100 * cn['fraction']:.1f} % ({100 * cn['wilson95'][0]:.1f}–{100 * cn['wilson95'][1]:.1f} %) of "
        f"the repetitions. The median standard error of ν is {s['median_se']['nu']:.2f}, of Γ_c "
        f"{s['median_se']['gamma_c']:.3f}.\n\n"
        f"- censored runs as lower bounds (shipped): {way('censored')}\n"
        f"- censored runs dropped: {way('dropped')}\n"
        f"- censored runs treated as melted at t_max: {way('as_melted')}\n\n"
        "Dropping the censored runs throws away exactly the slow runs near Γ_c; treating them as melted "
        "caps the divergence. Either way the law that comes out is not the one that made the data.\n"
        + sparse_text()
    )


def sparse_text() -> str:
    """The limit: the same study on a sparser, noisier campaign, if it has been run."""
    path = HERE.parent / "benchmarks" / "results" / "fit_coverage_sparse.json"
    if not path.exists():
        return ""
    d = json.loads(path.read_text())
    s, design = d["summary"], d["design"]
    w = s["censored"]
    return (
        f"\n**Where it weakens.** With {design['realizations_per_level']} runs per Γ_f and "
        f"σ = {design['sigma']} (`fit_coverage_sparse.json`, {s['fitted']} repetitions) coverage falls to "
        f"{100 * s['coverage_gamma_c']['fraction']:.1f} % for Γ_c and "
        f"{100 * s['coverage_nu']['fraction']:.1f} % for ν — slightly below nominal, as likelihood-ratio "
        "intervals are in small samples — and the "
        f"estimate of ν becomes heavy-tailed: median bias {w['median_bias_nu']:+.2f}, but mean bias "
        f"{w['bias_nu']:+.2f} against a median standard error of {s['median_se']['nu']:.2f}, from the "
        "campaigns where Γ_c slides far below the data with a large ν. Report the interval, not the point, "
        "for such campaigns, and add runs close to Γ_c.\n"
    )


def main() -> None:
    rng = np.random.default_rng(SEED)
    g, tau, cens = simulate_melting_times(rng, np.repeat(LEVELS, REALIZATIONS), TRUE["A"], TRUE["gamma_c"],
                                          TRUE["nu"], SIGMA, T_MAX)
    fit = fit_melting_time(g, tau, cens)
    grid = np.linspace(3.19, 3.62, 300)
    curve = fit.curve(grid)
    figures = HERE / "figures"
    figures.mkdir(exist_ok=True)
    svg_figure(fit, g, tau, cens, grid, curve, figures / "melting_time_fit.svg")
    html_figure(fit, g, tau, cens, grid, curve, figures / "melting_time_fit.html")

    def ci(name, fmt):
        lo, hi = fit.ci[name]
        return f"[{'open' if lo is None else format(lo, fmt)}, {'open' if hi is None else format(hi, fmt)}]"

    rows = "\n".join(
        f"| {lv:.2f} | {int((g == lv).sum())} | {int((cens & (g == lv)).sum())} | "
        + ", ".join(f"{t:.0f}" + ("+" if c else "") for t, c in zip(tau[g == lv], cens[g == lv], strict=True))
        + " |"
        for lv in LEVELS
    )
    text = TEMPLATE.format(
        coverage=coverage_text(),
        sigma=SIGMA, t_max=T_MAX, realizations=REALIZATIONS, n_runs=g.size, n_cens=int(cens.sum()), seed=SEED,
        rows=rows, gc=fit.gamma_c, nu=fit.nu, A=fit.A, s=fit.sigma,
        ci_gc=ci("gamma_c", ".3f"), ci_nu=ci("nu", ".2f"), ci_A=ci("A", ".2f"), ci_s=ci("sigma", ".2f"),
        se_gc=fit.stderr["gamma_c"], se_nu=fit.stderr["nu"], corr=fit.corr_gamma_c_nu,
        aic=fit.aic, alt=fit.alternative.name, alt_aic=fit.alternative.aic, daic=fit.delta_aic,
        alt_c=fit.alternative.params["c"], alt_B=fit.alternative.params["B"],
        tau336=float(fit.median_tau(3.36)), lo336=float(fit.curve([3.36])[1][0]),
        hi336=float(fit.curve([3.36])[2][0]), true336=TRUE["A"] * (3.36 - TRUE["gamma_c"]) ** (-TRUE["nu"]),
    )
    (HERE / "melting_time_fit_example.md").write_text(text)
    print(text)


TEMPLATE = """# Worked example: fitting τ_m(Γ_f) with censored runs

*Generated by `tools/melting_time_fit_example.py` (`.venv/bin/python tools/melting_time_fit_example.py`);
the numbers below are that script's output, seed {seed}.*

The experiment's melting times follow τ_m = A (Γ_f − Γ_c)^(−ν) with Γ_c = 3.225, ν = 1.8, A = 2.5 s
([physics.md](physics.md)). This example draws a campaign of plausible runs from that law, fits it
back with `twin.fits.fit_melting_time`, and plots the result.

## The simulated campaign

- {realizations} realizations at each Γ_f (as in the study), {n_runs} runs in all, including Γ_f = 3.20 below
  Γ_c, where the crystal never melts.
- Run-to-run scatter: log-normal, σ = {sigma} in ln τ (*our choice*: the study does not report it).
- Every run lasts at most t_max = {t_max:.0f} s (the study's longest runs). A run that has not melted by then
  is **censored**: we only know τ_m > {t_max:.0f} s. Here {n_cens} of {n_runs} runs are censored.

| Γ_f | runs | censored | τ_m (s; "+" = censored lower bound) |
|-----|------|----------|--------------------------------------|
{rows}

```python
import numpy as np
from twin.fits import fit_melting_time, simulate_melting_times

rng = np.random.default_rng({seed})
gamma_f = np.repeat([3.20, 3.24, 3.26, 3.28, 3.30, 3.33, 3.36, 3.40, 3.45, 3.50, 3.60], 5)
g, tau, censored = simulate_melting_times(rng, gamma_f, A=2.5, gamma_c=3.225, nu=1.8, sigma=0.3, t_max_s=220)
fit = fit_melting_time(g, tau, censored)        # censored runs enter as lower bounds
tau_med, lo, hi = fit.curve(np.linspace(3.19, 3.62, 300))
```

## The fit

Maximum likelihood with the log-normal scatter model; a censored run contributes P(τ > its duration),
a censored run below Γ_c contributes 1; intervals are 95 % profile-likelihood intervals.

| parameter | estimate | 95 % interval | true |
|-----------|----------|---------------|------|
| Γ_c | {gc:.4f} (s.e. {se_gc:.3f}) | {ci_gc} | 3.225 |
| ν | {nu:.3f} (s.e. {se_nu:.2f}) | {ci_nu} | 1.8 |
| A (s) | {A:.3f} | {ci_A} | 2.5 |
| σ | {s:.3f} | {ci_s} | {sigma} |

- Correlation of the Γ_c and ν estimates: {corr:.2f}. Γ_c and ν trade off — a lower Γ_c with a larger ν
  describes the same runs almost as well — which is why their intervals are wide although each run is
  informative. Runs closer to Γ_c, and longer, are what narrows them.
- Median τ_m at Γ_f = 3.36 (the experiment's ~100 s case): fit {tau336:.1f} s, 95 % band
  [{lo336:.1f}, {hi336:.1f}] s; the true law gives {true336:.1f} s.
- Alternative law, {alt}: B = {alt_B:.3g} s, c = {alt_c:.1f}; AIC {alt_aic:.1f} against {aic:.1f} for
  the power law, ΔAIC = AIC_power − AIC_alt = {daic:.1f} (negative favours the power law).

![fit](figures/melting_time_fit.svg)

Filled circles: melted runs; open triangles: censored runs at their lower bound (220 s, dotted line).
Solid blue: fitted median law, shaded: its 95 % pointwise band (parameter draws from the estimates'
asymptotic distribution; the band's top is open where Γ_c cannot be excluded). Dashed: the true law.
Vertical dotted lines: true (grey) and fitted (blue) Γ_c. Interactive version:
`figures/melting_time_fit.html`.

## Why the censored runs must stay in

{coverage}
"""


if __name__ == "__main__":
    main()
