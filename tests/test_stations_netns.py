"""Two stations and a watch publisher in separate network namespaces joined by a veth pair, talking Zenoh
over explicit tcp endpoints on that link (not loopback): the watches (namespace B) stream to station A
across the link, A tags its people with them, and A's tags and people reach station B's floor. Cutting
the link (`ip link set … down`) is reported on both sides (B's floor loses A, A's watches go offline);
healing it recovers both.

Needs root and `ip netns` (skips with the reason otherwise, e.g. in a CI container without
CAP_SYS_ADMIN). Every namespace and veth the test makes is deleted at the end, pass or fail; the
namespaces are named after the test's process id, and ones left by a process that died (SIGKILL) are
removed at the next run.

This file is also the children's program: `python tests/test_stations_netns.py station-a|station-b …`.
"""
from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "atns"  # atns<pid>a / atns<pid>b; veths atv<pid>a / atv<pid>b (15 characters at most)
ADDR_A, ADDR_B = "10.231.7.1", "10.231.7.2"
PORT = 7447  # inside the test's own namespaces: no other process can hold it
LEASE_S = 2.0  # how long a silent peer is believed (a cut link shows within about this)
WATCHES = ("b0000", "b0001", "b0002")  # the ingest publisher's ids


# ------------------------------------------------------------------ namespaces

def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip() or r.returncode}")
    return r


def _namespaces() -> set[str]:
    r = _ip("netns", "list", check=False)
    return {line.split()[0] for line in r.stdout.splitlines() if line.strip()}


def _remove_orphans() -> None:
    """Namespaces of an earlier run whose process is gone (killed before its clean-up ran)."""
    for ns in _namespaces():
        if ns.startswith(PREFIX) and ns[len(PREFIX):-1].isdigit():
            try:
                os.kill(int(ns[len(PREFIX):-1]), 0)
            except ProcessLookupError:
                _ip("netns", "del", ns, check=False)


class NetnsPair:
    """Two namespaces joined by a veth pair, A = ADDR_A, B = ADDR_B (a /24), loopback up in both."""

    def __init__(self) -> None:
        pid = os.getpid()
        self.a, self.b = f"{PREFIX}{pid}a", f"{PREFIX}{pid}b"
        self.va, self.vb = f"atv{pid}a", f"atv{pid}b"

    def create(self) -> None:
        _ip("netns", "add", self.a)
        _ip("netns", "add", self.b)
        _ip("link", "add", self.va, "type", "veth", "peer", "name", self.vb)
        _ip("link", "set", self.va, "netns", self.a)
        _ip("link", "set", self.vb, "netns", self.b)
        for ns, dev, addr in ((self.a, self.va, ADDR_A), (self.b, self.vb, ADDR_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def link(self, up: bool) -> None:
        _ip("-n", self.a, "link", "set", self.va, "up" if up else "down")

    def destroy(self) -> None:
        """Deleting a namespace deletes the veth end inside it (and so its peer); a veth that never
        made it into a namespace is deleted from here."""
        for ns in (self.a, self.b):
            _ip("netns", "del", ns, check=False)
        for dev in (self.va, self.vb):
            if _ip("link", "show", dev, check=False).returncode == 0:
                _ip("link", "del", dev, check=False)

    def leftovers(self) -> list[str]:
        left = [ns for ns in (self.a, self.b) if ns in _namespaces()]
        left += [dev for dev in (self.va, self.vb) if _ip("link", "show", dev, check=False).returncode == 0]
        return left


@pytest.fixture
def netns():
    if not sys.platform.startswith("linux"):
        pytest.skip("network namespaces are Linux only")
    if shutil.which("ip") is None:
        pytest.skip("the `ip` tool (iproute2) is not installed")
    if os.geteuid() != 0:
        pytest.skip("creating network namespaces needs root")
    _remove_orphans()
    pair = NetnsPair()
    try:
        pair.create()
    except (RuntimeError, subprocess.SubprocessError) as e:
        pair.destroy()
        pytest.skip(f"cannot create network namespaces here: {e}")
    try:
        yield pair
    finally:
        pair.destroy()
        assert pair.leftovers() == [], f"namespaces or veths left behind: {pair.leftovers()}"


# ------------------------------------------------------------------ children, each in its namespace

class Child:
    """A process in a namespace printing one JSON line per state change; `.last` is the newest."""

    def __init__(self, ns: str, args: list[str]) -> None:
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                                     env={**os.environ, "PYTHONPATH": str(ROOT)})
        self.lines: list[str] = []
        self.last: dict = {}
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if line.startswith("{"):
                try:
                    self.last = json.loads(line)
                except json.JSONDecodeError:
                    pass

    def send(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def stop(self) -> str:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # the children stop on end of input
                self.proc.wait(timeout=10)
            except (subprocess.TimeoutExpired, OSError):
                self.proc.kill()
                self.proc.wait(timeout=10)
        return (self.proc.stderr.read() or "")[-2000:]


def _wait(pred, what: str, children: list[Child], timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        dead = [c for c in children if c.proc.poll() is not None]
        if dead or time.monotonic() > end:
            raise AssertionError(f"{'a child exited' if dead else 'timed out'} waiting for {what}; "
                                 f"last states: {[c.last for c in children]}")
        time.sleep(0.1)


def _tagged_on_floor(b: Child) -> set[str]:
    return {w for key, w in b.last.get("people", []) if key.startswith("watch:")}


@pytest.mark.slow
def test_two_stations_in_namespaces_over_a_veth_link_cut_and_healed(netns):
    endpoint = f"tcp/{ADDR_A}:{PORT}"
    here = str(Path(__file__).resolve())
    a = Child(netns.a, [here, "station-a", endpoint])
    b = watches = None
    children = [a]
    try:
        _wait(lambda: a.last.get("listening"), "station A listening", children, 60)
        b = Child(netns.b, [here, "station-b", endpoint])
        watches = Child(netns.b, ["-m", "gcs.lab.benchmarks.zenoh_ingest", "--role-publisher", endpoint,
                                  str(len(WATCHES)), "50", "10", "600"])
        children += [b, watches]
        _wait(lambda: "READY" in watches.lines, "the watches' publisher", children, 60)
        watches.send("go")

        # Across the link: the watches reach A, A's tags and people reach B.
        _wait(lambda: a.last.get("online") == list(WATCHES), "A sees the watches in namespace B", children, 60)
        _wait(lambda: "gcsA" in b.last.get("stations", []) and _tagged_on_floor(b) == set(WATCHES),
              "B's floor shows A's people tagged with the watches", children, 60)
        _wait(lambda: b.last.get("tags_msgs", 0) > 3, "A's tags on B", children, 30)
        assert b.last["tags_watches"] == sorted(WATCHES)
        assert a.last["imu_batches"] > 0

        # Cut the link: B's floor loses A, A's watches go offline — both reported.
        netns.link(up=False)
        _wait(lambda: "gcsA" not in b.last.get("stations", []), "B reports A gone", children, 20)
        _wait(lambda: a.last.get("online") == [] and a.last.get("offline") == sorted(WATCHES),
              "A reports the watches offline", children, 20)
        assert "gcsB" in b.last["stations"]  # B itself goes on
        tags_at_cut = b.last["tags_msgs"]

        # Heal it: both recover without a restart.
        netns.link(up=True)
        _wait(lambda: a.last.get("online") == list(WATCHES), "A sees the watches again", children, 60)
        _wait(lambda: "gcsA" in b.last.get("stations", []) and _tagged_on_floor(b) == set(WATCHES),
              "B's floor shows A's tagged people again", children, 60)
        _wait(lambda: b.last.get("tags_msgs", 0) > tags_at_cut + 3, "A's tags on B again", children, 30)
    finally:
        errs = [c.stop() for c in children]
    for c, err in zip(children, errs):
        assert "Traceback" not in err, err


def test_cleanup_removes_everything_even_when_the_test_fails(netns):
    """The fixture's clean-up, checked on a pair whose test body fails half-way (a veth not yet moved)."""
    pair = NetnsPair()
    pair.a, pair.b, pair.va, pair.vb = pair.a + "x", pair.b + "x", pair.va + "x", pair.vb + "x"
    try:
        _ip("link", "add", pair.va, "type", "veth", "peer", "name", pair.vb)
        _ip("netns", "add", pair.a)
        with pytest.raises(RuntimeError, match="ip"):
            _ip("link", "set", pair.va, "netns", "no-such-namespace-here")
        assert pair.leftovers()
    finally:
        pair.destroy()
    assert pair.leftovers() == []


# ------------------------------------------------------------------ the children's program

def _stop_on_eof(station) -> None:
    def wait():
        sys.stdin.read()
        station.stop()
    threading.Thread(target=wait, daemon=True).start()


def _station_a(endpoint: str) -> None:
    """Station A: watches stage + station link on a session listening on the veth; tags one person per
    online watch (what fusion would do), prints its watches' state."""
    from dataclasses import replace

    from drivers.zenoh_session import make_config, open_session
    from fusion.types import GeoPoint, Tag, TrackSnapshot
    from gcs.stages.station_link import station_link_stage
    from gcs.stages.watches import watches_stage
    from gcs.station import Station

    session = open_session(make_config(listen=[endpoint], lease_s=LEASE_S))
    st = Station({"station": {"id": "gcsA"}, "zenoh": {"fetch_profiles": False}, "stations": {"people_hz": 5}})
    st.ctx.zenoh = session
    st.state.vehicle = replace(st.state.vehicle, home=GeoPoint(47.3977, 8.5456, 488.0))
    imu = {"n": 0}

    async def tagger(station) -> None:
        sub = station.bus.subscribe("imu")
        print(json.dumps({"listening": True}), flush=True)
        while not station.stopping:
            await asyncio.sleep(0.2)
            imu["n"] += len(sub.drain())
            ws = station.state.watches
            online = sorted(w for w, s in ws.items() if s.online)
            now = station.clock.now()
            station.state.tracks = [TrackSnapshot(f"v{i}", (0, 0, 1, 1), 0.9, 5, 5, 0, None, (2.0 * i, 1.0))
                                    for i in range(len(online))]
            tags = [Tag(now, f"v{i}", w, 0.9, "tagged") for i, w in enumerate(online)]
            station.state.tags = {t.track_id: t for t in tags}
            if tags:
                station.bus.publish("tags", tags)
            print(json.dumps({"online": online, "offline": sorted(w for w, s in ws.items() if not s.online),
                              "imu_batches": imu["n"]}), flush=True)

    st.add_stage("watches", watches_stage)
    st.add_stage("station_link", station_link_stage)
    st.add_stage("tagger", tagger)
    _stop_on_eof(st)
    asyncio.run(st.run())
    session.close()


def _station_b(endpoint: str) -> None:
    """Station B: its own station link (one untagged person) and a supervisor Floor on the same session,
    connected to A across the veth; prints what the floor shows and the tags heard from A."""
    from dataclasses import replace

    from drivers import watch_protocol
    from drivers.zenoh_session import make_config, open_session
    from fusion.types import GeoPoint, Tag, TrackSnapshot
    from drivers.station_link import Floor
    from gcs.stages.station_link import station_link_stage
    from gcs.station import Station

    session = open_session(make_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"], lease_s=LEASE_S))
    st = Station({"station": {"id": "gcsB"}, "stations": {"people_hz": 5}})
    st.ctx.zenoh = session
    st.state.vehicle = replace(st.state.vehicle, home=GeoPoint(47.3978, 8.5458, 488.0))
    st.state.tracks = [TrackSnapshot("v1", (0, 0, 1, 1), 0.9, 5, 5, 0, None, (0.0, 3.0))]
    st.state.tags = {"v1": Tag(0.0, "v1", None, 0.0, "unknown")}
    st.add_stage("station_link", station_link_stage)
    floor = Floor(session, stale_s=LEASE_S, fetch_profiles=False).start()
    tags = {"n": 0, "watches": []}

    def on_tags(sample) -> None:
        tags["n"] += 1
        try:
            sid, _t, got = watch_protocol.decode_tags(sample.payload.to_bytes())
        except (watch_protocol.ProtocolError, ValueError):
            return
        if sid == "gcsA":
            tags["watches"] = sorted(t.watch_id for t in got if t.watch_id)

    sub = session.declare_subscriber("aerotag/station/gcsA/tags", on_tags)
    _stop_on_eof(st)
    t = threading.Thread(target=lambda: asyncio.run(st.run()), daemon=True)
    t.start()
    while not st.stopping:
        people = [(p.key, p.watch_id) for p in floor.people()]
        print(json.dumps({"stations": floor.stations(), "people": people, "tags_msgs": tags["n"],
                          "tags_watches": tags["watches"]}), flush=True)
        time.sleep(0.25)
    t.join(timeout=10)
    sub.undeclare()
    floor.close()
    session.close()


if __name__ == "__main__":
    role, endpoint = sys.argv[1], sys.argv[2]
    {"station-a": _station_a, "station-b": _station_b}[role](endpoint)
