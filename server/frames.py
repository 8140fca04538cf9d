"""One stored twin frame as the API serves it: cube centres, rotation about the vertical, state."""

from __future__ import annotations

from fastapi import HTTPException

from server.routes.common import finite_list


def frame_view(ref) -> dict:
    """``GET /api/runs/{id}/frames/{k}`` for the frame reference ``ref`` (a ``frames`` row)."""
    try:
        from twin.frames import read_frames
        from twin.observables import LayerObservables
    except ImportError as exc:
        raise HTTPException(status_code=503, detail=f"frames cannot be read here: {exc}") from None
    try:
        frame = read_frames(ref.path)[ref.k]
    except (OSError, IndexError, KeyError, ValueError) as exc:
        raise HTTPException(status_code=404, detail=f"frame {ref.k} cannot be read from {ref.path}: "
                                                    f"{exc}") from None
    from server.twin_worker import rdf_range

    obs = LayerObservables(side=frame.side, box=frame.box, r_max=rdf_range(frame.side, frame.box))
    res = obs.compute(frame)
    pos = frame.positions
    return {"k": ref.k, "t_s": float(frame.t), "side": float(frame.side),
            "box": [float(b) for b in frame.box],
            "x": finite_list(pos[:, 0]), "y": finite_list(pos[:, 1]), "z": finite_list(pos[:, 2]),
            "theta": finite_list(res.theta), "state": res.states()}
