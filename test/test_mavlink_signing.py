"""MAVLink 2 signing: keys as MAVProxy makes them, acceptance and rejection by a real
pymavlink receiver, replay protection as the signing spec defines it
(https://mavlink.io/en/guide/message_signing.html: per (system, component,
link id) stream the timestamp must increase; a new stream must be within one
minute of the receiver's clock), and the key never shown.
"""

from __future__ import annotations

import logging
import socket
import time

import pytest

from uav_camera_array import config
from uav_camera_array.mavlink import Uplink, UplinkParams
from uav_camera_array.mavlink.peer import AutopilotPeer, mav, mavutil
from uav_camera_array.mavlink.signing import (
    SigningError,
    SigningKey,
    load_key,
    parse_key,
    signing_timestamp,
)
from uav_camera_array.types import TrackEstimate

HEX_KEY = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"
PASSPHRASE = "correct horse battery staple"


def est(stamp: float, x: float = 1.0) -> TrackEstimate:
    return TrackEstimate(stamp, 1, (x, 2.0, 3.0), (0.0, 0.0, 0.0), [[0.0] * 6] * 6)


def signed_uplink(port: int, key: SigningKey | None, link_id: int = 3, **extra) -> Uplink:
    params = {
        "link": {"connection": f"udpout:127.0.0.1:{port}"},
        "timesync": {"enabled": False},
        "max_rate": 1000.0,
        "signing": {"link_id": link_id},
        **extra,
    }
    return Uplink(config.from_parameters(UplinkParams, params, "test"), signing_key=key)


class Capture:
    """A raw UDP socket: the exact datagrams the uplink sent, nothing parsed."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.port = self.sock.getsockname()[1]

    def take(self, n: int) -> list[bytes]:
        out = []
        while len(out) < n:
            out.append(self.sock.recv(4096))
        return out

    def close(self) -> None:
        self.sock.close()


class SignedReceiver:
    """A pymavlink udpin endpoint verifying signatures with ``key``, refusing unsigned."""

    def __init__(self, key: SigningKey) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
        self.conn.setup_signing(
            key.secret, sign_outgoing=False, allow_unsigned_callback=lambda *_: False
        )
        self.port = self.conn.port.getsockname()[1]
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def feed(self, datagrams: list[bytes]) -> list:
        """Deliver datagrams in this order; the messages that pass verification.

        pymavlink turns a rejected packet into BAD_DATA, so every datagram yields
        exactly one result.
        """
        accepted = []
        for d in datagrams:
            self.tx.sendto(d, ("127.0.0.1", self.port))
            deadline = time.monotonic() + 0.5
            m = None
            while m is None and time.monotonic() < deadline:
                m = self.conn.recv_msg()
                if m is None:
                    time.sleep(0.001)
            if m is not None and m.get_type() != "BAD_DATA":
                accepted.append(m)
        return accepted

    def close(self) -> None:
        self.conn.close()
        self.tx.close()


def signature_fields(datagram: bytes) -> tuple[int, int]:
    """(link id, timestamp) of a signed MAVLink 2 packet: the last 13 bytes are
    link id (1), timestamp (6, little endian), signature (6)."""
    assert datagram[0] == 0xFD and datagram[2] & 0x01, "not a signed MAVLink 2 packet"
    tail = datagram[-13:]
    return tail[0], int.from_bytes(tail[1:7], "little")


# --------------------------------------------------------------------------- keys


def test_hex_key_file_is_the_key_itself(tmp_path):
    path = tmp_path / "key"
    path.write_text(HEX_KEY + "\n")
    assert load_key(path).secret == bytes.fromhex(HEX_KEY)


def test_passphrase_becomes_the_key_mavproxy_signing_setup_makes(tmp_path):
    path = tmp_path / "key"
    path.write_text(PASSPHRASE + "\n")
    # MAVProxy's own function, not a re-implementation of it.
    signing_module = pytest.importorskip("MAVProxy.modules.mavproxy_signing").SigningModule
    assert load_key(path).secret == signing_module.passphrase_to_key(None, PASSPHRASE)


def test_unusable_key_files_are_refused_naming_the_file(tmp_path):
    with pytest.raises(SigningError, match="missing.key: cannot read"):
        load_key(tmp_path / "missing.key")
    empty = tmp_path / "empty.key"
    empty.write_text("\n\n")
    with pytest.raises(SigningError, match="empty.key: empty"):
        load_key(empty)
    with pytest.raises(SigningError, match="ASCII"):
        parse_key("schlüssel", source="k")


def test_key_never_appears_in_repr_status_or_logs(tmp_path, caplog):
    path = tmp_path / "key"
    path.write_text(PASSPHRASE)
    key = load_key(path)
    caplog.set_level(logging.DEBUG)
    with AutopilotPeer(signing_key=key) as peer:
        params = {
            "link": {"connection": f"udpout:127.0.0.1:{peer.port}"},
            "signing": {"key_file": str(path)},
        }
        up = Uplink.from_parameters(params)
        with up:
            up.submit(est(time.time()))
            peer.wait_for("ODOMETRY")
            status = up.status()
    text = caplog.text + repr(key) + str(key) + repr(status)
    for secret in (PASSPHRASE, key.secret.hex(), HEX_KEY):
        assert secret not in text
    assert status["values"]["signing_key_fingerprint"] == key.fingerprint


# --------------------------------------------------------------------------- on the wire


def test_receiver_with_the_key_accepts_and_decodes():
    key = parse_key(HEX_KEY)
    with AutopilotPeer(signing_key=key) as peer, signed_uplink(peer.port, key) as up:
        for i in range(5):
            up.submit(est(time.time(), x=float(i)))
            time.sleep(0.002)
        got = peer.wait_for("ODOMETRY", count=5)
        counters = peer.signing_counters()
    assert [m.y for m in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert counters["bad"] == 0 and counters["good"] >= 6  # heartbeat + 5 odometry


def test_receiver_with_a_wrong_key_rejects_everything():
    with AutopilotPeer(signing_key=parse_key("another passphrase")) as peer:
        with signed_uplink(peer.port, parse_key(HEX_KEY)) as up:
            for _ in range(5):
                up.submit(est(time.time()))
                up.flush()
            time.sleep(0.2)
            up.poll()
            sent = sum(up.counters.messages.values())
        assert sent >= 6  # heartbeat + 5 odometry
        assert peer.received() == []
        assert peer.signing_counters()["bad"] == sent


def test_receiver_with_a_key_rejects_an_unsigned_sender():
    with AutopilotPeer(signing_key=parse_key(HEX_KEY)) as peer:
        with signed_uplink(peer.port, None) as up:
            up.submit(est(time.time()))
            time.sleep(0.2)
        assert peer.received() == []
        assert peer.signing_counters()["rejected_unsigned"] >= 2


def test_replayed_packets_are_rejected():
    key = parse_key(HEX_KEY)
    cap = Capture()
    try:
        with signed_uplink(cap.port, key) as up:
            for i in range(3):
                up.submit(est(time.time(), x=float(i)))
                up.flush()
            datagrams = cap.take(4)  # heartbeat + 3 odometry
    finally:
        cap.close()
    rx = SignedReceiver(key)
    try:
        first = rx.feed(datagrams)
        replay = rx.feed(datagrams)
    finally:
        rx.close()
    assert [m.get_type() for m in first] == ["HEARTBEAT", "ODOMETRY", "ODOMETRY", "ODOMETRY"]
    assert replay == []


def test_out_of_order_timestamps_are_rejected():
    key = parse_key(HEX_KEY)
    cap = Capture()
    try:
        with signed_uplink(cap.port, key) as up:
            up.submit(est(time.time(), x=1.0))
            up.flush()
            time.sleep(0.002)
            up.submit(est(time.time(), x=2.0))
            _hb, older, newer = cap.take(3)
    finally:
        cap.close()
    assert signature_fields(older)[1] < signature_fields(newer)[1]
    rx = SignedReceiver(key)
    try:
        got = rx.feed([newer, older])
    finally:
        rx.close()
    assert [m.y for m in got] == [2.0]


def test_new_stream_more_than_a_minute_old_is_rejected():
    key = parse_key(HEX_KEY)

    def packet(unix_time: float) -> bytes:
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=197)
        enc.signing.secret_key = key.secret
        enc.signing.sign_outgoing = True
        enc.signing.link_id = 0
        enc.signing.timestamp = signing_timestamp(unix_time)
        return mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(enc)

    rx = SignedReceiver(key)
    try:
        stale = rx.feed([packet(time.time() - 120.0)])
        fresh = rx.feed([packet(time.time())])
    finally:
        rx.close()
    assert stale == [] and [m.get_type() for m in fresh] == ["HEARTBEAT"]


def test_signature_timestamps_follow_the_wall_clock_and_survive_reconnects():
    key = parse_key(HEX_KEY)
    cap = Capture()
    try:
        up = signed_uplink(cap.port, key, link_id=9)
        with up:
            # pymavlink alone adds 1 (10 us) per message: at the 1 kHz max_rate the
            # stamps would fall 0.99 s behind the wall clock every second. Read as we
            # go: a loopback socket buffer holds only ~160 small datagrams.
            burst = cap.take(1)
            for _ in range(300):
                time.sleep(0.001)
                up.submit(est(time.time()))
                up.flush()
                burst += cap.take(1)
            up.link.open()  # a reconnect: new pymavlink connection, same stream
            up.submit(est(time.time()))
            up.flush()
            after = cap.take(1)
            now = signing_timestamp(time.time())
    finally:
        cap.close()
    fields = [signature_fields(d) for d in burst + after]
    assert {link for link, _ in fields} == {9}
    stamps = [ts for _, ts in fields]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert (
        now - stamps[-1] < 10_000
    )  # within 0.1 s of the wall clock (10 us units), not ~0.3 s behind


def test_refusing_unsigned_incoming_keeps_an_unsigned_autopilot_out():
    key = parse_key(HEX_KEY)
    with AutopilotPeer() as unsigned_peer:
        up = signed_uplink(unsigned_peer.port, key, signing={"link_id": 1, "refuse_unsigned": True})
        with up:
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline and up.link.unsigned_rejected == 0:
                up.poll()
                time.sleep(0.01)
            assert not up.link.alive()
            assert up.status()["values"]["unsigned_rejected"] != "0"
    with AutopilotPeer(signing_key=key) as signed_peer:
        up = signed_uplink(signed_peer.port, key, signing={"link_id": 1, "refuse_unsigned": True})
        with up:
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and not up.link.alive():
                up.poll()
                time.sleep(0.01)
            assert up.link.alive()
