"""Take one person's image out of a mission's stored video (the video half of a purge).

Which boxes are the person's: every track the mission links to the watch — a tag of any method and
state (`tagged` or `tentative`) naming the watch, or a ground-truth (track, watch) pair — over the
whole of that track (a track is one person from its first frame to its last), plus the simulator's
own boxes of the wearer (`truth_people`). A purge errs on the side of the person who asked: a track
that was once tagged with the watch is blurred even where the tag later moved on.

Where their boxes are: the `tracks` rows of those tracks; a stored frame between two rows of a track
(perception skipped it) gets the box interpolated between them, and a few frames before the track's
first row and after its last get its first and last box (a person is in view before a tracker
confirms them). Boxes are widened by a margin, since a detector's box is tight and a blur must also
cover the hair and the arms.

How: the JPEG of every affected frame is decoded, the boxes pixelated and blurred (or blacked out) and
re-encoded; the frames without the person keep their bytes. The segment files that hold an affected
frame are rewritten as new segment files, the frame index is pointed at them inside the purge's
transaction, and only after it commits are the old files deleted (`VideoRewrite.finish`). A purge
that stops half way leaves either the old index and old files (plus unused new ones) or the new
index (plus unused old ones); `drop_unindexed_segments` removes what no index row points at, and a
purge runs it first, so running the purge again completes it.
"""
from __future__ import annotations

import bisect
import json
import os
import sqlite3
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from gcs.recording.recorder import VIDEO_DIR, RecorderError

Box = tuple[float, float, float, float]
VideoMode = Literal["blur", "black"]
VIDEO_MODES: tuple[str, ...] = ("blur", "black")

MARGIN = 0.15  # of the box's width and height, each side
HOLD_FRAMES = 8  # frames before a track's first row and after its last that still get its box
MAX_GAP_FRAMES = 45  # a longer gap between two rows of a track is not interpolated (the person left)
MIN_QUALITY = 90  # re-encoding quality floor: keeps the generation loss of the frames around the box small


def linked_tracks(con: sqlite3.Connection, watch_id: str) -> set[str]:
    """Every track id the mission ever put this watch on (any tag set, any state, or ground truth)."""
    q = ("SELECT DISTINCT track_id FROM tags WHERE watch_id = ? "
         "UNION SELECT DISTINCT track_id FROM truth WHERE watch_id = ?")
    return {str(r[0]) for r in con.execute(q, (watch_id, watch_id))}


def person_boxes(con: sqlite3.Connection, watch_id: str, *, hold_frames: int = HOLD_FRAMES,
                 max_gap_frames: int = MAX_GAP_FRAMES) -> tuple[set[str], dict[int, list[Box]]]:
    """(the linked tracks, stored frame seq -> the person's boxes in it), boxes in the pixel size the
    frame index records (the size tracks are measured in), not yet widened."""
    tracks = linked_tracks(con, watch_id)
    stored = [r[0] for r in con.execute("SELECT seq FROM frames ORDER BY seq")]
    out: dict[int, list[Box]] = defaultdict(list)
    for tid in sorted(tracks):
        rows = con.execute("SELECT frame_seq, x1, y1, x2, y2 FROM tracks WHERE track_id = ? ORDER BY frame_seq",
                           (tid,)).fetchall()
        rows = [r for r in rows if None not in r]
        if not rows:
            continue
        seqs = [r[0] for r in rows]
        lo = bisect.bisect_left(stored, seqs[0] - hold_frames)
        hi = bisect.bisect_right(stored, seqs[-1] + hold_frames)
        for s in stored[lo:hi]:
            box = _box_at(rows, seqs, s, hold_frames, max_gap_frames)
            if box is not None:
                out[s].append(box)
    for seq, *box in con.execute("SELECT frame_seq, x1, y1, x2, y2 FROM truth_people WHERE watch_id = ? AND "
                                 "frame_seq IS NOT NULL AND x1 IS NOT NULL AND x2 > x1 AND y2 > y1", (watch_id,)):
        out[int(seq)].append(tuple(map(float, box)))
    stored_set = set(stored)
    return tracks, {s: b for s, b in out.items() if s in stored_set}


def _box_at(rows: list[tuple], seqs: list[int], s: int, hold: int, max_gap: int) -> Box | None:
    i = bisect.bisect_left(seqs, s)
    if i < len(seqs) and seqs[i] == s:
        return tuple(map(float, rows[i][1:]))
    if i == 0:
        return tuple(map(float, rows[0][1:])) if seqs[0] - s <= hold else None
    if i == len(seqs):
        return tuple(map(float, rows[-1][1:])) if s - seqs[-1] <= hold else None
    s0, s1 = seqs[i - 1], seqs[i]
    if s1 - s0 > max_gap:  # out of view in between: only the hold at either end
        if s - s0 <= hold:
            return tuple(map(float, rows[i - 1][1:]))
        if s1 - s <= hold:
            return tuple(map(float, rows[i][1:]))
        return None
    a = (s - s0) / (s1 - s0)
    b0, b1 = np.asarray(rows[i - 1][1:], float), np.asarray(rows[i][1:], float)
    return tuple(map(float, (1 - a) * b0 + a * b1))


def widen(box: Box, width_px: int, height_px: int, margin: float = MARGIN) -> tuple[int, int, int, int] | None:
    """The box grown by `margin` each side, in whole pixels inside the image; None when nothing is left."""
    x1, y1, x2, y2 = box
    mx, my = (x2 - x1) * margin, (y2 - y1) * margin
    ix1, iy1 = max(0, int(np.floor(x1 - mx))), max(0, int(np.floor(y1 - my)))
    ix2, iy2 = min(width_px, int(np.ceil(x2 + mx))), min(height_px, int(np.ceil(y2 + my)))
    if ix2 <= ix1 or iy2 <= iy1:
        return None
    return ix1, iy1, ix2, iy2


def obscure(image: np.ndarray, boxes: list[tuple[int, int, int, int]], mode: VideoMode = "blur") -> np.ndarray:
    """The image with each (integer, in-image) box pixelated into blocks of a quarter of the box's
    short side (6 px at least) and then blurred, or filled black. Pixels outside the boxes stay."""
    import cv2

    if mode not in VIDEO_MODES:
        raise ValueError(f"unknown video mode '{mode}' (known: {', '.join(VIDEO_MODES)})")
    out = image.copy()
    for x1, y1, x2, y2 in boxes:
        roi = out[y1:y2, x1:x2]
        if mode == "black":
            roi[:] = 0
            continue
        h, w = roi.shape[:2]
        block = max(6, min(h, w) // 4)
        small = cv2.resize(roi, (max(1, w // block), max(1, h // block)), interpolation=cv2.INTER_AREA)
        coarse = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        k = max(3, (block // 2) * 2 + 1)
        roi[:] = cv2.GaussianBlur(coarse, (k, k), 0)
    return out


def segment_path(mission: Path, segment: int) -> Path:
    return Path(mission) / VIDEO_DIR / f"{segment:06d}.mjpg"


def drop_unindexed_segments(con: sqlite3.Connection, mission: Path) -> int:
    """Delete the segment files no frame index row points at (what an interrupted purge left)."""
    used = {int(r[0]) for r in con.execute("SELECT DISTINCT segment FROM frames")}
    n = 0
    vdir = Path(mission) / VIDEO_DIR
    for f in sorted(vdir.glob("*.mjpg")) if vdir.is_dir() else []:
        try:
            seg = int(f.stem)
        except ValueError:
            continue
        if seg not in used:
            f.unlink()
            n += 1
    for f in sorted(vdir.glob("*.mjpg.part")) if vdir.is_dir() else []:
        f.unlink()
        n += 1
    return n


def _jpeg_quality(con: sqlite3.Connection) -> int:
    row = con.execute("SELECT value FROM config WHERE section = 'record'").fetchone()
    q = 85
    if row:
        try:
            q = int(json.loads(row[0]).get("jpeg_quality", 85))
        except (ValueError, TypeError, AttributeError):
            pass
    return max(MIN_QUALITY, min(100, q))


@dataclass
class VideoRewrite:
    """One purge's new video: prepared before the transaction, applied inside it, finished after."""

    mission: Path
    tracks: tuple[str, ...] = ()
    frames_changed: int = 0
    boxes_obscured: int = 0
    _index: list[tuple[int, int, int, int]] = field(default_factory=list)  # (segment, offset, length, seq)
    _old: list[int] = field(default_factory=list)
    _new: list[int] = field(default_factory=list)

    @property
    def segments_rewritten(self) -> int:
        return len(self._old)

    def apply(self, con: sqlite3.Connection) -> None:
        """Point the frame index at the new segments (call inside the purge's transaction)."""
        con.executemany("UPDATE frames SET segment = ?, offset = ?, length = ? WHERE seq = ?", self._index)

    def finish(self) -> None:
        """After the commit: the old segments (with the person's image) go."""
        for seg in self._old:
            segment_path(self.mission, seg).unlink(missing_ok=True)

    def abort(self) -> None:
        """The transaction failed: the new segments go, the old index and files stay as they were."""
        for seg in self._new:
            segment_path(self.mission, seg).unlink(missing_ok=True)


def prepare_rewrite(con: sqlite3.Connection, mission: str | Path, watch_id: str, *,
                    mode: VideoMode = "blur") -> VideoRewrite:
    """Write the new segment files with the person obscured; change nothing the mission uses yet."""
    mission = Path(mission)
    if mode not in VIDEO_MODES:
        raise ValueError(f"unknown video mode '{mode}' (known: {', '.join(VIDEO_MODES)})")
    tracks, boxes = person_boxes(con, watch_id)
    rw = VideoRewrite(mission, tuple(sorted(tracks)))
    if not boxes:
        return rw
    quality = _jpeg_quality(con)
    affected = sorted({seg for seq, seg in con.execute("SELECT seq, segment FROM frames") if seq in boxes})
    files = [int(f.stem) for f in (mission / VIDEO_DIR).glob("*.mjpg") if f.stem.isdigit()]
    top = max([*files, *(r[0] for r in con.execute("SELECT max(segment) FROM frames") if r[0] is not None)])
    try:
        for k, seg in enumerate(affected):
            new = top + 1 + k
            rw._new.append(new)
            _rewrite_segment(con, mission, seg, new, boxes, quality, mode, rw)
            rw._old.append(seg)
    except BaseException:
        rw.abort()
        raise
    return rw


def _rewrite_segment(con: sqlite3.Connection, mission: Path, seg: int, new: int, boxes: dict[int, list[Box]],
                     quality: int, mode: VideoMode, rw: VideoRewrite) -> None:
    import cv2

    rows = con.execute("SELECT seq, offset, length, width_px, height_px FROM frames WHERE segment = ? "
                       "ORDER BY offset", (seg,)).fetchall()
    part = segment_path(mission, new).with_suffix(".mjpg.part")
    offset = 0
    with open(segment_path(mission, seg), "rb") as src, open(part, "wb") as dst:
        for seq, off, length, w_px, h_px in rows:
            src.seek(off)
            data = src.read(length)
            if len(data) != length:
                raise RecorderError(f"{mission.name}: segment {seg} is shorter than its index (frame {seq})")
            if seq in boxes:
                image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                if image is None:
                    raise RecorderError(f"{mission.name}: frame {seq} does not decode; nothing was purged")
                h, w = image.shape[:2]
                sx, sy = (w / w_px if w_px else 1.0), (h / h_px if h_px else 1.0)  # stored smaller than measured
                rects = [r for b in boxes[seq]
                         if (r := widen((b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy), w, h)) is not None]
                if rects:
                    ok, buf = cv2.imencode(".jpg", obscure(image, rects, mode), [cv2.IMWRITE_JPEG_QUALITY, quality])
                    if not ok:
                        raise RecorderError(f"{mission.name}: JPEG encoding failed for frame {seq}")
                    data = buf.tobytes()
                    rw.frames_changed += 1
                    rw.boxes_obscured += len(rects)
            dst.write(data)
            rw._index.append((new, offset, len(data), seq))
            offset += len(data)
        dst.flush()
        os.fsync(dst.fileno())
    os.replace(part, segment_path(mission, new))
