"""The viewer in a real browser: headless Chromium (Debian's package, driven by playwright) loads
the page, waits for the scene, and its screenshot shows the hand and the cloud. Slow (a browser
start, software WebGL); CI runs it with the system chromium."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from shapegrasp.viewer.scene import PlanView

pytestmark = pytest.mark.slow


def _browser() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("SHAPEGRASP_BROWSER_TESTS") == "1":
        pytest.fail("no chromium on PATH (apt-get install -y chromium)")
    pytest.skip("no chromium on PATH (apt-get install -y chromium); set SHAPEGRASP_BROWSER_TESTS=1 to require it")


def screenshot(port: int, path, wait_for_text: str | None = None) -> np.ndarray:
    from PIL import Image
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=_browser(), args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
        )
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 760})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("canvas", timeout=60_000)
            if wait_for_text:
                page.get_by_text(wait_for_text).first.wait_for(timeout=60_000)
            page.wait_for_timeout(2500)  # nodes fade in
            page.screenshot(path=str(path))
        finally:
            browser.close()
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def _counts(img: np.ndarray) -> tuple[int, int]:
    """Red (the selected hand) and blue (the object's points) pixels of the 3D canvas, left of the
    GUI panel and below the browser's notice (whose buttons are blue too)."""
    h, w, _ = img.shape
    img = img[int(0.22 * h) :, : int(0.64 * w)]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    red = (r > 140) & (r - g > 60) & (r - b > 60)
    blue = (b > 140) & (r < 120) & (b - r > 50) & (b - g > 20)
    return int(red.sum()), int(blue.sum())


def test_the_page_shows_the_hand_and_the_cloud(viser_server, bundled_plan, sim_gripper, tmp_path):
    empty = screenshot(viser_server.get_port(), tmp_path / "empty.png")  # before the scene exists
    plan, pts = bundled_plan
    PlanView(viser_server, plan, sim_gripper("franka"), pts, top=5)
    shot = screenshot(viser_server.get_port(), tmp_path / "plan.png", wait_for_text="#1 of")
    red0, blue0 = _counts(empty)
    red, blue = _counts(shot)
    assert red > 2000, f"the hand is not on the page ({red} red pixels)"
    assert blue > 300, f"the cloud is not on the page ({blue} blue pixels)"
    assert red0 < 500 and blue0 < 300  # the axes triad alone is neither
