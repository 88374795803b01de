"""Service settings: one pydantic-settings class, read from ``CEF_*`` environment variables.

With nothing set, everything lives under ``./.cef``: SQLite for the database and a
SQLite-backed kombu transport for the broker, so the embedded service needs no Redis.
"""

from __future__ import annotations

import logging
import os
import stat
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from cefsim.cost import DEFAULT_BUDGETS, PART_CACHE_BYTES, Budgets


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CEF_", extra="ignore")

    data_dir: Path = Field(Path(".cef"), description="where the embedded SQLite files live")
    database_url: str = Field("", description="SQLAlchemy URL; default sqlite:///<data_dir>/cef.sqlite")
    broker_url: str = Field("", description="Celery broker; default sqla+sqlite:///<data_dir>/broker.sqlite")
    queue: str = Field("cef", description="Celery queue name (lets several deployments share one Redis)")
    file_dir: Path | None = Field(None, description="where bundle files too large for the database live "
                                  "(default <data_dir>/files); a volume the API and every worker share")
    inline_file_bytes: int = Field(16 * 2**20, ge=0, description="bundle files up to this size stay in the database")
    # A shard is a contiguous motion range; enough shards to keep every worker busy,
    # few enough that per-task overhead (loading blobs) stays small.
    shard_motions: int = Field(512, ge=1, description="target motions per shard")
    max_shards: int = Field(64, ge=1, description="upper bound on shards per phase and density")
    worker_concurrency: int = Field(1, ge=1, description="processes per cef-worker (scale out with more workers)")
    # cefsim's numba kernels use every core by default; with several workers on one host,
    # cores / workers avoids oversubscription.
    numba_threads: int | None = Field(None, ge=1, description="NUMBA_NUM_THREADS for worker processes (default: all cores, split between the pool processes of --concurrency N)")
    # Redis redelivers an unacknowledged message after this many seconds when the
    # whole worker host disappears (a crashed pool child is requeued at once).
    visibility_timeout: int = Field(3600, ge=1)
    broker_poll_interval: float = Field(0.05, gt=0, description="seconds between polls of the SQLite broker")
    artifact_cache: int = Field(32, ge=0, description="decoded artifacts kept per worker process")
    # A paper-scale motion set and image are a few hundred MB each: kept, so the shards of
    # a phase do not decode them again; rounds' plans and environments beyond it are not.
    # It grows with the memory budget: admitted with a raised budget, jaco2 G = 64 × A4's
    # 1.07 GB image would otherwise be read again by each of its 384 Phase-2 shards.
    artifact_cache_bytes: int | None = Field(None, ge=0, description="bytes of decoded artifacts kept per worker process (their numpy arrays); a larger artifact is not kept (default: a quarter of CEF_MEMORY_BUDGET, at least 1 GiB)")
    # A Phase 1 that fits is kept whole: the plan, every Phase 2 shard's tally, each
    # density's report and finalize read its parts again (a fetch and a decode each).
    part_cache_bytes: int = Field(PART_CACHE_BYTES, ge=0, description="bytes of decoded Phase-1 parts kept per worker process, only for a Phase 1 whose parts all fit")
    # Limits (docs/security.md).
    max_body_bytes: int = Field(64 * 1024, ge=1024, description="largest request body; larger → 413")
    max_active_campaigns: int = Field(4, ge=1, description="queued + running campaigns per API key; more → 429")
    # Bundle files plus shard results of a key's campaigns (docs/operations.md); a
    # paper-scale bundle is 75 MB with one density (~155 MB with four) plus its shard
    # results, so the default holds some tens of paper-scale campaigns.
    max_stored_bytes_per_key: int = Field(20 * 2**30, ge=0, description="stored bytes per API key; over it new campaigns → 403 (0: no quota)")
    # What a key's queued + running campaigns may be predicted to cost together (cefsim.cost
    # estimates; docs/threat-model.md): by default two campaigns at the per-campaign budget.
    max_cpu_seconds_per_key: float = Field(2 * DEFAULT_BUDGETS.cpu_seconds, ge=0, description="predicted CPU seconds of a key's queued + running campaigns, new ones included; more → 403 (0: no quota)")
    max_submissions_per_minute: int = Field(60, ge=0, description="campaign and study submissions per API key in any 60 s; more → 429 (0: no limit)")
    # Swagger UI and ReDoc load their scripts from a CDN: off unless asked for (the
    # schema stays at /v1/openapi.json).
    api_docs: bool = Field(False, description="serve /docs and /redoc (their assets come from a CDN)")
    # Operations (docs/operations.md).
    log_format: Literal["text", "json"] = Field("text", description="json: one JSON object per log line")
    worker_metrics_port: int | None = Field(None, ge=1, le=65535, description="cef-worker serves /metrics here (--metrics-port)")
    metrics_host: str = Field("127.0.0.1", description="address cef-worker's metrics server binds (--metrics-host)")
    # Admission (SPEC §13): a campaign whose predicted cost (cefsim.cost) exceeds one of
    # these is refused with 422 before anything is stored. Sized for one 2-core, 24 GiB
    # host: every campaign of the paper's evaluation fits, the validation bounds do not.
    max_cpu_seconds: float = Field(DEFAULT_BUDGETS.cpu_seconds, gt=0, description="predicted CPU seconds per campaign; more → 422")
    max_stored_bytes: int = Field(DEFAULT_BUDGETS.stored_bytes, ge=1, description="predicted stored bytes per campaign; more → 422")
    memory_budget: int = Field(DEFAULT_BUDGETS.memory_bytes, ge=2**28, description="bytes per process; a campaign predicted to need more → 422")
    # Recovery of lost messages (broker restarted empty, a send that failed): a worker
    # sweep re-sends the next step of a running campaign with no progress for this long.
    stall_seconds: float = Field(300.0, gt=0, description="a running campaign idle this long is resumed")
    sweep_interval: float = Field(10.0, gt=0, description="seconds between a worker's stalled-campaign sweeps")
    placement_wait: float = Field(60.0, ge=0, description="seconds GET /placement waits for a worker to compute a new map")
    # Poison steps (SPEC §13): a step that fails or is killed this often fails its campaign.
    max_attempts: int = Field(3, ge=1, le=100, description="attempts of one step before its campaign fails")
    step_time_limit: float = Field(7200.0, gt=0, description="seconds one step may run before it is stopped")
    heartbeat_seconds: float = Field(10.0, gt=0, description="how often a running step refreshes its heartbeat")

    # Uploads (docs/uploads.md, SPEC §16): every upload is parsed and checked in a child
    # process under these limits; running into one is a 422 naming it.
    upload_memory_bytes: int = Field(1536 * 2**20, ge=2**28, description="address space of the child that checks an upload")
    upload_cpu_seconds: float = Field(20.0, gt=0, le=3600, description="CPU seconds of the child that checks an upload")
    upload_wall_seconds: float = Field(30.0, gt=0, le=3600, description="seconds the API waits for an upload's check")
    upload_concurrency: int = Field(2, ge=1, le=64, description="upload checks (child processes) at once per API process")

    # Fault-injection tests only: widens the window in which a shard is in flight, so a
    # SIGKILL or an outage lands mid-shard deterministically. Never set in production.
    shard_delay: float = Field(0.0, ge=0, le=60, description="seconds each shard sleeps after being claimed (tests)")
    step_delay: float = Field(0.0, ge=0, le=60, description="seconds every step sleeps once its attempt is counted (tests)")

    @model_validator(mode="after")
    def _embedded_defaults(self) -> "Settings":
        if not self.database_url:
            self.database_url = f"sqlite:///{self.data_dir.resolve() / 'cef.sqlite'}"
        if not self.broker_url:
            self.broker_url = f"sqla+sqlite:///{self.data_dir.resolve() / 'broker.sqlite'}"
        if self.artifact_cache_bytes is None:
            self.artifact_cache_bytes = max(1 << 30, self.memory_budget // 4)
        return self

    @property
    def embedded(self) -> bool:
        """True when a SQLite file is involved, so the data dir must exist."""
        return self.database_url.startswith("sqlite") or "sqlite" in self.broker_url.split(":", 1)[0]

    @property
    def files_root(self) -> Path:
        """Root of the file store (bundle files above ``inline_file_bytes``)."""
        return (self.file_dir or self.data_dir / "files").resolve()

    @property
    def key_file(self) -> Path:
        """Where the embedded default keeps its local API key (mode 0600)."""
        return self.data_dir.resolve() / "api-key"

    def budgets(self) -> Budgets:
        """Per-campaign admission budgets (SPEC §13)."""
        return Budgets(cpu_seconds=self.max_cpu_seconds, stored_bytes=self.max_stored_bytes,
                       memory_bytes=self.memory_budget)

    def shard_count(self, n_motions: int) -> int:
        return max(1, min(self.max_shards, -(-n_motions // self.shard_motions)))


def sqlite_path(url: str) -> Path | None:
    """The file of a ``sqlite:///`` (or ``sqla+sqlite:///``) URL; None for others and memory."""
    url = url.removeprefix("sqla+")
    if not url.startswith("sqlite:///"):
        return None
    path = url.removeprefix("sqlite:///").split("?", 1)[0]
    return Path(path) if path and path != ":memory:" else None


def private_dir(path: Path) -> None:
    """Make ``path`` (the service's own directory) mode 0700 whatever the umask; an
    existing one not owned by this user is left alone with a warning."""
    path.mkdir(parents=True, exist_ok=True)
    info = path.stat()
    if stat.S_IMODE(info.st_mode) != 0o700:
        if info.st_uid == os.getuid():
            os.chmod(path, 0o700)
        else:
            logging.getLogger("cef.config").warning("%s is not ours and group or others may enter it", path)


def private_file(path: Path) -> None:
    """Create ``path`` empty with mode 0600 (or make an existing file of ours 0600):
    SQLite then gives its -wal and -shm files the same mode."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        if stat.S_IMODE(os.fstat(fd).st_mode) != 0o600:
            os.fchmod(fd, 0o600)
    finally:
        os.close(fd)


SERVICE_UMASK = 0o077


def private_umask() -> None:
    """What the service processes (cef-api, cef-worker) create is theirs alone: files
    0600 and folders 0700, cefsim's included (a robot's unpacked meshes). Writers of the
    file store also set those modes themselves (:func:`private_folder`, :func:`private_open`)."""
    os.umask(SERVICE_UMASK)


def private_folder(path: Path) -> Path:
    """``path`` and any missing parents below an existing folder created 0700 whatever
    the umask (existing folders are left as they are)."""
    missing = []
    at = path
    while not at.exists():
        missing.append(at)
        at = at.parent
    for folder in reversed(missing):
        try:
            folder.mkdir(mode=0o700)
        except FileExistsError:
            continue
        os.chmod(folder, 0o700)  # mkdir's mode is masked by the umask
    return path


def private_open(path: Path, mode: str = "wb"):
    """``open(path, mode)`` for writing a new file of the store, created 0600 whatever the umask."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    return os.fdopen(fd, mode)


@lru_cache
def get_settings() -> Settings:
    settings = Settings()
    if settings.embedded:
        private_dir(settings.data_dir.resolve())
        for url in (settings.database_url, settings.broker_url):
            if (path := sqlite_path(url)) is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                private_file(path)
    return settings
