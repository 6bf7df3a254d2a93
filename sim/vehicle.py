"""Simulated quadrotor plant: the controller's rigid-body model (control.quadrotor) made deliberately imperfect.

What differs from the NMPC's prediction model (all set in :class:`PlantConfig`):
- mass and inertia scaled against the controller's ``QuadrotorParams`` (model mismatch);
- first-order motor lag: each motor force follows its command with time constant ``motor_tau``;
- linear aerodynamic drag on the air-relative velocity;
- seeded wind gusts: an Ornstein-Uhlenbeck wind velocity per axis;
- motor commands clipped to the thrust limits, and a floor at z = 0 (friction; a vehicle standing on it is held
  level and still, one lying tilted stays as it lies).

Integration: RK4 at ``rate_hz`` (≥ 500 Hz) on the 17-dim state [x (13), motor forces (4)], quaternion
re-normalised after every substep; wind is held over a substep. Collisions: the vehicle is a sphere of radius
``params.arm_radius`` checked against vertical cylinders (c_x, c_y, r, h) standing on the floor and
axis-aligned boxes (x_min, y_min, z_min, x_max, y_max, z_max); contacts are recorded, not resolved (the
vehicle flies on so a benchmark can count every penetration).

    plant = SimulatedQuadrotor(params, PlantConfig(), seed=0, cylinders=[(1, 0, 0.2, 1.5)])
    plant.reset(hover_state((0, 0, 1)))
    x = plant.step(u, 0.01)          # hold u [N] for 10 ms; returns the new (13,) state
    plant.collided, plant.min_clearance
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from control.quadrotor import NX, P, Q, QuadrotorParams, V, W, casadi_namespace, dynamics_generic


class PlantConfig(BaseModel):
    """How the simulated vehicle differs from the controller's model. Frozen; derive with ``model_copy``."""

    model_config = ConfigDict(frozen=True)

    rate_hz: float = Field(1000.0, ge=500.0, description="integration rate [Hz] (RK4 substeps)")
    mass_scale: float = Field(1.06, gt=0.0, description="plant mass / controller mass")
    inertia_scale: tuple[float, float, float] = Field((1.10, 1.08, 1.12), description="plant J / controller J")
    motor_tau: float = Field(0.025, ge=0.0, description="motor force time constant [s]; 0 = instantaneous")
    drag: tuple[float, float, float] = Field((0.20, 0.20, 0.30), description="linear drag [N s/m] per axis")
    wind_std: float = Field(0.25, ge=0.0, description="stationary std of the gust velocity per axis [m/s]")
    wind_tau: float = Field(1.5, gt=0.0, description="gust correlation time [s]")
    wind_mean: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="mean wind [m/s]")
    floor: bool = Field(True, description="clamp the vehicle at z >= 0")

    @classmethod
    def ideal(cls) -> "PlantConfig":
        """The controller's model exactly: no mismatch, lag, drag or wind (for tests)."""
        return cls(mass_scale=1.0, inertia_scale=(1.0, 1.0, 1.0), motor_tau=0.0, drag=(0.0, 0.0, 0.0),
                   wind_std=0.0)


STANDING_TILT_DEG = 30.0  # on the floor within this of level a vehicle falls back onto its legs (set down level)


@dataclass
class Contact:
    """A time step at which the vehicle sphere intersected an obstacle. depth [m] > 0 is the overlap."""

    t: float
    kind: str  # "cylinder" | "box"
    index: int
    depth: float
    position: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # the vehicle's centre [m]


@dataclass
class _Obstacles:
    cylinders: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


def _as_rows(a, width: int, what: str) -> np.ndarray:
    arr = np.asarray(a if a is not None and len(a) else np.zeros((0, width)), float).reshape(-1, width)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contain NaN/inf")
    return arr


def sphere_clearances(p: np.ndarray, radius: float, cylinders: np.ndarray, boxes: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance [m] between a sphere (centre p (3,), radius) and each cylinder (n_c,) and box (n_b,);
    negative = penetration depth."""
    cyl_d = np.zeros(len(cylinders))
    if len(cylinders):
        radial = np.hypot(p[0] - cylinders[:, 0], p[1] - cylinders[:, 1]) - cylinders[:, 2]
        above = p[2] - cylinders[:, 3]           # > 0: above the top
        below = -p[2]                            # cylinders stand on the floor
        vertical = np.maximum(above, below)
        # distance from a point to a finite solid cylinder
        outside = np.hypot(np.maximum(radial, 0.0), np.maximum(vertical, 0.0))
        inside = np.minimum(np.maximum(radial, vertical), 0.0)
        cyl_d = outside + inside - radius
    box_d = np.zeros(len(boxes))
    if len(boxes):
        lo, hi = boxes[:, :3], boxes[:, 3:]
        q = np.maximum(lo - p, p - hi)           # per-axis outside distance (negative inside)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        box_d = outside + inside - radius
    return cyl_d, box_d


# substep functions by (params, config, mass, inertia): built (and compiled) once per process and vehicle model
_SUBSTEP_FUNCTIONS: dict[tuple, object] = {}


SUBSTEP_CHUNK = 5  # substeps per compiled call: one call per 10 ms control period at the plant's 500 Hz


def chunk_function(substep, k: int):
    """``k`` substeps of ``substep`` as one function (z, u, wind, noise (3, k), h) -> (z⁺ᵏ, wind⁺ᵏ): one call
    into C per chunk instead of one per substep, and no copy of the state between them."""
    import casadi as ca

    z, u = ca.SX.sym("z", NX + 4), ca.SX.sym("u", 4)
    wind, noise, h = ca.SX.sym("wind", 3), ca.SX.sym("noise", 3, k), ca.SX.sym("h")
    zk, wk = z, wind
    for i in range(k):
        zk, wk = substep(zk, u, wk, noise[:, i], h)
    return ca.Function(f"plant_substeps_{k}", [z, u, wind, noise, h], [zk, wk])


class _SubstepBuffers:
    """The plant substep's arguments and results as preallocated arrays, evaluated in compiled C through
    :class:`control.codegen.DirectCall` (the CasADi VM when no compiler works): ``run(1)`` one substep,
    ``run(SUBSTEP_CHUNK)`` that many in one call; ``noise`` holds one row of gusts per substep."""

    def __init__(self, fn, chunk_fn) -> None:
        from control.codegen import direct_call

        self.z, self.u, self.wind = np.zeros(NX + 4), np.zeros(4), np.zeros(3)
        self.noise, self.h = np.zeros((SUBSTEP_CHUNK, 3)), np.zeros(1)
        self.z_next, self.wind_next = np.zeros(NX + 4), np.zeros(3)
        self._fns = {1: fn, SUBSTEP_CHUNK: chunk_fn}
        self._noise_in = {1: self.noise[0], SUBSTEP_CHUNK: self.noise.reshape(-1)}  # CasADi's (3, k) column-major
        self._direct = {}
        for k, f in self._fns.items():
            call = direct_call(f)
            if call is not None:
                call.bind([self.z_next, self.wind_next], [self.z, self.u, self.wind, self._noise_in[k], self.h])
                self._direct[k] = call

    def run(self, k: int) -> None:
        """``k`` (1 or SUBSTEP_CHUNK) substeps from z, wind; the result in z_next, wind_next."""
        call = self._direct.get(k)
        if call is not None:
            call.run()
            return
        noise = self._noise_in[k].reshape(k, 3).T
        zn, wn = self._fns[k](self.z, self.u, self.wind, noise, self.h[0])
        self.z_next[:], self.wind_next[:] = np.asarray(zn).reshape(-1), np.asarray(wn).reshape(-1)


class SimulatedQuadrotor:
    """The plant. ``params`` are the controller's nominal parameters; the plant applies ``config`` to them.

    Args:
        params: nominal vehicle parameters (shared with the controller).
        config: mismatch, lag, drag, wind; default :class:`PlantConfig`.
        seed: seeds the wind process.
        cylinders: obstacles (n, 4) rows (c_x, c_y, r, h) [m].
        boxes: obstacles (n, 6) rows (x_min, y_min, z_min, x_max, y_max, z_max) [m].
    """

    def __init__(self, params: QuadrotorParams, config: PlantConfig | None = None, seed: int = 0, *,
                 cylinders=None, boxes=None) -> None:
        self.params = params
        self.config = config or PlantConfig()
        self.seed = seed
        self.mass = params.mass * self.config.mass_scale
        self.inertia = tuple(j * s for j, s in zip(params.J, self.config.inertia_scale))
        self.obstacles = _Obstacles()
        self.set_obstacles(cylinders, boxes)
        self._substep: _SubstepBuffers | None = None  # built on the first step (compiled to C once, cached)
        self.reset()

    # ---- setup -------------------------------------------------------------------------------------------------
    def set_obstacles(self, cylinders=None, boxes=None) -> None:
        """Replace the obstacle set (cylinders (n,4), boxes (n,6))."""
        self.obstacles = _Obstacles(_as_rows(cylinders, 4, "cylinders"), _as_rows(boxes, 6, "boxes"))
        self._checked: tuple[np.ndarray, float] | None = None  # (position, clearance) of the last exact check

    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Restart at x0 (13,) (default: on the floor at the origin), motors at hover thrust, fresh wind."""
        from control.quadrotor import hover_state

        x0 = hover_state((0.0, 0.0, 0.0)) if x0 is None else np.asarray(x0, float)
        if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be a finite (13,) state, got shape {x0.shape}")
        self._x = x0.copy()
        self._x[Q] /= np.linalg.norm(self._x[Q])
        self._motors = np.full(4, self.mass * self.params.gravity / 4.0)
        self._rng = np.random.default_rng(self.seed)
        self._wind = np.array(self.config.wind_mean, float) + self.config.wind_std * self._rng.standard_normal(3)
        self.t = 0.0
        self.contacts: list[Contact] = []
        self.min_clearance = math.inf
        self._checked = None
        self._check_collisions()
        return self.state

    # ---- properties --------------------------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """Current state (13,) (a copy)."""
        return self._x.copy()

    @property
    def motor_forces(self) -> np.ndarray:
        """Actual (lagged) motor forces (4,) [N]."""
        return self._motors.copy()

    @property
    def wind(self) -> np.ndarray:
        """Current wind velocity (3,) [m/s]."""
        return self._wind.copy()

    @property
    def collided(self) -> bool:
        """True once the vehicle sphere has intersected any obstacle since reset."""
        return bool(self.contacts)

    # ---- simulation --------------------------------------------------------------------------------------------
    def _buffers(self) -> "_SubstepBuffers":
        if self._substep is None:
            key = (self.params, self.config, self.mass, self.inertia)
            fns = _SUBSTEP_FUNCTIONS.get(key)
            if fns is None:
                fn = self._build_substep_function()
                fns = _SUBSTEP_FUNCTIONS[key] = (fn, chunk_function(fn, SUBSTEP_CHUNK))
            self._substep = _SubstepBuffers(*fns)
        return self._substep

    def _build_substep_function(self):
        """One RK4 substep of the 17-dim plant state with the OU wind update, as a compiled CasADi function
        substep(z[17], u[4], wind[3], noise[3], h) -> (z⁺, wind⁺) — the same model as the numpy math in
        control.quadrotor, evaluated in C instead of ~40 Python derivative calls per control period."""
        import casadi as ca

        cfg, params = self.config, self.params
        z, u = ca.SX.sym("z", NX + 4), ca.SX.sym("u", 4)
        wind, noise, h = ca.SX.sym("wind", 3), ca.SX.sym("noise", 3), ca.SX.sym("h")
        drag = ca.DM(cfg.drag)
        ns = casadi_namespace()

        def deriv(zz):
            x, f = zz[:NX], zz[NX:]
            a_drag = drag * (wind - x[V]) / self.mass
            xdot = dynamics_generic(x, f, params, ns, mass=self.mass, inertia=self.inertia, a_ext=a_drag)
            fdot = (u - f) / cfg.motor_tau if cfg.motor_tau > 0 else ca.DM.zeros(4)
            return ca.vertcat(xdot, fdot)

        z0 = z if cfg.motor_tau > 0 else ca.vertcat(z[:NX], u)  # instantaneous motors follow the command
        k1 = deriv(z0)
        k2 = deriv(z0 + 0.5 * h * k1)
        k3 = deriv(z0 + 0.5 * h * k2)
        k4 = deriv(z0 + h * k3)
        zn = z0 + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        q = zn[Q.start:Q.stop] / ca.norm_2(zn[Q.start:Q.stop])
        p, v = zn[P.start:P.stop], zn[V.start:V.stop]
        w = zn[W.start:W.stop]
        if cfg.floor:
            # on the floor: no sinking, horizontal speed halved each substep (friction), rates zeroed, and the legs
            # set a vehicle within STANDING_TILT_DEG of level down level (heading kept); one tilted further lies
            # as it is (on its side: Betaflight must still see the tilt). Without this a flight controller
            # spinning up on the floor tilted and turned the free body, which then slid 10-28 cm on lift-off
            below = p[2] < 0.0
            p = ca.vertcat(p[0], p[1], ca.if_else(below, 0.0, p[2]))
            v = ca.if_else(below, ca.vertcat(0.5 * v[0], 0.5 * v[1], ca.fmax(v[2], 0.0)), v)
            q0 = z[Q.start:Q.stop]  # the attitude before the substep
            yaw = ca.atan2(2 * (q0[0] * q0[3] + q0[1] * q0[2]), 1 - 2 * (q0[2] * q0[2] + q0[3] * q0[3]))
            standing = 1 - 2 * (q0[1] * q0[1] + q0[2] * q0[2]) >= math.cos(math.radians(STANDING_TILT_DEG))
            level = ca.vertcat(ca.cos(yaw / 2), 0.0, 0.0, ca.sin(yaw / 2))
            q = ca.if_else(below, ca.if_else(standing, level, q0), q)
            w = ca.if_else(below, ca.DM.zeros(3), w)
        zn = ca.vertcat(p, v, q, w, zn[NX:])
        # exact discretisation of the OU gust process
        decay = ca.exp(-h / cfg.wind_tau)
        mean = ca.DM(cfg.wind_mean)
        wind_n = mean + decay * (wind - mean) + cfg.wind_std * ca.sqrt(1.0 - decay * decay) * noise
        return ca.Function("plant_substep", [z, u, wind, noise, h], [zn, wind_n])

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold motor commands u (4,) [N] for dt [s]; returns the new state (13,).

        Non-finite commands are treated as zero thrust (what an ESC does with garbage) rather than raising.
        """
        u = np.asarray(u, float).reshape(4)
        u = np.where(np.isfinite(u), u, 0.0)
        u = np.minimum(np.maximum(u, self.params.u_min), self.params.u_max)  # np.clip's wrapper: ~8 µs
        n_sub = max(1, int(math.ceil(dt * self.config.rate_hz - 1e-9)))
        h = dt / n_sub
        # one draw for all substeps: the same numbers, in the same order, as one draw per substep
        noise = self._rng.standard_normal((n_sub, 3))
        b = self._buffers()
        b.z[:NX], b.z[NX:], b.u[:], b.wind[:], b.h[0] = self._x, self._motors, u, self._wind, h
        done = 0
        while done < n_sub:
            k = SUBSTEP_CHUNK if n_sub - done >= SUBSTEP_CHUNK else 1
            b.noise[:k] = noise[done:done + k]
            b.run(k)
            b.z[:], b.wind[:] = b.z_next, b.wind_next
            done += k
        self._x, self._motors, self._wind = b.z[:NX].copy(), b.z[NX:].copy(), b.wind.copy()
        self.t += dt
        self._check_collisions()
        return self.state

    def clearance(self) -> float:
        """Smallest signed distance [m] between the vehicle sphere and any obstacle now (inf if none)."""
        cyl_d, box_d = sphere_clearances(self._x[P], self.params.arm_radius, self.obstacles.cylinders,
                                         self.obstacles.boxes)
        return float(min(np.min(cyl_d, initial=math.inf), np.min(box_d, initial=math.inf)))

    def _check_collisions(self) -> None:
        p = self._x[P]
        if self._checked is not None:
            # every clearance is a signed distance, so it moves by at most the distance travelled: while that
            # bound stays above both 0 and the smallest clearance so far, no contact and no new minimum can
            # have happened and the exact check (most of the plant's step in an open arena) is skipped
            p0, d0 = self._checked
            moved = math.sqrt((p[0] - p0[0]) ** 2 + (p[1] - p0[1]) ** 2 + (p[2] - p0[2]) ** 2)
            if d0 == math.inf or d0 - moved > max(self.min_clearance, 0.0):  # inf: nothing to hit
                return
        cyl_d, box_d = sphere_clearances(p, self.params.arm_radius, self.obstacles.cylinders, self.obstacles.boxes)
        d = min(float(np.min(cyl_d, initial=math.inf)), float(np.min(box_d, initial=math.inf)))
        self._checked = (p.copy(), d)
        self.min_clearance = min(self.min_clearance, d)
        for kind, ds in (("cylinder", cyl_d), ("box", box_d)):
            for i in np.flatnonzero(ds < 0.0):
                self.contacts.append(Contact(t=self.t, kind=kind, index=int(i), depth=float(-ds[i]),
                                             position=tuple(float(v) for v in self._x[P])))
