"""One way to open a MAVLink 2 link: connection strings, .tlog files and signing.

Connection strings (pymavlink's, with MAVSDK-style ``scheme://`` accepted too):

- ``udpin:HOST:PORT``  bind HOST:PORT and answer whoever sends to it (MAVSDK's ``udpin://``);
- ``udpout:HOST:PORT`` send to HOST:PORT from an ephemeral port and read the replies there
  (what a PX4 SITL vehicle does towards its client port);
- ``tcp:HOST:PORT`` connect to a TCP server, ``tcpin:HOST:PORT`` listen for one client;
- ``serial:DEVICE[:BAUD]`` or a bare ``/dev/...`` path (``/dev/ttyACM0:921600``), default 57600 baud.

A .tlog is what ground stations write: every packet, received or sent, prefixed with an
8-byte big-endian microsecond UNIX timestamp; pymavlink's ``mavlogdump.py`` reads it.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 framing

import re  # noqa: E402
import struct  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

from pymavlink import mavutil  # noqa: E402

from viper_sim.errors import ConfigError  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink was imported before MAVLINK20 was set
    mavutil.set_dialect(mavutil.current_dialect)

KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
DEFAULT_BAUD = 57600
# PX4 accepts these unsigned even when signing is on (a radio must still be seen and heard)
UNSIGNED_ALLOWED = frozenset({mavutil.mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavutil.mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: str            # one of KINDS
    host: str = ""       # network kinds
    port: int = 0
    device: str = ""     # serial
    baud: int = DEFAULT_BAUD

    @property
    def pymavlink_device(self) -> str:
        if self.kind == "serial":
            return self.device
        return f"{self.kind}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"serial:{self.device}:{self.baud}" if self.kind == "serial" else self.pymavlink_device


_HOST = re.compile(r"^[A-Za-z0-9.\-]*$")


def parse_endpoint(conn: str) -> Endpoint:
    """A connection string -> Endpoint; a malformed one raises one ConfigError sentence."""
    if not isinstance(conn, str) or not conn.strip():
        raise ConfigError(f"MAVLink connection {conn!r} must be a string such as 'udpin:127.0.0.1:14540'.")
    text = conn.strip()
    expected = ("expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
                "serial:DEVICE[:BAUD] or /dev/DEVICE[:BAUD]")
    text = re.sub(r"^([a-z]+)://", r"\1:", text)  # MAVSDK style udpin://host:port
    if text.startswith("/dev/") or text.startswith("COM"):
        text = "serial:" + text
    kind, _, rest = text.partition(":")
    if kind == "udp":  # pymavlink's and MAVSDK's plain udp means listen
        kind = "udpin"
    if kind not in KINDS or not rest:
        raise ConfigError(f"MAVLink connection {conn!r} is not understood; {expected}.")
    if kind == "serial":
        device, baud = rest, DEFAULT_BAUD
        m = re.match(r"^(.*?)[:,@](\d+)$", rest)
        if m:
            device, baud = m.group(1), int(m.group(2))
        if not device or baud <= 0:
            raise ConfigError(f"MAVLink connection {conn!r} names no serial device or a bad baud rate; {expected}.")
        return Endpoint("serial", device=device, baud=baud)
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 < int(port_text) < 65536 or not _HOST.match(host):
        raise ConfigError(f"MAVLink connection {conn!r} needs a host and a port in 1..65535; {expected}.")
    if not host:
        host = "0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1"
    return Endpoint(kind, host=host, port=int(port_text))


class TlogWriter:
    """Timestamped raw MAVLink (the .tlog format), thread-safe; written by the receive and send paths."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # a log is appended as it grows (a crash keeps what was flown); not written atomically on purpose
        self._file = open(self.path, "wb")
        self._lock = threading.Lock()
        self.count = 0

    def write_packet(self, msgbuf: bytes) -> None:
        usec = int(time.time() * 1e6)
        with self._lock:
            if self._file.closed:
                return
            self._file.write(struct.pack(">Q", usec) + bytes(msgbuf))
            self.count += 1

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.close()


def _allow_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


def signing_key_bytes(key: bytes | str | None, where: str = "signing key") -> bytes | None:
    """A 32-byte MAVLink 2 secret key from bytes, or from a 64-digit hex string; None stays None."""
    if key is None:
        return None
    if isinstance(key, str):
        try:
            key = bytes.fromhex(key.strip())
        except ValueError:
            raise ConfigError(f"{where} must be 32 bytes or 64 hexadecimal digits, got a string that is not "
                              "hex.") from None
    if not isinstance(key, (bytes, bytearray)) or len(key) != 32:
        size = len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__
        raise ConfigError(f"{where} must be 32 bytes (MAVLink 2 signing), got {size}.")
    return bytes(key)


def setup_signing(conn, key: bytes | str | None, *, link_id: int = 0) -> None:
    """Sign everything ``conn`` sends and accept only well-signed packets (HEARTBEAT and RADIO_STATUS excepted)."""
    key = signing_key_bytes(key)
    if key is None:
        return
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_allow_unsigned, link_id=link_id)


def attach_tlog(conn, path: str | os.PathLike) -> TlogWriter:
    """Log every packet ``conn`` receives and sends into a .tlog at ``path``."""
    writer = TlogWriter(path)

    def on_receive(_conn, msg) -> None:
        if msg.get_type() != "BAD_DATA":
            writer.write_packet(msg.get_msgbuf())

    def on_send(msg) -> None:
        writer.write_packet(msg.get_msgbuf())

    conn.message_hooks.append(on_receive)
    conn.mav.set_send_callback(on_send)
    conn.tlog = writer
    return writer


def recv_datagram(conn) -> list | None:
    """The messages of the next UDP datagram waiting on ``conn`` (BAD_DATA ones included); None when none waits.

    pymavlink parses UDP as a byte stream: a datagram that ends inside a frame (truncated, or a length
    field that lies) leaves the parser waiting for the rest, and it takes the start of the next datagram,
    a ground station's legitimate command, as that rest. A MAVLink frame never spans UDP datagrams, so
    here the unfinished tail of each datagram is dropped as one BAD_DATA and the next one parses afresh.
    """
    data = conn.recv()
    if not data:
        return None
    if conn.first_byte:
        conn.auto_mavlink_version(data)
    mav = conn.mav
    try:
        messages = mav.parse_buffer(data) or []
    finally:  # even when decoding raised: the next datagram starts with an empty parser
        tail = mav.buf[mav.buf_index:]
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, mavutil.mavlink.HEADER_LEN_V1 + 2
    if tail:
        messages.append(mavutil.mavlink.MAVLink_bad_data(tail, "frame unfinished at the end of its datagram"))
    for msg in messages:
        conn.post_message(msg)
    return messages


def recv_next(conn) -> list | None:
    """The messages waiting next on ``conn``: one UDP datagram's worth on a UDP link (see :func:`recv_datagram`),
    else one message parsed from the byte stream (serial, TCP); None when nothing complete waits."""
    if isinstance(conn, mavutil.mavudp):
        return recv_datagram(conn)
    msg = conn.recv_msg()
    return None if msg is None else [msg]


def open_link(conn: str, *, source_system: int, source_component: int = 1, tlog_path=None,
              signing_key: bytes | str | None = None, link_id: int = 0):
    """Open a MAVLink 2 connection (a pymavlink ``mavfile``) from a connection string.

    tlog_path: also write every packet in and out to this .tlog. signing_key: 32 bytes (or 64 hex
    digits): sign outgoing packets and refuse unsigned or wrongly signed ones except HEARTBEAT and
    RADIO_STATUS. The link's own closing also closes its .tlog (``conn.close()``).
    """
    endpoint = parse_endpoint(conn)
    for name, value in (("source_system", source_system), ("source_component", source_component)):
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
            raise ConfigError(f"MAVLink {name} must be an integer in 1..255, got {value!r}.")
    key = signing_key_bytes(signing_key)
    try:
        if endpoint.kind == "serial":
            link = mavutil.mavlink_connection(endpoint.device, baud=endpoint.baud, source_system=source_system,
                                              source_component=source_component)
        else:
            link = mavutil.mavlink_connection(endpoint.pymavlink_device, source_system=source_system,
                                              source_component=source_component)
    except OSError as exc:
        raise ConfigError(f"MAVLink connection {conn!r} could not be opened: {exc.strerror or exc}.") from None
    link.endpoint = endpoint
    link.tlog = None
    if key is not None:
        setup_signing(link, key, link_id=link_id)
    if tlog_path is not None:
        attach_tlog(link, tlog_path)
        close = link.close

        def close_with_log() -> None:
            close()
            link.tlog.close()

        link.close = close_with_log
    return link


__all__ = ["Endpoint", "KINDS", "TlogWriter", "UNSIGNED_ALLOWED", "attach_tlog", "open_link", "parse_endpoint",
           "recv_datagram", "recv_next", "setup_signing", "signing_key_bytes"]
