"""The site file: where a deployment's arena, cameras, motion capture and drone are (YAML, docs/site.md).

``load_site(path)`` reads and validates one; every error is a :class:`SiteError` whose lines name the field path
(``top_camera.source``) and say what to try. Relative paths resolve against the site file's folder. Two kinds:

- ``kind: sim`` — the embedded default, the simulated arena (a scenario name or file and a seed); nothing else.
- ``kind: lab`` — a real site: the arena box and geofence margins, the surveyed obstacles, the fixed top camera
  (device index, URL, video file or image folder + its ``calibrate top-view`` file), the drone's FPV camera
  (zenoh stream or image folders + intrinsics + mount), motion capture (NatNet or zenoh; the drone's rigid body
  and the tracked objects by rigid-body name) and the drone's onboard endpoint and certificate folder; a fleet
  lists its drones under ``drones:`` instead (one arena, one top camera and one motion capture shared, each drone
  with its own endpoint, rigid body, FPV camera and certificates), optionally all behind one zenoh ``router:``.
  ``LabSite.drone_entries()`` gives the drones in either form.

This module only describes the site; ``sensors/`` opens its devices and ``tools/site.py`` assembles the tools'
context from it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from world import catalogue
from world.scene import Arena, SceneObject, Shape

DOCS_HINT = "see docs/site.md for every field"
CALIBRATE_TOP_HINT = ("make it with `agentic-diffusion calibrate top-view --image F --markers markers.yaml "
                      "--intrinsics F --out PATH`")
_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")
_DRONE_ID = r"^[A-Za-z0-9_-]{1,32}$"  # the same rule as server.settings.Settings.drone_id


class SiteError(ValueError):
    """A site file that cannot be used; the message names each bad field and what to try."""


SITE_FIELDS_ERROR = "site_fields"  # the error type of a check across fields: its context names each field


def _field_problems(problems: list[tuple[str, str]]) -> PydanticCustomError:
    """A check across fields, reported under the fields it is about (``format_errors`` prints each ``(path,
    message)`` as a line of its own): a model validator's own error would only say '(top level)'."""
    summary = "; ".join(f"{path}: {message}" for path, message in problems)
    return PydanticCustomError(SITE_FIELDS_ERROR, "{summary}", {"summary": summary, "problems": problems})


def _resolve(value: Path, info: ValidationInfo) -> Path:
    """A relative path is relative to the site file's folder (``context={'base': folder}``)."""
    value = Path(value).expanduser()
    base = (info.context or {}).get("base")
    return value if value.is_absolute() or base is None else (Path(base) / value).resolve()


def _existing_file(value: Path, info: ValidationInfo) -> Path:
    value = _resolve(value, info)
    if not value.is_file():
        raise ValueError(f"no file {str(value)!r}")
    return value


def _existing_dir(value: Path, info: ValidationInfo) -> Path:
    value = _resolve(value, info)
    if not value.is_dir():
        raise ValueError(f"no folder {str(value)!r}")
    return value


SitePath = Annotated[Path, AfterValidator(_resolve)]
ExistingFile = Annotated[Path, AfterValidator(_existing_file)]
ExistingDir = Annotated[Path, AfterValidator(_existing_dir)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---- arena ----------------------------------------------------------------------------------------------------
class GeofenceMargins(_Section):
    """How far inside the arena the drone must stay: the ground validates goals against it and the onboard node
    enforces the same box (``drone_link.onboard.geofence.Geofence.from_arena``)."""

    margin_m: float = Field(0.2, ge=0.0, description="sideways margin inside the arena's walls [m]")
    ceiling_margin_m: float = Field(0.3, ge=0.0, description="margin below the ceiling [m]")


class SurveyedObstacle(_Section):
    """An obstacle measured on the floor (the NMPC and the goal checks avoid it; it carries no name on purpose:
    the tools find targets in pixels, never from this list). Boxes: size (length along yaw, width, height);
    cylinders: (diameter, diameter, height)."""

    shape: Shape = Shape.BOX
    x: float
    y: float
    yaw: float = 0.0
    size: tuple[float, float, float]

    @field_validator("size")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0:
            raise ValueError("every size must be > 0 m (length, width, height)")
        return v


# ---- cameras --------------------------------------------------------------------------------------------------
class CameraSource(_Section):
    """Where frames come from: exactly one of an OpenCV device index, a URL (RTSP/HTTP, anything OpenCV's FFmpeg
    opens), a video file, or a folder of images (read sorted by name)."""

    kind: Literal["device", "url", "file", "folder"]
    device: int | None = None
    url: str | None = None
    path: Path | None = None

    @property
    def label(self) -> str:
        return str(self.device if self.kind == "device" else self.url if self.kind == "url" else self.path)


def _camera_source(value: Any, info: ValidationInfo) -> CameraSource:
    if isinstance(value, CameraSource):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ValueError("give an OpenCV device index (0), a URL (rtsp://...), a video file or an image folder")
    if isinstance(value, int):
        if value < 0:
            raise ValueError("a device index is >= 0 (0 is the first camera, /dev/video0)")
        return CameraSource(kind="device", device=value)
    if _URL.match(value):
        return CameraSource(kind="url", url=value)
    path = _resolve(Path(value), info)
    if path.is_dir():
        return CameraSource(kind="folder", path=path)
    if path.is_file():
        return CameraSource(kind="file", path=path)
    raise ValueError(f"{str(path)!r} is neither a folder of images nor a video file, and not a URL (scheme://...)")


class TopCamera(_Section):
    """The fixed camera over the arena. Its frames are undistorted with the calibration before the tools see
    them, so the tools' pinhole model (``world.camera.PinholeCamera``) is exact."""

    source: Annotated[CameraSource, Field(description="device index, URL, video file or image folder")]
    calibration: SitePath = Field(description="the `calibrate top-view` file (intrinsics, distortion, pose)")
    width: int = Field(gt=0, le=8192, description="image width the camera delivers and was calibrated at [px]")
    height: int = Field(gt=0, le=8192, description="image height [px]")
    timeout_s: float = Field(2.0, gt=0.0, le=60.0, description="no frame for this long = the camera is silent")
    loop: bool = Field(True, description="image folder: start again after the last image")

    @field_validator("source", mode="before")
    @classmethod
    def _source(cls, v: Any, info: ValidationInfo) -> CameraSource:
        return _camera_source(v, info)

    @field_validator("calibration")
    @classmethod
    def _calibration_exists(cls, v: Path) -> Path:
        if not v.is_file():
            raise ValueError(f"no calibration file {str(v)!r}; {CALIBRATE_TOP_HINT}")
        return v


class PinholeIntrinsics(_Section):
    """A pinhole camera's intrinsics at ``width`` x ``height`` (OpenCV pixel convention)."""

    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    fx: float = Field(gt=0.0)
    fy: float = Field(gt=0.0)
    cx: float
    cy: float


class Mount(_Section):
    """Where the FPV camera sits on the body (FLU: x forward, y left, z up) and how far it looks down."""

    offset_m: tuple[float, float, float] = (0.06, 0.0, 0.0)
    pitch_down_deg: float = Field(25.0, ge=-90.0, le=90.0)


class FpvZenoh(_Section):
    """Colour + aligned depth the onboard computer's RealSense publisher sends over the drone's link (its keys are
    the link's, under the drone's id, so the link's mutual TLS and access control cover them)."""

    kind: Literal["zenoh"]
    intrinsics: PinholeIntrinsics
    mount: Mount = Mount()
    timeout_s: float = Field(1.0, gt=0.0, le=60.0)


class FpvFolder(_Section):
    """Recorded FPV frames: colour images in ``rgb`` and, under the same file stem, 16-bit depth PNGs in
    ``depth`` (``depth_scale_m`` metres per unit: 0.001 is the RealSense's millimetres; 0 = no reading)."""

    kind: Literal["folder"]
    rgb: ExistingDir
    depth: ExistingDir | None = None
    depth_scale_m: float = Field(0.001, gt=0.0)
    loop: bool = True
    intrinsics: PinholeIntrinsics
    mount: Mount = Mount()


# ---- motion capture ---------------------------------------------------------------------------------------------
class _MocapCommon(_Section):
    drone_body: str | None = Field(None, min_length=1, description="rigid-body name of the drone (the `drone:` "
                                   "form; with `drones:` each drone names its own `mocap_body`)")
    tracked_objects: dict[str, str] = Field(default_factory=dict,
                                            description="rigid-body name -> catalogue category (world.catalogue)")
    stale_timeout_s: float = Field(0.5, gt=0.0, le=10.0, description="a body older than this is not reported")

    @field_validator("tracked_objects")
    @classmethod
    def _known_categories(cls, v: dict[str, str]) -> dict[str, str]:
        keys = {}
        for body, category in v.items():
            try:
                keys[body] = catalogue.kind(category).key  # an alias ('suitcase') stands for its key
            except catalogue.UnknownObjectKind:
                known = ", ".join(sorted(catalogue.CATALOGUE)[:12])
                raise ValueError(f"rigid body {body!r}: unknown category {category!r}; use a catalogue key "
                                 f"({known}, ...; world/catalogue.py)") from None
        return keys

    @model_validator(mode="after")
    def _drone_not_an_object(self):
        if self.drone_body is not None and self.drone_body in self.tracked_objects:
            raise ValueError(f"{self.drone_body!r} is the drone's body; remove it from tracked_objects")
        return self


class MocapNatNet(_MocapCommon):
    """OptiTrack Motive streaming over NatNet (Motive's defaults: command 1510, data 1511, multicast
    239.255.42.99)."""

    kind: Literal["natnet"]
    server: str = Field(min_length=1, description="the Motive PC's address")
    local: str = Field("0.0.0.0", description="this machine's address on the mocap network")
    command_port: int = Field(1510, ge=1, le=65535)
    data_port: int = Field(1511, ge=1, le=65535)
    multicast: str | None = Field("239.255.42.99", description="multicast group; null = unicast")


class MocapZenoh(_MocapCommon):
    """Poses published over the drone's link (e.g. by a VICON bridge), one key per rigid body under the drone's
    id (the link's keys, covered by its mutual TLS and access control)."""

    kind: Literal["zenoh"]


# ---- the drone ----------------------------------------------------------------------------------------------------
_ENDPOINT = r"^[a-z-]+/.+"
Fpv = Annotated[FpvZenoh | FpvFolder, Field(discriminator="kind")]


class DroneEndpoint(_Section):
    """The onboard computer (``agentic-diffusion onboard --listen ENDPOINT --certs DIR`` runs there). ``certs`` is a
    `keys init` folder with the ground identity — the same folder ``serve --link-certs`` / AD_LINK_CERTS take, and
    those are used when it is left out; beyond loopback certificates are required and the endpoint must be
    ``tls/``. The endpoint is left out when the site names a ``router:`` (the ground then reaches the drone
    through it)."""

    id: str = Field("drone0", pattern=_DRONE_ID)
    endpoint: str | None = Field(None, pattern=_ENDPOINT, description="zenoh endpoint, e.g. tls/192.168.1.20:7447")
    certs: ExistingDir | None = None


class FleetDrone(DroneEndpoint):
    """One drone of a fleet (``drones:``): the single drone's fields, an id that must be given (a fleet has no
    default), its motion-capture rigid body and, unless the site-wide ``fpv:`` describes every drone's camera,
    its own FPV camera."""

    id: str = Field(pattern=_DRONE_ID)
    mocap_body: str = Field(min_length=1, description="the drone's rigid-body name in the motion capture")
    fpv: Fpv | None = None


class DroneEntry(_Section):
    """One drone of a site, whichever form the file used: what ``tools/site.py`` connects and opens for it.
    ``endpoint`` is None when the site's ``router`` reaches the drone."""

    id: str
    endpoint: str | None
    certs: Path | None
    mocap_body: str
    fpv: Fpv


# ---- the site -----------------------------------------------------------------------------------------------------
class SimSite(_Section):
    """The embedded default: the simulated arena, exactly as ``serve`` with no site."""

    name: str = "simulated arena"
    kind: Literal["sim"]
    scenario: str | None = Field(None, description="scenario name or file; null = the generated arena")
    seed: int = Field(0, ge=0, le=2**31 - 1)


_FLEET_BODY = "with `drones:` each drone names its own rigid body (drones.N.mocap_body); remove it here"
_OWN_ID = "give each drone its own id"
_OWN_BODY = "give each drone its own rigid body"


class LabSite(_Section):
    """A real site: one drone (``drone:``, with the site-wide ``fpv:`` and ``mocap.drone_body``) or a fleet
    (``drones:``) sharing the arena, the top camera and the motion capture."""

    name: str = Field(min_length=1)
    kind: Literal["lab"]
    arena: Arena
    geofence: GeofenceMargins = GeofenceMargins()
    obstacles: list[SurveyedObstacle] = Field(default_factory=list)
    top_camera: TopCamera
    fpv: Fpv | None = None
    mocap: Annotated[MocapNatNet | MocapZenoh, Field(discriminator="kind")]
    router: str | None = Field(None, pattern=_ENDPOINT, description="the fleet's zenoh router, e.g. "
                               "tls/192.168.1.2:7447: the ground joins it as a client")
    drone: DroneEndpoint | None = None
    drones: list[FleetDrone] | None = Field(None, min_length=1)

    @field_validator("arena")
    @classmethod
    def _arena_not_empty(cls, a: Arena) -> Arena:
        if a.xmax <= a.xmin or a.ymax <= a.ymin or a.ceiling <= 0:
            raise ValueError("need xmin < xmax, ymin < ymax and ceiling > 0 [m]")
        return a

    @model_validator(mode="after")
    def _geofence_fits(self):
        a, g = self.arena, self.geofence
        if 2 * g.margin_m >= min(a.xmax - a.xmin, a.ymax - a.ymin) or g.ceiling_margin_m >= a.ceiling:
            raise _field_problems([("geofence", "the margins leave no room inside the arena; make them smaller")])
        return self

    @model_validator(mode="after")
    def _drones_fit(self):
        if self.drone is not None and self.drones is not None:
            problems = [("drones", ("give `drone:` (one drone) or `drones:` (a fleet), not both; move the drone "
                                    "into the list or remove the list"))]
        elif self.drone is None and self.drones is None:
            problems = [("drone", "Field required — add it (or `drones:`, one entry per drone, for a fleet)")]
        else:
            problems = self._single_problems() if self.drones is None else self._fleet_problems()
        if problems:
            raise _field_problems(problems)
        return self

    def _endpoint_problem(self, path: str, endpoint: str | None) -> list[tuple[str, str]]:
        if endpoint is None and self.router is None:
            return [(path, ("Field required — add where `agentic-diffusion onboard` listens (e.g. "
                            "tls/192.168.1.20:7447), or a fleet `router:`"))]
        if endpoint is not None and self.router is not None:
            return [(path, (f"with `router: {self.router}` the ground reaches every drone through the router "
                            "only; remove the endpoint (or the router)"))]
        return []

    def _single_problems(self) -> list[tuple[str, str]]:
        problems = self._endpoint_problem("drone.endpoint", self.drone.endpoint)
        if self.mocap.drone_body is None:
            problems.append(("mocap.drone_body", "Field required — add the drone's rigid-body name"))
        if self.fpv is None:
            problems.append(("fpv", "Field required — add it"))
        return problems

    def _fleet_problems(self) -> list[tuple[str, str]]:
        problems: list[tuple[str, str]] = []
        if self.mocap.drone_body is not None:
            problems.append(("mocap.drone_body", _FLEET_BODY))
        first_id: dict[str, int] = {}
        first_body: dict[str, int] = {}
        for i, d in enumerate(self.drones):
            where = f"drones.{i}"
            problems += self._endpoint_problem(f"{where}.endpoint", d.endpoint)
            if d.id in first_id:
                problems.append((f"{where}.id", f"drone id {d.id!r} is drones.{first_id[d.id]}'s too; " + _OWN_ID))
            if d.mocap_body in first_body:
                problems.append((f"{where}.mocap_body",
                                 f"rigid body {d.mocap_body!r} is drones.{first_body[d.mocap_body]}'s too; " + _OWN_BODY))
            if d.mocap_body in self.mocap.tracked_objects:
                problems.append((f"{where}.mocap_body",
                                 f"{d.mocap_body!r} is a drone's body; remove it from mocap.tracked_objects"))
            if d.fpv is None and self.fpv is None:
                problems.append((f"{where}.fpv", "Field required — add it, or a site-wide `fpv:` for every drone"))
            first_id.setdefault(d.id, i)
            first_body.setdefault(d.mocap_body, i)
        return problems

    def drone_entries(self) -> list[DroneEntry]:
        """Every drone of the site in the file's order, whichever form the file used (``drone:`` is a list of one)."""
        if self.drones is None:
            d = self.drone
            return [DroneEntry(id=d.id, endpoint=d.endpoint, certs=d.certs, mocap_body=self.mocap.drone_body,
                               fpv=self.fpv)]
        return [DroneEntry(id=d.id, endpoint=d.endpoint, certs=d.certs, mocap_body=d.mocap_body, fpv=d.fpv or self.fpv)
                for d in self.drones]

    def drone_entry(self, drone_id: str | None = None) -> DroneEntry:
        """The drone ``drone_id`` of the site; None: its only drone. SiteError when there is no such drone, or
        none was named and the site has several."""
        entries = self.drone_entries()
        if drone_id is None and len(entries) == 1:
            return entries[0]
        ids = ", ".join(e.id for e in entries)
        if drone_id is None:
            raise SiteError(f"site {self.name!r} has {len(entries)} drones ({ids}); name one")
        for e in entries:
            if e.id == drone_id:
                return e
        raise SiteError(f"site {self.name!r} has no drone {drone_id!r}; its drones are {ids}")

    def obstacle_objects(self) -> tuple[SceneObject, ...]:
        """The surveyed obstacles as scene objects (anonymous: 'obstacle_i', category 'obstacle')."""
        return tuple(SceneObject(id=f"obstacle_{i}", category="obstacle", shape=o.shape, x=o.x, y=o.y, yaw=o.yaw,
                                 size=o.size) for i, o in enumerate(self.obstacles))


Site = Annotated[SimSite | LabSite, Field(discriminator="kind")]


class _SiteFile(BaseModel):
    site: Site


def _where(loc: tuple) -> str:
    parts = [str(p) for p in loc[1:] if p not in ("sim", "lab", "zenoh", "folder", "natnet")
             and not str(p).startswith("function-")]
    return ".".join(parts) or "(top level)"


_HINTS = {
    "missing": "add it",
    "extra_forbidden": "not a field here: check its spelling or remove it",
    "union_tag_invalid": "use one of the kinds listed",
    "union_tag_not_found": "add 'kind:'",
}


def format_errors(exc: ValidationError, source: str) -> str:
    lines = []
    for err in exc.errors(include_url=False, include_input=False):
        if err["type"] == SITE_FIELDS_ERROR:  # a check across fields: each problem under its own field
            lines += [f"  {path}: {message}" for path, message in err["ctx"]["problems"]]
            continue
        msg = err["msg"].removeprefix("Value error, ")
        hint = _HINTS.get(err["type"])
        lines.append(f"  {_where(err['loc'])}: {msg}" + (f" — {hint}" if hint else ""))
    return "\n".join([f"{source}: {len(lines)} problem(s) ({DOCS_HINT}):", *lines])


def parse_site(data: Any, *, base: Path | None = None, source: str = "site") -> SimSite | LabSite:
    """Validate an already-parsed site mapping; relative paths resolve against ``base``."""
    if not isinstance(data, dict):
        raise SiteError(f"{source}: a site file is a mapping (name:, kind: sim|lab, ...); {DOCS_HINT}")
    try:
        return _SiteFile.model_validate({"site": data}, context={"base": base}).site
    except ValidationError as exc:
        raise SiteError(format_errors(exc, source)) from None


def load_site(path: Path | str) -> SimSite | LabSite:
    """Read and validate the site file at ``path``."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise SiteError(f"no site file {str(path)!r}; write one ({DOCS_HINT}, sites/ has examples)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise SiteError(f"{path}:{where} is not valid YAML ({getattr(exc, 'problem', exc)}); fix the "
                        "indentation or quoting there") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SiteError(f"cannot read site file {str(path)!r}: {exc}") from None
    return parse_site(data, base=path.resolve().parent, source=str(path))
