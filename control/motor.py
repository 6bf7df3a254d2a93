"""The motor + ESC curve of a vehicle: the flight controller's motor command m in [0, 1] to rotor thrust
T = T_max m² (after a first-order rotor lag ``tau``). A description shared by the onboard RC mapping
(``drone_link.vehicles.betaflight.rc``) and the simulator's motor model (``sim.motor``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class MotorEscConfig(BaseModel):
    model_config = ConfigDict(frozen=True)

    tau: float = Field(0.025, ge=0.0, description="rotor speed time constant [s]")
    thrust_max: float = Field(6.5, gt=0.0, description="thrust at command 1.0 [N] (QuadrotorParams.u_max)")
    idle: float = Field(0.055, ge=0.0, lt=1.0, description="armed idle command (Betaflight motor_idle 550)")

    @classmethod
    def for_params(cls, params, **kw) -> "MotorEscConfig":
        return cls(thrust_max=params.u_max, **kw)
