"""The study's one error: a study file, an override or a run that cannot go on, with why."""

from __future__ import annotations


class StudyError(ValueError):
    """A study file or override that cannot be run, with the reason."""
