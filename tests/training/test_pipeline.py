"""Training as a pipeline (``agentic-diffusion train --config F``) on the tiny config: it builds its seeded data,
lowers the loss and writes weights with a manifest; ``torchrun --nproc-per-node 2`` (gloo, CPU) draws the same
loss curve as one process; an interrupted run resumed is the uninterrupted run; a bad config names its field.

Tolerance of the several-process run: every step's loss within 1e-4 relative of the single-process loss (measured
here: ~1e-7, float rounding of the gradient all-reduce), the final EMA weights within 1e-4.
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from planners.checkpoint import load_model
from training.pipeline import MANIFEST_FORMAT, file_sha256, planner_config, train_pipeline
from training.pipeline_config import CONFIG_DIR, ConfigError, config_hash, data_hash, load_config

REPO = Path(__file__).resolve().parents[2]
TINY = CONFIG_DIR / "tiny_topview.yaml"
DDP_RTOL = 1e-4


def _quiet(*_a, **_k):
    pass


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("data_cache")


@pytest.fixture(scope="module")
def single(tmp_path_factory, cache):
    """The tiny config, one process, uninterrupted."""
    threads = torch.get_num_threads()
    out = tmp_path_factory.mktemp("single")
    try:
        res = train_pipeline(load_config(TINY), config_path=TINY, out=out, cache=cache, progress=False, threads=1,
                             log=_quiet)
    finally:
        torch.set_num_threads(threads)
    return out, res


def _state(run_dir: Path) -> dict:
    return torch.load(run_dir / "last.pt", map_location="cpu", weights_only=False)


def test_tiny_config_lowers_the_loss_and_writes_weights_with_a_manifest(single, cache):
    out, res = single
    cfg = load_config(TINY)
    curve = res["loss_curve"]
    assert len(curve) == cfg.optim.steps == res["step"]
    assert sum(curve[-4:]) / 4 < 0.3 * sum(curve[:4]) / 4, curve

    m = json.loads((out / "manifest.json").read_text())
    assert m["format"] == MANIFEST_FORMAT and m["model"] == "topview"
    assert m["config_file"] == "training/configs/tiny_topview.yaml"
    assert m["command"] == "agentic-diffusion train --config training/configs/tiny_topview.yaml"
    # the hash is that of the file's validated config, and of the config the manifest carries
    assert m["config_hash"] == config_hash(load_config(REPO / m["config_file"]))
    canon = json.dumps(m["config"], sort_keys=True, separators=(",", ":")).encode()
    assert m["config_hash"] == hashlib.sha256(canon).hexdigest()
    assert m["data"]["hash"] == data_hash(cfg) and m["data"]["n_train"] == 32 and m["data"]["n_val"] == 16
    assert m["data"]["seeds"] == {"data_seed": 0, "train_first_scene_seed": 0, "val_first_scene_seed": 1_000_000,
                                  "optim_seed": 0}
    assert Path(m["data"]["cache"]).parent == Path(cache)  # built once, by the data section's hash
    assert m["init_from"] is None
    met = m["metrics"]
    assert met["final_loss"] == curve[-1] and met["loss_curve"]["steps"] == 24
    assert met["loss_curve"]["first"] == curve[0] and met["loss_curve"]["min"] == min(curve)
    assert met["val_loss_ema"] == met["val"][-1]["loss"] and [v["step"] for v in met["val"]] == [6, 12, 18, 24]
    assert met["val"][-1]["loss"] < met["val"][0]["loss"]
    assert m["steps"] == 24 and m["global_batch"] == 8 and m["wall_time_s"] > 0
    hw = m["hardware"]
    assert hw["world_size"] == 1 and hw["torch"] == torch.__version__ and hw["device"] == "cpu" and hw["cpu"]
    assert m["weights"]["sha256"] == file_sha256(out / "weights.pt")
    # the weights are planner weights: the network the config describes, its EMA, in float16
    model, pcfg, _, info = load_model(out / "weights.pt")
    assert pcfg == planner_config(cfg, 4) and info["config_hash"] == m["config_hash"]
    assert pcfg.image_hw == (32, 32) and pcfg.occupancy_channel
    ema = _state(out)["model"]
    assert all(torch.allclose(v, ema[k], atol=1e-2) for k, v in model.state_dict().items())


def test_two_processes_under_torchrun_draw_the_single_process_loss_curve(single, cache, tmp_path):
    out, res = single
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    env.pop("WORLD_SIZE", None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--standalone",
           "-m", "training.pipeline", "--config", str(TINY), "--out", str(tmp_path / "ddp"),
           "--data-cache", str(cache), "--threads", "1", "--no-progress"]
    proc = subprocess.run(cmd, check=False, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ddp = json.loads((tmp_path / "ddp" / "loss_curve.json").read_text())["loss"]
    one = res["loss_curve"]
    assert len(ddp) == len(one) == 24
    rel = [abs(a - b) / abs(b) for a, b in zip(ddp, one)]
    assert max(rel) < DDP_RTOL, rel
    m = json.loads((tmp_path / "ddp" / "manifest.json").read_text())
    assert m["hardware"]["world_size"] == 2 and m["hardware"]["backend"] == "gloo"
    assert m["config_hash"] == json.loads((out / "manifest.json").read_text())["config_hash"]
    # the EMA networks compute the same function (compared by output: the biases of convolutions that a
    # GroupNorm follows get ~0 gradient, which Adam's normalisation turns into steps of either sign, so those
    # parameters differ by rounding while the network does not)
    (ma, _, na, _), (mb, _, nb, _) = load_model(tmp_path / "ddp" / "last.pt"), load_model(out / "last.pt")
    g = torch.Generator().manual_seed(0)
    x_t, img = torch.randn(4, 3, 32, 32, generator=g), torch.rand(4, 32, 32, 4, generator=g) * 255
    t = torch.tensor([0, 30, 60, 99])
    with torch.no_grad():
        ya, yb = ma(x_t, t, na(img.numpy())), mb(x_t, t, nb(img.numpy()))
    assert torch.allclose(ya, yb, atol=1e-4 * yb.abs().max().item()), (ya - yb).abs().max()
    assert not (tmp_path / "ddp" / "last.pt.tmp").exists()  # one writer (rank 0), atomic


def test_a_stopped_run_resumed_is_the_uninterrupted_run(single, cache, tmp_path):
    out, res = single
    cfg = load_config(TINY)
    run = tmp_path / "stopped"
    kw = {"config_path": TINY, "out": run, "cache": cache, "progress": False, "threads": 1, "log": _quiet}
    threads = torch.get_num_threads()
    try:
        half = train_pipeline(cfg, until=12, **kw)
        assert half["manifest"] is None and _state(run)["train_state"]["step"] == 12
        assert not (run / "weights.pt").exists()
        with pytest.raises(ConfigError, match="--resume"):  # a plain rerun does not clobber it
            train_pipeline(cfg, **kw)
        done = train_pipeline(cfg, resume=True, **kw)
    finally:
        torch.set_num_threads(threads)
    assert done["loss_curve"] == res["loss_curve"]  # exactly
    a, b = _state(run), _state(out)
    for part in ("model",):  # EMA
        assert all(torch.equal(a[part][k], b[part][k]) for k in b[part])
    assert all(torch.equal(a["train_state"]["model"][k], b["train_state"]["model"][k]) for k in b["model"])
    wa, wb = torch.load(run / "weights.pt", weights_only=False), torch.load(out / "weights.pt", weights_only=False)
    assert all(torch.equal(wa["model"][k], wb["model"][k]) for k in wb["model"])
    m = json.loads((run / "manifest.json").read_text())
    assert [r["from_step"] for r in m["runs"]] == [0, 12]
    # a different config does not resume this run
    other = cfg.model_copy(update={"optim": cfg.optim.model_copy(update={"lr": 1e-3})})
    with pytest.raises(ConfigError, match="another config"):
        train_pipeline(other, resume=True, **kw)


def test_a_bad_config_names_the_field(tmp_path, capsys):
    from server import cli

    text = TINY.read_text().replace("lr: 3.0e-3", "lr: -0.1").replace("mid_blocks: 1", "mid_blockz: 1")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(bad)
    msg = str(e.value)
    assert str(bad) in msg and "optim.lr: Input should be greater than 0 (got -0.1)" in msg
    assert "model.unet.mid_blockz: unknown field" in msg
    bad.write_text(TINY.read_text().replace("steps: 24", "steps: many").replace("image_hw: [32, 32]",
                                                                                 "image_hw: [30, 30]"))
    msg = str(pytest.raises(ConfigError, load_config, bad).value)
    assert "optim.steps: Input should be a valid integer" in msg and "model: image_hw [30, 30] must be multiples" in msg
    bad.write_text("planner: topview\nmodel: {image_hw: [32, 32], unet: {image_channels: 4}}\n")
    msg = str(pytest.raises(ConfigError, load_config, bad).value)
    assert "data: missing" in msg and "optim: missing" in msg and "output: missing" in msg
    # through the command line: exit 2, the field on stderr, nothing trained
    bad.write_text(TINY.read_text().replace("batch_size: 8", "batch_size: 0"))
    assert cli.main(["train", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "optim.batch_size: Input should be greater than 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert cli.main(["train", "--config", str(TINY), "--epochs", "3"]) == 2  # the --planner run's options
    assert "--epochs" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["topview", "fpv"])
def test_the_full_configs_describe_the_committed_weights_and_their_manifests_name_them(name):
    """Each committed planner weight file has a manifest beside it naming its config; the config builds the same
    network, conditioning and loss as the weights carry (only training settings may differ)."""
    weights = REPO / "planners" / "weights" / f"{name}.pt"
    if not weights.exists():
        pytest.skip(f"no committed {name} weights")
    m = json.loads(weights.with_name(f"{name}.manifest.json").read_text())
    assert m["format"] == MANIFEST_FORMAT and m["config_file"] == f"training/configs/{name}.yaml"
    assert m["command"] == f"agentic-diffusion train --config training/configs/{name}.yaml"
    assert m["weights"]["sha256"] == file_sha256(weights)
    cfg = load_config(REPO / m["config_file"])
    assert cfg.output.export == f"planners/weights/{name}.pt"
    _, committed, _, _ = load_model(weights)
    built = planner_config(cfg, 312)

    def arch(c):
        return {k: v for k, v in c.to_dict().items() if k not in ("train", "sampling")}

    assert arch(built) == arch(committed) and built.sampling.T == committed.sampling.T
    assert built.train.augment == committed.train.augment
