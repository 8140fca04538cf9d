"""One settings object for the whole service, read from ``SHAKELAB_*`` environment variables.

Every setting is documented in the README (section "Configuration"). A wrong value stops start-up
with one line naming the variable and what it accepts (see :func:`load_settings`).
"""

from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from pydantic_settings import SettingsError as PydanticSettingsError


class SettingsError(RuntimeError):
    """A setting has a value shakelab cannot use; the message names it and what is allowed."""


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SHAKELAB_", extra="ignore")

    database_url: str = Field(
        default="",
        description="SQLAlchemy URL of the run store; empty means sqlite:///<data_dir>/shakelab.db",
    )
    host: str = Field(default="127.0.0.1", description="address the service binds")
    port: int = Field(default=8000, ge=1, le=65535, description="TCP port of the service")
    allowed_hosts: str = Field(
        default="", description="host names the service answers to besides localhost, its bind address, this "
                                "machine's names and IP addresses: comma-separated, e.g. lab-pc.example.org")
    bench: Literal["sim", "real"] = Field(default="sim", description="simulated or real bench")
    token: str = Field(default="", description="bearer token for control endpoints; generated if empty")
    data_dir: Path = Field(default=Path("./data"), description="folder for the database, frames, token")
    max_twin_workers: int = Field(default=2, ge=1, le=64, description="twin runs executed at once")
    flush_interval_s: float = Field(default=0.5, gt=0.0, le=10.0,
                                    description="seconds between the store's batched commits (0 < s ≤ 10)")
    bench_config: dict = Field(
        default_factory=dict,
        description="how the bench is wired: a JSON object of drivers.bench.BenchConfig fields, e.g. "
                    '{"generators": "manual", "relay_url": "/dev/ttyUSB0"}')
    sim_speedup: float = Field(default=1.0, gt=0.0, le=1000.0,
                               description="how much faster than real time the simulated bench runs")
    operator: Literal["simulated", "service"] = Field(
        default="simulated",
        description="who confirms manual generator settings on the simulated bench: its simulated operator, "
                    "or a person through POST /api/runs/{id}/confirm (the real bench always asks the latter)")
    sample_trace: Path | None = Field(
        default=None, description="test hook: a file where the store logs the samples it accepts, and each "
                                  "batch it takes for a commit and commits")

    @field_validator("host")
    @classmethod
    def _host_not_empty(cls, value: str) -> str:
        if not value.strip():
            raise ValueError("must be a host name or IP address, e.g. 127.0.0.1")
        return value

    @field_validator("allowed_hosts")
    @classmethod
    def _host_names(cls, value: str) -> str:
        for name in (n.strip() for n in value.split(",")):
            if name and not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.\-]*[A-Za-z0-9])?\.?", name):
                raise ValueError(f"{name!r} is not a host name; allowed: names such as lab-pc.example.org, "
                                 "comma-separated (no ports, no wildcards)")
        return value

    @property
    def allowed_host_names(self) -> tuple[str, ...]:
        """``allowed_hosts`` as a list of names."""
        return tuple(n.strip() for n in self.allowed_hosts.split(",") if n.strip())

    @property
    def database_url_shown(self) -> str:
        """The database URL for a log line: a password in it is written ``***``."""
        from sqlalchemy.engine import make_url
        from sqlalchemy.exc import ArgumentError

        try:
            return make_url(self.resolved_database_url).render_as_string(hide_password=True)
        except ArgumentError:
            return re.sub(r"//([^:/@]*):[^@/]*@", r"//\1:***@", self.resolved_database_url)

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'shakelab.db').as_posix()}"

    def sqlite_path(self) -> Path | None:
        """The database file when the store is SQLite on disk, else None."""
        url = self.resolved_database_url
        if not url.startswith("sqlite:///"):
            return None
        path = url.removeprefix("sqlite:///")
        return None if path in ("", ":memory:") else Path(path)

    def check_writable(self) -> None:
        """Create the data directory and make sure the database file can be written.

        Raises SettingsError naming the setting when it cannot.
        """
        try:
            self.data_dir.mkdir(parents=True, exist_ok=True)
            probe = self.data_dir / ".write-probe"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise SettingsError(
                f"SHAKELAB_DATA_DIR={self.data_dir}: not a writable folder ({exc.strerror}); "
                "allowed: a path where shakelab may create files"
            ) from None
        db = self.sqlite_path()
        if db is None:
            return
        try:
            db.parent.mkdir(parents=True, exist_ok=True)
            with open(db, "ab"):
                pass
        except OSError as exc:
            raise SettingsError(
                f"SHAKELAB_DATABASE_URL={self.resolved_database_url}: database file cannot be written "
                f"({exc.strerror}); allowed: a sqlite:/// path in a writable folder or another SQLAlchemy URL"
            ) from None


def _explain(exc: ValidationError) -> str:
    err = exc.errors()[0]
    field = str(err["loc"][0]) if err["loc"] else "?"
    value = os.environ.get(f"SHAKELAB_{field.upper()}", err.get("input"))
    info = Settings.model_fields.get(field)
    allowed = err["msg"].removeprefix("Value error, ")
    what = f" ({info.description})" if info and info.description else ""
    return f"SHAKELAB_{field.upper()}={value!s}: {allowed}{what}"


def load_settings() -> Settings:
    """Read the environment; raise SettingsError with one clear line on a bad value."""
    try:
        return Settings()
    except ValidationError as exc:
        raise SettingsError(_explain(exc)) from None
    except PydanticSettingsError as exc:  # a value that is not even parseable (e.g. bad JSON)
        found = re.search(r'field "(\w+)"', str(exc))
        field = found.group(1) if found else "?"
        info = Settings.model_fields.get(field)
        value = os.environ.get(f"SHAKELAB_{field.upper()}")
        allowed = info.description if info and info.description else "see the README"
        raise SettingsError(f"SHAKELAB_{field.upper()}={value!s}: cannot be parsed; allowed: {allowed}"
                            ) from None


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return load_settings()
