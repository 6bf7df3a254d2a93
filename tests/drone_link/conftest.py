"""Helpers for the link tests: onboard/ground processes on free loopback ports, an observer client."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drone_link.ground.client import DroneClient
from drone_link.simulated.drones import spawn_onboard
from drone_link.transport.session import loopback_endpoint

REPO = Path(__file__).resolve().parents[2]
_ids = itertools.count()


def new_drone_id() -> str:
    return f"t{os.getpid()}x{next(_ids)}"


class EventLog:
    """Events seen by an observer, timed on this process's monotonic clock: at arrival, or, for a node on the wall
    clock (``node_on_wall_clock``), from the node's own timestamp: node time + the node clock's offset, the
    smallest (arrival - node t) over the state stream. So a wall-clock fault test measures when the node acted,
    not how late a loaded machine delivered the news."""

    def __init__(self, client: DroneClient, *, node_on_wall_clock: bool = False) -> None:
        self.items: list[tuple[float, object]] = []
        self._lock = threading.Lock()
        self._offset = math.inf
        if node_on_wall_clock:
            client.subscribe_state(self._on_state)
        client.subscribe_events(self._add)

    def _on_state(self, st) -> None:
        self._offset = min(self._offset, st.received - st.t)

    def _add(self, ev) -> None:
        arrival = time.monotonic()
        with self._lock:
            self.items.append((min(arrival, ev.t + self._offset), ev))

    def first(self, pred, after: float = 0.0):
        with self._lock:
            for t, ev in self.items:
                if t >= after and pred(ev):
                    return t, ev
        return None

    def transitions(self) -> list[tuple[str, str, str]]:
        with self._lock:
            return [(e.from_mode, e.to_mode, e.text) for _, e in self.items if e.kind == "transition"]

    def dump(self) -> str:
        with self._lock:
            return "\n".join(f"{t:.2f} {e.kind} {e.from_mode}->{e.to_mode}: {e.text}" for t, e in self.items)


@pytest.fixture
def procs():
    """Processes started by a test; killed (by pid) at the end whatever happened."""
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        if p.poll() is None:
            try:
                p.send_signal(__import__("signal").SIGCONT)
            except ProcessLookupError:
                pass
            p.kill()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            pass


@pytest.fixture
def clients():
    made: list[DroneClient] = []
    yield made
    for c in made:
        c.close()


def start_node(procs, scene, start, *, clock: str, drone_id: str, mocap_dropouts=None, extra=None):
    ep = loopback_endpoint()
    p = spawn_onboard(scene, start, drone_id=drone_id, clock=clock, seed=0, listen=ep,
                      mocap_dropouts=mocap_dropouts, extra=extra)
    procs.append(p)
    return p, ep


def start_ground(procs, ep: str, drone_id: str, path: str, timeout_s: float = 30.0, extra=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, "-m", "drone_link.ground", "--drone-id", drone_id, "--connect", ep, f"--path={path}",
           "--timeout", str(timeout_s)] + list(extra or [])
    p = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.append(p)
    return p


def ground_result(p: subprocess.Popen, timeout_s: float = 40.0) -> dict:
    out, err = p.communicate(timeout=timeout_s)
    lines = [ln for ln in out.splitlines() if ln.startswith("{") and '"status"' in ln]
    assert lines, f"ground process printed no result; stderr:\n{err[-2000:]}"
    return json.loads(lines[-1])
