"""The camera component (100): CAMERA_INFORMATION (empty definition URI, so MAVSDK downloads nothing),
photos, video capture, and the video stream's URI."""
from __future__ import annotations

import math
import time

from drivers.sim.vehicle.command import Command
from drivers.sim.vehicle.frames import euler_to_q
from drivers.sim.vehicle.px4 import GIMBAL_COMP, mavlink, param_int


class CameraComponent:
    """State: `image_index` (photos taken), `recording_since` (monotonic s, None when not recording),
    `photos` (each photo's CAMERA_IMAGE_CAPTURED, sent again when a station asks for a missed one),
    `capture_status_hz` (the CAMERA_CAPTURE_STATUS rate VIDEO_START_CAPTURE asked for; 0: only on request)."""

    def _reset_camera(self) -> None:
        self.image_index = 0
        self.recording_since: float | None = None
        self.photos: list = []
        self.capture_status_hz = 0.0

    def _take_photo(self) -> None:
        self.image_index += 1
        p = self.position()
        q = euler_to_q(0.0, math.radians(self.g_pitch), math.radians(self.yaw + self.g_yaw))
        msg = self._camera.mav.camera_image_captured_encode(
            self._boot_ms(), int(time.time() * 1e6), 0, int(p.latitude_deg * 1e7), int(p.longitude_deg * 1e7),
            int(p.absolute_altitude_m * 1000), int(self.u * 1000), q, self.image_index - 1,
            0 if self.faults.photos_fail else 1,
            b"" if self.faults.photos_fail else f"sim://photo/{self.image_index:05d}.jpg".encode())
        self.photos.append(msg)
        self._send(self._camera, msg)

    def _camera_step(self) -> None:
        """While recording, CAMERA_CAPTURE_STATUS at the rate the start asked for (MAVLink camera protocol)."""
        if self.recording_since is not None and self.capture_status_hz > 0 \
                and self._due("capture_status", 1.0 / self.capture_status_hz):
            self._camera_message(mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS)

    def _camera_message(self, msg_id: int) -> int:
        cam, ms = self._camera, self._boot_ms()
        if msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            flags = (mavlink.CAMERA_CAP_FLAGS_CAPTURE_VIDEO | mavlink.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
                     | mavlink.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM)
            self._send(cam, cam.mav.camera_information_encode(
                ms, list(b"AeroTag".ljust(32, b"\0")), list(b"SimCam".ljust(32, b"\0")), 1, *self.camera_sensor,
                0, flags, 0, b"", GIMBAL_COMP))
            self._camera_message(mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION)  # MAVSDK does not ask for it
        elif msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_SETTINGS:
            self._send(cam, cam.mav.camera_settings_encode(ms, mavlink.CAMERA_MODE_IMAGE, self.zoom_level,
                                                           float("nan")))
        elif msg_id == mavlink.MAVLINK_MSG_ID_STORAGE_INFORMATION:
            self._send(cam, cam.mav.storage_information_encode(
                ms, 1, 1, mavlink.STORAGE_STATUS_READY, 64000.0, 1000.0 + self.image_index * 4, 63000.0, 90.0, 40.0))
        elif msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS:
            rec = self.recording_since is not None
            self._send(cam, cam.mav.camera_capture_status_encode(
                ms, 0, 1 if rec else 0, 0.0, int((time.monotonic() - self.recording_since) * 1000) if rec else 0,
                63000.0, self.image_index))
        elif msg_id == mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION:
            self._send(cam, cam.mav.video_stream_information_encode(
                1, 1, mavlink.VIDEO_STREAM_TYPE_RTPUDP, mavlink.VIDEO_STREAM_STATUS_FLAGS_RUNNING, 15.0, 1280, 720,
                4000, 0, 70, b"sim", self.video_uri.encode()[:160]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS:
            self._send(cam, cam.mav.video_stream_status_encode(
                1, mavlink.VIDEO_STREAM_STATUS_FLAGS_RUNNING, 15.0, 1280, 720, 4000, 0, 70))
        else:
            return mavlink.MAV_RESULT_UNSUPPORTED
        return mavlink.MAV_RESULT_ACCEPTED

    def _cam_request_message(self, c: Command) -> int:
        if param_int(c.p[0]) == mavlink.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED:  # param 2: the image index
            index = param_int(c.p[1])
            if not 0 <= index < len(self.photos):
                return mavlink.MAV_RESULT_DENIED
            self._send(self._camera, self.photos[index])
            return mavlink.MAV_RESULT_ACCEPTED
        return self._camera_message(param_int(c.p[0]))

    def _cam_request_information(self, c: Command) -> int:
        return self._camera_message(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION)

    def _cam_photo(self, c: Command) -> int:
        self._take_photo()
        return mavlink.MAV_RESULT_ACCEPTED

    def _cam_video_start(self, c: Command) -> int:
        self.recording_since = time.monotonic()
        hz = c.p[1]  # param 2: CAMERA_CAPTURE_STATUS frequency while recording
        self.capture_status_hz = min(float(hz), 10.0) if hz == hz and hz > 0 else 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    def _cam_video_stop(self, c: Command) -> int:
        self.recording_since = None
        self.capture_status_hz = 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    def _cam_accept(self, c: Command) -> int:
        return mavlink.MAV_RESULT_ACCEPTED

    CAMERA_COMMANDS = {
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cam_request_message,
        mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION: _cam_request_information,
        mavlink.MAV_CMD_IMAGE_START_CAPTURE: _cam_photo,
        mavlink.MAV_CMD_VIDEO_START_CAPTURE: _cam_video_start,
        mavlink.MAV_CMD_VIDEO_STOP_CAPTURE: _cam_video_stop,
        mavlink.MAV_CMD_SET_CAMERA_MODE: _cam_accept,
        mavlink.MAV_CMD_VIDEO_START_STREAMING: _cam_accept,
        mavlink.MAV_CMD_VIDEO_STOP_STREAMING: _cam_accept,
    }
