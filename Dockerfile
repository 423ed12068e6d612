# The reward oracle service (small: it needs no torch, SB3 or highway-env), the distiller and the
# trainer.
# The oracle serves a surrogate model from /models (ORACLE_SURROGATE_PATH=/models/<file>.skops).
#   docker build --target oracle -t llm-reward-oracle .       docker compose up balancer
#   docker compose up --scale oracle=3 balancer                 three replicas on one Redis
#   docker compose up --scale trainer=4 trainer                 four trainers, one oracle
# The oracle image has the `store` extra (redis), for ORACLE_STORE=redis://...
FROM python:3.11-slim AS oracle

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH \
    ORACLE_CACHE_DIR=/data/cache

WORKDIR /app
# Dependencies first (cached layer), through the same script the Makefile uses for the tests.
COPY pyproject.toml README.md ./
COPY scripts/install.sh scripts/install.sh
COPY oracle_service oracle_service
COPY common common
COPY trainer trainer
COPY surrogate surrogate
COPY macbf macbf
COPY studies studies
RUN sh scripts/install.sh /opt/venv llm,serve,store \
 && useradd --create-home --uid 10001 --shell /usr/sbin/nologin oracle \
 && mkdir -p /data/cache /models && chown -R oracle:oracle /data /models

USER oracle
VOLUME ["/data/cache", "/models"]
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2).status != 200)"]
CMD ["python", "-m", "oracle_service", "--host", "0.0.0.0", "--port", "8000"]

# The distiller (`python -m surrogate.distill --watch`, beside the oracle): the oracle image plus
# the surrogate's fitting tools (pandas, pyarrow; no torch, SB3 or highway-env).
FROM oracle AS distiller
USER root
RUN sh scripts/install.sh /opt/venv llm,surrogate
USER oracle
HEALTHCHECK NONE
CMD ["python", "-m", "surrogate.distill", "--help"]

# The trainer: the oracle image plus torch, SB3, highway-env, and the surrogate's tools
# (dataset, fit, refit) and MACBF. torch==2.13.0 from PyPI is a CUDA
# build of several GB; to get the CPU build, pass your CPU wheel index:
#   docker build --target trainer --build-arg PIP_EXTRA_INDEX_URL=<cpu wheel index> .
FROM oracle AS trainer
ARG PIP_EXTRA_INDEX_URL=
ENV PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL} \
    SDL_VIDEODRIVER=dummy \
    MPLBACKEND=Agg
USER root
RUN sh scripts/install.sh /opt/venv llm,trainer,surrogate,macbf \
 && mkdir -p /runs && chown -R oracle:oracle /runs
USER oracle
VOLUME ["/runs"]
HEALTHCHECK NONE
CMD ["python", "-m", "trainer.train", "--help"]
