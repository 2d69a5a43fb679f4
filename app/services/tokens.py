"""API tokens: created once (the secret is shown once), stored as sha256, revocable."""

from __future__ import annotations

import hashlib
import secrets
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import TokenOut
from app.errors import NotFound, Unprocessable
from storage.models import ApiToken, utcnow

ROLES = ("admin", "coach", "viewer", "worker")
TOKEN_PREFIX = "stu_"


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()


def create_token(session: Session, role: str, name: str | None = None) -> tuple[ApiToken, str]:
    """A new token row and the secret (returned only here)."""
    if role not in ROLES:
        raise Unprocessable(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = ApiToken(name=name or f"{role} token", role=role, token_hash=hash_token(secret),
                   prefix=secret[:10])
    session.add(row)
    session.flush()
    return row, secret


def lookup(session: Session, secret: str) -> ApiToken | None:
    """The live (unrevoked) token with this secret, or None."""
    row = session.execute(select(ApiToken).where(ApiToken.token_hash == hash_token(secret))
                          ).scalar_one_or_none()
    if row is None or row.revoked_at is not None:
        return None
    return row


def revoke(session: Session, token_id: int) -> ApiToken:
    row = session.get(ApiToken, token_id)
    if row is None:
        raise NotFound(f"token {token_id} not found")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
    session.flush()
    return row


def list_tokens(session: Session) -> list[ApiToken]:
    return list(session.execute(select(ApiToken).order_by(ApiToken.id)).scalars())


def token_to_dict(row: ApiToken) -> dict[str, Any]:
    return TokenOut.model_validate(row).model_dump(exclude={"token"})
