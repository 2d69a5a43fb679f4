"""Sign-in for the 3D studio, tested as an outsider would probe it and as a user works.

A real `studio serve` (SQLite, the example library, no worker, uploads limited to 1 MB) and a
plain websocket client that speaks viser's protocol (tests/studio_ws.py): a tab without a
token gets nothing; every studio write action is refused to a viewer token and recorded with
the token's identity for a coach or admin; a revoked token's tab is closed within seconds; an
oversize upload is refused at its first message. The browser tests are at the end.
"""

from __future__ import annotations

import contextlib
import re
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed

from tests.browser import browser, shots, wait_until  # noqa: F401  (pytest fixtures)
from tests.studio_ws import RawTab, refusal
from tests.viewer_env import (  # noqa: F401  (env: pytest fixture)
    ServedStudio,
    add_motion,
    env,
    only_view,
    serve_studio,
    sign_in,
    swing_motion,
)

LIMIT_MB = 1


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServedStudio]:
    s = serve_studio(tmp_path_factory.mktemp("signin") / "studio-data", workers=0,
                     env={"STUDIO_MAX_UPLOAD_MB": str(LIMIT_MB)})
    yield s
    s.stop()
    log = s.log_tail(1_000_000)
    assert "Traceback" not in log, log[log.index("Traceback"):][:3000]


def make_token(studio: ServedStudio, role: str) -> tuple[int, str]:
    with studio.client() as c:
        r = c.post("tokens", json={"role": role, "name": f"{role} signin-test"})
        assert r.status_code == 201, r.text
        return int(r.json()["id"]), r.json()["token"]


def ws_url(studio: ServedStudio) -> str:
    return studio.base.replace("http://", "ws://") + "/studio"


def open_tab(studio: ServedStudio, token: str) -> RawTab:
    tab = RawTab(ws_url(studio), sign_in(studio.viewer, token), studio.base)
    tab.show()
    tab.control("Delete skill")  # the GUI arrived
    return tab


def db_rows(studio: ServedStudio, sql: str) -> list[tuple[Any, ...]]:
    # read-only: a read-write connection that closes last would checkpoint the server's WAL
    con = sqlite3.connect(f"file:{studio.data_dir / 'studio.db'}?mode=ro", uri=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def skill_count(studio: ServedStudio) -> int:
    return len(db_rows(studio, "SELECT id FROM skills"))


# --- a tab without a token -------------------------------------------------------------------


def test_without_a_session_there_is_only_the_sign_in(studio):
    page = httpx.get(studio.viewer)
    assert page.status_code == 200 and 'name="token"' in page.text
    assert len(page.text) < 20_000  # the sign-in form, not viser's client
    bad = httpx.get(studio.viewer, cookies={"studio_session": "forged"})
    assert 'name="token"' in bad.text and len(bad.text) < 20_000

    # the websocket: no cookie, a forged cookie
    url = ws_url(studio)
    status, body = refusal(url, None, studio.base)
    assert status == 401 and b"sign in" in body
    status, _ = refusal(url, "forged", studio.base)
    assert status == 401

    # a worker token cannot sign in; a bad token is named as such
    _, worker = make_token(studio, "worker")
    r = httpx.post(studio.viewer + "signin", data={"token": worker})
    assert r.status_code == 403 and "worker token cannot sign in" in r.text
    assert "studio_session" not in r.cookies
    r = httpx.post(studio.viewer + "signin", data={"token": "stu_not-a-token"})
    assert r.status_code == 401 and "invalid or revoked token" in r.text

    # a valid session from a foreign origin (or none) is refused before the upgrade
    _, coach = make_token(studio, "coach")
    sid = sign_in(studio.viewer, coach)
    status, body = refusal(url, sid, "http://evil.example")
    assert status == 403 and b"origin" in body
    assert refusal(url, sid, None)[0] == 403
    # a sign-in form posted from another site is refused too (login CSRF)
    r = httpx.post(studio.viewer + "signin", data={"token": coach},
                   headers={"Origin": "http://evil.example"})
    assert r.status_code == 403 and "studio_session" not in r.cookies

    # the viser port itself: connected, but closed at once and sent nothing at all
    direct = RawTab(f"ws://127.0.0.1:{studio.viser_port}/", None, None)
    with contextlib.suppress(ConnectionClosed):  # it may be closed before the camera goes
        direct.show()
    closed = direct.wait_closed(10)
    assert closed.code == 4401
    time.sleep(0.5)
    assert direct.snapshot() == []

    # with the session and the page's origin: the GUI arrives, without viser's share button
    tab = RawTab(url, sid, studio.base)
    tab.show()
    assert tab.control("Delete skill")["props"]["disabled"] is False
    themes = [m for m in tab.snapshot() if m["type"] == "ThemeConfigurationMessage"]
    assert themes and themes[-1]["show_share_button"] is False
    tab.close()


def test_no_public_share_tunnel(env):  # noqa: F811
    """viser would open a public tunnel for any tab that asks; the studio's server does not."""
    from viser import _messages as M

    from app.viewer.gate import websock_server

    handlers = websock_server(env.server)._incoming_handlers
    assert not handlers.get(M.ShareUrlRequest) and not handlers.get(M.ShareUrlDisconnect)


def test_one_time_login_links(studio, tmp_path):
    # the link `studio serve` printed at start: works once
    log = studio.log_tail(1_000_000)
    link = re.search(r"one-time login link[^:]*: (\S+)", log).group(1)
    # the only address printed for a browser is the API's: viser's own port serves nothing
    assert f":{studio.viser_port}" not in log.replace(
        f"listening on 127.0.0.1:{studio.viser_port}", ""), log[-3000:]
    first = httpx.get(link)
    assert first.status_code == 200 and "studio_session" in first.cookies
    page = httpx.get(studio.viewer, cookies={"studio_session": first.cookies["studio_session"]})
    assert len(page.text) > 100_000  # viser's client, not the sign-in
    again = httpx.get(link)
    assert again.status_code == 401 and "already used" in again.text
    assert "studio_session" not in again.cookies

    # `studio open` prints a fresh link for a viewer token; a worker token gets none
    from tests.helpers import ROOT, base_env

    _, viewer = make_token(studio, "viewer")
    out = subprocess.run([sys.executable, "-m", "app.cli", "open", "--no-browser",
                          "--server", studio.base, "--token", viewer],
                         capture_output=True, text=True, cwd=ROOT, env=base_env(), timeout=60)
    assert out.returncode == 0, out.stderr
    assert "viewer token" in out.stderr
    url = out.stdout.strip()
    assert url.startswith(studio.base + "/studio/login?code=")
    assert httpx.get(url).status_code == 200
    assert httpx.get(url).status_code == 401
    # without --token: the admin token `studio serve` keeps in the data dir
    out = subprocess.run([sys.executable, "-m", "app.cli", "open", "--no-browser",
                          "--server", studio.base], capture_output=True, text=True, cwd=ROOT,
                         env={**base_env({"STUDIO_DATA_DIR": str(studio.data_dir)}),
                              "STUDIO_TOKEN": ""}, timeout=60)
    assert out.returncode == 0 and "admin token" in out.stderr, out.stderr
    _, worker = make_token(studio, "worker")
    out = subprocess.run([sys.executable, "-m", "app.cli", "open", "--no-browser",
                          "--server", studio.base, "--token", worker],
                         capture_output=True, text=True, cwd=ROOT, env=base_env(), timeout=60)
    assert out.returncode == 1 and "403" in out.stderr and "worker" in out.stderr


# --- what each role may do in the studio -------------------------------------------------------

# every studio action that writes, as the label of its control
WRITE_ACTIONS = ("Reconstruct", "Create skill", "Save marks and goal", "Rename skill",
                 "Delete skill", "Launch training", "Cancel job", "Run rollout",
                 "Evaluate checkpoint", "Run robustness sweep", "Throw", "Trim to range",
                 "Smooth range", "Mark planted", "Mark airborne", "Re-solve range")


def test_studio_actions_by_role(studio):
    """The auth matrix of the studio: each write action x {viewer, coach, admin}."""
    tabs = {role: open_tab(studio, make_token(studio, role)[1])
            for role in ("viewer", "coach", "admin")}
    try:
        viewer = tabs["viewer"]
        for label in WRITE_ACTIONS:  # shown disabled to a viewer...
            assert viewer.control(label)["props"]["disabled"] is True, label
        assert viewer.control("Upload demo")["props"]["disabled"] is True
        for role in ("coach", "admin"):
            for label in WRITE_ACTIONS:
                assert tabs[role].control(label)["props"]["disabled"] is False, (role, label)

        skills_before = skill_count(studio)
        for label in WRITE_ACTIONS:  # ...and refused when clicked anyway
            seen = len(viewer.notifications())
            viewer.click(label)
            note = viewer.wait_notification("read-only", after=seen)
            assert "viewer token is read-only" in note and "coach or admin" in note, note
        for role in ("coach", "admin"):  # the same clicks pass the role check
            tab = tabs[role]
            tab.set_value("Skill", "(none)")  # no skill chosen: nothing gets deleted here
            time.sleep(0.3)
            for label in WRITE_ACTIONS:
                seen = len(tab.notifications())
                tab.click(label)
                # each answers (a precondition such as "choose a skill first", or done)
                wait_until(lambda t=tab, n=seen: len(t.notifications()) > n, 20,
                           f"{role}: an answer to {label}")
            assert not [n for n in tab.notifications() if "read-only" in n], role
        assert skill_count(studio) == skills_before
        assert db_rows(studio, "SELECT id FROM jobs") == []
    finally:
        for tab in tabs.values():
            tab.close()


def test_viewer_is_refused_and_coach_recorded(studio):
    """Deleting a skill and launching training: refused to a viewer with nothing written;
    done for a coach, the job recording the coach's token."""
    viewer_tab = open_tab(studio, make_token(studio, "viewer")[1])
    coach_id, coach = make_token(studio, "coach")
    coach_tab = open_tab(studio, coach)
    try:
        sid, name = db_rows(studio, "SELECT id, name FROM skills ORDER BY id LIMIT 1")[0]
        label = f"#{sid} {name}"  # the Skill dropdown's option and the Train checkbox
        for tab in (viewer_tab, coach_tab):
            tab.set_value("Skill", label)
            tab.set_value(label, True)
        time.sleep(0.5)
        before = skill_count(studio)
        seen = len(viewer_tab.notifications())
        viewer_tab.click("Delete skill")
        viewer_tab.wait_notification("read-only", after=seen)
        viewer_tab.click("Launch training")
        viewer_tab.wait_notification("read-only", after=seen + 1)
        assert skill_count(studio) == before and db_rows(studio, "SELECT id FROM jobs") == []

        seen = len(coach_tab.notifications())
        coach_tab.click("Launch training")
        coach_tab.wait_notification("job #", after=seen)
        assert db_rows(studio, "SELECT kind, created_by FROM jobs") == [("train", coach_id)]
        other = db_rows(studio, "SELECT id, name FROM skills ORDER BY id")[1]
        coach_tab.set_value("Skill", f"#{other[0]} {other[1]}")  # not the one training
        time.sleep(0.3)
        coach_tab.click("Delete skill")
        coach_tab.wait_notification("Skill deleted", after=seen)
        assert skill_count(studio) == before - 1
    finally:
        viewer_tab.close()
        coach_tab.close()


def test_uploads_refused_before_the_file_is_held(studio):
    blobs_tmp = studio.data_dir / "blobs" / "tmp"
    viewer_tab = open_tab(studio, make_token(studio, "viewer")[1])
    coach_tab = open_tab(studio, make_token(studio, "coach")[1])
    try:
        # a viewer: refused at the start message
        seen = len(viewer_tab.notifications())
        viewer_tab.start_upload("Upload demo", "swing.npz", 1000, 1)
        viewer_tab.wait_notification("read-only", after=seen)

        # a coach, over STUDIO_MAX_UPLOAD_MB: refused at the start; the parts sent anyway are
        # dropped as they come (nothing is kept, nothing stored)
        size = 3 * 1024 * 1024
        seen = len(coach_tab.notifications())
        tid = coach_tab.start_upload("Upload demo", "big.mp4", size, 3)
        note = coach_tab.wait_notification("STUDIO_MAX_UPLOAD_MB", after=seen)
        assert "3.0 MB" in note and f"{LIMIT_MB:g} MB" in note
        for i in range(3):
            coach_tab.send_part("Upload demo", tid, i, b"\0" * (1024 * 1024))
        # a file that lies about its size is cut off at the declared size
        tid = coach_tab.start_upload("Upload demo", "liar.mp4", 1000, 2)
        coach_tab.send_part("Upload demo", tid, 0, b"\0" * 1000)
        coach_tab.send_part("Upload demo", tid, 1, b"\0" * 1000)
        coach_tab.wait_notification("larger than it declared", after=seen)
        time.sleep(0.5)
        assert db_rows(studio, "SELECT id FROM demos") == []
        assert list(blobs_tmp.iterdir()) == []
        assert coach_tab.closed is None  # the tab goes on
    finally:
        viewer_tab.close()
        coach_tab.close()


def test_revoking_a_token_ends_its_tab(studio):
    token_id, coach = make_token(studio, "coach")
    sid = sign_in(studio.viewer, coach)
    tab = RawTab(ws_url(studio), sid, studio.base)
    tab.show()
    tab.control("Delete skill")
    with studio.client() as c:
        assert c.delete(f"tokens/{token_id}").status_code == 200
    revoked_at = time.monotonic()
    closed = tab.wait_closed(10)
    assert time.monotonic() - revoked_at < 5
    assert closed.code == 4401
    page = httpx.get(studio.viewer, cookies={"studio_session": sid})
    assert 'name="token"' in page.text and len(page.text) < 20_000
    assert refusal(ws_url(studio), sid, studio.base)[0] == 401


def test_sign_out_ends_the_session(studio):
    _, coach = make_token(studio, "coach")
    sid = sign_in(studio.viewer, coach)
    r = httpx.get(studio.viewer + "signout", cookies={"studio_session": sid})
    assert r.status_code == 200 and "Signed out" in r.text
    assert refusal(ws_url(studio), sid, studio.base)[0] == 401

    # the studio's own Sign out button: the tab is closed, the cookie is dead
    sid = sign_in(studio.viewer, coach)
    tab = RawTab(ws_url(studio), sid, studio.base)
    tab.show()
    tab.click("Sign out")
    assert tab.wait_closed(5).code == 4401
    assert refusal(ws_url(studio), sid, studio.base)[0] == 401


# --- in a real browser -------------------------------------------------------------------------

@pytest.mark.browser
def test_browser_sign_in_by_token_and_by_link(env, browser, shots):  # noqa: F811
    page = browser.context.new_page()
    page.goto(env.url)
    assert page.locator("#token").is_visible()
    assert page.locator("[role=tab]").count() == 0  # nothing of the studio
    page.locator("#token").fill("stu_wrong")
    page.get_by_role("button", name="Sign in").click()
    page.get_by_text("invalid or revoked token").wait_for()
    page.screenshot(path=str(shots / "01-refused.png"))
    page.close()

    # typing a coach token
    tab = browser.open_studio(env.url, env.token)
    tab.wait_text(r"Signed in: coach \(viewer tests\) · coach", 20)
    tab.screenshot(shots, "coach")
    tab.page.close()

    # a one-time link in a browser without the session cookie
    browser.context.clear_cookies()
    from app.viewer.access import StudioAccess

    access: StudioAccess = env.app.state.studio_access
    _, viewer = env.make_token("viewer", "viewer (browser)")
    code = access.issue_code(access.principal_for_token(viewer))
    link = f"{env.base}/studio/login?code={code}"
    tab = browser.open(link)
    tab.wait_text(r"Signed in: viewer \(browser\) · viewer \(read-only\)", 20)
    page = browser.context.new_page()
    page.goto(link)  # used: refused
    page.get_by_text("already used").wait_for()


@pytest.mark.browser
def test_browser_viewer_scrubs_but_cannot_write(env, browser, shots):  # noqa: F811
    motion_id = add_motion(env, swing_motion(), "arm swing")
    env.studio.refresh()
    _, viewer = env.make_token("viewer", "viewer (scrub)")
    page = browser.open_studio(env.url, viewer)
    view = only_view(env)
    assert view.read_only and view.principal.role == "viewer"
    page.select("Motion", f"#{motion_id} arm swing (humanoid)")
    page.click("Open motion")
    page.wait_text(r"Motion: .*arm swing", 30)
    page.tab("Scrub")
    page.set_number("Frame", 20)
    wait_until(lambda: view.frame == 20, 10, "frame 20")
    page.tab("Library")
    assert page.button("Create skill").first.is_disabled()
    assert page.button("Delete skill").first.is_disabled()
    page.tab("Train")
    assert page.button("Launch training").first.is_disabled()
    page.screenshot(shots, "viewer")
    # the action layer itself refuses (what a client that ignores disabled buttons reaches)
    view.guard(view.library._create)(None)
    page.wait_text("viewer token is read-only", 10)
    from app.viewer import data

    with env.db.session() as s:
        assert data.list_skills(s) == []


def test_demos_and_skills_record_their_token_rest_and_studio(studio, tmp_path):
    """Who created a demo or a skill is stored, whether through REST or the studio."""
    path = tmp_path / "swing.npz"
    swing_motion().save(path)
    coach_id, coach = make_token(studio, "coach")
    with httpx.Client(base_url=studio.api + "/", timeout=60,
                      headers={"Authorization": f"Bearer {coach}"}) as c, open(path, "rb") as f:
        r = c.post("demos", files={"file": ("swing.npz", f, "application/octet-stream")},
                   data={"name": "rest swing", "format": "npz", "robot": "humanoid"})
        assert r.status_code == 201, r.text
        demo = r.json()
        r = c.post("skills", json={"name": "rest swing skill", "motion_id": demo["motion_id"],
                                   "interaction": {"link": "right_hand", "contact_frame": 30,
                                                   "window": [20, 40]}})
        assert r.status_code == 201, r.text
        skill = r.json()
    assert db_rows(studio, f"SELECT created_by FROM demos WHERE id = {demo['id']}") == [
        (coach_id,)]
    assert db_rows(studio, f"SELECT created_by FROM skills WHERE id = {skill['id']}") == [
        (coach_id,)]

    # the studio's upload button, streamed in parts as viser's client sends them
    studio_coach_id, studio_coach = make_token(studio, "coach")
    tab = open_tab(studio, studio_coach)
    try:
        tab.set_value("Format", "npz")
        time.sleep(0.3)
        content = path.read_bytes()
        chunk = 4096
        parts = [content[i:i + chunk] for i in range(0, len(content), chunk)]
        seen = len(tab.notifications())
        tid = tab.start_upload("Upload demo", "studio swing.npz", len(content), len(parts))
        for i, part in enumerate(parts):
            tab.send_part("Upload demo", tid, i, part)
        note = tab.wait_notification("Demo uploaded", after=seen, timeout_s=60)
        demo_id = int(re.search(r"#(\d+)", note).group(1))
    finally:
        tab.close()
    assert db_rows(studio, f"SELECT name, created_by FROM demos WHERE id = {demo_id}") == [
        ("studio swing", studio_coach_id)]
    assert list((studio.data_dir / "blobs" / "tmp").iterdir()) == []
