"""The console in a real headless Chromium against a real ``gfm serve`` (uvicorn subprocess).

One story, each step checked through the API as well as on the page: sign in (a wrong
token shows the API's words), register a camera, stream frames, upload a clip with adapt
on, watch the job end on the page, open its version (gate table, held-out pictures),
promote and roll back, try an image, read the storage page and sweep; then a read token sees
read-only pages and the server refuses its writes. Screenshots of each page go to docs/img/console-*.png.

Chromium is Debian's (``/usr/bin/chromium``, or ``GFM_CHROMIUM``), driven by Playwright
for Python; the test skips only when that browser cannot start.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, BrowserContext, Page, Playwright, expect, sync_playwright

from live_server import REPO, LiveServer
from service_support import H, W, SyntheticClip, png, zip_bytes

pytestmark = pytest.mark.slow

READ, ADMIN = "read-console-browser", "admin-console-browser"
SHOTS = REPO / "docs" / "img"
CHROMIUM = os.environ.get("GFM_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
TIMEOUT_MS = 240_000  # the adaptation job, on 2 busy cores
TERMINAL = re.compile("^(succeeded|rejected|failed|cancelled|interrupted)$")


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[LiveServer]:
    root = tmp_path_factory.mktemp("console")
    (root / "admin.tokens").write_text(f"{ADMIN}\n")
    (root / "read.tokens").write_text(f"{READ}\n")
    srv = LiveServer(root / "data", env={"GFM_READ_TOKEN_FILE": str(root / "read.tokens"),
                                         "GFM_ADMIN_TOKEN_FILE": str(root / "admin.tokens")})
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[BrowserContext]:
    with sync_playwright() as pw, tempfile.TemporaryDirectory(prefix="gfm-chromium-") as profile:
        context = _launch(pw, profile)
        yield context
        context.close()


def _launch(pw: Playwright, profile: str) -> BrowserContext:
    try:
        return pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True,
                                                     args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 900})
    except Exception as e:  # noqa: BLE001 - any launch failure means: no browser here
        pytest.skip(f"Chromium cannot start ({CHROMIUM}; apt-get install chromium): {str(e).splitlines()[0]}")


class Api:
    """The same server through httpx, to check each step's effect."""

    def __init__(self, url: str, token: str) -> None:
        self.http = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)

    def get(self, path: str) -> dict:
        r = self.http.get(path)
        assert r.status_code == 200, r.text
        return r.json()


def _shot(page: Page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"console-{name}.png"), full_page=True)


def _sign_in(page: Page, url: str, token: str) -> None:
    page.goto(url + "/ui/")
    page.get_by_label("API token").fill(token)
    page.keyboard.press("Enter")  # the form submits from the keyboard
    expect(page.locator(".b-scope")).to_have_attribute("data-scope", "admin" if token == ADMIN else "read")


def _mounting(normal: list[float]) -> tuple[float, float]:
    """Pitch and roll (deg) of a unit normal (README: n = [-sin r cos p, -cos r cos p, -sin p])."""
    return math.degrees(math.asin(-normal[2])), math.degrees(math.atan2(-normal[0], -normal[1]))


def test_console_end_to_end(server: LiveServer, browser: BrowserContext, synthetic_clip: SyntheticClip,
                            tmp_path: Path) -> None:
    api = Api(server.url, ADMIN)
    page = browser.new_page()
    page.set_default_timeout(30_000)
    # script errors and CSP violations; answers the story provokes (401, 403, 404) are logged as failed loads
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.on("console", lambda m: m.type == "error" and "Failed to load resource" not in m.text and problems.append(m.text))

    # sign in: a wrong token is refused in the API's words, then the admin token
    page.goto(server.url + "/ui/")
    page.get_by_label("API token").fill("not-a-token")
    page.get_by_role("button", name="Sign in").click()
    expect(page.locator(".error .msg")).to_have_text("unknown bearer token")
    _sign_in(page, server.url, ADMIN)

    # register the camera through the form
    K, pitch, roll = synthetic_clip.K, *_mounting(synthetic_clip.normal)
    values = {"Camera id": "cam", "Image width (px)": W, "Image height (px)": H, "fx (px)": K[0, 0], "fy (px)": K[1, 1],
              "cx (px)": K[0, 2], "cy (px)": K[1, 2], "Camera height (m)": synthetic_clip.camera_height,
              "Pitch (deg, > 0 looks down)": pitch, "Roll (deg)": roll}
    for label, value in values.items():
        page.get_by_label(label, exact=True).fill(str(value))
    page.get_by_role("button", name="Register camera").click()
    expect(page.get_by_role("heading", name="Camera cam")).to_be_visible()
    cam = api.get("/v1/cameras/cam")
    assert (cam["intrinsics"]["width"], cam["intrinsics"]["fx"]) == (W, pytest.approx(K[0, 0]))
    assert cam["normal_ref"] == pytest.approx(synthetic_clip.normal, abs=1e-6)
    expect(page.get_by_text("Static mask")).to_be_visible()
    body = {k: cam[k] for k in ("intrinsics", "camera_height", "mounting")}
    logo = [[[0.0, 0.0], [0.05, 0.0], [0.05, 0.05]], [[0.95, 0.0], [1.0, 0.0], [1.0, 0.05]]]
    assert api.http.put("/v1/cameras/cam", json={**body, "static_mask": logo}).status_code == 200
    page.reload()
    expect(page.get_by_text("2 polygons (no pose, loss, gate check or depth there)")).to_be_visible()
    assert api.http.put("/v1/cameras/cam", json=body).status_code == 200  # the rest runs as registered

    # a few stream frames: the page shows the buffer fill and the last frame under its gamma
    for img in synthetic_clip.images[:3]:
        assert api.http.post("/v1/cameras/cam/frames", files={"image": ("f.png", png(img))}).status_code == 201
    page.reload()
    expect(page.get_by_text("3 / 256 frames")).to_be_visible()
    expect(page.locator("canvas[aria-label$='with its gamma']")).to_be_visible()

    # upload a clip with adapt on; the page follows the job to its end
    clip = tmp_path / "clip.zip"
    clip.write_bytes(zip_bytes(synthetic_clip.images, synthetic_clip.poses))
    page.get_by_label("Clip (zip/tar", exact=False).set_input_files(str(clip))
    page.get_by_label("Steps").fill("3")
    page.get_by_role("button", name="Upload").click()
    expect(page.get_by_role("heading", name="Job 1")).to_be_visible()
    expect(page.locator("#job-state")).to_have_attribute("data-state", TERMINAL, timeout=TIMEOUT_MS)
    job = api.get("/v1/adaptations/1")
    assert job["state"] == "succeeded" and job["step"] == 3 and job["version_id"] is not None, job["error"]
    expect(page.locator("#job-state")).to_have_attribute("data-state", "succeeded")
    # each term's last value is marked; a line needs two reported steps, and a job this short can
    # end before the page subscribes (the job row keeps only its latest terms)
    expect(page.locator(".chart circle").first).to_be_visible()
    _shot(page, "jobs")

    # the version: gate table with every check, held-out pictures, promote and roll back
    version = api.get(f"/v1/models/{job['version_id']}")
    page.get_by_role("link", name=f"v{version['id']}").first.click()
    expect(page.get_by_role("heading", name=f"Version {version['id']}")).to_be_visible()
    rows = page.locator("table.gate tbody tr")
    expect(rows).to_have_count(len(version["gate"]["checks"]))
    for check in version["gate"]["checks"]:
        expect(page.locator(f"tr[data-check='{check['name']}'] .badge")).to_have_text("pass" if check["passed"] else "fail")
    expect(page.locator("figure.heldout").first).to_be_visible(timeout=120_000)
    expect(page.locator("figure.heldout").first.locator("canvas.map")).to_have_count(6)  # 3 maps x parent, candidate
    _shot(page, "version")

    page.get_by_role("button", name="Promote to cam").click()
    expect(page.locator("#confirm")).to_be_visible()
    page.get_by_role("button", name="Promote", exact=True).click()
    expect(page.get_by_role("button", name="Roll back cam")).to_be_visible()
    assert api.get("/v1/cameras/cam/production")["version"] == version["id"]
    page.get_by_role("button", name="Roll back cam").click()
    page.locator("#confirm").get_by_role("button", name="Cancel").click()  # cancelling does nothing
    assert api.get("/v1/cameras/cam/production")["version"] == version["id"]
    page.get_by_role("button", name="Roll back cam").click()
    page.locator("#confirm").get_by_role("button", name="Roll back").click()
    expect(page.get_by_role("button", name="Promote to cam")).to_be_visible()
    assert api.get("/v1/cameras/cam/production")["version"] == 1

    # the lineage tree: base -> the adapted version
    page.get_by_role("link", name="Versions").click()
    expect(page.locator("[role=tree] > li [role=group] a", has_text=f"v{version['id']}")).to_be_visible()

    # try it: an image with the camera's intrinsics; the page shows what the API says
    frame = tmp_path / "frame.png"
    frame.write_bytes(png(synthetic_clip.images[3]))
    page.get_by_role("link", name="Try it").click()
    page.get_by_label("Drop an image here").set_input_files(str(frame))
    page.get_by_role("button", name="Run").click()
    expect(page.locator("#try-normal")).to_be_visible(timeout=60_000)
    out = api.http.post("/v1/infer", files={"image": ("f.png", frame.read_bytes())}, data={"camera_id": "cam"}).json()
    shown = [float(v) for v in page.locator("#try-normal").inner_text().strip("[]").split(",")]
    assert shown == pytest.approx(out["normal"], abs=1e-4)
    expect(page.locator(".maps canvas.map")).to_have_count(3)
    with page.expect_download() as dl:
        page.get_by_role("button", name="gamma.npy").click()
    assert dl.value.suggested_filename == "gamma.npy"
    _shot(page, "try-it")

    # storage: per kind and camera as the API reports it; a sweep after a confirmation
    use = api.get("/v1/storage")
    page.get_by_role("link", name="Storage").click()
    expect(page.locator("tr[data-kind='clips'] td").first).to_have_text(str(use["clips"]["rows"]))
    expect(page.locator("#storage-cameras tbody tr")).to_have_count(len(use["cameras"]))
    _shot(page, "storage")
    page.get_by_role("button", name="Sweep now").click()
    page.locator("#confirm").get_by_role("button", name="Sweep").click()
    expect(page.get_by_role("button", name="Sweep now")).to_be_enabled()

    page.get_by_role("link", name="Cameras").click()
    page.get_by_role("link", name="cam", exact=True).click()
    expect(page.locator("canvas[aria-label$='with its gamma']")).to_be_visible()
    expect(page.get_by_role("link", name="job 1")).to_be_visible()
    _shot(page, "cameras")
    page.set_viewport_size({"width": 390, "height": 844})
    page.reload()
    expect(page.locator("canvas[aria-label$='with its gamma']")).to_be_visible()
    _shot(page, "phone")
    page.set_viewport_size({"width": 1280, "height": 900})

    # a read token: read-only pages, and the server (not the page) refuses its writes
    page.get_by_role("button", name="Sign out").click()
    _sign_in(page, server.url, READ)
    page.goto(f"{server.url}/ui/#/versions/{version['id']}")
    expect(page.locator("table.gate")).to_be_visible()
    expect(page.get_by_role("button", name="Download weights")).to_be_visible()
    assert page.get_by_role("button", name="Promote to cam").count() == 0
    page.goto(f"{server.url}/ui/#/cameras")
    expect(page.get_by_role("link", name="cam", exact=True)).to_be_visible()
    assert page.get_by_role("button", name="Register camera").count() == 0
    status = page.evaluate("""async () => (await fetch('/v1/cameras/cam/production', {method: 'PUT',
        headers: {'Authorization': 'Bearer ' + sessionStorage.getItem('gfm.token'), 'Content-Type': 'application/json'},
        body: JSON.stringify({version: %d})})).status""" % version["id"])
    assert status == 403 and api.get("/v1/cameras/cam/production")["version"] == 1
    page.goto(f"{server.url}/ui/#/cameras/ghost")
    expect(page.locator(".error .msg")).to_have_text("camera 'ghost' does not exist")
    assert problems == []
    page.close()
