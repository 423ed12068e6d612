"""``POST /label``, ``GET /label/{job_id}``, ``GET /label/{job_id}/results``."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import StreamingResponse

from oracle_service.jobs import JobRunner, dump_results
from oracle_service.schemas import LabelAccepted, LabelRequest, LabelStatus

router = APIRouter(tags=["label"])


def _runner(request: Request) -> JobRunner:
    runner: JobRunner | None = request.app.state.jobs
    if runner is None:
        raise HTTPException(503, "label jobs need a usable cache directory")
    return runner


@router.post("/label", status_code=202, response_model=LabelAccepted)
async def create_job(body: LabelRequest, request: Request) -> LabelAccepted:
    """Persist a labeling job and start it; answers at once with its id."""
    job_id = _runner(request).submit(body.items, body.backend, body.mode)
    return LabelAccepted(job_id=job_id, total=len(body.items))


@router.get("/label/{job_id}", response_model=LabelStatus, responses={404: {}})
async def job_status(job_id: str, request: Request) -> LabelStatus:
    """Progress of a job: how many items are labeled, how many failed."""
    status = _runner(request).store.status(job_id)
    if status is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return LabelStatus(
        job_id=status.job_id,
        state=status.state,  # type: ignore[arg-type]
        done=status.done,
        total=status.total,
        failed=status.failed,
        backend=status.backend,
        mode=status.mode,
        error=status.error,
    )


@router.get(
    "/label/{job_id}/results",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/x-ndjson": {}}}, 404: {}},
)
async def job_results(job_id: str, request: Request) -> StreamingResponse:
    """NDJSON, one ``{"index", "action", "label", "source"}`` per labeled item, by index."""
    store = _runner(request).store
    if store.job(job_id) is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return StreamingResponse(dump_results(store, job_id), media_type="application/x-ndjson")
