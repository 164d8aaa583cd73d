"""Configuration as code: a Betaflight CLI file applied over TCP, saved, read back, compared.

The file (``controllers/betaflight_whoop.cli``) holds Betaflight CLI commands, one per line
(``#`` starts a comment line). Accepted commands, each with a read-back:

    set NAME = VALUE        ->  get NAME          ("NAME = VALUE")
    aux I BOX CH LO HI L C  ->  aux               (the line "aux I ...")
    feature NAME | -NAME    ->  feature           (the "Enabled:" list)
    mixer NAME              ->  mixer             ("Mixer: NAME")
    map AETR1234            ->  map               ("map AETR1234")

``configure_sitl`` runs one SITL instance three times: it applies the file and ``save``s (the
SITL exits on save: its ``systemReset`` is ``exit(0)``), starts it again and reads every
setting back from ``eeprom.bin`` (leaving the CLI exits it again), then starts it for the
flight. A setting that reads back differently is refused in one sentence, before any flight.
"""

from __future__ import annotations

import hashlib
import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from viper_sim.errors import ConfigError, LinkError
from viper_sim.mavlink.betaflight_bridge import SitlProcess

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CLI_FILE = ROOT / "controllers" / "betaflight_whoop.cli"
VERBS = ("set", "aux", "feature", "mixer", "map")
PROMPT = b"\r\n# "


@dataclass(frozen=True)
class CliLine:
    number: int  # line in the file, 1-based
    text: str  # the command, whitespace normalised
    verb: str
    key: str  # what is compared: setting name, aux index, feature name, "mixer", "map"
    value: str  # the expected read-back value (normalised)


def _norm(v: str) -> str:
    return re.sub(r"\s*,\s*", ",", " ".join(v.split())).upper()


def parse_cli_file(path: str | Path) -> list[CliLine]:
    path = Path(path)
    try:
        raw = path.read_text()
    except OSError as exc:
        raise ConfigError(f"Betaflight CLI file {path}: cannot be read ({exc.strerror or exc}).") from None
    lines = []
    for n, line in enumerate(raw.splitlines(), 1):
        text = " ".join(line.split())
        if not text or text.startswith("#"):
            continue
        words = text.split()
        verb = words[0].lower()
        bad = f"Betaflight CLI file {path}, line {n}: "
        if verb not in VERBS:
            raise ConfigError(bad + f"{words[0]!r} is not one of the commands this file may hold {VERBS}.")
        if verb == "set":
            m = re.fullmatch(r"set\s+([a-z0-9_]+)\s*=\s*(.+)", text, flags=re.IGNORECASE)
            if not m:
                raise ConfigError(bad + f"expected 'set NAME = VALUE', got {text!r}.")
            lines.append(CliLine(n, f"set {m[1].lower()} = {m[2]}", verb, m[1].lower(), _norm(m[2])))
        elif verb == "aux":
            if len(words) != 8 or not all(w.lstrip("-").isdigit() for w in words[1:]):
                raise ConfigError(bad + f"expected 'aux INDEX BOX CHANNEL LOW HIGH LOGIC LINKED' (7 integers), "
                                        f"got {text!r}.")
            lines.append(CliLine(n, text, verb, words[1], " ".join(words[1:])))
        elif verb == "feature":
            if len(words) != 2:
                raise ConfigError(bad + f"expected 'feature NAME' or 'feature -NAME', got {text!r}.")
            name = words[1].upper()
            lines.append(CliLine(n, text, verb, name.lstrip("-"), "OFF" if name.startswith("-") else "ON"))
        else:  # mixer, map
            if len(words) != 2:
                raise ConfigError(bad + f"expected '{verb} VALUE', got {text!r}.")
            lines.append(CliLine(n, text, verb, verb, words[1].upper()))
    if not lines:
        raise ConfigError(f"Betaflight CLI file {path} holds no commands.")
    return lines


def file_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


class BetaflightCli:
    """The CLI on a SITL's UART1 TCP port (5761 + 10 i)."""

    # 15 s: on a loaded 2-core host the prompt was seen to take more than 5 s
    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 15.0):
        self.port, self.timeout_s = port, timeout_s
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise LinkError(f"Betaflight CLI on tcp {host}:{port} did not answer: {exc.strerror or exc}.") from None
        self.sock.sendall(b"#")
        # a '#' that reaches the firmware before its serial port reads is lost (seen once in a CI run):
        # while nothing at all has come back, say it again every second
        self._read_to_prompt("entering the CLI", resend=b"#")

    def _read_to_prompt(self, what: str, resend: bytes | None = None) -> str:
        buf = b""
        deadline = time.monotonic() + self.timeout_s
        while not buf.endswith(PROMPT):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkError(f"Betaflight CLI on tcp {self.port}: no prompt after {what} within "
                                f"{self.timeout_s:g} s.")
            self.sock.settimeout(min(remaining, 1.0) if resend is not None and not buf else remaining)
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                if resend is not None and not buf:
                    try:
                        self.sock.sendall(resend)
                    except OSError as exc:
                        raise LinkError(f"Betaflight CLI on tcp {self.port} failed during {what}: {exc}.") from None
                continue
            except OSError as exc:
                raise LinkError(f"Betaflight CLI on tcp {self.port} failed during {what}: {exc}.") from None
            if not chunk:
                raise LinkError(f"Betaflight CLI on tcp {self.port} closed the connection during {what}.")
            buf += chunk
        return buf[: -len(PROMPT)].decode("ascii", "replace")

    def command(self, line: str) -> str:
        """Run one command; its output without the echo and the prompt."""
        self.sock.sendall(line.encode("ascii") + b"\n")
        out = self._read_to_prompt(repr(line))
        return out.split("\r\n", 1)[1] if "\r\n" in out else ""

    def send_final(self, line: str) -> None:
        """``save`` or ``exit``: the SITL reboots, which is an exit, so no prompt comes back. The
        connection stays open until it closes (the firmware waits for its serial output to drain
        before rebooting, so hanging up first would leave it waiting)."""
        try:
            self.sock.sendall(line.encode("ascii") + b"\n")
            deadline = time.monotonic() + self.timeout_s
            while time.monotonic() < deadline:
                self.sock.settimeout(max(deadline - time.monotonic(), 0.01))
                if not self.sock.recv(65536):
                    break
        except OSError:
            pass
        self.close()

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


def msp_request(port: int, command: int, host: str = "127.0.0.1", timeout_s: float = 2.0) -> bytes:
    """One MSP v1 request with no payload on the SITL's UART1 (the flying SITL, not in CLI mode);
    the reply's payload. MSP_ATTITUDE is 108, MSP_RAW_IMU 102, MSP_STATUS 101."""
    frame = b"$M<" + bytes([0, command, command])  # size 0, crc = size ^ command
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.sendall(frame)
            buf = b""
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                start = buf.find(b"$M>")
                if start >= 0 and len(buf) >= start + 5:
                    size = buf[start + 3]
                    end = start + 5 + size + 1
                    if len(buf) >= end:
                        payload = buf[start + 5:end - 1]
                        crc = size ^ buf[start + 4]
                        for b in payload:
                            crc ^= b
                        if buf[start + 4] == command and crc == buf[end - 1]:
                            return payload
                        buf = buf[end:]
                        continue
                sock.settimeout(max(deadline - time.monotonic(), 0.01))
                chunk = sock.recv(4096)
                if not chunk:
                    break
                buf += chunk
    except OSError as exc:
        raise LinkError(f"MSP on tcp {host}:{port} failed: {exc.strerror or exc}.") from None
    raise LinkError(f"MSP on tcp {host}:{port}: no answer to command {command} within {timeout_s:g} s.")


def apply_lines(cli: BetaflightCli, lines: list[CliLine], path) -> None:
    for ln in lines:
        out = cli.command(ln.text)
        if "###ERROR" in out:
            err = re.search(r"###(ERROR[^#]*)###", out)
            raise ConfigError(f"Betaflight CLI file {path}, line {ln.number}: the firmware refused "
                              f"{ln.text!r} ({err[1].strip() if err else out.strip()}).")


def read_back(cli: BetaflightCli, lines: list[CliLine]) -> dict[int, str]:
    """Line number -> the value the firmware holds now (normalised as the file's)."""
    cache: dict[str, str] = {}

    def once(cmd: str) -> str:
        if cmd not in cache:
            cache[cmd] = cli.command(cmd)
        return cache[cmd]

    got = {}
    for ln in lines:
        if ln.verb == "set":
            m = re.search(rf"^{re.escape(ln.key)} = (.*)$", once(f"get {ln.key}"), flags=re.MULTILINE)
            got[ln.number] = _norm(m[1]) if m else "(missing)"
        elif ln.verb == "aux":
            m = re.search(rf"^aux {re.escape(ln.key)} (.*)$", once("aux"), flags=re.MULTILINE)
            got[ln.number] = f"{ln.key} {' '.join(m[1].split())}" if m else "(missing)"
        elif ln.verb == "feature":
            m = re.search(r"^Enabled:(.*)$", once("feature"), flags=re.MULTILINE)
            enabled = m[1].upper().split() if m else []
            got[ln.number] = "ON" if ln.key in enabled else "OFF"
        elif ln.verb == "mixer":
            m = re.search(r"^Mixer: (\S+)", once("mixer"), flags=re.MULTILINE)
            got[ln.number] = m[1].upper() if m else "(missing)"
        else:
            m = re.search(r"^map (\S+)", once("map"), flags=re.MULTILINE)
            got[ln.number] = m[1].upper() if m else "(missing)"
    return got


def check_read_back(lines: list[CliLine], got: dict[int, str], path, instance: int) -> None:
    for ln in lines:
        if got[ln.number] != ln.value:
            raise ConfigError(f"Betaflight SITL instance {instance} holds {ln.verb} {ln.key} = {got[ln.number]} but "
                              f"{path} line {ln.number} says {ln.value}; refusing to fly.")


def configure_sitl(build, instance: int, workdir, cli_file=DEFAULT_CLI_FILE, *, host: str = "127.0.0.1",
                   tamper=None, packet_clock: bool | None = None):
    """Apply ``cli_file`` to SITL ``instance`` (working folder ``workdir``), verify it after a restart,
    and return the running ``SitlProcess`` ready to fly. ``tamper(cli)`` (tests) runs after the file,
    before ``save``, to show that a difference is refused. The SITL that flies runs on the packet clock
    where the build has it (``packet_clock=None``); the CLI sessions before it on their wall clock."""
    if packet_clock is None:
        packet_clock = build.packet_clock
    lines = parse_cli_file(cli_file)
    for stage in ("apply", "verify"):
        proc = SitlProcess(build, instance, workdir, host)
        try:
            proc.wait_ready()
            cli = BetaflightCli(proc.ports["cli"], host)
            if stage == "apply":
                apply_lines(cli, lines, cli_file)
                if tamper is not None:
                    tamper(cli)
                cli.send_final("save")
            else:
                got = read_back(cli, lines)
                cli.send_final("exit")
                check_read_back(lines, got, cli_file, instance)
            try:
                proc.proc.wait(timeout=5)
            except Exception:  # noqa: BLE001 - a SITL that did not exit on save/exit is stopped below
                pass
        finally:
            proc.stop()
    proc = SitlProcess(build, instance, workdir, host, packet_clock=packet_clock)
    try:
        proc.wait_ready()
    except Exception:
        proc.stop()
        raise
    return proc


__all__ = ["BetaflightCli", "CliLine", "parse_cli_file", "apply_lines", "read_back", "check_read_back",
           "configure_sitl", "file_digest", "msp_request", "DEFAULT_CLI_FILE"]
