"""Who may drive the studio: an ASGI middleware in front of the whole web app.

A local web app is reachable by every page the person opens in a browser. The checks here keep it
to its user:

- **Host**: a request must name an allowed host (by default the loopback names `127.0.0.1`,
  `localhost`, `::1`; more with `--allow-host`), so a page on another site that re-points its
  own name at 127.0.0.1 (DNS rebinding) is refused.
- **Origin**: a websocket (the UI's channel) and a request with a body (uploads) that carry an
  `Origin` must come from a page of the studio itself (scheme, allowed host and port).
- **Token**: whenever the studio listens beyond loopback (or `--require-token`), every request
  must carry the token printed at start, once in the URL (`?token=…`, which sets a cookie that
  only the studio's own pages send) or in that cookie.
- **Body size**: a request body larger than the upload limit is refused while it streams, by
  its `Content-Length` before a byte is read, else as soon as the bytes read pass the limit.

Every response carries `X-Content-Type-Options: nosniff`. A refusal is a short plain-text
response (400, 403 or 413) that says what was wrong.
"""

from __future__ import annotations

import hmac
import ipaddress
import re
import secrets
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from dataclasses import dataclass
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs, urlsplit

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: Host names that always mean this machine.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
#: Name of the cookie that carries the token once the person opened the printed URL.
COOKIE = "assemblage_token"
#: Slack over the upload limit for a multipart body's boundaries and headers, bytes.
MULTIPART_SLACK = 1024 * 1024


def is_loopback(host: str) -> bool:
    """Whether listening on `host` reaches this machine only."""
    name = host.strip().strip("[]").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class StudioAccess:
    """The studio's access rules (see the module docstring).

    allowed_hosts : host names (no port) that requests may name, lower case.
    token : the token every request must carry, or None (loopback only, not required).
    max_body : largest request body accepted, bytes.
    """

    allowed_hosts: frozenset[str]
    token: str | None = None
    max_body: int = 64 * 1024 * 1024 + MULTIPART_SLACK

    @classmethod
    def for_listening(
        cls,
        host: str,
        *,
        allow_hosts: Iterable[str] = (),
        require_token: bool = False,
        max_upload: int | None = None,
    ) -> StudioAccess:
        """The rules for a studio listening on `host`: loopback names, `host` itself (unless a
        wildcard such as 0.0.0.0) and `allow_hosts`; a fresh token unless it listens on
        loopback only (or always with `require_token`)."""
        names = {n.lower() for n in LOOPBACK_NAMES}
        listen = host.strip().strip("[]").lower()
        wildcard = listen in ("", "0.0.0.0", "::")
        if not wildcard:
            names.add(listen)
        names |= {h.strip().strip("[]").lower() for h in allow_hosts if h.strip()}
        token = secrets.token_urlsafe(24) if require_token or not is_loopback(host) else None
        limit = (max_upload if max_upload is not None else 64 * 1024 * 1024) + MULTIPART_SLACK
        return cls(frozenset(names), token, limit)

    def url(self, host: str, port: int) -> str:
        """The address to open in a browser (with the token when one is required)."""
        name = host.strip()
        if name in ("", "0.0.0.0", "::"):
            name = "127.0.0.1"
        if ":" in name and not name.startswith("["):
            name = f"[{name}]"
        return f"http://{name}:{port}/" + (f"?token={self.token}" if self.token else "")

    def middleware(self, app: ASGIApp) -> StudioGuard:
        return StudioGuard(app, self)


class StudioGuard:
    """ASGI middleware that applies a `StudioAccess` to every HTTP and websocket request."""

    def __init__(self, app: ASGIApp, access: StudioAccess | None = None, **options):
        self.app = app
        self.access = access if access is not None else StudioAccess.for_listening(**options)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        problem, status = self._check(scope, headers)
        if problem is not None:
            await _refuse(scope, receive, send, status, problem)
            return
        set_cookie = None
        if self.access.token is not None and _query_token(scope) == self.access.token:
            set_cookie = f"{COOKIE}={self.access.token}; Path=/; HttpOnly; SameSite=Strict".encode()
        if scope["type"] == "http":
            length = headers.get("content-length")
            if length is not None and (not length.isdigit() or int(length) > self.access.max_body):
                await _refuse(scope, receive, send, 413, self._too_large())
                return
            receive, send = self._limited(scope, receive, send, set_cookie)
        await self.app(scope, receive, send)

    def _too_large(self) -> str:
        limit = self.access.max_body - MULTIPART_SLACK
        return f"request refused: the body is larger than the upload limit of {limit:,} bytes"

    def _check(self, scope: Scope, headers: dict[str, str]) -> tuple[str | None, int]:
        access = self.access
        host = _host_name(headers.get("host", ""))
        if host not in access.allowed_hosts:
            return (
                f"request refused: host {host[:60]!r} is not one this studio answers to "
                "(start it with --allow-host NAME)",
                400,
            )
        origin = headers.get("origin")
        has_body = scope["type"] == "http" and scope.get("method") in ("POST", "PUT", "PATCH")
        if origin is not None and (scope["type"] == "websocket" or has_body):
            if not _same_origin(origin, headers.get("host", ""), access.allowed_hosts):
                return f"request refused: origin {origin[:80]!r} is not this studio", 403
        if access.token is not None:
            given = _query_token(scope) or _cookie_token(headers)
            if given is None or not hmac.compare_digest(given, access.token):
                return "request refused: this studio needs the token printed at its start", 403
        return None, 200

    def _limited(self, scope: Scope, receive: Receive, send: Send, set_cookie: bytes | None):
        """(receive, send) that stop a body at the limit (answering 413) and add our headers."""
        limit = self.access.max_body
        state = {"read": 0, "started": False, "refused": False}
        message = self._too_large()

        async def limited_receive() -> Message:
            if state["refused"]:
                return {"type": "http.disconnect"}
            event = await receive()
            if event["type"] == "http.request":
                state["read"] += len(event.get("body", b""))
                if state["read"] > limit:
                    state["refused"] = True
                    if not state["started"]:
                        await _plain(send, 413, message)
                        state["started"] = True
                    return {"type": "http.disconnect"}
            return event

        async def guarded_send(event: Message) -> None:
            if state["refused"]:
                return  # the app's answer to a body it never got in full
            if event["type"] == "http.response.start":
                state["started"] = True
                extra = [(b"x-content-type-options", b"nosniff")]
                if set_cookie is not None:
                    extra.append((b"set-cookie", set_cookie))
                event = {**event, "headers": [*event.get("headers", []), *extra]}
            await send(event)

        return limited_receive, guarded_send


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}


def _host_name(host: str) -> str:
    """The name of a Host header without its port, lower case."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _same_origin(origin: str, host_header: str, allowed: frozenset[str]) -> bool:
    """Whether `Origin` is a page of this studio: http(s), an allowed host, the Host's port."""
    try:
        parts = urlsplit(origin)
        port = parts.port
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or (parts.hostname or "") not in allowed:
        return False
    own = re.search(r":(\d+)$", host_header.strip())
    own_port = int(own.group(1)) if own else (443 if parts.scheme == "https" else 80)
    return (port if port is not None else (443 if parts.scheme == "https" else 80)) == own_port


def _query_token(scope: Scope) -> str | None:
    values = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token")
    return values[0] if values else None


def _cookie_token(headers: dict[str, str]) -> str | None:
    cookie = SimpleCookie()
    try:
        cookie.load(headers.get("cookie", ""))
    except Exception:  # a malformed cookie header carries no token
        return None
    morsel = cookie.get(COOKIE)
    return morsel.value if morsel is not None else None


async def _plain(send: Send, status: int, text: str) -> None:
    body = (text + "\n").encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"text/plain; charset=utf-8"),
                (b"content-length", str(len(body)).encode()),
                (b"x-content-type-options", b"nosniff"),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, text: str) -> None:
    if scope["type"] == "websocket":
        # before accepting: the server answers the handshake with 403
        await send({"type": "websocket.close", "code": 1008, "reason": text[:120]})
        return
    await _plain(send, status, text)
