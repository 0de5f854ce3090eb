"""The operator console end to end in real headless Chromium: video advances, a click on a scaled image
becomes a target with the right pixel, and the e-stop button reaches a real bridge driving the simulator."""

from __future__ import annotations

import shutil
import subprocess
import threading
import time

import numpy as np
import pytest

from schemas.messages import CameraFrame, EStop, Event, EventKind, Target
from services.runtime import Bus
from services.runtime.net import wait_for_port
from tests.support import REPO, child_env, free_port_number, intercept_argv, wait_for

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = REPO / "test-artifacts"
W, H = 640, 480

pytestmark = pytest.mark.skipif(
    shutil.which("chromium") is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)


def _frame_image(seq: int) -> np.ndarray:
    """A test card whose bright bar moves every frame: successive frames differ."""
    img = np.full((H, W, 3), 60, np.uint8)
    img[:, :, 1] = np.linspace(40, 200, W, dtype=np.uint8)[None, :]
    x = (seq * 8) % W
    img[:, x : x + 24] = (255, 255, 255)
    img[H // 2 - 2 : H // 2 + 2, :] = (0, 0, 255)
    return img


class FramePublisher(threading.Thread):
    """A camera on the bus: 640x480 colour frames at 15 fps."""

    def __init__(self, bus: Bus, cam_id: str):
        super().__init__(daemon=True)
        self.pub = bus.publisher(bus.keys.frame(cam_id), CameraFrame, kind="frame")
        self.cam_id = cam_id
        self.stop_event = threading.Event()

    def run(self) -> None:
        seq = 0
        while not self.stop_event.wait(1 / 15):
            self.pub.put(
                CameraFrame(
                    stamp_ns=time.time_ns(),
                    cam_id=self.cam_id,
                    seq=seq,
                    width=W,
                    height=H,
                    pixel_format="bgr8",
                    pixels=_frame_image(seq).tobytes(),
                )
            )
            seq += 1


@pytest.fixture
def robot_link(router, start_service, tmp_path):
    """The simulator (paper world, no cameras) with a real bridge connected over ARCOS/TCP."""
    port = free_port_number()
    log = open(tmp_path / "sim.log", "wb")  # noqa: SIM115 - closed below
    sim = subprocess.Popen(
        intercept_argv("sim", "--world", "paper", "--no-cameras", "--port-base", str(port)),
        cwd=REPO,
        env=child_env(router.endpoint),
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        assert wait_for_port(port, 20.0), "the simulator's ARCOS port did not open"
        start_service("bridge", "r1", config={"port": f"socket://127.0.0.1:{port}", "model": "p3dx"})
        yield
    finally:
        sim.terminate()
        sim.wait(timeout=10)
        log.close()


def test_console_in_chromium_video_click_to_target_and_estop(bus, start_service, robot_link, tmp_path):
    from playwright.sync_api import sync_playwright

    port = free_port_number()
    start_service(
        "console", "main", config={"port": port, "map_file": str(REPO / "sim/worlds/paper.map.yaml")}
    )
    assert wait_for_port(port, 15.0)
    camera = FramePublisher(bus, "cam0")
    camera.start()
    targets: list[Target] = []
    estops: list[EStop] = []
    events: list[Event] = []
    bus.subscribe(bus.keys.target("cam0"), Target, lambda m, _k: targets.append(m))
    bus.subscribe(bus.keys.estop("*"), EStop, lambda m, _k: estops.append(m))
    bus.subscribe(bus.keys.event(EventKind.ESTOP.value), Event, lambda m, _k: events.append(m))
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=CHROMIUM,
                args=[
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-quic",
                    "--no-first-run",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                ],
            )
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            page.goto(f"http://127.0.0.1:{port}/", timeout=15_000)
            img = page.locator(".camera[data-cam=cam0] img")
            img.wait_for(timeout=15_000)
            page.wait_for_function(
                "() => { const i = document.querySelector('.camera img'); return i && i.naturalWidth === 640; }",
                timeout=15_000,
            )

            grab = """() => { const i = document.querySelector('.camera img');
                const c = document.createElement('canvas'); c.width = 64; c.height = 48;
                const g = c.getContext('2d'); g.drawImage(i, 0, 0, 64, 48);
                return Array.from(g.getImageData(0, 0, 64, 48).data).join(','); }"""
            first = page.evaluate(grab)
            wait_for(lambda: page.evaluate(grab) != first, 5.0, "the video to advance", interval_s=0.2)

            box = img.bounding_box()
            assert box is not None and abs(box["width"] - W) > 20, "the image should be displayed scaled"
            # Click the whole CSS pixel nearest to image pixel (412, 287); the spot it shows is known exactly.
            x = round(box["x"] + (412 + 0.5) * box["width"] / W)
            y = round(box["y"] + (287 + 0.5) * box["height"] / H)
            u = (x - box["x"]) * W / box["width"] - 0.5
            v = (y - box["y"]) * H / box["height"] - 0.5
            page.mouse.click(x, y)
            wait_for(lambda: targets, 5.0, "a target on the bus")
            assert abs(targets[-1].pixel[0] - u) <= 1.0 and abs(targets[-1].pixel[1] - v) <= 1.0, (
                targets[-1],
                u,
                v,
            )
            assert abs(u - 412) <= 1.0 and abs(v - 287) <= 1.0
            assert targets[-1].source.value == "operator"

            page.click("#estop")
            wait_for(lambda: any(e.engaged for e in estops), 5.0, "an e-stop on the bus")
            wait_for(lambda: any(e.robot_id == "r1" for e in events), 10.0, "the bridge to report the e-stop")
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "console.png"), full_page=True)
            browser.close()
    finally:
        camera.stop_event.set()
