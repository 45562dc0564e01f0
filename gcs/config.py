"""Station configuration: built-in defaults < a TOML file < `--set section.key=value` overrides."""
from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path
from typing import Any

DEFAULTS: dict[str, Any] = {
    "station": {"id": "gcs1", "log_level": "info", "log_json": False, "shutdown_grace_s": 20.0},
    "vehicle": {"plugin": "mavlink", "connect": "udpin://127.0.0.1:14540", "timeout_s": 10.0,
                "link_loss_s": 3.0, "command_timeout_s": 3.0,
                "signing_key": ""},  # MAVLink 2 signing: 64 hex digits or a passphrase (docs/security.md)
    "zenoh": {"mode": "peer", "connect": [], "listen": [], "tls": {}, "drone_id": "drone1",
              "fetch_profiles": True,
              "acl": {}},  # {watches = [...], stations = [...]}: access control by certificate name (docs/security.md)
    # latency_s: shutter to decoded picture (camera, encoder, link, decoder); the frame's pose is the
    # telemetry's at arrival - latency_s (docs/vehicle.md, "The camera's pose")
    "video": {"source": "", "width_px": 1280, "height_px": 720, "hfov_deg": 70.0, "fps": 15.0, "latency_s": 0.12},
    # the camera's geometry (docs/vehicle.md): mount "gimbal" (GIMBAL_DEVICE_ATTITUDE_STATUS) or "fixed" (on
    # the body at mount_pitch_deg/mount_yaw_deg); mount_up_m: camera above the autopilot's position;
    # calibration: an OpenCV YAML/JSON camera matrix (else CAMERA_INFORMATION); max_gap_s/max_hold_s: how
    # far telemetry is interpolated across a gap / held past its newest sample before there is no pose
    # where tracks' ground positions come from: "telemetry" (the camera pose), "aruco" (ground markers of
    # known position, `markers` = a JSON file {"size_m": 0.5, "markers": {"3": [east_m, north_m], ...}}), "none"
    "ground": {"source": "telemetry", "markers": "", "dictionary": "DICT_4X4_50"},
    "camera": {"mount": "gimbal", "mount_pitch_deg": -90.0, "mount_yaw_deg": 0.0, "mount_up_m": 0.2,
               "calibration": "", "max_gap_s": 1.0, "max_hold_s": 0.25},
    "web": {"host": "127.0.0.1", "port": 8080, "token": "", "supervisor_token": "", "tls_cert": "", "tls_key": "",
            "supervisor_port": -1, "rate_hz": 20.0,
            "jpeg_quality": 75, "video_width_px": 800, "scene_hz": 1.0},
    # offline map rasters (docs/webview.md "Map"): .mbtiles files, {z}/{x}/{y} folders, orthophotos
    "map": {"sources": [], "half_extent_m": 150.0, "size_px": 1024},
    "alerts": {"unknown_person_s": 10.0, "watch_offline": True, "fall": True, "dedupe_s": 5.0,
               "no_go_zones": []},
    "fusion": {"method": "aerotag", "posture_period_s": 0.5, "tag_ttl_s": 5.0},
    "tracker": {"name": "sort"},
    # posture models (docs/posture.md): "" = the committed ONNX files; threads 0 = onnxruntime's choice
    "posture": {"video_model": "", "watch_model": "", "min_confidence": 0.6, "max_camera_rate_deg_s": 30.0,
                "threads": 0},
    # video perception (docs/perception.md): MoveNet variant or "none", worker threads, track id
    # prefix, tracker parameter overrides, fusion.detect.DetectorConfig fields
    "perception": {"pose": "lightning", "threads": 2, "id_prefix": "", "tracker_params": {},
                   "detector": {}},
    "record": {"dir": "", "retention_days": 0, "jpeg_quality": 85, "video_width_px": 0,
               "raw_video": True},  # the drone's H.264 as it came, video_raw.mp4 (no re-encoding)
}


class ConfigError(ValueError):
    pass


def _merge(base: dict, over: dict, where: str) -> dict:
    for k, v in over.items():
        if k not in base:
            raise ConfigError(f"{where}: unknown setting '{k}' (known: {', '.join(sorted(base))})")
        if isinstance(base[k], dict) and base[k] and not isinstance(v, dict):
            raise ConfigError(f"{where}: '{k}' must be a table")
        if isinstance(base[k], dict) and isinstance(v, dict) and base[k]:
            _merge(base[k], v, f"{where}.{k}")
        else:
            base[k] = v
    return base


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> dict[str, Any]:
    cfg = copy.deepcopy(DEFAULTS)
    if path:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {p}") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: {e}") from None
        _merge(cfg, data, str(p))
    for item in overrides or []:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise ConfigError(f"--set expects section.key=value, got '{item}'")
        *sections, leaf = key.split(".")
        tree: dict[str, Any] = {}
        node = tree
        for s in sections:
            node = node.setdefault(s, {})
        node[leaf] = _parse_value(value)
        _merge(cfg, tree, "--set")
    return cfg
