"""The live page of an ``--interactive`` run in a real browser: headless Chromium (driven by Playwright, the
system's Chromium, never a downloaded one) moves the goal slider while the diagram runs, and the run's summary
shows the goal change it caused -- and the box going there.

Skips only where no Chromium or no Playwright is found.
"""

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drake_lfd.systems.browser_check import RENDER_FLAGS, find_chromium

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = find_chromium()
sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed (pip install playwright)")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium found (apt-get install chromium)")

#: the slider moved, and by how much (cm): the box's goal moves 2 cm along the board
SLIDER, MOVE_CM = "goal y (cm)", 2.0


class _RunOutput:
    """The run's stderr read on a thread (so the run never blocks on a full pipe): every line, and the
    simulated time it last reported (``simulated time <t> s``, every 0.25 s of simulated time)."""

    def __init__(self, stream):
        self.lines, self.sim_time, self._cond = [], -1.0, threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for line in stream:
            m = re.match(r"simulated time (\S+) s", line)
            with self._cond:
                self.lines.append(line)
                if m:
                    self.sim_time = float(m.group(1))
                self._cond.notify_all()
        with self._cond:
            self.lines.append(None)  # end of the stream
            self._cond.notify_all()

    def wait_for(self, what, timeout=600.0):
        """Until ``what(self)`` holds (under the lock), the stream ends, or ``timeout`` s pass."""
        with self._cond:
            if not self._cond.wait_for(lambda: what(self) or (self.lines and self.lines[-1] is None), timeout):
                raise AssertionError(f"timed out waiting for the run:\n{self.text()[-3000:]}")
            if not what(self):
                raise AssertionError(f"the run ended first:\n{self.text()[-3000:]}")

    def line_matching(self, pattern, timeout=600.0):
        found = []

        def seen(out):
            found[:] = [m for m in (re.search(pattern, ln) for ln in out.lines if ln) if m][:1]
            return bool(found)

        self.wait_for(seen, timeout)
        return found[0]

    def wait_sim_time(self, t, timeout=600.0):
        """Until the run reports a simulated time >= ``t`` s; the time it reported."""
        self.wait_for(lambda out: out.sim_time >= t, timeout)
        return self.sim_time

    def text(self):
        self._thread.join(timeout=0)
        return "".join(ln for ln in list(self.lines) if ln)


@needs_chromium
def test_moving_the_goal_slider_in_the_browser_changes_the_runs_goal(tmp_path):
    summary, html = tmp_path / "summary.json", tmp_path / "replay.html"
    cmd = [sys.executable, str(REPO / "diagrams" / "pick_and_place.py"), "--kinematic", "--realtime", "--interactive",
           "--goal", "low_back@0", "--wait-for-start", "--summary", str(summary), "--html", str(html)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    page_errors = []
    err = _RunOutput(run.stderr)
    try:
        url = err.line_matching(r"live Meshcat at (\S+)").group(1)
        flags = [f for f in RENDER_FLAGS if f != "--headless" and not f.startswith(("--enable-logging", "--v="))]
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=flags)
            page = browser.new_page()
            page.on("pageerror", lambda e: page_errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("() => window.viewer !== undefined", timeout=120000)
            page.locator(".dg.main .close-button").first.click()  # open the controls panel
            row = page.locator(".dg li.cr", has_text=SLIDER)
            row.wait_for(timeout=120000)
            # The run starts when the page's controls are ready (a busy machine takes long to draw the page).
            page.locator(".dg li.cr", has_text="start").click()
            # During the carry (the box is lifted at 4.3 s of the skill), well before it slides in. Paced by
            # the simulated time the run reports, not the wall's: a busy machine keeps the run behind the wall.
            box = row.locator("input")
            before = err.wait_sim_time(4.5)
            box.fill(f"{MOVE_CM:g}")
            box.press("Enter")
            time.sleep(0.5)
            after = err.sim_time
            browser.close()
        out = run.stdout.read()
        run.wait(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, (summary.read_text() if summary.exists() else "") + err.text() + out
    assert not page_errors
    s = json.loads(summary.read_text())
    assert s["goal_changes"] == 1
    goals = s["interactive"]["goals"]
    assert len(goals) == 2 and goals[1]["goal"].startswith("low_back+dx0.0000+dy0.0200")
    # The change took effect when the slider moved: after the simulated time reported before the move, and
    # within a second of simulated time after the one reported half a second of wall time later (the page sends
    # the value, the next tick reads it; reports come every 0.25 s of simulated time).
    assert before - 1 / 30 <= goals[1]["time"] <= after + 1.0, (goals[1]["time"], before, after)
    assert abs(goals[1]["position"][1] - goals[0]["position"][1] - MOVE_CM / 100) < 1e-9
    assert s["leader_readaptations"] == 1
    assert s["box_final_position_error_m"] < 0.02  # against the goal the slider made
    assert s["closed_chain_command_error_max_m"] < 1e-9
    assert s["recording"] is True and html.stat().st_size > 100_000  # the replay is still written


@needs_chromium
def test_a_swap_after_the_release_is_refused_and_stop_ends_the_run(tmp_path):
    summary, html = tmp_path / "summary.json", tmp_path / "replay.html"
    cmd = [sys.executable, str(REPO / "diagrams" / "pick_and_place.py"), "--kinematic", "--realtime", "--interactive",
           "--goal", "low_back@0", "--wait-for-start", "--summary", str(summary), "--html", str(html)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=tmp_path)
    err = _RunOutput(run.stderr)
    try:
        url = err.line_matching(r"live Meshcat at (\S+)").group(1)
        flags = [f for f in RENDER_FLAGS if f != "--headless" and not f.startswith(("--enable-logging", "--v="))]
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=flags)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("() => window.viewer !== undefined", timeout=120000)
            page.locator(".dg.main .close-button").first.click()
            swap = page.locator(".dg li.cr", has_text="swap leader")
            swap.wait_for(timeout=120000)
            page.locator(".dg li.cr", has_text="start").click()
            # After the release (9.0 s of the skill; the run's planned end is 11.8 s): a swap is refused.
            # Paced by the simulated time the run reports (see the first test).
            err.wait_sim_time(9.8)
            swap.click()
            time.sleep(0.3)
            stop = page.locator(".dg li.cr", has_text="stop")
            before = err.sim_time
            stop.click()
            time.sleep(0.5)
            after = err.sim_time
            browser.close()
        run.stdout.read()
        run.wait(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    s = json.loads(summary.read_text())
    live = s["interactive"]
    assert len(live["swaps_refused"]) == 1, live
    assert "the box is not held" in live["swaps_refused"][0]["reason"]
    assert live["stopped_at_s"] is not None
    assert before - 1 / 30 <= live["stopped_at_s"] <= after + 1.0, (live["stopped_at_s"], before, after)
    assert live["stopped_at_s"] < 11.7  # before the planned end: the stop ended it
    assert s["duration_s"] == pytest.approx(live["stopped_at_s"], abs=2.0 / 30)  # the run ended there
    assert s["goal_changes"] == 0 and all(g["leader"] == "left" for g in live["goals"])
    assert html.stat().st_size > 100_000  # the replay is written all the same
