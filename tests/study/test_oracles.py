"""trainer.study.oracles: the surrogate's recommended threshold is read from the file that
``surrogate.fit`` writes in its report, not from the model file through the service's code."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from surrogate.fit import RECOMMENDATION as WRITTEN
from trainer.study.oracles import RECOMMENDATION, recommended_threshold
from trainer.study.spec import StudyError


def test_the_study_reads_the_file_the_fit_writes(tmp_path: Path) -> None:
    assert RECOMMENDATION == WRITTEN
    report = tmp_path / "report"
    report.mkdir()
    (report / RECOMMENDATION).write_text(json.dumps({"threshold": 0.85, "summary": "met"}))
    assert recommended_threshold(report, tmp_path / "model.skops") == 0.85
    (report / RECOMMENDATION).write_text(json.dumps({"threshold": None, "summary": "NOT"}))
    assert recommended_threshold(report, tmp_path / "model.skops") is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, r"cannot read .*recommendation\.json .*delete .*model\.skops to fit it again"),
        ("{not json", r"cannot read .*recommendation\.json"),
        ('{"summary": "no threshold key"}', r"cannot read .*'threshold'"),
        ('{"threshold": 1.5}', r"a number in \[0, 1\] or null, got 1\.5"),
        ('{"threshold": "0.9"}', r"a number in \[0, 1\] or null, got '0\.9'"),
    ],
)
def test_a_missing_or_bad_recommendation_is_an_error_saying_what_to_do(
    tmp_path: Path, text: str | None, message: str
) -> None:
    if text is not None:
        (tmp_path / RECOMMENDATION).write_text(text)
    with pytest.raises(StudyError, match=message):
        recommended_threshold(tmp_path, tmp_path / "model.skops")
