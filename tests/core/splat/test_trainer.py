"""Training: it learns, resumes exactly, reports progress, evaluates; densification surgery."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from core.errors import TesseraError
from core.io.ply import read_ply
from core.splat.evaluate import EvalConfig, background_haze, evaluate_file
from core.splat.strategy import DefaultStrategy, DensifyConfig
from core.splat.trainer import TrainConfig, Trainer, TrainHooks, train
from tests.conftest import ROOT
from tests.helpers.splat_scene import make_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_scene(tmp_path_factory.mktemp("scene"))


@pytest.fixture(scope="module")
def alpha_scene(tmp_path_factory):
    return make_scene(tmp_path_factory.mktemp("alpha_scene"), alpha=True)


def config(scene, out, **kw):
    base = dict(scene=scene, out=out, steps=60, init_points=400, checkpoint_every=20, sh_degree=1,
                sh_every=30, densify=DensifyConfig(refine_start=10, refine_every=10, reset_every=40,
                                                   refine_stop=50))
    base.update(kw)
    return TrainConfig(**base)


def test_training_improves_held_out_psnr(scene, tmp_path):
    cfg = config(scene, tmp_path, steps=150)
    trainer = Trainer(cfg)
    before = trainer.evaluate()["psnr"]
    for _ in range(cfg.steps):
        trainer.step()
    after = trainer.evaluate()
    assert after["views"] == 2
    assert after["psnr"] > before + 3.0, (before, after)


def test_step_background_recomposites_the_photo_on_a_colour_fixed_by_seed_and_step(alpha_scene, tmp_path):
    trainer = Trainer(config(alpha_scene, tmp_path / "out", random_background=True))
    view = trainer.train_views[0]
    bg, target = trainer.step_background(7, view)
    assert torch.equal(bg, trainer.step_background(7, view)[0]) and not torch.equal(bg, trainer.step_background(8, view)[0])
    clear, solid = view.alpha < 1e-6, view.alpha > 1 - 1e-6
    assert clear.any() and solid.any()
    torch.testing.assert_close(target[clear], bg.expand(int(clear.sum()), 3))  # transparent: the colour
    torch.testing.assert_close(target[solid], view.image[solid])  # opaque: the photo
    plain = Trainer(config(alpha_scene, tmp_path / "plain"))
    assert plain.step_background(7, plain.train_views[0])[1] is plain.train_views[0].image


def test_random_background_learns_no_haze_where_the_photos_are_transparent(alpha_scene, tmp_path):
    haze, psnr = {}, {}
    for flag in (False, True):  # many random initial points, no opacity reset: haze to remove
        cfg = config(alpha_scene, tmp_path / str(flag), steps=400, init_points=2000, random_background=flag,
                     densify=DensifyConfig(refine_start=10, refine_every=10, reset_every=10_000, refine_stop=200))
        trainer = Trainer(cfg)
        assert trainer.train_views[0].alpha is not None
        while trainer.step_count < cfg.steps:
            trainer.step()
        haze[flag] = background_haze(trainer.params, trainer.train_views, trainer.bg)
        psnr[flag] = trainer.evaluate()["psnr"]
    assert haze[False] > 0.15, haze  # on white, white haze costs nothing: it stays
    assert haze[True] < 0.3 * haze[False], haze
    assert psnr[True] > psnr[False] - 2.0, psnr  # scored on white, where the other was trained


@pytest.mark.parametrize("extra", [[], ["--blocks", "2", "--workers", "2"]])
def test_random_background_on_photos_without_alpha_is_one_line_exit_2(scene, tmp_path, extra):
    out = tmp_path / "run"
    out.mkdir()  # an empty folder the user made: left as it was
    r = subprocess.run([sys.executable, "-m", "core", "train", "--scene", str(scene), "--out", str(out),
                        "--steps", "5", "--random-background", *extra], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "alpha channel" in r.stderr and ".png" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("random_background", [False, True])
def test_resume_is_exact(scene, alpha_scene, tmp_path, random_background):
    cfg = config(alpha_scene if random_background else scene, tmp_path / "a", random_background=random_background)
    straight = train(cfg)
    interrupted = Trainer(cfg)  # the same run, stopped at step 40 ...
    for _ in range(40):
        interrupted.step()
    interrupted.checkpoint(tmp_path / "ckpt.pt")
    resumed = Trainer(cfg)  # ... and continued in a fresh process state
    resumed.restore(tmp_path / "ckpt.pt")
    assert resumed.step_count == 40
    while resumed.step_count < cfg.steps:
        resumed.step()
    assert any(r.cloned or r.split for r in straight.log)  # densification happened
    assert any(r.pruned for r in resumed.log[40:])  # and after the resume point
    for name, p in straight.params.items():
        assert torch.equal(p.data, resumed.params[name].data), name
    assert [r.loss for r in straight.log] == [r.loss for r in resumed.log]
    g = read_ply(tmp_path / "a" / "gaussians.ply")
    np.testing.assert_array_equal(g.means, straight.params["means"].detach().numpy())
    assert g.sh_degree == 1


def test_a_checkpoint_resumes_only_at_its_lr_scales(scene, tmp_path):
    # a block's trainer steps at lrs x its visibility scale (position lr: x scene / block
    # extent too): a resume with other values (--no-visibility-lr) would change every lr midway
    cfg = config(scene, tmp_path / "a")
    t = Trainer(cfg, lr_scale=1.5, means_lr_scale=2.0)
    assert t.optimizers["means"].param_groups[0]["lr"] == pytest.approx(cfg.lr_means * t.extent * 2.0)
    assert t.optimizers["sh0"].param_groups[0]["lr"] == pytest.approx(cfg.lr_sh0 * 1.5)
    t.step()
    t.checkpoint(tmp_path / "scaled.pt")
    with pytest.raises(TesseraError, match=r"lrs x 1\.5 \(position x 2\), now x 1 \(1;"):
        Trainer(cfg).restore(tmp_path / "scaled.pt")
    with pytest.raises(TesseraError, match="cannot resume"):
        Trainer(cfg, lr_scale=1.5).restore(tmp_path / "scaled.pt")
    Trainer(cfg, lr_scale=1.5, means_lr_scale=2.0).restore(tmp_path / "scaled.pt")  # the same values resume
    old = torch.load(tmp_path / "scaled.pt", weights_only=False)
    del old["lr_scale"], old["means_lr_scale"]
    torch.save(old, tmp_path / "old.pt")
    Trainer(cfg).restore(tmp_path / "old.pt")  # a checkpoint from before the scales: x 1
    with pytest.raises(TesseraError, match="cannot resume"):
        Trainer(cfg, lr_scale=1.5, means_lr_scale=2.0).restore(tmp_path / "old.pt")


def test_cli_resume_continues_to_the_same_step_count(scene, tmp_path):
    train(config(scene, tmp_path, steps=40, checkpoint_every=20))
    again = train(config(scene, tmp_path, steps=60, checkpoint_every=20, resume=True))
    assert again.step_count == 60 and len(again.log) == 60


def test_progress_json_and_eval_cli(scene, tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "core", "train", "--scene", str(scene), "--out", str(out),
                        "--steps", "20", "--init-points", "200", "--progress-json", "--progress-every", "5"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    assert [rec["step"] for rec in lines] == [5, 10, 15, 20]
    assert set(lines[0]) >= {"step", "loss", "psnr", "gaussians", "eta_s"}
    report = evaluate_file(EvalConfig(scene=scene, gaussians=out / "gaussians.ply"))
    assert len(report["views"]) == 2 and np.isfinite(report["psnr"])
    assert (out / "eval" / "report.json").is_file() and (out / "eval" / "training_curve.png").is_file()
    assert len(list((out / "eval" / "renders").glob("*.png"))) == 2


def test_bad_scene_is_a_clean_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "core", "train", "--scene", str(tmp_path), "--out",
                        str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "not a scene folder" in r.stderr


def test_densify_surgery_keeps_optimizer_rows_aligned():
    n = 6
    params = {"means": torch.nn.Parameter(torch.arange(n * 3, dtype=torch.float32).reshape(n, 3)),
              "quats": torch.nn.Parameter(torch.tensor([[1.0, 0, 0, 0]] * n)),
              "log_scales": torch.nn.Parameter(torch.log(torch.tensor([[0.001] * 3] * 3 + [[0.5] * 3] * 3))),
              "opacity_logits": torch.nn.Parameter(torch.tensor([2.0, 2, -9, 2, 2, 2])),
              "sh0": torch.nn.Parameter(torch.zeros(n, 1, 3)), "shN": torch.nn.Parameter(torch.zeros(n, 3, 3))}
    optimizers = {k: torch.optim.Adam([p], lr=0.1) for k, p in params.items()}
    for k, p in params.items():  # give Adam a state whose rows identify the Gaussians
        p.grad = torch.ones_like(p)
        optimizers[k].step()
        optimizers[k].state[p]["exp_avg"] = torch.arange(n, dtype=torch.float32).view(-1, *[1] * (p.ndim - 1)).expand_as(p).clone()
    strat = DefaultStrategy(DensifyConfig(grow_scale3d=0.01), scene_extent=1.0, n=n)
    strat.state.grad2d = torch.tensor([1.0, 0, 0, 1.0, 0, 0])  # 0: small → clone; 3: large → split
    strat.state.count = torch.ones(n)
    parent = params["log_scales"].data[3].clone()
    report = strat._refine(step=100, params=params, optimizers=optimizers)
    assert report == dict(cloned=1, split=1, pruned=1)  # 2 is transparent
    # survivors 0 1 3 4 5, clone of 0 appended, 3 replaced by two children at the end
    assert len(params["means"]) == 5 + 1 + 2 - 1
    for k, p in params.items():
        st = optimizers[k].state[p]
        assert st["exp_avg"].shape == p.shape
        ids = st["exp_avg"].reshape(len(p), -1)[:, 0].tolist()
        assert ids == [0, 1, 4, 5, 0, 0, 0]  # kept rows keep their state, new rows start at 0
    kids = params["log_scales"].data[-2:]
    torch.testing.assert_close(kids, (parent - np.log(1.6)).expand(2, 3))


def test_densification_leaves_held_rows_alone():
    # the rows a blockwise halo holds (tag HELD: values from the block that trains them) are
    # never pruned, cloned or split, whatever their opacity, scale and gradient; the rest are
    from core.splat.strategy import HELD

    n = 6
    params = {"means": torch.nn.Parameter(torch.arange(n * 3, dtype=torch.float32).reshape(n, 3)),
              "quats": torch.nn.Parameter(torch.tensor([[1.0, 0, 0, 0]] * n)),
              "log_scales": torch.nn.Parameter(torch.log(torch.tensor([[0.001] * 3] * 3 + [[0.5] * 3] * 3))),
              "opacity_logits": torch.nn.Parameter(torch.tensor([2.0, 2, -9, 2, 2, -9])),
              "sh0": torch.nn.Parameter(torch.zeros(n, 1, 3)), "shN": torch.nn.Parameter(torch.zeros(n, 3, 3))}
    optimizers = {k: torch.optim.Adam([p], lr=0.1) for k, p in params.items()}
    tags = torch.tensor([HELD, -1, HELD, HELD, -1, -1])  # 0 would clone, 2 be pruned, 3 split
    strat = DefaultStrategy(DensifyConfig(grow_scale3d=0.01), scene_extent=1.0, n=n, tags=tags)
    strat.state.grad2d = torch.tensor([1.0, 1.0, 0, 1.0, 1.0, 0])  # 1: clone, 4: split, 5: pruned
    strat.state.count = torch.ones(n)
    before = params["means"].data.clone()
    report = strat._refine(step=100, params=params, optimizers=optimizers)
    assert report == dict(cloned=1, split=1, pruned=1)
    # survivors 0-4 (5 pruned), 1's clone appended, 4 replaced by two children at the end
    assert strat.tags.tolist() == [HELD, -1, HELD, HELD, -1, -1, -1]
    torch.testing.assert_close(params["means"].data[[0, 2, 3]], before[[0, 2, 3]])  # the held rows, unchanged
    torch.testing.assert_close(params["means"].data[[1, 4]], before[[1, 1]])


def test_unavailable_device_is_a_clean_cli_error(scene, tmp_path, capsys, monkeypatch):
    from core.cli import main

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # as on this CPU machine
    base = ["train", "--scene", str(scene), "--out", str(tmp_path / "o"), "--steps", "1"]
    assert main(base + ["--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "'cuda' is not available" in err and len(err.strip().splitlines()) == 1
    assert main(base + ["--device", "cuda", "--blocks", "2"]) == 2
    assert "blockwise training" in capsys.readouterr().err
    assert main(base + ["--device", "tpu"]) == 2
    assert "unknown device 'tpu'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_trainer_puts_parameters_and_images_on_its_device(scene, tmp_path):
    trainer = Trainer(config(scene, tmp_path, device="cpu"))
    assert trainer.device == torch.device("cpu") and trainer.cfg.device == "cpu"
    assert all(p.device.type == "cpu" for p in trainer.params.values())
    assert trainer.train_views[0].image.device.type == "cpu"


def test_image_of_another_size_than_declared_is_refused(tmp_path, capsys):
    from PIL import Image

    from core.cli import main

    root = make_scene(tmp_path / "s", n_views=4, size=16)
    Image.new("RGB", (20, 16)).save(root / "images" / "001.png")
    assert main(["train", "--scene", str(root), "--out", str(tmp_path / "o"), "--steps", "2"]) == 2
    err = capsys.readouterr().err
    assert "001.png: image is 20x16 but its camera declares 16x16" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def trained(scene, tmp_path_factory):
    """A field trained 120 steps to SH degree 1: (its trainer, its gaussians.ply)."""
    out = tmp_path_factory.mktemp("trained") / "a"
    return train(config(scene, out, steps=120)), out / "gaussians.ply"


def test_init_starts_from_a_trained_field_and_is_an_input(scene, trained, tmp_path, capsys):
    from core.cli import main

    first, ply = trained
    fresh = Trainer(config(scene, tmp_path / "b", steps=10))
    warm = Trainer(config(scene, tmp_path / "c", steps=10, init=ply))
    assert len(warm.params["means"]) == len(read_ply(ply))
    assert warm.evaluate()["psnr"] > fresh.evaluate()["psnr"] + 3.0
    assert abs(warm.evaluate()["psnr"] - first.evaluate()["psnr"]) < 0.2  # the same field, before any step
    # the folder holding --init is an input: never an output
    assert main(["train", "--scene", str(scene), "--out", str(ply.parent), "--init", str(ply),
                 "--steps", "5"]) == 2
    assert "error:" in capsys.readouterr().err


def test_fine_tuning_a_trained_field_trains_it_as_it_renders(scene, trained, tmp_path):
    """--init of a field trained to SH degree 1: its first steps render and train band 1,
    not only the schedule's degree 0 (which fitted the DC to what band 1 already shows, and
    band 1 then counted twice at evaluation); a field grown from points still starts at 0;
    a resumed fine-tuning keeps its start, whatever --init says then."""
    from core.splat.model import sh_content_degree

    ply = trained[1]
    g = read_ply(ply)
    assert sh_content_degree(g.sh) == 1
    padded = np.concatenate([g.sh[:, :1], np.zeros((len(g), 15, 3), np.float32)], axis=1)
    assert sh_content_degree(padded) == 0  # zero padding (merge) is not content
    warm = Trainer(config(scene, tmp_path / "c", steps=20, init=ply, sh_every=1000))
    assert warm.sh_degree_at(0) == 1 and Trainer(config(scene, tmp_path / "d", sh_every=1000)).sh_degree_at(0) == 0
    with torch.no_grad():
        view = warm.train_views[0]
        assert not torch.allclose(warm.render(view, 1).rgb, warm.render(view, 0).rgb, atol=1e-3)  # band 1 shows
    band1, before = warm.params["shN"].detach().clone(), warm.evaluate()["psnr"]
    for _ in range(20):
        warm.step()
    assert not torch.equal(warm.params["shN"], band1)  # trained from the first steps (degree 0 leaves it)
    assert warm.evaluate()["psnr"] > before - 0.2
    warm.checkpoint(tmp_path / "c.pt")
    resumed = Trainer(config(scene, tmp_path / "e", steps=40, sh_every=1000))  # no --init this time
    resumed.restore(tmp_path / "c.pt")
    assert resumed.sh_degree_at(resumed.step_count) == 1


def test_a_run_that_ends_on_a_reset_step_writes_the_trained_opacities(scene, tmp_path):
    """--steps equal to reset_every (3000 by default): the written model is the trained one,
    not one whose opacities were just reset to near transparency (which rendered at 5 dB)."""
    dens = DensifyConfig(refine_start=10, refine_every=10, reset_every=40, refine_stop=10 ** 6)
    train(config(scene, tmp_path / "out", steps=40, densify=dens))
    g = read_ply(tmp_path / "out" / "gaussians.ply")
    reset_value = 2 * dens.prune_opacity
    assert (1 / (1 + np.exp(-np.asarray(g.opacity_logits)))).max() > 2 * reset_value


def test_snapshots_are_the_model_at_their_step_and_their_clock_survives_a_resume(scene, tmp_path):
    from core.splat.snapshots import read_times

    train(config(scene, tmp_path, steps=40, snapshot_every=20))
    first = read_times(tmp_path)
    assert [t["step"] for t in first] == [20, 40]
    trainer = train(config(scene, tmp_path, steps=60, snapshot_every=20, resume=True))
    times = read_times(tmp_path)
    assert [t["step"] for t in times] == [20, 40, 60]
    assert times[:2] == first  # the resumed run keeps the entries up to its start ...
    assert 0 < times[0]["wall_s"] < times[1]["wall_s"] < times[2]["wall_s"]  # ... and continues their clock
    last = read_ply(tmp_path / "snapshots" / "step_000060.ply")
    np.testing.assert_array_equal(last.means, trainer.params["means"].detach().numpy())
    np.testing.assert_array_equal(last.means, read_ply(tmp_path / "gaussians.ply").means)
    mid = read_ply(tmp_path / "snapshots" / "step_000040.ply")
    assert len(mid) != len(last) or not np.array_equal(mid.means, last.means)
    train(config(scene, tmp_path, steps=20, snapshot_every=20))  # a fresh, shorter run: nothing of the last one
    assert [t["step"] for t in read_times(tmp_path)] == [20]
    assert sorted(p.name for p in (tmp_path / "snapshots").glob("*.ply")) == ["step_000020.ply"]


def test_held_rows_keep_their_values_while_the_rest_train(scene, tmp_path):
    """Blockwise consensus holds another block's copies: Adam leaves those rows as they were."""
    held = torch.tensor([0, 5, 9])
    hooks = TrainHooks(held_rows=lambda step: held if step >= 3 else None)
    cfg = config(scene, tmp_path, steps=10, sh_every=1, densify=DensifyConfig(refine_start=10**6, reset_every=10**6))
    trainer = Trainer(cfg, hooks=hooks)
    start = {n: p.detach().clone() for n, p in trainer.params.items()}
    for _ in range(3):
        trainer.step()
    at3 = {n: p.detach().clone() for n, p in trainer.params.items()}
    for _ in range(5):
        trainer.step()
    free = torch.ones(len(at3["means"]), dtype=torch.bool)
    free[held] = False
    for n, p in trainer.params.items():
        assert not torch.equal(at3[n][held], start[n][held]), n  # trained before step 3 ...
        assert torch.equal(p.detach()[held], at3[n][held]), n  # ... held after
        assert not torch.equal(p.detach()[free], at3[n][free]), n
