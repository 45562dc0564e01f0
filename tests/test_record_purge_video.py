"""Purge takes the person out of the stored video too: a mission recorded through the station from the
simulated world (rendered people, simulated perception, ground truth), then purged."""
from __future__ import annotations

import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gcs.lab.benchmarks.recording import record_crowd
from gcs.recording.missions import purge_watch
from gcs.recording.recorder import DB_NAME, VIDEO_DIR
from gcs.recording.redaction import MARGIN, obscure, person_boxes, widen
from gcs.recording.replay import Mission

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """6 s of the `crowd` scenario recorded by the record stage (30 people, 1280x720)."""
    root = tmp_path_factory.mktemp("purge-video")
    _, rec, *_ = record_crowd(root, duration_s=6.0, source="crowd")
    return rec.path


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


def _target(path: Path) -> tuple[str, str]:
    """A watch whose track is in view the longest (watch id, track id)."""
    con = sqlite3.connect(path / DB_NAME)
    try:
        return con.execute("SELECT truth.watch_id, truth.track_id, (SELECT count(*) FROM tracks WHERE "
                           "tracks.track_id = truth.track_id) AS n FROM truth WHERE truth.watch_id IS NOT NULL "
                           "AND truth.watch_id != '' GROUP BY truth.watch_id ORDER BY n DESC LIMIT 1").fetchone()[:2]
    finally:
        con.close()


def _sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())


def _inner(box, w, h) -> tuple[int, int, int, int]:
    return widen(box, w, h, margin=0.0)


def _overlaps(a, b) -> bool:
    return not (a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1])


def _all_bytes(folder: Path) -> bytes:
    return b"".join(p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file())


def test_purge_blurs_the_person_in_every_frame_and_leaves_the_others(recorded, tmp_path):
    path = _copy(recorded, tmp_path)
    watch, track = _target(path)
    with Mission.open(path) as m:
        n_frames = m.info().frames
        before = {s: m.frame_by_seq(s) for s, _ in m.frames_between(m.t0_s, m.t1_s)}
        tracks_before = {s: m.tracks_of_frame(s) for s in before}
        jpeg_before = {s: m._read(*m.con.execute("SELECT segment, offset, length FROM frames WHERE seq = ?",
                                                 (s,)).fetchone()) for s in before}
        n_track_rows = m.con.execute("SELECT count(*) FROM tracks").fetchone()[0]
        _, boxes = person_boxes(m.con, watch)
    in_view = [s for s, trs in tracks_before.items() if any(t.track_id == track for t in trs)]
    assert len(in_view) >= 5, "the scenario should keep the target in view"

    report = purge_watch(path, watch)
    assert track in report.tracks_obscured
    assert report.frames_obscured >= len(in_view) and report.segments_rewritten >= 1

    with Mission.open(path) as m:
        assert m.info().frames == n_frames  # the rest of the mission is intact
        assert m.con.execute("SELECT count(*) FROM tracks").fetchone()[0] == n_track_rows
        assert m.con.execute("SELECT count(*) FROM skeletons WHERE track_id = ?", (track,)).fetchone()[0] == 0
        assert m.con.execute("SELECT count(*) FROM skeletons").fetchone()[0] > 0
        checked_others = 0
        for s in in_view:
            after = m.frame_by_seq(s).image
            img = before[s].image
            h, w = img.shape[:2]
            mine = next(t for t in tracks_before[s] if t.track_id == track)
            x1, y1, x2, y2 = _inner(mine.box_xyxy, w, h)
            a, b = img[y1:y2, x1:x2], after[y1:y2, x1:x2]
            assert np.abs(a.astype(int) - b).mean() > 4, f"frame {s}: the person's pixels did not change"
            assert _sharpness(b) < 0.35 * _sharpness(a), f"frame {s}: the person's box is not blurred"
            wide = widen(mine.box_xyxy, w, h, MARGIN * 2)
            for other in tracks_before[s]:
                ob = _inner(other.box_xyxy, w, h)
                if other.track_id == track or any(_overlaps(ob, widen(bx, w, h, MARGIN * 2))
                                                   for bx in boxes.get(s, [])) or _overlaps(ob, wide):
                    continue
                ox1, oy1, ox2, oy2 = ob
                diff = np.abs(img[oy1:oy2, ox1:ox2].astype(int) - after[oy1:oy2, ox1:ox2]).mean()
                assert diff < 3.0, f"frame {s}: track {other.track_id}'s pixels changed ({diff:.1f})"
                checked_others += 1
        assert checked_others > 3 * len(in_view)  # people around the purged one were compared too
        for s in set(before) - set(boxes):  # frames without the person keep their bytes
            row = m.con.execute("SELECT segment, offset, length FROM frames WHERE seq = ?", (s,)).fetchone()
            assert m._read(*row) == jpeg_before[s]
        ev = m.con.execute("SELECT detail FROM events WHERE kind = 'purge'").fetchall()
        assert len(ev) == 1 and "blurred" in ev[0][0] and track in ev[0][0] and watch not in ev[0][0]
        t_seen = m.con.execute("SELECT t_s FROM frames WHERE seq = ?", (in_view[0],)).fetchone()[0]
        st = m.state_at(t_seen)  # replay still works, and shows the blurred frame
        assert st.frame is not None and st.frame.seq == in_view[0]
        assert np.array_equal(st.frame.image, m.frame_by_seq(in_view[0]).image)
    blob = _all_bytes(path)
    for s in in_view[::5]:  # no copy of the person's old frames is left in any file of the mission
        assert jpeg_before[s][200:1200] not in blob
    assert watch.encode() not in blob


def test_export_after_purge_shows_the_blur_and_review_opens(recorded, tmp_path):
    from gcs.recording.export import export_all

    path = _copy(recorded, tmp_path)
    watch, track = _target(path)
    purge_watch(path, watch)
    out = export_all(path, tmp_path / "out", clip=(0.0, 6.0))
    assert {"mot", "tags", "clip", "report"} <= set(out)
    cap = cv2.VideoCapture(str(out["clip"]))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    with Mission.open(path) as m:
        assert n == len(m.frames_between(m.t0_s, m.t0_s + 6.0))
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "review", str(path), "--port", "0", "--duration", "1"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_review_says_who_was_purged_when_without_naming_them(recorded, tmp_path):
    import viser

    from ui.review import Timeline

    path = _copy(recorded, tmp_path)
    watch, track = _target(path)
    purge_watch(path, watch)
    with Mission.open(path) as m:
        notes = m.purges()
        purge_events = [e for e in m.events() if e.text.startswith("purge:")]
        t0 = m.t0_s
    assert len(notes) == 1 and "frames blurred" in notes[0] and watch not in notes[0]
    assert len(purge_events) == 1 and abs(purge_events[0].t_s - t0) < 1.0  # at the start of the timeline
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        tl = Timeline(server.gui, t0_s=t0, t1_s=t0 + 6.0, notes=[f"Privacy purge: {n}" for n in notes])
        assert "Privacy purge: one watch&#x27;s data removed" in tl.notes_html.content
        assert Timeline(server.gui, t0_s=t0, t1_s=t0 + 6.0).notes_html is None
    finally:
        server.stop()


def test_black_mode_fills_the_boxes_black(recorded, tmp_path):
    path = _copy(recorded, tmp_path)
    watch, track = _target(path)
    with Mission.open(path) as m:
        seq = m.con.execute("SELECT frame_seq FROM tracks WHERE track_id = ? AND frame_seq IN (SELECT seq FROM "
                            "frames) ORDER BY frame_seq LIMIT 1 OFFSET 10", (track,)).fetchone()[0]
        box = next(t for t in m.tracks_of_frame(seq) if t.track_id == track).box_xyxy
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "missions", "purge", str(path), "--watch", watch,
                        "--video", "black"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "video frames blacked out" in r.stdout
    with Mission.open(path) as m:
        img = m.frame_by_seq(seq).image
        x1, y1, x2, y2 = _inner(box, img.shape[1], img.shape[0])
        assert img[y1:y2, x1:x2].mean() < 12


def test_an_interrupted_purge_is_completed_by_running_it_again(recorded, tmp_path, monkeypatch):
    from gcs.recording import redaction

    path = _copy(recorded, tmp_path)
    watch, track = _target(path)
    with Mission.open(path) as m:
        s = m.con.execute("SELECT frame_seq FROM tracks WHERE track_id = ? AND frame_seq IN (SELECT seq FROM "
                          "frames) LIMIT 1", (track,)).fetchone()[0]
        old = m._read(*m.con.execute("SELECT segment, offset, length FROM frames WHERE seq = ?", (s,)).fetchone())
    # the process dies after the commit, before the old segments are deleted
    monkeypatch.setattr(redaction.VideoRewrite, "finish", lambda self: None)
    purge_watch(path, watch)
    assert old[200:1200] in _all_bytes(path / VIDEO_DIR)
    monkeypatch.undo()
    again = purge_watch(path, watch)
    assert again.frames_obscured == 0  # nothing left to find, and the old video is gone
    assert old[200:1200] not in _all_bytes(path)
    with Mission.open(path) as m:
        assert m.frame_by_seq(s) is not None


def test_obscure_rejects_an_unknown_mode_and_purge_a_bad_mode_or_id(tmp_path, recorded):
    img = np.random.default_rng(0).integers(0, 255, (40, 40, 3), np.uint8)
    with pytest.raises(ValueError, match="blur, black"):
        obscure(img, [(0, 0, 10, 10)], "smudge")  # type: ignore[arg-type]
    out = obscure(img, [(5, 5, 30, 30)])
    assert np.array_equal(out[:5], img[:5]) and not np.array_equal(out[5:30, 5:30], img[5:30, 5:30])
    path = _copy(recorded, tmp_path)
    with pytest.raises(ValueError, match="unknown video mode"):
        purge_watch(path, "w1", video="smudge")
    with pytest.raises(ValueError, match="watch id"):
        purge_watch(path, "")


def test_frames_stored_smaller_and_frames_between_track_rows_are_blurred_too(tmp_path):
    """Boxes are in the size the frame index records; the stored JPEG may be smaller. Frames that
    perception skipped (no track row) between two rows get the interpolated box; beyond the hold after
    the track's last row nothing is touched."""
    from fusion.types import Frame, Tag, TrackSnapshot
    from gcs.recording.recorder import Recorder
    from gcs.recording.redaction import HOLD_FRAMES

    rng = np.random.default_rng(1)
    texture = rng.integers(0, 255, (360, 640, 3), np.uint8)  # sharp everywhere: a blur shows
    rec = Recorder.create(tmp_path, station_id="small", max_pending_frames=10 ** 6, video_width_px=320)

    def box(k):  # the person walks right, 4 px a frame (full-size pixels)
        return (100.0 + 4 * k, 100.0, 160.0 + 4 * k, 260.0)

    last_row = 30
    for k in range(60):
        t = k / 15
        rec.put_frame(t, Frame(k, t, t, texture))
        if k % 3 == 0 and k <= last_row:  # perception ran on every third frame only
            rec.put_tracks(t, k, [TrackSnapshot("v1", box(k), 0.9, k, k, 0),
                                  TrackSnapshot("v2", (450.0, 50.0, 520.0, 200.0), 0.9, k, k, 0)])
        rec.put_tags(t, [Tag(t, "v1", "w-purged", 0.9, "tagged"), Tag(t, "v2", "w-kept", 0.9, "tagged")])
    rec.close()
    with Mission.open(rec.path) as m:
        before = {k: m.frame_by_seq(k).image for k in range(60)}
    report = purge_watch(rec.path, "w-purged")
    assert report.tracks_obscured == ("v1",)
    assert report.frames_obscured == last_row + HOLD_FRAMES + 1
    with Mission.open(rec.path) as m:
        for k in (1, 2, 13, 29, last_row + HOLD_FRAMES):  # between rows (interpolated) and in the hold
            img = m.frame_by_seq(k).image  # back at 640x360, the size boxes are measured in
            x1, y1, x2, y2 = (int(v) for v in box(min(k, last_row)))
            inner = (slice(y1 + 4, y2 - 4), slice(x1 + 4, x2 - 4))
            assert _sharpness(img[inner]) < 0.35 * _sharpness(before[k][inner]), f"frame {k} not blurred"
            kept = (slice(54, 196), slice(454, 516))
            assert np.abs(img[kept].astype(int) - before[k][kept]).mean() < 3.0
        k = last_row + HOLD_FRAMES + 1
        assert np.array_equal(m.frame_by_seq(k).image, before[k])  # the person left: untouched
