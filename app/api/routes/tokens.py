"""Admin-only token management: create (secret shown once), list, revoke."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from sqlalchemy.orm import Session

from app.api.auth import Principal, forget_tokens, require_admin
from app.api.deps import get_session
from app.api.schemas import IdPath, TokenCreate, TokenOut
from app.services import tokens

router = APIRouter(tags=["tokens"])


@router.post("/tokens", status_code=201, response_model=TokenOut)
def create_token(body: TokenCreate, session: Session = Depends(get_session),
                 _: Principal = Depends(require_admin)) -> dict[str, Any]:
    row, secret = tokens.create_token(session, body.role, body.name)
    return {**tokens.token_to_dict(row), "token": secret}


@router.get("/tokens", response_model=list[TokenOut])
def list_tokens(session: Session = Depends(get_session),
                _: Principal = Depends(require_admin)) -> list[dict[str, Any]]:
    return [tokens.token_to_dict(r) for r in tokens.list_tokens(session)]


@router.delete("/tokens/{token_id}", response_model=TokenOut)
def revoke_token(token_id: IdPath, session: Session = Depends(get_session),
                 _: Principal = Depends(require_admin)) -> dict[str, Any]:
    row = tokens.revoke(session, token_id)
    session.commit()
    forget_tokens()
    return tokens.token_to_dict(row)
