"""What the studio's sign-in relay costs a scrub: the round trip of a Frame edit, through the
API's ``/studio`` websocket relay (app/api/studio.py) and straight to the viser server.

One in-process studio (API + viser, as tests/viewer_env.py builds it) with a motion open in a
tab; a plain websocket client (tests/studio_ws.py) sets the Scrub panel's Frame slider and
times until the server's answer (the robot's new pose) arrives. The direct path presents the
relay's own upgrade headers, so both paths reach the same gate and the same tab code; the
difference is the relay's hop. Run by hand:

    .venv/bin/python benchmarks/bench_relay.py
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.viewer.gate import RELAY_HEADER, SESSION_HEADER  # noqa: E402
from tests.studio_ws import RawTab  # noqa: E402
from tests.viewer_env import add_motion, make_env, sign_in, swing_motion  # noqa: E402

N = 200


def scrub_round_trips(tab: RawTab, n: int) -> list[float]:
    """Milliseconds from each Frame edit to the first message the server sends back."""
    uuid = tab.control("Frame")["uuid"]
    from viser import _messages as M

    out = []
    for i in range(n):
        seen = len(tab.messages)
        t0 = time.perf_counter()
        tab.send(M.GuiUpdateMessage(uuid, {"value": 1 + i % 50}))
        while len(tab.messages) == seen:
            time.sleep(0.0002)
        out.append((time.perf_counter() - t0) * 1000.0)
    return out


def open_motion(tab: RawTab, label: str) -> None:
    tab.show()
    tab.set_value("Motion", label)
    time.sleep(0.3)
    tab.click("Open motion")
    deadline = time.monotonic() + 60
    while not any(m["type"] == "GuiUpdateMessage" and "arm swing" in str(m.get("updates"))
                  for m in tab.snapshot()):
        assert time.monotonic() < deadline, "the motion did not open"
        time.sleep(0.1)
    time.sleep(1.0)


def main() -> None:
    mp = pytest.MonkeyPatch()
    with tempfile.TemporaryDirectory() as tmp:
        gen = make_env(Path(tmp), mp)
        env = next(gen)
        try:
            motion_id = add_motion(env, swing_motion(), "arm swing")
            env.studio.refresh()
            label = f"#{motion_id} arm swing (humanoid)"
            results = {}
            for path in ("relay", "direct", "relay", "direct"):
                sid = sign_in(env.url, env.token)
                if path == "relay":
                    tab = RawTab(env.base.replace("http", "ws") + "/studio", sid, env.base)
                else:
                    access = env.app.state.studio_access
                    tab = RawTab(f"ws://127.0.0.1:{env.server.get_port()}/", None, None,
                                 headers={RELAY_HEADER: access.relay_secret,
                                          SESSION_HEADER: sid})
                open_motion(tab, label)
                scrub_round_trips(tab, 20)  # warm up
                results.setdefault(path, []).extend(scrub_round_trips(tab, N))
                tab.close()
            for path, ms in results.items():
                ms.sort()
                print(f"{path:>6}: median {statistics.median(ms):.2f} ms, "
                      f"p95 {ms[int(0.95 * len(ms))]:.2f} ms over {len(ms)} scrubs")
            extra = statistics.median(results["relay"]) - statistics.median(results["direct"])
            print(f"the relay adds {extra:.2f} ms to a scrub's median round trip")
        finally:
            for _ in gen:
                pass
            mp.undo()


if __name__ == "__main__":
    main()
