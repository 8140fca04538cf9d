"""``shakelab calibrate``: an Optuna study that searches the twin's material parameters against a target.

    space = load_space("space.toml")
    config = CalibrationConfig(space=space.to_dict(), lattice=30, stages=3)
    study = open_study(url, "contacts", config)                 # or open_study(url, "contacts") to resume
    with Store(engine) as store, sweep_client() as client:
        run_study(study, SweepEvaluator(store, data_dir, client, study), budget=40)

**The space** (a TOML or JSON file, :func:`load_space`) names ``twin.scene.Materials`` fields, each
searched over a range (``low``, ``high``, ``scale = "log"`` or ``"linear"``), chosen among ``choices``
(a boolean field: ``[true, false]``), or fixed (``[fixed]``)::

    [parameters.k_n]
    low = 1.2e4
    high = 9.6e4
    scale = "log"

    [parameters.restitution_cube]
    low = 0.5
    high = 0.99

    [fixed]
    kt_over_kn = 0.004

Every range must lie inside the parameter's physical range, :data:`PHYSICAL_RANGES` (those that
twin.scene.Materials enforces, and, where it asks only for a positive number, a range that keeps the
twin's step and contacts sane); a field without one can only be fixed or, if boolean, chosen.

**A trial is a sweep** (server/sweep.py) per stage, its runs ordinary twin runs of the store, each
tagged with a ``calibration`` event ({study, trial, stage}). The stages cost more and more; after each
the trial reports its loss to Optuna, whose median pruner stops a trial already far off:

1. the first escapes: τ_1, τ_6 at the target's highest Γ_f and the one two steps below (4.2, 3.9 for
   the bench), each run as long as ``duration_scale`` × the target's τ_6;
2. adds the next Γ_f two steps below (3.6) and the ratio τ_6 / τ_m: runs at those three Γ_f until they
   melt (or ``duration_scale`` × the target's τ_m);
3. the melting time τ_m at every Γ_f of the target (3.45 … 4.2), and the censored fit of twin.fits
   (Γ_c and ν with their intervals, recorded with the trial).

A run's τ_k is its k-th escape event (as ``GET /api/fits/melting-time?n_c=k`` takes it), censored at the
time the run covered when it has fewer; τ_m is the run's (a lower bound when it did not melt). The loss
is twin.calibration_loss's: the mean squared log gap between the trial's median intervals and the
target's, with the peak height's term at each Γ_f of the first escapes (how near a setting that loses
no cube came to losing one). The **target** is the bench's laws (twin.bench_laws) on
twin.bench_laws.CALIBRATION_GAMMA_F, or ``store:SWEEP``, the runs of a sweep in the store (a lab's own
bench runs, or twin runs).

**Storage.** The study is Optuna's RDB storage in the service's own database (its tables beside the
run store's; see server/database.py for the version tables). The calibration's settings are the
study's user attribute ``shakelab``, so ``--resume NAME`` needs nothing else. A trial's stage results,
materials and failure reason are its user attributes.

**Interruptions.** Ctrl-C, ``CalibrationControl.stop`` (REST) or SIGTERM stop the running sweep (its
runs checkpoint, ``interrupted``); the trial is recorded failed (``interrupted``) and the same
parameters are queued again, so the next start resumes its sweeps from their checkpoints (a sweep's
name is derived from the study, the stage and the parameters). A process killed outright stops its
trial's heartbeat; the next start of the study fails it and queues it again the same way
(Optuna's RetryFailedTrialCallback). A trial whose run fails (``NumericalInstability``, say) is
recorded failed with the run's error as its reason, and the study goes on.

Units: times in s of simulated time after the quench; Γ dimensionless; materials SI (twin.scene).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import threading
import time
import typing
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from server.sweep import SweepControl, SweepError, SweepSpec, run_files, run_sweep, sweep_names, sweep_runs
from twin.calibration_loss import LogInterval, loss, median_interval, ratio_interval, terms

log = logging.getLogger("shakelab.calibrate")


class CalibrationError(ValueError):
    """A calibration that cannot start: the message names what was wrong and what is allowed."""


class TrialFailed(RuntimeError):
    """A trial whose run failed (NumericalInstability, …): recorded failed with the reason; the study
    goes on."""


class StudyStopped(RuntimeError):
    """The study was stopped (Ctrl-C, REST stop, SIGTERM) during a trial; it resumes at its next start."""


# ------------------------------------------------------------------ the space ------------------------

PHYSICAL_RANGES: dict[str, tuple[float, float, str]] = {
    "side_m": (1e-3, 5e-2, "cube side d, m"),
    "mass_kg": (1e-5, 1e-2, "cube mass m, kg"),
    "rounding": (0.01, 0.45, "r_s / d (Materials allows 0.01 … 0.45)"),
    "k_n": (1e2, 1e7, "N/m (positive; the step shrinks as 1/√k_n)"),
    "kt_over_kn": (1e-4, 1.0, "k_t / k_n (positive; k_t above k_n is not a contact)"),
    "kt_over_kn_wall": (1e-4, 1.0, "k_t / k_n of the planes (positive)"),
    "restitution_wall": (0.05, 1.0, "ε (Materials allows 0.05 … 1)"),
    "restitution_cube": (0.05, 1.0, "ε (Materials allows 0.05 … 1)"),
    "friction_wall": (0.0, 5.0, "μ (Materials allows 0 … 5)"),
    "friction_cube": (0.0, 5.0, "μ (Materials allows 0 … 5)"),
    "wall_contacts_flat": (1, 64, "contacts in parallel, an integer ≥ 1"),
    "cube_contacts_face": (1, 64, "contacts in parallel, an integer ≥ 1"),
}
"""The physical range of every searchable twin.scene.Materials field: (low, high, what it is). A Materials
field not here (a boolean switch, say) can be fixed, or chosen among ``choices`` if boolean."""

SCALES = ("linear", "log")
NAME_PATTERN = r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,39}$"
"""A study's name: 1 … 40 ASCII letters, digits, '-', '_', '.', not beginning with '.' (it prefixes its
sweeps' names)."""


def materials_fields() -> dict[str, type]:
    """{field name: its type (float, int, bool; Optional unwrapped)} of twin.scene.Materials."""
    from twin.scene import Materials

    hints = typing.get_type_hints(Materials)
    out = {}
    for name in Materials.__dataclass_fields__:
        tp = hints.get(name, float)
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        out[name] = args[0] if args else tp
    return out


@dataclass(frozen=True)
class Param:
    """One searched parameter: a range (``low`` … ``high``, ``log`` or linear; integers for an int field)
    or ``choices``."""

    name: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple | None = None

    def suggest(self, trial):
        if self.choices is not None:
            return trial.suggest_categorical(self.name, list(self.choices))
        if self.integer:
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.name, float(self.low), float(self.high), log=self.log)

    def distribution(self):
        import optuna

        if self.choices is not None:
            return optuna.distributions.CategoricalDistribution(list(self.choices))
        if self.integer:
            return optuna.distributions.IntDistribution(int(self.low), int(self.high), log=self.log)
        return optuna.distributions.FloatDistribution(float(self.low), float(self.high), log=self.log)

    def to_dict(self) -> dict:
        if self.choices is not None:
            return {"choices": list(self.choices)}
        return {"low": self.low, "high": self.high, "scale": "log" if self.log else "linear"}


@dataclass(frozen=True)
class Space:
    """What a study searches (``params``) and what it holds fixed (``fixed``): twin.scene.Materials fields."""

    params: tuple[Param, ...]
    fixed: dict = field(default_factory=dict)

    def suggest(self, trial) -> dict:
        """The trial's materials: its suggested values and the fixed ones."""
        return {**self.fixed, **{p.name: p.suggest(trial) for p in self.params}}

    def to_dict(self) -> dict:
        return {"parameters": {p.name: p.to_dict() for p in self.params}, "fixed": dict(self.fixed)}

    @classmethod
    def from_dict(cls, data, source: str = "space") -> Space:
        return parse_space(data, source)


def load_space(path) -> Space:
    """The space of a TOML (``.toml``) or JSON file; CalibrationError (one line) when it cannot be used."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"space file {path}: cannot be read ({exc.strerror or exc})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            import tomllib

            data = tomllib.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
        raise CalibrationError(f"space file {path}: not valid {kind}: {' '.join(str(exc).split())}") from None
    return parse_space(data, f"space file {path}")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def parse_space(data, source: str = "space") -> Space:
    """A Space from its dict form ({"parameters": {name: {low, high, scale} | {choices}}, "fixed": {…}}),
    each range checked against :data:`PHYSICAL_RANGES` and the whole against twin.scene.Materials."""
    if not isinstance(data, Mapping):
        raise CalibrationError(f"{source}: must be a table with [parameters.NAME] entries (and [fixed])")
    extra = sorted(set(data) - {"parameters", "fixed"})
    if extra:
        raise CalibrationError(f"{source}: unknown sections {extra}; allowed: parameters, fixed")
    params_in, fixed = data.get("parameters", {}), data.get("fixed", {})
    if not isinstance(params_in, Mapping) or not isinstance(fixed, Mapping):
        raise CalibrationError(f"{source}: 'parameters' and 'fixed' must be tables of Materials fields")
    if not params_in:
        raise CalibrationError(f"{source}: no parameters to search; add a [parameters.NAME] table with "
                               "low and high (e.g. [parameters.k_n] low = 1.2e4, high = 9.6e4)")
    fields = materials_fields()
    known = ", ".join(sorted(fields))
    for name in [*params_in, *fixed]:
        if name not in fields:
            raise CalibrationError(f"{source}: {name!r} is not a twin.scene.Materials field; known: {known}")
    both = sorted(set(params_in) & set(fixed))
    if both:
        raise CalibrationError(f"{source}: {both} both searched and fixed; keep each in one place")
    params = []
    for name, spec in params_in.items():
        params.append(_param(name, spec, fields[name], source))
    fixed_out = {}
    for name, value in fixed.items():
        tp = fields[name]
        if tp is bool:
            if not isinstance(value, bool):
                raise CalibrationError(f"{source}: fixed {name} = {value!r}: must be true or false")
        elif value is None:
            from twin.scene import Materials

            if Materials.__dataclass_fields__[name].default is not None:
                raise CalibrationError(f"{source}: fixed {name}: needs a number (no null)")
        elif not _number(value) or (tp is int and int(value) != value):
            raise CalibrationError(f"{source}: fixed {name} = {value!r}: must be {_kind(tp)}")
        elif name in PHYSICAL_RANGES:
            lo, hi, what = PHYSICAL_RANGES[name]
            if not lo <= value <= hi:
                raise CalibrationError(f"{source}: fixed {name} = {value!r} is outside its physical range "
                                       f"{lo:g} … {hi:g} ({what})")
        fixed_out[name] = int(value) if tp is int and value is not None else value
    space = Space(tuple(params), fixed_out)
    _check_materials(space, source)
    return space


def _kind(tp) -> str:
    return {bool: "true or false", int: "an integer"}.get(tp, "a finite number")


def _param(name: str, spec, tp, source: str) -> Param:
    where = f"{source}: parameters.{name}"
    if not isinstance(spec, Mapping):
        raise CalibrationError(f"{where}: must be a table with low and high (or choices)")
    allowed = {"low", "high", "scale", "choices"}
    extra = sorted(set(spec) - allowed)
    if extra:
        raise CalibrationError(f"{where}: unknown keys {extra}; allowed: low, high, scale (log|linear), "
                               "choices")
    if "choices" in spec:
        choices = spec["choices"]
        if set(spec) != {"choices"}:
            raise CalibrationError(f"{where}: give either choices or low/high, not both")
        if not isinstance(choices, list) or len(choices) < 2 or len(set(map(repr, choices))) != len(choices):
            raise CalibrationError(f"{where}: choices must be a list of at least two distinct values")
        if tp is bool and not all(isinstance(c, bool) for c in choices):
            raise CalibrationError(f"{where}: {name} is a boolean; choices must be true/false")
        if tp is not bool:
            if not all(_number(c) for c in choices):
                raise CalibrationError(f"{where}: choices must be numbers")
            _in_range(name, min(choices), max(choices), where)
        return Param(name, choices=tuple(choices))
    if tp is bool:
        raise CalibrationError(f"{where}: {name} is a boolean; give choices = [true, false] or fix it")
    if name not in PHYSICAL_RANGES:
        raise CalibrationError(f"{where}: {name} has no physical range to search in; fix it under [fixed] "
                               f"(searchable: {', '.join(PHYSICAL_RANGES)})")
    if "low" not in spec or "high" not in spec:
        raise CalibrationError(f"{where}: needs low and high (and scale = \"log\" or \"linear\")")
    low, high, scale = spec["low"], spec["high"], spec.get("scale", "linear")
    if not (_number(low) and _number(high)):
        raise CalibrationError(f"{where}: low = {low!r}, high = {high!r}: must be finite numbers")
    if not low < high:
        raise CalibrationError(f"{where}: low = {low!r} must be below high = {high!r} (to hold it, put it "
                               "under [fixed])")
    if scale not in SCALES:
        raise CalibrationError(f"{where}: scale = {scale!r}; allowed: log, linear")
    if scale == "log" and low <= 0:
        raise CalibrationError(f"{where}: a log scale needs low > 0, got {low!r}")
    integer = tp is int
    if integer and (int(low) != low or int(high) != high):
        raise CalibrationError(f"{where}: {name} is an integer; low and high must be integers")
    _in_range(name, low, high, where)
    return Param(name, float(low) if not integer else int(low), float(high) if not integer else int(high),
                 log=scale == "log", integer=integer)


def _in_range(name: str, low, high, where: str) -> None:
    lo, hi, what = PHYSICAL_RANGES[name]
    if low < lo or high > hi:
        raise CalibrationError(f"{where}: {low:g} … {high:g} is outside its physical range {lo:g} … {hi:g} "
                               f"({what})")


def _check_materials(space: Space, source: str) -> None:
    """Materials must accept the space's corners (ranges are checked one by one above; this catches
    what Materials checks of the whole)."""
    from twin.scene import Materials

    for corner in ("low", "high"):
        values = dict(space.fixed)
        for p in space.params:
            values[p.name] = p.choices[0 if corner == "low" else -1] if p.choices else getattr(p, corner)
        try:
            Materials(**values)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{source}: at the {corner} corner of the space: {exc}") from None


# ------------------------------------------------------------------ the target -----------------------

TAUS = {"tau_1": 1, "tau_6": 6}
"""The escape times a calibration compares: τ_k is the k-th escape."""


def bench_target(gamma_f=None) -> dict:
    """The bench's laws (twin.bench_laws) as points at each Γ_f (default CALIBRATION_GAMMA_F)."""
    from twin.bench_laws import CALIBRATION_GAMMA_F, TAU_M, TAU_NC

    grid = tuple(gamma_f or CALIBRATION_GAMMA_F)
    out: dict[str, dict] = {"tau_1": {}, "tau_6": {}, "tau_m": {}, "ratio_6m": {}}
    for g in grid:
        out["tau_1"][g] = LogInterval.point(TAU_NC[1].at(g))
        out["tau_6"][g] = LogInterval.point(TAU_NC[6].at(g))
        out["tau_m"][g] = LogInterval.point(TAU_M.at(g))
        out["ratio_6m"][g] = ratio_interval(out["tau_6"][g], out["tau_m"][g])
    return with_escape_heights(out)


def with_escape_heights(target: dict) -> dict:
    """``target`` with its peak heights: at least the escape height where its cubes leave the layer
    (τ_1 measured), anything where they do not (τ_1 only a bound)."""
    from twin.observables import ESCAPE_HEIGHT_D

    target["peak_height"] = {g: LogInterval.at_least(ESCAPE_HEIGHT_D) if t.exact
                             else LogInterval(-math.inf, math.inf) for g, t in target["tau_1"].items()}
    return target


def run_times(store, run) -> dict:
    """{"tau_1", "tau_6", "tau_m": (t_s, censored)} of one finished run (None where it has no value):
    τ_k its k-th escape, censored at the time it covered; τ_m its melting time or lower bound."""
    covered = float((run.progress or {}).get("t_s") or run.tau_m_lower_s or run.duration)
    escapes = sorted(e.t_s for e in store.read_events(run.id)
                     if e.kind == "cube_escaped" and e.t_s is not None)
    out = {}
    for obs, k in TAUS.items():
        out[obs] = (float(escapes[k - 1]), False) if len(escapes) >= k else (max(covered, 1e-9), True)
    if run.tau_m_s is not None:
        out["tau_m"] = (float(run.tau_m_s), False)
    elif run.tau_m_lower_s is not None:
        out["tau_m"] = (max(float(run.tau_m_lower_s), 1e-9), True)
    else:
        out["tau_m"] = (max(covered, 1e-9), True)
    return out


def measure(points: list[dict], with_tau_m: bool = True) -> dict:
    """Median intervals per observable and Γ_f over ``points`` ({gamma_f, times: run_times(), tau_m:
    bool — whether the run counts for τ_m, peak_height_d: the run's peak height in d, if known});
    ratio_6m where τ_6 and τ_m both are; peak_height the highest of the runs' (a Γ_f none of whose
    runs has one says nothing of it: any height)."""
    by: dict[str, dict[float, list]] = {}
    peaks: dict[float, float | None] = {}
    for p in points:
        g = round(float(p["gamma_f"]), 9)
        h = p.get("peak_height_d")
        peaks[g] = peaks.get(g) if h is None else max(h, peaks.get(g) or 0.0)
        for obs, tc in p["times"].items():
            if obs == "tau_m" and not (with_tau_m and p.get("tau_m", True)):
                continue
            by.setdefault(obs, {}).setdefault(g, []).append(tc)
    out: dict[str, dict] = {}
    for obs, per_g in by.items():
        out[obs] = {g: median_interval([t for t, _ in v], [c for _, c in v])
                    for g, v in sorted(per_g.items())}
    out["ratio_6m"] = {g: ratio_interval(out["tau_6"][g], m) for g, m in out.get("tau_m", {}).items()
                       if g in out.get("tau_6", {})}
    out["peak_height"] = {g: LogInterval.point(h) if h else LogInterval(-math.inf, math.inf)
                          for g, h in sorted(peaks.items())}
    return out


def store_target(store, sweep: str) -> dict:
    """The τ_1, τ_6, τ_m (and ratio) of the finished runs of sweep ``sweep`` in the store."""
    runs = sweep_runs(store, sweep)
    if not runs:
        known = ", ".join(sweep_names(store)) or "none"
        raise CalibrationError(f"--target store:{sweep}: no sweep named {sweep!r} in the store; "
                               f"known: {known}")
    points = [{"gamma_f": r.gamma_f, "times": run_times(store, r)} for r, _ in runs
              if r.status in ("completed", "aborted", "interrupted")]
    if not points:
        raise CalibrationError(f"--target store:{sweep}: none of its {len(runs)} runs is finished")
    return with_escape_heights(measure(points))


def target_to_dict(target: Mapping) -> dict:
    return {obs: {f"{g:g}": v.to_dict() for g, v in per.items()} for obs, per in target.items()}


def target_from_dict(data: Mapping) -> dict:
    return {obs: {float(g): LogInterval.from_dict(v) for g, v in per.items()} for obs, per in data.items()}


def resolve_target(store, text: str) -> dict:
    """``bench`` or ``store:SWEEP`` as the target's intervals."""
    if text == "bench":
        return bench_target()
    if text.startswith("store:") and text[6:]:
        return store_target(store, text[6:])
    raise CalibrationError(f"--target {text!r}: allowed bench (the bench's laws) or store:SWEEP (a sweep's "
                           "runs in the store)")


# ------------------------------------------------------------------ the stages -----------------------

@dataclass(frozen=True)
class Stage:
    """One stage: the Γ_f its sweep runs, how long, and the loss terms (observable, Γ_f) it has by then."""

    number: int
    gamma_f: tuple[float, ...]
    duration_s: float
    until_melted: bool
    wanted: tuple[tuple[str, float], ...]

    @property
    def escapes_measured(self) -> int:
        """The largest k of the τ_k this stage measures (a run of a stage that does not go on to its melting
        can stop at that escape)."""
        return max((int(obs[4:]) for obs, _ in self.wanted if obs.startswith("tau_") and obs[4:].isdigit()),
                   default=0)

    def to_dict(self) -> dict:
        return {"number": self.number, "gamma_f": list(self.gamma_f), "duration_s": self.duration_s,
                "until_melted": self.until_melted, "wanted": [list(w) for w in self.wanted]}


def _longest(target: Mapping, obs: str, gammas) -> float:
    """The target's longest time of ``obs`` over ``gammas``, s (an interval's upper end, else its lower)."""
    longest = 0.0
    for g in gammas:
        lo, hi = target[obs][g].seconds()
        longest = max(longest, hi if hi is not None else lo)
    return longest


def plan_stages(target: Mapping, stages: int, duration_scale: float) -> list[Stage]:
    """The stages 1 … ``stages`` on the target's Γ_f (descending g₀ > g₁ > …): stage 1 at g₀ and g₂,
    stage 2 adds g₄ (4.2, 3.9, then 3.6 on the bench's grid), stage 3 every Γ_f."""
    from server.schemas import DURATION_MAX_S

    grid = sorted(target["tau_1"], reverse=True)
    every_other = grid[::2]
    s1 = tuple(every_other[:2])
    s2 = tuple(every_other[:3])
    rest = tuple(g for g in grid if g not in s2)

    def duration(obs, gammas):
        return min(DURATION_MAX_S, round(duration_scale * _longest(target, obs, gammas), 3))

    w1 = tuple((obs, g) for g in s1 for obs in ("tau_1", "tau_6", "peak_height"))
    out = [Stage(1, tuple(sorted(s1)), duration("tau_6", s1), False, w1)]
    if stages >= 2:
        w2 = w1 + tuple((obs, g) for g in s2 if g not in s1 for obs in ("tau_1", "tau_6", "peak_height")) \
            + tuple(("ratio_6m", g) for g in s2)
        out.append(Stage(2, tuple(sorted(s2)), duration("tau_m", s2), True, w2))
    if stages >= 3:
        w3 = out[-1].wanted + tuple(("tau_m", g) for g in sorted(grid))
        if rest:
            out.append(Stage(3, tuple(sorted(rest)), duration("tau_m", rest), True, w3))
        else:
            out.append(Stage(3, (), 0.0, True, w3))
    return out


# ------------------------------------------------------------------ the configuration ----------------

STAGES_MAX = 3


@dataclass(frozen=True)
class CalibrationConfig:
    """A study's settings (stored with it; a resume takes them from there).

    space           Space.to_dict()
    stages          how many stages a trial runs (1 … 3)
    lattice         cubes per side of every run (the bench's 30)
    realizations    runs per Γ_f and stage
    target          "bench" or "store:SWEEP"
    duration_scale  a stage's runs go this many times the target's longest time they measure
    model, preset, seed   of the runs (the sweeps' fields)
    gamma0, f0_hz, prep_s, f_hz   the runs' protocol: prep_s at Γ₀ (f0_hz), then Γ_f at f_hz. The
                    default is the bench's own (5 s at 1.68 and 125 Hz, then 78 Hz), the protocol its
                    laws were measured with; a target measured otherwise needs its own
    pruner_startup  trials completed before the median pruner prunes
    sampler_seed    the TPE sampler's seed (None: random, so that two processes do not repeat each other)
    """

    space: dict
    stages: int = 3
    lattice: int = 30
    realizations: int = 3
    target: str = "bench"
    duration_scale: float = 3.0
    model: str = "spherocube"
    preset: str = "standard"
    seed: int = 0
    gamma0: float = 1.68
    f0_hz: float = 125.0
    prep_s: float = 5.0
    f_hz: float = 78.0
    pruner_startup: int = 4
    sampler_seed: int | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.stages, int) and 1 <= self.stages <= STAGES_MAX):
            raise CalibrationError(f"--stages {self.stages!r}: allowed 1 … {STAGES_MAX}")
        if not (isinstance(self.realizations, int) and 1 <= self.realizations <= 100):
            raise CalibrationError(f"--realizations {self.realizations!r}: allowed 1 … 100")
        if not (_number(self.duration_scale) and 0 < self.duration_scale <= 100):
            raise CalibrationError(f"--duration-scale {self.duration_scale!r}: allowed 0 < x ≤ 100")
        if not (isinstance(self.pruner_startup, int) and 0 <= self.pruner_startup <= 1000):
            raise CalibrationError(f"pruner_startup={self.pruner_startup!r}: allowed 0 … 1000")
        parse_space(self.space)
        try:  # the runs' own checks (lattice, model, preset, seed), once, before any trial
            SweepSpec(gamma_f=(4.0,), realizations=1, lattice=self.lattice, model=self.model,
                      preset=self.preset, seed=self.seed, duration_s=1.0, **self.protocol)
        except SweepError as exc:
            raise CalibrationError(str(exc)) from None

    @property
    def protocol(self) -> dict:
        """The runs' protocol as SweepSpec fields."""
        return {"gamma0": self.gamma0, "f0_hz": self.f0_hz, "prep_s": self.prep_s, "f_hz": self.f_hz}

    @property
    def space_obj(self) -> Space:
        return parse_space(self.space)

    def to_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------ the study -------------------------

ATTR_CONFIG = "shakelab"
ATTR_TARGET = "shakelab_target"
HEARTBEAT_S = 60
GRACE_S = 240


def check_study_name(name: str) -> str:
    if not isinstance(name, str) or re.fullmatch(NAME_PATTERN, name) is None:
        raise CalibrationError(f"--name {name!r}: 1 … 40 ASCII letters, digits, '-', '_', '.', not beginning "
                               "with '.'")
    return name


def storage(url: str):
    """Optuna's RDB storage on the store's database URL, with heartbeats (a killed process's trial is
    failed and queued again at the next start)."""
    import warnings

    import optuna
    from optuna.storages import RDBStorage

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    kwargs = {"connect_args": {"timeout": 30.0}} if url.startswith("sqlite") else {"pool_pre_ping": True}
    with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna's words, stable since 2.8
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        try:  # Optuna ≥ 4.9
            from optuna.storages import RetryHeartbeatStaleTrialCallback as Retry

            retry = {"heartbeat_stale_trial_callback": Retry(max_retry=3)}
        except ImportError:
            from optuna.storages import RetryFailedTrialCallback as Retry

            retry = {"failed_trial_callback": Retry(max_retry=3)}
        return RDBStorage(url, engine_kwargs=kwargs, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S,
                          **retry)


def study_names(url_or_storage) -> list[str]:
    import optuna

    st = storage(url_or_storage) if isinstance(url_or_storage, str) else url_or_storage
    return [s.study_name for s in optuna.get_all_study_summaries(st, include_best_trial=False)
            if ATTR_CONFIG in s.user_attrs]


def _sampler_pruner(config: CalibrationConfig):
    import optuna

    sampler = optuna.samplers.TPESampler(multivariate=True, seed=config.sampler_seed,
                                         n_startup_trials=max(2, config.pruner_startup))
    pruner = optuna.pruners.MedianPruner(n_startup_trials=config.pruner_startup, n_warmup_steps=0)
    return sampler, pruner


def open_study(url_or_storage, name: str, config: CalibrationConfig | None = None,
               target: Mapping | None = None):
    """The study ``name``: created with ``config`` and ``target`` (the target's intervals), or, with
    ``config`` None, loaded to resume (CalibrationError naming the known studies if there is none).
    Creating a study whose name exists is refused: resume it, or choose another name."""
    import optuna

    check_study_name(name)
    st = storage(url_or_storage) if isinstance(url_or_storage, str) else url_or_storage
    known = study_names(st)
    if config is None:
        if name not in known:
            raise CalibrationError(f"--resume {name}: no calibration study named {name!r}; known: "
                                   f"{', '.join(known) or 'none'}")
        config = CalibrationConfig(**optuna.load_study(study_name=name, storage=st).user_attrs[ATTR_CONFIG])
        sampler, pruner = _sampler_pruner(config)
        return optuna.load_study(study_name=name, storage=st, sampler=sampler, pruner=pruner)
    if name in known or name in [s.study_name for s in optuna.get_all_study_summaries(st, False)]:
        raise CalibrationError(f"--name {name}: a study of that name exists; resume it with --resume {name}, "
                               "or choose another name")
    sampler, pruner = _sampler_pruner(config)
    study = optuna.create_study(study_name=name, storage=st, sampler=sampler, pruner=pruner,
                                direction="minimize")
    study.set_user_attr(ATTR_CONFIG, config.to_dict())
    if target is not None:
        study.set_user_attr(ATTR_TARGET, target_to_dict(target))
    return study


def study_config(study) -> CalibrationConfig:
    return CalibrationConfig(**study.user_attrs[ATTR_CONFIG])


def study_target(study) -> dict:
    target = target_from_dict(study.user_attrs[ATTR_TARGET])
    return target if "peak_height" in target else with_escape_heights(target)


@dataclass
class StageResult:
    """What one stage of a trial measured: its loss and terms, or the failure that ended it."""

    loss: float | None
    terms: list[dict] = field(default_factory=list)
    sweep: str | None = None
    runs: list[int] = field(default_factory=list)
    failure: str | None = None
    fit: dict | None = None
    wall_s: float = 0.0
    peak_height_d: dict[str, float] = field(default_factory=dict)
    """Γ_f → the highest any cube of the stage's runs got above its local base of the layer after the
    quench, in d (twin.observables.peak_height): how near a censored trial came to its first escape."""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TrialContext:
    """Who asks an evaluator for a stage: the study, the trial's number and its materials."""

    study: str
    trial: int
    materials: dict


Evaluator = Callable[[TrialContext, Stage], StageResult]


class CalibrationControl:
    """Stops a running study from another thread (REST, signal): the trial's sweep stops and
    checkpoints, the trial is queued again for the next start."""

    def __init__(self) -> None:
        self.stopped = threading.Event()
        self.sweep = SweepControl()

    def stop(self) -> None:
        self.stopped.set()
        self.sweep.stop()


def _retried(study) -> set[int]:
    """Numbers of the failed trials that were queued again (interrupted, or stale after a kill)."""
    out = set()
    for t in study.get_trials(deepcopy=False):
        if "retry_of" in t.user_attrs:  # queued again after Ctrl-C or a stop
            out.add(int(t.user_attrs["retry_of"]))
        if "failed_trial" in t.system_attrs:  # queued again by the heartbeat's retry callback
            out.add(int(t.system_attrs["failed_trial"]))
    return out


def fail_beatless(study) -> list[int]:
    """Fail, and queue again, the RUNNING trials that never stored a heartbeat and started more than
    GRACE_S ago: a process killed before its trial's first beat leaves a trial that Optuna's stale-trial
    check cannot see (it looks only at trials with a beat). A live trial stores its first beat within
    milliseconds of starting, so the grace period keeps other machines' trials safe. Returns their
    numbers."""
    import datetime

    import optuna
    import sqlalchemy
    from optuna.trial import TrialState

    running = [t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
               if t.datetime_start is not None
               and (datetime.datetime.now() - t.datetime_start).total_seconds() > GRACE_S]
    if not running:
        return []
    st = study._storage
    engine = getattr(st, "_backend", st).engine  # Optuna wraps its RDBStorage in a cache
    with engine.connect() as conn:
        beating = {row[0] for row in conn.execute(
            sqlalchemy.text("SELECT trial_id FROM trial_heartbeats WHERE trial_id IN :ids")
            .bindparams(sqlalchemy.bindparam("ids", expanding=True)),
            {"ids": [t._trial_id for t in running]})}
    failed = []
    for t in running:
        if t._trial_id in beating:
            continue  # Optuna's own check fails it once its beats stop
        try:
            st.set_trial_user_attr(t._trial_id, "fail_reason", "its process died before its first "
                                   "heartbeat; queued again")
            st.set_trial_state_values(t._trial_id, state=TrialState.FAIL)
        except optuna.exceptions.UpdateFinishedTrialError:  # another process got there first
            continue
        study.enqueue_trial(t.params, user_attrs={"retry_of": t.number}, skip_if_exists=False)
        failed.append(t.number)
    return failed


def trials_done(study) -> int:
    """Trials that count against the budget: complete, pruned, or failed on their own (a trial that was
    interrupted and queued again does not count)."""
    from optuna.trial import TrialState

    retried = _retried(study)
    return sum(1 for t in study.get_trials(deepcopy=False)
               if t.state in (TrialState.COMPLETE, TrialState.PRUNED)
               or (t.state == TrialState.FAIL and t.number not in retried))


def make_objective(study, evaluator: Evaluator, control: CalibrationControl | None = None,
                   on_stage: Callable[[int, Stage, StageResult], None] | None = None):
    """The Optuna objective of a study: the space's materials, then the stages, each reported."""
    import optuna

    config = study_config(study)
    target = study_target(study)
    space = config.space_obj
    stages = plan_stages(target, config.stages, config.duration_scale)

    def objective(trial) -> float:
        materials = space.suggest(trial)
        trial.set_user_attr("materials", materials)
        ctx = TrialContext(study.study_name, trial.number, materials)
        result = None
        for stage in stages:
            try:
                result = evaluator(ctx, stage)
                if control is not None and control.stopped.is_set():
                    raise StudyStopped("the study was stopped")
            except (KeyboardInterrupt, StudyStopped):
                trial.set_user_attr("interrupted", True)
                trial.set_user_attr("fail_reason", f"interrupted at stage {stage.number}; queued again")
                study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number},
                                    skip_if_exists=False)
                raise
            trial.set_user_attr(f"stage_{stage.number}", result.to_dict())
            trial.set_user_attr("stage_reached", stage.number)
            if on_stage is not None:
                on_stage(trial.number, stage, result)
            if result.failure is not None:
                trial.set_user_attr("fail_reason", result.failure)
                raise TrialFailed(result.failure)
            if stage.number < stages[-1].number:
                trial.report(result.loss, stage.number)
                if trial.should_prune():
                    trial.set_user_attr("pruned_at", stage.number)
                    raise optuna.TrialPruned(f"stage {stage.number}: loss {result.loss:.3g}")
        return float(result.loss)

    return objective, stages


@dataclass
class StudyOutcome:
    name: str
    done: int
    budget: int
    stopped: bool = False
    best: dict | None = None
    wall_s: float = 0.0


def run_study(study, evaluator: Evaluator, budget: int, *, control: CalibrationControl | None = None,
              progress: bool = True, on_trial: Callable[[dict], None] | None = None) -> StudyOutcome:
    """Run trials until the study holds ``budget`` of them (complete, pruned or failed on their own);
    a resumed study continues its count. KeyboardInterrupt leaves it resumable and is raised again."""
    if not (isinstance(budget, int) and 1 <= budget <= 10000):
        raise CalibrationError(f"--budget {budget!r}: allowed 1 … 10000 trials")
    t0 = time.perf_counter()
    control = control or CalibrationControl()
    bar = None
    stage_note = {}

    def on_stage(number, stage, result):
        stage_note.update(trial=number, stage=stage.number, loss=result.loss)
        if bar is not None:
            bar.set_postfix_str(_postfix(study, stage_note), refresh=True)

    objective, _ = make_objective(study, evaluator, control, on_stage)
    fail_beatless(study)
    done = trials_done(study)
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=budget, initial=min(done, budget), unit="trial", desc=study.study_name,
                   dynamic_ncols=True)
    stopped = False
    try:
        while done < budget and not control.stopped.is_set():
            try:
                study.optimize(objective, n_trials=1, catch=(TrialFailed,), gc_after_trial=False)
            except StudyStopped:
                stopped = True
                break
            now = trials_done(study)
            if bar is not None:
                bar.update(max(0, min(now, budget) - bar.n))
                bar.set_postfix_str(_postfix(study, stage_note), refresh=True)
            if on_trial is not None:
                on_trial(trial_row(study.trials[-1]))
            done = now
    finally:
        if bar is not None:
            bar.close()
    return StudyOutcome(study.study_name, trials_done(study), budget, stopped or control.stopped.is_set(),
                        best_trial(study), time.perf_counter() - t0)


def _postfix(study, note: dict) -> str:
    best = best_trial(study)
    parts = []
    if note:
        loss = note.get("loss")
        parts.append(f"trial {note['trial']} stage {note['stage']}"
                     + (f" loss {loss:.3g}" if loss is not None else ""))
    if best is not None:
        parts.append(f"best {best['value']:.3g} (#{best['number']})")
    return ", ".join(parts)


# ------------------------------------------------------------------ the evaluator ---------------------

def _sweep_name(study: str, stage: Stage, spec_identity: dict) -> str:
    blob = json.dumps(spec_identity, sort_keys=True, default=str).encode()
    return f"cal-{study}-s{stage.number}-{hashlib.sha1(blob).hexdigest()[:10]}"


class SweepEvaluator:
    """Evaluates a stage with a sweep of the existing sweep runner on a Dask ``client``."""

    def __init__(self, store, data_dir, client, config: CalibrationConfig, target: Mapping, *,
                 control: CalibrationControl | None = None, progress: bool = False):
        self.progress = progress
        """Show each stage's sweep bar (simulated seconds, with its ETA) under the study's trial bar."""
        self.store = store
        self.data_dir = data_dir
        self.client = client
        self.config = config
        self.target = target
        self.control = control or CalibrationControl()
        self.points: dict[tuple[int, int], list[dict]] = {}
        """(trial, stage) → the stage's run points (for a stage's pooled measurements)."""

    def spec(self, ctx: TrialContext, stage: Stage) -> SweepSpec:
        """The stage's sweep. Each stage has its own base seed: a Γ_f that two stages run gets independent
        realizations (the same seed would repeat the earlier stage's trajectory), pooled in the loss."""
        c = self.config
        base = dict(gamma_f=stage.gamma_f, realizations=c.realizations, lattice=c.lattice, model=c.model,
                    preset=c.preset, duration_s=stage.duration_s, seed=c.seed + stage.number - 1,
                    materials=dict(sorted(ctx.materials.items())), stop_when_melted=stage.until_melted,
                    stop_after_escapes=0 if stage.until_melted else stage.escapes_measured, **c.protocol)
        ident = SweepSpec(**base).identity()
        return SweepSpec(**base, name=_sweep_name(ctx.study, stage, ident))

    def __call__(self, ctx: TrialContext, stage: Stage) -> StageResult:
        t0 = time.perf_counter()
        if stage.number == 1:  # a new trial: the points of the others are not needed again
            self.points = {k: v for k, v in self.points.items() if k[0] == ctx.trial}
        points = []
        peaks: dict[str, float] = {}
        sweep = None
        run_ids: list[int] = []
        if stage.gamma_f:
            spec = self.spec(ctx, stage)
            sweep = spec.sweep_name
            outcome = run_sweep(self.store, spec, self.data_dir, self.client, progress=self.progress,
                                control=self.control.sweep)
            if self.control.stopped.is_set():
                raise StudyStopped("the study was stopped")
            if outcome.busy:
                return StageResult(None, sweep=sweep, failure=f"runs {outcome.busy} of sweep {sweep} are "
                                   "running in another process", wall_s=time.perf_counter() - t0)
            for run, _ in sweep_runs(self.store, sweep):
                run_ids.append(run.id)
                self._tag(run.id, ctx, stage)
                if run.status == "failed":
                    reason = (run.error or "failed").strip().splitlines()[0]
                    return StageResult(None, sweep=sweep, runs=run_ids,
                                       failure=f"run {run.id} (Γ_f {run.gamma_f:g}): {reason}",
                                       wall_s=time.perf_counter() - t0)
                if run.status not in ("completed", "aborted"):
                    return StageResult(None, sweep=sweep, runs=run_ids,
                                       failure=f"run {run.id} (Γ_f {run.gamma_f:g}) ended {run.status}",
                                       wall_s=time.perf_counter() - t0)
                peak = self._peak_height(sweep, run.id)
                points.append({"gamma_f": run.gamma_f, "times": run_times(self.store, run),
                               "tau_m": stage.until_melted, "peak_height_d": peak})
                if peak is not None:
                    g = f"{run.gamma_f:g}"
                    peaks[g] = max(peaks.get(g, 0.0), peak)
        self.points[(ctx.trial, stage.number)] = points
        pooled = [p for (trial, k), pts in self.points.items() if trial == ctx.trial and k <= stage.number
                  for p in pts]
        measured = measure(pooled)
        items = terms(measured, self.target, stage.wanted)
        fit = self._fit(pooled) if stage.number == 3 else None
        return StageResult(loss(items), items, sweep, run_ids, fit=fit, wall_s=time.perf_counter() - t0,
                           peak_height_d=peaks)

    def _peak_height(self, sweep: str, run_id: int) -> float | None:
        """The run's peak height after the quench, in d, from its frame file (None without one)."""
        from twin.frames import FrameFileError, read_frames
        from twin.observables import peak_height

        frames_path, _ = run_files(self.data_dir, sweep, run_id)
        try:
            frames = read_frames(frames_path)
            peak = peak_height(frames, frames.side)
        except (OSError, FrameFileError):
            return None
        return None if peak is None else round(peak[0] / frames.side, 4)

    def _tag(self, run_id: int, ctx: TrialContext, stage: Stage) -> None:
        detail = {"study": ctx.study, "trial": ctx.trial, "stage": stage.number}
        if not any(e.kind == "calibration" and e.detail == detail for e in self.store.read_events(run_id)):
            self.store.add_event_now(run_id, None, "calibration", detail, "calibrate")  # read back at once

    @staticmethod
    def _fit(points: list[dict]) -> dict | None:
        """The censored fit of τ_m over the trial's runs that count for it (twin.fits)."""
        from twin.fits import FitError, fit_melting_time

        pts = [p for p in points if p.get("tau_m")]
        try:
            f = fit_melting_time([p["gamma_f"] for p in pts], [p["times"]["tau_m"][0] for p in pts],
                                 [p["times"]["tau_m"][1] for p in pts], compute_ci=("gamma_c", "nu"))
        except (FitError, ValueError) as exc:
            return {"error": str(exc)}
        return {"gamma_c": f.gamma_c, "nu": f.nu, "A": f.A,
                "ci": {k: [None if v is None or not math.isfinite(v) else float(v) for v in f.ci[k]]
                       for k in ("gamma_c", "nu") if k in f.ci},
                "n_runs": int(f.gamma_f.size), "n_melted": f.n_melted, "gamma_c_at_bound": f.gamma_c_at_bound}


# ------------------------------------------------------------------ the processes of a study ---------

def _pid_folder(data_dir, name: str) -> Path:
    return Path(data_dir) / "calibrations" / name / "processes"


def claim_process(data_dir, name: str) -> int:
    """Record this process as one running study ``name`` on this data folder: a file named by its pid,
    flock-ed while it lives (released when it ends, even by kill -9). Returns the descriptor to close."""
    import fcntl
    import os

    folder = _pid_folder(data_dir, name)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / f"{os.getpid()}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def study_processes(data_dir, name: str) -> list[int]:
    """The pids of the live processes that run study ``name`` on this data folder (their claims held);
    the files of those that ended are removed."""
    import fcntl
    import os

    folder = _pid_folder(data_dir, name)
    pids = []
    for path in sorted(folder.glob("*.lock")) if folder.is_dir() else []:
        if not path.stem.isdigit():
            continue
        fd = os.open(path, os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            pids.append(int(path.stem))  # held: that process lives
        else:
            path.unlink(missing_ok=True)
        finally:
            os.close(fd)
    return pids


def study_sweeps(store, name: str) -> list[str]:
    """The sweeps of study ``name``'s trials (named by :func:`_sweep_name`)."""
    return [s for s in sweep_names(store) if s.startswith(f"cal-{name}-s")]


def carry_study(store, url, data_dir, name: str, to) -> dict:
    """Copy study ``name`` to the new data folder ``to`` so that it goes on elsewhere
    (``SHAKELAB_DATA_DIR=<to> shakelab calibrate --name NAME --resume``): the store — Optuna's tables
    are in it — and the checkpoints of its trials' unfinished runs (server.sweep.carry_sweeps). Refuses
    while a process runs the study on this data folder."""
    from server.sweep import SweepError, carry_sweeps

    check_study_name(name)
    known = study_names(url)
    if name not in known:
        raise CalibrationError(f"no study named {name!r}; known: {', '.join(known) if known else 'none'}")
    live = study_processes(data_dir, name)
    if live:
        raise CalibrationError(f"study {name!r} is running (process {', '.join(map(str, live))}); stop it "
                               "first (Ctrl-C, SIGTERM or POST /api/calibrations/NAME/stop)")
    try:
        return {**carry_sweeps(store, study_sweeps(store, name), data_dir, to), "study": name}
    except SweepError as exc:
        raise CalibrationError(str(exc)) from exc


def import_trials(study, shown: Mapping) -> int:
    """Add to ``study`` the complete and pruned trials of another copy of it, as ``--show`` printed it
    (``shown``: a dataset file kept with the code, when the store itself does not travel), so that the
    sampler goes on from them. The copies must share their settings (space, stages, lattice, protocol,
    target); a trial whose parameters the study holds already is skipped; each trial's loss is restated
    from its stage results under this study's loss (:func:`restated_losses`), so that trials measured
    under an earlier loss rank with the new ones. Returns how many were added.
    Their runs stay in the other store: a trial's stage results come with it."""
    import optuna
    from optuna.trial import TrialState

    config = study_config(study)
    theirs = dict(shown.get("config") or {})
    ours = config.to_dict()
    searcher = ("sampler_seed", "pruner_startup")  # how the trials were chosen, not what they measured
    differ = sorted(k for k in set(ours) | set(theirs) if k not in searcher and ours.get(k) != theirs.get(k))
    if differ:
        raise CalibrationError(f"--import-trials: the file's study has other settings ({', '.join(differ)}); "
                               "import it into a study made with the same ones")
    dists = {p.name: p.distribution() for p in config.space_obj.params}
    target = study_target(study)
    stages = plan_stages(target, config.stages, config.duration_scale)
    held = [dict(t.params) for t in study.get_trials(deepcopy=False)
            if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    states = {"complete": TrialState.COMPLETE, "pruned": TrialState.PRUNED}
    added = 0
    for row in shown.get("trials") or []:
        state = states.get(row.get("state"))
        if state is None or row.get("params") in held:
            continue
        if set(row["params"]) != set(dists):
            raise CalibrationError(f"--import-trials: trial {row.get('number')} has parameters "
                                   f"{sorted(row['params'])}, the study searches {sorted(dists)}")
        attrs = dict(row.get("stages") or {})
        attrs.update({"materials": row.get("materials"), "stage_reached": row.get("stage_reached"),
                      "imported_from": f"{shown.get('name')} trial {row.get('number')}"})
        try:
            losses = restated_losses(attrs, stages, target)
        except ValueError as exc:
            raise CalibrationError(f"--import-trials: trial {row.get('number')}: its stage results do not "
                                   f"give this study's loss ({exc})") from None
        reached = max(losses, default=None)
        complete = state == TrialState.COMPLETE
        study.add_trial(optuna.trial.create_trial(
            state=state, params=row["params"], distributions=dists,
            value=losses[reached] if complete and reached is not None else row.get("value"),
            intermediate_values={k: v for k, v in losses.items() if k != reached or not complete},
            user_attrs=attrs))
        held.append(row["params"])
        added += 1
    return added


def enqueue_settings(study, settings: Mapping) -> dict:
    """Queue a trial of ``settings`` (some or all of the space's parameters; the sampler picks the rest)
    to run next: a setting a lab wants tried, or the corner of the space a trend points to. A name the
    space does not search, or a value outside its range or choices, is a CalibrationError naming it.
    Returns the queued parameters."""
    params = {p.name: p for p in study_config(study).space_obj.params}
    if not isinstance(settings, Mapping) or not settings:
        raise CalibrationError(f"--enqueue {settings!r}: give a JSON object of parameters, e.g. "
                               '{"restitution_wall": 0.9}')
    for name, value in settings.items():
        p = params.get(name)
        if p is None:
            raise CalibrationError(f"--enqueue: {name!r} is not searched by this study; it searches "
                                   f"{', '.join(sorted(params)) or 'nothing'}")
        if p.choices is not None:
            ok = any(value == c and type(value) is type(c) for c in p.choices)
            allowed = "one of " + ", ".join(json.dumps(c) for c in p.choices)
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and p.low <= value <= p.high
            allowed = f"{p.low:g} … {p.high:g}"
        if not ok:
            raise CalibrationError(f"--enqueue: {name} = {json.dumps(value)}: allowed {allowed}")
    study.enqueue_trial(dict(settings), skip_if_exists=False)
    return dict(settings)


def restated_losses(stage_attrs: Mapping, stages: list[Stage], target: Mapping) -> dict[int, float]:
    """Stage number → the loss, under this study's loss, of the stages a trial's ``stage_attrs``
    (``stage_K``: StageResult.to_dict()) hold: their measured intervals and peak heights, pooled over
    the stages up to each (a height not recorded says nothing: any height). A stage held without its
    terms (an evaluator that gives only a loss) keeps the loss it had."""
    measured: dict[str, dict[float, LogInterval]] = {}
    peaks: dict[float, float] = {}
    out = {}
    for stage in stages:
        held = stage_attrs.get(f"stage_{stage.number}")
        if not isinstance(held, Mapping) or held.get("loss") is None:
            break
        if not held.get("terms"):
            out[stage.number] = float(held["loss"])
            continue
        for item in held["terms"]:
            measured.setdefault(item["observable"], {})[round(float(item["gamma_f"]), 9)] = \
                LogInterval.from_dict(item["trial"])
        for g, h in (held.get("peak_height_d") or {}).items():
            g = round(float(g), 9)
            peaks[g] = max(float(h), peaks.get(g, 0.0))
        measured["peak_height"] = {g: LogInterval.point(peaks[g]) if g in peaks
                                   else LogInterval(-math.inf, math.inf) for _, g in stage.wanted}
        out[stage.number] = loss(terms(measured, target, stage.wanted))
    return out


# ------------------------------------------------------------------ reading a study -------------------

def trial_row(t) -> dict:
    """One trial as the page and the API show it."""
    ua = t.user_attrs
    stages = {k: v for k, v in ua.items() if k.startswith("stage_") and isinstance(v, dict)}
    return {"number": t.number, "state": t.state.name.lower(), "params": dict(t.params),
            "materials": ua.get("materials"), "value": t.value, "stage_reached": ua.get("stage_reached"),
            "intermediate": {str(k): v for k, v in t.intermediate_values.items()},
            "fail_reason": ua.get("fail_reason"), "retry_of": ua.get("retry_of"),
            "started": t.datetime_start.isoformat() if t.datetime_start else None,
            "completed": t.datetime_complete.isoformat() if t.datetime_complete else None,
            "stages": stages}


def best_trial(study) -> dict | None:
    from optuna.trial import TrialState

    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.value is not None]
    if not done:
        return None
    best = min(done, key=lambda t: t.value)
    return {**trial_row(best), "value": best.value}


def importances(study) -> dict | None:
    """Optuna's parameter importances (fANOVA) over the completed trials; None with fewer than two, or
    with one parameter that did not vary."""
    import optuna
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(done) < 2:
        return None
    try:
        return {k: float(v) for k, v in optuna.importance.get_param_importances(study).items()}
    except (RuntimeError, ValueError, ZeroDivisionError):
        return None


def study_summary(study) -> dict:
    from optuna.trial import TrialState

    counts: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        counts[t.state.name.lower()] = counts.get(t.state.name.lower(), 0) + 1
    config = study_config(study)
    return {"name": study.study_name, "config": config.to_dict(), "counts": counts,
            "done": trials_done(study), "best": best_trial(study),
            "running": [t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))],
            "stages": [s.to_dict() for s in plan_stages(study_target(study), config.stages,
                                                        config.duration_scale)],
            "target": study.user_attrs.get(ATTR_TARGET)}


# ------------------------------------------------------------------ material sets ---------------------

MATERIAL_SET_PATTERN = r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,63}$"


def save_material_set(engine, name: str, materials: dict, origin: dict | None = None,
                      replace: bool = False) -> dict:
    """Store ``materials`` (twin.scene.Materials overrides) as the named set ``name``; refused when the
    name exists unless ``replace``."""
    from sqlalchemy.orm import Session

    from server.database import utcnow
    from server.tables import MaterialSet
    from twin.scene import Materials

    if not isinstance(name, str) or re.fullmatch(MATERIAL_SET_PATTERN, name) is None:
        raise CalibrationError(f"material set name {name!r}: 1 … 64 ASCII letters, digits, '-', '_', '.', "
                               "not beginning with '.'")
    try:
        Materials(**materials)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"material set {name!r}: {exc}") from None
    with Session(engine) as s, s.begin():
        row = s.get(MaterialSet, name)
        if row is not None and not replace:
            raise CalibrationError(f"material set {name!r} exists; choose another name (or replace it)")
        if row is None:
            row = MaterialSet(name=name, materials=dict(materials), origin=origin, created_at=utcnow())
            s.add(row)
        else:
            row.materials, row.origin, row.created_at = dict(materials), origin, utcnow()
    return {"name": name, "materials": dict(materials), "origin": origin}


def material_set(engine, name: str) -> dict:
    """The overrides of the named set ``name`` (CalibrationError naming the known sets if none)."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from server.tables import MaterialSet

    with Session(engine) as s:
        row = s.get(MaterialSet, name)
        if row is None:
            known = ", ".join(s.scalars(select(MaterialSet.name).order_by(MaterialSet.name))) or "none"
            raise CalibrationError(f"no material set named {name!r}; known: {known}")
        return dict(row.materials)


def material_sets(engine) -> list[dict]:
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from server.tables import MaterialSet

    with Session(engine) as s:
        return [{"name": r.name, "materials": r.materials, "origin": r.origin,
                 "created_at": r.created_at.isoformat()} for r in s.scalars(select(MaterialSet)
                                                                            .order_by(MaterialSet.name))]


def save_best(study, engine, name: str, replace: bool = False) -> dict:
    """The study's best trial's materials saved as the material set ``name``."""
    best = best_trial(study)
    if best is None:
        raise CalibrationError(f"study {study.study_name!r} has no completed trial to save yet")
    return save_material_set(engine, name, best["materials"],
                             {"study": study.study_name, "trial": best["number"], "loss": best["value"]},
                             replace=replace)


__all__ = [
    "PHYSICAL_RANGES",
    "CalibrationConfig",
    "CalibrationControl",
    "CalibrationError",
    "Param",
    "Space",
    "Stage",
    "StageResult",
    "StudyStopped",
    "SweepEvaluator",
    "TrialContext",
    "TrialFailed",
    "bench_target",
    "best_trial",
    "claim_process",
    "importances",
    "load_space",
    "make_objective",
    "material_set",
    "material_sets",
    "measure",
    "open_study",
    "parse_space",
    "plan_stages",
    "resolve_target",
    "run_study",
    "run_times",
    "save_best",
    "save_material_set",
    "storage",
    "study_names",
    "study_processes",
    "study_summary",
    "trial_row",
    "trials_done",
]
