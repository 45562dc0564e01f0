"""The drone's H.264 stream, as it arrived, into the mission folder as MP4: no re-encoding (PyAV remux).

The recorder's JPEG frames are what the review scrubs through; this file is the camera's own
pictures at the camera's quality, for anyone who needs them (evidence, a better detector later). It
is fragmented MP4 (`frag_keyframe+empty_moov`): a browser's <video> and the review play it, and a
station that crashes leaves a playable file up to the last fragment. Packets are Annex-B as the
drone sent them; the MP4 muxer turns them into length-prefixed samples and takes SPS/PPS from the
first keyframe, so recording starts at a keyframe. A new stream (the drone's publisher restarted,
or its size changed) starts a new file, `video_raw-2.mp4`, ...

Timestamps are the drone's capture times (microseconds from the file's first frame), so gaps from
lost frames keep their length in playback.
"""
from __future__ import annotations

import logging
import threading
from fractions import Fraction
from pathlib import Path

log = logging.getLogger("gcs.recording.raw_video")

TIME_BASE = Fraction(1, 1_000_000)


class RawVideoRecorder:
    """Feed it `drivers.video_protocol.EncodedFrame`s (any thread); H.264 ones are remuxed into MP4."""

    def __init__(self, folder: str | Path, *, stem: str = "video_raw", fps_hint: float = 15.0) -> None:
        self.folder = Path(folder)
        self.stem, self.fps_hint = stem, fps_hint
        self._lock = threading.Lock()
        self._out = None
        self._stream = None
        self._key: tuple | None = None  # (stream id, width, height) of the open file
        self._t0: float | None = None
        self._last_pts = -1
        self.paths: list[Path] = []
        self.packets = 0
        self.skipped = 0  # before the first keyframe, or not H.264
        self.errors = 0

    def _open(self, f) -> None:
        import av

        self._close()
        n = len(self.paths) + 1
        path = self.folder / (f"{self.stem}.mp4" if n == 1 else f"{self.stem}-{n}.mp4")
        out = av.open(str(path), "w", format="mp4",
                      options={"movflags": "frag_keyframe+empty_moov+default_base_moof"})
        st = out.add_stream("h264", rate=int(round(self.fps_hint)))
        st.width, st.height = f.width_px, f.height_px
        st.time_base = TIME_BASE
        st.codec_context.time_base = TIME_BASE
        self._out, self._stream = out, st
        self._key = (f.stream_id, f.width_px, f.height_px)
        self._t0, self._last_pts = f.t_capture_s, -1
        self.paths.append(path)
        log.info("raw video: recording the drone's H.264 into %s", path)

    def put(self, f) -> None:
        if f.codec != "h264":
            self.skipped += 1
            return
        import av

        with self._lock:
            try:
                if self._key != (f.stream_id, f.width_px, f.height_px):
                    if not f.keyframe:
                        self.skipped += 1  # wait for a keyframe: a file must start with SPS/PPS + IDR
                        return
                    self._open(f)
                pts = int(round((f.t_capture_s - self._t0) * 1e6))
                if pts <= self._last_pts:
                    pts = self._last_pts + 1  # the muxer needs increasing timestamps
                self._last_pts = pts
                pkt = av.Packet(f.data)
                pkt.pts = pkt.dts = pts
                pkt.time_base = TIME_BASE
                pkt.stream = self._stream
                if f.keyframe:
                    pkt.is_keyframe = True
                self._out.mux(pkt)
                self.packets += 1
            except (av.error.FFmpegError, OSError, ValueError) as e:
                self.errors += 1
                if self.errors in (1, 10, 100):
                    log.warning("raw video: a packet was not written (%s); %d so far", e, self.errors)
                self._key = None  # start again at the next keyframe, in a new file

    def _close(self) -> None:
        if self._out is not None:
            try:
                self._out.close()
            except Exception as e:  # a fragment already on disk stays playable
                log.warning("raw video: closing %s: %s", self.paths[-1], e)
            self._out = self._stream = None

    def close(self) -> None:
        with self._lock:
            self._close()
            self._key = None
