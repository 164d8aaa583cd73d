"""mavlink/link.py by hand: every connection-string form and the boundary of every field (ports 1..65535, baud,
default hosts), the exact sentences of refusals, signing keys, source ids, the .tlog record format, and datagram
parsing that drops an unfinished frame without eating the next datagram. Network traffic: 127.0.0.1 only, a few
datagrams.
"""

from __future__ import annotations

import socket
import struct
import time

import pytest
from mavlink_peers import HOST, free_udp_ports

from viper_sim.errors import ConfigError
from viper_sim.mavlink import link as L
from viper_sim.mavlink.link import (
    DEFAULT_BAUD,
    KINDS,
    UNSIGNED_ALLOWED,
    Endpoint,
    TlogWriter,
    open_link,
    parse_endpoint,
    recv_datagram,
    recv_next,
    signing_key_bytes,
)

EXPECTED = ("expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
            "serial:DEVICE[:BAUD] or /dev/DEVICE[:BAUD]")


@pytest.mark.parametrize("text,want", [
    ("udpin:127.0.0.1:14540", Endpoint("udpin", host="127.0.0.1", port=14540)),
    ("udpout:10.0.0.2:14550", Endpoint("udpout", host="10.0.0.2", port=14550)),
    ("tcp:localhost:5760", Endpoint("tcp", host="localhost", port=5760)),
    ("tcpin:0.0.0.0:5760", Endpoint("tcpin", host="0.0.0.0", port=5760)),
    ("udpin://127.0.0.1:14540", Endpoint("udpin", host="127.0.0.1", port=14540)),      # MAVSDK style
    ("tcp://my-host.lan:1", Endpoint("tcp", host="my-host.lan", port=1)),               # lowest port
    ("udpout:127.0.0.1:65535", Endpoint("udpout", host="127.0.0.1", port=65535)),     # highest port
    ("udp:127.0.0.1:14550", Endpoint("udpin", host="127.0.0.1", port=14550)),         # plain udp listens
    ("udp://:14550", Endpoint("udpin", host="0.0.0.0", port=14550)),
    ("udpin::14550", Endpoint("udpin", host="0.0.0.0", port=14550)),                   # listening: every address
    ("tcpin::5760", Endpoint("tcpin", host="0.0.0.0", port=5760)),
    ("udpout::14550", Endpoint("udpout", host="127.0.0.1", port=14550)),               # sending: this machine
    ("tcp::5760", Endpoint("tcp", host="127.0.0.1", port=5760)),
    ("  udpin:127.0.0.1:9  ", Endpoint("udpin", host="127.0.0.1", port=9)),            # whitespace trimmed
    ("serial:/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),   # default baud
    ("serial:/dev/ttyUSB0:115200", Endpoint("serial", device="/dev/ttyUSB0", baud=115200)),
    ("serial:/dev/ttyUSB0,921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
    ("serial:/dev/ttyUSB0@460800", Endpoint("serial", device="/dev/ttyUSB0", baud=460800)),
    ("/dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
    ("/dev/ttyACM0:921600", Endpoint("serial", device="/dev/ttyACM0", baud=921600)),
    ("COM3:115200", Endpoint("serial", device="COM3", baud=115200)),
    ("serial:/dev/by-id/a:b:9600", Endpoint("serial", device="/dev/by-id/a:b", baud=9600)),   # the last :digits
    ("serial:/dev/by-id/usb-1-if00", Endpoint("serial", device="/dev/by-id/usb-1-if00", baud=57600)),
])
def test_connection_strings(text, want):
    assert parse_endpoint(text) == want


def test_endpoint_strings():
    assert DEFAULT_BAUD == 57600 and KINDS == ("udpin", "udpout", "tcp", "tcpin", "serial")
    e = parse_endpoint("udp::14550")
    assert e.pymavlink_device == "udpin:0.0.0.0:14550" and str(e) == "udpin:0.0.0.0:14550"
    s = parse_endpoint("/dev/ttyACM0")
    assert s.pymavlink_device == "/dev/ttyACM0" and str(s) == "serial:/dev/ttyACM0:57600"
    assert str(parse_endpoint("tcp://h:7")) == "tcp:h:7"


@pytest.mark.parametrize("text,why", [
    ("udpin:127.0.0.1:0", "needs a host and a port in 1..65535"),
    ("udpin:127.0.0.1:65536", "needs a host and a port in 1..65535"),
    ("udpin:127.0.0.1:-5", "needs a host and a port in 1..65535"),
    ("udpin:127.0.0.1:14x", "needs a host and a port in 1..65535"),
    ("udpin:127.0.0.1", "needs a host and a port in 1..65535"),       # no port: 127.0.0.1 read as host:port fails
    ("udpin:bad host:5", "needs a host and a port in 1..65535"),
    ("udpin:h_1:5", "needs a host and a port in 1..65535"),
    ("udpin:", "is not understood"),
    ("carrier-pigeon:1:2", "is not understood"),
    ("UDPIN:127.0.0.1:5", "is not understood"),                        # kinds are lower case
    ("http://127.0.0.1:5", "is not understood"),
    ("serial:", "is not understood"),
    ("serial::115200", "names no serial device or a bad baud rate"),
    ("serial:/dev/ttyS0:0", "names no serial device or a bad baud rate"),
])
def test_malformed_connection_strings_say_why(text, why):
    with pytest.raises(ConfigError) as err:
        parse_endpoint(text)
    sentence = str(err.value)
    assert sentence == f"MAVLink connection {text!r} {why}; {EXPECTED}."


@pytest.mark.parametrize("bad", ["", "   ", None, 14550, b"udpin:127.0.0.1:1"])
def test_a_connection_must_be_a_string(bad):
    with pytest.raises(ConfigError) as err:
        parse_endpoint(bad)
    assert str(err.value) == f"MAVLink connection {bad!r} must be a string such as 'udpin:127.0.0.1:14540'."


def test_signing_keys():
    key = bytes(range(32))
    assert signing_key_bytes(None) is None
    assert signing_key_bytes(key) == key
    assert signing_key_bytes(bytearray(key)) == key and type(signing_key_bytes(bytearray(key))) is bytes
    assert signing_key_bytes(key.hex()) == key
    assert signing_key_bytes("  " + key.hex().upper() + "\n") == key
    with pytest.raises(ConfigError) as err:
        signing_key_bytes("zz" * 32)
    assert str(err.value) == "signing key must be 32 bytes or 64 hexadecimal digits, got a string that is not hex."
    with pytest.raises(ConfigError) as err:
        signing_key_bytes(key[:31], where="vehicle.signing_key")
    assert str(err.value) == "vehicle.signing_key must be 32 bytes (MAVLink 2 signing), got 31."
    with pytest.raises(ConfigError, match="got 33"):
        signing_key_bytes(key + b"x")
    with pytest.raises(ConfigError, match="got 31"):
        signing_key_bytes(key.hex()[:62])
    with pytest.raises(ConfigError) as err:
        signing_key_bytes(12345)
    assert str(err.value) == "signing key must be 32 bytes (MAVLink 2 signing), got int."


def test_unsigned_messages_let_through_are_heartbeat_and_radio_status_only():
    assert UNSIGNED_ALLOWED == frozenset({0, 109})       # HEARTBEAT, RADIO_STATUS (MAVLink common.xml ids)
    assert L._allow_unsigned(None, 0) and L._allow_unsigned(None, 109)
    assert not L._allow_unsigned(None, 76) and not L._allow_unsigned(None, 84)   # COMMAND_LONG, SET_POSITION_TARGET


@pytest.mark.parametrize("name", ["source_system", "source_component"])
def test_source_ids_are_1_to_255(name):
    port = free_udp_ports(1)
    for ok in (1, 255):
        kw = {"source_system": 1, name: ok}
        conn = open_link(f"udpout:{HOST}:{port}", **kw)
        try:
            assert (conn.mav.srcSystem if name == "source_system" else conn.mav.srcComponent) == ok
        finally:
            conn.close()
    for bad in (0, 256, -1, True, 1.0, "1"):
        with pytest.raises(ConfigError) as err:
            open_link(f"udpout:{HOST}:{port}", **{"source_system": 1, name: bad})
        assert str(err.value) == f"MAVLink {name} must be an integer in 1..255, got {bad!r}."


def test_a_port_in_use_is_one_sentence():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    try:
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=rf"MAVLink connection 'udpin:{HOST}:{port}' could not be opened: "):
            open_link(f"udpin:{HOST}:{port}", source_system=1)
    finally:
        s.close()


def test_tlog_records_are_big_endian_microseconds_then_the_packet(tmp_path):
    w = TlogWriter(tmp_path / "sub" / "dir" / "x.tlog")       # parents are made
    before = int(time.time() * 1e6)
    w.write_packet(b"\xfd\x01\x02")
    w.write_packet(bytearray(b"abc"))
    after = int(time.time() * 1e6)
    assert w.count == 2
    w.close()
    w.write_packet(b"late")                                   # after closing: ignored, not an error
    w.close()                                                 # twice: fine
    assert w.count == 2
    data = (tmp_path / "sub" / "dir" / "x.tlog").read_bytes()
    assert len(data) == 8 + 3 + 8 + 3
    t1 = struct.unpack(">Q", data[:8])[0]
    t2 = struct.unpack(">Q", data[11:19])[0]
    assert before <= t1 <= t2 <= after
    assert data[8:11] == b"\xfd\x01\x02" and data[19:] == b"abc"


def test_a_link_logs_what_it_sends_and_hears_and_closing_closes_the_log(tmp_path):
    port = free_udp_ports(1)
    rx = open_link(f"udpin:{HOST}:{port}", source_system=1, tlog_path=tmp_path / "rx.tlog")
    tx = open_link(f"udpout:{HOST}:{port}", source_system=2, tlog_path=tmp_path / "tx.tlog")
    try:
        assert rx.endpoint == Endpoint("udpin", host=HOST, port=port) and rx.tlog.count == 0
        tx.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert tx.tlog.count == 1
        deadline = time.monotonic() + 2.0
        got = None
        while got is None and time.monotonic() < deadline:
            got = rx.recv_match(type="HEARTBEAT", blocking=False)
            if got is None:
                time.sleep(0.01)
        assert got is not None and got.get_srcSystem() == 2
        assert rx.tlog.count == 1
    finally:
        tx.close()
        rx.close()
    assert rx.tlog._file.closed and tx.tlog._file.closed
    sent = (tmp_path / "tx.tlog").read_bytes()
    heard = (tmp_path / "rx.tlog").read_bytes()
    assert sent[8:] == heard[8:] and sent[8] == 0xFD        # the same MAVLink 2 frame, both sides
    assert open_link(f"udpout:{HOST}:{port}", source_system=3).tlog is None


def _heartbeat_bytes(src: int) -> bytes:
    mav = L.mavutil.mavlink.MAVLink(None, srcSystem=src, srcComponent=1)
    return mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)


def test_an_unfinished_frame_is_dropped_with_its_datagram():
    port = free_udp_ports(1)
    rx = open_link(f"udpin:{HOST}:{port}", source_system=1)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert recv_datagram(rx) is None and recv_next(rx) is None      # nothing waits
        frame = _heartbeat_bytes(7)
        out.sendto(frame[:10], (HOST, port))                              # a frame cut short
        out.sendto(_heartbeat_bytes(8), (HOST, port))                     # then a whole one
        out.sendto(frame + frame[:5], (HOST, port))                       # a whole one with a torn tail
        batches, deadline = [], time.monotonic() + 2.0
        while len(batches) < 3 and time.monotonic() < deadline:
            msgs = recv_next(rx)
            if msgs is None:
                time.sleep(0.01)
            else:
                batches.append([(m.get_type(), None if m.get_type() == "BAD_DATA" else m.get_srcSystem())
                                for m in msgs])
        assert batches == [[("BAD_DATA", None)], [("HEARTBEAT", 8)], [("HEARTBEAT", 7), ("BAD_DATA", None)]]
    finally:
        out.close()
        rx.close()


def test_a_serial_device_that_is_not_there_is_one_sentence():
    with pytest.raises(ConfigError) as err:
        open_link("serial:/dev/nonexistent_viper_tty:57600", source_system=1)
    assert str(err.value).startswith("MAVLink connection 'serial:/dev/nonexistent_viper_tty:57600' could not be "
                                     "opened: ")
    assert "/dev/nonexistent_viper_tty" in str(err.value)[60:] and str(err.value).endswith(".")


# ---------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the run of 18 December 15:03 (3dd7757), each checked against its mutants in the kept
# copy. The serial path and a failing open are driven through a recording stand-in for pymavlink's
# mavlink_connection (no serial device here).

KEY = bytes(range(32))


def test_a_baud_rate_of_1_is_the_lowest_accepted():
    assert parse_endpoint("/dev/ttyACM0:1").baud == 1
    with pytest.raises(ConfigError, match="names no serial device or a bad baud rate"):
        parse_endpoint("/dev/ttyACM0:0")


class _Recorder:
    def __init__(self, fail=None):
        self.calls, self.fail = [], fail

    def __call__(self, device, **kw):
        self.calls.append((device, kw))
        if self.fail is not None:
            raise self.fail
        return type("FakeLink", (), {"close": lambda self: None})()


def test_a_serial_link_is_opened_with_its_baud_and_ids(monkeypatch):
    rec = _Recorder()
    monkeypatch.setattr(L.mavutil, "mavlink_connection", rec)
    link = open_link("serial:/dev/ttyX:115200", source_system=4, source_component=7)
    assert rec.calls == [("/dev/ttyX", {"baud": 115200, "source_system": 4, "source_component": 7})]
    assert link.endpoint == Endpoint("serial", device="/dev/ttyX", baud=115200) and link.tlog is None
    open_link("/dev/ttyY", source_system=9)  # the default component is 1, the default baud 57600
    assert rec.calls[1] == ("/dev/ttyY", {"baud": DEFAULT_BAUD, "source_system": 9, "source_component": 1})
    open_link(f"udpout:{HOST}:14550", source_system=2)
    assert rec.calls[2] == (f"udpout:{HOST}:14550", {"source_system": 2, "source_component": 1})


def test_a_failed_open_gives_the_reason_not_the_exception(monkeypatch):
    monkeypatch.setattr(L.mavutil, "mavlink_connection", _Recorder(OSError(16, "Device or resource busy")))
    with pytest.raises(ConfigError) as err:
        open_link("/dev/ttyZ:57600", source_system=1)
    assert str(err.value) == "MAVLink connection '/dev/ttyZ:57600' could not be opened: Device or resource busy."


def test_signing_hands_pymavlink_the_link_id():
    seen = []
    conn = type("C", (), {"setup_signing": lambda self, key, **kw: seen.append((key, kw))})()
    L.setup_signing(conn, KEY)
    L.setup_signing(conn, KEY, link_id=3)
    L.setup_signing(conn, None)  # no key: nothing set up
    assert [kw["link_id"] for _, kw in seen] == [0, 3] and seen[0][0] == KEY
    assert seen[0][1]["sign_outgoing"] is True and seen[0][1]["allow_unsigned_callback"] is L._allow_unsigned


def test_a_signed_link_keeps_the_link_id_it_is_given():
    port = free_udp_ports(1)
    for kw, want in (({}, 0), ({"link_id": 5}, 5)):
        conn = open_link(f"udpout:{HOST}:{port}", source_system=1, signing_key=KEY, **kw)
        try:
            s = conn.mav.signing
            assert s.link_id == want and s.sign_outgoing and s.secret_key == KEY
        finally:
            conn.close()


def test_the_tlog_leaves_out_bad_data(tmp_path):
    hooks, sent = [], []
    mav = type("M", (), {"set_send_callback": lambda self, f: sent.append(f)})()
    conn = type("C", (), {"message_hooks": hooks, "mav": mav})()
    w = L.attach_tlog(conn, tmp_path / "x.tlog")
    frame = _heartbeat_bytes(7)
    good = L.mavutil.mavlink.MAVLink(None).parse_buffer(frame)[0]
    bad = L.mavutil.mavlink.MAVLink_bad_data(bytearray(b"\xfd\x01"), "torn")
    hooks[0](conn, bad)
    hooks[0](conn, good)
    w.close()
    data = (tmp_path / "x.tlog").read_bytes()
    assert len(data) == 8 + len(frame) and data[8:] == frame  # one record: the heartbeat's


def test_an_unfinished_frame_says_so():
    port = free_udp_ports(1)
    rx = open_link(f"udpin:{HOST}:{port}", source_system=1)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        out.sendto(_heartbeat_bytes(7)[:10], (HOST, port))
        deadline, msgs = time.monotonic() + 2.0, None
        while msgs is None and time.monotonic() < deadline:
            msgs = recv_datagram(rx)
            time.sleep(0.01)
        assert [m.reason for m in msgs] == ["frame unfinished at the end of its datagram"]
    finally:
        out.close()
        rx.close()


def test_a_stream_link_gives_one_message_at_a_time():
    queue = ["m1", None]
    conn = type("C", (), {"recv_msg": lambda self: queue.pop(0)})()  # not a UDP link: a byte stream
    assert recv_next(conn) == ["m1"]
    assert recv_next(conn) is None
