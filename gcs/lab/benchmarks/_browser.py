"""Headless Debian chromium for the browser tests and the latency benchmark (pip playwright, no
`playwright install`), and the frame probe injected into every page.

The probe hooks URL.createObjectURL: each JPEG the web view shows carries its frame number in a COM
segment (ui.overlay.encode_jpeg), so the page records, per distinct frame, when its blob URL was made
and when it was painted (two animation frames later: the <img> is set in that task, decoded and
composited by the next frame), in wall-clock ms. It decodes nothing itself, so it costs the page
almost nothing.
"""
from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Iterator

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader"]

FRAME_PROBE_JS = r"""
(() => {
  window.__aerotag = {frames: [], seqs: new Set(), created: 0};
  const orig = URL.createObjectURL.bind(URL);
  URL.createObjectURL = function (obj) {
    const url = orig(obj);
    if (obj instanceof Blob && obj.type === "image/jpeg") {
      const made = performance.timeOrigin + performance.now();
      window.__aerotag.created++;
      obj.slice(0, 80).arrayBuffer().then((buf) => {
        const b = new Uint8Array(buf);
        if (b[2] !== 0xFF || b[3] !== 0xFE) return;
        const len = (b[4] << 8) | b[5];
        const m = /seq=(-?\d+)/.exec(new TextDecoder().decode(b.slice(6, 4 + len)));
        if (!m) return;
        const seq = +m[1];
        if (seq < 0 || window.__aerotag.seqs.has(seq)) return;
        window.__aerotag.seqs.add(seq);
        const rec = [seq, made, null, "img"];
        window.__aerotag.frames.push(rec);
        // the page sets <img src> in the same task; the frame after next has it decoded and painted
        requestAnimationFrame(() => requestAnimationFrame(() => {
          rec[2] = performance.timeOrigin + performance.now();
        }));
      });
    }
    return url;
  };
  // frames the video worker painted (ui/video.js), stamped in the worker
  window.addEventListener("aerotag-video-frame", (e) => {
    const f = e.detail;
    if (window.__aerotag.seqs.has(f.seq)) return;
    window.__aerotag.seqs.add(f.seq);
    window.__aerotag.frames.push([f.seq, f.made, f.painted, "worker"]);
  });
})();
"""

WEBGL_CHECK_JS = """() => {
  const c = document.querySelector('canvas');
  if (!c) return null;
  const gl = c.getContext('webgl2') || c.getContext('webgl');
  return gl ? gl.getParameter(gl.VERSION) : null;
}"""


def chromium_available() -> bool:
    return shutil.which(CHROMIUM) is not None or shutil.which("chromium") is not None


@contextlib.contextmanager
def browser(viewport: tuple[int, int] = (1600, 900), *, ignore_https_errors: bool = False) -> Iterator[object]:
    """A fresh persistent chromium context (own user-data dir, removed afterwards); a test's own
    self-signed certificate needs ignore_https_errors."""
    from playwright.sync_api import sync_playwright

    user_dir = tempfile.mkdtemp(prefix="aerotag-chromium-")
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                user_dir, executable_path=CHROMIUM, args=FLAGS, headless=True,
                viewport={"width": viewport[0], "height": viewport[1]}, ignore_https_errors=ignore_https_errors)
            try:
                yield ctx
            finally:
                ctx.close()
    finally:
        shutil.rmtree(user_dir, ignore_errors=True)


def open_page(ctx, url: str, *, ready_text: str = "Select person", timeout_ms: int = 180_000):
    page = ctx.new_page()
    page.add_init_script(FRAME_PROBE_JS)
    page.goto(url)
    # the panels come after the page's first 3D render, which software WebGL on a loaded machine can take minutes for
    page.wait_for_selector(f"text={ready_text}", timeout=timeout_ms)
    # viser's "software WebGL" notice is expected here (no GPU) and would sit over the panels' tabs
    page.add_style_tag(content="#webgl-software-rendering { display: none !important; }")
    return page


def frames(page) -> list[tuple[int, float, float | None, str]]:
    """(seq, in the page ms, painted ms or None, path) per distinct frame the page received, by the
    path that showed it first: "worker" (ui/video.js) or "img" (viser's image)."""
    return [tuple(r) for r in page.evaluate("window.__aerotag.frames")]


def wait_streaming(page, *, min_fps: float = 5.0, timeout_ms: int = 90_000) -> None:
    """Wait until the page paints frames steadily (the first 3D render compiles shaders, which in
    software WebGL can hold the page for seconds)."""
    page.wait_for_function(
        """(n) => { const now = performance.timeOrigin + performance.now();
                    return window.__aerotag.frames.filter(f => f[2] && now - f[2] < 1000).length >= n; }""",
        arg=int(min_fps), timeout=timeout_ms, polling=200)


def dismiss_toasts(page) -> None:
    """Hide the page's pop-ups (and close any viser notification), as a pilot would.

    AeroTag's pop-ups sit in the video panel under the video and cover nothing; this only keeps
    screenshots clean and tests independent of what earlier ones raised."""
    for close in (page.locator(".mantine-Notification-root button").all()
                  + page.get_by_role("button", name="Hide pop-ups", exact=True).all()):
        try:
            if close.is_visible():
                close.click(timeout=2000)
        except Exception:
            pass  # it closed by itself meanwhile


def take_control(page, *, timeout_ms: int = 30_000) -> None:
    """Make this pilot page the one in control (pressing Take control and confirming if need be)."""
    line = page.locator("[data-aerotag=control]")
    line.wait_for(timeout=timeout_ms)
    page.wait_for_function(
        """() => { const t = document.querySelector("[data-aerotag=control]")?.innerText || "";
                   return t.includes("(you)") || t.includes("read-only") || t.includes("nobody"); }""",
        timeout=timeout_ms, polling=200)
    if "(you)" in line.inner_text():
        return
    page.get_by_role("button", name="Take control", exact=True).click()
    confirm = page.get_by_role("button", name="Yes, take control", exact=True)
    try:
        confirm.click(timeout=3000)
    except Exception:
        pass  # control was free: taken at once, nothing to confirm
    page.locator("[data-aerotag=control]", has_text="(you)").wait_for(timeout=timeout_ms)
