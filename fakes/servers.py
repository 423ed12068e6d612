"""Real servers, not fakes, that the tests and the replica benchmark start: the repository's
balancer (``deploy/nginx/nginx.conf``) run by a local nginx in front of local oracle replicas, and
a ``redis-server`` run as compose runs it. Here beside the fakes because both the tests and the
benchmarks use them (the benchmarks may not import the tests); the service never does.

The caller picks the loopback port (``trainer.oracle_process.free_port``, which
``tests.helpers.processes`` and ``benchmarks._util`` hand on), so that there is one way to pick one.

The main config is the repository's own file, reached through a link in the run's directory, so
that its ``include upstream.conf`` and ``include listen.conf`` find the files written there (one
``server 127.0.0.1:PORT`` line per replica, and the port to listen on) instead of compose's.
Everything nginx writes (pid, temporary files, logs) stays in that directory.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "deploy" / "nginx" / "nginx.conf"
SEARCH = ("/usr/sbin", "/usr/local/sbin", "/usr/local/nginx/sbin")  # off a non-root PATH


def find_nginx() -> str | None:
    """The nginx binary on PATH or in the usual sbin directories, or None."""
    found = shutil.which("nginx")
    if found:
        return found
    return next((str(Path(d) / "nginx") for d in SEARCH if (Path(d) / "nginx").exists()), None)


class Balancer:
    """nginx with the repository's config on ``127.0.0.1:port`` in front of ``upstreams``
    (``http://host:port`` URLs); ``start()`` then ``stop()``. ``config`` is another main config
    written as the repository's is (paths under the run's directory, ``include upstream.conf``
    and ``listen.conf``): a proxy of the tests' own in front of the balancer, say."""

    def __init__(
        self,
        upstreams: Sequence[str],
        directory: Path,
        port: int,
        *,
        binary: str | None = None,
        access_log: bool = True,
        server_options: str = "max_fails=1 fail_timeout=5s",
        config: Path = CONFIG,
    ) -> None:
        if not upstreams:
            raise ValueError("the balancer needs at least one upstream")
        found = binary or find_nginx()
        if found is None:
            raise FileNotFoundError("nginx is not installed (Debian: apt-get install nginx)")
        self.binary = found
        self.upstreams = [httpx.URL(u) for u in upstreams]
        self.directory = Path(directory)
        self.port = port
        self.url = f"http://127.0.0.1:{self.port}"
        self.access_log = access_log
        self.server_options = server_options  # of each `server` line, as compose's upstream.conf
        self.config = Path(config)
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def error_log_path(self) -> Path:
        return self.directory / "error.log"

    @property
    def access_log_path(self) -> Path:
        return self.directory / "access.log"

    def _write_config(self) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)  # nginx makes its temp dirs in it
        servers = "".join(
            f"server {u.host}:{u.port} {self.server_options};\n" for u in self.upstreams
        )
        (self.directory / "upstream.conf").write_text(servers)
        (self.directory / "listen.conf").write_text(f"listen 127.0.0.1:{self.port};\n")
        main = self.directory / "nginx.conf"
        if main.is_symlink() or main.exists():
            main.unlink()
        main.symlink_to(self.config)  # the repository's file itself, not a copy
        return main

    def command(self) -> list[str]:
        main = self._write_config()
        # As root, nginx would run its workers as `nobody`, who cannot enter a private
        # temporary directory; they run as the caller instead.
        user = "user root;" if os.geteuid() == 0 else ""
        return [
            self.binary,
            "-p", f"{self.directory}/",
            "-c", str(main),
            "-g", f"daemon off; {user}",
        ]  # fmt: skip

    def check(self) -> None:
        """``nginx -t`` on the config: RuntimeError with nginx's words when it is refused."""
        out = subprocess.run([*self.command(), "-t"], capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"nginx refuses {self.config}:\n{out.stderr}")

    def start(self, timeout: float = 15.0) -> Balancer:
        command = self.command()
        stdout = self.access_log_path.open("ab") if self.access_log else subprocess.DEVNULL
        with self.error_log_path.open("ab") as stderr:
            self.proc = subprocess.Popen(command, stdout=stdout, stderr=stderr)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"nginx exited with {self.proc.returncode}:\n{self.error_log()[-3000:]}"
                )
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"nginx did not listen on {self.port} within {timeout}s")

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM (nginx's fast shutdown), then SIGKILL after ``timeout`` seconds."""
        if self.proc is None or not self.running():
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout)

    def error_log(self) -> str:
        path = self.error_log_path
        return path.read_text(errors="replace") if path.exists() else ""

    def access_lines(self) -> list[str]:
        if not self.access_log_path.exists():
            return []
        return self.access_log_path.read_text(errors="replace").splitlines()

    def __enter__(self) -> Balancer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class RedisProcess:
    """``redis-server`` on loopback ``port`` in ``directory``, append-only file fsynced on every
    write (as docker-compose.yml runs it); ``start()`` then ``stop()``."""

    def __init__(self, directory: Path, port: int, binary: str | None = None) -> None:
        found = (
            binary
            or shutil.which("redis-server")
            or ("/usr/bin/redis-server" if Path("/usr/bin/redis-server").exists() else None)
        )
        if found is None:
            raise FileNotFoundError("redis-server is not installed (Debian: apt-get install redis)")
        self.binary = found
        self.directory = Path(directory)
        self.port = port
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = 20.0) -> RedisProcess:
        self.directory.mkdir(parents=True, exist_ok=True)
        with (self.directory / "redis.log").open("ab") as log:
            self.proc = subprocess.Popen(
                [
                    self.binary, "--port", str(self.port), "--bind", "127.0.0.1",
                    "--dir", str(self.directory), "--appendonly", "yes",
                    "--appendfsync", "always", "--save", "",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
            )  # fmt: skip
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"redis-server exited with {self.proc.returncode}")
            if self.ping():
                return self
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"redis-server on port {self.port} did not answer within {timeout}s")

    def ping(self) -> bool:
        """Whether the server answers PING now."""
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s:
                s.sendall(b"PING\r\n")
                return s.recv(64).startswith(b"+PONG")
        except OSError:
            return False

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout)

    def __enter__(self) -> RedisProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
