"""The viser server admits only connections that came through the API's studio relay.

The relay (app/api/studio.py) checked the browser's session and Origin; on its loopback
connection to viser it sends the process's relay secret and the session id as upgrade
headers. Here, before viser sends a connection anything (not even the broadcast scene), the
headers are checked and the connection is closed when they do not name a live session.

viser has no public hook for this: the functions below touch its private websocket server
(``_websock_server``, ``_client_connect_cb``, ``_live_connections``), a client's private
connection (``_websock_connection``) and a GUI handle's uuid (``_impl.uuid``). Each access is
in one function that raises
``RuntimeError`` naming the viser version when the attribute is gone, so that an upgrade of
viser fails loudly (tests/test_studio_signin.py) instead of opening the studio to anyone.
"""

from __future__ import annotations

import hmac
import logging
import threading
from typing import Any

import viser

from app.api.auth import Principal
from app.viewer.access import StudioAccess

log = logging.getLogger(__name__)

RELAY_HEADER = "X-Studio-Relay"
SESSION_HEADER = "X-Studio-Session"
CLOSE_UNAUTHORIZED = 4401  # websocket close code: sign in through /studio/


def _private(obj: Any, name: str) -> Any:
    try:
        return getattr(obj, name)
    except AttributeError:
        raise RuntimeError(f"viser {viser.__version__} has no {type(obj).__name__}.{name}: "
                           "the studio's sign-in gate needs updating for this viser") from None


def websock_server(server: viser.ViserServer) -> Any:
    return _private(server, "_websock_server")


def client_connection(client: viser.ClientHandle) -> Any:
    """The client's websocket interface (register_handler / queue_message)."""
    return _private(client, "_websock_connection")


def handle_uuid(handle: Any) -> str:
    """The uuid a GUI handle's messages carry (e.g. an upload's source component)."""
    return str(_private(_private(handle, "_impl"), "uuid"))


def upgrade_headers(ws_server: Any, client_id: int) -> Any:
    """The HTTP headers of the websocket upgrade request of a connected client."""
    conn = _private(ws_server, "_live_connections").get(client_id)
    if conn is None:
        return {}
    return conn.request.headers


def no_share_tunnels(ws_server: Any) -> None:
    """Any tab could ask viser for a public share tunnel (share.viser.studio) to this server;
    the studio is exposed through the API's origin only, so those requests are not handled
    (and the share button is hidden, app/viewer/app.py)."""
    from viser import _messages

    for cls in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        ws_server.unregister_handler(cls)


class Gate:
    """Checks each new viser connection; remembers the principal and session of each tab."""

    def __init__(self, server: viser.ViserServer, access: StudioAccess) -> None:
        self.access = access
        self._ws = websock_server(server)
        self._lock = threading.Lock()
        self._tabs: dict[int, tuple[str, Principal]] = {}
        callbacks = _private(self._ws, "_client_connect_cb")
        # first of all connect callbacks: before viser's own, before anything is sent
        callbacks.insert(0, self._on_connect)
        self._ws.on_client_disconnect(self._on_disconnect)
        no_share_tunnels(self._ws)
        # viser listens from its constructor on: whatever connected before the gate, goes
        self._ws.disconnect_all_clients()

    def admit(self, headers: Any) -> tuple[str, Principal] | None:
        secret = headers.get(RELAY_HEADER) or ""
        sid = headers.get(SESSION_HEADER) or ""
        if not hmac.compare_digest(secret.encode(), self.access.relay_secret.encode()):
            return None
        principal = self.access.session(sid)
        return None if principal is None else (sid, principal)

    async def _on_connect(self, conn: Any) -> None:
        import asyncio

        try:
            headers = upgrade_headers(self._ws, conn.client_id)
            admitted = await asyncio.to_thread(self.admit, headers)
        except Exception:  # e.g. the database busy: refuse (the tab reconnects), never raise
            log.exception("studio: checking a viser connection failed")
            admitted = None
        if admitted is None:
            log.warning("studio: refused a viser connection that did not come through the "
                        "signed-in relay")
            live = _private(self._ws, "_live_connections").get(conn.client_id)
            if live is not None:
                await live.close(CLOSE_UNAUTHORIZED, "sign in through /studio/")
            return
        with self._lock:
            self._tabs[conn.client_id] = admitted

    async def _on_disconnect(self, conn: Any) -> None:
        with self._lock:
            self._tabs.pop(conn.client_id, None)

    def tab(self, client_id: int) -> tuple[str, Principal] | None:
        """(session id, principal) of an admitted tab, or None."""
        with self._lock:
            return self._tabs.get(client_id)
