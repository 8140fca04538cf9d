"""The reference twin runs: every twin quench behind the project's calibration of the contact law, one
row per run in ``twin/reference_runs.sqlite`` (shipped with the package), and the analyses made of them.

    from twin import reference
    runs = reference.load(pool="e099-kn96k")          # list of ReferenceRun
    g, tau, censored, horizon = reference.melting_points(runs)
    print(reference.fit_row("e099-kn96k", runs))

What a run holds: its setting (materials, lattice, box slack λ, model, preset, time step, drive f,
preparation), Γ_f, realization, seed, status, τ_m or the bound it reached without melting (censored),
the times of its first escapes τ_{N_c=k} where they are known, and Φ_s(t) and N_c(t) on a coarse grid
where its store was kept. A *pool* names the runs fitted as one curve (one setting's sweeps, run in
several stores). ``shakelab reference`` queries, fits and reports them; ``shakelab reference import``
copies them into a service's store.

Units: times in s from the quench, Γ dimensionless, λ in cube sides d.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DATASET = Path(__file__).with_name("reference_runs.sqlite")

# The bench's laws (the study: physics.md): τ_m = A (Γ_f − Γ_c)^−ν and τ_{N_c} = a (Γ_f − γ)^−ν
EXPERIMENT = {"gamma_c": 3.225, "nu": 1.8, "A": 2.5}
EXPERIMENT_NC = {1: {"a": 1.4, "gamma": 3.245, "nu": 1.35}, 6: {"a": 1.8, "gamma": 3.24, "nu": 1.6}}
N_BOOTSTRAP = 199
# |ln(Γ_f − Γ_c)| below this: the bench's law is within e^(±0.15·ν) of A for any ν, so an exponent
# through a point there says nothing
MIN_LOG_DISTANCE = 0.15

SCHEMA = """
create table meta (key text primary key, value text);
create table settings (key text primary key, lattice integer, margin_d real, model text, preset text,
    dt_s real, f_hz real, prep_s real, gamma0 real, f0_hz real, materials text, overrides text);
create table runs (id integer primary key, setting text references settings(key), sweep text, report text,
    store_run_id integer, gamma_f real, realization integer, seed integer, duration_s real, status text,
    covered_s real, counted integer, tau_m_s real, tau_m_bound_s real, n_c_end integer, wall_s real,
    wall_parts integer, rtf real, series_to_s real);
create table escapes (run_id integer references runs(id), k integer, t_s real, primary key (run_id, k));
create table samples (run_id integer references runs(id), name text, t_s real, value real);
create index samples_run on samples (run_id, name, t_s);
create table pool_runs (pool text, run_id integer references runs(id), primary key (pool, run_id));
"""

# the lab's names for the material fields a setting moves from the engine's defaults of its time
SHORT = {"k_n": "k_n", "kt_over_kn": "k_t/k_n", "kt_over_kn_wall": "wall k_t/k_n", "restitution_cube": "ε",
         "friction_cube": "μ_m", "restitution_wall": "wall ε", "friction_wall": "wall μ"}


def setting_key(setting: dict) -> str:
    """A setting's identity: a short hash of everything that defines its runs but Γ_f and the seed."""
    ident = {k: setting[k] for k in ("lattice", "margin_d", "model", "preset", "dt_s", "f_hz", "prep_s",
                                     "materials")}
    return hashlib.sha1(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:10]


@dataclass(frozen=True)
class Setting:
    """What a run's twin was: materials (twin.scene.Materials fields), lattice N (N × N cubes), the box's
    slack λ (d; None where its report did not state it), model, preset, time step dt (s), drive f (Hz),
    preparation (s at Γ_0, f_0 before the quench; 0: the run starts at Γ_f from the lattice)."""

    key: str
    lattice: int
    margin_d: float | None
    model: str
    preset: str
    dt_s: float
    f_hz: float
    prep_s: float
    gamma0: float | None
    f0_hz: float | None
    materials: dict
    overrides: dict

    @property
    def label(self) -> str:
        """The parameters moved from the engine's defaults, in the lab's names, and the lattice."""
        moved = ", ".join(f"{SHORT.get(k, k)} {_value(v)}" for k, v in sorted(self.overrides.items()))
        return f"{moved or 'defaults'}; {self.lattice}×{self.lattice}"


@dataclass(frozen=True)
class ReferenceRun:
    """One twin quench. ``tau_m_s`` when it melted; ``tau_m_bound_s`` when it ran (or was stopped and
    counted) to that time without melting; ``counted``: whether a fit counts it (completed, or stopped
    and counted as censored where it stopped). ``escapes``: τ_{N_c=k} (s) by k, where known;
    ``series_to_s``: how far its Φ_s(t) and N_c(t) samples go (None: none kept)."""

    id: int
    setting: Setting
    sweep: str
    report: str
    store_run_id: int
    gamma_f: float
    realization: int
    seed: int | None
    duration_s: float
    status: str
    covered_s: float | None
    counted: bool
    tau_m_s: float | None
    tau_m_bound_s: float | None
    n_c_end: int | None
    wall_s: float | None
    wall_parts: int
    rtf: float | None
    series_to_s: float | None
    escapes: dict = field(default_factory=dict)

    @property
    def melted(self) -> bool:
        return self.tau_m_s is not None

    def tau_nc(self, k: int) -> tuple[float, bool] | None:
        """(τ_{N_c=k} in s, censored) where the run tells it: the k-th escape's time, or a bound at the
        time the run was watched to when fewer than k cubes escaped; None where it is not known."""
        if k in self.escapes:
            return self.escapes[k], False
        watched = self.covered_s or (self.duration_s if self.status == "completed" else None)
        if self.counted and self.n_c_end is not None and self.n_c_end < k and watched:
            return watched, True
        return None


def _value(v: float) -> str:
    return f"{v:.0f}" if v == round(v) else f"{v:.4g}"


def connect(path: Path | str | None = None) -> sqlite3.Connection:
    """The dataset, read-only (``path``: another file of the same schema)."""
    path = Path(path) if path is not None else DATASET
    if not path.is_file():
        raise FileNotFoundError(f"no reference-run dataset at {path}")
    return sqlite3.connect(f"file:{path}?mode=ro", uri=True)


def pools(path=None) -> dict[str, int]:
    """Pool name → number of runs."""
    with connect(path) as db:
        return dict(db.execute("select pool, count(*) from pool_runs group by pool order by pool"))


def settings(path=None) -> dict[str, Setting]:
    with connect(path) as db:
        db.row_factory = sqlite3.Row
        out = {}
        for row in db.execute("select * from settings"):
            d = dict(row)
            d["materials"] = json.loads(d["materials"])
            d["overrides"] = json.loads(d["overrides"] or "{}")
            out[d["key"]] = Setting(**d)
        return out


def load(pool: str | None = None, *, setting: str | None = None, path=None) -> list[ReferenceRun]:
    """The runs, in the dataset's order: all, a pool's, or one setting's (its key or a prefix of it).
    Raises KeyError naming the pools there are for an unknown pool."""
    known = settings(path)
    with connect(path) as db:
        db.row_factory = sqlite3.Row
        q, args = "select * from runs", []
        if pool is not None:
            names = [r[0] for r in db.execute("select distinct pool from pool_runs")]
            if pool not in names:
                raise KeyError(f"no pool {pool!r}; the pools are {', '.join(sorted(names))}")
            q += " where id in (select run_id from pool_runs where pool = ?)"
            args.append(pool)
        rows = [dict(r) for r in db.execute(q + " order by id", args)]
        escapes: dict[int, dict[int, float]] = {}
        for run_id, k, t in db.execute("select run_id, k, t_s from escapes"):
            escapes.setdefault(run_id, {})[k] = t
    if setting is not None:
        match = [k for k in known if k.startswith(setting)]
        if not match:
            raise KeyError(f"no setting {setting!r}")
        rows = [r for r in rows if r["setting"] in match]
    return [ReferenceRun(**dict(r, setting=known[r["setting"]], counted=bool(r["counted"]),
                                escapes=escapes.get(r["id"], {}))) for r in rows]


def samples(run_id: int, name: str, path=None) -> tuple[np.ndarray, np.ndarray]:
    """A run's kept samples of ``name`` ("phi_s" or "n_c"): (t in s, value); empty where none are kept."""
    if name not in ("phi_s", "n_c"):
        raise ValueError(f"no series {name!r}; the dataset keeps 'phi_s' and 'n_c'")
    with connect(path) as db:
        rows = db.execute("select t_s, value from samples where run_id = ? and name = ? order by t_s",
                          (run_id, name)).fetchall()
    arr = np.array(rows, float).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]


# -- the analyses


def melting_points(runs: list[ReferenceRun], later_s: float = 0.0):
    """(Γ_f, τ_m or its bound in s, censored, horizon in s) of the runs a fit counts. The horizon is
    where a bootstrap censors a run: a censored run at its bound, a melted one at its duration.
    ``later_s``: every τ_m and bound that much later (as if the bench timed melting later)."""
    use = [r for r in runs if r.counted]
    g = np.array([r.gamma_f for r in use], float)
    cens = np.array([not r.melted for r in use], bool)
    tau = np.array([r.tau_m_s if r.melted else r.tau_m_bound_s for r in use], float) + later_s
    horizon = np.where(cens, tau, np.array([r.duration_s for r in use], float) + later_s)
    return g, tau, cens, horizon


def censored_median(tau_s, censored) -> tuple[float, bool]:
    """The median of τ_m (s) over runs some of which only bound it from below, and whether that median
    is itself only a lower bound: it is, when a bound lies at or below the upper of the middle values
    (the middle one for an odd count), for that run's τ_m may lie anywhere above and move the median
    up; bounds above it cannot move it."""
    tau_s, censored = np.asarray(tau_s, float), np.asarray(censored, bool)
    if tau_s.size == 0 or tau_s.shape != censored.shape:
        raise ValueError(f"need one censored flag per τ_m and at least one run (got {tau_s.shape}, "
                         f"{censored.shape})")
    upper_middle = np.sort(tau_s)[tau_s.size // 2]
    return float(np.median(tau_s)), bool(np.any(censored & (tau_s <= upper_middle)))


def bench_law_s(gamma_f: float) -> float:
    """The bench's τ_m at ``gamma_f`` in s (infinite at and below its Γ_c)."""
    d = gamma_f - EXPERIMENT["gamma_c"]
    return math.inf if d <= 0 else EXPERIMENT["A"] * d ** -EXPERIMENT["nu"]


def bench_tau_nc_s(gamma_f: float, k: int = 1) -> float:
    """The bench's τ_{N_c=k}(Γ_f) in s (k 1 or 6; infinite at and below its γ)."""
    e = EXPERIMENT_NC[k]
    d = gamma_f - e["gamma"]
    return math.inf if d <= 0 else e["a"] * d ** -e["nu"]


def exponent_through(gamma_f: float, tau_s: float) -> float | None:
    """ν with which A (Γ_f − Γ_c)^−ν, the bench's Γ_c and A held, passes through τ_m = ``tau_s`` (s);
    None where Γ_f is at or below Γ_c or too near Γ_c + 1 to tell (MIN_LOG_DISTANCE)."""
    d = gamma_f - EXPERIMENT["gamma_c"]
    if d <= 0 or abs(math.log(d)) < MIN_LOG_DISTANCE:
        return None
    return math.log(tau_s / EXPERIMENT["A"]) / -math.log(d)


def fmt_ci(ci, digits=3) -> str:
    lo, hi = ci
    f = f"{{:.{digits}g}}"
    return f"[{'open' if lo is None else f.format(lo)}, {'open' if hi is None else f.format(hi)}]"


def fmt_p_bootstrap(held) -> str:
    """A bootstrap p; "≤ 1/(n+1)" where no bootstrap set was as far from the held law as the runs."""
    floor = 1 / (1 + held.n_bootstrap)
    return f"≤ {floor:.2g}" if held.p_bootstrap <= floor * (1 + 1e-9) else f"{held.p_bootstrap:.2g}"


BENCH_RATIO_HEADER = ("| runs | Γ_f | runs (censored) | median τ_m, s | bench's law, s | twin / bench | "
                      "ν through it, bench's Γ_c and A held |\n|---|---|---|---|---|---|---|")


def bench_ratio_rows(label: str, runs: list[ReferenceRun]) -> list[str]:
    """Per Γ_f: the median τ_m of the runs, the bench's law there, their ratio and the exponent the
    bench's Γ_c and A would need to pass through that median (Markdown rows of BENCH_RATIO_HEADER)."""
    g, tau, cens, _ = melting_points(runs)
    out = []
    for gamma_f in np.unique(g):
        at = g == gamma_f
        median, bound = censored_median(tau[at], cens[at])
        law = bench_law_s(gamma_f)
        nu = exponent_through(gamma_f, median)
        ge = "≥ " if bound else ""
        # beyond Γ_c + 1 a longer τ_m needs a smaller ν: a bound on τ_m bounds ν from above there
        nu_ge = "" if not bound else "≥ " if gamma_f < EXPERIMENT["gamma_c"] + 1 else "≤ "
        out.append(f"| {label} | {gamma_f:g} | {at.sum()} ({cens[at].sum()}) | {ge}{median:.3g} | "
                   f"{law:.3g} | {ge}{median / law:.2f} | {'—' if nu is None else nu_ge + f'{nu:.2f}'} |")
    return out


FIT_HEADER = (f"| runs | runs (censored) | free fit: Γ_c, ν, A | bench's Γ_c, ν held: A, σ; p χ², "
              f"bootstrap of {N_BOOTSTRAP} | bench's Γ_c, A held: ν, σ; p χ², bootstrap of {N_BOOTSTRAP} |"
              "\n|---|---|---|---|---|")


def fit_row(label: str, runs: list[ReferenceRun], *, later_s: float = 0.0, n_bootstrap: int = N_BOOTSTRAP,
            points=None) -> str:
    """The censored fit of τ_m(Γ_f) (95 % profile intervals) and the two bench-held refits (twin.fits:
    fit_time_scale, Γ_c and ν held; fit_exponent, Γ_c and A held) as one Markdown row of FIT_HEADER.
    ``points``: (Γ_f, τ, censored, horizon) to fit instead of the runs' τ_m."""
    from twin.fits import FitError, fit_exponent, fit_melting_time, fit_time_scale

    if not 0.0 <= later_s < 1e3:
        raise ValueError(f"later_s = {later_s}: allowed 0 ≤ later_s < 1000 s")
    g, tau, cens, horizon = points if points is not None else melting_points(runs, later_s)
    e = EXPERIMENT
    try:
        fit = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu", "A"))
        shape = fit_time_scale(fit, e["gamma_c"], e["nu"], n_bootstrap=n_bootstrap, t_max_s=horizon)
        target = fit_exponent(fit, e["gamma_c"], e["A"], n_bootstrap=n_bootstrap, t_max_s=horizon)
    except FitError as exc:
        return f"| {label} | {g.size} ({cens.sum()}) | no fit: {exc} | | |"

    def boot(held) -> str:
        return "" if held.p_bootstrap is None else f", {fmt_p_bootstrap(held)}"

    return (f"| {label} | {g.size} ({cens.sum()}) | {fit.gamma_c:.3g} {fmt_ci(fit.ci['gamma_c'])}, "
            f"{fit.nu:.2g} {fmt_ci(fit.ci['nu'], 2)}, {fit.A:.3g} s {fmt_ci(fit.ci['A'])} | "
            f"{shape.A:.3g} s, {shape.sigma:.2g}; {shape.p_value:.2g}{boot(shape)} | "
            f"{target.nu:.3g} {fmt_ci(target.nu_ci, 3)}, {target.sigma:.2g}; {target.p_value:.2g}"
            f"{boot(target)} |")


FIRST_ESCAPE_HEADER = ("| runs | Γ_f | μ_m | runs | twin τ_{N_c=1} / τ_m | twin τ_{N_c=1} / bench's law | "
                       "bench's τ_{N_c=1} / τ_m |\n|---|---|---|---|---|---|---|")


def first_escape_rows(label: str, runs: list[ReferenceRun]) -> list[str]:
    """How soon the first cube escapes against the melting time: per Γ_f and μ_m, over the runs that
    melted and whose first escape is known, the median τ_{N_c=1} / τ_m, the median τ_{N_c=1} over the
    bench's law for it, and the bench's own ratio (its two laws' quotient). A ratio of two times of one
    run: a change that rescales every time of the twin alike leaves it where it is."""
    import statistics

    groups: dict[tuple[float, float], list[tuple[float, float]]] = {}
    for r in runs:
        first = r.tau_nc(1)
        if r.melted and first is not None and not first[1]:
            key = (r.gamma_f, r.setting.materials["friction_cube"])
            groups.setdefault(key, []).append((first[0], r.tau_m_s))
    out = []
    for (gamma_f, mu), pairs in sorted(groups.items()):
        if gamma_f <= EXPERIMENT_NC[1]["gamma"]:
            continue  # the bench's laws give no time there
        ratio = statistics.median(t1 / tm for t1, tm in pairs)
        early = statistics.median(t1 for t1, _ in pairs) / bench_tau_nc_s(gamma_f)
        bench = bench_tau_nc_s(gamma_f) / bench_law_s(gamma_f)
        out.append(f"| {label} | {gamma_f:g} | {mu:g} | {len(pairs)} | {ratio:.3f} | {early:.3f} | "
                   f"{bench:.3f} |")
    return out


def same_seed_signs(base: list[ReferenceRun], changed: list[ReferenceRun]) -> str:
    """The sign test (twin.fits.paired_sign_test) of two sets' runs with the same Γ_f and seed: the
    sets share their seeds, so the pairs are fixed before any run, not chosen by outcome."""
    from twin.fits import paired_sign_test

    b = {(round(r.gamma_f, 9), r.seed): r for r in base if r.counted and r.seed is not None}
    pairs = [(b[(round(r.gamma_f, 9), r.seed)], r) for r in changed
             if r.counted and (round(r.gamma_f, 9), r.seed) in b]
    if not pairs:
        return "- same-seed pairs: none (the two sets share no Γ_f and seed)"

    def time(r):
        return (r.tau_m_s, False) if r.melted else (r.tau_m_bound_s, True)

    (t0, c0), (t1, c1) = ([np.array(x) for x in zip(*(time(p[i]) for p in pairs), strict=True)]
                          for i in (0, 1))
    t = paired_sign_test(t0, c0, t1, c1)
    listed = ", ".join(f"{a.gamma_f:g}: {_fmt(*time(a))} → {_fmt(*time(c))}" for a, c in pairs)
    return (f"- same Γ_f and seed, no law assumed: {t.n_pairs} pairs, the changed run melted first in "
            f"{t.sooner_changed}, the base run in {t.sooner_base}, {t.undecided} undecided; exact sign-test "
            f"p {t.p_value:.2g} ({listed}; s)")


def _fmt(tau: float, censored: bool) -> str:
    return f"> {tau:.4g}" if censored else f"{tau:.4g}"


def threshold_shift_lines(groups: dict[str, list[ReferenceRun]]) -> list[str]:
    """How far a changed parameter moves Γ_c with ν and σ shared (twin.fits.fit_threshold_shift):
    ``groups`` in order base, changed, then helpers (which share ν and σ but keep their own Γ_c and A,
    to pin ν where the two reach only part of their curves). Each group's own fit, the shared fit and
    the same-seed sign test of base against changed, as Markdown list items."""
    from twin.fits import FitError, fit_melting_time, fit_threshold_shift

    if len(groups) < 2:
        raise ValueError("a threshold shift needs two groups of runs (base, changed) and optional helpers")
    lines, points = [], {}
    for name, runs in groups.items():
        g, tau, cens, _ = melting_points(runs)
        points[name] = (g, tau, cens)
        try:
            f = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu"))
        except FitError as exc:
            lines.append(f"- {name} ({g.size} runs): no fit: {exc}")
            continue
        lines.append(f"- {name} ({g.size} runs, {cens.sum()} censored), alone: Γ_c = {f.gamma_c:.3g} "
                     f"{fmt_ci(f.ci['gamma_c'])}, ν = {f.nu:.2g} {fmt_ci(f.ci['nu'], 2)}, A = {f.A:.3g} s")
    g, tau, cens = (np.concatenate(c) for c in zip(*points.values(), strict=True))
    group = np.repeat(list(points), [p[0].size for p in points.values()])
    try:
        s = fit_threshold_shift(g, tau, cens, group)
    except FitError as exc:
        return lines + [f"- shared ν: no fit: {exc}"]
    base, changed, *helpers = s.groups
    same_nu = "—" if s.p_same_nu is None else f"{s.p_same_nu:.2g}"
    lines.append(
        f"- ν and σ shared: ν = {s.nu:.2g}, σ = {s.sigma:.2g}; Γ_c {s.gamma_c[base]:.3g} "
        f"{fmt_ci(s.gamma_c_ci[base])} (base) → {s.gamma_c[changed]:.3g} {fmt_ci(s.gamma_c_ci[changed])}, "
        f"shift {s.shift:+.3g} {fmt_ci(s.shift_ci)} ({s.ci_level:.0%} profile intervals); "
        f"A {s.A[base]:.3g} {fmt_ci(s.A_ci[base])} s → {s.A[changed]:.3g} {fmt_ci(s.A_ci[changed])} s; "
        f"likelihood ratio p of no shift {s.p_no_shift:.2g}, of a shared ν and σ against the "
        f"{len(s.groups)} own fits {same_nu} (both asymptotic χ²)")
    lines += [f"- helper {h}: Γ_c {s.gamma_c[h]:.3g}, A {s.A[h]:.3g} s (ν and σ shared)" for h in helpers]
    names = list(groups)
    lines.append(same_seed_signs(groups[names[0]], groups[names[1]]))
    return lines


# Φ_s after τ_m: whether the layer is a stationary liquid when the twin's criterion fires
FINAL_S = 2.0  # the liquid's level: Φ_s averaged over the series' last FINAL_S seconds
WINDOW_S = 1.0  # running mean, wider than the liquid's frame-to-frame noise
BAND = 0.05


def settling(t_s, phi, *, window_s: float = WINDOW_S, band: float = BAND,
             final_s: float = FINAL_S) -> tuple[float, float | None]:
    """(level, t_settle): the mean Φ_s over the last ``final_s`` seconds of the series (times in s), and
    the first time from which every ``window_s`` running mean of Φ_s stays within ±``band`` of that
    level — None when the series is still moving at its end (its last two ``final_s`` / 2 halves differ
    by more than ``band`` / 2), since then the end is not a level to settle to."""
    t_s, phi = np.asarray(t_s, float), np.asarray(phi, float)
    if t_s.shape != phi.shape or t_s.size < 2 or t_s[-1] - t_s[0] < final_s + window_s:
        raise ValueError(f"need matching Φ_s samples spanning more than {final_s + window_s} s "
                         f"(got {t_s.size} samples over {t_s[-1] - t_s[0] if t_s.size else 0:.3g} s)")
    end = t_s[-1]
    tail = t_s >= end - final_s
    level = float(phi[tail].mean())
    halves = phi[tail & (t_s < end - final_s / 2)].mean(), phi[t_s >= end - final_s / 2].mean()
    if abs(halves[0] - halves[1]) > band / 2:
        return level, None
    csum = np.concatenate([[0.0], np.cumsum(phi)])
    starts = np.flatnonzero(t_s <= end - window_s)
    stops = np.searchsorted(t_s, t_s[starts] + window_s, side="right")
    means = (csum[stops] - csum[starts]) / (stops - starts)
    last_off = np.flatnonzero(np.abs(means - level) > band)
    i = 0 if last_off.size == 0 else last_off[-1] + 1
    return level, float(t_s[starts[i]]) if i < starts.size else None


def first_held(t_s, phi, level: float) -> float | None:
    """τ_m's criterion (twin.observables.MeltingDetector) at another level: Φ_s ≤ ``level`` held 2 s,
    undone above ``level`` + 0.2."""
    from twin.observables import MeltingDetector

    det = MeltingDetector(phi_liquid=level, phi_recover=min(level + 0.2, 1.0))
    for t, p in zip(t_s, phi, strict=True):
        det.update(float(t), float(p))
    return det.value_s


LIQUID_TAIL_HEADER = ("| run | Γ_f | real. | seed | kept to, s | τ_m, s | Φ_s ≤ 0.1 held, s | "
                      "Φ_s ≤ 0.05 held, s | liquid's Φ_s (last 2 s) | settled (±0.05, 1 s mean), s | "
                      "settled − τ_m, s |\n"
                      "|---|---|---|---|---|---|---|---|---|---|---|")


def liquid_tail_rows(runs: list[ReferenceRun], path=None) -> list[str]:
    """Per melted run whose Φ_s(t) the dataset keeps past τ_m: τ_m, the time Φ_s first reaches 0.1 and
    0.05 held as τ_m's criterion is, the liquid's level and when the running mean settles at it
    (Markdown rows of LIQUID_TAIL_HEADER). On the dataset's coarse grain (its meta ``grain_s``)."""
    def fmt(x):
        return "—" if x is None else f"{x:.2f}"

    out = []
    for r in runs:
        if not r.melted or r.series_to_s is None or r.series_to_s < r.tau_m_s + FINAL_S + WINDOW_S:
            continue
        t, phi = samples(r.id, "phi_s", path)
        if t.size < 2 or t[-1] - t[0] < FINAL_S + WINDOW_S:
            continue
        level, settle = settling(t, phi)
        delay = None if settle is None else settle - r.tau_m_s
        out.append(f"| {r.id} | {r.gamma_f:g} | {r.realization} | {r.seed} | {t[-1]:.1f} | "
                   f"{fmt(r.tau_m_s)} | {fmt(first_held(t, phi, 0.1))} | {fmt(first_held(t, phi, 0.05))} | "
                   f"{level:.3f} | "
                   f"{'not settled' if settle is None else fmt(settle)} | {fmt(delay)} |")
    return out


def settled_points(runs: list[ReferenceRun], path=None):
    """melting_points of ``runs`` with τ the time Φ_s settles at its liquid level (settling) in place of
    τ_m, where the dataset keeps a melted run's Φ_s long enough to tell; every other melted run counts
    as censored at its τ_m, for its layer settles no sooner than it melts. For fit_row(points=…)."""
    use = [r for r in runs if r.counted]
    g, tau, cens, horizon = melting_points(use)
    for i, r in enumerate(use):
        if cens[i]:
            continue
        settle = None
        if r.series_to_s is not None and r.series_to_s >= r.tau_m_s + FINAL_S + WINDOW_S:
            t, phi = samples(r.id, "phi_s", path)
            settle = settling(t, phi)[1]
        if settle is None:
            cens[i], horizon[i] = True, tau[i]
        else:
            tau[i] = max(settle, tau[i])
    return g, tau, cens, horizon


# one threshold over several settings
F_REF_HZ = 60.0  # the study's drive frequency
G = 9.81  # m/s²


def common_threshold_lines(groups: dict[str, list[ReferenceRun]], *, velocity: bool = False) -> list[str]:
    """One Γ_c, ν and σ over several groups of runs, each with its own time scale A
    (twin.fits.fit_common_threshold), beside each group's own fit, as Markdown list items.
    ``velocity``: pool by the peak plate velocity V = Γ g / (2π f) instead of Γ — each run's Γ_f
    replaced by Γ_60 = Γ_f · 60 Hz / f, the Γ of the same V at the study's 60 Hz."""
    from twin.fits import FitError, fit_common_threshold, fit_melting_time

    if len(groups) < 2:
        raise ValueError(f"a common threshold needs two or more groups of runs (got {len(groups)})")
    axis = "Γ_60" if velocity else "Γ_c"
    lines, g_all, tau_all, cens_all, label = [], [], [], [], []
    for name, runs in groups.items():
        use = [r for r in runs if r.counted]
        g, tau, cens, _ = melting_points(use)
        if velocity:
            g = g * F_REF_HZ / np.array([r.setting.f_hz for r in use], float)
        g_all.append(g)
        tau_all.append(tau)
        cens_all.append(cens)
        label += [name] * g.size
        try:
            own = fit_melting_time(g, tau, cens, compute_ci=("gamma_c",))
            lines.append(f"- {name} alone ({g.size} runs): {axis} = {own.gamma_c:.2f} "
                         f"{fmt_ci(own.ci['gamma_c'])}, ν = {own.nu:.2f}, A = {own.A:.2f} s, "
                         f"σ = {own.sigma:.2f}")
        except FitError as exc:
            lines.append(f"- {name} alone ({g.size} runs): no fit: {exc}")
    g, tau, cens = (np.concatenate(x) for x in (g_all, tau_all, cens_all))
    try:
        fit = fit_common_threshold(g, tau, cens, label)
    except FitError as exc:
        return lines + [f"- pooled: no fit: {exc}"]
    lr = "not computed" if fit.lr_p_value is None else f"{fit.lr_p_value:.3g}"
    v = ""
    if velocity:
        def plate(gamma_60):
            return None if gamma_60 is None else gamma_60 * G / (2 * math.pi * F_REF_HZ)
        v = f" (V_c = {plate(fit.gamma_c):.4f} m/s {fmt_ci(tuple(plate(b) for b in fit.ci['gamma_c']))})"
    lines.append(f"- pooled ({g.size} runs, shared {axis}, ν, σ): {axis} = {fit.gamma_c:.2f} "
                 f"{fmt_ci(fit.ci['gamma_c'])}{v}, ν = {fit.nu:.2f} {fmt_ci(fit.ci['nu'])}, "
                 f"σ = {fit.sigma:.2f}; A = " + ", ".join(f"{a:.2f} s ({name})" for name, a in fit.A.items())
                 + f"; sharing against the groups' own fits: likelihood-ratio p = {lr} (asymptotic)")
    return lines


COLORS = ("C0", "C3", "C2", "C1", "C4", "C5")


def plot_pools(out: Path | str, groups: dict[str, list[ReferenceRun]], title: str = "") -> Path:
    """τ_m(Γ_f) of several sets of runs in one PNG: each set's runs (melted: dots; not melted: ▲ at the
    bound), its censored fit with its 95 % band, and the bench's law. Needs matplotlib (the ``docs``
    extra)."""
    from twin.fits import FitError, fit_melting_time

    if not 1 <= len(groups) <= len(COLORS):
        raise ValueError(f"plot_pools draws 1 to {len(COLORS)} sets of runs (got {len(groups)})")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = EXPERIMENT
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    g_all, tau_all = [], []
    for (label, runs), color in zip(groups.items(), COLORS, strict=False):
        g, tau, cens, _ = melting_points(runs)
        if g.size == 0:
            continue
        g_all.append(g)
        tau_all.append(tau)
        ax.plot(g[~cens], tau[~cens], "o", color=color, alpha=0.8, label=f"{label}: melted ({(~cens).sum()})")
        ax.plot(g[cens], tau[cens], "^", color=color, mfc="none", ms=8,
                label=f"{label}: not melted, τ > bound ({cens.sum()})")
        try:
            fit = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu", "A"))
        except FitError:
            continue
        grid = np.linspace(max(fit.gamma_c + 0.01, g.min() - 0.1), g.max() + 0.05, 200)
        med, lo, hi = fit.curve(grid)
        ax.plot(grid, med, "-", color=color,
                label=f"{label}: fit {fit.A:.3g} (Γ_f − {fit.gamma_c:.3g})^−{fit.nu:.2g}")
        ax.fill_between(grid, lo, np.where(np.isfinite(hi), hi, np.nan), color=color, alpha=0.12)
    if not g_all:
        plt.close(fig)
        raise ValueError("plot_pools: none of the sets has a run a fit counts")
    g_all, tau_all = np.concatenate(g_all), np.concatenate(tau_all)
    grid = np.linspace(max(g_all.min() - 0.1, e["gamma_c"] + 0.02), g_all.max() + 0.05, 200)
    ax.plot(grid, e["A"] * (grid - e["gamma_c"]) ** -e["nu"], ":", color="0.4",
            label=f"bench: {e['A']:g} (Γ_f − {e['gamma_c']:g})^−{e['nu']:g}")
    ax.set_yscale("log")
    # a band whose Γ_c interval is open below runs to τ → ∞ near the threshold: keep the runs in view
    ax.set_ylim(tau_all.min() / 3, tau_all.max() * 10)
    ax.set(xlabel="Γ_f", ylabel="τ_m, s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper right")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# the report of a pool

RUN_HEADER = ("| id | Γ_f | real. | seed | duration, s | status | τ_m, s | N_c at end | τ_{N_c=1}, s | "
              "τ_{N_c=6}, s | wall, s |\n|---|---|---|---|---|---|---|---|---|---|---|")


def run_rows(runs: list[ReferenceRun]) -> list[str]:
    """One Markdown row of RUN_HEADER per run, by Γ_f and realization."""
    def cell(x, digits=4):
        return "—" if x is None else f"{x:.{digits}g}"

    def nc(r, k):
        known = r.tau_nc(k)
        return "—" if known is None else _fmt(*known)

    out = []
    for r in sorted(runs, key=lambda r: (r.gamma_f, r.realization, r.id)):
        tau = _fmt(r.tau_m_s, False) if r.melted else (_fmt(r.tau_m_bound_s, True) if r.counted else "—")
        status = (r.status if r.covered_s is None or r.status == "completed"
                  else f"{r.status} at {r.covered_s:g} s")
        out.append(f"| {r.id} | {r.gamma_f:g} | {r.realization} | {'—' if r.seed is None else r.seed} | "
                   f"{r.duration_s:g} | {status} | {tau} | {cell(r.n_c_end)} | {nc(r, 1)} | {nc(r, 6)} | "
                   f"{cell(r.wall_s)} |")
    return out


def report(pool: str, *, n_bootstrap: int = N_BOOTSTRAP, path=None) -> str:
    """A pool's report in Markdown: its setting(s), the fit of τ_m(Γ_f) and the bench-held tests, τ_m
    against the bench's law Γ_f by Γ_f, the first escapes against τ_m, and the run table."""
    runs = load(pool, path=path)
    labels = sorted({r.setting.label for r in runs})
    st = runs[0].setting
    counted = [r for r in runs if r.counted]
    parts = [f"# Reference twin runs: pool {pool}", "",
             f"Generated by `shakelab reference report {pool}` from the dataset "
             f"({(Path(path) if path else DATASET).name}).", "",
             f"- Setting: {'; '.join(labels)}; model `{st.model}`, preset `{st.preset}`, "
             f"dt = {st.dt_s:g} s, f = {st.f_hz:g} Hz, preparation {st.prep_s:g} s"
             + ("" if st.margin_d is None else f", box λ = {st.margin_d:g} d wider than the lattice"),
             "- Materials: " + ", ".join(f"{k} = {_value(v)}" for k, v in sorted(st.materials.items())),
             f"- Runs: {len(runs)}, {len(counted)} counted by the fits, "
             f"{sum(r.melted for r in counted)} melted",
             "", "## τ_m(Γ_f): censored fit and the bench's law held", "", FIT_HEADER,
             fit_row(pool, runs, n_bootstrap=n_bootstrap), "",
             "## τ_m against the bench's law, Γ_f by Γ_f", "", BENCH_RATIO_HEADER,
             *bench_ratio_rows(pool, runs)]
    escapes = first_escape_rows(pool, runs)
    if escapes:
        parts += ["", "## First escapes against τ_m", "", FIRST_ESCAPE_HEADER, *escapes]
    tail = liquid_tail_rows(runs, path)
    if tail:
        parts += ["", "## Φ_s after τ_m", "", LIQUID_TAIL_HEADER, *tail]
    parts += ["", "## Runs", "", RUN_HEADER, *run_rows(runs), ""]
    return "\n".join(parts)
