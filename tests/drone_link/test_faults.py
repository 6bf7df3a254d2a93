"""Fault injection with real processes on loopback: the onboard node (``agentic-diffusion onboard --sim``) and a
ground process (``python -m drone_link.ground``) on free ports, watched by an observer session in the test.

Timing-sensitive faults (SIGKILL, SIGSTOP of the ground) run the node on the wall clock; the others on the
simulated clock.
"""

import os
import signal
import threading
import time

import numpy as np

from drone_link.ground.client import DroneClient, LinkFaults
from drone_link.transport.session import loopback_endpoint, open_session
from drone_link.wire.keys import COMMANDS, Keys
from drone_link.wire.messages import (
    Encoder,
    EventCode,
    EventMsg,
    Mode,
    MsgType,
    PathMsg,
    RefFlags,
    RefMsg,
    StateFlags,
    StateMsg,
    _pack,
    encode_body,
)
from tests.drone_link.conftest import EventLog, ground_result, new_drone_id, start_ground, start_node
from world.scene import Scene

START = (-1.0, 0.0, 0.6)
LEG = "-1,0,0.6;1,0,0.6"


def _observer(clients, ep, drone_id):
    obs = DroneClient(drone_id, connect=[ep], observer=True)
    clients.append(obs)
    log = EventLog(obs, node_on_wall_clock=True)  # both callers run the node on the wall clock
    assert obs.wait_connected(60), "onboard node did not come up"
    return obs, log


def test_sigkill_ground_mid_flight_holds_then_lands(procs, clients):
    did = new_drone_id()
    _, ep = start_node(procs, Scene(), START, clock="wall", drone_id=did)
    obs, log = _observer(clients, ep, did)
    ground = start_ground(procs, ep, did, LEG)
    st = obs.wait_for(lambda s: s.mode is Mode.TRACK and s.progress > 0.3, 30)
    assert st is not None, log.dump()
    ground.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    p_kill = st.p.copy()
    landed = obs.wait_for(lambda s: s.mode is Mode.LANDED, 15)
    assert landed is not None, log.dump()
    hold = log.first(lambda e: e.kind == "transition" and e.to_mode == "hold", after=t_kill)
    land = log.first(lambda e: e.kind == "transition" and e.to_mode == "land", after=t_kill)
    assert hold is not None and land is not None, log.dump()
    # the dead ground's TCP link closes at once: its liveliness token goes and the node holds
    assert hold[0] - t_kill < 1.0 and "liveliness" in hold[1].text, log.dump()
    assert 4.0 < land[0] - t_kill < 6.5, log.dump()
    # held, then landed in place (no wandering along the leg)
    assert np.linalg.norm(landed.p[:2] - p_kill[:2]) < 0.4
    assert landed.p[2] < 0.05


def test_sigstop_ground_holds_then_resumes_after_sigcont(procs, clients):
    did = new_drone_id()
    _, ep = start_node(procs, Scene(), START, clock="wall", drone_id=did)
    obs, log = _observer(clients, ep, did)
    ground = start_ground(procs, ep, did, LEG)
    assert obs.wait_for(lambda s: s.mode is Mode.TRACK and s.progress > 0.3, 30) is not None, log.dump()
    ground.send_signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    time.sleep(2.0)
    during = obs.state()
    ground.send_signal(signal.SIGCONT)
    t_cont = time.monotonic()
    res = ground_result(ground)
    hold = log.first(lambda e: e.kind == "transition" and e.to_mode == "hold", after=t_stop)
    resumed = log.first(lambda e: e.kind == "command" and e.text.startswith("resume accepted"), after=t_cont)
    assert hold is not None and 0.4 < hold[0] - t_stop < 1.0, log.dump()
    assert during.mode is Mode.HOLD
    assert resumed is not None and resumed[0] - t_cont < 3.0, log.dump()
    assert res["status"] == "reached", res
    assert log.first(lambda e: e.kind == "transition" and e.to_mode == "land") is None, log.dump()


def test_twenty_percent_of_references_dropped_leg_completes(procs, clients):
    did = new_drone_id()
    _, ep = start_node(procs, Scene(), START, clock="sim", drone_id=did, extra=["--lockstep-timeout", "0.02"])
    client = DroneClient(did, connect=[ep], faults=LinkFaults(drop_refs=0.2, seed=4))
    clients.append(client)
    assert client.wait_connected(60)
    res = client.fly_path(np.array([[-1, 0, 0.6], [1, 0, 0.6]]), timeout_s=25)
    assert res.status == "reached", (res.reason, [e.as_dict() for e in res.events])
    frac = client.refs_dropped / (client.refs_sent + client.refs_dropped)
    assert 0.12 < frac < 0.28, frac
    assert not any(e.to_mode in ("hold", "land") for e in res.events if e.kind == "transition")


def test_mocap_dropout_descends_then_recovers(procs, clients):
    did = new_drone_id()
    _, ep = start_node(procs, Scene(), START, clock="sim", drone_id=did, mocap_dropouts=[(1.5, 2.0)])
    client = DroneClient(did, connect=[ep])
    clients.append(client)
    assert client.wait_connected(60)
    res = client.fly_path(np.array([[-1, 0, 0.6], [1, 0, 0.6]]), timeout_s=25)
    tr = [(e.t, e.from_mode, e.to_mode) for e in res.events if e.kind == "transition"]
    modes = [m for _, _, m in tr]
    assert "descend" in modes and "hold" in modes[modes.index("descend"):], tr
    t_desc = next(t for t, _, m in tr if m == "descend")
    t_hold = next(t for t, f, m in tr if m == "hold" and f == "descend")
    assert 1.65 <= t_desc <= 1.8 and 1.95 <= t_hold <= 2.1, tr       # 0.2 s stale; fresh again at 2.0 s
    assert res.resumes >= 1 and res.status == "reached", res.reason
    # attitude hold with a slow descent: it lost some height, not much
    z = res.states[(res.t >= t_desc) & (res.t <= t_hold + 0.05), 2]
    assert 0.02 < 0.6 - z.min() < 0.3, z.min()


def _garbage_payloads(epoch_enc: Encoder):
    """Bad payloads of every kind the node must count and ignore."""
    out = {
        "malformed": [b"", b"\x00", os.urandom(40), b"AD" + os.urandom(30)],
        "oversized": [os.urandom(10_000)],
    }
    good = epoch_enc.encode(RefMsg(1, 1.0, RefFlags.FOLLOW), 0.0)
    wrong_version = bytearray(good)
    wrong_version[2] = 7
    import struct
    import zlib
    wv = bytes(wrong_version[:-4])
    out["wrong_version"] = [wv + struct.pack("<I", zlib.crc32(wv))]
    out["non_finite"] = [epoch_enc.encode(RefMsg(1, float("nan"), RefFlags.FOLLOW), 0.0)]
    return out


def test_garbage_on_every_key_is_counted_and_ignored(procs, clients):
    did = new_drone_id()
    _, ep = start_node(procs, Scene(), START, clock="sim", drone_id=did)
    ep_ground = loopback_endpoint()
    client = DroneClient(did, connect=[ep], listen=[ep_ground])
    clients.append(client)
    assert client.wait_connected(60)
    keys = Keys(did)
    attacker = open_session(connect=[ep, ep_ground])  # peers do not route for each other: reach both sides
    box = {}
    th = threading.Thread(target=lambda: box.update(r=client.fly_path(np.array([[-1, 0, 0.6], [1, 0, 0.6]]),
                                                                      timeout_s=25)))
    th.start()
    try:
        assert client.wait_for(lambda s: s.mode is Mode.TRACK, 30)
        enc = Encoder()
        bad = _garbage_payloads(enc)
        replies = []
        for _ in range(3):
            for payloads in bad.values():
                for b in payloads:
                    for key in (keys.ref, keys.state, keys.events, keys.alive_ground, keys.alive_onboard):
                        attacker.put(key, b)
                    for name in COMMANDS + ("nonsense",):
                        for r in attacker.get(keys.cmd(name), payload=b, timeout=2.0):
                            replies.append(r)
                    list(attacker.get(keys.info, payload=b, timeout=2.0))
            # well-formed but wrong: replayed references, NaN states/events, a path outside the fence
            for old_seq in (1, 2, 3):  # replays of the live ground's early references (same epoch, old seq)
                attacker.put(keys.ref, _pack(MsgType.REF, client.ref_epoch, old_seq, client.state().t,
                                             encode_body(RefMsg(1, 1.0, RefFlags.FOLLOW))[1]))
            x = np.zeros(13)
            x[6] = 1.0
            x[0] = float("inf")
            attacker.put(keys.state, enc.encode(StateMsg(0.0, x, Mode.TRACK, StateFlags(0), 1, 0.0, 0, 0.0, 0.0), 0.0))
            attacker.put(keys.events, enc.encode(EventMsg(float("nan"), EventCode.INFO, Mode.HOLD, Mode.HOLD, "x"), 0.0))
            for r in attacker.get(keys.cmd("path"), payload=enc.encode(PathMsg(77, np.array([[9.0, 9, 9]])), client.state().t),
                                  timeout=2.0):
                replies.append(r)
            time.sleep(0.1)
        th.join(40)
    finally:
        attacker.close()
    res = box["r"]
    assert res.status == "reached", (res.reason, [e.as_dict() for e in res.events])
    info = client.onboard_info()
    ref, cmd, path = info["counters"]["ref"], info["counters"]["cmd"], info["counters"]["path"]
    for reason in ("malformed", "oversized", "wrong_version", "non_finite", "out_of_order"):
        assert ref.get(reason, 0) >= 3, (reason, ref)
    n_bad = sum(len(v) for v in _garbage_payloads(Encoder()).values())
    # every garbage query on the 5 command keys and an unknown one was rejected, none accepted
    assert sum(v for k, v in cmd.items() if k != "accepted") == 3 * 6 * n_bad, cmd
    assert cmd.get("oversized") == 3 * 6 and cmd.get("malformed", 0) >= 3 * 6 * 3, cmd
    assert path.get("outside_geofence", 0) == 3, path
    assert sum(v for k, v in path.items() if k not in ("accepted", "outside_geofence")) == 3 * n_bad, path
    # every garbage query was answered, and refused
    from drone_link.wire.messages import decode
    answers = [decode(r.ok.payload.to_bytes(), MsgType.REPLY).body for r in replies if r.ok is not None]
    assert answers and not any(a.accepted for a in answers)
    ground = client.link_stats()["ground"]
    assert ground["state"].get("malformed", 0) >= 9 and ground["state"].get("non_finite", 0) == 3, ground
    assert ground["events"].get("malformed", 0) >= 9 and ground["events"].get("non_finite", 0) == 3, ground
    assert info["mode"] in ("hover", "track") and info["ground_alive"]
