"""The review's *Raw video* folder: the drone's own H.264, as gcs/recording/raw_video.py stored it
(`video_raw.mp4`, then `video_raw-2.mp4`, ... after a restarted stream), in the browser's own player.

viser serves only its client's files, so each MP4 goes to the page inside the HTML as a data: URL;
files past MAX_INLINE_BYTES are listed with their path instead (open them in any player: they are
plain MP4). The reviewer's JPEG timeline stays what the panels and overlays follow; the raw video is
the untouched picture beside it.
"""
from __future__ import annotations

import base64
import html
from pathlib import Path

MAX_INLINE_BYTES = 48 * 1024 * 1024


def raw_videos(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    first = folder / "video_raw.mp4"
    rest = sorted(folder.glob("video_raw-*.mp4"), key=lambda p: int(p.stem.rsplit("-", 1)[-1])
                  if p.stem.rsplit("-", 1)[-1].isdigit() else 0)
    return ([first] if first.is_file() else []) + [p for p in rest if p.is_file()]


def raw_video_html(path: Path, *, max_bytes: int = MAX_INLINE_BYTES) -> str:
    size = path.stat().st_size
    name = html.escape(path.name)
    if size > max_bytes:
        return (f"<div data-aerotag='raw-video-file' style='font-size:12px'>{name}: {size / 1e6:.0f} MB, "
                f"too big for the page; open {html.escape(str(path))} in a video player</div>")
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f"<div style='font-size:12px'>{name} ({size / 1e6:.1f} MB, as the drone sent it)</div>"
            f"<video data-aerotag='raw-video' controls preload='metadata' style='width:100%' "
            f"src='data:video/mp4;base64,{data}'></video>")


def add_raw_video(gui, folder: str | Path) -> int:
    """A *Raw video* folder with a player per file; 0 when the mission has none (no folder then)."""
    files = raw_videos(folder)
    if not files:
        return 0
    with gui.add_folder("Raw video", expand_by_default=False):
        for p in files:
            try:
                gui.add_html(raw_video_html(p))
            except OSError as e:
                gui.add_html(f"<div style='font-size:12px;color:#c00'>{html.escape(p.name)}: cannot read "
                             f"({html.escape(e.strerror or str(e))})</div>")
    return len(files)
