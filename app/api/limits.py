"""Request limits: a size limit for JSON bodies and a per-token request rate.

FastAPI reads a JSON body whole into memory before validating it; without a limit one huge
request could exhaust the server's memory. Multipart uploads have their own streaming limit
(STUDIO_MAX_UPLOAD_MB, app/api/upload.py) and pass through untouched.

The request rate (STUDIO_RATE_LIMIT_PER_MIN) is counted per token in this process, with the
``limits`` library's sliding-window counter; past it a request is answered 429 with a
Retry-After header before it reaches a route. The worker protocol (/worker/...) and /health
are not counted: their pace is set by the protocol itself (long-polled claims, heartbeats
every lease/3), and a worker refused there would lose its jobs' leases.
"""

from __future__ import annotations

import hashlib
import json
import math
import time

from limits import RateLimitItemPerMinute
from limits.storage import MemoryStorage
from limits.strategies import SlidingWindowCounterRateLimiter
from starlette.types import ASGIApp, Message, Receive, Scope, Send

JSON_BODY_LIMIT = 16 * 1024 * 1024


class _TooLarge(BaseException):  # not Exception: FastAPI would turn it into a 400
    pass


class BodySizeLimit:
    """Pure ASGI middleware: 413 problem+json when a non-multipart body passes the limit."""

    def __init__(self, app: ASGIApp, limit: int = JSON_BODY_LIMIT) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        ctype = headers.get(b"content-type", b"").lower()
        if ctype.startswith(b"multipart/form-data"):
            await self.app(scope, receive, send)
            return
        declared = headers.get(b"content-length", b"")
        if declared.isdigit() and int(declared) > self.limit:
            await self._refuse(send)
            return
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _TooLarge:
            if not started:
                await self._refuse(send)

    async def _refuse(self, send: Send) -> None:
        body = json.dumps({"type": "about:blank", "title": "Payload Too Large", "status": 413,
                           "detail": f"request body exceeds {self.limit} bytes"}).encode()
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", b"application/problem+json"),
            (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


RATE_EXEMPT = ("/api/v1/worker/", "/api/v1/health")


def _problem_start(status: int, body: bytes, extra: list[tuple[bytes, bytes]]) -> Message:
    return {"type": "http.response.start", "status": status, "headers": [
        (b"content-type", b"application/problem+json"),
        (b"content-length", str(len(body)).encode()), *extra]}


class RateLimit:
    """Pure ASGI middleware: at most ``per_minute`` requests a minute per bearer token (per
    client address for requests without one); 429 problem+json with Retry-After past it."""

    def __init__(self, app: ASGIApp, per_minute: int) -> None:
        self.app = app
        self.item = RateLimitItemPerMinute(per_minute)
        self.limiter = SlidingWindowCounterRateLimiter(MemoryStorage())

    @staticmethod
    def key(scope: Scope) -> str:
        auth = dict(scope.get("headers") or []).get(b"authorization", b"")
        scheme, _, secret = auth.partition(b" ")
        if scheme.lower() == b"bearer" and secret.strip():
            return "token:" + hashlib.sha256(secret.strip()).hexdigest()
        client = scope.get("client")
        return "addr:" + (str(client[0]) if client else "unknown")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path", "").startswith(RATE_EXEMPT):
            await self.app(scope, receive, send)
            return
        key = self.key(scope)
        if self.limiter.hit(self.item, key):
            await self.app(scope, receive, send)
            return
        reset = self.limiter.get_window_stats(self.item, key).reset_time
        retry = max(1, math.ceil(reset - time.time()))
        body = json.dumps({
            "type": "about:blank", "title": "Too Many Requests", "status": 429,
            "detail": f"request rate limit reached: {self.item.amount} requests a minute per "
                      f"token (STUDIO_RATE_LIMIT_PER_MIN); retry in {retry} s",
            "limit": "rate_limit_per_min", "retry_after_s": retry}).encode()
        await send(_problem_start(429, body, [(b"retry-after", str(retry).encode())]))
        await send({"type": "http.response.body", "body": body})
