"""Service settings, from environment variables prefixed MOTIONLEARN_ (pydantic-settings)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOTIONLEARN_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="folder of the SQLite file (and nothing else)")
    database_url: str | None = Field(None, description="overrides data_dir: sqlite:///path/to/file.sqlite")
    host: str = "127.0.0.1"
    port: int = 8000
    api_token: str | None = Field(None, description="when set, write endpoints require 'Authorization: Bearer <token>'")
    protect_reads: bool = False

    # queue
    lease_seconds: float = 30.0
    heartbeat_seconds: float = 5.0
    max_attempts: int = 3
    retry_backoff_seconds: float = 2.0
    poll_seconds: float = 0.5

    # Ray
    ray_address: str | None = Field(None, validation_alias="RAY_ADDRESS")
    ray_num_cpus: int | None = None

    @property
    def db_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'motionlearn.sqlite').resolve()}"


def get_settings(**overrides) -> Settings:
    return Settings(**overrides)
