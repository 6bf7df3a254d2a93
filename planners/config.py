"""Planner configurations: one dataclass, two instances (top view, FPV). Data, not code paths.

The whole config travels inside each checkpoint (``to_dict``/``from_dict``), so a weights file alone rebuilds
the network, the schedule, the loss weights and the sampling defaults it was trained with; ``load_planner``
then samples with the sampling policy below (candidates, steps, ...: inference, not weights).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from planners.diffusion.unet import UNetConfig


@dataclass(frozen=True)
class LossWeights:
    """L = lambda_path * w_t * MSE(traj) + lambda_endpoint * 1/2 (w_s * MSE(start) + w_g * MSE(goal))."""

    lambda_path: float = 1.0
    lambda_endpoint: float = 1.0
    w_t: float = 1.0
    w_s: float = 1.0
    w_g: float = 1.0


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    ema_decay: float = 0.999
    augment: str = "dihedral"  # dihedral (8 map symmetries) | hflip | none
    # timesteps are drawn as t = floor(T * u^(1 / t_bias_power)), u ~ U(0, 1): 1 = uniform; 2 puts 75 % of the
    # samples in the noisier half, where the network must plan from the image (low-noise steps are learnt fast)
    t_bias_power: float = 2.0
    # the last ``anneal_epochs`` epochs decay the learning rate along a half cosine to ``anneal_floor`` x lr;
    # before them it is constant, so a run can stop early or be extended and still end annealed
    anneal_epochs: int = 8
    anneal_floor: float = 0.05
    # with ``PlannerConfig.occupancy_channel``: how often the known-obstacle map is withheld from the network in
    # training, wholly (``occupancy_blank``) or obstacle by obstacle (``obstacle_drop``: each connected obstacle
    # then dropped with probability 1/2), so the pixels stay the source and an obstacle nobody tracks still counts
    occupancy_blank: float = 0.2
    obstacle_drop: float = 0.3
    seed: int = 0


@dataclass(frozen=True)
class SamplingConfig:
    T: int = 100
    fast_steps: int = 5  # DDIM-style sampler
    candidates: int = 8  # K, sampled in batched forward passes
    # the first pass samples this many of the K; the rest only when none of them passes the checks (most plans
    # need one small batch; hard ones still get all K). 0 or >= K: all K in one pass
    first_batch: int = 4
    mask_threshold: float = 0.5  # probability above which a trajectory pixel counts as marked
    max_gap_px: int = 3  # decode fails if the path crosses more unmarked pixels than this
    max_length_factor: float = 4.0  # 'absurdly long': > factor * straight line + 10 px
    # known obstacle pixels (the occupancy ``plan`` gets) are inpainted as "not trajectory" at every reverse step,
    # as the start and goal are: the sample routes around them instead of being rejected for crossing them
    inpaint_occupancy: bool = True


@dataclass(frozen=True)
class PlannerConfig:
    name: str
    image_hw: tuple[int, int] = (64, 64)  # model input (rows, cols); each a multiple of patch * 2^(levels-1)
    unet: UNetConfig = field(default_factory=UNetConfig)
    loss: LossWeights = field(default_factory=LossWeights)
    train: TrainConfig = field(default_factory=TrainConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    endpoint_radius_px: float = 1.5  # start / goal discs
    traj_halfwidth_px: int = 1  # trajectory mask = path cells dilated by this (cross)
    # the known-obstacle map (the occupancy ``plan`` is given, 1 = obstacle) as the last conditioning channel,
    # after RGB (+ depth); ``unet.image_channels`` counts it
    occupancy_channel: bool = False

    def __post_init__(self):
        if self.unet.image_channels - int(self.occupancy_channel) not in (3, 4):
            raise ValueError(f"planner {self.name!r}: unet.image_channels = {self.unet.image_channels} must count RGB "
                             f"(3) [+ depth (1)] + the occupancy channel ({int(self.occupancy_channel)})")

    @property
    def depth_channel(self) -> bool:
        """Whether the condition has a depth channel (RGB-D), besides RGB and the optional occupancy."""
        return self.unet.image_channels - int(self.occupancy_channel) == 4

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PlannerConfig":
        d = dict(d)
        d["unet"] = UNetConfig.from_dict(d["unet"])
        d["loss"] = LossWeights(**d["loss"])
        d["train"] = TrainConfig(**d["train"])
        d["sampling"] = SamplingConfig(**d["sampling"])
        if "size_px" in d:  # checkpoints from before rectangular inputs
            n = d.pop("size_px")
            d["image_hw"] = (n, n)
        d["image_hw"] = tuple(d["image_hw"])
        return cls(**d)

    def replace(self, **kw) -> "PlannerConfig":
        return replace(self, **kw)


TOPVIEW = PlannerConfig(
    name="topview",
    unet=UNetConfig(image_channels=4, patch=2, widths=(16, 32, 64, 128), enc_widths=(32, 48, 64, 128)),
    occupancy_channel=True,  # RGB + the known-obstacle map
    train=TrainConfig(augment="dihedral"),
    # 4 candidates, then 12 more when none passes: 94.0 -> 95.5 % on 400 validation queries over K = 8, the
    # median plan unchanged (most pass in the first 4); the FPV planner gains nothing from it (98.0 % either way)
    sampling=SamplingConfig(candidates=16),
)

FPV = PlannerConfig(
    name="fpv",
    image_hw=(48, 64),  # the FPV camera's 87 x 58 deg field of view at 64 px across
    # RGB-D; no obstacle-map channel: its depth channel already carries that map (docs/planners.md)
    unet=UNetConfig(image_channels=4, patch=2, widths=(16, 32, 64, 128), enc_widths=(32, 48, 64, 128)),
    train=TrainConfig(augment="hflip"),
)

CONFIGS = {"topview": TOPVIEW, "fpv": FPV}


def get_config(name: str) -> PlannerConfig:
    if name not in CONFIGS:
        raise ValueError(f"unknown planner {name!r}; choose one of {sorted(CONFIGS)}")
    return CONFIGS[name]
