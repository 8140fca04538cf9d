"""The Γ log of a bench run as CSV, for runs made without the service.

``#`` lines first give the protocol and the instrument identities (JSON), events are ``# event``
lines where they happen, and the last ``#`` line the run's status. Columns: ``t_s`` (s from the
quench, negative during preparation), ``gamma`` (empty when the window gave no trustworthy
value), ``sigma`` (its standard uncertainty) and ``flags`` (``|``-separated). Read it back with
:func:`read_gamma_csv` or pandas' ``read_csv(path, comment="#")``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from drivers.protocol import QuenchProtocol


class GammaCsv:
    def __init__(self, path: str | Path, protocol: QuenchProtocol, identities: dict):
        self.path = Path(path)
        self._f = self.path.open("w", encoding="utf-8", newline="")
        self._f.write(f"# shakelab bench Γ log\n# protocol: {json.dumps(protocol.to_dict())}\n")
        self._f.write(f"# identities: {json.dumps(identities, default=str)}\n")
        self._f.write("t_s,gamma,sigma,flags\n")
        self._f.flush()

    def samples(self, samples) -> None:
        for s in samples:
            g = "" if s.gamma is None else f"{s.gamma:.6f}"
            e = "" if s.sigma is None else f"{s.sigma:.6f}"
            self._f.write(f"{s.t_s:.5f},{g},{e},{'|'.join(s.flags)}\n")
        self._f.flush()

    def event(self, kind: str, t_s: float, detail: dict) -> None:
        self._f.write(f"# event: {kind} t_s={t_s:.5f} {json.dumps(detail, default=str)}\n")
        self._f.flush()

    def close(self, status: str) -> None:
        if not self._f.closed:
            self._f.write(f"# status: {status}\n")
            self._f.close()


def read_gamma_csv(path: str | Path) -> dict:
    """The log as {"protocol", "identities", "events", "status", "t_s", "gamma", "sigma", "flags"};
    gamma and sigma are float arrays with NaN where the window gave no value."""
    meta = {"protocol": None, "identities": None, "events": [], "status": None}
    rows = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        if line.startswith("# protocol: "):
            meta["protocol"] = json.loads(line[len("# protocol: ") :])
        elif line.startswith("# identities: "):
            meta["identities"] = json.loads(line[len("# identities: ") :])
        elif line.startswith("# event: "):
            kind, t, detail = line[len("# event: ") :].split(" ", 2)
            meta["events"].append((kind, float(t.removeprefix("t_s=")), json.loads(detail)))
        elif line.startswith("# status: "):
            meta["status"] = line[len("# status: ") :]
        elif line and not line.startswith("#") and not line.startswith("t_s,"):
            rows.append(line.split(","))
    meta["t_s"] = np.array([float(r[0]) for r in rows])
    meta["gamma"] = np.array([float(r[1]) if r[1] else np.nan for r in rows])
    meta["sigma"] = np.array([float(r[2]) if r[2] else np.nan for r in rows])
    meta["flags"] = [tuple(r[3].split("|")) if r[3] else () for r in rows]
    return meta
