# One image for the API, the workers and the one-shot migration (docker-compose.yml).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
# pybullet builds from source on some platforms.
RUN apt-get update && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# Exactly the locked versions and hashes (requirements/service.txt, `make lock`), then the
# project itself without resolving again.
COPY requirements/service.txt ./requirements/service.txt
RUN pip install --require-hashes --no-deps -r requirements/service.txt
COPY pyproject.toml ./
COPY cefsim ./cefsim
COPY services ./services
RUN pip install --no-deps --no-build-isolation . && pip check
# numba's kernel cache, baked in so a fresh worker does not compile for minutes (cefsim/warm.py)
RUN cd / && python -m cefsim.warm  # the installed package, not /app/cefsim
# Migrations are read from the working directory (services/migrate.py).
COPY alembic.ini ./
COPY migrations ./migrations

# /data (embedded default), /keys (the first API key) and /files (CEF_FILE_DIR, the
# bundle files API and workers share; docker-compose.yml) are the service's own: mode
# 0700 (named volumes copy owner and mode from here; a mount point the image lacks is
# created root-owned, which user cef could not write).
RUN useradd --create-home cef && install -d -m 0700 -o cef -g cef /data /keys /files
USER cef
ENV CEF_DATA_DIR=/data
EXPOSE 8000
CMD ["cef-api", "--host", "0.0.0.0", "--port", "8000"]
