"""Objects in the studio, in a real browser on a real viewer: the bundled ball pickup's ball
follows the scrubbed frame, its contact channel shows as a strip under the timeline, the Mark
panel suggests the interaction window from it, and a kick's ball is placed at the foot.

The sweep and a skill stored through the Mark panel's object fields are checked over REST on
a real `studio serve` in tests/test_viewer_sweep.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from skills.examples import get_example
from tests.browser import browser, shots, wait_until  # noqa: F401  (pytest fixtures)
from tests.viewer_env import (  # noqa: F401  (env, served: pytest fixtures)
    add_motion,
    env,
    make_env,
    only_view,
)

pytestmark = pytest.mark.browser


def scrub_to(page, view, t: int) -> None:
    """Type a frame into the timeline until the tab is there: after the server has set the
    timeline (a motion opened over another one), the browser's number box drops the first
    value typed into it (viser's NumberInput; the HEAD studio does the same), so retry."""
    for _ in range(3):
        page.set_number("Frame", t)
        try:
            wait_until(lambda: view.frame == t, 3, f"frame {t}")
            return
        except AssertionError:
            continue
    raise AssertionError(f"the timeline never reached frame {t} (at {view.frame})")


def test_ball_follows_frames_contact_strip_and_suggested_window(env, browser, shots):  # noqa: F811
    pickup = get_example("example-ball-pickup").motion()
    kick = get_example("example-kick").motion()
    pickup_id = add_motion(env, pickup, "ball pickup")
    kick_id = add_motion(env, kick, "kick")
    env.studio.refresh()
    flags = pickup.contact[:, 0] > 0.5
    first = int(np.flatnonzero(flags)[0])
    last = int(np.flatnonzero(flags)[-1])
    assert flags[first:last + 1].all()  # one run: the hands close on the ball and keep it

    page = browser.open_studio(env.url, env.token)
    view = only_view(env)
    page.select("Motion", f"#{pickup_id} ball pickup (humanoid)")
    page.click("Open motion")
    page.wait_text(rf"Motion: .*ball pickup.*{pickup.num_frames} frames", 30)

    # Scrub: the ball is drawn at the motion's object channel and moves with the frame
    page.tab("Scrub")
    node = view.mark.objects.node
    for t in (40, 140):
        scrub_to(page, view, t)
        wait_until(lambda t=t: node.frame is not None
                   and np.allclose(node.frame.position, pickup.object_pos[t], atol=1e-6),
                   10, f"the ball at frame {t}")
        assert np.allclose(np.abs(np.dot(node.frame.wxyz, pickup.object_quat[t])), 1, atol=1e-6)
    assert node.shape == {"kind": "ball", "radius": pytest.approx(0.12)}
    assert node.frame.visible
    assert not np.allclose(pickup.object_pos[40], pickup.object_pos[140])  # it was lifted

    # the contact strip under the timeline names the contact frames and the current frame's
    page.wait_text(rf"Contact \(hand_ball\): frames {first}-{last} · frame 140: contact", 10)
    strip = page.page.locator(".contact-strip:visible").first
    assert strip.get_attribute("data-contact-runs") == f"{first}-{last}"
    assert strip.locator("[data-frame='140']").count() == 1
    page.screenshot(shots, "scrub-ball")

    # Mark: the object fields come from the motion's meta; the window from the contact run
    page.tab("Mark")
    assert page.value("Object kind") == "ball"
    assert float(page.value("Radius (m)")) == pytest.approx(0.12)
    assert float(page.value("Restitution")) == pytest.approx(0.8)
    page.wait_text(r"The ball follows the motion's object channel", 10)
    page.click("Suggest window from contact")
    page.wait_text(rf"Suggested: contact frame {first}, window \[{first - 5}, {first + 5}\]", 10)
    assert view.mark.interaction.contact_frame != first  # a proposal only, until accepted
    page.click("Accept suggestion")
    page.wait_text(rf"Contact at frame {first} .*window \[{first - 5}, {first + 5}\]", 10)
    assert page.value("Window start") == str(first - 5)
    assert page.value("Window end") == str(first + 5)
    assert page.value("Contact frame") == str(first)
    mark_strip = page.page.locator(".contact-strip:visible").first
    assert mark_strip.locator(f"[data-window='{first - 5}-{first + 5}']").count() == 1
    page.screenshot(shots, "mark-suggested")

    # a kick (no object channel): a ball placed at the right foot lies on the floor there
    page.tab("Demos")
    page.select("Motion", f"#{kick_id} kick (humanoid)")
    page.click("Open motion")
    page.wait_text(r"Motion: .*kick", 30)
    wait_until(lambda: view.motion_id == kick_id, 10, "the kick to load")
    page.tab("Mark")
    assert view.mark.objects.node.frame is None  # nothing to draw yet
    page.select("Link", "right_foot")
    page.set_number("Contact frame", 75)
    page.wait_text(r"Contact at frame 75 .*link right_foot", 10)
    page.select("Object kind", "ball")
    page.set_number("Radius (m)", 0.11)
    page.wait_text(r"place the object at the contact link", 10)
    page.click("Place object at the contact link")
    foot = view.mark.nominal.position
    page.wait_text(rf"Placed at \({foot[0]:.3f}, {foot[1]:.3f}, 0\.110\) m", 10)
    wait_until(lambda: node.frame is not None
               and np.allclose(node.frame.position, [foot[0], foot[1], 0.11], atol=1e-3),
               10, "the placed ball")
    page.tab("Scrub")
    scrub_to(page, view, 10)  # a placed object is static
    assert np.allclose(node.frame.position, [foot[0], foot[1], 0.11], atol=1e-3)
    assert not page.page.locator(".contact-strip:visible").count()  # no contact channel
    page.screenshot(shots, "kick-placed-ball")
