"""Training configs: one YAML file per model (``training/configs/*.yaml``), validated here.

A config says everything a run needs and nothing else: the network (``model``), the seeded data to build
(``data``), the optimisation (``optim``), how often to checkpoint (``checkpoint``), where to write (``output``)
and, optionally, the weights to start from (``init_from``). ``load_config(path)`` reads and validates one; an
error names the file and the field (``optim.lr: Input should be greater than 0 (got -0.1)``).

``config_hash`` is the SHA-256 of the validated config as canonical JSON (sorted keys), so two files that say
the same thing hash alike whatever their layout or comments; ``data_hash`` is the same over what the data
section builds, and names the dataset cache entry.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt, ValidationError, model_validator

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DATA_FORMAT = "planner-data/1"  # bump when what a data section builds changes for the same section


class ConfigError(ValueError):
    """A config file that cannot be read or does not validate; the message names the file and the field."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class UNetSection(_Section):
    """``planners.diffusion.unet.UNetConfig``."""

    image_channels: PositiveInt = 3
    mask_channels: Literal[3] = 3
    patch: PositiveInt = 2
    widths: tuple[PositiveInt, ...] = (16, 32, 64, 128)
    enc_widths: tuple[PositiveInt, ...] = (32, 48, 64, 128)
    mid_blocks: int = Field(1, ge=0)
    time_dim: PositiveInt = 64

    @model_validator(mode="after")
    def _levels(self):
        if len(self.widths) != len(self.enc_widths) or not self.widths:
            raise ValueError(f"widths {list(self.widths)} and enc_widths {list(self.enc_widths)} must have the same "
                             "(non-zero) number of levels")
        if self.time_dim % 2:
            raise ValueError(f"time_dim must be even, got {self.time_dim}")
        return self


class LossSection(_Section):
    """``planners.config.LossWeights``."""

    lambda_path: float = Field(1.0, ge=0)
    lambda_endpoint: float = Field(1.0, ge=0)
    w_t: float = Field(1.0, ge=0)
    w_s: float = Field(1.0, ge=0)
    w_g: float = Field(1.0, ge=0)


class ModelSection(_Section):
    """The network and what it is conditioned on (``planners.config.PlannerConfig`` minus training/sampling)."""

    image_hw: tuple[PositiveInt, PositiveInt]
    unet: UNetSection
    occupancy_channel: bool = False
    endpoint_radius_px: PositiveFloat = 1.5
    traj_halfwidth_px: int = Field(1, ge=0)
    loss: LossSection = LossSection()
    T: int = Field(100, ge=2)

    @model_validator(mode="after")
    def _shape(self):
        cell = self.unet.patch * 2 ** (len(self.unet.widths) - 1)
        if any(s % cell for s in self.image_hw):
            raise ValueError(f"image_hw {list(self.image_hw)} must be multiples of patch * 2^(levels - 1) = {cell}")
        if self.unet.image_channels - int(self.occupancy_channel) not in (3, 4):
            raise ValueError(f"unet.image_channels = {self.unet.image_channels} must count RGB (3) [+ depth (1)] "
                             f"+ the occupancy channel ({int(self.occupancy_channel)})")
        return self


class DataSection(_Section):
    """The seeded dataset (``training.planner_dataset.build_split``): sample i of a split always comes from the
    same scene seed and RNG, so the section alone rebuilds it."""

    seed: int = Field(0, ge=0)
    train: PositiveInt
    val: PositiveInt
    map_styles: float = Field(0.0, ge=0.0, lt=1.0)  # top view: this fraction from grid-map scenes
    size_px: PositiveInt | None = None  # top view: render size (default: the model's image_hw); FPV: unset


class OptimSection(_Section):
    steps: PositiveInt
    batch_size: PositiveInt
    lr: PositiveFloat
    weight_decay: float = Field(1e-4, ge=0)
    warmup_steps: int = Field(200, ge=0)
    anneal_steps: int = Field(0, ge=0)  # half-cosine down to anneal_floor x lr over the last anneal_steps steps
    anneal_floor: float = Field(0.05, ge=0, le=1)
    ema_decay: float = Field(0.999, ge=0, lt=1)
    grad_clip: PositiveFloat | None = 1.0
    seed: int = Field(0, ge=0)
    augment: Literal["dihedral", "hflip", "none"] = "none"
    t_bias_power: PositiveFloat = 2.0
    occupancy_blank: float = Field(0.2, ge=0, le=1)
    obstacle_drop: float = Field(0.3, ge=0, le=1)

    @model_validator(mode="after")
    def _consistent(self):
        if self.anneal_steps > self.steps:
            raise ValueError(f"anneal_steps ({self.anneal_steps}) must not exceed steps ({self.steps})")
        if self.occupancy_blank + self.obstacle_drop > 1:
            raise ValueError("occupancy_blank + obstacle_drop must be <= 1")
        return self


class CheckpointSection(_Section):
    every: PositiveInt = 500  # steps between checkpoints (and at the last step)


class OutputSection(_Section):
    dir: str  # run directory: checkpoints, loss curve, final weights and manifest
    export: str | None = None  # also copy the final weights (+ manifest beside them) here, e.g. planners/weights/topview.pt


class TrainingConfig(_Section):
    planner: Literal["topview", "fpv"]
    description: str = ""
    model: ModelSection
    data: DataSection
    optim: OptimSection
    checkpoint: CheckpointSection = CheckpointSection()
    output: OutputSection
    init_from: str | None = None  # a planner checkpoint to start from (training.planner_train.init_from_checkpoint)

    @model_validator(mode="after")
    def _fits(self):
        if self.planner == "topview":
            size = self.data.size_px or self.model.image_hw[0]
            if self.model.image_hw != (size, size):
                raise ValueError(f"data.size_px ({size}) must match model.image_hw {list(self.model.image_hw)} "
                                 "(top-view renders are square)")
        else:
            if self.data.size_px is not None or self.data.map_styles:
                raise ValueError("data.size_px and data.map_styles are top-view only")
            if self.model.image_hw != (48, 64):
                raise ValueError(f"model.image_hw must be [48, 64] for the FPV planner (its camera), got "
                                 f"{list(self.model.image_hw)}")
        channels = 3 + int(self.planner == "fpv") + int(self.model.occupancy_channel)
        if self.model.unet.image_channels != channels:
            raise ValueError(f"model.unet.image_channels must be {channels} for the {self.planner} planner "
                             f"(RGB{' + depth' if self.planner == 'fpv' else ''}"
                             f"{' + occupancy' if self.model.occupancy_channel else ''}), got "
                             f"{self.model.unet.image_channels}")
        if self.optim.batch_size > self.data.train:
            raise ValueError(f"optim.batch_size ({self.optim.batch_size}) exceeds data.train ({self.data.train})")
        return self

    # ---- identities ------------------------------------------------------------------------------------
    def canonical(self) -> dict:
        return self.model_dump(mode="json")

    def build_spec(self) -> dict:
        """What the data section builds, fully resolved (the dataset cache key hashes this)."""
        d = self.data.model_dump(mode="json")
        if self.planner == "topview":
            d["size_px"] = self.data.size_px or self.model.image_hw[0]
        return {"format": DATA_FORMAT, "planner": self.planner, **d}


def _sha256(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def config_hash(cfg: TrainingConfig) -> str:
    return _sha256(cfg.canonical())


def data_hash(cfg: TrainingConfig) -> str:
    return _sha256(cfg.build_spec())


def _where(loc: tuple) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def format_errors(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        where = _where(e["loc"])
        if e["type"] == "extra_forbidden":
            lines.append(f"{where}: unknown field")
        elif e["type"] == "missing":
            lines.append(f"{where}: missing (required)")
        else:
            msg = e["msg"].removeprefix("Value error, ")
            got = e.get("input")
            shown = "" if isinstance(got, dict) else f" (got {got!r})"
            lines.append(f"{where}: {msg}{shown}")
    return "\n".join(lines)


def parse_config(raw: dict, source: str = "<config>") -> TrainingConfig:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: a training config is a mapping of sections, got {type(raw).__name__}")
    try:
        return TrainingConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(f"{source}: invalid training config\n{format_errors(e)}") from None


def load_config(path: str | Path) -> TrainingConfig:
    """Read and validate a YAML training config. A bare name (``topview``) means ``training/configs/NAME.yaml``."""
    p = Path(path)
    if not p.exists() and not p.suffix and (CONFIG_DIR / f"{p}.yaml").exists():
        p = CONFIG_DIR / f"{p}.yaml"
    if not p.exists():
        have = ", ".join(sorted(q.stem for q in CONFIG_DIR.glob("*.yaml")))
        raise ConfigError(f"no training config at {path} (the repository's: {have}, in {CONFIG_DIR})")
    try:
        raw = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML: {e}") from None
    return parse_config(raw, str(p))
