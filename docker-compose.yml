# Scale-out deployment: PostgreSQL for state, Redis as the broker, one API, N workers:
#   docker compose up -d --scale worker=4
# `migrate` runs `alembic upgrade head` once and, when no API key exists yet, issues the
# first one into the `cefkeys` volume (read it: docker compose run --rm migrate cat /keys/api-key);
# api and worker start after it succeeded (both also upgrade on start, under a lock).
# cef-api on 0.0.0.0 refuses to start while no key exists (docs/security.md).
# Prometheus (http://127.0.0.1:9090) scrapes the API and every worker (deploy/prometheus.yml).
x-cef-env: &cef-env
  CEF_DATABASE_URL: postgresql+psycopg://cef:cef@postgres:5432/cef
  CEF_BROKER_URL: redis://redis:6379/0
  CEF_WORKER_CONCURRENCY: "1"
  CEF_LOG_FORMAT: json
  # Bundle files, shard results and artifacts too large for the database (the bits
  # export, Phase-1 parts, images and motion sets at paper scale): a volume that the API
  # (serves the files) and every worker (writes and reads them all) share.
  CEF_FILE_DIR: /files
  # With several workers per host, CEF_NUMBA_THREADS = cores / workers avoids oversubscription.
  # CEF_NUMBA_THREADS: "2"

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: cef
      POSTGRES_PASSWORD: cef
      POSTGRES_DB: cef
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U cef -d cef"]
      interval: 2s
      retries: 30

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      retries: 30

  migrate:
    build: .
    image: cef-campaigns
    environment: *cef-env
    command: ["cef-api", "migrate", "--first-key", "/keys/api-key"]
    volumes:
      - cefkeys:/keys
    depends_on:
      postgres: {condition: service_healthy}
    restart: "no"

  api:
    image: cef-campaigns
    environment: *cef-env
    command: ["cef-api", "--host", "0.0.0.0", "--port", "8000"]
    volumes:
      - ceffiles:/files
    ports:
      - "8000:8000"
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "python", "-c", "import httpx; httpx.get('http://127.0.0.1:8000/v1/healthz').raise_for_status()"]
      interval: 5s
      retries: 10

  worker:
    image: cef-campaigns
    # Workers scaled on one host share its cores: add CEF_NUMBA_THREADS = cores / workers
    # to their environment (two workers on two cores: 8.0 s → 6.1 s on bench/service.py).
    environment: *cef-env
    # Metrics of the worker and its pool processes, scraped by prometheus on the compose network only.
    command: ["cef-worker", "--metrics-port", "9100", "--metrics-host", "0.0.0.0"]
    volumes:
      - ceffiles:/files
    expose:
      - "9100"
    # Celery's warm shutdown finishes the running shard; unfinished ones are redelivered.
    stop_grace_period: 5m
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}

  prometheus:
    image: prom/prometheus:v2.53.0
    volumes:
      - ./deploy/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - promdata:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      api: {condition: service_healthy}

volumes:
  pgdata:
  redisdata:
  cefkeys:
  ceffiles:
  promdata:
