"""Request and reply schemas of the REST API (pydantic), separate from the tables.

The limits a quench request is checked against, with why:

- Γ (``gamma0``, ``gamma_f``): 0 ≤ Γ ≤ Γ_max = 6 for bench and paired runs, the bench's safety
  ceiling (the quench procedure's default Γ_max). Twin runs and sweeps have no hardware to protect and
  go to 12: the twin's defaults melt only at Γ_f ≈ 7–8 (docs/calibration.md), and at 12 the plate's
  amplitude at 60 Hz is still 0.17 d.
- Frequencies (``f0_hz``, ``f_hz``): 1 Hz ≤ f ≤ 1280 Hz. The generators allow 1 … 1500 Hz
  (``drivers.funcgen.GeneratorLimits``); the accelerometer's Γ windows need f below half its
  3200 Hz data rate, and the quench procedure keeps a margin: f ≤ 0.4 × 3200 Hz = 1280 Hz.
- Bench and paired runs need Γ₀, Γ_f > 0 and a preparation (``prep_s`` > 0): the bench prepares at
  Γ₀ before it switches to Γ_f.
- ``prep_s``: 0 ≤ prep ≤ 600 s; ``duration``: 0 < duration ≤ 3600 s.
- ``lattice``: 2 … 30 cubes per side (30 × 30 is the study's bench).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from server.guards import brief

GAMMA_MAX = 6.0
TWIN_GAMMA_MAX = 12.0
F_MIN_HZ = 1.0
F_MAX_HZ = 1280.0  # 0.4 × the accelerometer's 3200 Hz rate (the procedure's aliasing margin), < 1500 Hz
PREP_MAX_S = 600.0
DURATION_MAX_S = 3600.0
LATTICE_MIN, LATTICE_MAX = 2, 30
MARGIN_DEFAULT, MARGIN_MAX = 0.3, 10.0  # λ / d, the box's slack (twin.scene.Scene.margin: the study's 0.3)
ESCAPES_STOP_MAX = 900  # the most escapes a run may be told to stop at: the study's 900 cubes
SEED_MAX = 2**31 - 1
# a sweep's name is a folder name under <data dir>/sweeps: not "." or ".." (the data folder itself, or
# above it) nor hidden, so it may not begin with a dot
SWEEP_NAME_PATTERN = r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]*$"

DEFAULTS = {
    "bench": {"f_hz": 78.0, "prep_s": 5.0, "duration": 120.0},
    "paired": {"f_hz": 78.0, "prep_s": 5.0, "duration": 120.0},
    "twin": {"f_hz": 60.0, "prep_s": 0.0, "duration": 5.0},
}

FALLBACK_PRESETS = ("standard",)


def twin_presets() -> tuple[str, ...]:
    """The twin's accuracy presets (from ``twin.presets`` once it exists, else ``standard`` only)."""
    try:
        from twin import presets  # lazy: the service runs before the twin lands
    except ImportError:
        return FALLBACK_PRESETS
    names = getattr(presets, "PRESETS", None)
    if names is None:
        return FALLBACK_PRESETS
    return tuple(names)


class RunRequest(BaseModel):
    """A quench to start. Field names match the command line's flags."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"kind": "twin", "gamma_f": 3.5, "duration": 2.0, "lattice": 6}]})

    kind: Literal["bench", "twin", "paired"]
    gamma_f: float = Field(ge=0.0, le=TWIN_GAMMA_MAX, allow_inf_nan=False,
                           description=f"Γ after the quench, 0 ≤ Γ_f ≤ {GAMMA_MAX:g} (bench, paired), "
                                       f"≤ {TWIN_GAMMA_MAX:g} (twin)")
    gamma0: float = Field(default=1.68, ge=0.0, le=TWIN_GAMMA_MAX, allow_inf_nan=False,
                          description=f"Γ during preparation, 0 ≤ Γ₀ ≤ {GAMMA_MAX:g} (bench, paired), "
                                      f"≤ {TWIN_GAMMA_MAX:g} (twin)")
    f0_hz: float = Field(default=125.0, ge=F_MIN_HZ, le=F_MAX_HZ, allow_inf_nan=False,
                         description=f"preparation frequency, Hz, {F_MIN_HZ} ≤ f ≤ {F_MAX_HZ}")
    f_hz: float | None = Field(default=None, ge=F_MIN_HZ, le=F_MAX_HZ, allow_inf_nan=False,
                               description="quench frequency, Hz; default 78 (bench, paired), 60 (twin)")
    prep_s: float | None = Field(default=None, ge=0.0, le=PREP_MAX_S, allow_inf_nan=False,
                                 description="preparation time, s; default 5 (bench, paired), 0 (twin)")
    duration: float | None = Field(default=None, gt=0.0, le=DURATION_MAX_S, allow_inf_nan=False,
                                   description="time after the quench, s; default 120 (bench), 5 (twin)")
    lattice: int = Field(default=10, ge=LATTICE_MIN, le=LATTICE_MAX, description="cubes per side")
    model: Literal["spherocube", "wireframe"] = "spherocube"
    preset: str = Field(default="standard", description="the twin's accuracy preset")
    seed: int = Field(default=0, ge=0, le=SEED_MAX, description="random seed of the twin's initial state")
    materials: dict[str, bool | float] = Field(
        default_factory=dict, description="twin and paired runs: overrides of twin.scene.Materials fields, "
                                          'e.g. {"shared_contacts": true, "friction_wall": 0.3}')
    material_set: str | None = Field(default=None, min_length=1, max_length=64, pattern=SWEEP_NAME_PATTERN,
                                     description="twin and paired runs: start from this named material set "
                                                 "(GET /api/material-sets); ``materials`` override its "
                                                 "fields")

    @field_validator("materials")
    @classmethod
    def _known_materials(cls, value: dict) -> dict:
        from server.sweep import SweepError, check_materials

        try:
            return check_materials(value)
        except SweepError as exc:
            raise ValueError(str(exc).removeprefix("materials: ")) from None

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, value: str) -> str:
        allowed = twin_presets()
        if value not in allowed:
            raise ValueError(f"unknown preset {brief(value)}; allowed: {', '.join(allowed)}")
        return value

    @model_validator(mode="wrap")
    @classmethod
    def _bench_can_run_it(cls, data, handler):
        # every problem at once: the fields' own and the bench's limits (a twin request's are all fields)
        problems = bench_problems(data) if isinstance(data, dict) else []
        try:
            request = handler(data)
        except ValidationError as exc:
            if not problems:
                raise
            raise ValidationError.from_exception_data(cls.__name__, [*_again(exc), *problems]) from None
        if problems:
            raise ValidationError.from_exception_data(cls.__name__, problems)
        return request

    def resolved(self) -> dict:
        """The request with the kind's defaults filled in."""
        values = self.model_dump()
        for key, default in DEFAULTS[self.kind].items():
            if values[key] is None:
                values[key] = default
        return values


def bench_problems(data: dict) -> list[dict]:
    """What a bench or paired request asks that the bench cannot run, one error per field (pydantic's
    line errors); only the values that are numbers are judged, the fields' own checks say the rest."""
    if data.get("kind") not in ("bench", "paired"):
        return []
    out = []
    if data.get("kind") == "bench":
        for name in ("materials", "material_set"):
            if data.get(name):
                out.append({"type": PydanticCustomError(
                    "bench_materials", "only for twin and paired runs: the bench's cubes are real, a bench "
                                       "run has no twin to give materials to"), "loc": (name,),
                            "input": data.get(name)})

    def number(name):
        v = data.get(name)
        return v if isinstance(v, int | float) and not isinstance(v, bool) else None

    def problem(name, message):
        out.append({"type": PydanticCustomError("bench_limit", message), "loc": (name,),
                    "input": data.get(name)})

    prep = number("prep_s")
    if prep is not None and prep <= 0:
        problem("prep_s", "must be > 0 for bench and paired runs (the bench prepares at Γ₀ before the "
                          f"quench); allowed 0 < prep_s ≤ {PREP_MAX_S:g} s")
    for name in ("gamma0", "gamma_f"):
        g = number(name)
        if g is not None and g <= 0:
            problem(name, "must be > 0 for bench and paired runs (a generator cannot be tuned to Γ = 0); "
                          f"allowed 0 < Γ ≤ {GAMMA_MAX:g}")
        elif g is not None and GAMMA_MAX < g <= TWIN_GAMMA_MAX:
            problem(name, "above the bench's safety ceiling for bench and paired runs; "
                          f"allowed 0 < Γ ≤ {GAMMA_MAX:g} (twin runs: ≤ {TWIN_GAMMA_MAX:g})")
    return out


def _again(exc: ValidationError) -> list[dict]:
    """A ValidationError's line errors, to be raised again beside others."""
    return [{"type": e["type"], "loc": e["loc"], "input": e.get("input"),
             **({"ctx": e["ctx"]} if "ctx" in e else {})} for e in exc.errors()]


class EventRequest(BaseModel):
    """An operator's mark on a run."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["cube_escaped", "melted", "note"]
    t_s: float | None = Field(default=None, allow_inf_nan=False,
                              description="time of the mark, s from the quench (absent: not known)")
    text: str = Field(default="", max_length=2000)


class WithdrawRequest(BaseModel):
    """Why an operator's mark is withdrawn (optional)."""

    model_config = ConfigDict(extra="forbid")

    reason: str = Field(default="", max_length=2000, description="why the mark no longer counts")


class ConfirmRequest(BaseModel):
    """The operator's answer to the setting a bench run waits on."""

    model_config = ConfigDict(extra="forbid")

    ok: bool = Field(default=True, description="true: done as asked; false: refused (the run fails)")


class Progress(BaseModel):
    t_s: float | None = None
    t_end_s: float | None = None
    rtf: float | None = None
    eta_s: float | None = None
    message: str | None = None
    compiling: bool | None = None
    """True while a twin's worker compiles the kernels (``message`` says so); no simulated time yet."""
    awaiting_operator: str | None = None


class TauM(BaseModel):
    value_s: float | None = None
    censored: bool = False
    lower_bound_s: float | None = None


class RunOut(BaseModel):
    id: int
    kind: str
    role: Literal["bench", "twin"]
    status: str
    gamma0: float
    gamma_f: float
    f0_hz: float
    f_hz: float
    prep_s: float
    duration: float
    lattice: int
    model: str
    preset: str
    seed: int
    protocol: dict
    instruments: dict | None = None
    created_at: datetime
    started_at: datetime | None = None
    ended_at: datetime | None = None
    error: str | None = None
    linked_run_id: int | None = None
    progress: Progress
    tau_m: TauM
    n_escaped: int
    materials: dict = Field(default_factory=dict,
                            description="the twin.scene.Materials overrides its twin ran with; {}: defaults")


class RunList(BaseModel):
    items: list[RunOut]
    total: int


class SeriesOut(BaseModel):
    name: str
    t: list[float]
    v: list[float | None]
    sigma: list[float | None] | None
    cursor: int


class EventOut(BaseModel):
    seq: int
    t_s: float | None
    kind: str
    detail: dict | None
    source: str = Field(description="who recorded it: operator (a mark, which can be withdrawn), bench, "
                                    "twin, video, service, run")


class EventList(BaseModel):
    items: list[EventOut]
    cursor: int


class RdfOut(BaseModel):
    t_s: float
    r: list[float]
    g: list[float]


class RdfList(BaseModel):
    items: list[RdfOut]


class FrameRefOut(BaseModel):
    k: int
    t_s: float


class FrameList(BaseModel):
    items: list[FrameRefOut]


class FrameOut(BaseModel):
    k: int
    t_s: float
    side: float
    box: list[float]
    x: list[float]
    y: list[float]
    z: list[float]
    theta: list[float]
    state: list[Literal["solid", "liquid", "escaped"]]


def _utc(value: datetime | None) -> datetime | None:
    # SQLite hands back naive datetimes; every time the store writes is UTC
    if value is None or value.tzinfo is not None:
        return value
    return value.replace(tzinfo=UTC)


def run_out(run) -> dict:
    """The API's Run object from a ``runs`` row."""
    progress = dict(run.progress or {})
    return {
        "id": run.id, "kind": run.kind, "role": run.role, "status": run.status, "gamma0": run.gamma0,
        "gamma_f": run.gamma_f, "f0_hz": run.f0_hz, "f_hz": run.f_hz, "prep_s": run.prep_s,
        "duration": run.duration, "lattice": run.lattice, "model": run.model, "preset": run.preset,
        "seed": run.seed, "protocol": run.protocol, "instruments": run.instruments,
        "created_at": _utc(run.created_at), "started_at": _utc(run.started_at),
        "ended_at": _utc(run.ended_at),
        "error": run.error, "linked_run_id": run.linked_run_id,
        "progress": {k: progress.get(k) for k in ("t_s", "t_end_s", "rtf", "eta_s", "message",
                                                   "compiling", "awaiting_operator")},
        "tau_m": {"value_s": run.tau_m_s, "censored": bool(run.tau_m_censored),
                  "lower_bound_s": run.tau_m_lower_s},
        "n_escaped": run.n_escaped or 0,
        "materials": dict(run.materials or {}),
    }


def event_out(ev) -> dict:
    return {"seq": ev.id, "t_s": ev.t_s, "kind": ev.kind, "detail": ev.detail, "source": ev.source}
