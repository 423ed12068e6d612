"""Real servers, not fakes, that the tests and the replica benchmark start: the repository's
balancer (``deploy/nginx/nginx.conf``) run by a local nginx in front of local oracle replicas, and
a ``redis-server`` run as compose runs it. Here beside the fakes because both the tests and the
benchmarks use them (the benchmarks may not import the tests); the service never does.

The caller picks the loopback port (``common.processes.free_port``, which
``tests.helpers.processes`` and ``benchmarks._util`` hand on), so that there is one way to pick one;
a server that loses it to another process before it binds it is started on a fresh one, so
``url`` is read after ``start()``.
Both are :class:`common.processes.ServerProcess` subclasses: the project's one launcher starts
them with their logs, waits until they answer, stops them (SIGTERM, then SIGKILL) and ends them
with the process that started them.

The main config is the repository's own file, reached through a link in the run's directory, so
that its ``include upstream.conf`` and ``include listen.conf`` find the files written there (one
``server 127.0.0.1:PORT`` line per replica, and the port to listen on) instead of compose's.
Everything nginx writes (pid, temporary files, logs) stays in that directory.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from collections.abc import Sequence
from pathlib import Path

import httpx

from common.processes import ServerProcess, listening

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "deploy" / "nginx" / "nginx.conf"
SEARCH = ("/usr/sbin", "/usr/local/sbin", "/usr/local/nginx/sbin")  # off a non-root PATH


def find_nginx() -> str | None:
    """The nginx binary on PATH or in the usual sbin directories, or None."""
    found = shutil.which("nginx")
    if found:
        return found
    return next((str(Path(d) / "nginx") for d in SEARCH if (Path(d) / "nginx").exists()), None)


class Balancer(ServerProcess):
    """nginx with the repository's config on ``127.0.0.1:port`` in front of ``upstreams``
    (``http://host:port`` URLs); ``start()`` then ``stop()`` (SIGTERM: nginx's fast shutdown).
    ``config`` is another main config written as the repository's is (paths under the run's
    directory, ``include upstream.conf`` and ``listen.conf``): a proxy of the tests' own in
    front of the balancer, say. nginx's stderr goes to ``error.log``, its access log (stdout)
    to ``access.log`` unless ``access_log`` is False."""

    what = "nginx"
    startup_timeout = 15.0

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
        self.port: int = port  # a fresh one when another process takes it first (start)
        self.access_log = access_log
        self.server_options = server_options  # of each `server` line, as compose's upstream.conf
        self.config = Path(config)
        super().__init__(
            self.directory / "error.log",
            stdout=self.access_log_path if access_log else subprocess.DEVNULL,
        )

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def error_log_path(self) -> Path:
        return self.log_path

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

    def answers(self) -> bool:
        return listening(self.port)

    def error_log(self) -> str:
        return self.log(chars=1 << 30)

    def access_lines(self) -> list[str]:
        if not self.access_log_path.exists():
            return []
        return self.access_log_path.read_text(errors="replace").splitlines()


class RedisProcess(ServerProcess):
    """``redis-server`` on loopback ``port`` in ``directory``, append-only file fsynced on every
    write (as docker-compose.yml runs it), its log ``redis.log`` there; ``start()`` then
    ``stop()`` (SIGTERM: redis-server's clean shutdown)."""

    what = "redis-server"
    startup_timeout = 20.0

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
        self.port: int = port  # a fresh one when another process takes it first (start)
        super().__init__(self.directory / "redis.log")

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def command(self) -> list[str]:
        self.directory.mkdir(parents=True, exist_ok=True)  # its --dir
        return [
            self.binary, "--port", str(self.port), "--bind", "127.0.0.1",
            "--dir", str(self.directory), "--appendonly", "yes",
            "--appendfsync", "always", "--save", "",
        ]  # fmt: skip

    def answers(self) -> bool:
        return self.ping()

    def ping(self) -> bool:
        """Whether the server answers PING now."""
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s:
                s.sendall(b"PING\r\n")
                return s.recv(64).startswith(b"+PONG")
        except OSError:
            return False
