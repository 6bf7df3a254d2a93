"""Closed loop on a simulated clock: controller ↔ plant, for tests and the benchmark.

The plant is anything with ``step(u, dt) -> x`` and ``state`` (sim.vehicle.SimulatedQuadrotor); the controller
anything with ``step(t, x) -> ControlCommand``. Time advances by ``period`` per step regardless of how long a
solve took on this machine, so results do not depend on machine load.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass
class LoopResult:
    """History of a closed-loop run. t: (K+1,) [s]; x: (K+1, 13); u: (K+1, 4) [N]; solve_ms (wall),
    solve_cpu_ms, ok, progress, stalled: (K,) per controller step;
    exit: "goal" | "timeout" | "stopped"."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    solve_ms: np.ndarray
    solve_cpu_ms: np.ndarray
    ok: np.ndarray
    progress: np.ndarray
    stalled: np.ndarray
    exit: str
    statuses: dict[str, int] = field(default_factory=dict)


def run_closed_loop(controller, plant, *, period: float, t_end: float,
                    done: Callable[[float, np.ndarray], bool] | None = None) -> LoopResult:
    """Step controller and plant every ``period`` [s] until ``t_end`` or ``done(t, x)`` is true."""
    x = plant.state
    T, X, U, S, SC, OK, PR, ST = [], [], [], [], [], [], [], []
    statuses: dict[str, int] = {}
    exit_reason = "timeout"
    n = int(round(t_end / period))
    for k in range(n):
        t = k * period
        if done is not None and done(t, x):
            exit_reason = "goal"
            break
        cmd = controller.step(t, x)
        statuses[cmd.status] = statuses.get(cmd.status, 0) + 1
        T.append(t); X.append(x); U.append(cmd.u); S.append(cmd.solve_ms); OK.append(cmd.ok)
        SC.append(getattr(cmd, "solve_cpu_ms", np.nan))
        PR.append(cmd.progress_s); ST.append(cmd.stalled)
        x = plant.step(cmd.u, period)
    T.append(n * period if exit_reason == "timeout" else T[-1] + period if T else 0.0)
    X.append(x)
    U.append(U[-1] if U else np.zeros(4))
    return LoopResult(t=np.asarray(T), x=np.asarray(X), u=np.asarray(U), solve_ms=np.asarray(S), solve_cpu_ms=np.asarray(SC),
                      ok=np.asarray(OK, bool), progress=np.asarray(PR), stalled=np.asarray(ST, bool),
                      exit=exit_reason, statuses=statuses)
