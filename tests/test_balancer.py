"""The balancer of ``docker compose`` (``deploy/nginx/nginx.conf``, the repository's own file) run
by Debian's nginx in front of three real oracle processes on loopback.

The three replicas share one Redis store (``ORACLE_STORE``, a ``redis-server`` of the test's own),
each with its own ``ORACLE_CACHE_DIR``: the product's configuration behind a balancer, where
what one replica is told (``PUT /budget``) every replica sees. nginx runs in the test's directory
on a free port and is stopped at the end of each test.
"""

from __future__ import annotations

import json
import re
import socket
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from fakes.servers import CONFIG, Balancer
from oracle_service.settings import Settings
from oracle_service.store.connection import connect, key
from tests.conftest import distinct_observations
from tests.helpers.processes import OracleProcess
from tests.helpers.servers import RedisServer, nginx_balancer
from tests.helpers.waits import wait_for

pytestmark = pytest.mark.slow  # nginx in front of oracle processes

KEY, ADMIN = "k-balancer", "adm-balancer"
DEPLOY = CONFIG.parent


def served(replica: OracleProcess, route: str, status: int = 200) -> int:
    """Requests of ``route`` that ``replica`` answered with ``status``, from its ``/metrics``."""
    text = httpx.get(replica.url + "/metrics", headers={"X-API-Key": KEY}, timeout=10).text
    labels = f'route="{re.escape(route)}",status="{status}"'
    pattern = rf"^oracle_http_requests_total\{{{labels}\}} (\S+)$"
    return sum(int(float(m)) for m in re.findall(pattern, text, re.M))


@pytest.fixture
def replicas(
    oracle_server: Callable[..., OracleProcess], redis_server: RedisServer, tmp_path: Path
) -> list[OracleProcess]:
    """Three oracles on one Redis store, a cache directory each, started side by side."""
    env = {
        "ORACLE_CHAIN": "cache,heuristic",
        "ORACLE_API_KEY": KEY,
        "ORACLE_ADMIN_KEY": ADMIN,
        "ORACLE_STORE": redis_server.url,
    }
    with ThreadPoolExecutor(3) as pool:
        return list(
            pool.map(
                lambda i: oracle_server(**env, ORACLE_CACHE_DIR=str(tmp_path / f"cache-{i}")),
                range(3),
            )
        )


@pytest.fixture
def balancer(replicas: list[OracleProcess], tmp_path: Path) -> Iterator[Balancer]:
    nginx = nginx_balancer([r.url for r in replicas], tmp_path / "nginx")
    with nginx:
        yield nginx
    assert not nginx.running()


def test_the_config_is_the_one_compose_mounts_and_matches_the_oracle() -> None:
    text = re.sub(r"#[^\n]*", "", CONFIG.read_text())  # the directives, without comments
    upstream = re.search(r"upstream oracle_replicas \{(.*?)\n    \}", text, re.S)
    assert upstream and "include upstream.conf;" in upstream.group(1)
    assert "keepalive " in upstream.group(1)
    compose_servers = (DEPLOY / "upstream.conf").read_text()
    assert re.search(r"^server oracle:8000 resolve\b", compose_servers, re.M)
    assert re.search(r"^listen 8000;$", (DEPLOY / "listen.conf").read_text(), re.M)
    defaults = Settings(_env_file=None)  # type: ignore[call-arg]
    size = re.search(r"client_max_body_size (\d+)m;", text)
    assert size and int(size.group(1)) * 1024 * 1024 == defaults.max_body_bytes
    read = re.search(r"proxy_read_timeout (\d+)s;", text)
    # The oracle gives up on an LLM call (and answers from its next link) before nginx does.
    assert read and int(read.group(1)) > defaults.llm_timeout * (defaults.llm_retries + 1)
    # Only the pure routes are resent after they reached a replica.
    safe = re.search(r"location ~ \^/\((.*?)\)\$ \{(.*?)\}", text, re.S)
    assert safe and set(safe.group(1).split("|")) == {"recommend", "recommend/batch", "prompt"}
    assert "non_idempotent" in safe.group(2) and text.count("non_idempotent") == 1


def test_debian_nginx_accepts_the_config(tmp_path: Path) -> None:
    nginx_balancer(["http://127.0.0.1:9"], tmp_path).check()


def test_requests_spread_over_every_replica_and_keys_pass(
    balancer: Balancer, replicas: list[OracleProcess], redis_server: RedisServer
) -> None:
    bodies = distinct_observations(8)
    before = [served(r, "/recommend") for r in replicas]
    with httpx.Client(base_url=balancer.url, headers={"X-API-Key": KEY}, timeout=30) as http:
        for i in range(30):
            response = http.post("/recommend", json=bodies[i % len(bodies)])
            assert response.status_code == 200, response.text
        wrong = http.post("/recommend", json=bodies[0], headers={"X-API-Key": "no"})
        assert wrong.status_code == 403, wrong.text
        assert httpx.post(balancer.url + "/recommend", json=bodies[0]).status_code == 401
        # The admin key reaches a replica; the store's ledger shows the three the new limit.
        put = http.put("/budget", json={"limit_calls": 7}, headers={"X-Admin-Key": ADMIN})
        assert put.status_code == 200, put.text
        assert http.put("/budget", json={"limit_calls": 8}).status_code in (401, 403)
        too_big = http.post("/recommend", content=b" " * (4 * 1024 * 1024 + 1))
        assert too_big.status_code == 413 and "4 MiB" in too_big.json()["detail"]
        # A body over nginx's memory buffer goes through its temporary file, in the test's dir.
        padded = json.dumps(bodies[0]).encode() + b" " * (2 * 1024 * 1024)
        big = http.post("/recommend", content=padded, headers={"Content-Type": "application/json"})
        assert big.status_code == 200, big.text
    assert (balancer.directory / "client_temp").is_dir()
    assert (balancer.directory / "nginx.pid").is_file()  # nothing written outside it
    after = [served(r, "/recommend") for r in replicas]
    gained = [a - b for a, b in zip(after, before, strict=True)]
    assert sum(gained) == 31 and min(gained) >= 1, f"answered per replica: {gained}"  # 30 + big
    for replica in replicas:
        budget = httpx.get(replica.url + "/budget", headers={"X-API-Key": KEY}, timeout=10)
        assert budget.json()["limit_calls"] == 7
    store = connect(redis_server.url)
    try:  # whichever replica answered, each prompt's answer is in the one store (a moment
        # after it was given: the cache's writes to Redis are deferred)
        wait_for(lambda: store.hlen(key("answers")) == len(bodies), what="the answers", timeout=30)
    finally:
        store.close()


def test_a_replica_killed_mid_burst_costs_no_answer(
    balancer: Balancer, replicas: list[OracleProcess]
) -> None:
    bodies = distinct_observations(16)
    statuses: list[int] = []
    done = threading.Semaphore(0)

    cut: list[int] = []  # answers whose head had left the killed replica, but not their body

    def ask(i: int) -> int:
        with httpx.Client(base_url=balancer.url, headers={"X-API-Key": KEY}, timeout=60) as h:
            for attempt in range(2):
                try:
                    if i % 4 == 0:
                        status = h.post("/recommend/batch", json={"items": bodies[:4]}).status_code
                    else:
                        status = h.post("/recommend", json=bodies[i % len(bodies)]).status_code
                    break
                except httpx.RemoteProtocolError as exc:
                    # uvicorn writes an answer's head and its body in two writes; a replica
                    # killed between them (likelier on a loaded box, where it can be
                    # descheduled there) has sent nginx a head it has passed on, and no proxy
                    # can send that request elsewhere once its client has the head. The
                    # project's client (trainer.client.OracleClient) asks again, as here.
                    if attempt or "complete message body" not in str(exc):
                        raise
                    cut.append(i)
        done.release()
        return status

    total = 240
    with ThreadPoolExecutor(8) as pool:
        futures = [pool.submit(ask, i) for i in range(total)]
        for _ in range(total // 3):
            done.acquire()
        replicas[0].stop(sig="kill")  # SIGKILL, mid-burst
        statuses = [f.result() for f in futures]
    assert replicas[0].proc is not None and replicas[0].proc.returncode == -9
    assert statuses == [200] * total, {s: statuses.count(s) for s in set(statuses)}
    assert len(cut) <= 8, f"{len(cut)} answers cut: more than were in flight at the kill"
    # nginx saw the dead replica fail and passed those requests on to a live one.
    dead = f"127.0.0.1:{replicas[0].port}"
    passed_on = [line for line in balancer.access_lines() if f"upstream={dead}, " in line]
    assert passed_on, "no request was passed from the killed replica to another"
    with httpx.Client(base_url=balancer.url, headers={"X-API-Key": KEY}, timeout=30) as http:
        assert all(http.post("/prompt", json=b).status_code == 200 for b in bodies)


class ClosingUpstream:
    """A replica that dies after reading a request: it closes the connection unanswered."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.requests: list[bytes] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn:
                data = conn.recv(65536)
                if data:
                    self.requests.append(data.split(b"\r\n", 1)[0])

    def close(self) -> None:
        self.sock.close()


def test_only_pure_routes_are_resent_after_a_replica_read_them(
    oracle_server: Callable[..., OracleProcess], tmp_path: Path
) -> None:
    """/recommend that reached a dying replica is answered by the next one; POST /label that
    reached it is not sent again (it may have started a job): 502, and the live replica got
    none. GET /label/{id} is resent."""
    live = oracle_server(ORACLE_CHAIN="cache,heuristic")
    dying = ClosingUpstream()
    # max_fails=0: the dying one stays in the rotation after it failed
    nginx = nginx_balancer([dying.url, live.url], tmp_path / "nginx", server_options="max_fails=0")
    body = distinct_observations(1)[0]
    try:
        with nginx, httpx.Client(base_url=nginx.url, timeout=30) as http:
            recommend = [http.post("/recommend", json=body).status_code for _ in range(6)]
            label = [http.post("/label", json={"items": [body]}).status_code for _ in range(6)]
            status = [http.get("/label/nope").status_code for _ in range(6)]
    finally:
        dying.close()
    assert recommend == [200] * 6
    assert set(label) <= {202, 502} and 502 in label, label
    assert status == [404] * 6  # resent to the live replica, which knows no such job
    assert any(r.startswith(b"POST /label ") for r in dying.requests)
    assert served(live, "/label", 202) == label.count(202)  # the 502s never reached it
    lines = nginx.access_lines()
    dead = dying.url.removeprefix("http://")
    assert any('"POST /recommend ' in x and f"upstream={dead}, " in x for x in lines)
    assert any('"GET /label/nope ' in x and f"upstream={dead}, " in x for x in lines)
    label_lines = [x for x in lines if '"POST /label ' in x]
    assert len(label_lines) == 6 and not any(f"upstream={dead}, " in x for x in label_lines)


#: A site's own proxy in front of the balancer, serving the oracle under ``/oracle/``: the
#: trailing slash of ``proxy_pass`` strips the prefix, so the balancer and the replicas see the
#: paths they serve (``/dashboard``, ``/stats``). Written as the repository's config is (paths
#: under the run's directory, its ``include``\ s), for :class:`fakes.servers.Balancer`.
PREFIX_PROXY = """
pid nginx.pid;
error_log stderr warn;
worker_processes 1;
events { worker_connections 64; }
http {
    client_body_temp_path client_temp;
    proxy_temp_path proxy_temp;
    fastcgi_temp_path fastcgi_temp;
    uwsgi_temp_path uwsgi_temp;
    scgi_temp_path scgi_temp;
    access_log /dev/stdout;
    upstream balancer { include upstream.conf; }
    server {
        include listen.conf;
        location /oracle/ {
            proxy_pass http://balancer/;
            proxy_set_header Host $http_host;
        }
    }
}
"""


def the_page_is_served_whole(http: httpx.Client, page_url: str, replica: OracleProcess) -> None:
    """The page at ``page_url``, the files it names and every route its script reads, each URL
    resolved against the page's own as a browser resolves it, come back as ``replica`` answers
    them at its own ``/dashboard``, with its headers (the Content-Security-Policy) and its own
    401 for a missing key; ``<page>/`` sends the browser back to ``page_url``."""
    from urllib.parse import urljoin

    page = http.get(page_url)
    direct = httpx.get(replica.url + "/dashboard", timeout=10)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.text == direct.text
    for name in ("content-security-policy", "x-content-type-options", "cache-control"):
        assert page.headers[name] == direct.headers[name], name
    files = re.findall(r'<(?:script src|link rel="stylesheet" href)="([^"]+)"', page.text)
    assert len(files) == 2 and not any(f.startswith(("/", "http")) for f in files), files
    script = ""
    for name in files:
        got = http.get(urljoin(page_url, name))
        assert got.status_code == 200, (name, got.status_code)
        assert got.content == httpx.get(urljoin(replica.url + "/dashboard", name)).content
        script = got.text if name.endswith(".js") else script
    # The routes the script reads: its ROUTES table and the history it reads at start.
    table = re.search(r"const ROUTES = \{(.*?)\};", script, re.S)
    assert table, "the script's ROUTES table"
    routes = [*re.findall(r'"([^"]+)"', table.group(1)), "stats/history"]
    assert 'read("stats/history")' in script
    assert len(routes) == 6 and not any(r.startswith("/") for r in routes), routes
    for route in routes:
        url = urljoin(page_url, route)
        refused = http.get(url)
        assert refused.status_code == 401, (route, refused.text)
        assert refused.json()["detail"] == httpx.get(urljoin(replica.url, route)).json()["detail"]
        got = http.get(url, headers={"X-API-Key": KEY})
        assert got.status_code == 200, (route, got.text)
        assert got.headers["content-type"] == "application/json", route
    history = http.get(urljoin(page_url, "stats/history"), headers={"X-API-Key": KEY})
    assert history.json()["samples"], "the replica's first sample, taken at start"
    # <page>/ (no key) is sent back to the page, where the relative URLs resolve as above.
    slash = http.get(page_url + "/", follow_redirects=False)
    assert slash.status_code == 307, (slash.status_code, slash.text)
    assert urljoin(str(slash.url), slash.headers["location"]) == page_url
    followed = http.get(page_url + "/", follow_redirects=True)
    assert str(followed.url) == page_url and followed.text == page.text


def test_the_dashboard_its_files_and_its_routes_pass_the_balancer(
    oracle_server: Callable[..., OracleProcess], tmp_path: Path
) -> None:
    """``GET /dashboard`` through the repository's nginx, at the HTTP level (no browser), at the
    root and under a path prefix that a proxy in front strips (``/oracle/dashboard``): the page
    needs no setting for either (:func:`the_page_is_served_whole`)."""
    replica = oracle_server(ORACLE_CHAIN="cache,heuristic", ORACLE_API_KEY=KEY)
    nginx = nginx_balancer([replica.url], tmp_path / "nginx")
    (tmp_path / "prefix.conf").write_text(PREFIX_PROXY)
    with nginx, httpx.Client(timeout=30) as http:
        the_page_is_served_whole(http, nginx.url + "/dashboard", replica)
        # A route with a trailing slash is sent to the route on the balancer's own port (the
        # Host nginx passes on keeps it).
        stats = http.get(nginx.url + "/stats/", headers={"X-API-Key": KEY}, follow_redirects=False)
        assert stats.status_code == 307 and stats.headers["location"] == nginx.url + "/stats"
        front = nginx_balancer([nginx.url], tmp_path / "prefix", config=tmp_path / "prefix.conf")
        with front:
            the_page_is_served_whole(http, front.url + "/oracle/dashboard", replica)
            # FastAPI's redirect of a trailing slash is absolute: it leaves the prefix (the
            # page asks for no such path).
            stats = http.get(
                front.url + "/oracle/stats/", headers={"X-API-Key": KEY}, follow_redirects=False
            )
            assert stats.status_code == 307 and stats.headers["location"] == front.url + "/stats"
        asked = [x.split('"')[1] for x in front.access_lines()]
    lines = nginx.access_lines()
    # page (2 at each URL), its 2 files (1 each); /dashboard/ sent back (2 each)
    assert sum('"GET /dashboard' in x and " 200 " in x for x in lines) == 8
    assert sum('"GET /dashboard/ ' in x and " 307 " in x for x in lines) == 4
    # Every request the page's URLs made of the prefix stayed under it (19, and stats/).
    assert len(asked) == 20 and all(a.split()[1].startswith("/oracle/") for a in asked), asked
