"""Bearer-token auth with roles: admin > coach; worker is separate.

The contract: docs/architecture.md, "REST API".

- admin: everything, including the worker protocol;
- coach: everything but the worker protocol;
- viewer: the read-only GETs (browse, scrub, replay in the studio), nothing that writes;
- worker: the worker protocol plus the read-only GETs a job needs.
No token, an unknown token or a revoked token is 401; a valid token with the wrong role 403.

Token lookups are cached per process for ``CACHE_TTL_S`` (revoking through this server clears
the cache at once; a revocation made elsewhere, e.g. `studio token revoke` or another server,
takes effect within that time). The checks are async so that an authenticated request costs
no extra thread hops.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.api.deps import get_state
from app.errors import Forbidden, Unauthorized
from app.services import tokens

_bearer = HTTPBearer(auto_error=False, description="a studio API token")


@dataclass(frozen=True)
class Principal:
    token_id: int
    role: str
    name: str

    @property
    def is_admin(self) -> bool:
        return self.role == "admin"


CACHE_TTL_S = 2.0
_cache: dict[str, tuple[float, Principal | None]] = {}


def principal_of(session: Session, secret: str) -> Principal | None:
    """The identity of an unrevoked token, or None (the REST and the studio sign-in check)."""
    row = tokens.lookup(session, secret)
    return Principal(row.id, row.role, row.name) if row is not None else None


def forget_tokens() -> None:
    """Drop cached lookups (after a revocation)."""
    _cache.clear()


async def authenticate(request: Request,
                       creds: HTTPAuthorizationCredentials | None = Depends(_bearer)
                       ) -> Principal:
    if creds is None or creds.scheme.lower() != "bearer" or not creds.credentials:
        raise Unauthorized("missing bearer token (Authorization: Bearer <token>)")
    secret = creds.credentials
    if len(secret) > 200:
        raise Unauthorized("invalid token")
    key = tokens.hash_token(secret)
    now = time.monotonic()
    hit = _cache.get(key)
    if hit is not None and hit[0] > now:
        principal = hit[1]
    else:
        def lookup() -> Principal | None:
            with get_state(request).db.session(immediate=False) as session:
                return principal_of(session, secret)

        principal = await run_in_threadpool(lookup)
        if len(_cache) > 10_000:
            _cache.clear()
        _cache[key] = (now + CACHE_TTL_S, principal)
    if principal is None:
        raise Unauthorized("invalid or revoked token")
    return principal


def require_role(*roles: str) -> Callable[..., Principal]:
    """A dependency admitting admin and any of ``roles`` ("coach", "viewer", "worker")."""
    allowed = {"admin", *roles}

    async def dependency(principal: Principal = Depends(authenticate)) -> Principal:
        if principal.role not in allowed:
            need = " or ".join(sorted(allowed - {"admin"})) or "admin"
            raise Forbidden(f"this needs a {need} token; yours is a {principal.role} token")
        return principal

    return dependency


require_admin = require_role()
require_coach = require_role("coach")
require_worker = require_role("worker")
require_reader = require_role("coach", "viewer", "worker")

# dependency aliases: ``def route(who: CoachDep)``
AdminDep = Annotated[Principal, Depends(require_admin)]
CoachDep = Annotated[Principal, Depends(require_coach)]
WorkerDep = Annotated[Principal, Depends(require_worker)]
ReaderDep = Annotated[Principal, Depends(require_reader)]
