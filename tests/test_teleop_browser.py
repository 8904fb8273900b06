"""The web teleoperation page in a real headless Chromium (Debian's), driven by
Playwright: log in with a token, drive the block to the goal (or lower the bottle's tool)
with key presses, and find the demonstration in the library."""
import os
import shutil

import httpx
import numpy as np
import pytest

from crowdskill.service.testing import Server, add_mentor

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(autouse=True)
def _chromium():
    if CHROMIUM is None:
        if os.environ.get("CROWDSKILL_REQUIRE_CHROMIUM"):
            # CI installs it: a failed install must not pass as a skipped browser test
            pytest.fail("CROWDSKILL_REQUIRE_CHROMIUM is set but no chromium is on PATH")
        pytest.skip("Debian's chromium is not installed")


def _open_teleop(p, srv, token, library, time_scale=None, seed=None):
    """Debian's Chromium on the teleoperation page, logged in (in slow motion at
    ``time_scale`` and from start number ``seed`` if given), the episode started."""
    browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
        "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"])
    page = browser.new_page()
    page.goto(srv.url + "/teleop")
    page.fill("#token", token)
    page.fill("#library", library)
    if time_scale is not None:
        page.fill("#time", str(time_scale))
    if seed is not None:
        page.fill("#seed", str(seed))
    page.click("#start")
    return browser, page


def _own_demonstrations(srv, token, library):
    return httpx.get(srv.url + f"/v1/libraries/{library}/demonstrations",
                     headers={"Authorization": f"Bearer {token}"}).json()


def test_drive_the_block_to_the_goal_in_a_browser(tmp_path):
    from playwright.sync_api import sync_playwright
    token = add_mentor(tmp_path, "web-mentor")
    with Server(tmp_path) as srv, sync_playwright() as p:
        browser, page = _open_teleop(p, srv, token, "block")
        page.wait_for_function("document.getElementById('state').dataset.x !== ''", timeout=20000)
        held = None
        for _ in range(3000):  # a person's simple strategy: push toward the mark, brake near it
            status = page.text_content("#status")
            if status.startswith(("reached", "ended", "error")):
                break
            d = page.eval_on_selector("#state", "e => [Number(e.dataset.x), Number(e.dataset.v), Number(e.dataset.goal)]")
            x, v, g = d
            want = None
            err = g - x
            if abs(err) > 0.02 or abs(v) > 0.04:
                target_v = max(-0.5, min(0.5, 3.0 * err))
                want = "ArrowRight" if target_v > v + 0.02 else ("ArrowLeft" if target_v < v - 0.02 else None)
            if want != held:
                if held:
                    page.keyboard.up(held)
                if want:
                    page.keyboard.down(want)
                held = want
            page.wait_for_timeout(15)
        if held:
            page.keyboard.up(held)
        page.wait_for_function("document.getElementById('status').textContent.startsWith('reached') || "
                               "document.getElementById('status').textContent.startsWith('ended')",
                               timeout=30000)
        status = page.text_content("#status")
        taught = page.text_content("#taught")
        hz = float(page.get_attribute("#taught", "data-hz"))
        browser.close()
        assert hz >= 30, hz
        assert status.startswith("reached"), status
        assert "new states" in taught
        r = _own_demonstrations(srv, token, "block")
        demos = r["demonstrations"]
        assert len(demos) == 1 and demos[0]["mentor"] == "web-mentor"
        assert demos[0]["outcome"] == "success" and demos[0]["source"] == "human"
        assert r["new_cells"] > 0


def _pixels(page):
    """The 3-D view's pixels (RGBA, as the page drew them)."""
    import numpy as np
    data = page.eval_on_selector("#view3d", "c => Array.from(c.getContext('webgl2') ? "
                                 "(() => { const g = c.getContext('webgl2'); const a = new "
                                 "Uint8Array(c.width * c.height * 4); g.readPixels(0, 0, "
                                 "c.width, c.height, g.RGBA, g.UNSIGNED_BYTE, a); return a; })()"
                                 " : [])")
    return np.array(data, np.uint8).reshape(-1, 4)


def test_teleoperate_the_bottle_in_a_browser(tmp_path):
    """The bottle puzzle on the server in a 3-D view of the simulation's own geometry
    (drawn: not one colour; it changes as the tool moves), every request to the service
    itself, the tool lowered toward the neck with the keys; stopping with Esc saves the
    (failed) episode as the mentor's demonstration."""
    from playwright.sync_api import sync_playwright
    token = add_mentor(tmp_path, "bottle-mentor")
    with Server(tmp_path, libraries=("bottle",)) as srv, sync_playwright() as p:
        requests = []
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
            "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        page = browser.new_page()
        page.on("request", lambda r: requests.append(r.url))
        page.on("websocket", lambda w: requests.append(w.url))
        page.goto(srv.url + "/teleop")
        page.fill("#token", token)
        page.fill("#library", "bottle")
        page.click("#start")
        page.wait_for_function("document.getElementById('state').dataset.kind === 'bottle'",
                               timeout=20000)
        page.wait_for_function("document.getElementById('view3d').dataset.ready === '1'",
                               timeout=20000)
        page.wait_for_timeout(300)
        page.keyboard.press("p")                       # paused: the clock stands still
        page.wait_for_function("document.getElementById('status').textContent === 'paused'",
                               timeout=10000)
        t_a = page.text_content("#state")
        page.wait_for_timeout(400)
        t_b = page.text_content("#state")
        before = _pixels(page)  # still paused (see below)
        page.keyboard.press("p")
        z0 = page.eval_on_selector("#state", "e => JSON.parse(e.dataset.corner)[2]")
        page.keyboard.down("s")
        page.wait_for_timeout(1500)
        page.keyboard.up("s")
        z1 = page.eval_on_selector("#state", "e => JSON.parse(e.dataset.corner)[2]")
        # paused while the pixels are read: on a busy machine a software-drawn read takes
        # seconds, which the episode's 25 s would otherwise spend
        page.keyboard.press("p")
        page.wait_for_function("document.getElementById('status').textContent === 'paused'",
                               timeout=10000)
        after = _pixels(page)
        page.screenshot(path=str(tmp_path / "teleop-3d.png"))
        page.keyboard.press("p")
        # a Shift-drag across the view pulls the handle along the view's plane, and the tool
        # follows it (the camera looks at the bottle from +x, -y: right on screen is +x, +y)
        handle = lambda: np.array(page.eval_on_selector("#state", "e => JSON.parse(e.dataset.handle)"))
        corner = lambda: np.array(page.eval_on_selector("#state", "e => JSON.parse(e.dataset.corner)"))
        h0, c0 = handle(), corner()
        box = page.locator("#view3d").bounding_box()
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.keyboard.down("Shift")
        page.mouse.move(x, y)
        page.mouse.down()
        for i in range(1, 11):
            page.mouse.move(x + 8 * i, y, steps=2)
            page.wait_for_timeout(40)
        page.mouse.up()
        page.keyboard.up("Shift")
        page.wait_for_timeout(600)
        h1, c1 = handle(), corner()
        xr = page.get_attribute("#xr", "data-offered")
        headset_hidden = page.is_hidden("#headset")
        page.keyboard.down("Escape")
        page.wait_for_function("document.getElementById('status').textContent.startsWith('ended')",
                               timeout=30000)
        hz = float(page.get_attribute("#taught", "data-hz"))
        browser.close()
        assert t_a == t_b, (t_a, t_b)
        moved = (h1 - h0)[:3]
        assert np.linalg.norm(moved) > 0.01 and moved[0] + moved[1] > 0.01, (h0, h1)
        assert (c1 - c0)[:2] @ moved[:2] > 0, (c0, c1)  # the tool follows the handle
        # headless Chromium offers no headset: the page says so and keeps the 3-D view
        assert xr == "false" and headset_hidden
        assert z1 < z0 - 0.02, (z0, z1)  # the tool went down
        assert hz >= 30, hz
        assert len(before) > 10_000 and len(np.unique(before, axis=0)) > 20  # a scene
        assert (np.abs(after.astype(int) - before).sum(1) > 30).sum() > 200  # it moved
        # the service's two ports: the page's and its socket's (the teleoperation process)
        hosts = (srv.url.split("//")[1] + "/", srv.teleop_url.split("//")[1] + "/")
        assert requests and all(u.split("//")[1].startswith(hosts) for u in requests), requests
        sockets = [u for u in requests if u.startswith("ws")]
        assert sockets and all(u.split("//")[1].startswith(hosts[1]) for u in sockets), sockets
        assert any(u.endswith("/static/vendor/three/three.module.js") for u in requests)
        r = _own_demonstrations(srv, token, "bottle")
        demos = r["demonstrations"]
        assert len(demos) == 1 and demos[0]["mentor"] == "bottle-mentor"
        assert demos[0]["source"] == "human" and demos[0]["outcome"] == "failure"
        assert r["new_cells"] > 0


# the page's keys of the bottle's six handle axes, (plus, minus)
BOTTLE_KEYS = [("ArrowRight", "ArrowLeft"), ("ArrowUp", "ArrowDown"), ("w", "s"),
               ("l", "j"), ("i", "k"), ("q", "e")]


def _seen_state(corner, foot, rod, ball, ball_before, seconds):
    """The 12-D world state as the page shows it: the tool's corner, its angles from the
    foot and rod axes drawn (R = Rx Ry Rz: columns foot, rod x foot, rod), the ball, and
    the ball's velocity from the last two frames seen."""
    foot, rod = np.asarray(foot), np.asarray(rod)
    lateral = np.cross(rod, foot)
    angles = [np.arctan2(-rod[1], rod[2]), np.arcsin(np.clip(rod[0], -1, 1)),
              np.arctan2(-lateral[0], foot[0])]
    v = np.zeros(3) if ball_before is None else (np.subtract(ball, ball_before) / seconds)
    return np.concatenate([corner, angles, ball, v])


def _expert_episode(page, deadline_s=240):
    """One episode of the scripted expert at the page: on each new frame it reads what
    the page shows (the tool's corner and axes, the ball, the handle) and holds, per
    axis, the key that moves the handle toward its own set point (or none), as a mentor
    at the keyboard would; returns the page's final status and the frames between two
    reads (1: it kept up with every frame)."""
    import json
    import time

    from crowdskill.mentors.bottle import BottleExpert
    from crowdskill.service.teleop import BottleSession
    from crowdskill.space import wrap_angle
    rate, dt = BottleSession.RATE, 0.02
    expert, held, prev, gaps = BottleExpert(), [None] * 6, np.zeros(6), []
    last_t = ball_before = None
    read = ("() => { const e = document.getElementById('state').dataset; return [e.t, "
            "[e.corner, e.foot, e.rod, e.ball, e.handle], "
            "document.getElementById('status').textContent]; }")
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        t, shown, status = page.evaluate(read)
        if status.startswith(("reached", "ended", "error", "closed")):
            break
        if not t or (last_t is not None and float(t) <= last_t):
            page.wait_for_timeout(3)
            continue
        corner, foot, rod, ball, handle = (np.array(json.loads(v)) for v in shown)
        steps = 1 if last_t is None else max(1, round((float(t) - last_t) / dt))
        gaps.append(steps)
        last_t = float(t)
        expert(_seen_state(corner, foot, rod, ball, ball_before, steps * dt), steps * dt)
        ball_before = ball
        # the expert's control is KP (set point - tool), the page's spring KP (handle -
        # tool): the keys bring the handle to the expert's set point. Where the handle is
        # when the keys pressed now act: as shown, plus what the keys held since add first
        # (the page answers each frame with the keys held then)
        ahead = handle + prev * rate * dt
        err = expert.setpoint - ahead
        err[5] = wrap_angle(err[5])
        prev = np.clip(np.round(err / (rate * dt)), -1, 1)
        for axis, c in enumerate(prev):
            want = None if c == 0 else BOTTLE_KEYS[axis][0 if c > 0 else 1]
            if want != held[axis]:
                if held[axis]:
                    page.keyboard.up(held[axis])
                if want:
                    page.keyboard.down(want)
                held[axis] = want
    for k in held:
        if k:
            page.keyboard.up(k)
    if time.monotonic() >= end:
        page.keyboard.press("Escape")
    page.wait_for_function("/^(reached|ended|error|closed)/.test("
                           "document.getElementById('status').textContent)", timeout=30000)
    return page.text_content("#status"), gaps


def test_a_scripted_mentor_solves_the_bottle_through_the_page(tmp_path):
    """The scripted expert (:class:`~crowdskill.mentors.bottle.BottleExpert`) as a mentor
    at the page, by key presses alone, in the page's slow motion (a quarter of real time,
    so that a test machine's key events keep up with the frames): the ball comes out,
    and the library stores the demonstration as the mentor's success. The expert sees
    what the page shows (no velocities: the ball's from two frames). From start numbers
    0, 1, 2 (the page's field: the service draws the same start for a number), which
    the expert solves in simulation with a frame of lag (as it does 11 of 12 of the
    first twelve); a start it fails at the page is the next (three at most): a
    mentor at a page lags by more than a frame now and then."""
    from playwright.sync_api import sync_playwright
    token = add_mentor(tmp_path, "expert-at-the-page")
    with Server(tmp_path, libraries=("bottle",)) as srv, sync_playwright() as p:
        browser, page = _open_teleop(p, srv, token, "bottle", time_scale=0.25, seed=0)
        statuses = []
        for attempt in range(3):
            if attempt:
                page.fill("#seed", str(attempt))
                page.click("#start")
            page.wait_for_function("document.getElementById('view3d').dataset.ready === '1' && "
                                   "document.getElementById('status').textContent === 'driving'",
                                   timeout=20000)
            status, gaps = _expert_episode(page)
            statuses.append((status, float(np.mean(np.array(gaps) > 1))))
            if status.startswith("reached"):
                break
        browser.close()
        assert statuses[-1][0].startswith("reached"), statuses
        assert statuses[-1][1] < 0.5, statuses  # it drove at the page's rate, mostly
        demos = _own_demonstrations(srv, token, "bottle")["demonstrations"]
        assert len(demos) == len(statuses)
        assert demos[-1]["outcome"] == "success" and demos[-1]["mentor"] == "expert-at-the-page"
