"""Service settings: one pydantic-settings class, read from ``CEF_*`` environment variables.

With nothing set, everything lives under ``./.cef``: SQLite for the database and a
SQLite-backed kombu transport for the broker, so the embedded service needs no Redis.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from cefsim.cost import DEFAULT_BUDGETS, Budgets


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CEF_", extra="ignore")

    data_dir: Path = Field(Path(".cef"), description="where the embedded SQLite files live")
    database_url: str = Field("", description="SQLAlchemy URL; default sqlite:///<data_dir>/cef.sqlite")
    broker_url: str = Field("", description="Celery broker; default sqla+sqlite:///<data_dir>/broker.sqlite")
    queue: str = Field("cef", description="Celery queue name (lets several deployments share one Redis)")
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
    # Limits (docs/security.md).
    max_body_bytes: int = Field(64 * 1024, ge=1024, description="largest request body; larger → 413")
    max_active_campaigns: int = Field(4, ge=1, description="queued + running campaigns per API key; more → 429")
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

    # Fault-injection tests only: widens the window in which a shard is in flight, so a
    # SIGKILL or an outage lands mid-shard deterministically. Never set in production.
    shard_delay: float = Field(0.0, ge=0, le=60, description="seconds each shard sleeps after being claimed (tests)")

    @model_validator(mode="after")
    def _embedded_defaults(self) -> "Settings":
        if not self.database_url:
            self.database_url = f"sqlite:///{self.data_dir.resolve() / 'cef.sqlite'}"
        if not self.broker_url:
            self.broker_url = f"sqla+sqlite:///{self.data_dir.resolve() / 'broker.sqlite'}"
        return self

    @property
    def embedded(self) -> bool:
        """True when a SQLite file is involved, so the data dir must exist."""
        return self.database_url.startswith("sqlite") or "sqlite" in self.broker_url.split(":", 1)[0]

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


@lru_cache
def get_settings() -> Settings:
    settings = Settings()
    if settings.embedded:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    return settings
