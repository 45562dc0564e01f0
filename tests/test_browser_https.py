"""The web view over HTTPS in real headless chromium (its own module: it needs a browser context that
accepts the test's self-signed certificate, and a sync playwright cannot run beside another)."""

import pytest

from gcs.lab.benchmarks import _browser as B
from test_browser_web import make_station, urls

import ui_synthetic as syn

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]


def test_https_page_in_chromium(tmp_path):
    import subprocess

    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                    "-keyout", str(tmp_path / "k.pem"), "-out", str(tmp_path / "c.pem"), "-days", "2",
                    "-subj", "/CN=localhost", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    st = syn.StationThread(make_station("web.token=correct-horse-battery", f"web.tls_cert={tmp_path / 'c.pem'}",
                                        f"web.tls_key={tmp_path / 'k.pem'}")).start()
    try:
        url = urls(st)["pilot"]
        assert url.startswith("https://")
        with B.browser(viewport=(1280, 800), ignore_https_errors=True) as c:  # the test's own self-signed cert
            page = c.new_page()
            page.add_init_script(B.FRAME_PROBE_JS)
            page.goto(url)
            page.get_by_text("token required").wait_for(timeout=60_000)
            page.locator("[role=dialog] input").fill("correct-horse-battery")
            page.get_by_role("button", name="Enter", exact=True).click()
            page.locator("[data-aerotag=people]").get_by_text("Alice Martin").wait_for(timeout=90_000)
            B.wait_streaming(page, min_fps=3)
            assert page.evaluate("location.protocol") == "https:"
            # the video worker reads its frames over TLS too, with the page's certificate
            page.wait_for_function("window.__aerotag.frames.filter(f => f[3] === 'worker' && f[2]).length >= 3",
                                   timeout=60_000, polling=200)
            assert page.evaluate("window.__aerotagVideo.url").startswith("wss://")
    finally:
        st.stop()
