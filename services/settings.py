"""Every setting of the service: its limits and its environment variables, in one place (pydantic-settings).

A field ``name`` is read from ``MOTIONLEARN_<NAME>`` (``ray_address`` from
``RAY_ADDRESS``); the commands' options override them (services/cli/main.py). The
protective limits are checked by services/limits.py; docs/deploy.md and
docs/reliability.md describe them. The clients' ``MOTIONLEARN_URL`` and
``MOTIONLEARN_API_TOKEN`` are the ``url`` and ``api_token`` fields.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from motionlearn.study.plugins import plugin_modules

DEFAULT_URL = "http://127.0.0.1:8000"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOTIONLEARN_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="folder of the SQLite file (and nothing else)")
    database_url: str | None = Field(None, description="overrides data_dir: sqlite:///path/to/file.sqlite")
    host: str = "127.0.0.1"
    port: int = 8000
    api_token: str | None = Field(
        None,
        repr=False,  # never in a repr or a log line
        description="when set, write endpoints require 'Authorization: Bearer <token>'",
    )
    protect_reads: bool = False
    url: str = Field(DEFAULT_URL, description="the API the client commands talk to (submit, status, ...)")
    extra_protocols: str = Field(
        "",
        description="plug-in protocol modules, comma separated, imported by the API, "
        "the queue worker and every Ray task (motionlearn.study.protocols.registry)",
    )

    # queue
    lease_seconds: float = 30.0
    heartbeat_seconds: float = 5.0
    max_attempts: int = 3
    retry_backoff_seconds: float = 2.0
    poll_seconds: float = 0.5
    batch_runs: int = Field(
        1,
        ge=0,
        description="runs a Ray task trains together, of any cells sharing a network "
        "rule (motionlearn.study.batched: the same results, fuller SIMD lanes); "
        "1: a task per run; 0: ceil(compatible unfinished runs / cluster CPUs)",
    )
    population_actors: int = Field(
        0,
        ge=0,
        le=256,
        description="Ray actors a run's HAEA population is evaluated on "
        "when that is faster (services/worker/actor_pool.py: the simulate evaluator); "
        "0 or 1: in the run's own process. The same numbers either way",
    )

    # protective limits of one submitted experiment (services/limits.py; 0 switches a check off, but the body's)
    max_body_bytes: int = Field(1 << 20, gt=0, description="request body size (413 above)")
    max_cells: int = Field(10_000, description="cells of one experiment")
    max_runs_per_experiment: int = Field(20_000, description="cells x runs of one experiment")
    max_joints: int = Field(8, description="robot.joints of any cell")
    max_population: int = Field(2_000, description="haea.population of any cell")
    max_generations: int = Field(20_000, description="haea.generations of any cell")
    max_test_targets: int = Field(20_000, description="training.test_targets of any cell")
    max_total_evaluations: float = Field(
        1e12,
        description="worst-case HAEA evaluations + network pattern updates "
        "of one experiment (motionlearn.study.estimate)",
    )
    max_estimated_hours: float = Field(200.0, description="worst-case CPU hours of one experiment")
    max_run_hours: float = Field(24.0, description="worst-case CPU hours of one run")
    max_result_rows: int = Field(250_000, description="rows one run's result may store")
    max_search_evaluations: int = Field(
        5_000_000,
        description="HAEA evaluations (population x (generations + 1)) "
        "of one interactive search (POST /runs/{id}/trajectory)",
    )

    # API (issue 14)
    max_wait_seconds: float = Field(
        60.0,
        gt=0,
        le=60,
        description="longest long-poll of GET /experiments/{id}?wait= (the OpenAPI document states it)",
    )

    keep_alive_seconds: float = Field(
        30.0,
        gt=0,
        description="an idle HTTP connection stays open this long (longer than the CLI client keeps one: 10 s)",
    )
    worker_nice: int = Field(
        15,
        ge=0,
        le=19,
        description="how much nicer than the service the local Ray starts its "
        "worker processes (Ray's worker_niceness; 15 is Ray's own "
        "default): training yields the cores to the API; 0: the "
        "same priority",
    )
    worker_session: bool = Field(
        True,
        description="each local Ray worker process makes itself a session of its "
        "own at autogroup nice 19 (services/worker/session.py): under autogroup "
        "scheduling a nice value orders processes of one session only",
    )

    # Ray
    ray_address: str | None = Field(None, validation_alias="RAY_ADDRESS")
    ray_num_cpus: int | None = None

    @field_validator("api_token")
    @classmethod
    def _empty_token_is_no_token(cls, v: str | None) -> str | None:
        # MOTIONLEARN_API_TOKEN= (empty) must not look like a configured token that matches an empty header
        return v or None

    @property
    def protocol_modules(self) -> tuple[str, ...]:
        """The plug-in modules of ``extra_protocols``, parsed as the science parses them."""
        return plugin_modules(self.extra_protocols)

    @property
    def db_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'motionlearn.sqlite').resolve()}"


def get_settings(**overrides) -> Settings:
    return Settings(**overrides)
