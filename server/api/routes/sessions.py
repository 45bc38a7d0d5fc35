"""The render-session websocket: /v1/datasets/{dataset_id}/session (protocol: docs/protocol.md).

This module only adapts starlette's WebSocket to the transport interface of server.sessions and
enforces authentication and the session limits (server-wide, then per token); the protocol lives in
server.sessions.protocol.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketDisconnect, WebSocketState

from proto.messages import SUBPROTOCOL, TOKEN_SUBPROTOCOL_PREFIX, CloseCode
from server.core.config import Settings
from server.owners import Principal, principal_for
from server.sessions.protocol import Session
from server.sessions.service import RenderService
from server.storage import NotFoundError, Storage

log = logging.getLogger(__name__)

router = APIRouter(tags=["sessions"])


class StarletteTransport:
    """server.sessions.protocol.Transport over a starlette WebSocket."""

    def __init__(self, ws: WebSocket) -> None:
        self.ws = ws

    async def receive(self) -> str | bytes | None:
        """The next message (text or bytes), None when the client went away."""
        try:
            message = await self.ws.receive()
        except (WebSocketDisconnect, RuntimeError):
            return None
        if message["type"] == "websocket.disconnect":
            return None
        if message.get("text") is not None:
            return str(message["text"])
        return bytes(message.get("bytes") or b"")

    async def send_text(self, text: str) -> None:
        await self.ws.send_text(text)

    async def send_bytes(self, data: bytes) -> None:
        await self.ws.send_bytes(data)

    async def close(self, code: int, reason: str) -> None:
        if self.ws.application_state != WebSocketState.DISCONNECTED:
            try:
                await self.ws.close(code=code, reason=reason[:120])
            except RuntimeError:
                pass


def _visible_dataset(storage: Storage, dataset_id: str, principal: Principal) -> bool:
    """Whether the dataset exists and the caller may read it (the same answer for both: no leak)."""
    try:
        meta = storage.get_dataset(dataset_id)
    except (NotFoundError, ValueError):
        return False
    return principal.can_see(meta, dataset_id)


def _offered(ws: WebSocket) -> list[str]:
    header = ws.headers.get("sec-websocket-protocol", "")
    return [p.strip() for p in header.split(",") if p.strip()]


@router.websocket("/v1/datasets/{dataset_id}/session")
async def render_session(ws: WebSocket, dataset_id: str) -> None:
    """Hello → SceneInfo → poses in, frames out. Auth: ?token= or subprotocol ibr-token.<token>."""
    app = ws.app
    settings: Settings = app.state.settings
    storage: Storage = app.state.storage
    offered = _offered(ws)
    token_value = ws.query_params.get("token")
    for p in offered:
        if p.startswith(TOKEN_SUBPROTOCOL_PREFIX):
            token_value = token_value or p[len(TOKEN_SUBPROTOCOL_PREFIX) :]
    versions = [p for p in offered if p.startswith("ibr-v")]
    transport = StarletteTransport(ws)
    if SUBPROTOCOL not in offered:
        # Accept with the client's own version so that browsers can read the close reason.
        await ws.accept(subprotocol=versions[0] if versions else None)
        got = ", ".join(versions) or "none"
        await transport.close(
            CloseCode.PROTOCOL_MISMATCH,
            f"protocol mismatch: server speaks {SUBPROTOCOL}, client offered {got}",
        )
        return
    await ws.accept(subprotocol=SUBPROTOCOL)
    principal = principal_for(settings, storage, token_value)
    if principal is None:
        await transport.close(CloseCode.UNAUTHORIZED, "missing or unknown token (use ?token=...)")
        return
    if not _visible_dataset(storage, dataset_id, principal):
        await transport.close(CloseCode.NOT_FOUND, f"no dataset {dataset_id!r}")
        return
    counts: dict[str, int] = app.state.session_counts
    if sum(counts.values()) >= settings.max_sessions:
        # server-wide first: sessions share one render thread, and each one beyond what it sustains
        # slows every other session's frames (a refusal costs the handshake only)
        await transport.close(
            CloseCode.SERVER_BUSY,
            f"server busy: {settings.max_sessions} render sessions are open; try again later",
        )
        return
    key = principal.spec.token if principal.spec is not None else principal.id
    limit = settings.session_limit(principal.spec)
    if counts.get(key, 0) >= limit:
        await transport.close(CloseCode.TOO_MANY_SESSIONS, f"this token already has {limit} sessions open")
        return
    counts[key] = counts.get(key, 0) + 1
    try:
        if app.state.render_service is None:
            app.state.render_service = RenderService(settings, storage)
        await Session(transport, app.state.render_service, dataset_id, settings).run()
    except Exception:  # one broken session must not take the server down
        log.exception("session on dataset %s ended with an error", dataset_id)
        await transport.close(CloseCode.INTERNAL_ERROR, "internal error; see the server log")
    finally:
        counts[key] -= 1
