"""Playwright helpers for driving viser pages in Debian's chromium (never a downloaded browser).

viser renders its GUI with React/Mantine: buttons are <button> elements named by their label,
inputs sit in a row next to a <label>, tabs are ``[role=tab]`` with a ``title``. The helpers
below find controls by the label text the coach sees, so tests read like the workflow.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

CHROMIUM = os.environ.get("STUDIO_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
REPO = Path(__file__).resolve().parents[1]
# viser's client sends GUI edits through one sender per panel, throttled to 50 ms, that keeps
# only the latest message: an edit of a second field within 50 ms of the first replaces it
SETTLE_MS = 120
OUTPUT = REPO / "test-output"


def need_chromium() -> None:
    """Skip (or fail under STUDIO_REQUIRE_ALL=1) when Debian's chromium is not installed."""
    if Path(CHROMIUM).exists() or shutil.which(CHROMIUM):
        return
    reason = (f"chromium not found at {CHROMIUM}: install it with `apt-get install -y chromium` "
              "(or set STUDIO_CHROMIUM) to run the browser tests")
    if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
        pytest.fail(reason)
    pytest.skip(reason)


def output_dir(request: pytest.FixtureRequest) -> Path:
    """test-output/<test name>/ (git-ignored), emptied for each run."""
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.name)
    out = OUTPUT / name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    return out


class Browser:
    """One chromium process with a fresh profile; opens pages (tabs) on a viser URL."""

    def __init__(self) -> None:
        from playwright.sync_api import sync_playwright

        self._profile = tempfile.mkdtemp(prefix="studio-chromium-")
        self._pw = sync_playwright().start()
        self.context = self._pw.chromium.launch_persistent_context(
            self._profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True,
            viewport={"width": 1400, "height": 900},
        )

    def open(self, url: str, timeout_s: float = 60.0) -> ViserPage:
        """A page on ``url`` whose viser GUI is shown (a bare viser server, or a studio link
        that signs in by itself, e.g. a one-time login link)."""
        page = self.context.new_page()
        page.set_default_timeout(timeout_s * 1000)
        page.goto(url)
        vp = ViserPage(page)
        vp.wait_connected(timeout_s)
        return vp

    def open_studio(self, url: str, token: str, timeout_s: float = 60.0) -> ViserPage:
        """Open the studio at ``url`` (``.../studio/``) and sign in by typing ``token``, as a
        user does (a second tab of the same browser shares the session cookie and goes
        straight in); returns the studio page once its GUI is shown."""
        page = self.context.new_page()
        page.set_default_timeout(timeout_s * 1000)
        page.goto(url)
        if page.locator("#token").count():  # not yet signed in in this browser
            page.locator("#token").fill(token)
            page.get_by_role("button", name="Sign in").click()
        vp = ViserPage(page)
        vp.wait_connected(timeout_s)
        return vp

    def close(self) -> None:
        try:
            self.context.close()
        finally:
            self._pw.stop()
            shutil.rmtree(self._profile, ignore_errors=True)


class ViserPage:
    """A viser tab in the browser, driven through the labels the coach reads."""

    def __init__(self, page) -> None:
        self.page = page
        self._shot = 0

    def wait_connected(self, timeout_s: float = 60.0) -> None:
        """Wait until the server has sent the GUI (its first control is on the page)."""
        self.page.locator("button, [role=tab]").first.wait_for(timeout=timeout_s * 1000)
        self.dismiss_webgl_warning()

    def dismiss_webgl_warning(self) -> None:
        """Close viser's 'software WebGL' notice (headless chromium has no GPU)."""
        note = self.page.locator(".mantine-Notification-root",
                                 has_text="Software WebGL rendering detected")
        try:
            note.first.wait_for(timeout=1500)
            note.first.locator("button").first.click()
        except Exception:  # not shown (a GPU, or another viser version): nothing to close
            pass

    def screenshot(self, out: Path, name: str) -> Path:
        self._shot += 1
        path = out / f"{self._shot:02d}-{name}.png"
        self.page.screenshot(path=str(path))
        return path

    # --- finding controls --------------------------------------------------------------------

    def button(self, label: str):
        return self.page.get_by_role("button", name=label, exact=True)

    def click(self, label: str) -> None:
        self.button(label).first.click()

    def tab(self, title: str) -> None:
        self.page.locator(f'[role="tab"][title="{title}"]').first.click()

    def row(self, label: str):
        """The GUI row that holds the control labelled ``label``."""
        return self.page.locator(
            f"xpath=//label[normalize-space()='{label}']"
            "/ancestor::div[contains(@class,'mantine-Flex-root')][1]").first

    def set_number(self, label: str, value: float) -> None:
        """Type into a number field or a slider's number box, then press Enter."""
        box = self.row(label).locator("input:not([type=hidden])").last
        box.fill(str(value))
        box.press("Enter")
        self.settle()

    def set_vector(self, label: str, values: list[float]) -> None:
        """Type each component of a vector field (viser's Vector2/Vector3 inputs)."""
        boxes = self.row(label).locator("input:not([type=hidden])")
        for i, v in enumerate(values):
            box = boxes.nth(i)
            box.fill(str(v))
            box.press("Enter")
        self.settle()

    def set_text(self, label: str, value: str) -> None:
        box = self.row(label).locator("input, textarea").first
        box.fill(value)
        box.press("Enter")
        self.settle()

    def value(self, label: str) -> str:
        return self.row(label).locator("input:not([type=hidden])").last.input_value()

    def select(self, label: str, option: str) -> None:
        """Pick ``option`` in a dropdown (Mantine Select)."""
        self.row(label).locator("input:not([type=hidden])").first.click()
        self.page.get_by_role("option", name=option, exact=True).first.click()
        self.settle()

    def checkbox(self, label: str, checked: bool) -> None:
        box = self.row(label).locator("input[type=checkbox]").first
        if box.is_checked() != checked:
            box.click()
            self.settle()

    def settle(self) -> None:
        """Let viser's throttled sender deliver this edit before the next one (SETTLE_MS)."""
        self.page.wait_for_timeout(SETTLE_MS)

    def upload(self, label: str, path: Path) -> None:
        """Feed a file to viser's upload button (its hidden <input type=file>)."""
        btn_id = self.button(label).first.get_attribute("id")
        self.page.locator(f'input[type="file"][id="file_upload_{btn_id}"]').set_input_files(
            str(path))

    def text(self) -> str:
        return self.page.locator("body").inner_text()

    def wait_text(self, pattern: str, timeout_s: float = 30.0) -> str:
        """Wait until the page shows text matching the regex ``pattern``; return the match."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        body = ""
        while time.monotonic() < deadline:
            body = self.text()
            m = rx.search(body)
            if m:
                return m.group(0)
            self.page.wait_for_timeout(200)
        raise AssertionError(f"page never showed /{pattern}/ within {timeout_s}s; "
                             f"it shows: {body[-1500:]}")


def wait_until(cond: Callable[[], object], timeout_s: float = 30.0, what: str = "") -> object:
    """Poll ``cond`` until truthy (server-side state checks next to page checks)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s}s waiting for {what or cond}")


@pytest.fixture
def browser() -> Iterator[Browser]:
    need_chromium()
    b = Browser()
    try:
        yield b
    finally:
        b.close()


@pytest.fixture
def shots(request: pytest.FixtureRequest) -> Path:
    return output_dir(request)
