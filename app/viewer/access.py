"""Who may open the studio: sign-in with a token, session cookies and one-time login links.

One ``StudioAccess`` per server process, shared by the API's studio routes (sign-in pages and
the websocket relay, app/api/studio.py) and the viser side (app/viewer/gate.py). Sessions and
login codes live in memory: a restart signs everyone out, which is the safe direction. Only
hashes of session ids and codes are kept, so a memory dump does not hand out sessions.

A session is only as good as its token: every check looks the token up again (cached for
``RECHECK_S``), so revoking a token ends its sessions within seconds.
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from dataclasses import dataclass
from typing import Any

from app.api.auth import Principal, principal_of
from app.errors import Forbidden, Unauthorized

STUDIO_ROLES = ("admin", "coach", "viewer")
SESSION_TTL_S = 12 * 3600.0
CODE_TTL_S = 600.0
RECHECK_S = 1.0
MAX_SESSIONS = 10_000


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8", "surrogatepass")).hexdigest()


@dataclass
class _Entry:
    principal: Principal
    expires: float


class StudioAccess:
    """Sessions, login codes and the relay secret of one server process."""

    def __init__(self, db: Any) -> None:
        self.db = db
        # proves to the viser server that a connection came through the relay (loopback only)
        self.relay_secret = secrets.token_urlsafe(32)
        self.viewer_port: int | None = None  # set once the viser server listens
        self._lock = threading.Lock()
        self._sessions: dict[str, _Entry] = {}
        self._codes: dict[str, _Entry] = {}
        self._live: dict[int, tuple[float, bool]] = {}  # token id -> (checked at, live)

    # --- tokens ------------------------------------------------------------------------------

    def principal_for_token(self, secret: str) -> Principal:
        """The studio identity of a token; 401 unknown/revoked, 403 a worker token."""
        secret = (secret or "").strip()
        if not secret:
            raise Unauthorized("enter a studio token (coach, viewer or admin)")
        if len(secret) > 200:
            raise Unauthorized("invalid or revoked token")
        with self.db.session(immediate=False) as s:
            principal = principal_of(s, secret)
        if principal is None:
            raise Unauthorized("invalid or revoked token")
        if principal.role not in STUDIO_ROLES:
            raise Forbidden(f"a {principal.role} token cannot sign in to the studio; "
                            "use a coach, viewer or admin token")
        return principal

    def token_live(self, token_id: int) -> bool:
        """Whether the token is still unrevoked (re-read at most every RECHECK_S)."""
        now = time.monotonic()
        with self._lock:
            hit = self._live.get(token_id)
        if hit is not None and now - hit[0] < RECHECK_S:
            return hit[1]
        from storage.models import ApiToken

        with self.db.session(immediate=False) as s:
            row = s.get(ApiToken, token_id)
            live = row is not None and row.revoked_at is None
        with self._lock:
            self._live[token_id] = (now, live)
        return live

    # --- sessions ----------------------------------------------------------------------------

    def start_session(self, principal: Principal) -> str:
        """A new session id (the cookie's value) for ``principal``."""
        sid = secrets.token_urlsafe(32)
        now = time.monotonic()
        with self._lock:
            if len(self._sessions) >= MAX_SESSIONS:
                self._sessions = {k: e for k, e in self._sessions.items() if e.expires > now}
            if len(self._sessions) >= MAX_SESSIONS:  # a flood of sign-ins: drop the oldest
                oldest = min(self._sessions, key=lambda k: self._sessions[k].expires)
                self._sessions.pop(oldest)
            self._sessions[_digest(sid)] = _Entry(principal, now + SESSION_TTL_S)
        return sid

    def sign_in(self, secret: str) -> tuple[str, Principal]:
        principal = self.principal_for_token(secret)
        return self.start_session(principal), principal

    def session(self, sid: str | None) -> Principal | None:
        """The principal of a live session, or None (unknown, expired, signed out, revoked)."""
        if not sid or len(sid) > 200:
            return None
        key = _digest(sid)
        with self._lock:
            entry = self._sessions.get(key)
        if entry is None:
            return None
        if entry.expires <= time.monotonic() or not self.token_live(entry.principal.token_id):
            with self._lock:
                self._sessions.pop(key, None)
            return None
        return entry.principal

    def sign_out(self, sid: str | None) -> None:
        if sid:
            with self._lock:
                self._sessions.pop(_digest(sid), None)

    # --- one-time login codes ----------------------------------------------------------------

    def issue_code(self, principal: Principal) -> str:
        """A code for ``/studio/login?code=...``: valid CODE_TTL_S seconds, usable once."""
        if principal.role not in STUDIO_ROLES:
            raise Forbidden(f"a {principal.role} token cannot sign in to the studio")
        code = secrets.token_urlsafe(24)
        now = time.monotonic()
        with self._lock:
            self._codes = {k: e for k, e in self._codes.items() if e.expires > now}
            if len(self._codes) >= MAX_SESSIONS:
                raise Forbidden("too many unused login links; wait until they expire")
            self._codes[_digest(code)] = _Entry(principal, now + CODE_TTL_S)
        return code

    def redeem(self, code: str | None) -> tuple[str, Principal]:
        """Trade a login code for a session; the code is gone afterwards, used or not."""
        if not code or len(code) > 200:
            raise Unauthorized("this login link is not valid")
        with self._lock:
            entry = self._codes.pop(_digest(code), None)
        if entry is None or entry.expires <= time.monotonic():
            raise Unauthorized("this login link was already used or has expired; "
                               "run `studio open` for a new one")
        if not self.token_live(entry.principal.token_id):
            raise Unauthorized("the token of this login link was revoked")
        return self.start_session(entry.principal), entry.principal
