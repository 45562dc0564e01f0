"""Zenoh with mutual TLS and access control: who may say what on the watch link.

The trust model (the one Zenoh itself offers, nothing home-made):
- One certificate authority (the exercise's) signs a certificate for every enrolled watch (common
  name = its watch ID, e.g. `w07`) and for every station (common name = station ID). TLS is mutual
  (`enable_mtls`): a device whose certificate the CA did not sign cannot even open a session.
- The Zenoh node that the others connect to (the station in router mode, or a router) enforces
  `access_control` with `default_permission: deny`. Its subjects are certificate common names:
  * a watch may only publish, declare tokens and answer queries under `aerotag/watch/<its ID>/**`;
    it is told about subscriptions and queries on its own keys only, and receives nothing else
    (no other watch's data, no profiles, no tags);
  * stations may do everything under `aerotag/**` — they alone may query `.../profile`.
  An enrolled CA-signed certificate whose name is not in the ACL gets nothing through.

`new_ca` / `issue` make certificates with the `openssl` command line (what an exercise's enrolment
desk would run; the tests use them on loopback). `tls_settings` is the `[zenoh] tls` table for one
identity; `acl_config` the `access_control` block. drivers.zenoh_session.secure_config builds a
ready `zenoh.Config` from them (this module does not know zenoh_session).
"""
from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.watch_protocol import check_watch_id

_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")

# What a watch may send (ingress at the node it connects to), always on its own keys only.
WATCH_SENDS = ("put", "delete", "declare_queryable", "reply", "liveliness_token")
# What may reach a watch: interest in its own keys (subscriptions, the profile query, token queries).
WATCH_RECEIVES = ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query")
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


class PkiError(RuntimeError):
    """A certificate could not be made (the message carries openssl's own words)."""


@dataclass(frozen=True, slots=True)
class Identity:
    """A certificate and its private key (PEM files), signed by `ca`."""
    name: str
    cert: Path
    key: Path
    ca: Path


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise PkiError("the openssl command is not installed (apt-get install openssl)")
    r = subprocess.run([exe, *args], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise PkiError(f"openssl {args[0]} failed: {r.stderr.strip()[-400:]}")


def _check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise PkiError(f"certificate name '{name}' must be 1-64 letters, digits, '_', '.' or '-'")
    return name


def new_ca(folder: str | Path, name: str = "AeroTag exercise CA", *, days: int = 30) -> Identity:
    """A self-signed CA (EC P-256) in `folder`: ca.pem and ca.key."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    cert, key = d / "ca.pem", d / "ca.key"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(key), "-out", str(cert), "-days", str(days), "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    key.chmod(0o600)
    return Identity(name, cert, key, cert)


def issue(ca: Identity, name: str, folder: str | Path | None = None, *, days: int = 30,
          hosts: Sequence[str] = ("localhost", "127.0.0.1")) -> Identity:
    """A certificate for `name` (its common name: a watch ID or station ID) signed by `ca`.

    `hosts` go into subjectAltName, so the same certificate serves when this identity listens."""
    _check_name(name)
    d = Path(folder) if folder else ca.cert.parent
    d.mkdir(parents=True, exist_ok=True)
    cert, key, csr, ext = d / f"{name}.pem", d / f"{name}.key", d / f"{name}.csr", d / f"{name}.ext"
    sans = ",".join((f"IP:{h}" if re.match(r"^[0-9.]+$|:", h) else f"DNS:{h}") for h in hosts)
    ext.write_text(f"basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                   f"extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName={sans}\n")
    try:
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca.cert), "-CAkey", str(ca.key),
                 "-CAcreateserial", "-out", str(cert), "-days", str(days), "-extfile", str(ext))
    finally:
        csr.unlink(missing_ok=True)
        ext.unlink(missing_ok=True)
    key.chmod(0o600)
    return Identity(name, cert, key, ca.cert)


def tls_settings(me: Identity) -> dict[str, Any]:
    """The `[zenoh] tls` table (drivers.zenoh_session.TLS_KEYS) for one identity, mutual TLS on."""
    return {
        "root_ca_certificate": str(me.ca),
        "listen_certificate": str(me.cert), "listen_private_key": str(me.key),
        "connect_certificate": str(me.cert), "connect_private_key": str(me.key),
        "enable_mtls": True,
    }


def acl_config(*, watches: Iterable[str], stations: Iterable[str]) -> dict[str, Any]:
    """The `access_control` block for the node that watches and stations connect to."""
    watches = [check_watch_id(w) for w in watches]
    stations = [_check_name(s) for s in stations]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    if stations:
        rules.append({"id": "stations", "permission": "allow", "flows": ["ingress", "egress"],
                      "messages": list(ALL_MESSAGES), "key_exprs": ["aerotag/**"]})
        subjects.append({"id": "stations", "cert_common_names": stations})
        policies.append({"rules": ["stations"], "subjects": ["stations"]})
    for w in watches:
        own = [f"aerotag/watch/{w}/**"]
        rules.append({"id": f"{w}-sends", "permission": "allow", "flows": ["ingress"],
                      "messages": list(WATCH_SENDS), "key_exprs": own})
        rules.append({"id": f"{w}-receives", "permission": "allow", "flows": ["egress"],
                      "messages": list(WATCH_RECEIVES), "key_exprs": own})
        subjects.append({"id": f"watch-{w}", "cert_common_names": [w]})
        policies.append({"rules": [f"{w}-sends", f"{w}-receives"], "subjects": [f"watch-{w}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
