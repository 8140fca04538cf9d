"""What every request passes before a route sees it: a ceiling on the body's size and a check of the
``Host`` header, both as plain ASGI middleware so that a refused request costs nothing but its headers.

- **Bodies** over :data:`MAX_BODY_BYTES` are refused with 413 before anything is parsed or any token is
  checked: at once when ``Content-Length`` says so, else as soon as the bytes received pass the ceiling
  (a chunked body is never read further).
- **Host**: a browser tricked by DNS rebinding sends the attacker's host name in ``Host``; only the
  names the service is configured with (``SHAKELAB_ALLOWED_HOSTS``, the bind address, ``localhost`` and
  this machine's names) and IP literals (which no rebinding can produce) are served; others get 400.

Refusals have the app's error shape ``{"detail": "…"}`` and never repeat the refused input at length
(:func:`brief`).
"""

from __future__ import annotations

import ipaddress
import json
import socket

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_BODY_BYTES = 1_000_000
"""Largest request body served, bytes (1 MB: the largest request of this API, a sweep's list of Γ_f or
a resume's 10 000 run ids, is far below)."""

BRIEF_CHARS = 60
"""How many characters of a refused value an error message repeats."""


def brief(value, limit: int = BRIEF_CHARS) -> str:
    """``repr(value)``, cut to ``limit`` characters and saying how long it was when cut."""
    text = repr(value)
    if len(text) <= limit:
        return text
    size = f"{len(value)} characters" if isinstance(value, str) else f"{len(text)} characters as text"
    return f"{text[:limit]}… ({size})"


async def _refuse(send: Send, status: int, detail: str, headers: list | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *(headers or [])]})
    await send({"type": "http.response.body", "body": body})


def _too_large(limit: int) -> str:
    return f"the request body is larger than {limit} bytes, this service's limit; it was not read"


class BodyLimit:
    """413 for request bodies over ``limit`` bytes, before the application reads them.

    A body without ``Content-Length`` (chunked) is counted as it arrives: past the limit the 413 is sent,
    the application is told the client went away (``http.disconnect``) and what it sends is dropped."""

    def __init__(self, app: ASGIApp, limit: int = MAX_BODY_BYTES):
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = Headers(scope=scope).get("content-length")
        if declared is not None:
            if not declared.strip().isdigit():
                await _refuse(send, 400, f"Content-Length {brief(declared)} is not a number of bytes")
                return
            if int(declared) > self.limit:
                await _refuse(send, 413, _too_large(self.limit))
                return
        received = 0
        started = refused = False

        async def counted() -> Message:
            nonlocal received, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    refused = True
                    if not started:
                        await _refuse(send, 413, _too_large(self.limit))
                    return {"type": "http.disconnect"}
            return message

        async def watched(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the 413 went out; the application's reply to the "disconnect" is dropped
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        await self.app(scope, counted, watched)


LOCAL_NAMES = ("localhost", "localhost.localdomain")


def allowed_host_names(bind_host: str, configured=()) -> frozenset[str]:
    """The host names (lower case, no port) served: the configured ones, the bind address, localhost and
    this machine's names."""
    names = {n.strip().lower().rstrip(".") for n in configured if n.strip()}
    names.update(LOCAL_NAMES)
    names.add(bind_host.strip().lower())
    try:
        names.update({socket.gethostname().lower(), socket.getfqdn().lower()})
    except OSError:  # no name for this machine: the others still hold
        pass
    names.discard("")
    return frozenset(names)


def _host_name(value: str) -> str:
    """The host part of a ``Host`` header: without its port, IPv6 without brackets, lower case."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:value.find("]")] if "]" in value else value
    if value.count(":") == 1:
        value = value.split(":", 1)[0]
    return value.rstrip(".")


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


class HostCheck:
    """400 for a request whose ``Host`` is not one of ``names`` nor an IP address."""

    def __init__(self, app: ASGIApp, names: frozenset[str]):
        self.app = app
        self.names = names

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        raw = Headers(scope=scope).get("host")
        name = _host_name(raw) if raw else ""
        if name in self.names or _is_ip(name):
            await self.app(scope, receive, send)
            return
        await _refuse(send, 400, f"Host {brief(raw or '')} is not a name of this service; allowed: IP "
                                 f"addresses and {', '.join(sorted(self.names))} (add names with "
                                 "SHAKELAB_ALLOWED_HOSTS)")
