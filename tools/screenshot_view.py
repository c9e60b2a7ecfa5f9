"""Remake docs/view_demo.png: the demo's rerun recording in rerun's web viewer, screenshotted by
headless Chromium (issue #19, acceptance 5).

    .venv/bin/python tools/screenshot_view.py [--rrd FILE.rrd] [--out docs/view_demo.png]

Steps: `soundmap demo --out WORK/demo` (skipped when WORK/demo has its map), `soundmap view
WORK/demo --out WORK/demo.rrd --no-open`, `rerun --web-viewer` serving that file on two free
ports of 127.0.0.1, then Debian's chromium (`apt-get install chromium`) in headless mode with
SwiftShader's software WebGL takes a 1600x1000 screenshot of the viewer after it has loaded
the recording (the time cursor at the end: the final map, in the recording's default
blueprint: the map from above and the spatial spectrum); the viewer is stopped, the picture is
resized to --width and saved as PNG. WORK is --work (default
/tmp/soundmap-screenshot); the full-size screenshot and chromium's log (console messages,
--enable-logging=stderr) stay there. A few minutes: the demo ~40 s, the viewer ~1 min of
software rendering on an idle machine (3-4 min at a load average of 10).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
SIZE = (1600, 1000)
# Rows of the viewer's top bar (its latency readout changes while the views stand still).
TOP_BAR = 32
CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--use-gl=swiftshader",
                  "--enable-unsafe-swiftshader", "--hide-scrollbars",
                  "--enable-logging=stderr", "--v=0"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run(cmd: list[str]) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def _wait_http(url: str, seconds: float) -> None:
    end = time.monotonic() + seconds
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            if time.monotonic() > end:
                raise
        time.sleep(0.3)


def recording(work: Path) -> Path:
    """The demo's .rrd in work (the demo run only when work has none)."""
    demo, rrd = work / "demo", work / "demo.rrd"
    if not (demo / "map.json").is_file():
        _run([str(BIN / "soundmap"), "demo", "--out", str(demo)])
    _run([str(BIN / "soundmap"), "view", str(demo), "--out", str(rrd), "--force", "--no-open"])
    return rrd


def _stop(p: subprocess.Popen) -> None:
    """End p and what it started (its own session: `rerun` is a wrapper of the viewer binary,
    chromium has renderer and GPU processes)."""
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    try:
        p.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


class DevTools:
    """Chromium driven over --remote-debugging-pipe (the DevTools protocol as NUL-terminated
    JSON on file descriptors 3 and 4): no websocket client, no extra package."""

    def __init__(self, argv: list[str], log: Path) -> None:
        cmd_r, self._cmd_w = os.pipe()  # chromium reads commands from fd 3
        self._res_r, res_w = os.pipe()  # and writes replies to fd 4
        self._log = open(log, "w")  # noqa: SIM115 (closed in close())

        def pipes_at_3_and_4() -> None:  # in the child, before exec (fds 3, 4 are kept)
            r, w = os.dup(cmd_r), os.dup(res_w)  # above 4, so neither dup2 clobbers the other
            os.dup2(r, 3)
            os.dup2(w, 4)

        self.proc = subprocess.Popen(
            [*argv, "--remote-debugging-pipe"], stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True, pass_fds=(3, 4), preexec_fn=pipes_at_3_and_4)
        os.close(cmd_r)
        os.close(res_w)
        self._buf = b""
        self._id = 0
        self.session: str | None = None

    def call(self, method: str, **params: object) -> dict:
        self._id += 1
        msg: dict[str, object] = {"id": self._id, "method": method, "params": params}
        if self.session is not None:
            msg["sessionId"] = self.session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        while True:  # replies and events; keep the reply to this call
            while b"\0" not in self._buf:
                chunk = os.read(self._res_r, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the DevTools pipe during {method}")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return dict(reply.get("result", {}))

    def attach_page(self) -> None:
        for _ in range(100):
            pages = [t for t in self.call("Target.getTargets")["targetInfos"]
                     if t["type"] == "page"]
            if pages:
                self.session = self.call("Target.attachToTarget", targetId=pages[0]["targetId"],
                                         flatten=True)["sessionId"]
                return
            time.sleep(0.2)
        raise RuntimeError("chromium opened no page")

    def close(self) -> None:
        _stop(self.proc)
        for fd in (self._cmd_w, self._res_r):
            os.close(fd)
        self._log.close()


def screenshot(rrd: Path, png: Path, log: Path, timeout_s: float = 300.0,
               every_s: float = 5.0, min_bytes: int = 50_000,
               max_changed: float = 0.001) -> float:
    """rerun's web viewer on rrd, screenshotted by headless chromium into png; returns the
    seconds the viewer took. Screenshots are taken every every_s seconds (of real time: the
    viewer's WebAssembly compiles and SwiftShader draws in real time, so chromium's
    --screenshot with --virtual-time-budget can fire before the viewer has started) until two
    in a row differ in less than max_changed of the pixels below the top bar, in a PNG of at
    least min_bytes (the splash screen is ~9 KB)."""
    import base64

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("no chromium: apt-get install chromium (Debian's package)")
    web, grpc = _free_port(), _free_port()
    # BROWSER=true: rerun --web-viewer would open the system's browser on the page itself
    viewer = subprocess.Popen(
        [str(BIN / "rerun"), "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port",
         str(web), "--port", str(grpc), str(rrd)], env={**os.environ, "BROWSER": "true"},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    browser = None
    profile: Path | None = None
    try:
        _wait_http(f"http://127.0.0.1:{web}/", 60)
        data = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        url = f"http://127.0.0.1:{web}/?url={data}"
        # a fresh profile of its own (never a folder beside the PNG that someone else made)
        profile = Path(tempfile.mkdtemp(prefix="soundmap-chromium-"))
        t0 = time.monotonic()
        browser = DevTools([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                            f"--window-size={SIZE[0]},{SIZE[1]}", url], log)
        browser.attach_page()
        # the page's own size (the window's includes chromium's frame)
        browser.call("Emulation.setDeviceMetricsOverride", width=SIZE[0], height=SIZE[1],
                     deviceScaleFactor=1, mobile=False)
        last = None
        while time.monotonic() - t0 < timeout_s:
            time.sleep(every_s)
            shot = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
            png.write_bytes(shot)
            views = _below_top_bar(png)
            if last is not None and len(shot) >= min_bytes:
                changed = float(np.mean(np.any(views != last, axis=2)))
                print(f"  {time.monotonic() - t0:5.0f} s: {100 * changed:.2f} % of the "
                      "pixels changed", flush=True)
                if changed < max_changed:
                    return time.monotonic() - t0
            last = views
        raise SystemExit(f"the viewer did not settle in {timeout_s:.0f} s: the last "
                         f"screenshot is {png}; chromium's log: {log}")
    finally:
        if browser is not None:
            browser.close()
        _stop(viewer)
        if profile is not None:
            shutil.rmtree(profile, ignore_errors=True)


def _below_top_bar(png: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(png) as im:
        return np.asarray(im.convert("RGB").crop((0, TOP_BAR, im.width, im.height)))


def shrink(src: Path, out: Path, width: int) -> None:
    from PIL import Image

    with Image.open(src) as im:
        im = im.convert("RGB")
        im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
        im.save(out, optimize=True)  # ~160 KB at 1100 px (a 256-colour palette pales it)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rrd", type=Path, help="a recording to show (default: the demo's)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/soundmap-screenshot"))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "view_demo.png")
    ap.add_argument("--width", type=int, default=1100, help="width of --out in pixels")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    rrd = a.rrd or recording(a.work)
    full = a.work / "view-full.png"
    took = screenshot(rrd, full, a.work / "chromium.log")
    shrink(full, a.out, a.width)
    print(f"wrote {a.out} ({a.out.stat().st_size // 1024} KB; the viewer settled after "
          f"{took:.0f} s; full size: {full}, chromium's log: {a.work / 'chromium.log'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
