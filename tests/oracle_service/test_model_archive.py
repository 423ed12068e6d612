"""Model files the oracle refuses without reading them (issue 27, item 6).

* A zip bomb: a 2 MB model archive whose array unpacks to 2 GB was refused only after 11.7 s,
  at 4.2 GB of memory. Its zip directory says what it unpacks to: refused from that, before
  anything is read (a real oracle over HTTP, its peak memory read from ``/proc``).
* A path that is no model file this oracle can read is refused in one set of words whether it
  is missing, forbidden, a directory or a FIFO: a refusal does not tell what lies there.
"""

from __future__ import annotations

import io
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
import zlib
from pathlib import Path

import httpx
import numpy as np
import pytest

from oracle_service.errors import ModelRefused
from oracle_service.surrogate_model import load
from tests.conftest import ROOT

ADMIN = {"X-Admin-Key": "adm"}
CHUNK = 1 << 20  # [bytes] of zeros per deflate block
CHUNKS = 2047  # the array: 2047 MiB of zeros


def _zip(entries: list[tuple[str, int, bytes, int, int]]) -> bytes:
    """A zip archive of (name, method, data, crc, unpacked size) entries, written by hand: the
    bomb's entry is deflated once, block by block, never compressed from 2 GB of input."""
    out, central = io.BytesIO(), io.BytesIO()
    for name, method, data, crc, size in entries:
        offset = out.tell()
        raw = name.encode()
        common = struct.pack("<HHHHIII", 0, method, 0, 0x21, crc, len(data), size)
        out.write(b"PK\x03\x04" + struct.pack("<H", 20) + common + struct.pack("<HH", len(raw), 0))
        out.write(raw + data)
        central.write(b"PK\x01\x02" + struct.pack("<HH", 20, 20) + common)
        central.write(struct.pack("<HHHHHII", len(raw), 0, 0, 0, 0, 0, offset) + raw)
    start, directory = out.tell(), central.getvalue()
    out.write(directory)
    n = len(entries)
    out.write(b"PK\x05\x06" + struct.pack("<HHHHIIH", 0, 0, n, n, len(directory), start, 0))
    return out.getvalue()


def zip_bomb(path: Path) -> Path:
    """A skops archive of ``{"format": 2, "pipeline": <array>, ...}`` whose array is 2047 MiB of
    float64 zeros (the schema is skops's own; the array's entry is the bomb)."""
    import skops.io as sio

    small = zipfile.ZipFile(io.BytesIO(sio.dumps({"format": 2, "pipeline": np.zeros(4)})))
    array = next(name for name in small.namelist() if name.endswith(".npy"))
    schema = small.read("schema.json")
    header = io.BytesIO()
    shape = (CHUNKS * CHUNK // 8,)
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": shape}
    )
    deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
    head = deflate.compress(header.getvalue()) + deflate.flush(zlib.Z_FULL_FLUSH)
    block = deflate.compress(b"\0" * CHUNK) + deflate.flush(zlib.Z_FULL_FLUSH)  # the same each
    data = head + block * CHUNKS + deflate.flush()
    size = len(header.getvalue()) + CHUNK * CHUNKS
    # The CRC is left 0: a reader finds it wrong only after unpacking the whole entry.
    path.write_bytes(
        _zip(
            [("schema.json", 0, schema, zlib.crc32(schema), len(schema)), (array, 8, data, 0, size)]
        )
    )
    return path


def _peak_rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    return int(next(line for line in status if line.startswith("VmHWM:")).split()[1]) / 1024


def test_a_zip_bomb_is_refused_before_it_is_read(oracle_server, tmp_path: Path) -> None:
    bomb = zip_bomb(tmp_path / "bomb.skops")
    assert bomb.stat().st_size < 3_000_000
    assert sum(i.file_size for i in zipfile.ZipFile(bomb).infolist()) > 2_000_000_000
    server = oracle_server(ORACLE_CHAIN="cache,surrogate,heuristic", ORACLE_ADMIN_KEY="adm")
    assert server.proc is not None
    put = {"chain": ["cache", "surrogate", "heuristic"], "surrogate_path": str(bomb)}
    refused = httpx.put(server.url + "/backend", json=put, headers=ADMIN, timeout=120)
    assert refused.status_code == 422, refused.text
    detail = refused.json()["detail"]
    assert "unpack to 2,146 MB" in detail and "ORACLE_SURROGATE_MAX_UNPACKED_MB" in detail, detail
    assert str(tmp_path) not in detail  # the file by its name only
    # Nothing of it was unpacked: the process never held a fraction of the 2 GB.
    assert _peak_rss_mb(server.proc.pid) < 1000
    link = httpx.get(server.url + "/backend").json()["links"]["surrogate"]
    assert link["available"] is False and "unpack to" in link["detail"]


def test_the_limit_is_a_setting(tmp_path: Path, app_client) -> None:
    import skops.io as sio

    archive = tmp_path / "forty-kb.skops"
    archive.write_bytes(sio.dumps({"format": 2, "pipeline": np.zeros(5000)}))
    client = app_client(
        chain="cache,surrogate,heuristic",
        surrogate_path=archive,
        surrogate_max_unpacked_mb=0.01,  # 10 kB
    )
    link = client.get("/backend").json()["links"]["surrogate"]
    assert link["available"] is False, link
    assert "unpack to 0 MB, over the limit of 0 MB" in link["detail"], link


def _refusal(path: Path) -> str:
    with pytest.raises(ModelRefused) as refused:
        load(path)
    return str(refused.value)


def test_missing_forbidden_and_not_files_are_refused_alike(tmp_path: Path) -> None:
    (tmp_path / "a.skops").mkdir()  # a directory
    os.mkfifo(tmp_path / "b.skops")  # opened without blocking
    (tmp_path / "file").write_text("x")
    shown = {
        _refusal(tmp_path / "missing" / "c.skops").replace("c.skops", "NAME"),
        _refusal(tmp_path / "a.skops").replace("a.skops", "NAME"),
        _refusal(tmp_path / "b.skops").replace("b.skops", "NAME"),
        _refusal(tmp_path / "file" / "d.skops").replace("d.skops", "NAME"),  # not a directory
    }
    assert shown == {"no surrogate model file at NAME that this oracle can read"}
    long = _refusal(tmp_path / ("0" * 5000))  # longer than any file name
    assert long.startswith("no surrogate model file at 000") and len(long) < 200


@pytest.mark.slow  # a Python process as user nobody
def test_a_file_it_may_not_read_is_refused_as_a_missing_one() -> None:
    """As the image runs it (uid 10001): a root-only file and no file, side by side."""
    as_nobody: list[str] = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("setpriv (util-linux) is needed to read as another user")
        as_nobody = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
        probe = subprocess.run(
            [*as_nobody, sys.executable, "-c", "import oracle_service.surrogate_model"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        if probe.returncode != 0:  # e.g. a checkout in a folder only root may enter
            pytest.skip(
                "user nobody cannot run this checkout's Python here (its folder or virtualenv "
                f"is not readable by others): {probe.stderr.strip().splitlines()[-1:]}"
            )
    directory = Path(tempfile.mkdtemp(prefix="models-", dir="/tmp"))
    try:
        directory.chmod(0o755)
        secret = directory / "secret.skops"
        secret.write_bytes(b"PK\x05\x06" + b"\0" * 18)  # an empty zip, readable by its owner only
        secret.chmod(0o600)
        code = (
            "import sys\n"
            "from oracle_service.surrogate_model import load\n"
            "for path in sys.argv[1:]:\n"
            "    try:\n"
            "        load(path)\n"
            "    except Exception as exc:\n"
            "        print(type(exc).__name__, str(exc).replace(path.rsplit('/', 1)[1], 'NAME'))\n"
        )
        done = subprocess.run(
            [*as_nobody, sys.executable, "-c", code, str(secret), str(directory / "none.skops")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr
        forbidden, missing = done.stdout.splitlines()
        assert forbidden == missing
        assert missing == "ModelRefused no surrogate model file at NAME that this oracle can read"
    finally:
        shutil.rmtree(directory)
