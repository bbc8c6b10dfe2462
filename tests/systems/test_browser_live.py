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


def _lines_until(stream, pattern, seen, timeout=600.0):
    t0 = time.monotonic()
    for line in stream:
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m
        if time.monotonic() - t0 > timeout:
            break
    raise AssertionError(f"no {pattern!r} in the run's output:\n{''.join(seen[-30:])}")


@needs_chromium
def test_moving_the_goal_slider_in_the_browser_changes_the_runs_goal(tmp_path):
    summary, html = tmp_path / "summary.json", tmp_path / "replay.html"
    cmd = [sys.executable, str(REPO / "diagrams" / "pick_and_place.py"), "--kinematic", "--realtime", "--interactive",
           "--goal", "low_back@0", "--summary", str(summary), "--html", str(html)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    seen, page_errors = [], []
    try:
        url = _lines_until(run.stderr, r"live Meshcat at (\S+)", seen).group(1)
        _lines_until(run.stderr, r"simulating", seen)
        t_sim = time.monotonic()
        flags = [f for f in RENDER_FLAGS if f != "--headless" and not f.startswith(("--enable-logging", "--v="))]
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=flags)
            page = browser.new_page()
            page.on("pageerror", lambda e: page_errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("() => window.viewer !== undefined", timeout=30000)
            page.locator(".dg.main .close-button").first.click()  # open the controls panel
            row = page.locator(".dg li.cr", has_text=SLIDER)
            row.wait_for(timeout=15000)
            # During the carry (the box is lifted at 4.3 s of the skill), well before it slides in.
            time.sleep(max(0.0, 4.5 - (time.monotonic() - t_sim)))
            box = row.locator("input")
            box.fill(f"{MOVE_CM:g}")
            box.press("Enter")
            moved_at = time.monotonic() - t_sim
            time.sleep(0.5)
            browser.close()
        out, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, (summary.read_text() if summary.exists() else "") + "".join(seen) + err + out
    assert not page_errors
    s = json.loads(summary.read_text())
    assert s["goal_changes"] == 1
    goals = s["interactive"]["goals"]
    assert len(goals) == 2 and goals[1]["goal"].startswith("low_back+dx0.0000+dy0.0200")
    # The change took effect when the slider moved (the clock is paced to the wall's; "simulating" is printed
    # a little before the clock starts, so the two agree to about a second).
    assert abs(goals[1]["time"] - moved_at) < 1.5, (goals[1]["time"], moved_at)
    assert abs(goals[1]["position"][1] - goals[0]["position"][1] - MOVE_CM / 100) < 1e-9
    assert s["leader_readaptations"] == 1
    assert s["box_final_position_error_m"] < 0.02  # against the goal the slider made
    assert s["closed_chain_command_error_max_m"] < 1e-9
    assert s["recording"] is True and html.stat().st_size > 100_000  # the replay is still written


@needs_chromium
def test_a_swap_after_the_release_is_refused_and_stop_ends_the_run(tmp_path):
    summary, html = tmp_path / "summary.json", tmp_path / "replay.html"
    cmd = [sys.executable, str(REPO / "diagrams" / "pick_and_place.py"), "--kinematic", "--realtime", "--interactive",
           "--goal", "low_back@0", "--summary", str(summary), "--html", str(html)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=tmp_path)
    seen = []
    try:
        url = _lines_until(run.stderr, r"live Meshcat at (\S+)", seen).group(1)
        _lines_until(run.stderr, r"simulating", seen)
        t_sim = time.monotonic()
        flags = [f for f in RENDER_FLAGS if f != "--headless" and not f.startswith(("--enable-logging", "--v="))]
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=flags)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("() => window.viewer !== undefined", timeout=30000)
            page.locator(".dg.main .close-button").first.click()
            swap = page.locator(".dg li.cr", has_text="swap leader")
            swap.wait_for(timeout=15000)
            # After the release (9.0 s of the skill; the run's planned end is 11.8 s): a swap is refused.
            time.sleep(max(0.0, 9.8 - (time.monotonic() - t_sim)))
            swap.click()
            time.sleep(0.3)
            page.locator(".dg li.cr", has_text="stop").click()
            stopped_at = time.monotonic() - t_sim
            time.sleep(0.5)
            browser.close()
        out, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    s = json.loads(summary.read_text())
    live = s["interactive"]
    assert len(live["swaps_refused"]) == 1, live
    assert "the box is not held" in live["swaps_refused"][0]["reason"]
    assert live["stopped_at_s"] is not None and abs(live["stopped_at_s"] - stopped_at) < 1.5
    assert live["stopped_at_s"] < 11.7  # before the planned end: the stop ended it
    assert s["duration_s"] == pytest.approx(live["stopped_at_s"], abs=2.0 / 30)  # the run ended there
    assert s["goal_changes"] == 0 and all(g["leader"] == "left" for g in live["goals"])
    assert html.stat().st_size > 100_000  # the replay is written all the same
