"""docker-compose.yml and the Dockerfile, checked without a Docker engine.

``docker-compose config`` (Debian's docker-compose, which ``make test`` installs when missing)
parses and validates the compose file against the compose schema; the rest checks what the
oracle service promises a user of ``docker compose up oracle``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT


@pytest.fixture(scope="module")
def compose_config():
    tool = shutil.which("docker-compose")
    if tool is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose is missing in CI: the Makefile should have installed it")
        pytest.skip("docker-compose not installed (make test installs Debian's package)")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ORACLE_", "ANTHROPIC_"))}
    env["ANTHROPIC_API_KEY"] = "sk-from-the-shell"
    out = subprocess.run(
        [tool, "-f", "docker-compose.yml", "config"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    return yaml.safe_load(out.stdout)


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_oracle_service(compose_config):
    oracle = compose_config["services"]["oracle"]
    assert oracle["build"]["target"] == "oracle"
    # `--scale oracle=3`: replicas must not fight over a name or a host port.
    assert "container_name" not in oracle and "ports" not in oracle
    assert [str(p) for p in oracle["expose"]] == ["8000"]
    env = oracle["environment"]
    assert env["ORACLE_STORE"] == "redis://redis:6379/0"  # one store for every replica
    assert oracle["depends_on"]["redis"]["condition"] == "service_healthy"
    assert env["ANTHROPIC_API_KEY"] == "sk-from-the-shell"  # passed through from the shell
    for name in ("OPENAI_API_KEY", "OPENAI_BASE_URL", "ORACLE_API_KEY", "ORACLE_ADMIN_KEY"):
        assert name in env
    assert env["ORACLE_CACHE_DIR"] == "/data/cache"
    volume, path = oracle["volumes"][0].split(":")[:2]
    assert (volume, path) == ("oracle-cache", "/data/cache")
    assert "oracle-cache" in compose_config["volumes"]  # a named volume, kept across restarts
    assert any(v.startswith("models:/models") for v in oracle["volumes"])  # surrogate models
    assert "/health" in " ".join(oracle["healthcheck"]["test"])


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_redis_keeps_every_acknowledged_write(compose_config):
    redis = compose_config["services"]["redis"]
    assert re.fullmatch(r"redis:7(\.\d+)*(-\w+)?", redis["image"])  # the official image
    command = " ".join(redis["command"])
    assert "--appendonly yes" in command and "--appendfsync always" in command
    volume, path = redis["volumes"][0].split(":")[:2]
    assert (volume, path) == ("redis-data", "/data") and "redis-data" in compose_config["volumes"]
    assert "redis-cli" in redis["healthcheck"]["test"] and "ping" in redis["healthcheck"]["test"]
    assert "ports" not in redis  # reached by the replicas only, on compose's network


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_balancer_publishes_the_port_and_runs_the_repository_config(compose_config):
    """The oracle's old port, published by nginx; its config is deploy/nginx/ of the repository,
    the same nginx.conf that tests/test_balancer.py runs with Debian's nginx."""
    balancer = compose_config["services"]["balancer"]
    image, tag = balancer["image"].split(":")
    assert image == "nginx"  # the official image
    version = tuple(int(x) for x in re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", tag).groups("0"))
    assert version >= (1, 27, 3), "upstream.conf's `resolve` needs open-source nginx >= 1.27.3"
    assert any(p["target"] == 8000 and p["published"] == 8000 for p in balancer["ports"])
    assert balancer["depends_on"]["oracle"]["condition"] == "service_healthy"
    source, target, mode = balancer["volumes"][0].rsplit(":", 2)
    assert Path(source) == ROOT / "deploy" / "nginx" and mode == "ro"
    command = balancer["command"]
    main = command[command.index("-c") + 1]
    assert main == f"{target}/nginx.conf" and "daemon off;" in command
    for name in ("nginx.conf", "upstream.conf", "listen.conf"):
        assert (Path(source) / name).is_file(), f"the balancer mounts {name}, which is missing"
    assert "listen 8000;" in (Path(source) / "listen.conf").read_text()
    assert "server oracle:8000 resolve" in (Path(source) / "upstream.conf").read_text()
    assert "/health" in " ".join(balancer["healthcheck"]["test"])


def test_dockerfile_uses_the_test_install_steps_and_no_root():
    text = (ROOT / "Dockerfile").read_text()
    makefile = (ROOT / "Makefile").read_text()
    assert "scripts/install.sh" in makefile and re.search(r"RUN sh scripts/install.sh", text)
    assert re.search(r"^FROM python:3\.11-slim AS oracle$", text, re.M)
    user = re.findall(r"^USER (\S+)$", text, re.M)
    assert user and user[-1] not in {"root", "0"}
    assert "EXPOSE 8000" in text and "HEALTHCHECK" in text
    assert '"-m", "oracle_service"' in text
    for path in re.findall(r"^COPY (?!--from=)(\S+) ", text, re.M):
        assert (ROOT / path).exists(), f"Dockerfile copies {path}, which does not exist"
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignored and ".git" in ignored


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_compose_passes_every_setting_through(compose_config):
    """Every environment variable the service reads can be set through compose."""
    from oracle_service.settings import Settings

    env = compose_config["services"]["oracle"]["environment"]
    prefix = Settings.model_config["env_prefix"]
    names = set()
    for name, field in Settings.model_fields.items():
        alias = field.validation_alias
        upper = [c for c in getattr(alias, "choices", []) if isinstance(c, str) and c.isupper()]
        names.update(upper or [prefix + name.upper()])  # the SDKs' names, or ORACLE_<name>
    missing = sorted(names - set(env))
    assert not missing, f"docker-compose.yml does not pass {missing}"


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_trainer_service_scales_against_the_oracle(compose_config):
    trainer = compose_config["services"]["trainer"]
    assert trainer["build"]["target"] == "trainer"
    assert trainer["depends_on"]["balancer"]["condition"] == "service_healthy"
    assert trainer["environment"]["ORACLE_URL"] == "http://balancer:8000"  # every replica
    command = " ".join(trainer["command"])
    # Replicas of `--scale trainer=N` differ only by hostname: distinct seeds and run dirs.
    assert "python -m trainer.train --seed random --out /runs/$$(hostname)" in command
    assert "ports" not in trainer  # replicas must not fight over a host port
    assert any(v.startswith("runs:/runs") for v in trainer["volumes"])
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM oracle AS trainer$", dockerfile, re.M)
    assert "scripts/install.sh /opt/venv llm,trainer,surrogate,macbf" in dockerfile
    # The oracle image serves surrogate models without the training stack, on Redis if asked.
    assert "scripts/install.sh /opt/venv llm,serve,store " in dockerfile
    volumes = trainer["volumes"]
    assert any(v.startswith("models:/models") for v in volumes)
    assert any(v.startswith("oracle-cache:/data/cache") and v.endswith(":ro") for v in volumes)


def test_the_service_image_ships_no_testing_tools():
    """The fake LLM servers (``fakes/``), the tests and the benchmarks stay out of the image."""
    text = (ROOT / "Dockerfile").read_text()
    copied = re.findall(r"^COPY (?!--from=)(\S+) ", text, re.M)
    tools = ("fakes", "tests", "benchmarks")
    assert not [p for p in copied if p.split("/")[0] in tools], f"Dockerfile copies {copied}"
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert set(tools) <= set(ignored), f".dockerignore lacks {set(tools) - set(ignored)}"


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_distiller_service_runs_beside_the_oracle_on_its_files(compose_config):
    """The distiller watches the oracle's log (read only) and writes models where the oracle
    reads them, at the same paths: the path it sends with a swap is valid in the oracle."""
    import shlex

    from surrogate import distill

    distiller = compose_config["services"]["distiller"]
    oracle = compose_config["services"]["oracle"]
    assert distiller["build"]["target"] == "distiller"
    assert distiller["depends_on"]["balancer"]["condition"] == "service_healthy"
    assert "ports" not in distiller
    assert "ORACLE_ADMIN_KEY" in distiller["environment"]  # the key comes from the shell
    volumes = distiller["volumes"]
    assert any(v.startswith("oracle-cache:/data/cache") and v.endswith(":ro") for v in volumes)
    assert any(v.startswith("models:/models") for v in volumes)
    assert any(v.startswith("oracle-cache:/data/cache") for v in oracle["volumes"])
    assert any(v.startswith("models:/models") for v in oracle["volumes"])
    command = " ".join(distiller["command"])
    words = shlex.split(command.split("exec python -m surrogate.distill", 1)[1])
    assert words[-1] == "$$DISTILL_ARGS"  # more options from the shell
    options = distill.parse_args([*words[:-1], "--admin-key", "k"])
    assert options.watch and options.oracle_url == "http://balancer:8000"
    assert str(options.log_path) == "/data/cache/distill/llm-answers.jsonl"
    assert str(options.out_dir).startswith("/models/")
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM oracle AS distiller$", dockerfile, re.M)
    # Fitting needs the surrogate extra (pandas, pyarrow), not the trainer's torch.
    assert "scripts/install.sh /opt/venv llm,surrogate\n" in dockerfile


@pytest.mark.slow  # docker-compose config (the module's compose_config)
def test_llm_service_is_opt_in_and_serves_the_shipped_weights(compose_config):
    """The local LLM (issue 30) under the ``llm`` profile: built as ``make llm-server`` builds it
    (scripts/install_llm.sh into a venv of its own), started through scripts/llm_server.py with
    options its parser takes, unpublished, and nothing of the offline default depends on it."""
    import importlib.util
    import shlex

    services = compose_config["services"]
    llm = services["llm"]
    assert llm["profiles"] == ["llm"]  # `docker compose up balancer` does not start it
    for name, service in services.items():
        if name != "llm":
            assert "profiles" not in service, name
            assert "llm" not in service.get("depends_on", {}), f"{name} needs the opt-in llm"
    # The oracle is pointed at it by the shell alone: bare pass-throughs, no default naming it.
    written = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]["oracle"]
    assert {
        "OPENAI_BASE_URL",
        "ORACLE_OPENAI_MODEL",
        "ORACLE_LLM_STRUCTURED",
        "ORACLE_CHAIN",
    } <= set(written["environment"])
    assert not [e for e in written["environment"] if "=" in e and "llm" in e.split("=")[1]]
    assert llm["build"]["target"] == "llm" and "ports" not in llm
    assert [str(p) for p in llm["expose"]] == ["8080"]
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim AS llm$", dockerfile, re.M)
    assert "RUN sh scripts/install_llm.sh /opt/llm" in dockerfile
    assert "COPY --from=llm-build /opt/llm /opt/llm" in dockerfile
    command = " ".join(llm["command"])
    program, words = command.split("exec ", 1)[1].split(" ", 1)
    assert program == "/opt/llm/bin/python"  # the server's venv, not the oracle's
    script, *options = shlex.split(words)
    assert script == "scripts/llm_server.py" and options[-1] == "$$LLM_ARGS"
    assert (ROOT / script).is_file() and f"COPY {script} {script}" in dockerfile
    spec = importlib.util.spec_from_file_location("llm_server", ROOT / script)
    assert spec is not None and spec.loader is not None
    server = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(server)
    args = server.parse(options[:-1])
    assert (args.host, args.port, args.model) == ("0.0.0.0", 8080, None)  # the shipped weights
    assert "8080/v1/models" in " ".join(llm["healthcheck"]["test"])
