"""A measurement's record file: JSON lines appended as each item is measured, read back on a
rerun so that nothing measured is measured again (a run longer than one sitting is done in
parts, and a crash loses at most the item in flight). The local model's benchmarks
(``benchmarks.local_llm``, ``benchmarks.prompt_variants``) and the prompt teacher's
(``benchmarks.prompt_teacher --record``) keep theirs in it.

Each line is one JSON object; :func:`key` of its identifying fields says which item it is (an
item recorded twice: the later line counts). A line cut short by a crash (the last one,
unterminated) is ignored on reading and rewritten."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

Item = dict[str, Any]


def key(item: Item, fields: Iterable[str]) -> tuple[Any, ...]:
    """The identity of ``item``: its values of ``fields``, in order."""
    return tuple(item[f] for f in fields)


class Record:
    """The items of ``path`` by their :func:`key` of ``fields``; :meth:`add` appends one."""

    def __init__(self, path: Path | None, fields: tuple[str, ...]) -> None:
        self.path = path
        self.fields = fields
        self.items: dict[tuple[Any, ...], Item] = {}
        self._keep: int | None = None  # bytes to keep of a file whose last line is cut short
        if path is not None and path.exists():
            raw = path.read_bytes()
            text = raw.decode("utf-8", errors="replace")
            lines = text.splitlines()
            for n, line in enumerate(lines, 1):
                if not line.strip():
                    continue
                try:
                    item = json.loads(line)
                except json.JSONDecodeError:
                    if n == len(lines) and not text.endswith("\n"):
                        continue  # the line a crash cut short: measured again
                    raise ValueError(f"{path}:{n} is not a JSON line: {line[:80]!r}") from None
                missing = [f for f in fields if f not in item]
                if missing:
                    raise ValueError(f"{path}:{n} lacks {missing} (a record of another kind?)")
                self.items[key(item, fields)] = item
            if raw and not raw.endswith(b"\n"):
                self._keep = raw.rfind(b"\n") + 1

    def __contains__(self, identity: tuple[Any, ...]) -> bool:
        return identity in self.items

    def __len__(self) -> int:
        return len(self.items)

    def add(self, item: Item) -> None:
        """Keep ``item`` and append it to the file (flushed and synced: it survives a crash)."""
        self.items[key(item, self.fields)] = item
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self._keep is not None:  # drop the line a crash cut short before appending
            os.truncate(self.path, self._keep)
            self._keep = None
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(item, separators=(",", ":")) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def select(self, **where: Any) -> Iterator[Item]:
        """The items whose fields equal ``where``'s values."""
        for item in self.items.values():
            if all(item.get(k) == v for k, v in where.items()):
                yield item
