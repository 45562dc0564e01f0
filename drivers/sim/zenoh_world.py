"""The simulated world on Zenoh, as `gcs sim --zenoh ENDPOINT` serves it to a station.

    world = ZenohWorld("demo", "tcp/127.0.0.1:7447", pose_source=sim_vehicle.true_pose).start()
    ...
    world.stop()

This process is the drone: it runs a Zenoh router listening on the endpoint and publishes the drone
camera's frames, rendered from the simulated world at the vehicle's true pose and gimbal attitude
(or the scenario's own drone pose when there is no vehicle), with their camera messages. Each
frame goes on the wire `latency_s` after its capture (a real camera's encoder and link: 120 ms by
default). With a vehicle the camera messages carry no pose, as a real camera's do: the station
derives it from the vehicle's MAVLink; the true pose goes only with the truth (below). The
scenario's watches run in a process of their own (`python -m drivers.sim.watch --scenario`), as
separate devices, connected as Zenoh clients to the router; both processes share world time 0 (a
Unix time), so the wrists the watches measure are those the camera sees. A station joins with
`gcs fly --zenoh ENDPOINT` (or any Zenoh session connecting there). For `gcs demo`, everything in one
process: `ZenohWorld(name, "", session=station_session, watches="thread")` publishes on the station's
own session (Zenoh delivers a session's puts to its own subscribers). Each frame's ground truth
(the camera's true pose, people, boxes, their watches) goes out on `aerotag/sim/<drone_id>/truth` for end-to-end evaluation.
"""
from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fusion.types import CameraIntrinsics, CameraPose

log = logging.getLogger("drivers.sim.zenoh_world")
ROOT = Path(__file__).resolve().parents[2]
SCENARIO_ALIASES = {"default": "demo"}
TRUTH_KEY = "aerotag/sim/{drone_id}/truth"  # per-frame ground truth, JSON (simulation only)
DEFAULT_LATENCY_S = 0.12  # shutter to the frame on the wire: a real drone camera's encoder and link
CAMERA_MOUNT_M = 0.2  # the gimbal camera's height above the vehicle's reference point (landed: above ground)


def camera_pose_from_vehicle(p: Any, intrinsics: CameraIntrinsics) -> CameraPose:
    """A drivers.sim.vehicle.SimPose (body + gimbal angles) as the camera's absolute pose.

    The gimbal stabilises pitch and roll, so the camera's pitch is the gimbal's and its roll is 0;
    its yaw is the vehicle's heading plus the gimbal's yaw; it sits CAMERA_MOUNT_M above the
    vehicle's position (so a landed drone's camera is just above the grass, not in it)."""
    return CameraPose(p.t_s, p.east_m, p.north_m, max(p.up_m, 0.0) + CAMERA_MOUNT_M,
                      (p.yaw_deg + p.gimbal_yaw_deg) % 360.0,
                      p.gimbal_pitch_deg, 0.0, intrinsics, p.origin)


def truth_payload(stream_id: int, seq: int, t_capture_s: float, t_world_s: float, truth: Any,
                  watch_of: dict[str, str | None], camera: CameraPose | None = None) -> bytes:
    """Ground truth of one published frame (simulation only, for evaluating a station end to end):
    the camera's true pose, who is in the picture, where, and which watch they wear."""
    cam = None if camera is None else {k: round(float(getattr(camera, k)), 4) for k in
                                       ("east_m", "north_m", "up_m", "yaw_deg", "pitch_deg", "roll_deg")}
    if cam is not None and camera.intrinsics is not None:
        k = camera.intrinsics
        cam["intrinsics"] = {"width_px": k.width_px, "height_px": k.height_px, "fx_px": round(k.fx_px, 3),
                             "fy_px": round(k.fy_px, 3), "cx_px": k.cx_px, "cy_px": k.cy_px}
    return json.dumps({
        "v": 1, "stream_id": stream_id, "seq": seq, "t_capture_s": t_capture_s, "t_world_s": round(t_world_s, 4),
        "camera": cam,
        "people": [{"person_id": p.person_id, "watch_id": watch_of.get(p.person_id),
                    "box_xyxy": [round(float(v), 1) for v in p.box_xyxy],
                    "ground_en_m": [round(float(v), 3) for v in p.ground_en_m],
                    "visible_fraction": round(float(p.visible_fraction), 3)} for p in truth.people],
    }, separators=(",", ":")).encode()


def _die_with_parent() -> None:
    """In the watches' process: get SIGTERM when the drone's process dies, however it dies (Linux)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class ZenohWorld:
    def __init__(self, scenario: str, endpoint: str, *, pose_source: Callable[[], Any] | None = None,
                 drone_id: str = "drone1", codec: str = "h264", fps: float = 15.0, width: int = 1280,
                 height: int = 720, watches: str = "process", seed: int | None = None,
                 session: Any = None, loop: bool = False, latency_s: float = DEFAULT_LATENCY_S) -> None:
        from drivers.sim.scenario import load_scenario
        from drivers.sim.world import World

        self.scenario_name = SCENARIO_ALIASES.get(scenario, scenario)
        self.world = World(load_scenario(self.scenario_name), seed=seed,
                           intrinsics=None, loop=loop)  # loop: past the scenario's end it starts over
        self.intrinsics = CameraIntrinsics.from_hfov(width, height, self.world.scenario.hfov_deg or 70.0)
        self.endpoint, self.pose_source, self.drone_id = endpoint, pose_source, drone_id
        self.codec, self.fps, self.width, self.height = codec, fps, width, height
        if watches not in ("process", "thread", "none"):
            raise ValueError(f"watches '{watches}' is not one of process, thread, none")
        self.run_watches = watches
        self._watch_stop = threading.Event()
        self._watch_thread: threading.Thread | None = None
        self._sim_watches: list = []
        self.seed = seed
        self.world_t0 = 0.0
        self.frames = 0
        self.failed = 0
        self.render_s = 0.0
        if not 0.0 <= latency_s <= 5.0:
            raise ValueError(f"capture latency {latency_s:g} s is not between 0 and 5 s")
        self.latency_s = latency_s
        # With a vehicle the frames go out without a pose, as a real camera's do: the station derives it
        # from the vehicle's MAVLink. The true pose goes with the truth, and stays here by frame, for scoring.
        self.sends_pose = pose_source is None
        self._true_cameras: OrderedDict[int, CameraPose] = OrderedDict()
        self._session, self._own_session = session, session is None
        self._publisher = None
        self._watch_proc: subprocess.Popen | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._camera_loop, name="sim-camera", daemon=True)

    def start(self) -> "ZenohWorld":
        from drivers.zenoh_session import make_config, open_session
        from drivers.zenoh_video import VideoPublisher

        if self._session is None:
            if not self.endpoint:
                raise ValueError("ZenohWorld needs an endpoint to listen on, or a session")
            # A router, so that the watches (clients) and the station (peer or client) meet here.
            self._session = open_session(make_config(mode="router", listen=[self.endpoint]))
        self._publisher = VideoPublisher(self._session, self.drone_id, codec=self.codec, width=self.width,
                                         height=self.height, fps=self.fps)
        self._truth_pub = self._session.declare_publisher(TRUTH_KEY.format(drone_id=self.drone_id))
        self._watch_of = {p.person_id: (p.watch.watch_id if p.watch else None) for p in self.world.people}
        self.world_t0 = time.time()
        if self.run_watches == "thread" and self.world.watches:  # `gcs demo`: all in one process
            from drivers.sim.watch import scenario_watches, stream

            self._sim_watches = scenario_watches(self._session, self.world, world_t0_unix=self.world_t0)
            for w, _ in self._sim_watches:
                w.start()
            self._watch_thread = threading.Thread(target=stream, args=(self._sim_watches,),
                                                  kwargs={"stop": self._watch_stop}, name="sim-watches", daemon=True)
            self._watch_thread.start()
        if self.run_watches == "process" and self.world.watches:
            cmd = [sys.executable, "-m", "drivers.sim.watch", "--connect", self.endpoint, "--scenario",
                   self.scenario_name, "--world-t0", repr(self.world_t0)]
            if self.seed is not None:
                cmd += ["--seed", str(self.seed)]
            self._watch_proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True,
                                                preexec_fn=_die_with_parent)
            line = self._watch_proc.stdout.readline()
            if not line.startswith("READY"):
                self.stop()
                raise RuntimeError(f"the simulated watches did not start ({line.strip() or 'no output'})")
            log.info("simulated watches %s online (pid %d)", line.split()[1:], self._watch_proc.pid)
        self._thread.start()
        return self

    def camera_pose(self, t_world_s: float) -> CameraPose:
        if self.pose_source is not None:
            p = self.pose_source()
            if isinstance(p, CameraPose):
                return p
            if p is not None:
                return camera_pose_from_vehicle(p, self.intrinsics)
        return self.world.camera_pose(t_world_s, self.intrinsics)

    @property
    def hfov_deg(self) -> float:
        import math

        return math.degrees(2 * math.atan(self.intrinsics.width_px / 2 / self.intrinsics.fx_px))

    def true_camera(self, seq: int) -> CameraPose | None:
        """The true pose of a frame this world published (recent frames only), for scoring."""
        return self._true_cameras.get(seq)

    def _publish(self, item: tuple) -> None:
        t_cap, t_world, image, truth, cam = item
        seq = self._publisher.seq
        self._publisher.publish(image, t_capture_s=t_cap, camera=cam if self.sends_pose else None,
                                gimbal={"pitch_deg": cam.pitch_deg, "yaw_deg": 0.0, "roll_deg": 0.0}
                                if self.sends_pose else None)
        self._true_cameras[seq] = cam
        while len(self._true_cameras) > 256:
            self._true_cameras.popitem(last=False)
        self._truth_pub.put(truth_payload(self._publisher.stream_id, seq, t_cap, t_world, truth,
                                          self._watch_of, cam))

    def _camera_loop(self) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        in_flight: deque[tuple[float, tuple]] = deque()  # (due, frame): captured, not yet on the wire
        while not self._stop.is_set():
            now = time.monotonic()
            while in_flight and in_flight[0][0] <= now:
                try:
                    self._publish(in_flight.popleft()[1])
                except Exception:
                    self.failed += 1
                    if self.failed == 1:
                        log.exception("simulated camera frame failed (further failures are counted)")
            if now >= next_t:
                t_cap = time.time()
                t_world = t_cap - self.world_t0
                if not self.world.loop:
                    t_world = min(t_world, self.world.duration_s)
                cam = self.camera_pose(t_world)
                t0 = time.perf_counter()
                try:
                    image, truth = self.world.render(cam, t_world)
                    in_flight.append((now + self.latency_s, (t_cap, t_world, image, truth, cam)))
                except Exception:
                    self.failed += 1
                    if self.failed == 1:
                        log.exception("simulated camera frame failed (further failures are counted)")
                self.render_s += time.perf_counter() - t0
                self.frames += 1
                next_t += period
                if next_t < time.monotonic():
                    next_t = time.monotonic()  # slower than fps: drop the frames it could not make
                continue
            wake = min(next_t, in_flight[0][0]) if in_flight else next_t
            delay = wake - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def stop(self) -> None:
        self._stop.set()
        self._watch_stop.set()
        if self._watch_thread is not None:
            self._watch_thread.join(timeout=5)
        for w, _ in self._sim_watches:
            w.close()
        self._sim_watches = []
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        if self._watch_proc is not None and self._watch_proc.poll() is None:
            self._watch_proc.terminate()
            try:
                self._watch_proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._watch_proc.kill()
                self._watch_proc.wait()
        if getattr(self, "_truth_pub", None) is not None:
            self._truth_pub.undeclare()
            self._truth_pub = None
        if self._publisher is not None:
            self._publisher.close()
            self._publisher = None
        if self._own_session and self._session is not None:
            self._session.close()
            self._session = None
