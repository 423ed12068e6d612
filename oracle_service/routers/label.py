"""``POST /label``, ``GET /label/{job_id}``, ``GET /label/{job_id}/results``,
``POST /label/{job_id}/resume``."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import StreamingResponse

from oracle_service.errors import ConfigError
from oracle_service.jobs import JobRunner, JobStatus, dump_results
from oracle_service.schemas import LabelAccepted, LabelRequest, LabelStatus

router = APIRouter(tags=["label"])


def _runner(request: Request) -> JobRunner:
    runner: JobRunner | None = request.app.state.jobs
    if runner is None:
        raise HTTPException(503, "label jobs need a usable cache directory")
    return runner


def _status(status: JobStatus) -> LabelStatus:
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


@router.post("/label", status_code=202, response_model=LabelAccepted, responses={507: {}, 422: {}})
async def create_job(body: LabelRequest, request: Request) -> LabelAccepted:
    """Persist a labeling job and start it; answers at once with its id (507 when the disk
    under the cache directory is full)."""
    job_id = await _runner(request).submit(body.items, body.backend, body.mode)
    return LabelAccepted(job_id=job_id, total=len(body.items))


@router.get("/label/{job_id}", response_model=LabelStatus, responses={404: {}})
async def job_status(job_id: str, request: Request) -> LabelStatus:
    """Progress of a job: how many items are labeled, how many failed."""
    status = await _runner(request).status(job_id)
    if status is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return _status(status)


@router.post(
    "/label/{job_id}/resume",
    status_code=202,
    response_model=LabelStatus,
    responses={404: {}, 409: {}, 507: {}},
)
async def resume_job(job_id: str, request: Request) -> LabelStatus:
    """Set a failed job (a full disk, say) going again; its labeled items stay labeled.
    409 when the job is not failed, 507 while the disk is still full."""
    try:
        status = await _runner(request).resume_job(job_id)
    except ConfigError as exc:
        raise HTTPException(409, str(exc)) from exc
    if status is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return _status(status)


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
