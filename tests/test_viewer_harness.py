"""The browser harness itself: a real viser page in real chromium, driven by label text."""

from __future__ import annotations

import socket

import pytest

from tests.browser import browser, shots, wait_until  # noqa: F401  (pytest fixtures)

pytestmark = pytest.mark.browser


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_harness_drives_viser_controls(browser, shots, tmp_path):  # noqa: F811
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        seen: dict[str, object] = {}
        btn = server.gui.add_button("Say hello")
        btn.on_click(lambda _e: seen.__setitem__("clicked", True))
        slider = server.gui.add_slider("Frame", min=0, max=100, step=1, initial_value=3)
        drop = server.gui.add_dropdown("Link", options=("left_hand", "right_hand"))
        upload = server.gui.add_upload_button("Upload file")
        upload.on_upload(lambda _e: seen.__setitem__("upload", upload.value.content))
        tabs = server.gui.add_tab_group()
        with tabs.add_tab("Second"):
            server.gui.add_markdown("second tab body")

        page = browser.open(f"http://127.0.0.1:{server.get_port()}")
        page.click("Say hello")
        wait_until(lambda: seen.get("clicked"), 10, "button click to reach the server")
        page.set_number("Frame", 42)
        wait_until(lambda: slider.value == 42, 10, "slider value 42")
        page.select("Link", "right_hand")
        wait_until(lambda: drop.value == "right_hand", 10, "dropdown right_hand")
        f = tmp_path / "hello.txt"
        f.write_bytes(b"hello studio")
        page.upload("Upload file", f)
        wait_until(lambda: seen.get("upload") == b"hello studio", 20, "upload content")
        page.tab("Second")
        page.wait_text("second tab body", 10)
        slider.value = 7  # server -> browser
        wait_until(lambda: page.value("Frame") == "7", 10, "browser to show 7")
        shot = page.screenshot(shots, "harness")
        assert shot.stat().st_size > 1000
    finally:
        server.stop()
