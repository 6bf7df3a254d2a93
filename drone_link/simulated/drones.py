"""A simulated drone on loopback: an onboard node flying the simulated vehicle, and a connected ground client.

The embedded default's drone and the tests' and benchmarks' drones. It lives apart from ``drone_link.ground`` so the
ground client a real site runs never imports the simulator (docs/architecture.md, the import contract).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from drone_link.drone import LinkError
from drone_link.ground.client import DroneClient, LinkFaults
from drone_link.ground.fleet_clock import FleetClock
from drone_link.transport.security import LinkSecurity


class SimDroneHandle:
    """A simulated drone and a connected :class:`DroneClient`. ``stop()`` ends both."""

    def __init__(self, client: DroneClient, *, node=None, process=None, endpoint: str = "", session=None) -> None:
        self.client = client
        self.session = session
        self.node = node
        self.process = process
        self.endpoint = endpoint

    def true_state(self) -> np.ndarray | None:
        """The plant's ground-truth state (in-process only; for benchmarks, never for control)."""
        return None if self.node is None else self.node.vehicle.true_state()

    @property
    def collided(self) -> bool:
        if self.node is not None:
            return bool(self.node.vehicle.collided)
        st = self.client.state()
        return bool(st is not None and st.collided)

    def first_contact(self) -> dict | None:
        """The plant's first contact since reset (t, kind, index, depth, position), in-process only; for
        benchmark records."""
        if self.node is None:
            return None
        contacts = self.node.vehicle.plant.contacts
        return dataclasses.asdict(contacts[0]) if contacts else None

    def stop(self) -> None:
        try:
            self.client.close()
        finally:
            if self.node is not None:
                self.node.stop()
            if self.session is not None:
                try:
                    self.session.close()
                except Exception:  # noqa: BLE001
                    pass
            if self.process is not None:
                import signal

                if self.process.poll() is None:
                    self.process.send_signal(signal.SIGTERM)
                    try:
                        self.process.wait(5.0)
                    except Exception:  # noqa: BLE001
                        self.process.kill()

    def __enter__(self) -> "SimDroneHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_sim_drone(scene, start_xyz, *, drone_id: str = "drone0", clock: str = "sim", seed: int = 0,
                    plant_config=None, mocap=None, in_process: bool = True, connect_timeout_s: float = 60.0,
                    mocap_dropouts: list[tuple[float, float]] | None = None, faults: LinkFaults | None = None,
                    start_yaw: float = 0.0, certs: Path | None = None) -> SimDroneHandle:
    """An onboard node flying the simulated vehicle in ``scene`` from ``start_xyz`` [m] (z < 0.1: on the floor),
    heading ``start_yaw`` [rad], linked over zenoh on a free loopback port, and a connected client
    (``handle.client``).

    ``in_process=True`` runs the node in a thread of this process; ``False`` starts the
    ``agentic-diffusion onboard --sim`` subprocess (then ``plant_config``/``mocap`` objects cannot be passed:
    the process builds its defaults; ``mocap_dropouts`` still can). ``certs``: a ``keys init`` folder; the
    loopback port is then mutual TLS + access control (other processes join it with the ground certificate);
    without it the port is plain, which loopback allows.
    """
    from drone_link.transport.session import free_tcp_port

    endpoint = f"{'tls' if certs is not None else 'tcp'}/127.0.0.1:{free_tcp_port()}"
    if in_process:
        from drone_link.simulated.node import build_sim_node
        from drone_link.transport.session import open_session

        # One zenoh session for both sides: samples are delivered inside the process, in the publisher's
        # thread, with no socket and no thread hand-over per step (what makes the sim clock fast). It still
        # listens on loopback, so other processes (dashboard, observers) can join the link.
        # With certificates the shared session holds the onboard identity: its ACL is what remote peers meet.
        security = LinkSecurity.from_dir(certs, "onboard", drone_id) if certs is not None else None
        session = open_session(listen=[endpoint], security=security)
        node = build_sim_node(scene, start_xyz, drone_id=drone_id, clock=clock, seed=seed, plant_config=plant_config,
                              mocap=mocap, session=session, mocap_dropouts=mocap_dropouts,
                              start_yaw=start_yaw, security=security).start()
        client = DroneClient(drone_id, session=session, faults=faults)
        handle = SimDroneHandle(client, node=node, endpoint=endpoint, session=session)
    else:
        extra = [f"--start-yaw={float(start_yaw):.6f}"] + (["--certs", str(certs)] if certs is not None else [])
        proc = spawn_onboard(scene, start_xyz, drone_id=drone_id, clock=clock, seed=seed, listen=endpoint,
                             mocap_dropouts=mocap_dropouts, extra=extra)
        client = DroneClient(drone_id, connect=[endpoint], faults=faults,
                             security=LinkSecurity.from_dir(certs, "ground", drone_id) if certs else None)
        handle = SimDroneHandle(client, process=proc, endpoint=endpoint)
    if not client.wait_connected(connect_timeout_s):
        handle.stop()
        raise LinkError(f"simulated drone {drone_id!r} did not come up on {endpoint} within {connect_timeout_s} s")
    return handle


class SimFleet:
    """Several simulated drones in one arena on one simulated clock (:func:`start_sim_fleet`): ``drones`` by id,
    ``clock`` the :class:`~drone_link.ground.fleet_clock.FleetClock` their clients share. ``stop()`` ends them."""

    def __init__(self, drones: dict[str, SimDroneHandle], clock: FleetClock, session) -> None:
        self.drones = drones
        self.clock = clock
        self.session = session

    def stop(self) -> None:
        try:
            for handle in self.drones.values():
                handle.stop()
        finally:
            self.session.close()

    def __enter__(self) -> "SimFleet":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_sim_fleet(scene, starts: dict[str, tuple[float, float, float]], *, seed: int = 0,
                    min_separation_m: float = 0.75, connect_timeout_s: float = 60.0,
                    processes: bool = False) -> SimFleet:
    """One simulated drone per id of ``starts`` (its start position [m]), each onboard node keeping clear of the
    others (``fleet``), and one :class:`FleetClock` the clients share. Drone ``i`` (in the order of ``starts``)
    is seeded ``seed + i``.

    ``processes=False``: every node and client on one zenoh session (deliveries in the publisher's thread: a node
    sees the others' states of the very step it answers), so the same seed gives the same fleet trial at any
    machine load. ``processes=True``: each node is an ``agentic-diffusion onboard --sim`` process, and the ground's
    session is a zenoh router on loopback that every node joins as a client (``--router``): what a lab's fleet
    runs, down to a node that can be killed on its own."""
    from drone_link.transport.session import free_tcp_port, open_session

    ids = list(starts)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(listen=[endpoint], mode="router" if processes else "peer")
    clock = FleetClock()
    drones: dict[str, SimDroneHandle] = {}
    try:
        for i, drone_id in enumerate(ids):
            others = tuple(d for d in ids if d != drone_id)
            if processes:
                proc = spawn_onboard(scene, starts[drone_id], drone_id=drone_id, clock="sim", seed=seed + i,
                                     listen=None, extra=["--router", endpoint, "--fleet", ",".join(others),
                                                         f"--min-separation={min_separation_m}"])
                client = DroneClient(drone_id, session=session, fleet_clock=clock)
                drones[drone_id] = SimDroneHandle(client, process=proc, endpoint=endpoint)
                continue
            from drone_link.simulated.node import build_sim_node

            node = build_sim_node(scene, starts[drone_id], drone_id=drone_id, clock="sim", seed=seed + i,
                                  session=session, fleet=others, min_separation_m=min_separation_m).start()
            client = DroneClient(drone_id, session=session, fleet_clock=clock)
            drones[drone_id] = SimDroneHandle(client, node=node)
        for drone_id, handle in drones.items():
            if not handle.client.wait_connected(connect_timeout_s):
                raise LinkError(f"simulated drone {drone_id!r} did not come up within {connect_timeout_s} s")
    except BaseException:
        for handle in drones.values():
            handle.stop()
        session.close()
        raise
    return SimFleet(drones, clock, session)


class SitlDroneHandle(SimDroneHandle):
    """A drone flown through Betaflight SITL: the onboard node in its own process (``onboard --vehicle
    betaflight-sitl --realtime``, as on the vehicle) attached to a flight sim (plant bridge + SITL) this handle
    owns, so the plant's truth (for judging) and contact flag come from the flight sim, never over the link."""

    def __init__(self, client: DroneClient, *, flight_sim, process, endpoint: str) -> None:
        super().__init__(client, process=process, endpoint=endpoint)
        self.flight_sim = flight_sim

    def true_state(self) -> np.ndarray | None:
        from drone_link.simulated.flight_sim import FlightSimError

        try:
            return np.asarray(self.flight_sim.truth()["x"], float)
        except (FlightSimError, OSError, EOFError):
            return None

    @property
    def collided(self) -> bool:
        return bool(self.flight_sim.truth()["collided"])

    def first_contact(self) -> dict | None:
        return self.flight_sim.truth().get("first_contact")

    def stop(self) -> None:
        try:
            super().stop()  # SIGTERM: the node disarms and closes its adapter
        finally:
            self.flight_sim.close()


def start_sitl_drone(scene, start_xyz, *, drone_id: str = "drone0", seed: int = 0, start_yaw: float = 0.0,
                     connect_timeout_s: float = 90.0) -> SitlDroneHandle:
    """A drone in ``scene`` flying through Betaflight 4.6 SITL from ``start_xyz`` on the floor, heading
    ``start_yaw``, and a connected client. Real time: the SITL free-runs on the wall clock, so the node does too.
    Start-up takes seconds (the SITL's boot grace and gyro calibration, the node's NMPC)."""
    from drone_link.simulated.betaflight_sitl import flight_sim_config
    from drone_link.simulated.flight_sim import FlightSim
    from drone_link.transport.session import free_tcp_port, realtime_thread

    sim = FlightSim.start(flight_sim_config(scene, start_xyz, seed=seed, start_yaw=start_yaw))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    try:
        proc = spawn_onboard(scene, start_xyz, drone_id=drone_id, clock="wall", seed=seed, listen=endpoint,
                             extra=[f"--start-yaw={float(start_yaw):.6f}", "--vehicle", "betaflight-sitl",
                                    "--sitl-offset", str(sim.ports.offset), "--mocap-port", str(sim.mocap_port),
                                    "--realtime"])
        # the reference stream at SCHED_FIFO where permitted, below the node (20) and the flight sim (30): at
        # normal priority a loaded host starves it for 0.5 s and the node's watchdog holds (docs/fc.md)
        with realtime_thread(15):
            client = DroneClient(drone_id, connect=[endpoint])
    except BaseException:
        sim.close()
        raise
    handle = SitlDroneHandle(client, flight_sim=sim, process=proc, endpoint=endpoint)
    if not client.wait_connected(connect_timeout_s):
        log = Path(proc.log_path).read_text()[-2000:] if Path(proc.log_path).exists() else ""
        handle.stop()
        raise LinkError(f"the onboard node on Betaflight SITL did not come up on {endpoint} within "
                        f"{connect_timeout_s:.0f} s:\n{log}")
    return handle


def spawn_onboard(scene, start_xyz, *, drone_id: str, clock: str, seed: int, listen: str | None,
                  mocap_dropouts=None, extra: list[str] | None = None):
    """Start ``agentic-diffusion onboard --sim`` as a subprocess (scene passed as a JSON file; its output goes to
    ``proc.log_path``); ``listen`` None: the node listens on nothing (``extra`` says how it connects, e.g.
    ``--router``)."""
    import os
    import subprocess
    import tempfile

    fd, scene_file = tempfile.mkstemp(prefix="ad_scene_", suffix=".json")
    with os.fdopen(fd, "w") as f:
        f.write(scene.model_dump_json())
    repo_root = str(Path(__file__).resolve().parents[1])
    cmd = [sys.executable, "-m", "server.cli", "onboard", "--sim", "--drone-id", drone_id,
           *(["--listen", listen] if listen else []), "--clock", clock, "--seed", str(seed), "--scene", scene_file,
           "--start=" + ",".join(f"{v:.4f}" for v in np.asarray(start_xyz, float).reshape(3))]
    for a, b in mocap_dropouts or []:
        cmd += [f"--mocap-dropout={a}:{b}"]
    cmd += list(extra or [])
    env = dict(os.environ)
    env["PYTHONPATH"] = repo_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    # output to a log file, never a pipe nobody reads (a full pipe would block the node mid-flight)
    log_path = scene_file[:-5] + ".log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(cmd, cwd=repo_root, env=env, stdout=log_file, stderr=subprocess.STDOUT, text=True)
    proc.log_path = log_path  # type: ignore[attr-defined]
    return proc
