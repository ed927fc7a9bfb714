"""The web page at ``/``: served open, and driven end to end in headless Chromium (Selenium) against the
real ``serve`` (uvicorn + a worker): sign in, upload a clip with a progress bar, watch the job list move
to ``succeeded``, open the job, see its preview images and instructions, download the archive.

The browser test skips, with the reason, when Debian's ``chromium``/``chromium-driver`` or the
``selenium`` package is missing (``.ci/run`` installs them). Its screenshot is kept as a test artefact
under ``artifacts/web/`` at the repository root.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import httpx
import pytest
from svc_helpers import REPO, TOKENS, Server, check_archive

ARTIFACTS = REPO / "artifacts" / "web"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
INSTRUCTION = "push the box across the table"


def test_page_is_open_and_local(server):
    """``/`` and its assets need no token, and the page loads nothing from another origin."""
    r = httpx.get(server.url + "/", timeout=10)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert 'src="/web/app.js"' in html and 'href="/web/app.css"' in html
    assert "http://" not in html and "https://" not in html, "the page must not load anything from elsewhere"
    for asset, kind in (("/web/app.js", "javascript"), ("/web/app.css", "text/css")):
        a = httpx.get(server.url + asset, timeout=10)
        assert a.status_code == 200 and kind in a.headers["content-type"], (asset, a.headers)
        assert "https://" not in a.text and "http://" not in a.text
    assert httpx.get(server.url + "/web/nope.js", timeout=10).status_code == 404
    # The API behind it still wants a token; the page is not a way around that.
    assert httpx.get(server.url + "/v1/jobs", timeout=10).status_code == 401
    # The page is not part of the API's OpenAPI document.
    assert "/" not in httpx.get(server.url + "/openapi.json", timeout=10).json()["paths"]


@pytest.fixture(scope="module")
def web_clip(tmp_path_factory) -> Path:
    """A 320x240, 28-frame clip from a static camera with the box moving in frames 4..20: the default
    (motion-event) chunking finds one chunk in it."""
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    seq = render(SceneSpec(width=320, height=240, camera="static", object_motion=[(4, 20)], n_frames=28, seed=3))
    return write_video(tmp_path_factory.mktemp("web_clip") / "box_push.mp4", seq.rgb, seq.fps)


@pytest.fixture(scope="module")
def web_server(tmp_path_factory):
    """The service with its defaults (event chunking, previews on by default): an empty base config."""
    d = tmp_path_factory.mktemp("svc_web")
    cfg = d / "defaults.json"
    cfg.write_text("{}")
    srv = Server(d / "data", cfg, workers=1, lease_s=10.0, heartbeat_s=1.0)
    yield srv
    srv.stop()


@pytest.fixture
def browser(tmp_path):
    if not CHROMIUM or not CHROMEDRIVER:
        pytest.skip("headless browser test: chromium and chromedriver are not installed "
                    "(Debian: apt-get install chromium chromium-driver; .ci/run does this as root)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="headless browser test: pip install selenium "
                                    "(in the 'test' extra)")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu", "--window-size=1280,1300",
              "--no-first-run", "--disable-extensions", "--disable-background-networking",
              f"--user-data-dir={tmp_path / 'chromium-profile'}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})  # console messages, for get_log("browser")
    downloads = tmp_path / "downloads"
    downloads.mkdir()
    opts.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                           "download.prompt_for_download": False})
    # The driver path is given, so Selenium Manager never looks for (or downloads) a browser or driver.
    drv = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)
    drv.execute_cdp_cmd("Page.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
    drv.downloads = downloads
    try:
        yield drv
    finally:
        drv.quit()


def _wait(pred, timeout: float, what: str, every: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


def _screenshot(drv, tmp_path: Path, name: str) -> Path:
    """Save the page as ``tmp_path/name`` and copy it to ``artifacts/web/name``."""
    shot = tmp_path / name
    drv.save_screenshot(str(shot))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, ARTIFACTS / name)
    return ARTIFACTS / name


def test_browser_upload_follow_preview_download(browser, web_server, web_clip, tmp_path):
    from selenium.webdriver.common.by import By

    drv = browser
    find = drv.find_element
    js = drv.execute_script
    for stale in ARTIFACTS.glob("failure.*"):  # from an earlier failed run
        stale.unlink()
    try:
        drv.get(web_server.url + "/")
        _wait(lambda: find(By.ID, "signin-view").is_displayed(), 10, "the sign-in form")

        # A wrong token is refused on the page, and nothing is stored.
        find(By.ID, "token").send_keys("not-a-token")
        find(By.ID, "signin-btn").click()
        _wait(lambda: "refused" in find(By.ID, "signin-error").text, 10, "the refusal of a bad token")
        assert js("return sessionStorage.getItem('traceforge.token')") is None

        find(By.ID, "token").clear()
        find(By.ID, "token").send_keys(TOKENS["alice"])
        find(By.ID, "signin-btn").click()
        _wait(lambda: find(By.ID, "jobs-view").is_displayed(), 10, "the job list after signing in")
        assert js("return sessionStorage.getItem('traceforge.token')") == TOKENS["alice"]
        assert js("return localStorage.length") == 0

        # Upload through the page (XMLHttpRequest with upload progress).
        find(By.ID, "file").send_keys(str(web_clip))
        find(By.ID, "instruction").send_keys(INSTRUCTION)
        find(By.ID, "upload-btn").click()
        _wait(lambda: "Uploaded box_push.mp4: job" in find(By.ID, "upload-text").text, 30, "the upload to finish")
        assert float(find(By.ID, "upload-progress").get_attribute("value")) == 1.0

        # The list refreshes by itself and shows the job moving through its stages to succeeded. It is
        # rebuilt every refresh, so each look at it is one script (no element outlives a refresh).
        seen: list[tuple[str, str]] = []
        first_row = """const r = document.querySelector('#jobs tbody tr'); if (!r) return null;
            return [r.dataset.jobId, ...[...r.querySelectorAll('td')].map(td => td.textContent)];"""

        def row_state():
            row = js(first_row)
            if not row:
                return None
            state = (row[2], row[3])
            if not seen or seen[-1] != state:
                seen.append(state)
            return row if row[2] in ("succeeded", "failed", "canceled") else None

        row = _wait(row_state, 120, "the job to end in the list", every=0.2)
        assert seen[-1] == ("succeeded", "done"), f"job ended as {seen[-1]}: {web_server.tail()}"
        job_id, name = row[0], row[1]
        assert name == "box_push.mp4"
        assert len(seen) >= 2, f"the list never showed the job before it ended: {seen}"

        # Open the job: its facts, chunk previews (fetched with the token, shown as blob: URLs), instructions.
        js("document.querySelector(`#jobs tbody tr[data-job-id='${arguments[0]}']`).click()", job_id)
        _wait(lambda: find(By.ID, "job-view").is_displayed(), 10, "the job page")
        assert drv.current_url.endswith(f"#/jobs/{job_id}")
        _wait(lambda: find(By.ID, "job-status").get_attribute("data-status") == "succeeded", 10, "the job's status")
        job = httpx.get(f"{web_server.url}/v1/jobs/{job_id}", headers={"Authorization": f"Bearer {TOKENS['alice']}"},
                        timeout=10).json()
        assert job["chunks"] >= 1
        loaded = """return [...document.querySelectorAll('img.preview')]
            .filter(i => i.dataset.loaded === '1' && i.complete && i.naturalWidth > 0)
            .map(i => [i.dataset.file, i.naturalWidth, i.naturalHeight, i.src.slice(0, 5)]);"""
        imgs = _wait(lambda: (lambda v: v if len(v) >= 2 * min(job["chunks"], 50) else None)(js(loaded)), 30,
                     "every chunk's preview images to load")
        files = {f for f, *_ in imgs}
        assert {"preview.gif", "trace3d.png"} <= files, imgs
        assert all(w > 0 and h > 0 and src == "blob:" for _, w, h, src in imgs), imgs
        _wait(lambda: find(By.CSS_SELECTOR, "ul.instructions").is_displayed(), 10, "the chunk's instructions")
        assert INSTRUCTION in find(By.CSS_SELECTOR, "ul.instructions").text
        time.sleep(0.5)  # let the GIF show a frame with tracks before the picture is taken
        shot = _screenshot(drv, tmp_path, "job_page.png")
        assert shot.stat().st_size > 10_000

        # Download the archive through the page: fetched with the token, saved from a blob.
        find(By.ID, "download").click()
        _wait(lambda: "Saved" in find(By.ID, "download-text").text, 30, "the archive download")
        tar = _wait(lambda: [p for p in browser.downloads.glob("*.tar")], 30, "the downloaded file")[0]
        assert tar.name == f"{job['video_id']}.tar"
        manifest = check_archive(tar.read_bytes(), job["video_id"])
        assert manifest["n_chunks"] == job["chunks"]

        # Everything the page loaded came from the service itself.
        urls = js("return performance.getEntriesByType('resource').map(e => e.name)")
        assert urls and all(u.startswith(web_server.url) or u.startswith("blob:") for u in urls), urls

        # Back to the list, then sign out: the token is gone and the sign-in form is back.
        find(By.LINK_TEXT, "← all jobs").click()
        _wait(lambda: find(By.ID, "jobs-view").is_displayed(), 10, "the list again")
        find(By.ID, "signout").click()
        _wait(lambda: find(By.ID, "signin-view").is_displayed(), 10, "the sign-in form after signing out")
        assert js("return sessionStorage.getItem('traceforge.token')") is None
    except BaseException:
        try:
            _screenshot(drv, tmp_path, "failure.png")
            (ARTIFACTS / "failure.log").write_text(
                json.dumps(drv.get_log("browser"), indent=1) + "\n\n" + web_server.tail(200))
        except Exception:  # noqa: BLE001 - keep the original failure
            pass
        raise
