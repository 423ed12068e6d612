# docker compose up balancer                   → redis, the reward oracle and the balancer in
#   front of it on http://localhost:8000 (ORACLE_PORT)
# docker compose up --scale oracle=3 balancer  → three oracle replicas on one Redis (one cache,
#   one budget ledger, one chain) behind nginx (deploy/nginx/nginx.conf)
# docker compose up --scale trainer=4 trainer  → four DQN trainers sharing the oracle (and budget)
# Keys and settings are passed through from your shell when set (see README "Settings");
# TRAIN_ARGS are the trainers' `python -m trainer.train` options.
# The surrogate: models live in the `models` volume (the oracle reads, trainers write), e.g.
#   docker compose run --rm trainer python -m surrogate.refit --distill /data/cache \
#     --out /models/v2.skops --oracle-url http://balancer:8000 --admin-key "$ORACLE_ADMIN_KEY"
# and ORACLE_SURROGATE_PATH=/models/<file> loads one at start.
# docker compose up balancer distiller      → the oracle and the distiller, which refits the
#   surrogate from the oracle's distillation log and swaps it in when it is not worse (needs
#   ORACLE_ADMIN_KEY in your shell; DISTILL_ARGS are more `python -m surrogate.distill` options,
#   e.g. "--every 500 --data /models/labels.parquet"); its files are in /models/distiller.
# docker compose --profile llm up balancer llm → the oracle and a local LLM (SmolLM2-135M) for its
#   openai link (opt-in: without the profile nothing changes; see the llm service below).
services:
  # The store every oracle replica shares. Append-only file fsynced on every write: a budget
  # reservation Redis acknowledged survives a crash of Redis itself.
  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "always"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      start_period: 5s
      retries: 5
    restart: unless-stopped

  # Scalable (`--scale oracle=N`): no container name, no host port; the balancer publishes one.
  oracle:
    build:
      context: .
      target: oracle
    image: llm-reward-oracle:latest
    expose:
      - "8000"
    depends_on:
      redis:
        condition: service_healthy
    environment:
      - ORACLE_STORE=redis://redis:6379/0
      - ORACLE_CACHE_DIR=/data/cache
      - ORACLE_STORE_HEARTBEAT_S
      - ORACLE_CHAIN
      - ORACLE_CHAIN_MODE
      - ORACLE_SURROGATE_PATH
      - ORACLE_SURROGATE_MIN_CONFIDENCE
      - ORACLE_SURROGATE_MAX_UNPACKED_MB
      - ORACLE_CLAUDE_MODEL
      - ORACLE_OPENAI_MODEL
      - ORACLE_BUDGET_USD
      - ORACLE_BUDGET_CALLS
      - ORACLE_LLM_CONCURRENCY
      - ORACLE_ASYNC_QUEUE_SIZE
      - ORACLE_ASYNC_CALLS_PER_WINDOW
      - ORACLE_ASYNC_WINDOW_S
      - ORACLE_LLM_TIMEOUT
      - ORACLE_LLM_RETRIES
      - ORACLE_LLM_MAX_TOKENS
      - ORACLE_LLM_STRUCTURED
      - ORACLE_PRICES
      - ORACLE_LABEL_CONCURRENCY
      - ORACLE_JOB_LEASE_S
      - ORACLE_FLIGHT_LOCK_S
      - ORACLE_BATCH_POLL_SECONDS
      - ORACLE_API_KEY
      - ORACLE_ADMIN_KEY
      - ORACLE_MAX_BODY_BYTES
      - ORACLE_HEADER_TIMEOUT
      - ORACLE_BODY_TIMEOUT
      - ORACLE_MAX_HEADER_BYTES
      - ORACLE_MAX_CONNECTIONS
      - ORACLE_MEMORY_CACHE_ENTRIES
      - ORACLE_LOG_LEVEL
      - ORACLE_TENSORBOARD_URL
      - ORACLE_HISTORY_EVERY_S
      - ORACLE_TELEMETRY
      - ANTHROPIC_API_KEY
      - ANTHROPIC_BASE_URL
      - OPENAI_API_KEY
      - OPENAI_BASE_URL
    volumes:
      - oracle-cache:/data/cache
      - models:/models
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2).status != 200)"
      interval: 10s
      timeout: 3s
      start_period: 10s
      retries: 3
    restart: unless-stopped

  # nginx in front of every oracle replica, found through Docker's DNS (deploy/nginx/: the same
  # nginx.conf the tests run with Debian's nginx; upstream.conf and listen.conf are compose's).
  balancer:
    image: nginx:1.28-alpine  # >= 1.27.3: `server ... resolve` follows --scale without a reload
    # -p: nginx.conf's relative paths (pid, temporary files) under the image's /var/cache/nginx
    command:
      - nginx
      - -p
      - /var/cache/nginx/
      - -c
      - /etc/nginx/balancer/nginx.conf
      - -g
      - daemon off;
    ports:
      - "${ORACLE_PORT:-8000}:8000"
    volumes:
      - ./deploy/nginx:/etc/nginx/balancer:ro
    depends_on:
      oracle:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/health"]
      interval: 10s
      timeout: 3s
      start_period: 5s
      retries: 3
    restart: unless-stopped

  distiller:
    build:
      context: .
      target: distiller
    image: llm-reward-oracle-distiller:latest
    depends_on:
      balancer:
        condition: service_healthy
    environment:
      - ORACLE_ADMIN_KEY
      - ORACLE_API_KEY
      - DISTILL_ARGS=${DISTILL_ARGS:-}
    command:
      - sh
      - -c
      - >-
        exec python -m surrogate.distill --watch --oracle-url http://balancer:8000
        --cache-dir /data/cache --out-dir /models/distiller $$DISTILL_ARGS
    volumes:
      - oracle-cache:/data/cache:ro  # the distillation log, read only
      - models:/models  # writes /models/distiller/models/*.skops, which the oracle loads
    stop_grace_period: 2m  # SIGTERM ends it after the round in progress (fit, swap, state)
    restart: unless-stopped

  # The local LLM (issue 30), opt-in: only with `--profile llm`. llama-cpp-python's server on the
  # shipped SmolLM2-135M weights (the image's; none downloaded), for the openai link:
  #   OPENAI_BASE_URL=http://llm:8080/v1 ORACLE_OPENAI_MODEL=smollm2 ORACLE_LLM_STRUCTURED=json_object \
  #   ORACLE_CHAIN=cache,openai,heuristic docker compose --profile llm up balancer llm
  # LLM_ARGS are more `scripts/llm_server.py` options (--threads 4; --model /models/own.gguf
  # serves weights of your own from the models volume).
  llm:
    profiles: ["llm"]
    build:
      context: .
      target: llm
    image: llm-reward-oracle-llm:latest
    expose:
      - "8080"
    environment:
      - LLM_ARGS=${LLM_ARGS:-}
    command:
      - sh
      - -c
      - exec /opt/llm/bin/python scripts/llm_server.py --host 0.0.0.0 --port 8080 $$LLM_ARGS
    volumes:
      - models:/models:ro
    healthcheck:
      test:
        - CMD
        - /opt/llm/bin/python
        - -c
        - "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8080/v1/models', timeout=2).status != 200)"
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3
    restart: unless-stopped

  trainer:
    build:
      context: .
      target: trainer
    image: llm-reward-oracle-trainer:latest
    depends_on:
      balancer:
        condition: service_healthy
    environment:
      - ORACLE_URL=http://balancer:8000
      - ORACLE_API_KEY
      - TRAIN_ARGS=${TRAIN_ARGS:---shaping oracle --timesteps 100000}
    # Each replica trains with its own random seed into /runs/<its hostname>.
    command:
      - sh
      - -c
      - exec python -m trainer.train --seed random --out /runs/$$(hostname) $$TRAIN_ARGS
    volumes:
      - runs:/runs
      - models:/models
      - oracle-cache:/data/cache:ro  # the distillation log, for surrogate.refit

volumes:
  redis-data:
  oracle-cache:
  runs:
  models:
