"""The one place that builds a Zenoh configuration for AeroTag.

Zenoh's defaults leak off the machine: a peer listens on every interface and announces itself by UDP
multicast. AeroTag never relies on discovery: every session names its endpoints explicitly, multicast
scouting and gossip are off, and with no endpoint given a session listens on loopback only. TLS is a
matter of endpoints (`tls/host:port`) plus the certificate paths in `tls`.

`settings` is the station's `[zenoh]` table: `mode` (peer, client, router), `listen` and `connect`
(lists of endpoints such as `tcp/127.0.0.1:7447`), `tls` (a table, keys below).
`secure_config` is the mutual-TLS, access-controlled configuration (certificates and ACL blocks from
drivers/zenoh_acl.py).
"""
from __future__ import annotations

import json
import socket
from collections.abc import Iterable, Mapping
from typing import Any

from drivers.zenoh_acl import Identity, acl_config, tls_settings

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")
TLS_KEYS = (
    "root_ca_certificate",     # CA that signed the other side's certificate (path)
    "listen_certificate",      # this side's certificate when it listens (path)
    "listen_private_key",      # its key (path)
    "connect_certificate",     # this side's certificate when it connects (mTLS, path)
    "connect_private_key",     # its key (path)
    "enable_mtls",             # bool: both sides authenticate
    "verify_name_on_connect",  # bool: check the server certificate's name (default true)
)
_PROTOCOLS = ("tcp", "tls", "udp", "quic", "unixsock-stream")


class ZenohConfigError(ValueError):
    """A Zenoh setting that cannot work; the message says which and why."""


def undeclare_all(handles: Iterable[Any]) -> None:
    """Undeclare Zenoh handles (publishers, subscribers, queryables, liveliness tokens). None is
    skipped, and an error (the session may already be closed) is ignored, so that one failing
    handle does not leave the others declared."""
    for h in handles:
        if h is None:
            continue
        try:
            h.undeclare()
        except Exception:
            pass


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A `tcp/host:port` on a port the OS just handed out (for tests and benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def _check_endpoints(name: str, endpoints: Iterable[str]) -> list[str]:
    if isinstance(endpoints, str):
        endpoints = [endpoints]
    out = []
    for ep in endpoints:
        proto, sep, rest = str(ep).partition("/")
        if not sep or proto not in _PROTOCOLS or not rest:
            raise ZenohConfigError(
                f"zenoh {name} endpoint '{ep}' is not PROTOCOL/ADDRESS (e.g. {DEFAULT_ENDPOINT}); "
                f"protocols: {', '.join(_PROTOCOLS)}")
        out.append(str(ep))
    return out


def make_config(*, mode: str = "peer", listen: Iterable[str] = (), connect: Iterable[str] = (),
                tls: Mapping[str, Any] | None = None, lease_s: float | None = None) -> Any:
    """A `zenoh.Config` with explicit endpoints and no discovery.

    A session given neither `listen` nor `connect` listens on `tcp/127.0.0.1:0` (loopback, a port the
    OS picks), never on all interfaces. `lease_s` shortens how long a hung peer is still believed
    alive (a killed one is noticed at once from its closed socket).
    """
    import zenoh

    if mode not in MODES:
        raise ZenohConfigError(f"zenoh mode '{mode}' is not one of {', '.join(MODES)}")
    listen = _check_endpoints("listen", listen)
    connect = _check_endpoints("connect", connect)
    if not listen and not connect:
        listen = ["tcp/127.0.0.1:0"]
    if mode == "client" and not connect:
        raise ZenohConfigError("zenoh mode 'client' needs at least one connect endpoint")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    if lease_s is not None:
        cfg.insert_json5("transport/link/tx/lease", json.dumps(int(lease_s * 1000)))
        cfg.insert_json5("transport/link/tx/keep_alive", "4")
    for key, value in (tls or {}).items():
        if key not in TLS_KEYS:
            raise ZenohConfigError(f"zenoh tls setting '{key}' is unknown (known: {', '.join(TLS_KEYS)})")
        cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    uses_tls = any(ep.startswith("tls/") for ep in listen + connect)
    if uses_tls and any(ep.startswith("tls/") for ep in listen) and not (
            tls and "listen_certificate" in tls and "listen_private_key" in tls):
        raise ZenohConfigError("a tls/ listen endpoint needs zenoh.tls.listen_certificate and listen_private_key")
    return cfg


def config_from_settings(settings: Mapping[str, Any], *, listen: Iterable[str] | None = None,
                         connect: Iterable[str] | None = None) -> Any:
    """`make_config` from a station `[zenoh]` table; `listen`/`connect` given here override it.

    `acl` (a table `{watches = [...], stations = [...]}`) makes this session enforce Zenoh access
    control by certificate name for the sessions that connect to it (drivers/zenoh_acl.py)."""
    cfg = _config_from_settings(settings, listen=listen, connect=connect)
    acl = settings.get("acl") or {}
    if acl:
        unknown = set(acl) - {"watches", "stations"}
        if unknown:
            raise ZenohConfigError(f"zenoh acl setting(s) {sorted(unknown)} unknown (known: watches, stations)")
        try:
            block = acl_config(watches=list(acl.get("watches", ())), stations=list(acl.get("stations", ())))
        except ValueError as e:
            raise ZenohConfigError(f"zenoh acl: {e}") from None
        cfg.insert_json5("access_control", json.dumps(block))
    return cfg


def _config_from_settings(settings: Mapping[str, Any], *, listen: Iterable[str] | None = None,
                          connect: Iterable[str] | None = None) -> Any:
    return make_config(
        mode=str(settings.get("mode", "peer")),
        listen=list(settings.get("listen", ()) if listen is None else listen),
        connect=list(settings.get("connect", ()) if connect is None else connect),
        tls=settings.get("tls") or None,
        lease_s=settings.get("lease_s"),
    )


def open_session(config: Any = None, **kwargs: Any) -> Any:
    """Open a session from a `zenoh.Config` (or build one from `make_config` keyword arguments).

    Opening fails fast with a ZenohConfigError naming the endpoint when a listen port is taken.
    """
    import zenoh

    cfg = config if config is not None else make_config(**kwargs)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        raise ZenohConfigError(f"cannot open zenoh session: {e}") from None


def endpoint_from_cli(value: str | None) -> list[str]:
    """`--zenoh tcp/127.0.0.1:7447` (comma-separated for several) as a list."""
    if not value:
        return []
    return _check_endpoints("--zenoh", [v.strip() for v in value.split(",") if v.strip()])


def secure_config(me: Identity, *, mode: str = "client", listen: Iterable[str] = (),
                  connect: Iterable[str] = (), acl: dict[str, Any] | None = None,
                  lease_s: float | None = None) -> Any:
    """A `zenoh.Config` for `me` over mutual TLS (tls/ endpoints only), with `acl` enforced if given."""
    listen, connect = list(listen), list(connect)
    plain = [ep for ep in listen + connect if not str(ep).startswith("tls/")]
    if plain:
        raise ZenohConfigError(f"a secured session takes tls/ endpoints only, got {plain}")
    tls = tls_settings(me)
    if not listen:  # a client's TLS table must not name a listen certificate it will not use
        tls = {k: v for k, v in tls.items() if not k.startswith("listen_")}
    cfg = make_config(mode=mode, listen=listen, connect=connect, tls=tls, lease_s=lease_s)
    if not listen:
        cfg.insert_json5("listen/endpoints", "[]")
    if acl is not None:
        cfg.insert_json5("access_control", json.dumps(acl))
    return cfg
