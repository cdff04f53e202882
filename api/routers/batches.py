"""/batches: sweeps as jobs, and their aggregated table."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response

from api import services
from api.bodies import JsonBodyRoute
from api.deps import DbDep, Read, SettingsDep, Write
from api.formats import table_csv
from api.problems import ProblemError
from api.responses import CSV_200, problems
from api.routers.jobs import Format, wants_csv
from api.schemas import BatchAccepted, BatchBody, BatchCancelled, BatchOut
from store import queue
from store.models import MAX_ID

router = APIRouter(prefix="/batches", tags=["batches"], route_class=JsonBodyRoute)

BatchId = Annotated[int, Path(ge=1, le=MAX_ID)]


@router.post("", status_code=202, response_model=BatchAccepted, dependencies=[Write],
             responses=problems(401, 413, 422))
def submit(body: BatchBody, response: Response, db: DbDep, settings: SettingsDep) -> BatchAccepted:
    """Queue the cartesian product of the sweep x repeats (seeds base.seed + r) as jobs."""
    batch_id, count = services.create_batch(db, settings, body)
    response.headers["Location"] = f"/batches/{batch_id}"
    return BatchAccepted(id=batch_id, job_count=count, url=f"/batches/{batch_id}")


@router.post("/{batch_id}/cancel", response_model=BatchCancelled, dependencies=[Write],
             responses={202: {"description": "Some jobs were running: they stop at their next "
                              "frame.", "model": BatchCancelled}, **problems(401, 404, 422)})
def cancel(batch_id: BatchId, db: DbDep, response: Response) -> BatchCancelled:
    """Cancel the whole batch: every queued job at once, every running one at its next frame
    (as `POST /jobs/{id}/cancel` does). 200, or 202 when running jobs were asked to stop;
    finished jobs are left as they are (cancelling a finished batch is a 200 with zeros)."""
    done = queue.cancel_batch(db, batch_id)
    if done is None:
        raise ProblemError(404, f"no batch {batch_id}", type_="/problems/not-found")
    if done.stopping:
        response.status_code = 202
    return BatchCancelled(id=batch_id, cancelled=done.cancelled, stopping=done.stopping,
                          counts=services.batch_counts(db, batch_id))


@router.get("/{batch_id}", response_model=BatchOut, dependencies=[Read],
            responses={**CSV_200, **problems(401, 404, 409, 422)})
def get_batch(
    batch_id: BatchId, db: DbDep, request: Request, format: Format = None
) -> Response | BatchOut:
    """Counts by status and one row per sweep point over the jobs finished so far (the table
    fills in while the batch runs; `done` says when every job has finished). The CSV is 409
    until the first job finishes."""
    batch, counts, table, done = services.batch_state(db, batch_id)
    if wants_csv(request, format):
        if table is None:
            raise ProblemError(409, f"batch {batch_id} has no finished job yet",
                               type_="/problems/not-finished", title="Not finished")
        return Response(table_csv(table), media_type="text/csv")
    return BatchOut(id=batch_id, name=batch.name, job_count=batch.job_count, repeats=batch.repeats,
                    sweep=batch.sweep, counts=counts, done=done, table=table,
                    thesis_reference=services.on_thesis_presets(batch.base, batch.sweep))
