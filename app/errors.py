"""Domain errors the service layer raises; the API turns them into problem+json responses."""

from __future__ import annotations

from typing import Any


class ApiError(Exception):
    """An error with an HTTP status and a human-readable detail."""

    status: int = 400
    title: str = "Bad Request"

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra


class BadRequest(ApiError):
    status, title = 400, "Bad Request"


class Unauthorized(ApiError):
    status, title = 401, "Unauthorized"


class Forbidden(ApiError):
    status, title = 403, "Forbidden"


class NotFound(ApiError):
    status, title = 404, "Not Found"


class Conflict(ApiError):
    status, title = 409, "Conflict"


class PayloadTooLarge(ApiError):
    status, title = 413, "Payload Too Large"


class Unprocessable(ApiError):
    status, title = 422, "Unprocessable Entity"


class ServiceUnavailable(ApiError):
    status, title = 503, "Service Unavailable"


class TooManyRequests(ApiError):
    """A per-token limit was reached; ``retry_after_s`` becomes the Retry-After header."""

    status, title = 429, "Too Many Requests"

    def __init__(self, detail: str, retry_after_s: int, limit: str) -> None:
        super().__init__(detail, limit=limit, retry_after_s=retry_after_s)
        self.headers = {"Retry-After": str(retry_after_s)}
