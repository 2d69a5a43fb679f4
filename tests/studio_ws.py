"""A plain websocket client of the studio, speaking viser's wire protocol without a browser.

It connects as a browser tab does (the page's Origin, the session cookie, viser's subprotocol)
or however a test wants to misbehave, decodes what the server sends (zstd-compressed msgpack
windows of viser messages) and sends GUI events a browser would send, including clicks on
controls the page shows disabled: what the server does with them is the test.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from typing import Any

import msgspec
import viser
import zstandard
from viser import _messages as M
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

SUBPROTOCOL = f"viser-v{viser.__version__}"


def decode(raw: bytes) -> list[dict[str, Any]]:
    """The messages of one server frame (viser's hybrid zstd + msgpack window)."""
    n = int.from_bytes(raw[:8], "little")
    c = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + c], max_output_size=n)
    return list(msgspec.msgpack.decode(inner)["messages"])


def refusal(url: str, cookie: str | None = None, origin: str | None = None
            ) -> tuple[int, bytes]:
    """(HTTP status, body) of a refused websocket upgrade; fails if it was accepted."""
    headers = {"Cookie": f"studio_session={cookie}"} if cookie else {}
    try:
        with connect(url, origin=origin, additional_headers=headers,  # type: ignore[arg-type]
                     subprotocols=[SUBPROTOCOL], open_timeout=20):
            pass
    except InvalidStatus as exc:
        return exc.response.status_code, bytes(exc.response.body or b"")
    raise AssertionError(f"the websocket upgrade to {url} was accepted")


@dataclass
class Closed:
    """How the server closed the connection (None: no close frame)."""

    code: int | None
    reason: str


class RawTab:
    """One websocket connection to the studio; received messages are collected in a thread."""

    def __init__(self, url: str, cookie: str | None, origin: str | None,
                 headers: dict[str, str] | None = None) -> None:
        headers = {**({"Cookie": f"studio_session={cookie}"} if cookie else {}),
                   **(headers or {})}
        self.ws = connect(url, origin=origin, additional_headers=headers,  # type: ignore[arg-type]
                          subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=20)
        self.messages: list[dict[str, Any]] = []
        self.closed: Closed | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for raw in self.ws:
                if isinstance(raw, bytes):
                    batch = decode(raw)
                    with self._lock:
                        self.messages.extend(batch)
        except ConnectionClosed:
            pass
        rcvd = self.ws.protocol.close_rcvd
        self.closed = Closed(rcvd.code if rcvd else None, rcvd.reason if rcvd else "")

    # --- sending -----------------------------------------------------------------------------

    def send(self, message: Any) -> None:
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def show(self) -> None:
        """What a browser sends first (its camera); viser then builds the tab's GUI."""
        self.send(M.ViewerCameraMessage((1.0, 0.0, 0.0, 0.0), (3.0, -3.0, 2.0), 1.0, 0.01,
                                        100.0, 900, 1400, (0.0, 0.0, 0.9), (0.0, 0.0, 1.0)))

    def click(self, label: str) -> None:
        self.send(M.GuiUpdateMessage(self.control(label)["uuid"], {"value": True}))

    def set_value(self, label: str, value: Any) -> None:
        self.send(M.GuiUpdateMessage(self.control(label)["uuid"], {"value": value}))

    def start_upload(self, label: str, filename: str, size: int, parts: int) -> str:
        """Announce a file as viser's upload button does; returns the transfer id."""
        tid = f"t-{time.monotonic_ns()}"
        self.send(M.FileTransferStartUpload(self.control(label)["uuid"], tid, filename,
                                            "application/octet-stream", parts, size))
        return tid

    def send_part(self, label: str, tid: str, index: int, content: bytes) -> None:
        self.send(M.FileTransferPart(self.control(label)["uuid"], tid, index, content))

    # --- reading -----------------------------------------------------------------------------

    def snapshot(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self.messages)

    def control(self, label: str, timeout_s: float = 60.0) -> dict[str, Any]:
        """The newest GUI element labelled ``label`` (its uuid, props, current disabled)."""
        deadline = time.monotonic() + timeout_s
        while True:
            found = None
            for m in self.snapshot():
                if m["type"].startswith("Gui") and (m.get("props") or {}).get("label") == label:
                    found = dict(m)
            if found is not None:
                for m in self.snapshot():  # later prop updates (e.g. disabled)
                    if m["type"] == "GuiUpdateMessage" and m.get("uuid") == found["uuid"]:
                        found["props"] = {**found["props"], **m.get("updates", {})}
                return found
            if self.closed is not None:
                raise AssertionError(f"the connection closed before {label!r} arrived: "
                                     f"{self.closed}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no control {label!r} within {timeout_s}s")
            time.sleep(0.1)

    def notifications(self) -> list[str]:
        out = []
        for m in self.snapshot():
            if m["type"] == "NotificationShowMessage":
                props = m.get("props") or {}
                out.append(f"{props.get('title', '')}: {props.get('body', '')}")
        return out

    def wait_notification(self, text: str, timeout_s: float = 20.0, after: int = 0) -> str:
        """The first notification (from index ``after`` on) containing ``text``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hits = [n for n in self.notifications()[after:] if text in n]
            if hits:
                return hits[0]
            time.sleep(0.1)
        raise AssertionError(f"no notification with {text!r}; got {self.notifications()}")

    def wait_markdown(self, pattern: str, timeout_s: float = 30.0) -> str:
        """The first markdown text (as created or updated) matching the regex ``pattern``."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            for m in self.snapshot():
                text = ((m.get("props") or {}).get("_markdown")
                        or (m.get("updates") or {}).get("_markdown") or "")
                if isinstance(text, str) and rx.search(text):
                    return text
            if time.monotonic() > deadline:
                raise AssertionError(f"no markdown matching {pattern!r} within {timeout_s}s")
            time.sleep(0.1)

    def positions_of(self, name: str) -> set[tuple[float, ...]]:
        """The distinct positions the scene node ``name`` was moved to (playback)."""
        return {tuple(m["position"]) for m in self.snapshot()
                if m["type"] == "SetPositionMessage" and m.get("name") == name}

    def wait_closed(self, timeout_s: float) -> Closed:
        deadline = time.monotonic() + timeout_s
        while self.closed is None:
            assert time.monotonic() < deadline, f"still open after {timeout_s}s"
            time.sleep(0.05)
        return self.closed

    def close(self) -> None:
        self.ws.close()
