"""The drone's camera over Zenoh: encoders, the publisher, the station's VideoSource, the RTSP relay.

Drone side: `VideoPublisher` encodes BGR images (JPEG with OpenCV, or H.264 with PyAV/libx264 tuned
for zero latency: no B-frames, an IDR with SPS/PPS every `gop_s`) and publishes, for every frame, the
camera message then the frame (docs/protocol.md), and holds a liveliness token while it runs.

Station side: `ZenohVideoSource` keeps only the newest frame (a slow consumer never gets stale ones),
decodes off Zenoh's threads, pairs each frame with its camera pose, counts lost, late, corrupt and
superseded frames, measures the link's frame rate, bytes/s and capture-to-decoded latency, notices
a publisher that died (its token goes) or stalled, and picks the stream up again when it restarts.
"""
from __future__ import annotations

import logging
import random
import threading
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import replace
from fractions import Fraction
from typing import Any

import numpy as np

from drivers import video_protocol as vp
from drivers.wire import ProtocolError
from drivers.zenoh_session import undeclare_all
from fusion.types import CameraPose, Frame

log = logging.getLogger("drivers.zenoh_video")


# ---------------------------------------------------------------- codecs

class JpegEncoder:
    codec = "jpeg"

    def __init__(self, quality: int = 80) -> None:
        import cv2

        self._cv2 = cv2
        self._params = [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)]

    def encode(self, image: np.ndarray) -> list[tuple[bytes, bool]]:
        ok, buf = self._cv2.imencode(".jpg", image, self._params)
        if not ok:
            raise ValueError("JPEG encoding failed")
        return [(buf.tobytes(), True)]


class H264Encoder:
    """libx264 through PyAV: ultrafast, zerolatency (one packet out per frame in), constant GOP."""

    codec = "h264"

    def __init__(self, width: int, height: int, fps: float, *, bitrate_bps: int = 2_500_000,
                 gop_s: float = 1.0) -> None:
        import av

        if width % 2 or height % 2:
            raise ValueError(f"H.264 needs an even frame size, got {width}x{height}")
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width, ctx.height = width, height
        ctx.pix_fmt = "yuv420p"
        rate = Fraction(fps).limit_denominator(1000)
        ctx.time_base = 1 / rate
        ctx.framerate = rate
        ctx.bit_rate = int(bitrate_bps)
        ctx.gop_size = max(1, int(round(fps * gop_s)))
        ctx.max_b_frames = 0
        ctx.options = {"preset": "ultrafast", "tune": "zerolatency",
                       "x264-params": f"keyint={ctx.gop_size}:min-keyint={ctx.gop_size}:scenecut=0:"
                                      f"vbv-maxrate={bitrate_bps // 1000}:vbv-bufsize={bitrate_bps // 2000}"}
        ctx.thread_count = 1
        self._ctx, self._av, self._pts = ctx, av, 0
        self.width, self.height = width, height

    def encode(self, image: np.ndarray) -> list[tuple[bytes, bool]]:
        if image.shape[1] != self.width or image.shape[0] != self.height:
            raise ValueError(f"frame is {image.shape[1]}x{image.shape[0]}, the stream is {self.width}x{self.height}")
        frame = self._av.VideoFrame.from_ndarray(image, format="bgr24").reformat(format="yuv420p")
        frame.pts = self._pts
        self._pts += 1
        return [(bytes(p), bool(p.is_keyframe)) for p in self._ctx.encode(frame)]


class JpegDecoder:
    def __init__(self) -> None:
        import cv2

        self._cv2 = cv2

    def decode(self, data: bytes, keyframe: bool) -> np.ndarray | None:
        img = self._cv2.imdecode(np.frombuffer(data, np.uint8), self._cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError("not a decodable JPEG")
        return img

    def reset(self) -> None:
        pass


class H264Decoder:
    """Decodes access units in order. After a gap (or a restart) it waits for the next keyframe
    rather than show smeared frames."""

    def __init__(self) -> None:
        import av

        self._av = av
        self.reset()

    def reset(self) -> None:
        self._ctx = self._av.CodecContext.create("h264", "r")
        self._ctx.thread_count = 1
        self.need_keyframe = True

    def decode(self, data: bytes, keyframe: bool) -> np.ndarray | None:
        if self.need_keyframe:
            if not keyframe:
                return None
            self.need_keyframe = False
        try:
            frames = self._ctx.decode(self._av.Packet(data))
        except self._av.error.FFmpegError as e:
            self.need_keyframe = True
            raise ValueError(f"H.264 decode failed: {e}") from None
        if not frames:
            return None
        return frames[-1].to_ndarray(format="bgr24")


def make_encoder(codec: str, width: int, height: int, fps: float, *, jpeg_quality: int = 80,
                 bitrate_bps: int = 2_500_000, gop_s: float = 1.0) -> JpegEncoder | H264Encoder:
    if codec == "jpeg":
        return JpegEncoder(jpeg_quality)
    if codec == "h264":
        return H264Encoder(width, height, fps, bitrate_bps=bitrate_bps, gop_s=gop_s)
    raise ValueError(f"codec '{codec}' is not one of jpeg, h264")


# ---------------------------------------------------------------- drone side

class VideoPublisher:
    """Publishes one camera's frames for one drone id. `publish` is called at the camera's rate."""

    def __init__(self, session: Any, drone_id: str = "drone1", *, codec: str = "jpeg", width: int = 1280,
                 height: int = 720, fps: float = 15.0, jpeg_quality: int = 80, bitrate_bps: int = 2_500_000,
                 gop_s: float = 1.0, clock: Callable[[], float] = time.time) -> None:
        import zenoh

        self.session, self.drone_id = session, drone_id
        self.width, self.height, self.fps = width, height, fps
        self.encoder = make_encoder(codec, width, height, fps, jpeg_quality=jpeg_quality,
                                    bitrate_bps=bitrate_bps, gop_s=gop_s)
        self.codec = self.encoder.codec
        self.clock = clock
        self.clock_utc = clock is time.time
        self.stream_id = random.getrandbits(32)
        self.seq = 0
        self.bytes_sent = 0
        # Frames are real-time data: never let a stalled station block the camera loop.
        self._video = session.declare_publisher(vp.VIDEO_KEY.format(drone_id=drone_id),
                                                congestion_control=zenoh.CongestionControl.DROP,
                                                priority=zenoh.Priority.INTERACTIVE_HIGH)
        self._camera = session.declare_publisher(vp.CAMERA_KEY.format(drone_id=drone_id),
                                                 congestion_control=zenoh.CongestionControl.DROP,
                                                 priority=zenoh.Priority.INTERACTIVE_HIGH)
        self._token = session.liveliness().declare_token(vp.VIDEO_ALIVE_KEY.format(drone_id=drone_id))

    def publish(self, image: np.ndarray, *, t_capture_s: float | None = None, camera: CameraPose | None = None,
                vehicle: dict[str, float] | None = None, gimbal: dict[str, float] | None = None) -> int:
        """Encode and send one BGR image captured at `t_capture_s` (default: now on the drone clock).
        Returns the bytes put on the link."""
        t_cap = self.clock() if t_capture_s is None else float(t_capture_s)
        if image.shape[1] != self.width or image.shape[0] != self.height:
            import cv2

            image = cv2.resize(image, (self.width, self.height), interpolation=cv2.INTER_AREA)
        sent = 0
        for data, key in self.encoder.encode(image):
            cam = vp.CameraMessage(self.stream_id, self.seq, t_cap, self.codec, self.width, self.height,
                                   replace(camera, t_s=t_cap) if camera is not None else None, vehicle, gimbal)
            cam_payload = vp.encode_camera(cam)
            frame_payload = vp.encode_frame(vp.EncodedFrame(self.codec, key, self.clock_utc, self.stream_id,
                                                            self.seq, t_cap, self.width, self.height, data))
            self._camera.put(cam_payload)
            self._video.put(frame_payload)
            self.seq = (self.seq + 1) % (1 << 32)
            sent += len(cam_payload) + len(frame_payload)
        self.bytes_sent += sent
        return sent

    def close(self) -> None:
        undeclare_all((self._token, self._video, self._camera))


# ---------------------------------------------------------------- station side

class ZenohVideoSource:
    """The station's video source for one drone over Zenoh (a drivers.video.VideoSource).

    `read()` returns the newest frame not yet read; `frames()` iterates them."""

    def __init__(self, session: Any, drone_id: str = "drone1", *, clock: Callable[[], float] | None = None,
                 stall_s: float = 1.0, late_s: float = 0.5, window_s: float = 3.0,
                 camera_wait_s: float = 0.05) -> None:
        self.session, self.drone_id = session, drone_id
        self.name = f"zenoh:{drone_id}"
        self.camera_wait_s = camera_wait_s
        self._last_error = ""
        self.clock = clock or time.monotonic
        self.stall_s, self.late_s, self.window_s = stall_s, late_s, window_s
        self.counts: Counter[str] = Counter()  # received, decoded, lost, late, corrupt, superseded, restarts, ...
        self.errors: Counter[str] = Counter()
        self.online = False  # a publisher's token is up
        self.stream_id: int | None = None
        self._cond = threading.Condition()
        self._pending: deque[vp.EncodedFrame] = deque()  # waiting for the decoder
        self._latest: Frame | None = None
        self._latest_taken = True
        self._cameras: OrderedDict[tuple[int, int], vp.CameraMessage] = OrderedDict()
        self._last_camera: vp.CameraMessage | None = None
        self._next_seq: int | None = None
        self._decoder: JpegDecoder | H264Decoder | None = None
        self._decoder_codec: str | None = None
        self._arrivals: deque[tuple[float, int]] = deque()  # (station time, bytes)
        self._latencies: deque[float] = deque(maxlen=5000)
        self._last_frame_s: float | None = None
        self._lost_since_s: float | None = None
        self._logged: set[str] = set()
        self._closed = False
        self._handles: list[Any] = []
        self._thread = threading.Thread(target=self._decode_loop, name=f"video-{drone_id}", daemon=True)
        self.on_encoded: Callable[[vp.EncodedFrame], None] | None = None  # called on Zenoh's thread

    def start(self) -> "ZenohVideoSource":
        s = self.session
        self._handles = [
            s.declare_subscriber(vp.CAMERA_KEY.format(drone_id=self.drone_id), self._on_camera),
            s.declare_subscriber(vp.VIDEO_KEY.format(drone_id=self.drone_id), self._on_frame),
            s.liveliness().declare_subscriber(vp.VIDEO_ALIVE_KEY.format(drone_id=self.drone_id),
                                              self._on_alive, history=True),
        ]
        self._thread.start()
        return self

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        undeclare_all(self._handles)
        self._handles = []
        if self._thread.is_alive():
            self._thread.join(timeout=2)

    def __enter__(self) -> "ZenohVideoSource":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ consumer API

    def read(self, timeout_s: float | None = None) -> Frame | None:
        """The newest decoded frame not yet read, waiting up to `timeout_s`; None if none came."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while self._latest_taken and not self._closed:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            if self._closed and self._latest_taken:
                return None
            self._latest_taken = True
            return self._latest

    def frames(self, poll_s: float = 0.2) -> Iterator[Frame]:
        """Newest frames as they come (drivers.video.VideoSource); ends when the source is closed.
        A stalled or restarted publisher does not end it: the stream resumes by itself."""
        while not self._closed:
            frame = self.read(poll_s)
            if frame is not None:
                yield frame

    def latencies_s(self) -> list[float]:
        """Capture-to-decoded latencies of the last frames (drone clock = UTC only), oldest first."""
        with self._cond:
            return list(self._latencies)

    @property
    def stalled(self) -> bool:
        """No frame for `stall_s` although frames were coming (or the publisher is gone)."""
        last = self._last_frame_s
        return last is None or self.clock() - last > self.stall_s

    @property
    def stats(self) -> Any:
        """drivers.video.VideoStats, as every VideoSource reports; `link_stats` has the details."""
        from drivers.video import VideoStats

        c = self.counts
        return VideoStats(frames=c["decoded"], corrupt=c["corrupt"], reconnects=c["restarts"],
                          lost=c["publisher_lost"], connected=self.online and not self.stalled,
                          last_error=self._last_error)

    @property
    def link_stats(self) -> dict[str, Any]:
        now = self.clock()
        with self._cond:
            while self._arrivals and now - self._arrivals[0][0] > self.window_s:
                self._arrivals.popleft()
            arr = list(self._arrivals)
            lat = sorted(self._latencies)
        span = (arr[-1][0] - arr[0][0]) if len(arr) > 1 else 0.0
        fps = (len(arr) - 1) / span if span > 0 else 0.0
        bps = sum(b for _, b in arr) / self.window_s if arr else 0.0
        pct = (lambda q: round(lat[min(len(lat) - 1, int(q * len(lat)))] * 1000, 1) if lat else None)
        base = dict.fromkeys(("received", "decoded", "lost", "late", "corrupt", "superseded", "unread",
                              "restarts", "publisher_up", "publisher_lost", "no_camera", "awaiting_keyframe",
                              "late_arrival"), 0)
        return {**base, **self.counts, "errors": dict(self.errors), "online": self.online, "stalled": self.stalled,
                "fps": round(fps, 2), "bytes_per_s": round(bps), "latency_p50_ms": pct(0.5),
                "latency_p95_ms": pct(0.95), "stream_id": self.stream_id}

    # ------------------------------------------------------------ Zenoh callbacks

    def _bad(self, kind: str, message: str) -> None:
        self.errors[kind] += 1
        self.counts["corrupt"] += 1
        self._last_error = f"{kind}: {message}"
        if kind not in self._logged:
            self._logged.add(kind)
            log.warning("drone %s: dropping %s video payload: %s (further ones are counted, not logged)",
                        self.drone_id, kind, message)

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        up = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if self._closed or up == self.online:  # closed: undeclaring can still call back
                return
            self.online = up
            if up:
                gap = (self.clock() - self._lost_since_s) if self._lost_since_s is not None else None
                self.counts["publisher_up"] += 1
                log.info("drone %s video publisher online%s", self.drone_id,
                         f" again after {gap:.1f} s" if gap is not None else "")
            else:
                self._lost_since_s = self.clock()
                self.counts["publisher_lost"] += 1
                log.warning("drone %s video publisher gone", self.drone_id)

    def _on_camera(self, sample: Any) -> None:
        try:
            msg = vp.decode_camera(sample.payload.to_bytes())
        except ProtocolError as e:
            with self._cond:
                self._bad(f"camera_{e.kind}", str(e))
            return
        with self._cond:
            self._cameras[(msg.stream_id, msg.seq)] = msg
            while len(self._cameras) > 64:
                self._cameras.popitem(last=False)
            self._last_camera = msg
            self._cond.notify_all()

    def _on_frame(self, sample: Any) -> None:
        now = self.clock()
        payload = sample.payload.to_bytes()
        with self._cond:
            if self._closed:
                return
            self.counts["received"] += 1
            self._arrivals.append((now, len(payload)))
            try:
                f = vp.decode_frame(payload)
            except ProtocolError as e:
                self._bad(e.kind, str(e))
                return
            if f.stream_id != self.stream_id:  # first stream, or the publisher restarted
                if self.stream_id is not None:
                    self.counts["restarts"] += 1
                    log.info("drone %s video stream restarted (%08x -> %08x)", self.drone_id,
                             self.stream_id, f.stream_id)
                self.stream_id, self._next_seq = f.stream_id, f.seq
                self._pending.clear()
                self._pending.append(_Reset())
            d = (f.seq - self._next_seq + (1 << 31)) % (1 << 32) - (1 << 31)
            if d < 0:
                self.counts["late"] += 1  # out of order or duplicate: never shown after a newer one
                return
            if d > 0:
                self.counts["lost"] += d
            self._next_seq = (f.seq + 1) % (1 << 32)
            if f.codec == "jpeg":  # every JPEG stands alone: only the newest is worth decoding
                superseded = sum(1 for p in self._pending if isinstance(p, vp.EncodedFrame))
                self.counts["superseded"] += superseded
                self._pending = deque(p for p in self._pending if not isinstance(p, vp.EncodedFrame))
            elif len(self._pending) > 30:  # H.264 decoder far behind: drop to the next keyframe
                self.counts["superseded"] += len(self._pending)
                self._pending.clear()
                self._pending.append(_Reset())
            if d > 0 and f.codec == "h264":
                self._pending.append(_Gap())
            self._pending.append(f)
            self._cond.notify_all()
        tap = self.on_encoded
        if tap is not None:  # the frame as it arrived, in order (the raw-video recorder)
            try:
                tap(f)
            except Exception:
                log.exception("the encoded-frame tap failed")

    # ------------------------------------------------------------ the decoder thread

    def _decode_loop(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                item = self._pending.popleft()
                if isinstance(item, (_Reset, _Gap)):
                    if self._decoder is not None:
                        if isinstance(item, _Reset):
                            self._decoder.reset()
                        elif isinstance(self._decoder, H264Decoder):
                            self._decoder.need_keyframe = True
                    continue
                key = (item.stream_id, item.seq)
                # The camera message is sent first, but Zenoh may run the two subscribers' callbacks
                # on different threads: give it a moment to land.
                deadline = time.monotonic() + self.camera_wait_s
                while key not in self._cameras and not self._closed and time.monotonic() < deadline:
                    self._cond.wait(deadline - time.monotonic())
                cam = self._cameras.pop(key, None)
                if cam is None:
                    self.counts["no_camera"] += 1
                    last = self._last_camera
                    cam = last if last is not None and last.stream_id == item.stream_id else None
            if self._decoder is None or self._decoder_codec != item.codec:
                self._decoder = JpegDecoder() if item.codec == "jpeg" else H264Decoder()
                self._decoder_codec = item.codec
            try:
                image = self._decoder.decode(item.data, item.keyframe)
            except ValueError as e:
                with self._cond:
                    self._bad("undecodable", str(e))
                continue
            if image is None:
                with self._cond:
                    self.counts["awaiting_keyframe"] += 1
                continue
            now = self.clock()
            pose = cam.pose if cam is not None else None
            frame = Frame(seq=item.seq, t_capture_s=item.t_capture_s, arrival_s=now, image=image, camera=pose)
            with self._cond:
                if image.shape[1] != item.width_px or image.shape[0] != item.height_px:
                    self._bad("size_mismatch", f"decoded {image.shape[1]}x{image.shape[0]}, header "
                                               f"{item.width_px}x{item.height_px}")
                    continue
                self.counts["decoded"] += 1
                if item.clock_utc:
                    latency = time.time() - item.t_capture_s
                    self._latencies.append(latency)
                    if latency > self.late_s:
                        self.counts["late_arrival"] += 1
                if not self._latest_taken:
                    self.counts["unread"] += 1  # decoded but replaced before anyone read it
                self._latest, self._latest_taken = frame, False
                self._last_frame_s = now
                self._cond.notify_all()


class _Reset:
    """Marker in the decode queue: new stream, start the decoder afresh."""


class _Gap:
    """Marker in the decode queue: frames were lost, H.264 must wait for a keyframe."""


# ---------------------------------------------------------------- companion computer relay

def relay(url: str, session: Any, drone_id: str = "drone1", *, codec: str = "h264", width: int | None = None,
          height: int | None = None, fps: float | None = None, duration_s: float | None = None,
          stop: threading.Event | None = None, on_frame: Callable[[int], None] | None = None,
          pose: Any = None, latency_s: float = 0.12, **publisher_kw: Any) -> int:
    """Republish a camera's stream (RTSP/UDP/HTTP URL, or a file, looped in real time) over Zenoh, as a
    drone's companion computer would. The stream is read through drivers.video (FFmpeg, low-latency
    options, reconnect with back-off); frames are stamped with the wall clock when read and scaled to
    width x height (default: the stream's own size). With `pose` (a drivers.vehicle_pose
    MavlinkPoseListener on the vehicle's MAVLink) each frame's camera message carries the camera's pose
    at its capture time, read time minus `latency_s`. Returns the frames published."""
    from drivers.video import open_source

    stop = stop or threading.Event()
    is_stream = "://" in url and not url.startswith("file://")
    source = open_source(url) if is_stream else open_source(url, realtime=True, loop=True)
    publisher: VideoPublisher | None = None
    sent, t_start = 0, time.monotonic()
    try:
        for frame in source.frames():
            if stop.is_set() or (duration_s is not None and time.monotonic() - t_start >= duration_s):
                break
            t_read = time.time()
            if publisher is None:
                h, w = frame.image.shape[:2]
                w, h = (width or w) // 2 * 2, (height or h) // 2 * 2
                publisher = VideoPublisher(session, drone_id, codec=codec, width=w, height=h,
                                           fps=fps or 25.0, **publisher_kw)
                log.info("relaying %s as %s %dx%d on %s", url, codec, w, h,
                         vp.VIDEO_KEY.format(drone_id=drone_id))
            camera = frame.camera
            if camera is None and pose is not None:
                camera, _ = pose.locate(frame.arrival_s - latency_s, width_px=w, height_px=h)
            publisher.publish(frame.image, t_capture_s=t_read, camera=camera)
            sent += 1
            if on_frame is not None:
                on_frame(sent)
    finally:
        source.close()
        if publisher is not None:
            publisher.close()
    return sent
