"""Server settings (``pushlab serve`` flags, or ``PUSHLAB_*`` environment variables)."""

from __future__ import annotations

import ipaddress
import secrets
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Everything ``create_app`` needs besides the runtime."""

    model_config = SettingsConfigDict(env_prefix="PUSHLAB_", extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    browser_ui: bool = True
    token: str | None = None
    cors_origins: list[str] = Field(default_factory=list)
    data_dir: Path = Field(default_factory=lambda: Path.home() / ".pushlab")
    max_body_bytes: int = Field(64 * 1024, ge=1024)
    ws_rate_hz: float = Field(50.0, gt=0, le=200)
    tune_storage: str | None = Field(None, description="Optuna storage URL of the tuner (default: sqlite in data_dir)")

    def require_token(self) -> bool:
        """A token is required whenever the server listens beyond loopback."""
        return self.token is not None or not is_loopback(self.host)

    def ensure_token(self) -> str | None:
        """Generate a token for a non-loopback bind that was given none; returns the token in force."""
        if not is_loopback(self.host) and self.token is None:
            self.token = secrets.token_urlsafe(24)
        return self.token
