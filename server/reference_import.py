"""Copying the reference twin runs (twin/reference_runs.sqlite, :mod:`twin.reference`) into a store, so
that the service's routes and dashboards can query them beside the lab's own runs
(``shakelab reference import``).

An imported run is a ``twin`` run whose protocol carries a ``reference`` entry (the dataset's run id,
its setting, the pools that hold it, the dataset file); the lab's own fits leave such runs out unless
asked for them (``GET /api/fits/melting-time?source=reference``). Its columns come from the dataset
(status, τ_m or the bound it reached, escapes at its end, how far it was watched), its Φ_s(t) and N_c(t)
from the coarse samples the dataset keeps (where it keeps any) and its ``cube_escaped`` events from
the escape times it knows (the first k escapes in order; a run that knows only τ_{N_c=1} and
τ_{N_c=6} gets the first). Runs planned but never started are not imported. Importing again adds
only the runs the store does not hold yet.

Units: times in s from the quench.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from server.database import utcnow
from server.store import Store, pack
from server.tables import Event, Run, SeriesChunk

REFERENCE_KEY = "reference"
"""The protocol entry that marks an imported reference run."""

UNKNOWN_SEED = -1
"""The seed column of a run whose report did not record its seed (a store's seed is not nullable)."""


def reference_of(run: Run) -> dict | None:
    """The ``reference`` entry of a stored run's protocol; None for the lab's own runs."""
    proto = run.protocol if isinstance(run.protocol, dict) else {}
    ref = proto.get(REFERENCE_KEY)
    return ref if isinstance(ref, dict) else None


@dataclass
class ImportedReference:
    """One dataset run: imported as ``run_id``, or already in the store as ``run_id`` (``imported``
    False)."""

    dataset_id: int
    run_id: int
    imported: bool


def imported_ids(store: Store) -> dict[int, int]:
    """Dataset run id → store run id of the reference runs the store holds."""
    out = {}
    with Session(store.engine) as s:
        for run in s.scalars(select(Run).where(Run.kind == "twin")):
            ref = reference_of(run)
            if ref is not None and "dataset_run" in ref:
                out[int(ref["dataset_run"])] = run.id
    return out


def import_reference(store: Store, pool: str | None = None, path: Path | str | None = None
                     ) -> list[ImportedReference]:
    """Copy the dataset's runs (``pool``'s, or all) into ``store``; returns one entry per dataset run
    that was started (planned runs are skipped). Raises KeyError naming the pools for an unknown
    pool, FileNotFoundError when the dataset file is missing."""
    from drivers.protocol import QuenchProtocol
    from twin import reference

    runs = reference.load(pool, path=path)
    held = imported_ids(store)
    pools_of: dict[int, list[str]] = {}
    for name in reference.pools(path):
        for r in reference.load(name, path=path):
            pools_of.setdefault(r.id, []).append(name)
    source = str(Path(path) if path is not None else reference.DATASET.name)
    out = []
    store.flush()
    with Session(store.engine, expire_on_commit=False) as s, s.begin():
        for r in runs:
            if r.status == "planned":
                continue
            if r.id in held:
                out.append(ImportedReference(r.id, held[r.id], False))
                continue
            st = r.setting
            # a run without preparation starts at Γ_f and f: no Γ₀, f₀ of its own
            gamma0 = st.gamma0 if st.prep_s > 0 and st.gamma0 is not None else r.gamma_f
            f0 = st.f0_hz if st.prep_s > 0 and st.f0_hz is not None else st.f_hz
            proto = QuenchProtocol.quench(gamma0, r.gamma_f, f0, st.f_hz, st.prep_s, r.duration_s).to_dict()
            proto["label"] = f"reference twin run {r.id} ({st.label})"
            proto[REFERENCE_KEY] = {"dataset_run": r.id, "dataset": source, "setting": st.key,
                                    "label": st.label, "pools": pools_of.get(r.id, []), "sweep": r.sweep,
                                    "materials": st.materials, "margin_d": st.margin_d, "dt_s": st.dt_s,
                                    "counted": r.counted}
            watched = r.covered_s if r.covered_s is not None else (
                r.duration_s if r.status == "completed" else None)
            run = Run(kind="twin", role="twin", status=r.status, gamma0=gamma0, gamma_f=r.gamma_f, f0_hz=f0,
                      f_hz=st.f_hz, prep_s=st.prep_s, duration=r.duration_s, lattice=st.lattice,
                      model=st.model, preset=st.preset,
                      seed=r.seed if r.seed is not None else UNKNOWN_SEED, protocol=proto,
                      created_at=utcnow(), tau_m_s=r.tau_m_s,
                      # a run counted as a bound without melting; one not counted bounds nothing
                      tau_m_censored=r.counted and not r.melted,
                      tau_m_lower_s=r.tau_m_bound_s if r.counted and not r.melted else None,
                      n_escaped=r.n_c_end or 0,
                      progress=None if watched is None else {"t_s": watched})
            s.add(run)
            s.flush()
            for name in ("phi_s", "n_c"):
                t, v = reference.samples(r.id, name, path)
                if t.size:
                    s.execute(insert(SeriesChunk), [{"run_id": run.id, "name": name, "n": int(t.size),
                                                     "t_first": float(t[0]), "t_last": float(t[-1]),
                                                     "t": pack(t), "v": pack(v), "sigma": None}])
            # the fits count the k-th escape event as τ_{N_c=k}: only an unbroken run of k from 1
            k = 1
            while k in r.escapes:
                s.add(Event(run_id=run.id, t_s=r.escapes[k], kind="cube_escaped", source="reference",
                            detail={"k": k}, created_at=utcnow()))
                k += 1
            if r.melted:
                s.add(Event(run_id=run.id, t_s=r.tau_m_s, kind="melted", source="reference",
                            detail={"tau_m_s": r.tau_m_s}, created_at=utcnow()))
            s.add(Event(run_id=run.id, t_s=None, kind="note", source="reference", created_at=utcnow(),
                        detail={"text": f"reference twin run {r.id} of {source} ({st.label}; "
                                        f"sweep {r.sweep})"}))
            out.append(ImportedReference(r.id, run.id, True))
    store._bump()
    return out
