"""The service's one exception tree: every error it raises on purpose is an ``OracleError``,
and the tree drawn in ``oracle_service.errors``' docstring is the real one."""

from __future__ import annotations

import inspect
import re

from oracle_service import errors


def _classes() -> dict[str, type[BaseException]]:
    return {
        name: value
        for name, value in vars(errors).items()
        if inspect.isclass(value) and issubclass(value, BaseException)
    }


def test_every_error_is_under_oracle_error():
    for name, cls in _classes().items():
        assert issubclass(cls, errors.OracleError), name


def test_the_docstring_draws_every_class_under_its_real_parent():
    doc = errors.__doc__ or ""
    drawn: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    for line in doc.splitlines():
        match = re.match(r"^(\s*)(?:[│ ]*)(?:[├└]── )?([A-Z]\w+)\b", line)
        if not match or match.group(2) not in _classes():
            continue
        depth = line.find(match.group(2))
        while stack and stack[-1][0] >= depth:
            stack.pop()
        if stack:
            drawn[match.group(2)] = stack[-1][1]
        stack.append((depth, match.group(2)))
    classes = _classes()
    assert set(drawn) | {"OracleError"} == set(classes)
    for name, parent in drawn.items():
        assert classes[parent] in classes[name].__bases__, (name, parent)


def test_moved_errors_keep_their_messages():
    assert "exceeds the limit of 1024" in str(errors.BatchTooLarge(1025, 1024))
    assert "more than 1024 items" in str(errors.BatchTooLarge(None, 1024))
    assert str(errors.BodyTooLarge(65536)) == "request body exceeds the limit of 65536 bytes"
