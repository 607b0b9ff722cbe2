"""A deployment recording in the Rerun web viewer, in a real (headless) browser.

``swim-flow view --no-open`` serves a SWIM recording on 127.0.0.1; headless Chromium (Debian's
``chromium``, driven by the PyPI ``playwright`` package, software WebGL through SwiftShader) opens
the printed address; the test waits for the viewer (``window._handle``), for the recording to be
in it (its recording id and the blueprint's views in the viewer's state), checks that it has not
panicked, and saves a screenshot a person can look at: ``recordings/screenshots/web_viewer_<name>.png``.

By default the recording is a small synthetic SWIM run written by the test; set
``SWIM_FLOW_VIEW_RRD=path/to/trial-00.rrd`` to look at a real one (how
``docs/images/swim_recording.png`` was made).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
from flow_helpers import processes_with, read_view_url  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "recordings" / "screenshots"
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]


def _recording(tmp_path: Path) -> Path:
    given = os.environ.get("SWIM_FLOW_VIEW_RRD")
    if given:
        return Path(given)
    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic_rrd import write_run

    p = tmp_path / "swim-synthetic.rrd"
    write_run(p, "swim", recording_id=f"swim-synthetic-{uuid.uuid4().hex[:8]}")
    return p


def test_swim_recording_loads_in_the_web_viewer(tmp_path):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium): no browser to load the viewer")
    pw = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed (test extra)")
    from rerun.chunk import RrdReader

    rrd = _recording(tmp_path)
    rid = RrdReader(rrd).recordings()[0].recording_id
    marker = uuid.uuid4().hex
    t0 = time.monotonic()
    view = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "view", "--no-open", "--port", "0",
                             "--web-viewer-port", "0", str(rrd)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "SWIM_VIEW_TEST": marker})
    timings: dict[str, float] = {}
    shot = SHOTS / f"web_viewer_{rrd.stem}.png"
    try:
        url, out = read_view_url(view)
        assert url, f"swim-flow view printed no address: {out!r} {view.poll()} {view.stderr.read() if view.poll() is not None else ''}"
        timings["served_s"] = time.monotonic() - t0
        with pw.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1600, "height": 900})
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                t1 = time.monotonic()
                page.goto(url)
                page.wait_for_function("() => window._handle !== undefined", timeout=60_000, polling=500)
                timings["viewer_started_s"] = time.monotonic() - t1
                # the recording is in the viewer once its id (and the blueprint's views) are in its state
                page.wait_for_function(
                    "rid => new TextDecoder().decode(window._handle.viewer_state()).includes('recording_id=' + rid)",
                    arg=rid, timeout=120_000, polling=1000)
                timings["recording_loaded_s"] = time.monotonic() - t1
                state = page.evaluate("() => new TextDecoder().decode(window._handle.viewer_state())")
                assert "virtual_world" in state and "camera/frame" in state, "the SWIM blueprint's views are missing"
                assert not page.evaluate("() => window._handle.has_panicked()"), page.evaluate(
                    "() => window._handle.panic_message()")
                # the file streams in over a while (the viewer follows the newest data as it comes):
                # loaded when the viewer's state stops changing, then the views get a moment to draw
                last, same, t_wait = None, 0, time.monotonic()
                while same < 3 and time.monotonic() - t_wait < 240:
                    page.wait_for_timeout(2_000)
                    now = page.evaluate("() => Array.from(window._handle.viewer_state()).join(',')")
                    same = same + 1 if now == last else 0
                    last = now
                assert same >= 3, "the viewer's state kept changing for 240 s (still loading?)"
                timings["settled_s"] = time.monotonic() - t1
                page.wait_for_timeout(3_000)
                SHOTS.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(shot))
                timings["screenshot_s"] = time.monotonic() - t1
                assert not page.evaluate("() => window._handle.has_panicked()"), page.evaluate(
                    "() => window._handle.panic_message()")
                assert page.evaluate("() => document.getElementById('the_canvas_id') !== null"), "the viewer crashed"
                assert not errors, errors
            finally:
                browser.close()
        import matplotlib.image as mpimg

        img = mpimg.imread(shot)
        assert img.shape[:2] == (900, 1600)
        assert img[..., :3].std() > 0.05, "the screenshot is blank"
        (shot.with_suffix(".json")).write_text(json.dumps({"recording": str(rrd), **timings}, indent=1))
        print(f"screenshot {shot}; " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    finally:
        if view.poll() is None:
            view.send_signal(signal.SIGTERM)
            try:
                view.wait(15)
            except subprocess.TimeoutExpired:
                view.kill()
        deadline = time.monotonic() + 10
        while processes_with(marker) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = processes_with(marker)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    assert view.returncode == 0, view.stderr.read()
    assert not left, f"processes left running after swim-flow view stopped: {left}"
