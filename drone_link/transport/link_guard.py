"""Counting what the link's security refused, where this process can observe it.

zenoh enforces the rules (:mod:`drone_link.transport.security`) and drops what they refuse without telling the
application, so two observers count instead:

- :class:`LinkGuard` listens to the session's link events. Every TLS link carries the peer certificate's common
  name (``Link.auth_identifier``); a link whose name is not the peer role (a CA-signed certificate of the wrong
  role) is an *unauthorised session*: the ACL matches it to no subject and drops all its messages.
- :class:`ZenohLogTap` reads zenoh's own log. A handshake that fails (no client certificate, another CA's
  certificate, plain TCP on the TLS port) never becomes a link, so zenoh's warning from ``zenoh_link_tls`` is the
  only trace of it: each one is a *refused handshake*. The tap points file descriptor 1 — where zenoh's Rust
  logger writes — at a pipe, and Python's ``sys.stdout`` at a copy of the old descriptor. It is process-wide and
  meant for the CLI processes (onboard node, ground process), never inside pytest's or uvicorn's own process.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import threading
import time
from collections import Counter, deque
from typing import Callable

import zenoh

from drone_link.transport.security import LinkSecurity

log = logging.getLogger(__name__)
zlog = logging.getLogger("zenoh")

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
# "2026-12-17T11:40:05.842131Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: received fatal alert: ..."
_LINE = re.compile(r"^\S+\s+(?P<level>TRACE|DEBUG|INFO|WARN|ERROR)\s+.*?(?P<target>[a-z_][\w:]*): (?P<text>.*)$")
_LEVELS = {"TRACE": logging.DEBUG, "DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARN": logging.WARNING,
           "ERROR": logging.ERROR}
TAP_LEVEL = "warn,zenoh::net::routing::interceptor::access_control=info"


def handshake_reason(text: str) -> str:
    """A short name for why zenoh's TLS listener refused a handshake."""
    t = text.lower()
    if "no certificates" in t:
        return "no_certificate"
    if any(s in t for s in ("unknownca", "unknownissuer", "badsignature", "invalid peer certificate",
                            "badcertificate", "certificate")):
        return "untrusted_certificate"
    if "corrupt message" in t or "invalidcontenttype" in t:
        return "not_tls"
    return "other"


class ZenohLogTap:
    """zenoh's log lines, parsed, to listeners and to Python logging (logger ``zenoh``). One per process."""

    _instance: "ZenohLogTap | None" = None
    _lock = threading.Lock()

    def __init__(self) -> None:
        self._listeners: list[Callable[[str, str, str], None]] = []
        read_fd, write_fd = os.pipe()
        saved = os.dup(1)
        sys.stdout.flush()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        sys.stdout = os.fdopen(saved, "w", buffering=1)  # Python's prints keep going where they went before
        self._thread = threading.Thread(target=self._read, args=(read_fd,), name="zenoh-log-tap", daemon=True)
        self._thread.start()

    @classmethod
    def install(cls, level: str = TAP_LEVEL) -> "ZenohLogTap":
        """The process's tap (created on the first call; ``RUST_LOG`` overrides ``level``)."""
        with cls._lock:
            if cls._instance is None:
                cls._instance = cls()
                zenoh.init_log_from_env_or(level)
            return cls._instance

    def add_listener(self, fn: Callable[[str, str, str], None]) -> None:
        """``fn(level, target, text)`` for every zenoh log line (on the tap's thread: keep it short)."""
        self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[str, str, str], None]) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    def _read(self, fd: int) -> None:
        # never stop reading: zenoh's threads would block on a full pipe
        with os.fdopen(fd, "rb", buffering=0) as pipe:
            buf = b""
            while True:
                chunk = pipe.read(65536)
                if not chunk:
                    return
                buf += chunk
                *lines, buf = buf.split(b"\n")
                for raw in lines:
                    self._dispatch(_ANSI.sub("", raw.decode("utf-8", "replace")).strip())

    def _dispatch(self, line: str) -> None:
        m = _LINE.match(line)
        if m is None:
            if line:
                zlog.info("%s", line)
            return
        level, target, text = m["level"], m["target"], m["text"]
        # expected with verify_name_on_connect off (see drone_link.transport.security): not worth a warning per connect
        quiet = "Skipping name verification" in text
        zlog.log(logging.DEBUG if quiet else _LEVELS[level], "%s: %s", target, text)
        for fn in list(self._listeners):
            try:
                fn(level, target, text)
            except Exception:  # noqa: BLE001 - a listener's bug must not stop the tap
                log.exception("zenoh log listener failed")


class LinkGuard:
    """Per-session counts of what the link's security refused, plus the sessions it let in.

    Args:
        session: the open zenoh session.
        security: this side's :class:`~drone_link.transport.security.LinkSecurity` (None: a plain loopback link; nothing
            to count but the fact that it is plain).
        tap: a :class:`ZenohLogTap` to count refused handshakes from (None: they are not counted here).
        on_reject: called with a sentence for every refusal (the onboard node turns it into an event).
    """

    RECENT = 8

    def __init__(self, session: zenoh.Session, security: LinkSecurity | None, *, tap: ZenohLogTap | None = None,
                 on_reject: Callable[[str], None] | None = None) -> None:
        self.security = security
        self.tls_refused: Counter[str] = Counter()
        self.unauthorised: Counter[str] = Counter()
        self.authorised_sessions = 0
        self.recent: deque[tuple[float, str]] = deque(maxlen=self.RECENT)
        self._on_reject = on_reject
        self._tap = tap
        self._listener = None
        if security is not None:
            self._listener = session.info.declare_link_events_listener(self._on_link, history=True)
            if tap is not None:
                tap.add_listener(self._on_log)

    @property
    def rejected(self) -> int:
        return sum(self.tls_refused.values()) + sum(self.unauthorised.values())

    def _reject(self, text: str) -> None:
        self.recent.append((time.time(), text))
        log.warning("link security: %s", text)
        if self._on_reject is not None:
            self._on_reject(text)

    def _on_link(self, event) -> None:
        if event.kind != zenoh.SampleKind.PUT:
            return
        name = event.link.auth_identifier
        if name in self.security.peer_cns:
            self.authorised_sessions += 1
            return
        self.unauthorised[str(name)] += 1
        self._reject(f"session from {event.link.dst} with certificate name {name!r} is not an allowed peer "
                     f"({', '.join(self.security.peer_cns)}): access control drops all its messages")

    def _on_log(self, level: str, target: str, text: str) -> None:
        if level in ("WARN", "ERROR") and target.startswith("zenoh_link_tls::unicast"):
            reason = handshake_reason(text)
            self.tls_refused[reason] += 1
            self._reject(f"TLS handshake refused ({reason}): {text.split('. Hint:')[0]}")

    def as_dict(self) -> dict:
        if self.security is None:
            return {"tls": False, "note": "plain loopback link: reachable from this machine only"}
        return {"tls": True, "identity": self.security.own_cn, "allowed_peers": list(self.security.peer_cns),
                "rejected": self.rejected, "tls_refused": sum(self.tls_refused.values()),
                "tls_refused_by_reason": dict(self.tls_refused), "handshakes_counted": self._tap is not None,
                "unauthorised_sessions": sum(self.unauthorised.values()),
                "unauthorised_by_name": dict(self.unauthorised), "authorised_sessions": self.authorised_sessions,
                "recent": [{"t": round(t, 3), "text": s} for t, s in self.recent]}

    def close(self) -> None:
        if self._listener is not None:
            try:
                self._listener.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._listener = None
        if self._tap is not None:
            self._tap.remove_listener(self._on_log)
