"""The web stage draws each person's box on the picture the box was found in.

Perception is slower than the video: while it works on one frame, newer frames arrive, and
`station.state.tracks` belongs to an older frame than `station.state.frame`. The page must show a
tracked frame with that frame's own tracks (bus "tracks" carries the pair), never one frame's boxes on
another frame's picture.
"""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from conftest import wait_until
from fusion.types import Frame, TrackSnapshot
from gcs.stages.web import ShownFrame

W, H = 640, 240
GREY = 128


def box_at(seq: int) -> tuple[float, float, float, float]:
    """Each frame's person stands somewhere else: a box drawn on the wrong frame is in the wrong place."""
    x = 20.0 + 14.0 * (seq % 40)
    return (x, 60.0, x + 30.0, 200.0)


def frame_no(seq: int, arrival_s: float = 0.0) -> Frame:
    return Frame(seq, seq / 15, arrival_s, np.full((H, W, 3), GREY, np.uint8))


def tracks_of(seq: int) -> list[TrackSnapshot]:
    return [TrackSnapshot("v1", box_at(seq), 0.9, seq, seq, 0)]


def test_shown_frame_is_the_tracked_pair_and_bare_video_only_without_tracks():
    s = ShownFrame(stale_s=2.0)
    assert s.now(0.0) == (None, [])
    s.bare(frame_no(1))
    assert s.now(0.1)[0].seq == 1 and s.now(0.1)[1] == []  # no perception yet: the video, no boxes
    s.tracked((frame_no(1), tracks_of(1)), now_s=0.2)
    s.bare(frame_no(4))  # newer video came while perception worked: its picture is not the tracked one
    f, tr = s.now(0.3)
    assert f.seq == 1 and [t.box_xyxy for t in tr] == [box_at(1)]
    # perception stopped: after stale_s the live video comes back, without anyone's boxes
    f, tr = s.now(2.3)
    assert f.seq == 4 and tr == []
    with pytest.raises(TypeError, match="pair"):
        s.tracked(("not a frame", []), now_s=3.0)
    with pytest.raises(ValueError):
        s.tracked((frame_no(5),), now_s=3.0)


def _column_drawn(img: np.ndarray, x: float) -> bool:
    """Something other than the grey background along the box's left edge (the box's line)."""
    col = img[70:190, max(0, int(x) - 1):int(x) + 2].astype(int)
    return bool((np.abs(col - GREY).sum(axis=2) > 60).mean() > 0.5)


def test_the_page_draws_each_frame_with_its_own_tracks():
    import cv2

    from gcs.config import load_config
    from gcs.stages.web import web_stage
    from gcs.station import Station

    station = Station(load_config(None, ["web.port=0", "web.supervisor_port=0", "web.rate_hz=30"]))
    seen: list[tuple] = []  # (frame shown, boxes drawn on it, the ViewState), every tick the feed saw
    lag = 3  # perception is this many frames behind the video

    async def feed(station):
        await asyncio.to_thread(wait_until, lambda: station.ctx.web is not None, "the web view", 60.0)
        view = station.ctx.web["pilot"]
        for k in range(1, 60):
            f = frame_no(k, station.clock.now())
            station.state.frame = f  # the video stage's newest frame
            station.bus.publish("frame", f)
            if k > lag:  # perception finished an older frame: the pair, and its tracks as the state's
                old = frame_no(k - lag, station.clock.now())
                station.state.tracks = tracks_of(k - lag)
                station.bus.publish("tracks", (old, tracks_of(k - lag)))
            await asyncio.sleep(1 / 20)
            vs = view.state
            if vs.frame is not None:
                seen.append((vs.frame.seq, [r.box_xyxy for r in vs.rows if r.box_xyxy is not None], vs))
        station.stop()

    station.add_stage("web", web_stage)
    station.add_stage("feed", feed, restart=False)
    asyncio.run(station.run(120))

    tracked = [(seq, boxes) for seq, boxes, _ in seen if boxes]
    assert len(tracked) >= 20, f"the page showed tracked frames only {len(tracked)} times"
    for seq, boxes in tracked:
        assert boxes == [box_at(seq)], f"frame {seq} drawn with another frame's boxes {boxes}"
    # before the first tracked frame the video is shown as it comes, with no boxes
    assert any(not boxes and seq <= lag for seq, boxes, _ in seen)
    # what the pilot gets: the JPEG has the box where that frame's person is, not where the newest frame's is
    seq, _, vs = next(x for x in reversed(seen) if x[1])
    jpeg = station_view_jpeg(vs)
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert _column_drawn(img, box_at(seq)[0])
    assert not _column_drawn(img, box_at(seq + lag)[0])


def station_view_jpeg(vs) -> bytes:
    from ui.web import FrameEncoder

    return FrameEncoder(width_px=W).jpeg(vs, None)
