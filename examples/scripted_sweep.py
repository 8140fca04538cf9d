"""A Γ_f sweep of twin quenches through shakelab's REST API, then the fitted Γ_c and ν.

Plain httpx, nothing of shakelab imported: this is what a lab script looks like.

    .venv/bin/python examples/scripted_sweep.py --gamma-f 3.4 3.5 3.6 3.8 4.0 --realizations 3 \\
        --duration 20 --lattice 10 [--url http://127.0.0.1:8000] [--token ...]

The token is ``--token``, else ``SHAKELAB_TOKEN``, else the file ``<data dir>/token`` the service wrote
at its first start (``--data-dir``, default ./data). Exit status: 0 with a fit, 3 when the service
says the runs cannot identify the fit (it says why), 1 when a run failed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import httpx


def token_from(args) -> str:
    if args.token:
        return args.token
    if os.environ.get("SHAKELAB_TOKEN"):
        return os.environ["SHAKELAB_TOKEN"]
    path = Path(args.data_dir) / "token"
    if path.exists():
        return path.read_text().strip()
    sys.exit(f"no token: pass --token, set SHAKELAB_TOKEN, or point --data-dir at the service's data folder "
             f"(no {path})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Γ_f sweep of twin quenches via the REST API")
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--token")
    p.add_argument("--data-dir", default="./data")
    p.add_argument("--gamma-f", type=float, nargs="+", default=[3.4, 3.5, 3.6, 3.8, 4.0])
    p.add_argument("--realizations", type=int, default=3, help="seeds per Γ_f")
    p.add_argument("--duration", type=float, default=20.0, help="simulated s after the quench")
    p.add_argument("--lattice", type=int, default=10, help="cubes per side")
    p.add_argument("--model", default="spherocube")
    p.add_argument("--poll", type=float, default=1.0, help="s between status polls")
    args = p.parse_args(argv)

    auth = {"Authorization": f"Bearer {token_from(args)}"}
    with httpx.Client(base_url=args.url, timeout=30) as api:
        ids = []
        for gamma_f in args.gamma_f:
            for seed in range(args.realizations):
                reply = api.post("/api/runs", headers=auth, json={
                    "kind": "twin", "gamma_f": gamma_f, "duration": args.duration, "lattice": args.lattice,
                    "model": args.model, "seed": seed})
                if reply.status_code != 201:
                    print(f"Γ_f = {gamma_f}: refused ({reply.status_code}): {reply.json().get('detail')}")
                    return 1
                ids.append(reply.json()["id"])
        print(f"started {len(ids)} twin runs: {ids[0]}…{ids[-1]}")

        pending = set(ids)
        runs = {}
        while pending:
            time.sleep(args.poll)
            for run_id in sorted(pending):
                run = api.get(f"/api/runs/{run_id}").json()
                if run["status"] in ("queued", "running"):
                    continue
                pending.discard(run_id)
                runs[run_id] = run
                tau = run["tau_m"]
                shown = (f"τ_m = {tau['value_s']:.2f} s" if tau["value_s"] is not None
                         else f"not melted by {tau['lower_bound_s']} s")
                print(f"run {run_id}: Γ_f = {run['gamma_f']:.3f} seed {run['seed']}: {run['status']}, "
                      f"{shown}")
        failed = [r for r in runs.values() if r["status"] != "completed"]
        for r in failed:
            print(f"run {r['id']} {r['status']}: {r['error']}")

        fit = api.get("/api/fits/melting-time", params={"kind": "twin", "model": args.model,
                                                        "lattice": args.lattice})
        if fit.status_code == 422:
            print(f"no fit: {fit.json()['detail']}")
            return 1 if failed else 3
        fit.raise_for_status()
        f = fit.json()
        ci = f["ci"]
        print(f"Γ_c = {f['gamma_c']:.3f}  (95 % CI {ci['gamma_c']})")
        print(f"ν   = {f['nu']:.2f}  (95 % CI {ci['nu']})")
        print(f"A   = {f['A']:.3g} s; corr(Γ_c, ν) = {f['corr_gamma_c_nu']}; "
              f"AIC power law {f['aic']:.1f} vs {f['alternative']['name']} {f['alternative']['aic']:.1f}")
        return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
