"""MAVLink 2 signing on the drone link: the simulated vehicle with a key refuses unsigned, wrongly signed
and replayed commands; MAVSDK behind the station's signer flies it; a station with the wrong key never
sees an autopilot."""
from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from drivers.signing import MavlinkSigner, SigningError, parse_key, split_frames, sign_pymavlink
from drivers.sim.vehicle import SimVehicle
from tests._vehicle_harness import FAST, LoopThread, wait_until

KEY = "aerotag field exercise passphrase"
OTHER_KEY = "a different passphrase"


def _frame(msg, *, key=None, sys_id=255, comp_id=190) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
    if key is not None:
        sign_pymavlink(mav, key)
    return msg.pack(mav)


def _arm_cmd():
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                1, 0, 0, 0, 0, 0, 0)


class RawStation:
    """A bare pymavlink ground station on a UDP socket (no MAVSDK), to send exactly the bytes a test wants."""

    def __init__(self, port: int, key=None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.addr = ("127.0.0.1", port)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            sign_pymavlink(self.parser, key, sign_outgoing=False, allow_unsigned=lambda m, i: False)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def messages(self, seconds: float) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            out += [m for m in (self.parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return out

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def signed_sim():
    sim = SimVehicle("udpin://127.0.0.1:0", params=FAST, signing_key=KEY).start()
    yield sim
    sim.stop()


def _arm_cmds_seen(sim) -> int:
    return sum(1 for c in sim.commands_seen if c[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)


def _acks(msgs, cmd):
    return [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd]


def test_signed_vehicle_refuses_unsigned_and_wrongly_signed_commands(signed_sim):
    st = RawStation(signed_sim.port, key=KEY)
    try:
        st.send(_frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))  # unsigned hello
        st.send(_frame(_arm_cmd()))                                          # unsigned arm
        st.send(_frame(_arm_cmd(), key=OTHER_KEY))                           # signed, wrong key
        msgs = st.messages(1.5)
        # The vehicle still talks (signed, so our verifying parser accepts it) but never acts.
        assert any(m.get_type() == "HEARTBEAT" for m in msgs), "the signed vehicle sent no heartbeat"
        assert not _acks(msgs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        assert not signed_sim.armed
        assert _arm_cmds_seen(signed_sim) == 0
        assert signed_sim.rejected_frames >= 3
        # The same command signed with the right key is obeyed (so the refusal above was the signature).
        st.send(_frame(_arm_cmd(), key=KEY))
        wait_until(lambda: signed_sim.armed, "armed by the signed command", 5)
    finally:
        st.close()


def test_replayed_signed_command_is_refused(signed_sim):
    st = RawStation(signed_sim.port, key=KEY)
    try:
        disarm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                      0, 0, 0, 0, 0, 0, 0)
        captured = _frame(disarm, key=KEY)
        st.send(captured)
        wait_until(lambda: _arm_cmds_seen(signed_sim) == 1,
                   "first (genuine) command handled", 5)
        before = signed_sim.rejected_frames
        st.send(captured)  # an attacker replays the recorded frame byte for byte
        wait_until(lambda: signed_sim.rejected_frames > before, "replay refused", 5)
        assert _arm_cmds_seen(signed_sim) == 1
    finally:
        st.close()


def test_mavsdk_flies_the_signed_vehicle_through_the_station_signer(signed_sim):
    from drivers.mavsdk_vehicle import MavsdkVehicle

    lt = LoopThread()
    link = MavsdkVehicle(f"udpout://127.0.0.1:{signed_sim.port}", signing_key=KEY)
    try:
        lt.run(link.connect(10.0))
        wait_until(lambda: link.state.gps_fix == "FIX_3D", "telemetry through the verifier")
        lt.run(link.arm())
        wait_until(lambda: link.state.armed, "armed over the signed link")
        assert link.signer.stats["signed"] > 0 and link.signer.stats["accepted"] > 0
        assert link.signer.stats["bad_signature"] == 0
        assert signed_sim.rejected_frames == 0
        lt.run(link.disarm())
    finally:
        lt.run(link.close())
        lt.close()


def test_station_with_the_wrong_key_sees_no_autopilot(signed_sim):
    from drivers.mavsdk_vehicle import MavsdkVehicle
    from drivers.vehicle import NotConnected

    lt = LoopThread()
    link = MavsdkVehicle(f"udpout://127.0.0.1:{signed_sim.port}", signing_key=OTHER_KEY)
    try:
        with pytest.raises(NotConnected, match="no autopilot"):
            lt.run(link.connect(3.0))
        assert link.signer.stats["bad_signature"] > 0 and link.signer.stats["accepted"] == 0
        assert signed_sim.rejected_frames > 0
    finally:
        lt.run(link.close())
        lt.close()


def test_signer_round_trip_and_tampering():
    a, b = MavlinkSigner(KEY), MavlinkSigner(KEY)
    raw = _frame(_arm_cmd())
    signed = a.sign(raw)
    assert signed[2] & 1 and len(signed) == len(raw) + 13
    # pymavlink agrees with our signature and CRC
    p = mavlink.MAVLink(None)
    sign_pymavlink(p, KEY, sign_outgoing=False)
    assert p.parse_buffer(signed)[0].get_type() == "COMMAND_LONG"
    assert b.verify(signed) == signed
    assert b.verify(signed) == b"" and b.stats["replayed"] == 1
    tampered = bytearray(a.sign(raw))
    tampered[12] ^= 0x01  # flip a payload bit
    assert b.verify(bytes(tampered)) == b"" and b.stats["bad_signature"] == 1
    assert b.verify(raw) == b"" and b.stats["unsigned"] == 1
    assert b.verify(b"\x00garbage\xfd\x09") == b""
    frames, skipped = split_frames(raw + raw[:5])
    assert frames == [raw] and skipped == 5


def test_keys():
    assert parse_key("00" * 32) == bytes(32)
    assert parse_key(KEY) == parse_key(KEY) != parse_key(OTHER_KEY)
    with pytest.raises(SigningError, match="empty"):
        parse_key("  ")
    with pytest.raises(SigningError, match="32 bytes"):
        parse_key(b"short")


@pytest.mark.slow
def test_signing_from_the_station_config_and_the_sim_command(tmp_path):
    """`gcs sim --signing-key` and `vehicle.signing_key` in the station's config: the bootstrapped station
    flies the signed drone; with another key it never connects."""
    import asyncio
    import subprocess
    import sys
    from pathlib import Path

    from gcs.bootstrap import bootstrap
    from gcs.config import load_config

    root = Path(__file__).resolve().parents[1]

    def free_udp():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    def station_sees(key: str, port: int) -> dict:
        cfg = load_config(None, [f"vehicle.connect=udpin://127.0.0.1:{port}", f"vehicle.signing_key={key}"])
        station = bootstrap(cfg, record=False)

        async def go():
            run = asyncio.create_task(station.run())
            for _ in range(80):
                await asyncio.sleep(0.1)
                if station.state.vehicle.connected and station.state.vehicle.gps_fix == "FIX_3D":
                    break
            station.stop()
            await run
        asyncio.run(go())
        link = station.ctx.vehicle
        return {"connected": station.state.vehicle.connected, "stats": dict(link.signer.stats)}

    port = free_udp()
    sim = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", "--mavlink", f"udpout://127.0.0.1:{port}",
                            "--signing-key", KEY, "--duration", "60", "--quiet"], cwd=root,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        good = station_sees(KEY, port)
        bad = station_sees(OTHER_KEY, port)
    finally:
        sim.terminate()
        sim.wait(timeout=20)
    assert good["connected"] and good["stats"]["accepted"] > 0, good
    assert not bad["connected"] and bad["stats"]["accepted"] == 0 and bad["stats"]["bad_signature"] > 0, bad
