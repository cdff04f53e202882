"""/presets and /health."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from api.deps import DbDep, Read
from api.schemas import Health, Preset, PresetList
from engine.presets import PRESETS, preset_scene
from store import health

router = APIRouter(tags=["meta"])


@router.get("/presets", response_model=PresetList, dependencies=[Read])
def presets() -> PresetList:
    """The named reference scenes, in full."""
    return PresetList(presets=[Preset(name=n, scene=preset_scene(n)) for n in sorted(PRESETS)])


@router.get("/health", response_model=Health,
            responses={503: {"model": Health, "description": "The database is unreachable."}})
def get_health(db: DbDep) -> Health | JSONResponse:
    """Database reachable, queue depth, workers seen in the last minute."""
    state = health.check(db)
    if state is None:
        body = Health(status="unavailable", database=False, queue_depth=None, running=None,
                      workers_seen_last_minute=None)
        return JSONResponse(body.model_dump(), status_code=503)
    queued, running, workers = state
    return Health(status="ok", database=True, queue_depth=queued, running=running,
                  workers_seen_last_minute=workers)
