"""The one HTTP client of the REST API, shared by the CLI commands and the worker.

It holds what every caller needs: the base URL (``<server>/api/v1``), the bearer token, the
TLS verify setting, problem+json errors turned into ``ServerError`` (or a CLI exit message)
and retries of transient failures. It imports nothing of the server, so a worker that only
talks HTTP can use it on a machine without the database.

TLS: ``STUDIO_TLS_VERIFY`` is unset (verify https against the system CAs), ``0``/``false``
(no verification: a self-signed test proxy only) or the path of a CA bundle.
"""

from __future__ import annotations

import argparse
import os
import ssl
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

API_PREFIX = "/api/v1"
TOKEN_ENV = "STUDIO_TOKEN"
SERVER_ENV = "STUDIO_SERVER"
TLS_VERIFY_ENV = "STUDIO_TLS_VERIFY"
DEFAULT_SERVER = "http://127.0.0.1:8000"
RETRY_STATUS = (502, 503, 504)
RETRY_FOR_S = 60.0


class ServerError(Exception):
    """The server answered with an error; the message carries its problem detail."""

    def __init__(self, status: int, detail: str, problem: dict[str, Any] | None = None
                 ) -> None:
        super().__init__(f"server answered {status}: {detail}")
        self.status = status
        self.detail = detail
        self.problem = problem or {}


def problem_of(resp: httpx.Response) -> tuple[str, dict[str, Any]]:
    """The detail and body of an error answer (problem+json, or whatever text came)."""
    try:
        body = resp.json()
    except ValueError:
        return resp.text[:500], {}
    if isinstance(body, dict):
        return str(body.get("detail", resp.text[:500])), body
    return resp.text[:500], {}


def raise_for_problem(resp: httpx.Response) -> None:
    """``ServerError`` naming the server's detail for a 4xx/5xx answer."""
    if resp.status_code < 400:
        return
    detail, body = problem_of(resp)
    raise ServerError(resp.status_code, detail, body)


def exit_for_problem(resp: httpx.Response) -> None:
    """For CLI commands: exit with the server's detail for a 4xx/5xx answer."""
    if resp.status_code >= 400:
        detail, _ = problem_of(resp)
        raise SystemExit(f"server refused ({resp.status_code}): {detail}")


def download(client: httpx.Client, path: str, dest: Path,
             on_problem: Callable[[httpx.Response], None] = raise_for_problem) -> int:
    """Stream GET ``path`` into ``dest`` through a ``.part`` file, so that a broken transfer
    leaves no file under the final name; returns the bytes written. ``on_problem`` answers a
    4xx/5xx (``raise_for_problem`` for the worker, ``exit_for_problem`` for the CLI)."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + ".part")
    size = 0
    with client.stream("GET", path.lstrip("/")) as resp:
        if resp.status_code >= 400:
            resp.read()
            on_problem(resp)
        with open(tmp, "wb") as f:
            for chunk in resp.iter_bytes(1024 * 1024):
                f.write(chunk)
                size += len(chunk)
    tmp.replace(dest)
    return size


def add_connection_args(parser: argparse.ArgumentParser, token_help: str | None = None
                        ) -> None:
    """``--server`` and ``--token``, as every command that talks to a server takes them."""
    parser.add_argument("--server", default=os.environ.get(SERVER_ENV, DEFAULT_SERVER),
                        help=f"server base URL (default ${SERVER_ENV} or {DEFAULT_SERVER})")
    parser.add_argument("--token", default=None, help=token_help or (
        f"API token (default ${TOKEN_ENV} or the admin token in the data dir)"))


def with_retries(send: Callable[[], httpx.Response], retry_for_s: float = RETRY_FOR_S
                 ) -> httpx.Response:
    """Call ``send()`` until it answers something other than a transient failure
    (connection error, 502/503/504) or ``retry_for_s`` passed."""
    deadline = time.monotonic() + retry_for_s
    delay = 0.2
    while True:
        try:
            resp = send()
            if resp.status_code not in RETRY_STATUS or time.monotonic() > deadline:
                return resp
        except httpx.TransportError:
            if time.monotonic() > deadline:
                raise
        time.sleep(delay)
        delay = min(delay * 2, 5.0)


def tls_verify(server: str) -> bool | ssl.SSLContext:
    """The ``verify`` argument for ``server`` (see the module docstring)."""
    if server.startswith("http://"):
        return False  # plain http needs no TLS context (building one loads the CA bundle)
    value = os.environ.get(TLS_VERIFY_ENV, "").strip()
    if value.lower() in ("0", "false", "no"):
        return False
    if not value or value.lower() in ("1", "true", "yes"):
        return True
    try:
        if Path(value).is_dir():
            return ssl.create_default_context(capath=value)
        return ssl.create_default_context(cafile=value)
    except (OSError, ssl.SSLError) as exc:
        raise SystemExit(f"{TLS_VERIFY_ENV}={value}: cannot load CA certificates ({exc})"
                         ) from exc


def api_client(server: str, token: str | None, timeout: float = 60.0) -> httpx.Client:
    """An httpx client on ``<server>/api/v1`` with the bearer token."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=server.rstrip("/") + API_PREFIX, headers=headers,
                        timeout=httpx.Timeout(timeout, connect=10.0), verify=tls_verify(server))


def find_token(explicit: str | None = None) -> str | None:
    """The token a CLI command uses: ``--token``, ``$STUDIO_TOKEN``, or the admin token in the
    local data dir (a command run next to `studio serve`)."""
    token = explicit or os.environ.get(TOKEN_ENV)
    if token:
        return token
    path = admin_token_path()
    return path.read_text().strip() if path.is_file() else None


def admin_token_path() -> Path:
    from app.settings import get_settings

    return get_settings().data_dir / "admin-token"


def cli_client(server: str, token: str | None, timeout: float = 30.0) -> httpx.Client:
    """The client of a CLI command; exits with a clear message when there is no token."""
    secret = find_token(token)
    if not secret:
        raise SystemExit(f"no token: pass --token, set ${TOKEN_ENV}, or run next to `studio "
                         f"serve` (reads {admin_token_path()})")
    return api_client(server, secret, timeout)
