"""The review plays the drone's raw MP4 (gcs/recording/raw_video.py's video_raw.mp4) in chromium's own
player: the file found in the mission folder, its metadata loaded and its length what was recorded;
no raw video, no folder; a file too big for the page is named, not sent."""
import pytest

from gcs.lab.benchmarks import _browser as B
from gcs.recording.raw_video import RawVideoRecorder
from test_record_raw_video import _stream
from ui.raw_video_panel import raw_video_html, raw_videos

pytest.importorskip("av")


def _record(folder, n=45):
    rec = RawVideoRecorder(folder)
    for f in _stream(n):
        rec.put(f)
    rec.close()
    return rec.paths


def test_files_found_in_recording_order(tmp_path):
    assert raw_videos(tmp_path) == []
    for name in ("video_raw-10.mp4", "video_raw.mp4", "video_raw-2.mp4"):
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in raw_videos(tmp_path)] == ["video_raw.mp4", "video_raw-2.mp4", "video_raw-10.mp4"]


def test_a_file_too_big_for_the_page_is_named_not_sent(tmp_path):
    p = _record(tmp_path, 20)[0]
    out = raw_video_html(p, max_bytes=10)
    assert "too big for the page" in out and str(p) in out and "base64" not in out


@pytest.mark.browser
@pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")
def test_the_raw_mp4_plays_in_chromium(tmp_path):
    path = _record(tmp_path, 45)[0]
    with B.browser(viewport=(800, 600)) as ctx:
        page = ctx.new_page()
        page.set_content(f"<html><body>{raw_video_html(path)}</body></html>")
        page.wait_for_function("() => { const v = document.querySelector('video[data-aerotag=raw-video]');"
                               " return v && v.readyState >= 1 && v.videoWidth > 0; }", timeout=60_000)
        w, h, dur = page.evaluate("() => { const v = document.querySelector('video'); "
                                  "return [v.videoWidth, v.videoHeight, v.duration]; }")
        assert (w, h) == (160, 96)
        assert dur == pytest.approx(45 / 15.0, abs=0.2)  # the recorded 3 s at 15 fps
        assert page.evaluate("() => document.querySelector('video').error") is None
