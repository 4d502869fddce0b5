"""jaxuav.envs.uav.replay writes a self-contained HTML page that a real (headless) Chromium draws.

The browser test loads the page through chromedriver, records every JavaScript error, checks
that plotly built the WebGL scene with all traces, drives the page's own slider and dropdown,
and looks at a screenshot for the drawn scene. Without Chromium it is skipped, except under CI
(CI set), where a missing browser is a failure.
"""

from __future__ import annotations

import io
import os
import re
import shutil

import jax
import numpy as np
import pytest
from PIL import Image

from jaxuav.baselines import random_action, reference_policy
from jaxuav.envs.uav import UAVEnv
from jaxuav.evaluation import rollout_episode
from jaxuav.envs.uav.replay import replay_figure, write_replay_html

WINDOW = (1400, 900)  # px
# Catch errors thrown before the test can look (plotly draws while the page loads).
ERROR_HOOK = """
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message)));
window.addEventListener('unhandledrejection', e => window.__errors.push(String(e.reason)));
"""


@pytest.fixture(scope="module")
def episodes():
    env = UAVEnv(num_uavs=2, num_obstacles=2)
    params = env.default_params.replace(max_steps=30)
    guided = rollout_episode(env, reference_policy(env, params), jax.random.key(0), params)
    drifting = rollout_episode(env, random_action, jax.random.key(1), params)
    return [(*guided, "reference"), (*drifting, "random")], params


@pytest.fixture(scope="module")
def page(episodes, tmp_path_factory):
    eps, params = episodes
    return write_replay_html(eps, params, tmp_path_factory.mktemp("replay") / "replay.html",
                             title="replay test")


def test_page_is_self_contained(episodes, page):
    html = page.read_text(encoding="utf-8")
    assert not re.search(r"<script[^>]*\bsrc=", html)  # plotly.js is inline, nothing fetched
    assert "<title>replay test</title>" in html
    assert len(html) < 8_000_000
    eps, params = episodes
    fig = replay_figure(eps, params)
    assert len(fig.data) == 1 + sum(len(replay_figure([ep], params).data) - 1 for ep in eps)
    assert len(fig.frames) == max(len(traj["pos"]) for traj, _, _ in eps)


def _browser():
    """A headless Chromium under selenium, or a skip (a failure under CI) if there is none."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    chromedriver = shutil.which("chromedriver")
    try:
        from selenium import webdriver
    except ImportError:
        webdriver = None
    missing = [name for name, found in [("chromium", chromium), ("chromedriver", chromedriver),
                                        ("selenium", webdriver)] if not found]
    if missing:
        reason = f"the browser test needs {', '.join(missing)}"
        if os.environ.get("CI"):
            pytest.fail(reason + " (required under CI)")
        pytest.skip(reason)
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                 # WebGL without a GPU: Chromium's software renderer (SwiftShader), which recent
                 # Chromium versions only give pages when told to.
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 f"--window-size={WINDOW[0]},{WINDOW[1]}"]:
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options,
                            service=webdriver.ChromeService(executable_path=chromedriver))


def test_page_draws_in_chromium(episodes, page):
    from selenium.webdriver.support.ui import WebDriverWait

    eps, params = episodes
    expected = len(replay_figure(eps, params).data)
    # Traces of each episode alone, the arena box included, its UAV markers last.
    alone = [len(replay_figure([ep], params).data) for ep in eps]
    driver = _browser()
    try:
        driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": ERROR_HOOK})
        driver.get(page.as_uri())
        WebDriverWait(driver, 30).until(lambda d: d.execute_script(
            "const gd = document.getElementById('replay');"
            "return !!(gd && gd._fullLayout && gd._fullData) || window.__errors.length > 0;"))
        scene = driver.execute_script("""
            const gd = document.getElementById('replay');
            const scene = gd._fullLayout.scene._scene;
            return {traces: gd._fullData.length,
                    shown: gd.data.filter(t => t.visible !== false).length,
                    webgl: !!(scene && scene.glplot),
                    canvas: !!gd.querySelector('.gl-container canvas'),
                    text: document.body.innerText};
        """)
        assert driver.execute_script("return window.__errors") == []
        assert "WebGL is not supported" not in scene["text"]
        assert scene["webgl"] and scene["canvas"]
        assert scene["traces"] == expected
        assert scene["shown"] == alone[0]  # the arena and the first episode

        # The slider's own step 5 moves the UAV markers (the first episode's last trace).
        cursor_x = driver.execute_async_script("""
            const [cursor, done] = arguments;
            const gd = document.getElementById('replay');
            const step = gd.layout.sliders[0].steps[5];
            Plotly.animate(gd, ...step.args).then(() => done(Array.from(gd._fullData[cursor].x)));
        """, alone[0] - 1)
        np.testing.assert_allclose(np.asarray(cursor_x, float), eps[0][0]["pos"][5, :, 0],
                                   atol=1e-3)

        # The dropdown's second entry shows the second episode instead.
        shown = driver.execute_async_script("""
            const done = arguments[arguments.length - 1];
            const gd = document.getElementById('replay');
            const button = gd.layout.updatemenus[1].buttons[1];
            Plotly.update(gd, ...button.args).then(() => done(
                [gd.data.map(t => t.visible !== false), gd._fullLayout.title.text]));
        """)
        visible, title = shown
        assert visible == [True] + [False] * (alone[0] - 1) + [True] * (alone[1] - 1)
        assert title.startswith("replay test | random:")

        # Without the legend, every strongly coloured pixel is the WebGL scene's.
        driver.execute_async_script("""
            const done = arguments[arguments.length - 1];
            Plotly.relayout(document.getElementById('replay'), {showlegend: false})
                .then(() => requestAnimationFrame(() => requestAnimationFrame(() => done())));
        """)
        rgb = np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB"))
        saturation = rgb.max(axis=-1).astype(int) - rgb.min(axis=-1)
        assert (saturation > 80).sum() > 300  # about 1000 drawn here, none for an empty scene

        assert driver.execute_script("return window.__errors") == []
        severe = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert severe == []
    finally:
        driver.quit()
