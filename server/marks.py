"""Operator marks on a run (``cube_escaped``, ``melted``, ``note``): the time a run covered, which a mark
must lie within, and the withdrawal of a mark, which leaves a ``withdrawn`` event as its record.

- **Time covered**: from the run's start (``-prep_s``, or its earliest sample if earlier) to the latest
  time it reached: its progress, its newest sample, its τ_m bound, and for a completed run its duration;
  a run still active has gone on since its last data reached the store, at its pace (``progress.rtf``),
  up to its duration (a by-eye mark is taken at the run's time now). A run that recorded nothing
  covered no time.
- A mark with a time must lie in that span; a ``melted`` mark must also lie after the quench (t > 0),
  since τ_m is a time after it.
- **Withdrawal** (``POST /api/runs/{id}/events/{seq}/withdraw``): only an operator's mark, once. The mark
  stays in the run's events; a ``withdrawn`` event (``detail: {seq, kind, t_s, text, reason}``) records
  that it no longer counts. A withdrawn ``cube_escaped`` is taken off ``n_escaped``; a withdrawn
  ``melted`` that had set τ_m hands τ_m to the next operator's ``melted`` mark still standing, or else
  back to what the run had without it: censored at the time it covered once it is over.
"""

from __future__ import annotations

import math
import threading
from datetime import UTC

from server.database import utcnow
from server.store import Store
from server.tables import ACTIVE_STATUSES

MARK_KINDS = ("cube_escaped", "melted", "note")
"""The kinds of event an operator records, and so the only ones that can be withdrawn."""

_marks_lock = threading.Lock()  # a mark and a withdrawal read the run's events, then write


class MarkRefused(ValueError):
    """A mark or a withdrawal cannot be taken; ``status`` is the HTTP status, ``field`` what was wrong."""

    def __init__(self, message: str, field: str | None = None, status: int = 422):
        super().__init__(message)
        self.field = field
        self.status = status


def time_covered(store: Store, run) -> tuple[float, float] | None:
    """``(first, last)``, s from the quench: the span of a run's time it covered (see the module);
    None when it recorded nothing."""
    span = store.series_span(run.id)
    reached = [x for x in ((run.progress or {}).get("t_s"), run.tau_m_lower_s)
               if x is not None and math.isfinite(x)]
    if span is not None:
        reached.append(span[1])
    if run.status == "completed":
        reached.append(float(run.duration))
    if not reached:
        return None
    last = max(reached)
    first = min(-float(run.prep_s or 0.0), span[0] if span is not None else last, last)
    if run.status in ACTIVE_STATUSES and run.last_data_at is not None:
        # a live run is further on than its last committed batch: by the time since, at its pace
        at = run.last_data_at if run.last_data_at.tzinfo else run.last_data_at.replace(tzinfo=UTC)
        rtf = (run.progress or {}).get("rtf") or 1.0
        ahead = max(0.0, (utcnow() - at).total_seconds()) * float(rtf)
        last = max(last, min(last + ahead, float(run.duration)))
    return first, last


def _s(x: float) -> str:
    return f"{x:.6g}"


def check_mark(store: Store, run, kind: str, t_s: float | None) -> None:
    """Raise :class:`MarkRefused` (field ``t_s``) when a mark at ``t_s`` lies outside the time ``run``
    covered (a ``melted`` mark: or not after the quench). A mark without a time is always taken."""
    if t_s is None:
        return
    covered = time_covered(store, run)
    if covered is None:
        raise MarkRefused(f"run {run.id} has recorded nothing yet, so no time can be marked on it "
                          f"(got {_s(t_s)} s); leave t_s out or mark it once it runs", "t_s")
    first, last = covered
    if kind == "melted":
        if last <= 0:
            raise MarkRefused(f"run {run.id} never got past its quench (it reached t = {_s(last)} s), so "
                              f"it cannot have melted (got {_s(t_s)} s)", "t_s")
        if not 0 < t_s <= last:
            raise MarkRefused(f"a melted mark must lie after the quench and within the time run {run.id} "
                              f"covered: 0 < t_s ≤ {_s(last)} s (got {_s(t_s)} s)", "t_s")
        return
    if not first <= t_s <= last:
        raise MarkRefused(f"must lie within the time run {run.id} covered: {_s(first)} ≤ t_s ≤ {_s(last)} s "
                          f"(got {_s(t_s)} s)", "t_s")


def withdrawn_seqs(events) -> set[int]:
    """The seqs of the marks that ``events`` (a run's) withdraw."""
    return {int(e.detail["seq"]) for e in events
            if e.kind == "withdrawn" and isinstance(e.detail, dict) and "seq" in e.detail}


def standing_events(events) -> list:
    """A run's events without the marks withdrawn and without the withdrawals themselves."""
    gone = withdrawn_seqs(events)
    return [e for e in events if e.id not in gone and e.kind != "withdrawn"]


def mark(store: Store, runner, run, kind: str, t_s: float | None, text: str):
    """Check and record an operator's mark (see :meth:`server.runner.RunManager.mark`)."""
    with _marks_lock:
        check_mark(store, run, kind, t_s)
        return runner.mark(run.id, kind, t_s, text)


def withdraw(store: Store, runner, run, seq: int, reason: str = ""):
    """Withdraw the operator's mark ``seq`` of ``run``; returns the ``withdrawn`` event.

    Raises :class:`MarkRefused`: 404 for no such event of the run, 409 for an event that is not an
    operator's mark or a mark withdrawn already."""
    with _marks_lock:
        events = store.read_events(run.id)
        target = next((e for e in events if e.id == seq), None)
        if target is None:
            raise MarkRefused(f"run {run.id} has no event {seq}", "seq", 404)
        if target.source != "operator" or target.kind not in MARK_KINDS:
            raise MarkRefused(f"event {seq} of run {run.id} is a {target.kind!r} recorded by the "
                              f"{target.source}, not an operator's mark; only marks "
                              f"({', '.join(MARK_KINDS)}) can be withdrawn", "seq", 409)
        if seq in withdrawn_seqs(events):
            raise MarkRefused(f"mark {seq} of run {run.id} is withdrawn already", "seq", 409)
        detail = {"seq": seq, "kind": target.kind, "t_s": target.t_s,
                  "text": (target.detail or {}).get("text", "")}
        if reason:
            detail["reason"] = reason
        ev = store.add_event_now(run.id, None, "withdrawn", detail, "operator")
        run = store.get_run(run.id)
        if target.kind == "cube_escaped":
            store.set_run(run.id, flush_first=False, n_escaped=max(0, (run.n_escaped or 0) - 1))
            runner.escape_withdrawn(run.id)
        elif target.kind == "melted" and target.t_s is not None and run.tau_m_s == target.t_s:
            store.set_run(run.id, flush_first=False, **_tau_without(store, run, events, seq))
        return ev


def _tau_without(store: Store, run, events, seq: int) -> dict:
    """τ_m's columns of ``run`` once mark ``seq`` no longer counts."""
    gone = withdrawn_seqs(events) | {seq}
    for e in events:  # the earliest operator's melted mark still standing, as RunManager.mark took it
        if (e.id not in gone and e.kind == "melted" and e.source == "operator" and e.t_s is not None
                and math.isfinite(e.t_s) and e.t_s > 0):
            return {"tau_m_s": float(e.t_s), "tau_m_censored": False, "tau_m_lower_s": None}
    if run.status in ACTIVE_STATUSES:
        return {"tau_m_s": None, "tau_m_censored": False, "tau_m_lower_s": None}
    covered = time_covered(store, run)
    if covered is None or covered[1] <= 0:  # it never got past its quench: no bound
        return {"tau_m_s": None, "tau_m_censored": False, "tau_m_lower_s": None}
    return {"tau_m_s": None, "tau_m_censored": True, "tau_m_lower_s": covered[1]}
