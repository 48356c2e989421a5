"""The web view in a real headless browser (Debian's chromium, driven by Selenium).

- live: ``gcs start --sim`` serves the page; the vehicles move on it; a click on the top view at
  the pixel of a chosen world point, confirmed, sets a goal the planner accepts (shown on the
  page), and the swarm flies there (checked on the page and through the bus's status query);
  then "Land all", confirmed, lands it.
- replay: ``gcs replay`` of a ``gcs simulate --log``; play moves the vehicles, pause stops them.

Set ``GCS_WEB_SCREENSHOT=DIR`` to keep screenshots of both runs in DIR.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from gcs.bus.clients import query_mission_status
from gcs.bus.keys import KeySpace
from gcs.bus.session import SessionOptions
from tests.support.aio import run
from tests.support.net import free_tcp_port
from tests.web.browser import SKIP_REASON, chrome, have_browser

pytestmark = pytest.mark.skipif(not have_browser(), reason=SKIP_REASON)

HERE = Path(__file__).resolve().parent
_ENTRY = Path(sys.executable).parent / "gcs"
GCS = [str(_ENTRY)] if _ENTRY.exists() else [sys.executable, "-m", "gcs.cli.main"]
CLICK = (1.6, 3.8)  # m, world ENU: the goal the test clicks (the mission's goal is [5, 4])


def wait_for(predicate: Callable[[], Any], timeout_s: float, what: str,
             every_s: float = 0.25) -> Any:
    """Poll ``predicate`` until truthy; fail after ``timeout_s`` (a guard, not a speed test)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


class Proc:
    """A gcs subprocess whose stdout lines are read by a thread."""

    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen(GCS + args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, cwd=HERE.parents[1])
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line.rstrip())

    def wait_line(self, start: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.p.poll() is not None:
                    break
                continue
            self.seen.append(line)
            if line.startswith(start):
                return line
        raise AssertionError(f"no line {start!r} from gcs; it said: {self.seen[-20:]}")

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(10)


@pytest.fixture
def browser() -> Iterator[Any]:
    d = chrome()
    try:
        yield d
    finally:
        d.quit()


def positions(d: Any) -> dict[str, tuple[float, float, float]]:
    """Each vehicle's world position, as the top view's SVG elements carry it."""
    rows = d.execute_script(
        "return [...document.querySelectorAll('#top .vehicle')].map("
        "g => [g.dataset.vehicleId, +g.dataset.x, +g.dataset.y, +g.dataset.z])")
    return {r[0]: (r[1], r[2], r[3]) for r in rows}


def barycenter(p: dict[str, tuple[float, float, float]]) -> tuple[float, float]:
    return (sum(v[0] for v in p.values()) / len(p), sum(v[1] for v in p.values()) / len(p))


def pixel_of(d: Any, x: float, y: float) -> tuple[float, float, float]:
    """The top view's pixel offset from its centre of world (x, y), computed here from the SVG's
    viewBox and its box on screen (preserveAspectRatio xMidYMid meet), and metres per pixel."""
    box = d.execute_script(
        "const s = document.getElementById('top'); const r = s.getBoundingClientRect();"
        "const v = s.viewBox.baseVal; return [r.width, r.height, v.x, v.y, v.width, v.height];")
    w, h, vx, vy, vw, vh = box
    scale = min(w / vw, h / vh)  # px per m
    ox, oy = (w - vw * scale) / 2, (h - vh * scale) / 2
    px, py = ox + (x - vx) * scale, oy + (-y - vy) * scale
    return px - w / 2, py - h / 2, 1.0 / scale


def snap(d: Any, name: str) -> None:
    out = os.environ.get("GCS_WEB_SCREENSHOT")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        d.save_screenshot(str(Path(out) / name))


def test_live_page_shows_moving_vehicles_and_flies_a_goal_set_by_click(browser: Any) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    http, bus = free_tcp_port(), free_tcp_port()
    proc = Proc(["start", "--sim", "--mission", str(HERE / "click_goal.yaml"), "-q",
                 "--web", f"127.0.0.1:{http}", "--listen", f"tcp/127.0.0.1:{bus}"])
    try:
        url = proc.wait_line("web view: ", 60).split("web view: ", 1)[1].strip()
        assert url == f"http://127.0.0.1:{http}"
        d = browser
        d.get(url)
        wait_for(lambda: len(positions(d)) == 4, 60, "four vehicles on the top view")
        wait_for(lambda: d.find_element(By.ID, "phase").get_attribute("data-phase") == "goals",
                 90, "the goals phase")
        # The vehicles move on the page: their drawn positions change between two reads.
        before = positions(d)
        moved = wait_for(lambda: max(math.dist(before[k], v) for k, v in positions(d).items())
                         > 0.05 and positions(d), 20, "vehicles moving on the page")
        assert set(moved) == set(before)
        # A goal set by clicking the top view at the pixel of CLICK, then confirmed.
        top = d.find_element(By.ID, "top")
        dx, dy, m_per_px = pixel_of(d, *CLICK)
        ActionChains(d).move_to_element_with_offset(top, round(dx), round(dy)).click().perform()
        confirm = d.find_element(By.ID, "goal-confirm")
        wait_for(confirm.is_displayed, 5, "the confirm step")
        assert d.find_element(By.ID, "goal-z").get_attribute("value") == "1.0"
        d.find_element(By.ID, "goal-send").click()
        result = d.find_element(By.ID, "goal-result")
        wait_for(lambda: result.get_attribute("data-state") in ("accepted", "refused"), 20,
                 "the planner's answer on the page")
        assert result.get_attribute("data-state") == "accepted", result.text
        assert "accepted by the planner" in result.text
        tol = 1.5 * m_per_px + 0.01  # a pixel's worth, and the page's rounding to 1 cm

        def at_click(xy: Any) -> bool:
            return bool(xy) and abs(xy[0] - CLICK[0]) <= tol and abs(xy[1] - CLICK[1]) <= tol

        # The planner flies it: its status (through the bus) has the clicked goal ... An
        # accepted goal is flown from the next control step, and the status a query reads is
        # the last one the loop published: on a loaded machine the answer can come first.
        def status_with_click() -> Any:
            st = run(query_mission_status(
                SessionOptions(connect=(f"tcp/127.0.0.1:{bus}",), mode="client"),
                KeySpace.for_mission("webclick")), 20)
            return st if at_click(st.goal) else None

        status = wait_for(status_with_click, 10, "the clicked goal in the planner's status")
        assert status.goal[2] == pytest.approx(1.0)
        assert status.goal_source.startswith("web")
        # ... the page shows it, and the swarm's barycenter gets there.
        def drawn_goal() -> list[float] | None:
            g = d.execute_script("const g = document.getElementById('live-goal');"
                                 "return g && [+g.dataset.x, +g.dataset.y];")
            # Until the next status update the page may still draw the mission's goal.
            return g if at_click(g) else None

        wait_for(drawn_goal, 10, "the clicked goal drawn as the goal flown")
        start = math.dist(barycenter(positions(d)), CLICK)
        wait_for(lambda: math.dist(barycenter(positions(d)), CLICK) < 0.45, 90,
                 f"the barycenter at the clicked goal (it started {start:.2f} m away)")
        snap(d, "live.png")
        # Land all, after a confirmation: the planner lands the swarm.
        d.find_element(By.ID, "land-all").click()
        modal = d.find_element(By.ID, "land-modal")
        wait_for(modal.is_displayed, 5, "the land confirmation")
        d.find_element(By.ID, "land-confirm").click()
        land = d.find_element(By.ID, "land-result")
        wait_for(lambda: land.get_attribute("data-state") in ("ok", "error"), 20, "land sent")
        assert land.get_attribute("data-state") == "ok", land.text
        wait_for(lambda: d.find_element(By.ID, "phase").get_attribute("data-phase")
                 in ("land", "done"), 30, "the swarm landing")
    finally:
        proc.stop()


def test_replay_page_plays_and_pauses(browser: Any, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    log = tmp_path / "flight.jsonl"
    subprocess.run([*GCS, "simulate", "--mission", str(HERE / "click_goal.yaml"), "-q",
                    "--log", str(log)], check=True, timeout=120, cwd=HERE.parents[1])
    http = free_tcp_port()
    proc = Proc(["replay", str(log), "--http", f"127.0.0.1:{http}", "--speed", "8"])
    try:
        url = proc.wait_line("replay: ", 30).split("replay: ", 1)[1].split()[0]
        d = browser
        d.get(url)
        wait_for(lambda: len(positions(d)) == 4, 30, "four vehicles on the replay")
        assert d.find_element(By.ID, "replay-bar").is_displayed()
        assert not d.find_element(By.ID, "actions-live").is_displayed()  # no actions
        assert d.find_elements(By.CSS_SELECTOR, "#top.nogoal")  # no click-to-goal
        first = positions(d)
        time.sleep(0.5)
        assert positions(d) == first  # paused at the start
        play = d.find_element(By.ID, "play")
        play.click()
        wait_for(lambda: play.get_attribute("data-playing") == "1", 10, "playing")
        wait_for(lambda: max(math.dist(first[k], v) for k, v in positions(d).items()) > 0.3,
                 30, "vehicles moving in the replay")
        play.click()
        wait_for(lambda: play.get_attribute("data-playing") == "0", 10, "paused")
        time.sleep(0.3)  # an update in flight when pausing may still land
        paused = positions(d)
        time.sleep(1.0)
        assert positions(d) == paused  # pause stops them
        snap(d, "replay.png")
    finally:
        proc.stop()
