"""/presets and /health."""

from __future__ import annotations

import functools
import socket

import orjson
from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from api.deps import DbDep, Read
from api.schemas import Health, Preset, PresetList, WriteErrorOut, iso
from engine.errors import SpecError
from engine.presets import PRESETS, preset_scene
from store import health

router = APIRouter(tags=["meta"])

PROBE_SOURCE = f"api:{socket.gethostname()}"
"""This host's row in ``write_probes``."""


@functools.cache
def _presets_json() -> bytes:
    """The listing, built and serialised once per process: the presets are constants (gait-lab's
    explicit positions are 450 KB of JSON, 1 s through the generic encoder). A preset whose data
    is not on this host (gait-lab without its recording: ``MOCAP_REALDATA_DIR``) is left out."""
    listed = []
    for name in sorted(PRESETS):
        try:
            listed.append(Preset(name=name, description=PRESETS[name], scene=preset_scene(name)))
        except SpecError:
            continue
    return orjson.dumps(PresetList(presets=listed).model_dump(mode="json"))


@router.get("/presets", response_model=PresetList, dependencies=[Read])
def presets() -> Response:
    """The named reference scenes, each with its description (the one ``python -m engine
    presets`` prints) and its scene in full (those whose data this host has)."""
    return Response(_presets_json(), media_type="application/json")


@router.get("/health", response_model=Health,
            responses={503: {"model": Health, "description": "The database is unreachable."}})
def get_health(db: DbDep) -> Health | JSONResponse:
    """Database reachable and writable, queue depth, workers seen in the last minute.
    ``degraded`` (200: reads still work) while the probe write or a worker's writes fail."""
    state = health.check(db, PROBE_SOURCE)
    if state is None:
        body = Health(status="unavailable", database=False, writable=None, queue_depth=None,
                      running=None, workers_seen_last_minute=None)
        return JSONResponse(body.model_dump(mode="json"), status_code=503)
    errors = [WriteErrorOut(source=e.source, message=e.message, at=iso(e.at))
              for e in state.write_errors]
    return Health(status="degraded" if errors else "ok", database=True,
                  writable=state.probe_error is None,
                  write_errors=errors, queue_depth=state.queued, running=state.running,
                  workers_seen_last_minute=state.workers)
