"""Benchmark of the zenoh drone link: round trip, delivery, loss detection, simulated-clock speed.

    agentic-diffusion bench link [--json FILE] [--duration S] [--trials N]

1. Round trip. This process plays the ground and streams references at 100 Hz for ``--duration`` s; a peer
   process plays the onboard side and answers each one at once with a state message that echoes the
   reference's sequence number and stamp (same wire format, same validation, same QoS as the real node). RTT =
   arrival of the echo − the stamp (both sides read the same monotonic clock). Delivery = echoes received /
   references sent. Three runs side by side: zenoh's default QoS (baseline), the link's QoS (REAL_TIME
   priority, express, drop, deeper real-time queue), and the link's QoS with both processes under SCHED_FIFO
   (how the onboard node is meant to run on its own computer; here the machine is shared with everyone's jobs).
2. Loss detection (``--trials`` fresh peers each):
   - silent loss: the peer is SIGSTOPped. Two detectors, as on the onboard node: the stream watchdog (no message
     for 0.5 s → hold) and the liveliness token (dropped when the peer's lease expires, 0.9 s);
     ``silent_loss_detect_s`` is the first of the two (the failsafe acts on whichever fires first) and
     ``silent_loss_lease_detect_s`` the liveliness alone;
   - kill -9: the peer is SIGKILLed (the kernel closes its socket);
   - clean loss: the peer closes its session (SIGTERM handler) → its liveliness token goes.
   Times run from the signal to the detection in this process; the worst trial is reported.
3. Plain vs TLS (skip with ``--no-tls``): the same round trip with the deployment's topology (the peer — the
   onboard side — listens, this process connects), a plain TCP link and a mutual TLS + access control link up
   at the same time and streamed in alternating ``--tls-chunk`` s chunks for ``--duration`` s each, so both
   see the same machine load (the median of the per-chunk p99s is reported beside the pooled p99).
   Then an attack phase of ``ATTACK_S`` per link: while the ground streams, four intruder sessions
   (:mod:`bench.intruders`) publish references for leg 666 at the peer's endpoint; the peer echoes whatever
   reaches it, so ``intruder_messages_delivered`` counts echoes of leg 666 (TLS; must be 0) beside
   ``plain_intruder_messages_delivered`` (the same attack on the plain link). Loss detection is rerun over TLS
   (``--tls-trials`` per kind).
4. Simulated clock: a 3 m leg flown through the whole link (in-process node) against the same NMPC and plant
   stepped directly, in simulated seconds per wall second and per CPU second.

Writes JSON (``{"metrics": ..., "link": ..., "loss_trials": ...}``) to ``bench/results/link.json`` by default and
prints a table. The machine's load is recorded with the results.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.intruders import INTRUDER_LEG

RESULTS = Path(__file__).resolve().parent / "results" / "link.json"
REPO = Path(__file__).resolve().parents[1]
WATCHDOG_S = 0.5
ATTACK_S = 5.0  # intruder phase per link kind [s]
WARMUP_S = 2.0  # plain/TLS: streamed on both links before measuring


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=RESULTS, help=f"output JSON (default {RESULTS})")
    parser.add_argument("--duration", type=float, default=15.0, help="round-trip phase length per setting [s]")
    parser.add_argument("--rate", type=float, default=100.0, help="reference rate [Hz]")
    parser.add_argument("--trials", type=int, default=5, help="loss-detection trials per kind")
    parser.add_argument("--no-baseline", action="store_true", help="skip the default-QoS baseline run")
    parser.add_argument("--no-realtime", action="store_true",
                        help="skip the round trip under SCHED_FIFO (the onboard deployment setting)")
    parser.add_argument("--no-sim-speed", action="store_true", help="skip the simulated-clock leg")
    parser.add_argument("--no-tls", action="store_true", help="skip the plain-vs-TLS comparison")
    parser.add_argument("--tls-chunk", type=float, default=2.0, help="plain/TLS alternation period [s]")
    parser.add_argument("--tls-trials", type=int, default=2, help="loss-detection trials per kind over TLS")
    # internal: the echo peer and the real-time round-trip child
    parser.add_argument("--quick", action="store_true",
                        help="5 s per round-trip row, 1 loss trial per kind, no TLS comparison (a smoke run)")
    parser.add_argument("--echo-peer", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--realtime-thread", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--rtt-phase", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--tls-phase", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--realtime", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--connect", default="", help=argparse.SUPPRESS)
    parser.add_argument("--listen", default="", help=argparse.SUPPRESS)
    parser.add_argument("--certs", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--drone-id", default="bench", help=argparse.SUPPRESS)
    parser.add_argument("--qos", default="link", help=argparse.SUPPRESS)


def _qos(kind: str):
    from drone_link.transport.session import REF_QOS, STATE_QOS

    if kind == "link":
        return REF_QOS, STATE_QOS
    return {}, {}  # zenoh's defaults: DATA priority, batched, DROP


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


# ---- the peer (onboard side) --------------------------------------------------------------------------------------

RAW_REF_BYTES = 35     # a REF message on the wire (header 22 + body 9 + CRC 4)
RAW_STATE_BYTES = 166  # a STATE message (header 22 + body 140 + CRC 4)
_RAW = struct.Struct("<Id")  # the bare echo's payload starts with (seq, stamp); the rest is padding


def run_echo_peer(args) -> int:
    """The onboard side of the round trip. Link rows: decode and validate the reference, answer with a STATE
    message (the node's wire format and QoS). ``--raw``: bare zenoh-python, the first 12 bytes echoed in a payload
    of a STATE's size, no codec, no validation. ``--realtime``: the whole process under SCHED_FIFO (before the
    session: zenoh's threads inherit it); ``--realtime-thread``: the callback hands each reference to one
    control thread, which alone runs under SCHED_FIFO and answers — the onboard node's structure."""
    from drone_link.transport.security import LinkSecurity
    from drone_link.transport.session import direct_callback, enable_realtime, open_session
    from drone_link.wire.keys import Keys
    from drone_link.wire.messages import Encoder, MessageError, Mode, MsgType, StateFlags, StateMsg, decode

    if args.realtime:
        enable_realtime()  # before the session: zenoh's threads inherit the policy
    keys = Keys(args.drone_id)
    security = LinkSecurity.from_dir(args.certs, "onboard", args.drone_id) if args.certs else None
    session = (open_session(listen=[args.listen], security=security) if args.listen
               else open_session(connect=[args.connect], security=security))
    _, state_qos = _qos(args.qos)
    pub = session.declare_publisher(keys.state, **state_qos)
    enc = Encoder()
    x = np.zeros(13)
    x[6] = 1.0
    pad = bytes(RAW_STATE_BYTES - _RAW.size)

    def answer(payload: bytes) -> None:
        if args.raw:
            pub.put(payload[: _RAW.size] + pad)
            return
        try:
            msg = decode(payload, MsgType.REF)
        except MessageError:
            return
        body = StateMsg(t=time.monotonic(), x=x, mode=Mode.TRACK, flags=StateFlags.AIRBORNE, leg_id=msg.body.leg_id,
                        progress=0.0, ref_seq=msg.header.seq, ref_stamp=msg.header.stamp, solve_ms=0.0)
        pub.put(enc.encode(body, body.t))

    handoff = _ControlThread(answer) if args.realtime_thread else None
    on_ref = (lambda sample: handoff.hand(sample.payload.to_bytes())) if handoff else (
        lambda sample: answer(sample.payload.to_bytes()))
    sub = session.declare_subscriber(keys.ref, direct_callback(on_ref))
    token = session.liveliness().declare_token(keys.alive_onboard)
    done = threading.Event()

    def _term(signum, frame):  # a clean exit: undeclare and close, the ground sees the token go at once
        done.set()

    signal.signal(signal.SIGTERM, _term)
    print("ready", flush=True)
    while not done.wait(0.05):
        pass
    if handoff is not None:
        handoff.stop()
    token.undeclare()
    sub.undeclare()
    session.close()
    return 0


class _ControlThread:
    """One thread that answers each reference handed to it, under SCHED_FIFO for itself alone (the onboard
    node's control loop: zenoh's callback wakes it, it does the work)."""

    def __init__(self, answer) -> None:
        from drone_link.transport.session import enable_realtime

        self._answer = answer
        self._pending: list[bytes] = []
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.scheduling = ""
        self._thread = threading.Thread(target=self._run, args=(enable_realtime,), name="control", daemon=True)
        self._thread.start()

    def hand(self, payload: bytes) -> None:
        with self._lock:
            self._pending.append(payload)
        self._wake.set()

    def _run(self, enable_realtime) -> None:
        self.scheduling = enable_realtime(thread_only=True)
        while not self._stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            with self._lock:
                batch, self._pending = self._pending, []
            for payload in batch:
                self._answer(payload)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(1.0)


def _spawn_peer(endpoint: str, drone_id: str, qos: str, realtime: bool = False, *, listen: bool = False,
                certs: Path | None = None, raw: bool = False, realtime_thread: bool = False) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "server.cli", "bench", "link", "--echo-peer", "--listen" if listen else "--connect",
           endpoint, "--drone-id", drone_id, "--qos", qos] + (["--realtime"] if realtime else [])
    cmd += (["--raw"] if raw else []) + (["--realtime-thread"] if realtime_thread else [])
    cmd += ["--certs", str(certs)] if certs is not None else []
    return subprocess.Popen(cmd, cwd=str(REPO), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)


# ---- the ground side ----------------------------------------------------------------------------------------------

class Ground:
    """Streams references, collects echoes, watches the peer's liveliness token."""

    def __init__(self, drone_id: str, qos: str, *, connect: str | None = None, certs: Path | None = None,
                 raw: bool = False) -> None:
        import zenoh

        from drone_link.transport.security import LinkSecurity
        from drone_link.transport.session import direct_callback, loopback_endpoint, open_session
        from drone_link.wire.keys import Keys
        from drone_link.wire.messages import Encoder

        self.raw = raw  # bare zenoh: (seq, stamp) + padding to a REF's size, echoed without codec or checks
        self._raw_seq = 0
        self._raw_pad = bytes(RAW_REF_BYTES - _RAW.size)
        self.zenoh = zenoh
        self.keys = Keys(drone_id)
        security = LinkSecurity.from_dir(certs, "ground", drone_id) if certs is not None else None
        self.endpoint = connect or loopback_endpoint()
        self.session = (open_session(connect=[connect], security=security) if connect
                        else open_session(listen=[self.endpoint]))
        ref_qos, _ = _qos(qos)
        self.pub = self.session.declare_publisher(self.keys.ref, **ref_qos)
        self.enc = Encoder()
        self.rtts: dict[int, float] = {}
        self.last_rx = 0.0
        self.intruder_echoes = 0
        self.alive = threading.Event()
        self.gone_at: float | None = None
        self._gone = threading.Event()
        self.sub = self.session.declare_subscriber(self.keys.state, direct_callback(
            self._on_raw_state if raw else self._on_state))
        self.live = self.session.liveliness().declare_subscriber(self.keys.alive_onboard, self._on_alive, history=True)

    def _on_state(self, sample) -> None:
        from drone_link.wire.messages import MessageError, MsgType, decode

        now = time.monotonic()
        try:
            msg = decode(sample.payload.to_bytes(), MsgType.STATE)
        except MessageError:
            return
        if msg.body.leg_id == INTRUDER_LEG:  # an intruder's reference reached the peer
            self.intruder_echoes += 1
            return
        self.last_rx = now
        self.rtts.setdefault(msg.body.ref_seq, now - msg.body.ref_stamp)

    def _on_raw_state(self, sample) -> None:
        now = time.monotonic()
        seq, stamp = _RAW.unpack_from(sample.payload.to_bytes())
        self.last_rx = now
        self.rtts.setdefault(seq, now - stamp)

    def _on_alive(self, sample) -> None:
        if sample.kind == self.zenoh.SampleKind.PUT:
            self.gone_at = None
            self._gone.clear()
            self.alive.set()
        else:
            self.gone_at = time.monotonic()
            self._gone.set()
            self.alive.clear()

    def send(self, leg_id: int = 1) -> int:
        """Publish one reference; returns its sequence number."""
        from drone_link.wire.messages import MsgType, RefFlags, RefMsg

        if self.raw:
            self._raw_seq += 1
            self.pub.put(_RAW.pack(self._raw_seq, time.monotonic()) + self._raw_pad)
            return self._raw_seq
        self.pub.put(self.enc.encode(RefMsg(leg_id, 1.0, RefFlags.FOLLOW), time.monotonic()))
        return self.enc.last_seq(MsgType.REF)

    def close(self) -> None:
        self.session.close()


def _start(drone_id: str, qos: str, realtime: bool = False, link: str = "", *, raw: bool = False,
           realtime_thread: bool = False) -> tuple[Ground, subprocess.Popen]:
    """A ground and its echo peer. ``link`` '' : the ground listens (the first rows); 'plain' / TLS certificate
    folder: the peer listens on a loopback port as the onboard node does, plain or with mutual TLS."""
    if link:
        from drone_link.transport.session import free_tcp_port

        certs = None if link == "plain" else Path(link)
        ep = f"{'tcp' if certs is None else 'tls'}/127.0.0.1:{free_tcp_port()}"
        p = _spawn_peer(ep, drone_id, qos, realtime, listen=True, certs=certs)
        g = Ground(drone_id, qos, connect=ep, certs=certs)
    else:
        g = Ground(drone_id, qos, raw=raw)
        p = _spawn_peer(g.endpoint, drone_id, qos, realtime, raw=raw, realtime_thread=realtime_thread)
    if not g.alive.wait(30):
        p.kill()
        raise RuntimeError(f"echo peer did not come up: {p.stderr.read() if p.poll() is not None else ''}")
    t_end = time.monotonic() + 10  # until echoes flow
    while time.monotonic() < t_end:
        g.send(0)
        time.sleep(0.02)
        if g.rtts:
            break
    g.rtts.clear()
    return g, p


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            p.send_signal(signal.SIGCONT)
        except ProcessLookupError:
            pass
        p.kill()
    p.wait(5)


def _send_for(g: Ground, duration: float, rate: float, label: str = "", quiet: bool = True) -> list[int]:
    """References at ``rate`` for ``duration`` s; their sequence numbers (echoes land in ``g.rtts``)."""
    from tqdm import tqdm

    period = 1.0 / rate
    sent: list[int] = []
    t_next = time.monotonic()
    for _ in tqdm(range(int(round(duration * rate))), desc=label, unit="ref", mininterval=2.0, leave=False,
                  disable=quiet):
        sent.append(g.send(1))
        t_next += period
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
    return sent


def _rtts(g: Ground, seqs: list[int]) -> np.ndarray:
    return np.array([g.rtts[s] for s in seqs if s in g.rtts]) * 1e3


def _rtt_stats(sent: int, rtt: np.ndarray) -> dict:
    return {"sent": sent, "echoed": int(len(rtt)), "delivery_rate": len(rtt) / sent,
            "rtt_ms_p50": float(np.percentile(rtt, 50)), "rtt_ms_p90": float(np.percentile(rtt, 90)),
            "rtt_ms_p99": float(np.percentile(rtt, 99)), "rtt_ms_max": float(rtt.max()),
            "rtt_ms_mean": float(rtt.mean())}


def round_trip(duration: float, rate: float, qos: str, drone_id: str, realtime: bool = False, *,
               raw: bool = False, realtime_thread: bool = False) -> dict:
    """One round-trip row. ``raw``: bare zenoh-python put/echo (same loopback, payload sizes and QoS, no codec);
    ``realtime_thread``: this process's sending thread and the peer's control thread alone under SCHED_FIFO."""
    from drone_link.transport.session import enable_realtime

    g, p = _start(drone_id, qos, realtime, raw=raw, realtime_thread=realtime_thread)
    scheduling = enable_realtime(thread_only=True) if realtime_thread else None
    try:
        label = f"round trip ({'bare zenoh' if raw else qos + ' QoS'}{', SCHED_FIFO' if realtime else ''}" \
                f"{', SCHED_FIFO control thread' if realtime_thread else ''})"
        seqs = _send_for(g, duration, rate, label, quiet=realtime)
        time.sleep(0.3)  # the last echoes
        out = {"qos": qos, "raw": raw, "realtime": realtime, "realtime_thread": realtime_thread,
               **_rtt_stats(len(seqs), _rtts(g, seqs))}
        if scheduling is not None:
            out["scheduling"] = scheduling
        return out
    finally:
        if realtime_thread:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_OTHER, os.sched_param(0))
        _stop(p)
        g.close()


def tls_comparison(duration: float, rate: float, chunk_s: float, trials: int, drone_id: str,
                   realtime: bool = False) -> dict:
    """Plain vs mutual TLS + ACL: both links up at once, warmed up, streamed in alternating ``chunk_s`` chunks (so
    both see the same machine load), then the same intruder attack on each; then loss trials over TLS."""
    import tempfile

    from bench.intruders import make_intruder_certs
    from drone_link.transport.certs import init_keys

    ids = {"plain": drone_id + "p", "tls": drone_id + "s"}
    with tempfile.TemporaryDirectory(prefix="ad_bench_keys_") as tmp:
        link_dir = init_keys(Path(tmp) / "link", [ids["tls"]])["ca"].parent
        intruder_dir = make_intruder_certs(link_dir, Path(tmp) / "intruders")
        dirs = {"plain": None, "tls": link_dir}
        links = {k: _start(ids[k], "link", realtime, link="plain" if d is None else str(d)) for k, d in dirs.items()}
        try:
            grounds = {k: g for k, (g, _) in links.items()}
            _alternate(grounds, WARMUP_S, rate, WARMUP_S / 2, quiet=True)  # not measured: both links settle
            chunks = _alternate(grounds, duration, rate, chunk_s, quiet=realtime)
            attack = {k: _attack(links[k][0], dirs[k], intruder_dir, rate) for k in dirs}
            time.sleep(0.3)  # the last echoes
            rows = {k: _comparison_row(k, links[k][0], chunks[k], attack[k]) for k in dirs}
        finally:
            for g, p in links.values():
                _stop(p)
                g.close()
        loss = {kind: [loss_trial(kind, ids["tls"], link=str(link_dir)) for _ in range(trials)]
                for kind in ("silent", "kill9", "clean")}
    return {"plain": rows["plain"], "tls": rows["tls"], "tls_loss_trials": loss, "realtime": realtime,
            "tls_p99_over_plain": rows["tls"]["rtt_ms_p99"] / rows["plain"]["rtt_ms_p99"]}


def tls_comparison_realtime(duration: float, rate: float, chunk_s: float, drone_id: str) -> dict:
    """:func:`tls_comparison` (no loss trials) in a child process whose threads and peers run under SCHED_FIFO."""
    out = subprocess.run([sys.executable, "-m", "server.cli", "bench", "link", "--tls-phase", "--duration",
                          str(duration), "--rate", str(rate), "--tls-chunk", str(chunk_s), "--drone-id", drone_id],
                         cwd=str(REPO), env=_env(), capture_output=True, text=True, timeout=2 * duration + 180)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {"error": out.stderr[-2000:]}


def _alternate(grounds: dict[str, Ground], duration: float, rate: float, chunk_s: float,
               quiet: bool = False) -> dict[str, list]:
    """{kind: [sequence numbers of each chunk]}; which link goes first alternates from chunk to chunk."""
    from tqdm import tqdm

    kinds = list(grounds)
    chunks: dict[str, list] = {k: [] for k in kinds}
    for i in tqdm(range(max(1, int(round(duration / chunk_s)))), desc="round trip, plain/TLS", unit="chunk",
                  leave=False, disable=quiet):
        for k in (kinds if i % 2 == 0 else kinds[::-1]):
            chunks[k].append(_send_for(grounds[k], chunk_s, rate))
    return chunks


def _attack(g: Ground, link_dir: Path | None, intruder_dir: Path, rate: float) -> dict:
    """``ATTACK_S`` of references while the four intruders send at the peer's endpoint (plain: as plain sessions)."""
    from bench.intruders import KINDS, Intruder, intruder_config

    host_port = g.endpoint.partition("/")[2]
    intruders = [Intruder(intruder_config(k, host_port, link_dir, intruder_dir), g.keys, commands=False).start()
                 for k in KINDS]
    try:
        time.sleep(1.0)  # let them connect (or be refused)
        seqs = _send_for(g, ATTACK_S, rate)
    finally:
        for it in intruders:
            it.stop()
    return {"seqs": seqs, "intruder_sent": sum(it.sent for it in intruders)}


def _comparison_row(kind: str, g: Ground, chunks: list[list[int]], attack: dict) -> dict:
    seqs = [s for c in chunks for s in c]
    chunk_p99 = [float(np.percentile(r, 99)) for r in (_rtts(g, c) for c in chunks) if len(r)]
    return {"link": kind, "chunks": len(chunks), **_rtt_stats(len(seqs), _rtts(g, seqs)),
            "chunk_p99_ms_median": float(np.median(chunk_p99)), "chunk_p99_ms": [round(v, 3) for v in chunk_p99],
            "intruder_messages_sent": attack["intruder_sent"], "intruder_messages_delivered": g.intruder_echoes,
            "delivery_rate_under_attack": len(_rtts(g, attack["seqs"])) / len(attack["seqs"])}


def round_trip_realtime(duration: float, rate: float, drone_id: str) -> dict:
    """The round trip in a child process whose threads (and its peer's) run under SCHED_FIFO."""
    out = subprocess.run([sys.executable, "-m", "server.cli", "bench", "link", "--rtt-phase", "--duration",
                          str(duration), "--rate", str(rate), "--qos", "link", "--drone-id", drone_id],
                         cwd=str(REPO), env=_env(), capture_output=True, text=True, timeout=duration + 120)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {"error": out.stderr[-2000:]}


def loss_trial(kind: str, drone_id: str, link: str = "") -> dict:
    """One loss: 'silent' (SIGSTOP), 'kill9' (SIGKILL) or 'clean' (SIGTERM → session closed); ``link``: as
    :func:`_start`."""
    g, p = _start(drone_id, "link", link=link)
    stop_stream = threading.Event()

    def stream():  # references keep flowing, as the ground's stream does
        while not stop_stream.is_set():
            g.send(1)
            time.sleep(0.01)

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    try:
        time.sleep(0.5)
        sig = {"silent": signal.SIGSTOP, "kill9": signal.SIGKILL, "clean": signal.SIGTERM}[kind]
        t0 = time.monotonic()
        os.kill(p.pid, sig)
        watchdog_at = None
        deadline = t0 + 5.0
        while time.monotonic() < deadline:
            now = time.monotonic()
            if watchdog_at is None and now - g.last_rx > WATCHDOG_S:
                watchdog_at = g.last_rx + WATCHDOG_S  # when the age crossed the threshold
            if g.gone_at is not None and (watchdog_at is not None or kind != "silent"):
                break
            time.sleep(0.001)
        gone = g.gone_at
        out = {"kind": kind, "liveliness_s": None if gone is None else gone - t0,
               "watchdog_s": None if watchdog_at is None else watchdog_at - t0}
        dets = [v for v in (out["liveliness_s"], out["watchdog_s"]) if v is not None]
        out["detect_s"] = min(dets) if dets else math.inf
        return out
    finally:
        stop_stream.set()
        th.join(1)
        _stop(p)
        g.close()


# ---- simulated clock -----------------------------------------------------------------------------------------------

def sim_speed(seed: int = 0, repeats: int = 3) -> dict:
    """A 3 m leg on the simulated clock through the whole link (in-process node, zenoh), against the same NMPC
    and plant stepped directly (no link, no node), alternated ``repeats`` times. Speed-up = simulated seconds
    per wall second, and per CPU second of this process (all threads) — the latter barely moves with the load
    other users put on the machine."""
    from control.closed_loop import run_closed_loop
    from control.quadrotor import QuadrotorParams, hover_state
    from drone_link.onboard.executive import OnboardConfig, build_controller
    from drone_link.simulated.drones import start_sim_drone
    from sim.vehicle import PlantConfig, SimulatedQuadrotor
    from world.scene import Scene

    a, b = np.array([-1.05, -1.05, 1.0]), np.array([1.05, 1.05, 1.0])
    params = QuadrotorParams()
    runs = []
    for r in range(repeats):
        h = start_sim_drone(Scene(), a, drone_id=f"speed{os.getpid()}x{r}", clock="sim", seed=seed + r)
        try:
            w0, c0 = time.perf_counter(), time.process_time()
            res = h.client.fly_path(np.stack([a, b]), timeout_s=30)
            w1, c1 = time.perf_counter(), time.process_time()
        finally:
            h.stop()
        ctrl = build_controller(params, OnboardConfig())
        ctrl.set_path(np.stack([a, b]))
        plant = SimulatedQuadrotor(params, PlantConfig(rate_hz=500.0), seed + r)
        plant.reset(hover_state(tuple(a)))
        w2, c2 = time.perf_counter(), time.process_time()
        loop = run_closed_loop(ctrl, plant, period=0.01, t_end=30.0,
                               done=lambda t, x: np.linalg.norm(x[:3] - b) < 0.15 and np.linalg.norm(x[3:6]) < 0.3)
        w3, c3 = time.perf_counter(), time.process_time()
        d_sim = float(loop.t[-1])
        runs.append({"status": res.status, "sim_s": res.sim_s, "wall_s": w1 - w0, "cpu_s": c1 - c0,
                     "speedup_wall": res.sim_s / (w1 - w0), "speedup_cpu": res.sim_s / (c1 - c0),
                     "direct_sim_s": d_sim, "direct_speedup_wall": d_sim / (w3 - w2),
                     "direct_speedup_cpu": d_sim / (c3 - c2), "nmpc_solve_ms_median": float(np.median(loop.solve_ms))})

    def med(k):
        return float(np.median([r[k] for r in runs]))

    return {"leg_m": float(np.linalg.norm(b - a)), "repeats": repeats, "statuses": [r["status"] for r in runs],
            "speedup": med("speedup_wall"), "speedup_cpu": med("speedup_cpu"),
            "direct_speedup": med("direct_speedup_wall"), "direct_speedup_cpu": med("direct_speedup_cpu"),
            "nmpc_solve_ms_median": med("nmpc_solve_ms_median"),
            "link_cpu_ms_per_step": 1e3 * (1 / med("speedup_cpu") - 1 / med("direct_speedup_cpu")) * 0.01,
            "runs": runs}


# ---- main ------------------------------------------------------------------------------------------------------------

def run(args: argparse.Namespace) -> int:
    if args.echo_peer:
        return run_echo_peer(args)
    if args.rtt_phase:
        from drone_link.transport.session import enable_realtime

        how = enable_realtime()  # before any zenoh session of this process
        res = round_trip(args.duration, args.rate, args.qos, args.drone_id, realtime=True)
        res["scheduling"] = how
        print(json.dumps(res), flush=True)
        return 0
    if args.tls_phase:
        from drone_link.transport.session import enable_realtime

        how = enable_realtime()
        res = tls_comparison(args.duration, args.rate, args.tls_chunk, 0, args.drone_id, realtime=True)
        print(json.dumps({**res, "scheduling": how}), flush=True)
        return 0
    from drone_link.transport.session import KEEP_ALIVE, LEASE_MS, TX_QUEUE_BATCHES

    if args.quick:
        args.duration, args.trials, args.no_tls = min(args.duration, 5.0), min(args.trials, 1), True
    load0 = os.getloadavg()
    t0 = time.time()
    drone_id = f"bench{os.getpid()}"
    base = None if args.no_baseline else round_trip(args.duration, args.rate, "default", drone_id + "b")
    # the bare transport and the link's own path, one after the other on the same loopback
    raw = round_trip(args.duration, args.rate, "link", drone_id + "w", raw=True)
    link = round_trip(args.duration, args.rate, "link", drone_id + "a")
    rt = None if args.no_realtime else round_trip_realtime(args.duration, args.rate, drone_id + "r")
    rt_thread = None if args.no_realtime else round_trip(args.duration, args.rate, "link", drone_id + "c",
                                                          realtime_thread=True)
    trials: dict[str, list[dict]] = {k: [] for k in ("silent", "kill9", "clean")}
    for i in range(args.trials):
        for kind in trials:
            trials[kind].append(loss_trial(kind, f"{drone_id}l{i}{kind}"))
    tls = None if args.no_tls else tls_comparison(args.duration, args.rate, args.tls_chunk, args.tls_trials,
                                                  drone_id + "t")
    tls_rt = None if args.no_tls or args.no_realtime else tls_comparison_realtime(args.duration, args.rate,
                                                                                  args.tls_chunk, drone_id + "u")
    speed = None if args.no_sim_speed else sim_speed()

    def worst(kind: str, key: str) -> float | None:
        return _worst(trials, kind, key)

    # headline: the onboard default of ``--realtime`` (REALTIME_DEFAULT, picked from these rows: docs/link.md) when
    # it ran; normal scheduling, the other SCHED_FIFO variant and the bare transport beside it
    from drone_link.transport.session import REALTIME_DEFAULT

    rt_ok = rt is not None and "rtt_ms_p99" in rt
    by_mode = {"process": rt if rt_ok else None, "thread": rt_thread}
    head = by_mode.get(REALTIME_DEFAULT) or link
    metrics = {
        "rtt_ms_p50": head["rtt_ms_p50"], "rtt_ms_p99": head["rtt_ms_p99"], "delivery_rate": head["delivery_rate"],
        "headline_scheduling": f"SCHED_FIFO ({REALTIME_DEFAULT})" if head is not link else "normal",
        "rtt_ms_p50_normal_sched": link["rtt_ms_p50"], "rtt_ms_p99_normal_sched": link["rtt_ms_p99"],
        "delivery_rate_normal_sched": link["delivery_rate"],
        "raw_rtt_ms_p50": raw["rtt_ms_p50"], "raw_rtt_ms_p99": raw["rtt_ms_p99"],
        "raw_delivery_rate": raw["delivery_rate"],
        "link_p99_over_raw": link["rtt_ms_p99"] / raw["rtt_ms_p99"],
        "rtt_ms_p50_fifo_process": rt["rtt_ms_p50"] if rt_ok else None,
        "rtt_ms_p99_fifo_process": rt["rtt_ms_p99"] if rt_ok else None,
        "rtt_ms_p50_fifo_thread": rt_thread["rtt_ms_p50"] if rt_thread else None,
        "rtt_ms_p99_fifo_thread": rt_thread["rtt_ms_p99"] if rt_thread else None,
        "delivery_rate_fifo_thread": rt_thread["delivery_rate"] if rt_thread else None,
        "silent_loss_detect_s": worst("silent", "detect_s"),
        "clean_loss_detect_s": worst("clean", "detect_s"),
        "silent_loss_lease_detect_s": worst("silent", "liveliness_s"),
        "kill9_detect_s": worst("kill9", "detect_s"),
        "sim_speedup_3m_leg": speed and speed["speedup"],
        "sim_speedup_3m_leg_per_cpu_s": speed and speed["speedup_cpu"],
        **_tls_metrics(tls, tls_rt),
    }
    out = {
        "metrics": metrics,
        "targets": {"rtt_ms_p99": 1.0, "link_p99_over_raw": 5.0, "delivery_rate": 1.0, "silent_loss_detect_s": 1.0,
                    "clean_loss_detect_s": 0.05, "sim_speedup_3m_leg": 10.0, "tls_p99_over_plain": 1.5,
                    "tls_delivery_rate": 1.0, "intruder_messages_delivered": 0},
        "link": link, "raw_zenoh": raw, "link_realtime": rt, "link_realtime_thread": rt_thread,
        "baseline_default_qos": base, "loss_trials": trials,
        "plain_vs_tls": tls, "plain_vs_tls_realtime": tls_rt, "sim_clock_leg": speed,
        "config": {"quick": bool(args.quick), "duration_s": args.duration, "rate_hz": args.rate,
                   "trials": args.trials, "lease_ms": LEASE_MS,
                   "keep_alive": KEEP_ALIVE, "tx_queue_batches": TX_QUEUE_BATCHES, "watchdog_s": WATCHDOG_S},
        "machine": {"cpus": os.cpu_count(), "loadavg_start": load0, "loadavg_end": os.getloadavg()},
        "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0)), "wall_s": time.time() - t0,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    _print_report(args, out)
    return 0


def _worst(trials: dict[str, list[dict]], kind: str, key: str) -> float | None:
    vals = [t[key] for t in trials.get(kind, []) if t[key] is not None]
    return float(max(vals)) if vals else None


def _tls_metrics(tls: dict | None, tls_rt: dict | None) -> dict:
    """TLS metrics beside the plain ones: the headline from the SCHED_FIFO comparison when it ran (as for
    ``rtt_ms_*``), the normal-scheduling one as ``*_normal_sched``; loss detection over TLS from the latter."""
    keys = ("tls_rtt_ms_p50", "tls_rtt_ms_p99", "tls_delivery_rate", "intruder_messages_delivered")
    if tls is None:
        return {k: None for k in keys}
    rt_ok = tls_rt is not None and "tls" in tls_rt
    out = _tls_row_metrics(tls_rt if rt_ok else tls)
    out["tls_headline_scheduling"] = "SCHED_FIFO" if rt_ok else "normal"
    out.update({f"{k}_normal_sched": v for k, v in _tls_row_metrics(tls).items()})
    # the attack is the same in both runs: no intruder message may get through in either
    out["intruder_messages_delivered"] = max(out["intruder_messages_delivered"],
                                             tls["tls"]["intruder_messages_delivered"])
    names = {"silent": "tls_silent_loss_detect_s", "kill9": "tls_kill9_detect_s", "clean": "tls_clean_loss_detect_s"}
    out.update({name: _worst(tls["tls_loss_trials"], kind, "detect_s") for kind, name in names.items()})
    return out


def _tls_row_metrics(c: dict) -> dict:
    t, p = c["tls"], c["plain"]
    return {"tls_rtt_ms_p50": t["rtt_ms_p50"], "tls_rtt_ms_p99": t["rtt_ms_p99"],
            "tls_delivery_rate": t["delivery_rate"], "intruder_messages_delivered": t["intruder_messages_delivered"],
            "plain_side_by_side_rtt_ms_p50": p["rtt_ms_p50"], "plain_side_by_side_rtt_ms_p99": p["rtt_ms_p99"],
            "plain_side_by_side_delivery_rate": p["delivery_rate"],
            "plain_intruder_messages_delivered": p["intruder_messages_delivered"],
            "tls_p99_over_plain": c["tls_p99_over_plain"],
            "tls_chunk_p99_median_over_plain": t["chunk_p99_ms_median"] / p["chunk_p99_ms_median"]}


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def _print_tls(tls: dict, scheduling: str) -> None:
    p, t = tls["plain"], tls["tls"]
    print(f"\nplain vs mutual TLS + ACL, {scheduling}; the peer listens as the onboard node does ({p['chunks']} "
          f"alternating chunks each, then {ATTACK_S:.0f} s each with four intruders at the endpoint)")
    print(f"{'metric':<34}{'plain':>11}{'TLS':>11}{'target':>22}")
    for name, key in [("rtt p50 [ms]", "rtt_ms_p50"), ("rtt p99 [ms]", "rtt_ms_p99"), ("rtt max [ms]", "rtt_ms_max"),
                      ("delivery", "delivery_rate"), ("median of the chunks' p99 [ms]", "chunk_p99_ms_median")]:
        tgt = {"rtt_ms_p99": "TLS ≤ 1.5 × plain", "delivery_rate": "1.000"}.get(key, "—")
        print(f"{name:<34}{_fmt(p[key]):>11}{_fmt(t[key]):>11}{tgt:>22}")
    for name, key in [("intruder messages delivered", "intruder_messages_delivered"),
                      ("  (intruder messages sent)", "intruder_messages_sent")]:
        print(f"{name:<34}{p[key]:>11}{t[key]:>11}{'TLS: 0' if 'deliv' in key else '':>22}")
    print(f"{'  delivery of the ground meanwhile':<34}{_fmt(p['delivery_rate_under_attack']):>11}"
          f"{_fmt(t['delivery_rate_under_attack']):>11}")
    print(f"TLS p99 / plain p99 = {tls['tls_p99_over_plain']:.3g}")


def _print_report(args: argparse.Namespace, out: dict) -> None:
    metrics, link, speed = out["metrics"], out["link"], out["sim_clock_leg"]
    rt, base, load0 = out["link_realtime"], out["baseline_default_qos"], out["machine"]["loadavg_start"]
    rt_ok = rt is not None and "rtt_ms_p99" in rt
    fmt = _fmt

    rtv = rt if rt_ok else {}
    rtt = out["link_realtime_thread"] or {}
    raw, bv = out["raw_zenoh"], base or {}
    rows = [("rtt p50 [ms]", "rtt_ms_p50", "—"), ("rtt p99 [ms]", "rtt_ms_p99", "≤ 1"),
            ("rtt max [ms]", "rtt_ms_max", "—"), ("delivery", "delivery_rate", "1.000")]
    print(f"\nzenoh link, {args.duration:.0f} s at {args.rate:.0f} Hz per row, {args.trials} loss trials each "
          f"(load {load0[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"{'metric':<30}{'bare zenoh':>11}{'link':>9}{'FIFO thread':>12}{'FIFO proc':>11}{'default QoS':>12}"
          f"{'target':>8}")
    for name, key, tgt in rows:
        print(f"{name:<30}{fmt(raw.get(key)):>11}{fmt(link[key]):>9}{fmt(rtt.get(key)):>12}{fmt(rtv.get(key)):>11}"
              f"{fmt(bv.get(key)):>12}{tgt:>8}")
    print(f"link p99 / bare zenoh p99 = {metrics['link_p99_over_raw']:.2f} (target ≤ 5)")
    for name, key, tgt in [("silent loss [s] (first detector)", "silent_loss_detect_s", "≤ 1.0"),
                           ("silent loss, lease only [s]", "silent_loss_lease_detect_s", "—"),
                           ("kill -9 [s]", "kill9_detect_s", "—"), ("clean loss [s]", "clean_loss_detect_s", "≤ 0.05")]:
        print(f"{name:<34}{'':>11}{fmt(metrics[key]):>11}{'':>13}{tgt:>9}")
    print("(bare zenoh: zenoh-python put/echo, same loopback, payload sizes and QoS, no codec; link: our messages,\n"
          " validation and callbacks, normal scheduling; FIFO thread: only the sending thread and the peer's control\n"
          " thread under SCHED_FIFO; FIFO proc: both processes, zenoh's threads included; loss times: worst of "
          f"{args.trials} trials)")
    if speed is not None:
        print(f"\n3 m leg on the sim clock (median of {speed['repeats']}):   sim s / wall s   sim s / CPU s")
        print(f"{'  through the link (in-process node)':<40}{speed['speedup']:>10.2f}{speed['speedup_cpu']:>16.2f}"
              "   target ≥ 10")
        print(f"{'  same NMPC + plant stepped directly':<40}{speed['direct_speedup']:>10.2f}"
              f"{speed['direct_speedup_cpu']:>16.2f}")
        print(f"  NMPC median {speed['nmpc_solve_ms_median']:.2f} ms/step; link + node cost "
              f"{speed['link_cpu_ms_per_step']:.2f} CPU ms/step; legs: {', '.join(speed['statuses'])}")
    tls_rt = out["plain_vs_tls_realtime"]
    if tls_rt is not None and "tls" in tls_rt:
        _print_tls(tls_rt, "both sides under SCHED_FIFO (the deployment setting)")
    elif tls_rt is not None:
        print(f"\nplain vs TLS under SCHED_FIFO failed: {tls_rt.get('error', '')[-500:]}")
    if out["plain_vs_tls"] is not None:
        _print_tls(out["plain_vs_tls"], "normal scheduling")
        print(f"over TLS: silent loss {_fmt(metrics['tls_silent_loss_detect_s'])} s, kill -9 "
              f"{_fmt(metrics['tls_kill9_detect_s'])} s, clean {_fmt(metrics['tls_clean_loss_detect_s'])} s (worst "
              f"of {len(out['plain_vs_tls']['tls_loss_trials']['silent'])})")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
