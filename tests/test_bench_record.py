"""``benchmarks._record``: the record file of a resumable measurement, which the local model's
benchmarks and the prompt teacher's share. In-process."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks._record import Record, key


def test_a_record_drops_the_line_a_crash_cut_short(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    record = Record(path, ("k",))
    record.add({"k": 1, "v": "a"})
    record.add({"k": 2, "v": "b"})
    with path.open("a") as f:
        f.write('{"k": 3, "v"')  # killed mid-line
    again = Record(path, ("k",))
    assert sorted(k for (k,) in again.items) == [1, 2] and (3,) not in again
    again.add({"k": 3, "v": "c"})
    assert [json.loads(line)["k"] for line in path.read_text().splitlines()] == [1, 2, 3]
    assert Record(path, ("k",)).items[(3,)]["v"] == "c"
    path.write_text('{"k": 1}\nnot json\n{"k": 2}\n')
    with pytest.raises(ValueError, match=r"r\.jsonl:2 is not a JSON line"):
        Record(path, ("k",))
    path.write_text('{"k": 1}\n')
    with pytest.raises(ValueError, match="lacks \\['other'\\]"):
        Record(path, ("other",))


def test_items_by_their_fields_the_later_line_counting(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "r.jsonl"
    record = Record(path, ("setting", "seed"))
    assert len(record) == 0 and not path.exists()  # nothing recorded yet: no file needed
    record.add({"setting": "train", "seed": 0, "v": 1})
    record.add({"setting": "dilu", "seed": 0, "v": 2})
    record.add({"setting": "train", "seed": 0, "v": 3})  # measured again: the later counts
    again = Record(path, ("setting", "seed"))
    assert len(again) == 2 and ("train", 0) in again
    assert [i["v"] for i in again.select(setting="train")] == [3]
    assert key({"seed": 4, "setting": "x"}, ("setting", "seed")) == ("x", 4)
    memory = Record(None, ("k",))  # no file: kept in memory only
    memory.add({"k": 1})
    assert (1,) in memory and not list(tmp_path.glob("*.jsonl"))
