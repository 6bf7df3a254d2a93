"""Round trip through a fleet's zenoh router vs peer to peer, three drones streaming at 100 Hz.

    agentic-diffusion bench router [--duration S] [--chunk S] [--rate HZ] [--json FILE] [--no-tls]

Two topologies up at the same time on loopback, for plain TCP and then for mutual TLS + access control:

- peer: three echo processes (drones ``d0``..``d2``) listen, this process (the ground) connects to each one in
  peer mode, as one drone is flown today;
- router: ``agentic-diffusion router`` as its own process, the three echo processes and this process connect to
  it as zenoh clients (``open_session(mode="client")``); with TLS, each with its own certificate, under the
  router's per-drone ACL.

The ground streams a reference to every drone at ``--rate`` (the link's REF QoS, a REF's size) and each drone
answers at once with a state (STATE QoS, a STATE's size) that echoes the reference's sequence number and stamp:
bare zenoh-python on both sides, no codec, so the rows differ by topology only. RTT = arrival of the echo − the
stamp (one monotonic clock). Delivery = echoes / references per drone; ``*_delivery_rate_min`` is the worst
drone. The two topologies stream in alternating ``--chunk`` s chunks for ``--duration`` s each, so both see the
same machine load. The router's CPU use (its process, user + system) is recorded over its streaming time.

Writes ``bench/results/router.json`` (``{"metrics": {...flat keys...}, "rows": ...}``) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "router.json"
REPO = Path(__file__).resolve().parents[1]
DRONES = ("d0", "d1", "d2")
REF_BYTES = 35     # a REF message on the wire (as bench link's bare rows)
STATE_BYTES = 166  # a STATE message
_STAMP = struct.Struct("<Id")  # (seq, stamp) at the start of every payload; the rest is padding
WARMUP_S = 1.0
START_TIMEOUT_S = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=10.0, help="streaming time per topology and transport [s]")
    parser.add_argument("--chunk", type=float, default=1.0, help="alternation chunk [s]")
    parser.add_argument("--rate", type=float, default=100.0, help="references per second per drone")
    parser.add_argument("--json", type=Path, default=RESULTS, help=f"output (default {RESULTS.relative_to(REPO)})")
    parser.add_argument("--no-tls", action="store_true", help="plain TCP rows only")
    # the echo process (one drone), started by this benchmark
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--drone-id", default="d0", help=argparse.SUPPRESS)
    parser.add_argument("--listen", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--connect", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--certs", type=Path, default=None, help=argparse.SUPPRESS)


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("AD_LINK_CERTS", None)
    return env


# ---- one drone: echo every reference as a state ------------------------------------------------------------------

def run_echo(args: argparse.Namespace) -> int:
    from drone_link.transport.security import LinkSecurity
    from drone_link.transport.session import STATE_QOS, direct_callback, open_session
    from drone_link.wire.keys import Keys

    keys = Keys(args.drone_id)
    security = LinkSecurity.from_dir(args.certs, "onboard", args.drone_id) if args.certs else None
    session = (open_session(listen=[args.listen], security=security) if args.listen
               else open_session(mode="client", connect=[args.connect], security=security))
    pub = session.declare_publisher(keys.state, **STATE_QOS)
    pad = bytes(STATE_BYTES - _STAMP.size)
    sub = session.declare_subscriber(keys.ref, direct_callback(
        lambda s: pub.put(s.payload.to_bytes()[:_STAMP.size] + pad)))
    print(json.dumps({"event": "ready", "drone_id": args.drone_id}), flush=True)
    try:
        sys.stdin.read()  # until the benchmark closes our stdin (or dies)
    finally:
        sub.undeclare()
        session.close()
    return 0


# ---- the ground side of one topology ----------------------------------------------------------------------------

class Topology:
    """The echo processes (and the router) of one topology, and this process's ground session to them."""

    def __init__(self, kind: str, certs: Path | None) -> None:
        from drone_link.transport.security import LinkSecurity
        from drone_link.transport.session import free_tcp_port

        self.kind, self.procs = kind, []
        proto = "tls" if certs else "tcp"
        self.router_pid: int | None = None
        if kind == "router":
            ep = f"{proto}/127.0.0.1:{free_tcp_port()}"
            extra = ["--certs", str(certs), "--drones", ",".join(DRONES)] if certs else []
            router = self._spawn(["router", "--listen", ep, *extra])
            self.router_pid = router.pid
            self._ready(router)
            drones = [self._spawn(["bench", "router", "--echo", "--drone-id", d, "--connect", ep, *self._certs(certs)])
                      for d in DRONES]
            connect, mode = [ep], "client"
        else:
            eps = [f"{proto}/127.0.0.1:{free_tcp_port()}" for _ in DRONES]
            drones = [self._spawn(["bench", "router", "--echo", "--drone-id", d, "--listen", e, *self._certs(certs)])
                      for d, e in zip(DRONES, eps)]
            connect, mode = eps, "peer"
        for p in drones:
            self._ready(p)
        security = LinkSecurity.from_dir(certs, "ground", list(DRONES)) if certs else None
        self._open_ground(connect, mode, security)

    @staticmethod
    def _certs(certs: Path | None) -> list[str]:
        return ["--certs", str(certs)] if certs else []

    def _spawn(self, argv: list[str]) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-m", "server.cli", *argv], cwd=str(REPO), env=_env(),
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.procs.append(p)
        return p

    @staticmethod
    def _ready(p: subprocess.Popen) -> None:
        box: list[str] = []
        t = threading.Thread(target=lambda: box.append(p.stdout.readline()), daemon=True)
        t.start()
        t.join(START_TIMEOUT_S)
        if not box or '"ready"' not in box[0]:
            raise RuntimeError(f"a benchmark process ({p.args[3:6]}) did not come up: {box}")

    def _open_ground(self, connect: list[str], mode: str, security) -> None:
        from drone_link.transport.session import REF_QOS, direct_callback, open_session
        from drone_link.wire.keys import Keys

        self.session = open_session(mode=mode, connect=connect, security=security)
        self.pubs = [self.session.declare_publisher(Keys(d).ref, **REF_QOS) for d in DRONES]
        self.rtts: list[dict[int, float]] = [{} for _ in DRONES]
        self.sent: list[list[int]] = [[] for _ in DRONES]
        self.subs = [self.session.declare_subscriber(Keys(d).state, direct_callback(self._on_state(i)))
                     for i, d in enumerate(DRONES)]
        self.seq = 0
        self.pad = bytes(REF_BYTES - _STAMP.size)
        self.stream_s = 0.0
        self.cpu_s = 0.0

    def _on_state(self, i: int):
        rtts = self.rtts[i]

        def on(sample) -> None:
            now = time.monotonic()
            seq, stamp = _STAMP.unpack_from(sample.payload.to_bytes())
            rtts.setdefault(seq, now - stamp)
        return on

    def send_all(self, record: bool) -> None:
        self.seq += 1
        for i, pub in enumerate(self.pubs):
            pub.put(_STAMP.pack(self.seq, time.monotonic()) + self.pad)
            if record:
                self.sent[i].append(self.seq)

    def router_cpu(self) -> float:
        if self.router_pid is None:
            return 0.0
        with open(f"/proc/{self.router_pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stream(self, seconds: float, rate: float, record: bool = True) -> None:
        cpu0, t0 = self.router_cpu(), time.monotonic()
        period, n = 1.0 / rate, round(seconds * rate)
        for k in range(n):
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.send_all(record)
        if record:
            self.stream_s += time.monotonic() - t0
            self.cpu_s += self.router_cpu() - cpu0

    def row(self) -> dict:
        per = []
        for i, d in enumerate(DRONES):
            got = np.array([self.rtts[i][s] for s in self.sent[i] if s in self.rtts[i]]) * 1e3
            per.append({"drone": d, "sent": len(self.sent[i]), "echoed": len(got),
                        "delivery_rate": len(got) / max(1, len(self.sent[i])), "rtts": got})
        pooled = np.concatenate([p.pop("rtts") for p in per])
        return {"topology": self.kind, "round_trips": len(pooled),
                "rtt_ms_p50": float(np.percentile(pooled, 50)), "rtt_ms_p99": float(np.percentile(pooled, 99)),
                "rtt_ms_max": float(pooled.max()), "delivery_rate_min": min(p["delivery_rate"] for p in per),
                "router_cpu_percent": 100.0 * self.cpu_s / self.stream_s if self.router_pid else None,
                "drones": per}

    def close(self) -> None:
        try:
            self.session.close()
        finally:
            for p in self.procs:
                try:
                    p.stdin.close()  # the echo processes leave; the router needs a signal
                    p.terminate()
                    p.wait(5)
                except (OSError, subprocess.TimeoutExpired):
                    p.kill()


def compare(certs: Path | None, args: argparse.Namespace) -> dict[str, dict]:
    """Peer and router topologies of one transport, streamed in alternating chunks."""
    tops = {}
    try:
        for kind in ("peer", "router"):
            tops[kind] = Topology(kind, certs)
        for t in tops.values():
            t.stream(WARMUP_S, args.rate, record=False)
        chunks = max(1, round(args.duration / args.chunk))
        for _ in range(chunks):
            for t in tops.values():
                t.stream(args.chunk, args.rate)
        time.sleep(0.5)  # the last echoes
        return {kind: t.row() for kind, t in tops.items()}
    finally:
        for t in tops.values():
            t.close()


def run(args: argparse.Namespace) -> int:
    if args.echo:
        return run_echo(args)
    from drone_link.transport.certs import init_keys

    t0, load0 = time.time(), os.getloadavg()
    rows = {"tcp": compare(None, args)}
    if not args.no_tls:
        with tempfile.TemporaryDirectory() as tmp:
            init_keys(Path(tmp) / "keys", list(DRONES))
            rows["tls"] = compare(Path(tmp) / "keys", args)
    metrics = {}
    for proto, pair in rows.items():
        tag = "" if proto == "tcp" else "_tls"
        for kind, r in pair.items():
            metrics[f"{kind}{tag}_rtt_ms_p50"] = r["rtt_ms_p50"]
            metrics[f"{kind}{tag}_rtt_ms_p99"] = r["rtt_ms_p99"]
            metrics[f"{kind}{tag}_delivery_rate_min"] = r["delivery_rate_min"]
        metrics[f"router{tag}_p99_over_peer"] = pair["router"]["rtt_ms_p99"] / pair["peer"]["rtt_ms_p99"]
        metrics[f"router{tag}_cpu_percent"] = pair["router"]["router_cpu_percent"]
    out = {"metrics": metrics, "rows": rows,
           "config": {"drones": list(DRONES), "rate_hz": args.rate, "duration_s": args.duration,
                      "chunk_s": args.chunk, "ref_bytes": REF_BYTES, "state_bytes": STATE_BYTES,
                      "headline": "plain TCP rows; *_tls_* = mutual TLS + access control"},
           "machine": {"cpus": os.cpu_count(), "loadavg_start": load0, "loadavg_end": os.getloadavg()},
           "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0)), "wall_s": time.time() - t0}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    _print(out)
    return 0


def _print(out: dict) -> None:
    print(f"\nround trip ref -> state, {len(DRONES)} drones at {out['config']['rate_hz']:g} Hz each, "
          f"{out['config']['duration_s']:g} s per row (load {out['machine']['loadavg_start'][0]:.1f})")
    print(f"{'row':<16}{'round trips':>12}{'p50 [ms]':>10}{'p99 [ms]':>10}{'max [ms]':>10}{'delivery min':>14}"
          f"{'router CPU':>12}")
    for proto, pair in out["rows"].items():
        for kind, r in pair.items():
            cpu = f"{r['router_cpu_percent']:.1f} %" if r["router_cpu_percent"] is not None else ""
            print(f"{kind + ' ' + proto:<16}{r['round_trips']:>12}{r['rtt_ms_p50']:>10.3f}{r['rtt_ms_p99']:>10.3f}"
                  f"{r['rtt_ms_max']:>10.3f}{r['delivery_rate_min']:>14.4f}{cpu:>12}")
    m = out["metrics"]
    print("router p99 / peer p99: " + ", ".join(f"{k.split('_p99')[0]} {v:.2f}" for k, v in m.items()
                                                if k.endswith("p99_over_peer")))
