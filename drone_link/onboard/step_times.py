"""Wall time of each stage of the onboard control step, kept in preallocated arrays."""

from __future__ import annotations

import numpy as np


class StepTimes:
    """Wall time of each stage of the last ``capacity`` control steps [ms], in preallocated arrays (nothing
    allocated per step): read (vehicle reading), publish (state message), watchdog (commands, geofence,
    watchdog chain), control (the controller, of which ``reference`` and ``solve`` as the NMPC reports them),
    write (motor command to the vehicle). In the simulator, read and write include the mocap and plant models.
    """

    STAGES = ("read", "publish", "watchdog", "control", "write", "reference", "solve")

    def __init__(self, capacity: int = 4096) -> None:
        self.ms = np.full((capacity, len(self.STAGES)), np.nan)
        self.count = 0

    def record(self, t_read: float, t_publish: float, t_watchdog: float, t_control: float, t_write: float,
               t_end: float, reference_ms: float, solve_ms: float) -> None:
        row = self.ms[self.count % len(self.ms)]
        row[0], row[1] = (t_publish - t_read) * 1e3, (t_watchdog - t_publish) * 1e3
        row[2] = (t_control - t_watchdog) * 1e3
        row[3], row[4] = (t_write - t_control) * 1e3, (t_end - t_write) * 1e3
        row[5], row[6] = reference_ms, solve_ms
        self.count += 1

    def rows(self) -> np.ndarray:
        """(n, 7) stage times of the recorded steps, oldest first (at most ``capacity``)."""
        n = min(self.count, len(self.ms))
        return np.roll(self.ms, -(self.count % len(self.ms)), axis=0)[-n:] if self.count > len(self.ms) else self.ms[:n]


