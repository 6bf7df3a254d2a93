"""zenoh session configuration shared by the ground and onboard sides.

- peer mode, explicit endpoints (``--listen`` / ``--connect``), multicast scouting OFF by default so tests,
  benchmarks and other engineers' processes on the same machine never discover each other;
- or, for a fleet, ``mode="client"``: the session connects to a zenoh router (``agentic-diffusion router``,
  :mod:`drone_link.transport.router`) and talks through it only; with security its ACL names the router's
  certificate as the one peer (:meth:`~drone_link.transport.security.LinkSecurity.through_router`). The router
  itself is ``mode="router"`` (built by :func:`drone_link.transport.router.router_config`);
- link lease ``LEASE_MS`` (0.9 s ≈ 1 s) with 4 keep-alives per lease: a silent peer (frozen, cable cut) is
  declared gone after one lease, which drops its liveliness token on the other side;
- QoS per stream: references are REAL_TIME priority, express (no batching) and DROP on congestion; state and
  are INTERACTIVE_HIGH, express, DROP (a newer one follows); events are DATA_HIGH, express, BLOCK (each one
  matters); commands and paths are queries, answered by the node;
- security (``security=``, :mod:`drone_link.transport.security`): mutual TLS + access control, TLS endpoints only;
  without it only loopback endpoints are accepted (:func:`drone_link.transport.security.check_endpoints`).
"""

from __future__ import annotations

import json
import socket
from contextlib import contextmanager

import zenoh

from drone_link.transport.security import LinkSecurity, check_endpoints

MODES = ("peer", "client", "router")
TX_QUEUE_BATCHES = 16
LEASE_MS = 900  # ≈ 1 s; a little under so that a silent peer is noticed within 1 s
KEEP_ALIVE = 4


class LinkConfigError(ValueError):
    """A zenoh endpoint or configuration that cannot be used."""


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and the embedded default)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int | None = None) -> str:
    return f"tcp/127.0.0.1:{port or free_tcp_port()}"


def make_config(*, listen: list[str] | None = None, connect: list[str] | None = None,
                lease_ms: int = LEASE_MS, multicast_scouting: bool = False,
                security: LinkSecurity | None = None, mode: str = "peer") -> zenoh.Config:
    """A zenoh config, peer mode unless ``mode`` says otherwise. Endpoints look like ``tcp/127.0.0.1:7447`` or,
    with ``security``, ``tls/192.168.1.20:7447``.

    ``mode="client"``: connect to a fleet's router (``connect`` = the router's endpoints, no ``listen``); opening
    the session waits until the router answers. ``mode="router"``: the router's own config (``security`` is then
    a :class:`drone_link.transport.router.RouterSecurity`; use :func:`drone_link.transport.router.router_config`).
    Raises :class:`LinkConfigError` (bad endpoint or mode),
    :class:`~drone_link.transport.security.InsecureLinkError` (plain beyond loopback) or
    :class:`~drone_link.transport.certs.CertificateError` (unusable certificate files)."""
    for ep in (listen or []) + (connect or []):
        if not isinstance(ep, str) or "/" not in ep:
            raise LinkConfigError(f"zenoh endpoint {ep!r} is not valid; write it as 'tcp/HOST:PORT'")
    _check_mode(mode, listen or [], connect or [])
    check_endpoints(listen or [], connect or [], security)
    if security is not None:
        if mode == "client":
            security = security.through_router()
        security.check()
    cfg = zenoh.Config()
    try:
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
        cfg.insert_json5("transport/link/tx/lease", json.dumps(int(lease_ms)))
        cfg.insert_json5("transport/link/tx/keep_alive", json.dumps(KEEP_ALIVE))
        # deeper transmit queues for the real-time and state priorities (default 2 batches): express messages
        # take one batch each, so 2 would drop the third reference of a 30 ms scheduling stall. Still DROP
        # when full; a reference that arrives too late is rejected as stale by the receiver.
        cfg.insert_json5("transport/link/tx/queue/size/real_time", json.dumps(TX_QUEUE_BATCHES))
        cfg.insert_json5("transport/link/tx/queue/size/interactive_high", json.dumps(TX_QUEUE_BATCHES))
        # keep trying a peer that is not up yet (the onboard node may start after the ground, or reboot)
        cfg.insert_json5("connect/timeout_ms", json.dumps(-1))
        cfg.insert_json5("connect/exit_on_failure", json.dumps(False))
        if security is not None:
            _insert_security(cfg, security)
    except zenoh.ZError as e:  # pragma: no cover - only with an incompatible zenoh
        raise LinkConfigError(f"zenoh rejected the link configuration: {e}") from e
    return cfg


def _check_mode(mode: str, listen: list[str], connect: list[str]) -> None:
    if mode not in MODES:
        raise LinkConfigError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
    if mode == "client" and (listen or not connect):
        raise LinkConfigError("a client session connects to a router and listens on nothing: give the router's "
                              "endpoint as connect=['tls/ROUTER_IP:7447'] and no listen endpoint")
    if mode == "router" and not listen:
        raise LinkConfigError("a router needs an endpoint to listen on, e.g. tls/0.0.0.0:7447")


def _insert_security(cfg: zenoh.Config, security: LinkSecurity) -> None:
    # TLS is the only protocol this session may use: a tcp/ endpoint cannot slip in beside it
    cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    cfg.insert_json5("transport/link/tls", json.dumps(security.tls_config()))
    cfg.insert_json5("access_control", json.dumps(security.acl_config()))


def enable_realtime(priority: int = 20, *, thread_only: bool = False) -> str:
    """SCHED_FIFO ``priority`` for this process's threads, or (``thread_only``) for the calling thread alone.

    Process-wide (call it before opening the session): every thread started later inherits it, zenoh's included
    — on a 2-core machine busy with other work that starves zenoh's own threads, whose work the control loop
    waits on (measured in ``bench link``). Thread-only: call it on the control thread after the session is open;
    zenoh's threads keep normal scheduling. Needs root or CAP_SYS_NICE; returns a sentence saying what
    happened, never raises.
    """
    import os
    import threading

    target = threading.get_native_id() if thread_only else 0
    what = "this thread" if thread_only else "the process"
    try:
        os.sched_setscheduler(target, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO priority {priority} ({what})"
    except (AttributeError, PermissionError, OSError) as e:
        return f"real-time scheduling not available for {what} ({e}); running with normal priority"


REALTIME_MODES = ("off", "thread", "process")
# what ``onboard --realtime`` means without a mode: picked from bench link's rows (docs/link.md)
REALTIME_DEFAULT = "process"


@contextmanager
def realtime_thread(priority: int):
    """SCHED_FIFO ``priority`` for this thread while the block runs, where permitted; threads started inside it
    (a client's reference stream, zenoh's runtime when it is the process's first session) keep it. Yields
    :func:`enable_realtime`'s sentence; the thread's own policy is restored after."""
    import os

    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
    except (AttributeError, OSError):
        before = None
    said = enable_realtime(priority)
    try:
        yield said
    finally:
        if before is not None and said.startswith("SCHED_FIFO"):
            os.sched_setscheduler(0, before[0], before[1])


def open_session(*, listen: list[str] | None = None, connect: list[str] | None = None,
                 lease_ms: int = LEASE_MS, security: LinkSecurity | None = None, mode: str = "peer") -> zenoh.Session:
    """A session of :func:`make_config`'s configuration (peer to peer unless ``mode="client"``: through a router)."""
    cfg = make_config(listen=listen, connect=connect, lease_ms=lease_ms, security=security, mode=mode)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        raise LinkConfigError(f"could not open a zenoh {mode} session (listen={listen}, connect={connect}): {e}; "
                              "check that the port is free and the address is right") from e


def router_client(router: str, security: LinkSecurity | None, *, listen: list[str], connect: list[str]) -> dict:
    """``open_session`` keyword arguments for a client of a fleet's router at ``router`` (the CLIs' ``--router``);
    ValueError when ``listen``/``connect`` are given too: in a fleet a session talks through the router only."""
    if listen or connect:
        raise ValueError("--router replaces --listen/--connect: in a fleet every session talks through the router only")
    return dict(listen=[], connect=[router], mode="client",
                security=security.through_router() if security is not None else None)


def direct_callback(fn):
    """``fn`` as a subscriber handler that runs on the zenoh thread that received the sample.

    zenoh-python's default hands every sample to a Python thread of its own first: one thread wake-up and GIL
    hand-over per message, which is most of the link's overhead over its transport at 100 Hz (and several
    hundred states per second on the simulated clock). For the 100 Hz streams (references, states), whose
    callbacks only decode, check and hand the message over (or publish with DROP congestion control, which
    never blocks), the direct call is safe; a callback that may block must keep the default."""
    return zenoh.handlers.Callback(fn, indirect=False)


# QoS of each stream (keyword arguments for declare_publisher).
REF_QOS = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP)
STATE_QOS = dict(priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                 congestion_control=zenoh.CongestionControl.DROP)
EVENT_QOS = dict(priority=zenoh.Priority.DATA_HIGH, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
