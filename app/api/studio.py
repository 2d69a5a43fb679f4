"""The 3D studio on the API's own origin: sign-in pages, login links and the websocket relay.

- ``GET /studio/``: viser's client page to a browser with a live session cookie, else a
  sign-in form (a token field) and nothing else;
- ``POST /studio/signin``: a coach, viewer or admin token becomes a session cookie (HttpOnly,
  SameSite=Strict, Secure behind https); worker tokens are refused;
- ``GET /studio/login?code=...``: a one-time login link (``studio serve`` and ``studio open``
  print one) sets the same session; ``POST /studio/links`` (Bearer token) makes a link;
- ``GET /studio/signout``: ends the session;
- ``WS /studio``: viser's client connects here (its page URL without the slash); after the
  Origin and the session are checked the bytes are relayed, unchanged, to the viser server on
  a loopback port, which admits only relayed connections (app/viewer/gate.py). Each relay
  re-checks its session every second and closes the tab's connection when it ended.

These routes are not part of the REST API (/api/v1) and not in its OpenAPI document.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import logging
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from fastapi import APIRouter, Depends, Form, Request, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect

from app.api.auth import Principal, require_role
from app.errors import ApiError, Forbidden, ServiceUnavailable
from app.viewer.access import STUDIO_ROLES, StudioAccess
from app.viewer.gate import CLOSE_UNAUTHORIZED, RELAY_HEADER, SESSION_HEADER

log = logging.getLogger("studio")
router = APIRouter(include_in_schema=False)
COOKIE = "studio_session"
PATH = "/studio"
CLOSE_SESSION_ENDED = CLOSE_UNAUTHORIZED


def get_access(request: Request) -> StudioAccess:
    return request.app.state.studio_access


def viser_page() -> bytes:
    """viser's single-file client (index.html), read once."""
    global _PAGE
    if _PAGE is None:
        import viser

        _PAGE = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_bytes()
    return _PAGE


_PAGE: bytes | None = None

_SIGNIN = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Sign in · TaskNPoint Studio</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body {{ font-family: system-ui, sans-serif; background: #f4f5f7; margin: 0; }}
main {{ max-width: 26rem; margin: 12vh auto; background: #fff; padding: 2rem;
        border-radius: 8px; box-shadow: 0 1px 4px rgba(0,0,0,.15); }}
h1 {{ font-size: 1.3rem; margin-top: 0; }} label {{ display: block; margin: 1rem 0 .3rem; }}
input {{ width: 100%; box-sizing: border-box; padding: .5rem; font: inherit; }}
button {{ margin-top: 1rem; padding: .5rem 1.2rem; font: inherit; }}
.error {{ color: #b00020; }} .note {{ color: #555; font-size: .9rem; }}
</style></head>
<body><main>
<h1>TaskNPoint Studio</h1>
{message}
<form method="post" action="/studio/signin">
<label for="token">Token</label>
<input id="token" name="token" type="password" autocomplete="off" autofocus required>
<button type="submit">Sign in</button>
</form>
<p class="note">Sign in with a coach, viewer (read-only) or admin token
(<code>studio token create --role coach</code>), or open the one-time link that
<code>studio open</code> prints.</p>
</main></body></html>
"""


def signin_page(message: str = "", status: int = 200) -> HTMLResponse:
    body = f'<p class="error" role="alert">{html.escape(message)}</p>' if message else ""
    return HTMLResponse(_SIGNIN.format(message=body), status_code=status,
                        headers={"Cache-Control": "no-store"})


def _secure(request: Request) -> bool:
    return request.url.scheme == "https"


def with_session(response: Response, request: Request, sid: str) -> Response:
    response.set_cookie(COOKIE, sid, httponly=True, samesite="strict", path=PATH,
                        secure=_secure(request))
    return response


def same_origin(origin: str | None, host: str | None) -> bool:
    """Whether an Origin header names the host the request was sent to (the page's origin)."""
    if not origin or not host or origin == "null":
        return False
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()


def _refuse_cross_site(request: Request) -> None:
    origin = request.headers.get("origin")
    if origin is not None and not same_origin(origin, request.headers.get("host")):
        raise Forbidden(f"requests from {origin} are refused: the studio signs in only "
                        "from its own page")


@router.get("/studio", response_model=None)
async def studio_no_slash() -> RedirectResponse:
    return RedirectResponse("/studio/", status_code=307)


@router.get("/studio/", response_model=None)
async def studio_page(request: Request) -> Response:
    access = get_access(request)
    principal = await run_in_threadpool(access.session, request.cookies.get(COOKIE))
    if principal is None:
        return signin_page()
    if access.viewer_port is None:
        return signin_page("the 3D studio is not running on this server "
                           "(started with --no-viewer, or still starting)", status=503)
    return HTMLResponse(viser_page(), headers={"Cache-Control": "no-store"})


@router.post("/studio/signin", response_model=None)
async def studio_signin(request: Request, token: str = Form("")) -> Response:
    _refuse_cross_site(request)
    access = get_access(request)
    try:
        sid, _principal = await run_in_threadpool(access.sign_in, token)
    except ApiError as exc:
        return signin_page(exc.detail, status=exc.status)
    return with_session(RedirectResponse("/studio/", status_code=303), request, sid)


_ENTER = """<!doctype html><html><head><meta charset="utf-8">
<meta http-equiv="refresh" content="0;url=/studio/"><title>TaskNPoint Studio</title></head>
<body><p>Signed in. <a href="/studio/">Open the studio</a>.</p></body></html>"""


@router.get("/studio/login", response_model=None)
async def studio_login(request: Request, code: str = "") -> Response:
    access = get_access(request)
    try:
        sid, _principal = await run_in_threadpool(access.redeem, code)
    except ApiError as exc:
        return signin_page(exc.detail, status=exc.status)
    # a page that moves on itself: a SameSite=Strict cookie set by a navigation that began
    # elsewhere (a terminal, a chat) is sent on the next same-site navigation
    return with_session(HTMLResponse(_ENTER, headers={"Cache-Control": "no-store"}), request,
                        sid)


@router.post("/studio/links", status_code=201)
async def studio_link(request: Request,
                      who: Principal = Depends(require_role(*STUDIO_ROLES))) -> dict[str, Any]:
    """A one-time login link for the caller's token (what ``studio open`` prints)."""
    code = get_access(request).issue_code(who)
    base = str(request.base_url).rstrip("/")
    from app.viewer.access import CODE_TTL_S

    return {"url": f"{base}/studio/login?code={code}", "expires_in_s": CODE_TTL_S,
            "role": who.role}


@router.get("/studio/signout", response_model=None)
async def studio_signout(request: Request) -> Response:
    get_access(request).sign_out(request.cookies.get(COOKIE))
    response = signin_page("Signed out.")
    response.delete_cookie(COOKIE, path=PATH, httponly=True, samesite="strict",
                           secure=_secure(request))
    return response


# --- the websocket relay -----------------------------------------------------------------------


async def _deny(websocket: WebSocket, exc: ApiError) -> None:
    """Refuse the upgrade with an HTTP answer (problem+json) naming why; nothing is accepted."""
    from app.main import problem

    log.info("studio websocket refused: %s", exc.detail)
    try:
        await websocket.send_denial_response(problem(exc.status, exc.title, exc.detail))
    except RuntimeError:  # a server without the denial extension: a plain 403
        await websocket.close(code=1008, reason=exc.detail[:120])


@router.websocket("/studio")
async def studio_socket(websocket: WebSocket) -> None:
    access: StudioAccess = websocket.app.state.studio_access
    origin = websocket.headers.get("origin")
    if not same_origin(origin, websocket.headers.get("host")):
        await _deny(websocket, Forbidden(
            f"websocket from origin {origin or '(none)'} refused: only the studio's own page "
            "may connect"))
        return
    sid = websocket.cookies.get(COOKIE)
    principal = await run_in_threadpool(access.session, sid)
    if principal is None:
        from app.errors import Unauthorized

        await _deny(websocket, Unauthorized("no live studio session: sign in at /studio/"))
        return
    if access.viewer_port is None:
        await _deny(websocket, ServiceUnavailable("the 3D studio is not running"))
        return
    await relay(websocket, access, sid or "")


async def relay(websocket: WebSocket, access: StudioAccess, sid: str) -> None:
    """Forward frames both ways, unchanged, until either side closes or the session ends."""
    import websockets
    from websockets.asyncio.client import connect

    try:
        upstream = await connect(
            f"ws://127.0.0.1:{access.viewer_port}/",
            subprotocols=websocket.scope.get("subprotocols") or None,
            additional_headers={RELAY_HEADER: access.relay_secret, SESSION_HEADER: sid},
            compression=None, max_size=None, open_timeout=10, ping_interval=None)
    except (OSError, websockets.exceptions.WebSocketException, TimeoutError) as exc:
        log.warning("studio relay: the viser server did not answer: %s", exc)
        await _deny(websocket, ServiceUnavailable("the 3D studio did not answer; retry"))
        return
    await websocket.accept(subprotocol=upstream.subprotocol)

    async def down() -> None:  # viser -> browser
        async for message in upstream:
            if isinstance(message, bytes):
                await websocket.send_bytes(message)
            else:
                await websocket.send_text(message)

    async def up() -> None:  # browser -> viser
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                await upstream.send(message["bytes"])
            elif message.get("text") is not None:
                await upstream.send(message["text"])

    async def watch() -> None:  # the session (and its token) still live?
        from app.viewer.access import RECHECK_S

        while True:
            await asyncio.sleep(RECHECK_S)
            if await run_in_threadpool(access.session, sid) is None:
                return

    tasks = {asyncio.create_task(down()), asyncio.create_task(up())}
    watcher = asyncio.create_task(watch())
    tasks.add(watcher)
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, Exception):
                await t
        ended = watcher.done() and not watcher.cancelled() and watcher.exception() is None
        with contextlib.suppress(Exception):
            await upstream.close()
        with contextlib.suppress(Exception):
            if ended:
                await websocket.close(code=CLOSE_SESSION_ENDED,
                                      reason="the studio session ended (signed out or revoked)")
            else:
                await websocket.close()

