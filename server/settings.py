"""Server settings: one ``Settings`` from ``AD_*`` environment variables (plus ``ANTHROPIC_API_KEY``).

Built on first use by ``get_settings()`` (cached), never at import time, so every module imports cleanly in tests;
tests build their own ``Settings(...)`` and pass it in. Safety-relevant flight limits (geofence, failsafe) are not
here on purpose: they belong to the onboard node's configuration and no tool or REST call can change them.
"""

from __future__ import annotations

import ipaddress
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from pydantic import AliasChoices, Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_MODEL = "claude-sonnet-4-6"  # the paper's Claude Sonnet 4.6
DEFAULT_DRONE_ID = "drone0"  # the same name on the link (drone_link.ground) and over REST


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/agentic-diffusion`` (``~/.local/share/agentic-diffusion``): the same place whatever the
    working directory the server starts in."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "agentic-diffusion"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="AD_", extra="ignore", frozen=True)

    # ---- network ------------------------------------------------------------------------------------------
    host: str = Field(default="127.0.0.1", description="address `serve` binds to")
    port: int = Field(default=8000, ge=0, le=65535, description="port `serve` binds to (0 = any free port)")
    api_token: SecretStr | None = Field(default=None, description="Bearer token required on REST and /mcp; "
                                                                  "mandatory when binding beyond loopback")
    allowed_hosts: list[str] = Field(default_factory=list, description="extra Host headers accepted by /mcp "
                                                                       "(DNS-rebinding protection), e.g. 'drone.lab:*'")
    workers: int = Field(default=2, ge=1, le=64, description="threads that run heavy tool work (detector, planner)")
    max_body_bytes: int = Field(default=1_000_000, ge=1024, description="largest accepted request body [bytes]")
    max_image_bytes: int = Field(default=8_000_000, ge=1024, description="largest image served or attached [bytes]")

    # ---- storage ------------------------------------------------------------------------------------------
    data_dir: Path = Field(default_factory=default_data_dir,
                           description="where everything the server keeps lives (AD_DATA_DIR): the missions "
                                       "database and each mission's artefacts")
    db_path: Path = Field(default=Path("missions.sqlite3"),
                          description="SQLite file of missions; a relative path is under data_dir")
    artifacts_dir: Path = Field(default=Path("artifacts"),
                                description="PNG plots per mission; a relative path is under data_dir")
    scenario_dir: Path | None = Field(default=None, description="folder of extra scenario files clients may name "
                                                                "(<name>.yaml); None = the built-in ones only")

    # ---- agents -------------------------------------------------------------------------------------------
    anthropic_api_key: SecretStr | None = Field(
        default=None, validation_alias=AliasChoices("ANTHROPIC_API_KEY", "AD_ANTHROPIC_API_KEY"),
        description="turns on the Claude agent")
    anthropic_base_url: str | None = Field(default=None, description="Anthropic API base URL (proxies, tests)")
    model: str = Field(default=DEFAULT_MODEL, description="Claude model id")
    max_agent_iterations: int = Field(default=24, ge=1, le=200, description="bound on LLM turns per request")
    max_tokens: int = Field(default=2048, ge=64, le=64_000, description="max output tokens per LLM turn")
    default_agent: Literal["auto", "claude", "offline"] = Field(
        default="auto", description="'auto' = Claude when ANTHROPIC_API_KEY is set, else offline")

    # ---- perception / world -------------------------------------------------------------------------------
    detector_backend: Literal["offline", "grounding_dino"] = Field(default="offline")
    detector_model_dir: Path | None = Field(default=None, description="local Grounding DINO checkpoint directory")
    allow_downloads: bool = Field(default=False, description="let a backend download weights from a model hub")
    site: Path | None = Field(default=None, description="site file (docs/site.md): a real site's cameras, motion "
                                                        "capture and drone; None or kind: sim = the simulated arena")
    scenario: str | None = Field(default=None, description="scenario the simulated world starts with")
    seed: int = Field(default=0, ge=0, le=2**31 - 1, description="seed of the simulated world")
    drone_id: str = Field(default=DEFAULT_DRONE_ID, pattern=r"^[A-Za-z0-9_-]{1,32}$",
                          description="the drone's id over REST and its key on the link")
    drones: int = Field(default=1, ge=1, le=16, description="simulated drones in the arena (ids drone0 ... "
                                                            "droneN-1); a lab site's file lists its own")

    # ---- drone link ---------------------------------------------------------------------------------------
    link_certs: Path | None = Field(default=None, description="certificate folder of the drone link (made by "
                                    "`agentic-diffusion keys init`): the default of `onboard --certs` and "
                                    "`serve --link-certs`; mutual TLS + access control, required for any link "
                                    "beyond loopback (serve's embedded simulated drone needs none: loopback)")

    # ---- safety -------------------------------------------------------------------------------------------
    fly_real_vehicle: bool = Field(default=False, description="allow commands to reach a real vehicle; off by "
                                                              "default so nothing flies by accident")

    # ------------------------------------------------------------------------------------------------------
    @model_validator(mode="before")
    @classmethod
    def _storage_under_data_dir(cls, values: Any) -> Any:
        # relative storage paths follow AD_DATA_DIR, never the working directory the server started in
        if not isinstance(values, dict):
            return values
        data_dir = Path(values.get("data_dir") or default_data_dir()).expanduser().absolute()
        placed = {"data_dir": data_dir}
        for name in ("db_path", "artifacts_dir"):
            path = Path(values.get(name) or cls.model_fields[name].default).expanduser()
            placed[name] = path if path.is_absolute() else data_dir / path
        return {**values, **placed}

    def token(self) -> str | None:
        return self.api_token.get_secret_value() if self.api_token else None

    def claude_enabled(self) -> bool:
        return self.anthropic_api_key is not None and bool(self.anthropic_api_key.get_secret_value())

    def resolve_agent(self, requested: str | None = None) -> str:
        """The agent a request runs with: an explicit choice, else the configured default, else by API key."""
        choice = requested or self.default_agent
        if choice == "auto":
            return "claude" if self.claude_enabled() else "offline"
        return choice


def is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a hostname other than localhost may resolve anywhere


class UnsafeBinding(ValueError):
    """Binding beyond loopback without a token."""


def check_binding(settings: Settings) -> None:
    """Refuse to serve beyond loopback without a token (anyone on the network could fly the drone)."""
    if not is_loopback(settings.host) and not settings.token():
        raise UnsafeBinding(
            f"refusing to bind {settings.host!r} without an API token: anyone who can reach it could command "
            "the drone. Set AD_API_TOKEN=<long random string> or bind 127.0.0.1.")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
