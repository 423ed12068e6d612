"""``POST /label``, ``GET /label/{job_id}``, ``GET /label/{job_id}/results``,
``POST /label/{job_id}/resume``."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException, Request
from fastapi.responses import StreamingResponse

from oracle_service.contract.schemas import ErrorDetail, LabelAccepted, LabelRequest, LabelStatus
from oracle_service.errors import BackendUnavailable, ConfigError
from oracle_service.http.deps import JobsDep
from oracle_service.http.routers._route import body_schema, oracle_router
from oracle_service.jobs import JobStatus, dump_results

router = oracle_router("label")

Responses = dict[int | str, dict[str, Any]]
_NO_STORE: Responses = {503: {"description": "no usable cache directory", "model": ErrorDetail}}
_FULL: Responses = {
    507: {"description": "the disk under the cache directory is full", "model": ErrorDetail}
}
_NO_JOB: Responses = {404: {"description": "no such job", "model": ErrorDetail}}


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


@router.post(
    "/label",
    status_code=202,
    response_model=LabelAccepted,
    openapi_extra=body_schema(LabelRequest),
    responses={
        422: {
            "description": "malformed items, or a backend that cannot label",
            "model": ErrorDetail,
        },
        **_NO_STORE,
        **_FULL,
    },
)
async def create_job(request: Request, runner: JobsDep) -> LabelAccepted:
    """Persist a labeling job and start it; answers at once with its id (507 when the disk
    under the cache directory is full)."""
    # A big body is validated in the label worker's process (the body rules are the same).
    job = await runner.parse(await request.body())
    job_id = await runner.submit(job)
    return LabelAccepted(job_id=job_id, total=len(job.items))


@router.get("/label/{job_id}", response_model=LabelStatus, responses={**_NO_JOB, **_NO_STORE})
async def job_status(job_id: str, runner: JobsDep) -> LabelStatus:
    """Progress of a job: how many items are labeled, how many failed."""
    status = await runner.status(job_id)
    if status is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return _status(status)


@router.post(
    "/label/{job_id}/resume",
    status_code=202,
    response_model=LabelStatus,
    responses={
        **_NO_JOB,
        409: {"description": "the job is not failed", "model": ErrorDetail},
        **_NO_STORE,
        **_FULL,
    },
)
async def resume_job(job_id: str, runner: JobsDep) -> LabelStatus:
    """Set a failed job (a full disk, say) going again; its labeled items stay labeled.
    409 when the job is not failed, 507 while the disk is still full."""
    try:
        status = await runner.resume_job(job_id)
    except ConfigError as exc:
        raise HTTPException(409, str(exc)) from exc
    if status is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return _status(status)


@router.get(
    "/label/{job_id}/results",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/x-ndjson": {}}}, **_NO_JOB, **_NO_STORE},
)
async def job_results(job_id: str, runner: JobsDep) -> StreamingResponse:
    """NDJSON, one ``{"index", "action", "label", "source"}`` per labeled item, by index."""
    store = runner.store
    try:
        job = await store.job(job_id)
    except runner.retry_later as exc:  # a shared store that does not answer
        raise BackendUnavailable(f"the label job store does not answer: {exc}") from exc
    if job is None:
        raise HTTPException(404, f"no label job {job_id!r}")
    return StreamingResponse(dump_results(store, job_id), media_type="application/x-ndjson")
