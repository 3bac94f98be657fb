"""Typed settings of `teletherm serve`, from `TELETHERM_*` variables and the command line.

Validated once, at start, and injected into `create_app(settings)` (STYLE principle 10); an
unsafe or nonsensical value is refused with an error naming the setting, before anything
touches a board. The safety limits (`limits`) are checked by building the supervisor's own
`SafetyLimits` — the one declaration of every limit (server/control/limits.py) — so a start-up
setting can never loosen a limit past what the supervisor accepts.

    TELETHERM_HOST=127.0.0.1 TELETHERM_PORT=8000 TELETHERM_RATE=1000
    TELETHERM_DB=sqlite:///... TELETHERM_DATA_DIR=./data
    TELETHERM_MASTER_PORT=/dev/ttyUSB0 TELETHERM_SLAVE_PORT=...  (any pyserial URL)
    TELETHERM_TOKEN=...                          (else generated once, kept in the data dir)
    TELETHERM_COUPLING=none TELETHERM_NEUTRAL_C=32
    TELETHERM_LIMITS='{"display_max_c": 42}'     (start-up safety limits, JSON)
    TELETHERM_STATION=default                    (whose identification calibration to load/save)
    TELETHERM_IDENT_DEADLINE_S=1.2               (identification answer due, s after the touch)
    TELETHERM_ROLE=one-host|master|slave          (two stations: docs/remote.md)
    TELETHERM_SLAVE_URL=http://slave:8000         (the master's peer)
    TELETHERM_LINK_TOKEN=...                      (the link's shared token, >= 16 chars)
    TELETHERM_LINK_WATCHDOG_S=0.3                 (no message this long: link lost, drives off)
    TELETHERM_LINK_CA_FILE=slave.pem              (the master's trust anchor for the slave's TLS)
    TELETHERM_SSL_CERTFILE=... TELETHERM_SSL_KEYFILE=...   (serve over TLS: https, wss)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from server.control.limits import LimitsError, SafetyLimits, check_neutral
from server.control.schemes import COUPLING_CHOICES

#: The loop rates the runtime is built and measured for (issue 5: 100-2000 Hz).
MIN_RATE_HZ = 100.0
MAX_RATE_HZ = 2000.0


class Settings(BaseSettings):
    """Everything `teletherm serve` can be told. Units in the names; see the module doc."""

    model_config = SettingsConfigDict(env_prefix="TELETHERM_", extra="ignore", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    rate: float = Field(default=1000.0, description="control loop rate, Hz (100-2000)")
    db: str | None = Field(default=None, description="SQLAlchemy URL; default SQLite in data_dir")
    data_dir: Path = Path("data")
    master_port: str | None = None
    slave_port: str | None = None
    baudrate: int | None = Field(default=None, gt=0)
    token: SecretStr | None = None
    seed: int = 0
    station: str = Field(
        default="default",
        description="station name: its calibration is <data_dir>/identification/<station>.json",
    )
    #: When the identifier's answer is due after the touch reached the server, s
    #: (server.identification.subscriber.DEADLINE_WALL_S; docs/identification.md "Under load").
    #: Longer trades promptness for answers on more of the contact when the machine is loaded.
    ident_deadline_s: float = Field(
        default=1.2, gt=0, le=60, description="identification answer due, s after the touch"
    )

    # two stations (server/remote, docs/remote.md): one-host is the seed's single board
    role: Literal["one-host", "master", "slave"] = "one-host"
    slave_url: str | None = None
    link_token: SecretStr | None = None
    link_watchdog_s: float = Field(default=0.3, ge=0.05, le=5.0)
    #: the exergy passivity guard on a station's split coupling at start-up (docs/remote.md;
    #: `PUT /api/control/guard` switches it while running). Off by default: on two processes at
    #: 200 ms it cost model-mediated (the chosen scheme, no loop through the link) 25 % of its
    #: Q2 and its return to neutral; it is for loops through the link with stiff gains.
    passivity_guard: bool = False
    #: the master's trust anchor for the slave's TLS certificate (else the system's store)
    link_ca_file: Path | None = None
    # TLS for the whole server (console, API, the slave's /ws/link): uvicorn's own
    ssl_certfile: Path | None = None
    ssl_keyfile: Path | None = None

    # safety start-up settings
    coupling: str = "none"
    neutral_c: float = 32.0
    limits: dict[str, float] = Field(default_factory=dict)

    # runtime (how the loop runs; the defaults are the measured best, docs/architecture.md)
    loop_runner: Literal["process", "thread"] = "process"
    realtime: bool = True
    spin_us: float = Field(default=200.0, ge=0.0, le=2000.0)
    spin_adapt: bool = True  # the spin from the measured wake-ups, at most spin_us
    loop_cpu: str = Field(default="auto", pattern=r"^(auto|none|\d+)$")
    mlock: bool = True
    ws_batch_ms: float = Field(default=20.0, ge=1.0, le=1000.0)
    ws_queue_frames: int = Field(default=100, ge=2, le=10_000)
    history_s: float = Field(default=60.0, ge=0.0, le=600.0)

    @field_validator("rate")
    @classmethod
    def _rate_in_range(cls, value: float) -> float:
        if not (math.isfinite(value) and MIN_RATE_HZ <= value <= MAX_RATE_HZ):
            raise ValueError(f"loop rate must be {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz, got {value:g}")
        return float(value)

    @field_validator("station")
    @classmethod
    def _station_name(cls, value: str) -> str:
        # The one declaration of a valid name is the calibration store's (a file name).
        from server.identification.calibration import CalibrationError, check_station
        from server.identification.library import LIBRARY_FILE, RESERVED_STATION

        if value == RESERVED_STATION:  # its calibration file would be the lab's object library
            raise ValueError(f"station name {value!r} is reserved ({LIBRARY_FILE})")
        try:
            return check_station(value)
        except CalibrationError as exc:
            raise ValueError(str(exc)) from exc

    @field_validator("coupling")
    @classmethod
    def _known_coupling(cls, value: str) -> str:
        from server.remote.coupling import STATION_COUPLINGS  # a station also splits one more

        if value not in STATION_COUPLINGS:
            raise ValueError(f"unknown coupling {value!r}; known: {', '.join(COUPLING_CHOICES)}")
        return value

    @field_validator("neutral_c")
    @classmethod
    def _neutral(cls, value: float) -> float:
        try:
            return check_neutral(value)
        except LimitsError as exc:
            raise ValueError(str(exc)) from exc

    @field_validator("limits")
    @classmethod
    def _safe_limits(cls, value: dict[str, float]) -> dict[str, float]:
        try:
            SafetyLimits(**value)
        except LimitsError as exc:
            raise ValueError(f"unsafe limit {exc}") from exc
        except TypeError as exc:
            raise ValueError(f"not a safety limit: {exc}") from exc
        return dict(value)

    @model_validator(mode="after")
    def _neutral_inside_limits(self) -> Settings:
        limits = SafetyLimits(**self.limits)
        if not limits.display_min_c <= self.neutral_c <= limits.display_max_c:
            raise ValueError(
                f"neutral_c {self.neutral_c:g} C is outside the display limits "
                f"{limits.display_min_c:g}-{limits.display_max_c:g} C"
            )
        return self

    @model_validator(mode="after")
    def _role_complete(self) -> Settings:
        if self.role == "one-host":
            if self.coupling not in COUPLING_CHOICES:
                raise ValueError(f"coupling {self.coupling!r} needs two stations (--role)")
            return self
        if self.link_token is None or len(self.link_token.get_secret_value()) < 16:
            raise ValueError(
                f"role {self.role} needs a link token of at least 16 characters "
                "(TELETHERM_LINK_TOKEN, the same on both stations)"
            )
        if (self.ssl_certfile is None) != (self.ssl_keyfile is None):
            raise ValueError("TLS needs both --ssl-certfile and --ssl-keyfile")
        if self.role == "master" and not self.slave_url:
            raise ValueError("role master needs the slave's URL (--slave URL)")
        if self.role == "slave" and self.slave_url:
            raise ValueError("--slave is the master's flag; a slave station is dialled")
        return self

    @property
    def simulated(self) -> bool:
        return self.master_port is None and self.slave_port is None

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits(**{"neutral_c": self.neutral_c, **self.limits})

    def database_url(self) -> str:
        if self.db:
            return self.db
        return f"sqlite:///{(self.data_dir / 'teletherm.db').resolve()}"

    def with_overrides(self, **overrides: Any) -> Settings:
        """A validated copy with some values replaced (the CLI's flags over the environment)."""
        data = self.model_dump()
        data.update({k: v for k, v in overrides.items() if v is not None})
        for key in ("token", "link_token"):
            if isinstance(data.get(key), SecretStr):
                data[key] = data[key].get_secret_value()
        return Settings(**data)
