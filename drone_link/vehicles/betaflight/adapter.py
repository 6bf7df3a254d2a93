"""Betaflight behind :class:`drone_link.vehicles.base.VehicleAdapter`: the NMPC flies through a real flight controller.

    adapter = BetaflightVehicleAdapter.for_sitl(params, ports, mocap_port)     # SITL: RC over UDP, MSP over TCP
    adapter = BetaflightVehicleAdapter.for_serial(params, "/dev/ttyACM0", poses) # board: RC and MSP on one port
    ok, why = adapter.arm()          # refuses with Betaflight's own arming-block names
    adapter.read(t) / adapter.write(u, t, dt) / adapter.close()

``write`` turns the NMPC's motor thrusts into ACRO sticks (:class:`~drone_link.vehicles.betaflight.rc.AcroMapper`); a
thread sends the newest sticks at ``rc_hz`` (>= 100 Hz) so the link rate does not depend on the control loop,
and stops sending when the loop has not written for ``stale_after`` s — a hung node then looks like RX loss to
Betaflight, whose failsafe lands the vehicle. A second thread polls MSP (status, attitude, IMU); if the flight
controller stops answering, ``fault`` says why and ``read`` raises :class:`FlightControllerLost`.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from control.quadrotor import GRAVITY, QuadrotorParams, quat_to_rotmat, tilt_of
from drone_link.vehicles.base import VehicleReading
from drone_link.vehicles.betaflight.links import MspRcLink, PoseReceiver, UdpRcLink
from drone_link.vehicles.betaflight.msp import Attitude, MspError, RawImu, StatusEx
from drone_link.vehicles.betaflight.msp_client import MspClient, MspPortError, MspTimeout
from drone_link.vehicles.betaflight.rc import AcroMapper, Sticks
from drone_link.vehicles.estimator import MocapStateEstimator

log = logging.getLogger(__name__)

ACC_1G = 256.0  # counts per g of the SITL's virtual accelerometer (sitl.c ACC_SCALE)
# blocks that clear by themselves within a few seconds of boot and are worth waiting for before refusing
TRANSIENT_BLOCKS = {"BOOTGRACE", "CALIB", "RXLOSS", "ARM_SWITCH", "FAILSAFE"}
# blocks that only a low -> high toggle of the arm switch clears, and how often arm() toggles for them
SWITCH_BLOCKS = {"NOT_DISARMED", "ARM_SWITCH"}
ARM_SWITCH_TOGGLES = 3
# ANGLE (Betaflight's attitude estimate beyond its small_angle, 25 deg) is waited out, like the start-up blocks,
# while motion capture sees the vehicle this level: the estimate lags after boot and after a hard touchdown
LEVEL_BY_MOCAP_DEG = 10.0


class FlightControllerLost(RuntimeError):
    """The flight controller stopped answering (process gone, cable pulled)."""


def quat_from_attitude(att: Attitude) -> np.ndarray:
    """Our q (w, x, y, z) from MSP_ATTITUDE: roll about +x, pitch positive nose up (= -y ours), heading
    clockwise from +x (= -yaw ours); ZYX order."""
    r, p, y = math.radians(att.roll_deg), -math.radians(att.pitch_deg), -math.radians(att.yaw_deg)
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                              math.cos(y / 2), math.sin(y / 2))
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


class _Telemetry:
    """Newest MSP readings, polled in a thread."""

    def __init__(self, msp: MspClient, hz: float) -> None:
        self.msp, self.period = msp, 1.0 / hz
        self.status: StatusEx | None = None
        self.attitude: Attitude | None = None
        self.imu: RawImu | None = None
        self.stamp = -math.inf
        self.fault: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="msp-telemetry", daemon=True)

    def start(self) -> "_Telemetry":
        for attempt in range(3):  # a silent port fails within 3 timeouts; a fresh TCP client may lose the first
            try:
                self.status, self.attitude, self.imu = self.msp.telemetry()
                break
            except MspTimeout:
                if attempt == 2:
                    raise
        self.stamp = time.monotonic()
        self._thread.start()
        return self

    def _run(self) -> None:
        misses, k = 0, 0
        while not self._stop.wait(self.period):
            k += 1
            try:
                if k % 5 == 0:  # status and attitude change slowly; the gyro feeds the state every step
                    self.status, self.attitude, self.imu = self.msp.telemetry()
                else:
                    self.imu = self.msp.raw_imu()
                self.stamp, misses = time.monotonic(), 0
            except (MspPortError, MspError, OSError) as e:
                misses += 1
                # a dead port (reset, EOF) is lost at once; late replies (a loaded host) only after three
                if misses >= 3 or not isinstance(e, (MspError, MspTimeout)):
                    self.fault = f"flight controller lost on {self.msp.url}: {e}"
                    log.error(self.fault)
                    return

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)


class BetaflightVehicleAdapter:
    """See the module docstring. ``poses``: a :class:`PoseReceiver` (or anything with ``latest()``)."""

    def __init__(self, params: QuadrotorParams, msp: MspClient, rc_link, poses, *, rc_hz: float = 200.0,
                 telemetry_hz: float = 250.0, stale_after: float = 0.3, lead: float = 0.05,
                 state_rates: str = "setpoint") -> None:
        self.params = params
        self.msp, self.rc_link, self.poses = msp, rc_link, poses
        self.mapper = AcroMapper(params, lead=lead)
        self.estimator = MocapStateEstimator()
        self.telemetry = _Telemetry(msp, telemetry_hz).start()
        self.stale_after = stale_after
        self.state_rates = state_rates
        self._rate_sp = np.zeros(3)
        self._sticks = Sticks()
        self._want_arm = False
        self._arming = False  # arm() owns the sticks while it runs (it runs beside the control loop)
        self._last_write = time.monotonic()
        self._last_pose_t = -math.inf
        self._x: np.ndarray | None = None
        self._closed = threading.Event()
        self.rc_hz = rc_hz
        self._rc_thread = threading.Thread(target=self._rc_loop, name="rc-out", daemon=True)
        self._rc_thread.start()

    @classmethod
    def for_sitl(cls, params: QuadrotorParams, ports, mocap_port: int, **kw) -> "BetaflightVehicleAdapter":
        msp = MspClient(ports.msp_url)
        return cls(params, msp, UdpRcLink("127.0.0.1", ports.rc), PoseReceiver(mocap_port), **kw)

    @classmethod
    def for_serial(cls, params: QuadrotorParams, port: str, poses, *, baudrate: int = 115200,
                   **kw) -> "BetaflightVehicleAdapter":
        # RC and telemetry share one port: 100 Hz each (>= the control loop's rate) is ~8 kB/s, within a 115200
        # baud UART, and within what Betaflight's serial task answers (one MSP command per pass)
        kw.setdefault("rc_hz", 100.0)
        kw.setdefault("telemetry_hz", 100.0)
        msp = MspClient(port, baudrate=baudrate)
        try:
            return cls(params, msp, MspRcLink(msp), poses, **kw)
        except Exception:  # a silent port: MspTimeout from the first telemetry read
            msp.close()
            raise

    # ---- RC out --------------------------------------------------------------------------------------------------
    def _rc_loop(self) -> None:
        period = 1.0 / self.rc_hz
        next_t = time.monotonic()
        while not self._closed.is_set():
            if time.monotonic() - self._last_write <= self.stale_after:
                try:
                    self.rc_link.send(self._sticks.channels())
                except (OSError, MspPortError) as e:
                    log.error("RC link failed: %s", e)
            next_t += period
            self._closed.wait(max(0.0, next_t - time.monotonic()))

    def _hold_sticks(self, sticks: Sticks) -> None:
        self._sticks = sticks
        self._last_write = time.monotonic()

    # ---- arming ----------------------------------------------------------------------------------------------------
    @property
    def fault(self) -> str | None:
        return self.telemetry.fault

    @property
    def armed(self) -> bool:
        st = self.telemetry.status
        return bool(st and st.armed)

    def arming_blocks(self) -> list[str]:
        return [] if self.telemetry.status is None else self.telemetry.status.arming_blocks

    def arm(self, timeout: float = 12.0) -> tuple[bool, str]:
        """Arm in ACRO with throttle low. Waits up to ``timeout`` for the start-up blocks (boot grace, gyro
        calibration, RX) to clear; any other block refuses at once, naming Betaflight's flags."""
        if self.armed:
            self._want_arm = True
            return True, "already armed"
        self._arming = True
        try:
            return self._arm(timeout)
        finally:
            self._arming = False

    def _arm(self, timeout: float) -> tuple[bool, str]:
        self._want_arm = False
        deadline = time.monotonic() + timeout
        while True:
            self._hold_sticks(Sticks())
            blocks = [b for b in self.arming_blocks() if b != "ARM_SWITCH"]
            if self.fault:
                return False, self.fault
            if not blocks:
                break
            transient = TRANSIENT_BLOCKS | ({"ANGLE"} if self._mocap_tilt_deg() <= LEVEL_BY_MOCAP_DEG else set())
            if set(blocks) - transient or time.monotonic() > deadline:
                return False, f"Betaflight refuses to arm: {', '.join(blocks)}{self._angle_detail(blocks)}"
            time.sleep(0.02)
        self._want_arm = True
        for _toggle in range(ARM_SWITCH_TOGGLES):
            if self._raise_arm_switch(deadline + 1.0):
                return True, "armed"
            if not SWITCH_BLOCKS & set(self.arming_blocks()):
                break
            # an RC glitch while the switch was high (NOT_DISARMED) or a block at that moment (ARM_SWITCH):
            # Betaflight wants the switch low again before it arms, as a pilot would toggle it
            self._hold_sticks(Sticks())
            low_from = time.monotonic()
            while time.monotonic() - low_from < 0.3 or (SWITCH_BLOCKS & set(self.arming_blocks())
                                                         and time.monotonic() - low_from < 1.0):
                time.sleep(0.02)
                self._hold_sticks(Sticks())
        self._want_arm = False
        return False, f"Betaflight did not arm: {', '.join(self.arming_blocks()) or 'no block reported'}"

    def _mocap_tilt_deg(self) -> float:
        """The vehicle's tilt [deg] by motion capture (inf without a pose: nothing says it is level)."""
        pose = self.poses.latest()
        return math.inf if pose is None else math.degrees(tilt_of(pose.quaternion))

    def _angle_detail(self, blocks: list[str]) -> str:
        """For an ANGLE refusal: what Betaflight's estimate and motion capture each say, so the two can be told
        apart (a tilted vehicle, or an estimate that did not converge)."""
        att = self.telemetry.attitude
        if "ANGLE" not in blocks or att is None:
            return ""
        return (f" (Betaflight's estimate: roll {att.roll_deg:.0f}, pitch {att.pitch_deg:.0f} deg; motion capture: "
                f"tilt {self._mocap_tilt_deg():.0f} deg) - level the vehicle, or check the board's mount alignment")

    def _raise_arm_switch(self, until: float) -> bool:
        """AUX1 high until Betaflight reports armed (True), a switch block appears, or ``until``."""
        self._hold_sticks(Sticks(arm=True))
        raised = time.monotonic()
        while time.monotonic() < until:
            time.sleep(0.02)
            if self.armed:
                return True
            # the status is polled (20-50 Hz) and Betaflight needs a few RC frames: judge blocks after a moment
            if time.monotonic() - raised > 0.3 and SWITCH_BLOCKS & set(self.arming_blocks()):
                return False
            self._hold_sticks(Sticks(arm=True))
        return False

    def disarm(self) -> None:
        self._want_arm = False
        self._hold_sticks(Sticks())

    def wait_for_pose(self, timeout: float = 3.0) -> None:
        """Until the first motion-capture pose arrives (the node reads its start state at construction)."""
        deadline = time.monotonic() + timeout
        while self.poses.latest() is None:
            if time.monotonic() > deadline:
                raise FlightControllerLost(f"no motion-capture pose within {timeout:.0f} s")
            time.sleep(0.01)
        self.read(0.0)

    # ---- VehicleAdapter ------------------------------------------------------------------------------------------
    def read(self, t: float) -> VehicleReading:
        if self.fault:
            raise FlightControllerLost(self.fault)
        offset = time.monotonic() - t  # node time = monotonic - offset
        tel = self.telemetry
        gyro = np.radians(np.asarray(tel.imu.gyro_dps, float)) if tel.imu else np.zeros(3)
        pose = self.poses.latest()
        if pose is not None and pose.t != self._last_pose_t:
            self._last_pose_t = pose.t
            self.estimator.update(pose.position, pose.quaternion, pose.t - offset, gyro)
        x = None if self.estimator.x is None else self.estimator.x.copy()
        if x is not None:
            # "setpoint": Betaflight's rate loop owns ω, so the NMPC starts from the rates it asked for (the
            # measured gyro, 2-5 ms late over MSP, made the two rate loops fight); "gyro": the measurement
            x[10:13] = self._rate_sp if self.state_rates == "setpoint" and self.armed else gyro
        self._x = x
        imu_q = quat_from_attitude(tel.attitude) if tel.attitude else np.array([1.0, 0, 0, 0])
        acc = self._world_acc(imu_q, tel.imu)
        on_ground = x is not None and x[2] <= 0.03 and abs(x[5]) < 0.05
        return VehicleReading(t=t, state=x, state_stamp=self.estimator.stamp, imu_q=imu_q, imu_w=gyro,
                              imu_acc=acc, on_ground=bool(on_ground))

    @staticmethod
    def _world_acc(q: np.ndarray, imu: RawImu | None) -> np.ndarray:
        if imu is None:
            return np.zeros(3)
        f_body = np.asarray(imu.acc, float) * GRAVITY / ACC_1G
        return quat_to_rotmat(q) @ f_body - np.array([0.0, 0.0, GRAVITY])

    def write(self, u: np.ndarray, t: float, dt: float) -> None:
        if self._arming:  # arm() holds the sticks (throttle low, AUX1 high) until Betaflight reports armed
            return
        if not self._want_arm:
            self._hold_sticks(Sticks())
            return
        sticks = self.mapper.sticks(self._x, u, arm=True)
        self._rate_sp = self.mapper.last_rates if self._x is not None else np.zeros(3)
        self._hold_sticks(sticks)

    def close(self) -> None:
        if self._closed.is_set():
            return
        self.disarm()
        time.sleep(3.0 / self.rc_hz)  # let the disarm frame go out
        self._closed.set()
        self._rc_thread.join(1.0)
        self.telemetry.stop()
        for part in (self.rc_link, self.poses, self.msp):
            try:
                part.close()
            except Exception:  # noqa: BLE001
                pass
