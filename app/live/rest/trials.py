"""REST over the recorded trials (`/api/trials`: the list, one's metadata and metrics, its
samples as CSV or Parquet), read through the recorder (app.recording). TRIAL_REFUSALS: the
status code of each of its errors.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import Response, StreamingResponse

from app.live.rest.problems import TrialId, problems
from app.recording.export import parquet_bytes
from app.recording.reader import ReadError
from app.recording.recorder import RecordedTrials, RecordingUnavailable

TRIAL_REFUSALS: dict[type[Exception], int] = {RecordingUnavailable: 503, ReadError: 503}
"""Status code of each of the trials' errors (ReadError: the file and SQLite's reason)."""


async def _recorder(request: Request) -> RecordedTrials:
    recorder: RecordedTrials = request.app.state.recorder
    return recorder


RecorderOf = Annotated[RecordedTrials, Depends(_recorder)]


def _trial(trial_id: TrialId, recorder: RecorderOf) -> dict[str, Any]:
    """The trial `trial_id`'s metadata (read from the database, in the threadpool); 404 if
    there is none."""
    found = recorder.trial(trial_id)
    if found is None:
        raise HTTPException(404, f"trial_id: no trial {trial_id}")
    return found


TrialFor = Annotated[dict[str, Any], Depends(_trial)]
"""The metadata of the path's `trial_id`, or 404."""


router = APIRouter(prefix="/api/trials")


@router.get(
    "", summary="recorded trials, newest first (metadata and metrics)", responses=problems(503)
)
def list_trials(recorder: RecorderOf) -> list[dict[str, Any]]:
    return recorder.trials()


@router.get(
    "/{trial_id}", summary="a trial's metadata, metrics and sample count",
    responses=problems(404, 422, 503),
)  # fmt: skip
def get_trial(found: TrialFor) -> dict[str, Any]:
    return found


@router.get(
    "/{trial_id}/samples.csv",
    summary="a trial's samples as CSV (columns app.loop.station.SAMPLE_COLUMNS)",
    response_class=StreamingResponse,
    responses=problems(404, 422, 503),
)
def samples_csv(trial_id: TrialId, found: TrialFor, recorder: RecorderOf) -> StreamingResponse:
    return StreamingResponse(
        recorder.samples_csv(trial_id),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.csv"'},
    )


@router.get(
    "/{trial_id}/samples.parquet",
    summary="a trial's samples as Parquet (zstd; the CSV's columns, float64)",
    response_class=Response,
    responses={200: {"content": {"application/vnd.apache.parquet": {}}},
               **problems(404, 422, 503)},
)  # fmt: skip
def samples_parquet(trial_id: TrialId, found: TrialFor, recorder: RecorderOf) -> Response:
    return Response(
        parquet_bytes(recorder.samples_table(trial_id)),
        media_type="application/vnd.apache.parquet",
        headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.parquet"'},
    )
