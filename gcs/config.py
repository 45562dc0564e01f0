"""Station configuration: built-in defaults < a TOML file < `--set section.key=value` overrides.

Every section is a msgspec Struct, so a value of the wrong type or out of range is refused where it
is given (the file or the `--set`), with the key, the value and what is allowed, before anything
starts. `load_config` hands back plain dicts (what the stages read); `typed_config` the Structs.
"""
from __future__ import annotations

import copy
import json
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import msgspec
from msgspec import Meta, Struct

LOG_LEVELS = ("debug", "info", "warning", "error", "critical")

Port = Annotated[int, Meta(ge=0, le=65535)]
Seconds = Annotated[float, Meta(ge=0)]
PositiveSeconds = Annotated[float, Meta(gt=0)]
Hz = Annotated[float, Meta(gt=0)]
Quality = Annotated[int, Meta(ge=1, le=100)]
Pixels = Annotated[int, Meta(ge=0)]
Threads = Annotated[int, Meta(ge=0, le=256)]


class _Section(Struct, forbid_unknown_fields=True, kw_only=True):
    pass


class StationSection(_Section):
    id: str = "gcs1"
    log_level: Literal["debug", "info", "warning", "error", "critical"] = "info"
    log_json: bool = False
    shutdown_grace_s: Seconds = 20.0


class VehicleSection(_Section):
    plugin: str = "mavlink"
    connect: str = "udpin://127.0.0.1:14540"
    timeout_s: PositiveSeconds = 10.0
    link_loss_s: PositiveSeconds = 3.0
    command_timeout_s: PositiveSeconds = 3.0
    signing_key: str = ""  # MAVLink 2 signing: 64 hex digits or a passphrase (docs/security.md)


class ZenohSection(_Section):
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = []
    listen: list[str] = []
    tls: dict[str, Union[str, bool]] = {}  # keys checked by drivers/zenoh_session.py (TLS_KEYS)
    drone_id: str = "drone1"
    fetch_profiles: bool = True
    # {watches = [...], stations = [...]}: access control by certificate name (docs/security.md);
    # a table rather than a Struct because an empty one means "no access control"
    acl: dict[Literal["watches", "stations"], list[str]] = {}


class VideoSection(_Section):
    source: str = ""
    width_px: Annotated[int, Meta(ge=1)] = 1280
    height_px: Annotated[int, Meta(ge=1)] = 720
    hfov_deg: Annotated[float, Meta(gt=0, lt=180)] = 70.0
    fps: Hz = 15.0
    # shutter to decoded picture (camera, encoder, link, decoder); the frame's pose is the
    # telemetry's at arrival - latency_s (docs/vehicle.md, "The camera's pose")
    latency_s: Seconds = 0.12


class GroundSection(_Section):
    # where tracks' ground positions come from: "telemetry" (the camera pose), "aruco" (ground
    # markers of known position, `markers` = a JSON file {"size_m": 0.5, "markers": {"3": [east_m,
    # north_m], ...}}), "none"
    source: str = "telemetry"  # checked where it is used (gcs/stages/geometry.py, GroundPositions)
    markers: str = ""
    dictionary: str = "DICT_4X4_50"


class CameraSection(_Section):
    # the camera's geometry (docs/vehicle.md): mount "gimbal" (GIMBAL_DEVICE_ATTITUDE_STATUS) or
    # "fixed" (on the body at mount_pitch_deg/mount_yaw_deg); mount_up_m: camera above the
    # autopilot's position; calibration: an OpenCV YAML/JSON camera matrix (else
    # CAMERA_INFORMATION); max_gap_s/max_hold_s: how far telemetry is interpolated across a gap /
    # held past its newest sample before there is no pose; zoom_ratio: the lens' optical zoom (e.g.
    # 30 for 30x), so CAMERA_SETTINGS' zoom level scales the focal length (1: the level is ignored)
    mount: Literal["gimbal", "fixed"] = "gimbal"
    mount_pitch_deg: Annotated[float, Meta(ge=-180, le=180)] = -90.0
    mount_yaw_deg: Annotated[float, Meta(ge=-360, le=360)] = 0.0
    mount_up_m: float = 0.2
    calibration: str = ""
    max_gap_s: Seconds = 1.0
    max_hold_s: Seconds = 0.25
    zoom_ratio: Annotated[float, Meta(ge=1, le=200)] = 1.0


class WebSection(_Section):
    host: str = "127.0.0.1"
    port: Port = 8080
    token: str = ""
    supervisor_token: str = ""
    tls_cert: str = ""
    tls_key: str = ""
    supervisor_port: Annotated[int, Meta(ge=-1, le=65535)] = -1  # -1: no supervisor view
    gamepad_port: Annotated[int, Meta(ge=0, le=65535)] = 0  # the pilot pages' stick link; 0: any free port
    rate_hz: Hz = 20.0
    jpeg_quality: Quality = 75
    video_width_px: Annotated[int, Meta(ge=16)] = 800
    scene_hz: Hz = 1.0
    video_link: bool = True  # the video drawn by a worker off the page's main thread (ui/video_link.py)
    video_port: Annotated[int, Meta(ge=0, le=65535)] = 0  # the pilot view's video link; 0: any free port
    supervisor_video_port: Annotated[int, Meta(ge=0, le=65535)] = 0  # the supervisor view's
    plans_dir: str = "missions/plans"  # the pilot page's Mission tab saves and opens .plan files here


class MapSection(_Section):
    # offline map rasters (docs/webview.md "Map"): .mbtiles files, {z}/{x}/{y} folders, orthophotos
    sources: list[str] = []
    half_extent_m: Annotated[float, Meta(gt=0)] = 150.0
    size_px: Annotated[int, Meta(ge=16, le=16384)] = 1024


class AlertsSection(_Section):
    unknown_person_s: Seconds = 10.0
    watch_offline: bool = True
    fall: bool = True
    dedupe_s: Seconds = 5.0
    no_go_zones: list[list[tuple[float, float]]] = []  # polygons of (east, north) local metres


class FusionSection(_Section):
    method: str = "aerotag"  # checked against fusion.methods' registry when the stage starts
    posture_period_s: PositiveSeconds = 0.5
    tag_ttl_s: PositiveSeconds = 5.0


class TrackerSection(_Section):
    name: str = "sort"


class PostureSection(_Section):
    # posture models (docs/posture.md): "" = the committed ONNX files; threads 0 = onnxruntime's choice
    video_model: str = ""
    watch_model: str = ""
    min_confidence: Annotated[float, Meta(ge=0, le=1)] = 0.6
    max_camera_rate_deg_s: Annotated[float, Meta(gt=0)] = 30.0
    threads: Threads = 0


class PerceptionSection(_Section):
    # video perception (docs/perception.md): MoveNet variant or "none", worker threads, track id
    # prefix, tracker parameter overrides, fusion.detect.DetectorConfig fields (checked by name
    # when perception starts, gcs/perception.py)
    pose: Literal["lightning", "thunder", "none", ""] = "lightning"
    threads: Annotated[int, Meta(ge=1, le=256)] = 2
    id_prefix: str = ""
    tracker_params: dict[str, Any] = {}
    detector: dict[str, Any] = {}
    # N > 0: the "tracks" published N processed frames late, fuller (fusion/fixed_lag.py); keep
    # N / the frame rate <= 0.5 s (3 at 7 fps); 0: the causal output
    fixed_lag_frames: Annotated[int, Meta(ge=0, le=64)] = 0


class RecordSection(_Section):
    dir: str = ""
    retention_days: Annotated[float, Meta(ge=0)] = 0  # 0: keep every mission
    jpeg_quality: Quality = 85
    video_width_px: Pixels = 0  # 0: as captured
    raw_video: bool = True  # the drone's H.264 as it came, video_raw.mp4 (no re-encoding)


class Config(_Section):
    station: StationSection = msgspec.field(default_factory=StationSection)
    vehicle: VehicleSection = msgspec.field(default_factory=VehicleSection)
    zenoh: ZenohSection = msgspec.field(default_factory=ZenohSection)
    video: VideoSection = msgspec.field(default_factory=VideoSection)
    ground: GroundSection = msgspec.field(default_factory=GroundSection)
    camera: CameraSection = msgspec.field(default_factory=CameraSection)
    web: WebSection = msgspec.field(default_factory=WebSection)
    map: MapSection = msgspec.field(default_factory=MapSection)
    alerts: AlertsSection = msgspec.field(default_factory=AlertsSection)
    fusion: FusionSection = msgspec.field(default_factory=FusionSection)
    tracker: TrackerSection = msgspec.field(default_factory=TrackerSection)
    posture: PostureSection = msgspec.field(default_factory=PostureSection)
    perception: PerceptionSection = msgspec.field(default_factory=PerceptionSection)
    record: RecordSection = msgspec.field(default_factory=RecordSection)


def _as_dict(cfg: Config) -> dict[str, Any]:
    return msgspec.to_builtins(cfg)


DEFAULTS: dict[str, Any] = _as_dict(Config())


class ConfigError(ValueError):
    pass


def _merge(base: dict, over: dict, where: str, prefix: str = "") -> dict:
    for k, v in over.items():
        key = f"{prefix}{k}"
        if k not in base:
            raise ConfigError(f"{where}: unknown setting '{key}' (known: {', '.join(prefix + b for b in sorted(base))})")
        if isinstance(base[k], dict) and base[k] and not isinstance(v, dict):
            raise ConfigError(f"{where}: '{key}' must be a table, got {v!r}")
        if isinstance(base[k], dict) and isinstance(v, dict) and base[k]:
            _merge(base[k], v, where, f"{key}.")
        else:
            base[k] = v
    return base


def _describe(tp: Any) -> str:
    """What a field of type `tp` accepts, in words a user reads."""
    meta = []
    if get_origin(tp) is Annotated:
        tp, *extras = get_args(tp)
        for m in extras:
            if isinstance(m, Meta):
                for name, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                    if getattr(m, name) is not None:
                        meta.append(f"{sym} {getattr(m, name)}")
    origin = get_origin(tp)
    if origin is Literal:
        words = "one of " + ", ".join(repr(a) for a in get_args(tp))
    elif tp is bool:
        words = "true or false"
    elif tp is int:
        words = "an integer"
    elif tp is float:
        words = "a number"
    elif tp is str:
        words = "a string"
    elif origin is list:
        words = f"a list (each {_describe(get_args(tp)[0])})"
    elif origin is tuple:
        words = f"a list of {len(get_args(tp))} (each {_describe(get_args(tp)[0])})"
    elif origin is dict:
        key_t, value_t = get_args(tp)
        words = "a table" if value_t is Any else f"a table (keys {_describe(key_t)}, values {_describe(value_t)})"
    elif origin is Union:
        words = " or ".join(_describe(a) for a in get_args(tp))
    else:
        words = getattr(tp, "__name__", str(tp))
    return words + (f" {' and '.join(meta)}" if meta else "")


def _field_type(path: list[str]) -> Any:
    tp: Any = Config
    for name in path:
        hints = {f.name: f.type for f in msgspec.structs.fields(tp)} if isinstance(tp, type) and issubclass(tp, Struct) else {}
        if name not in hints:
            return tp
        tp = hints[name]
    return tp


def _lookup(tree: Any, path: list[str]) -> Any:
    for name in path:
        if isinstance(tree, dict) and name in tree:
            tree = tree[name]
        elif isinstance(tree, list) and name.isdigit() and int(name) < len(tree):
            tree = tree[int(name)]
        else:
            return None
    return tree


def _validate(cfg: dict[str, Any], where: str) -> Config:
    try:
        return msgspec.convert(cfg, Config, strict=True)
    except msgspec.ValidationError as e:
        text = str(e)
        # msgspec ends its message with "- at `$.web.port`" (list items as [0], table keys as
        # "`key` in `$.zenoh.acl`")
        found = re.findall(r"`\$\.([^`]*)`", text)
        path = [p for p in (found[-1] if found else "").replace("[", ".").replace("]", "").split(".") if p]
        field = path[:2]
        value = _lookup(cfg, path)
        allowed = _describe(_field_type(field)) if len(field) == 2 else "see gcs/config.py"
        if where.startswith("--set") and _field_type(field) is str and not isinstance(value, str):
            allowed += f" (in --set, quote it as JSON: {'.'.join(field)}='\"{value}\"')"
        reason = text.rpartition(" - at ")[0] or text
        raise ConfigError(f"{where}: {'.'.join(path) or 'configuration'} = {value!r} is not allowed "
                          f"({reason}); allowed: {allowed}") from None


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def typed_config(cfg: dict[str, Any]) -> Config:
    """The Structs of an already loaded (or edited) configuration; ConfigError when it no longer fits."""
    return _validate(cfg, "configuration")


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> dict[str, Any]:
    cfg = copy.deepcopy(DEFAULTS)
    if path:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {p}") from None
        except IsADirectoryError:
            raise ConfigError(f"config file is a folder: {p}") from None
        except UnicodeDecodeError as e:
            raise ConfigError(f"{p}: not UTF-8 text ({e.reason} at byte {e.start})") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: {e}") from None
        _merge(cfg, data, str(p))
        _validate(cfg, str(p))
    for item in overrides or []:
        key, sep, value = item.partition("=")
        if not sep or "." not in key or not all(key.split(".")):
            raise ConfigError(f"--set expects section.key=value, got '{item}'")
        *sections, leaf = key.split(".")
        tree: dict[str, Any] = {}
        node = tree
        for s in sections:
            node = node.setdefault(s, {})
        node[leaf] = _parse_value(value)
        _merge(cfg, tree, f"--set {item}")
        _validate(cfg, f"--set {item}")
    return _as_dict(_validate(cfg, "configuration"))
