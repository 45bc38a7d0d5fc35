"""Service configuration: one pydantic-settings class, read from ``IBR_*`` environment variables.

Every field can be set as ``IBR_<FIELD>`` (e.g. ``IBR_STORAGE=/srv/ibr``, ``IBR_QUEUE_URL=redis://…``).
Sizes are bytes, durations seconds unless the name says otherwise.
"""

from __future__ import annotations

import hashlib
import hmac
import json
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from client import WEB_ROOT


def default_owner(token: str) -> str:
    """The owner of a token that names none: derived from the token, so each token is its own owner."""
    return "token-" + hashlib.sha256(token.encode()).hexdigest()[:16]


class TokenSpec(BaseModel):
    """One API token and its limits."""

    token: str = Field(min_length=8)
    name: str = "default"
    owner: str | None = Field(default=None, min_length=1, max_length=100)
    """The principal stamped on what this token creates; tokens naming the same owner share their data
    (token rotation). Default: derived from the token itself, so every token is its own owner."""
    admin: bool = False
    """An admin token sees and deletes every owner's records."""
    max_upload_bytes: int | None = None
    """Overrides Settings.max_upload_bytes for this token."""
    max_sessions: int | None = None
    """Overrides Settings.max_sessions_per_token for this token."""


class Settings(BaseSettings):
    """Everything `ibr serve` / `ibr worker` read from the environment."""

    model_config = SettingsConfigDict(env_prefix="IBR_", extra="ignore")

    storage: Path = Path("data/ibr-storage")
    """Storage root: photosets/, jobs/, datasets/ (and the embedded queue's queue.db)."""
    queue_url: str | None = None
    """None: SqliteHuey under the storage root. ``redis://host:port/db``: RedisHuey."""
    queue_name: str = "ibr"
    tokens: Annotated[list[TokenSpec], NoDecode] = Field(default_factory=list)
    """IBR_TOKENS: comma-separated tokens (``tok1,tok2``), or a JSON list of TokenSpec objects.
    Empty: `ibr serve` generates a dev token and prints it."""
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """IBR_CORS_ORIGINS: comma-separated origins allowed by CORS ("*" for any)."""
    web_dir: Path = WEB_ROOT
    """Static web client served at / when the folder exists (default: the installed client package)."""

    # uploads
    max_upload_bytes: int = 2 * 1024**3
    """Largest accepted upload (all files of one request), bytes."""
    max_upload_files: int = 500
    max_zip_entries: int = 2000

    # jobs
    job_lease_s: float = 30.0
    """A running job's lease; a worker renews it every lease/3 s. Stale → another worker reclaims it."""
    job_max_attempts: int = 3
    """Attempts (worker deaths or transient errors) before a job is marked failed."""
    job_timeout_s: float = 6 * 3600.0
    """A job running longer than this is marked failed (SfM on large sets is slow, hence long)."""
    reaper_interval_s: float = 5.0
    """How often each process looks for stale leases."""
    part_claim_s: float = 30.0
    """Lease of one per-image part claimed by a worker."""
    embedded_workers: int = 1
    """`ibr serve`: consumer threads of the embedded worker (0: none, e.g. with Redis workers)."""

    # render sessions
    render_backend: str = "gl"
    """"gl" (moderngl/EGL) or "reference" (numpy)."""
    package_cache_bytes: int = 2 * 1024**3
    """Memory budget of loaded packages (LRU)."""
    max_sessions_per_token: int = 8
    max_width: int = 1920
    max_height: int = 1080
    moving_quality: int = 60
    """JPEG quality while the pose moves."""
    moving_scale: float = 0.5
    """Render size factor while the pose moves."""
    rest_delay_ms: float = 150.0
    """No new pose for this long → the pose rests → full-quality frame."""
    stats_interval_s: float = 1.0

    @field_validator("tokens", mode="before")
    @classmethod
    def _parse_tokens(cls, v: Any) -> Any:
        if isinstance(v, str):
            v = v.strip()
            if not v:
                return []
            if v.startswith("["):
                return json.loads(v)
            return [{"token": t.strip()} for t in v.split(",") if t.strip()]
        return v

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _parse_origins(cls, v: Any) -> Any:
        if isinstance(v, str):
            return [o.strip() for o in v.split(",") if o.strip()]
        return v

    def token(self, value: str | None) -> TokenSpec | None:
        """The TokenSpec of a presented token, None when unknown (constant-time comparison)."""
        if not value:
            return None
        found = None
        for spec in self.tokens:
            if hmac.compare_digest(spec.token.encode(), value.encode()):
                found = spec
        return found

    def owner_of(self, spec: TokenSpec) -> str:
        """The principal id of a token (see TokenSpec.owner)."""
        return spec.owner if spec.owner is not None else default_owner(spec.token)

    def upload_limit(self, spec: TokenSpec | None) -> int:
        """A token's upload limit (None: a share link, which gets the defaults)."""
        if spec is not None and spec.max_upload_bytes is not None:
            return spec.max_upload_bytes
        return self.max_upload_bytes

    def session_limit(self, spec: TokenSpec | None) -> int:
        if spec is not None and spec.max_sessions is not None:
            return spec.max_sessions
        return self.max_sessions_per_token
