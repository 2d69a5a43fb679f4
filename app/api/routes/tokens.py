"""Admin-only token management: create (secret shown once), list, revoke."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from app.api.auth import AdminDep, forget_tokens
from app.api.deps import SessionDep
from app.api.schemas import AUTHED, WITH_BODY, IdPath, TokenCreate, TokenOut, problems
from app.services import tokens

router = APIRouter(tags=["tokens"], responses=problems(*AUTHED))


@router.post("/tokens", status_code=201, response_model=TokenOut,
             responses=problems(*WITH_BODY))
def create_token(body: TokenCreate, session: SessionDep, _: AdminDep) -> dict[str, Any]:
    row, secret = tokens.create_token(session, body.role, body.name)
    return {**tokens.token_to_dict(row), "token": secret}


@router.get("/tokens", response_model=list[TokenOut])
def list_tokens(session: SessionDep, _: AdminDep) -> list[dict[str, Any]]:
    return [tokens.token_to_dict(r) for r in tokens.list_tokens(session)]


@router.delete("/tokens/{token_id}", response_model=TokenOut, responses=problems(404))
def revoke_token(token_id: IdPath, session: SessionDep, _: AdminDep) -> dict[str, Any]:
    row = tokens.revoke(session, token_id)
    session.commit()
    forget_tokens()
    return tokens.token_to_dict(row)
