"""Quadrotor model, NMPC (CasADi + HPIPM real-time iteration, IPOPT baseline), reference builder, obstacle
residuals and the deadlock escape. See docs/control.md.

CasADi is imported lazily by the functions that need it, so ``import control`` stays light.
"""

from control.closed_loop import LoopResult, run_closed_loop
from control.nmpc import ControlCommand, NMPCConfig, NMPCController, hover_command
from control.obstacles import ObstacleCostConfig, obstacle_residuals
from control.quadrotor import QuadrotorParams, dynamics, hover_state, quat_from_yaw
from control.reference import ArcLengthPath, PathError, ProgressTracker, horizon_reference

__all__ = [
    "ArcLengthPath", "ControlCommand", "LoopResult", "NMPCConfig", "NMPCController", "ObstacleCostConfig",
    "PathError", "ProgressTracker", "QuadrotorParams", "dynamics", "horizon_reference", "hover_command",
    "hover_state", "obstacle_residuals", "quat_from_yaw", "run_closed_loop",
]
