"""The Betaflight SITL process, owned: started in its own run folder, configured headless, always reaped.

    with SitlProcess.configured() as sitl:     # patched binary + ad-quad.cli applied (cached eeprom.bin)
        sitl.ports.state, sitl.ports.rc, sitl.ports.motors, sitl.ports.msp_url

Ports: the patched build shifts every port by ``BF_SITL_PORT_OFFSET`` and binds loopback, so a test and a
benchmark can run side by side; :func:`free_port_offset` picks an offset whose ports are free. The process is
killed with its owner (PR_SET_PDEATHSIG) and on ``stop()``/``__exit__``/interpreter exit, then waited for.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import random
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

from drone_link.vehicles.betaflight.build import cached_binary, ensure_sitl_binary

CONFIG_FILE = Path(__file__).with_name("ad-quad.cli")
HOST = "127.0.0.1"


class SitlError(RuntimeError):
    """The SITL did not start, answer, or accept its configuration."""


@dataclass(frozen=True)
class SitlPorts:
    offset: int

    @property
    def motors(self) -> int:   # SITL -> us: <4f motor values
        return 9002 + self.offset

    @property
    def state(self) -> int:    # us -> SITL: <d3d3d4d3d3dd flight dynamics
        return 9003 + self.offset

    @property
    def rc(self) -> int:       # us -> SITL: <d16H RC channels
        return 9004 + self.offset

    @property
    def uart1(self) -> int:    # TCP: CLI and MSP
        return 5761 + self.offset

    @property
    def msp_url(self) -> str:
        return f"socket://{HOST}:{self.uart1}"


def _port_free(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((HOST, port))
        except OSError:
            return False
    return True


def free_port_offset(tries: int = 50) -> int:
    """An offset (multiple of 10) whose UDP 9001-9004 and TCP 5761-5768 (+ offset) are all free."""
    for _ in range(tries):
        off = 10 * random.randint(1, 99)
        udp = all(_port_free(socket.SOCK_DGRAM, p + off) for p in range(9001, 9005))
        if udp and all(_port_free(socket.SOCK_STREAM, p + off) for p in range(5761, 5769)):
            return off
    raise SitlError("no free SITL port range found")


def _die_with_parent() -> None:
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: the SITL never outlives its owner


_LIVE: "weakref.WeakSet[SitlProcess]" = weakref.WeakSet()


@atexit.register
def _reap_all() -> None:
    for proc in list(_LIVE):
        proc.stop()


class SitlProcess:
    """One SITL process. ``eeprom``: a configured eeprom.bin copied into the run folder before start."""

    def __init__(self, binary: Path | None = None, *, eeprom: Path | None = None, run_dir: Path | None = None,
                 offset: int | None = None) -> None:
        self.binary = Path(binary) if binary else ensure_sitl_binary()
        self._tmp = None if run_dir else tempfile.TemporaryDirectory(prefix="bf-sitl-")
        self.run_dir = Path(run_dir) if run_dir else Path(self._tmp.name)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.eeprom = eeprom
        self.ports = SitlPorts(free_port_offset() if offset is None else offset)
        self.proc: subprocess.Popen | None = None
        self.log_path = self.run_dir / "sitl.log"

    @classmethod
    def configured(cls, config: Path = CONFIG_FILE, **kw) -> "SitlProcess":
        """A started SITL running ``config`` (applied once per binary + config and cached as an eeprom.bin)."""
        binary = ensure_sitl_binary()
        return cls(binary, eeprom=configured_eeprom(binary, config), **kw).start()

    # ---- life cycle ------------------------------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> "SitlProcess":
        if self.eeprom is not None:
            shutil.copyfile(self.eeprom, self.run_dir / "eeprom.bin")
        env = dict(os.environ, BF_SITL_PORT_OFFSET=str(self.ports.offset))
        log = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen([str(self.binary), HOST], cwd=self.run_dir, env=env, stdout=log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         preexec_fn=_die_with_parent)
        finally:
            log.close()
        _LIVE.add(self)
        self._wait_for_uart(timeout)
        return self

    def _wait_for_uart(self, timeout: float) -> None:
        """Until MSP answers on UART1: the TCP port opens (and may reset connections) before init ends."""
        from drone_link.vehicles.betaflight.msp import MspCode
        from drone_link.vehicles.betaflight.msp_client import MspClient, MspPortError

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SitlError(f"SITL exited with {self.proc.returncode} at start-up; log: {self.tail()}")
            try:
                client = MspClient(self.ports.msp_url, timeout=0.3)
                try:
                    client.request(MspCode.API_VERSION)
                    return
                finally:
                    client.close()
            except (MspPortError, OSError):
                time.sleep(0.1)
        self.stop()
        raise SitlError(f"SITL UART1 (TCP {self.ports.uart1}) gave no MSP reply within {timeout:.0f} s; "
                        f"log: {self.tail(600)}")

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_exit(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self) -> None:
        """Terminate, kill after 1 s, and reap. Idempotent."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(1.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        elif proc is not None:
            proc.wait()
        _LIVE.discard(self)

    def close(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def tail(self, n: int = 1500) -> str:
        try:
            return self.log_path.read_bytes()[-n:].decode(errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> "SitlProcess":
        return self if self.alive else self.start()

    def __exit__(self, *exc) -> None:
        self.close()


# ---- headless configuration ---------------------------------------------------------------------------------------

def config_lines(config: Path = CONFIG_FILE) -> list[str]:
    """CLI commands of a config file (``#`` comments and blank lines dropped)."""
    out = []
    for raw in config.read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if line:
            out.append(line)
    return out


def configured_eeprom(binary: Path, config: Path = CONFIG_FILE) -> Path:
    """An eeprom.bin holding ``config``, built once per (binary, config) beside the binary."""
    key = hashlib.sha256(binary.read_bytes()[:1 << 20] + config.read_bytes()).hexdigest()[:12]
    target = binary.parent / f"eeprom-{key}.bin"
    if target.exists():
        return target
    sitl = SitlProcess(binary)
    try:
        sitl.start()
        apply_cli(sitl, config_lines(config))
        src = sitl.run_dir / "eeprom.bin"
        if not src.exists():
            raise SitlError("the SITL saved no eeprom.bin")
        shutil.copyfile(src, target.with_suffix(".part"))
        target.with_suffix(".part").replace(target)
    finally:
        sitl.close()
    return target


def _read_until(sock: socket.socket, marker: bytes, timeout: float) -> bytes:
    buf = b""
    deadline = time.monotonic() + timeout
    while marker not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise SitlError(f"SITL CLI: no {marker!r} within {timeout} s; got {buf[-300:]!r}")
        sock.settimeout(left)
        try:
            chunk = sock.recv(4096)
        except socket.timeout:
            continue
        if not chunk:
            break
        buf += chunk
    return buf


def _enter_cli(sock: socket.socket, timeout: float) -> str:
    """Send a bare '#' (followed at once by a line end it is lost) until the CLI banner comes back: the port
    opens before the firmware's serial task runs."""
    deadline = time.monotonic() + 4 * timeout
    while time.monotonic() < deadline:
        sock.sendall(b"#")
        try:
            return _read_until(sock, b"\n# ", 0.5).decode(errors="replace")
        except SitlError:
            continue
    raise SitlError(f"SITL CLI did not answer '#' within {4 * timeout:.0f} s")


def apply_cli(sitl: SitlProcess, lines: list[str], timeout: float = 3.0) -> str:
    """Enter the CLI on UART1, run ``lines``, ``save`` (the SITL writes eeprom.bin and exits). Returns the
    transcript; raises :class:`SitlError` on any line the CLI rejects."""
    transcript = []
    with socket.create_connection((HOST, sitl.ports.uart1), timeout=timeout) as sock:
        transcript.append(_enter_cli(sock, timeout))
        for line in lines:
            sock.sendall(line.encode() + b"\r\n")
            reply = _read_until(sock, b"\n# ", timeout).decode(errors="replace")
            transcript.append(reply)
            if "###ERROR" in reply or "Invalid" in reply or "ERROR IN" in reply:
                raise SitlError(f"SITL CLI rejected {line!r}: {reply.strip()[-200:]}")
        sock.sendall(b"save\r\n")
        transcript.append(_read_until(sock, b"Rebooting", timeout).decode(errors="replace"))
    if sitl.wait_exit(10.0) is None:
        raise SitlError("SITL did not exit after 'save'")
    return "".join(transcript)


def sitl_available() -> tuple[bool, str]:
    """(True, path) when the patched binary is built or can be built here; (False, why) otherwise."""
    if cached_binary().exists():
        return True, str(cached_binary())
    try:
        return True, str(ensure_sitl_binary(log=lambda m: None))
    except Exception as e:  # noqa: BLE001
        return False, str(e)
