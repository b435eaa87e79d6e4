"""The learned registration: determinism, invariance of its inputs, reproducible training."""

import numpy as np
import pytest
import torch

from core.cli import main
from core.register.classical import cloud_from_points
from core.register.fpfh import voxel_downsample
from core.register.learned import Matcher, ModelConfig, hard_matches, load_model, point_features
from core.register.rigid import apply, make_transform
from core.gaussians import rotation_from_quat
from tests.helpers.fields import surface_samples


def cloud(points, colors, v=0.04):
    coarse, col = voxel_downsample(points, v, colors)
    return cloud_from_points(coarse, col, voxel_downsample(points, v / 2)[0], v)


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(0)
    p, _, c = surface_samples(4000, rng)
    return cloud(p[p[:, 0] < 0.2], c[p[:, 0] < 0.2]), cloud(p[p[:, 0] > -0.2], c[p[:, 0] > -0.2])


def features(c):
    return point_features(c.coarse, c.features, c.colors)


def inputs(a, b):
    """The model's arguments for clouds ``a``, ``b``: features, then points."""
    t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).float()  # noqa: E731
    return t(features(a)), t(features(b)), t(a.coarse), t(b.coarse)


def test_forward_is_deterministic_for_a_seed(pair):
    a, b = pair
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = Matcher(ModelConfig()).eval()
        with torch.no_grad():
            outs.append(model(*inputs(a, b)))
    for x, y in zip(*outs):
        assert torch.equal(x, y)
    torch.manual_seed(4)
    other = Matcher(ModelConfig()).eval()
    with torch.no_grad():
        assert not torch.equal(other(*inputs(a, b))[2], outs[0][2])


def test_tokens_are_invariant_and_matches_do_not_depend_on_the_frame(pair):
    a, b = pair
    T = make_transform(rotation_from_quat([0.3, -0.7, 0.2, 0.6]), [2.0, -1.0, 0.5], 1.7)
    torch.manual_seed(0)
    model = Matcher(ModelConfig()).eval()
    moved = apply(T, a.coarse)
    np.testing.assert_allclose(point_features(moved, a.features, a.colors), features(a), atol=1e-5)
    corr, conf = hard_matches(model, a.coarse, features(a), b.coarse, features(b))
    corr2, conf2 = hard_matches(model, moved, features(a), b.coarse, features(b))
    np.testing.assert_array_equal(corr2, corr)  # the same partners whatever a's frame and scale
    np.testing.assert_allclose(conf2, conf, rtol=1e-4, atol=1e-6)


def test_training_is_reproducible_and_weights_load_safely(tmp_path):
    from datagen.meshes import main as meshes
    from datagen.config import MeshesConfig

    meshes(MeshesConfig(out=tmp_path / "meshes", count=3, seed=0))
    outs = []
    for k in range(2):
        out = tmp_path / f"w{k}.pt"
        assert main(["register-train", "--meshes", str(tmp_path / "meshes"), "--out", str(out), "--pairs", "3",
                     "--epochs", "2", "--samples", "1500"]) == 0
        outs.append(torch.load(out, weights_only=True))
    assert outs[0]["meta"]["loss"] == outs[1]["meta"]["loss"]
    for k, v in outs[0]["state"].items():
        assert torch.equal(v, outs[1]["state"][k]), k
    load_model(tmp_path / "w0.pt")


def test_missing_weights_are_a_clean_error(tmp_path, capsys):
    from core.io.ply import write_ply
    from tests.helpers.fields import surface_field

    write_ply(tmp_path / "a.ply", surface_field(2000))
    assert main(["register", "--source", str(tmp_path / "a.ply"), "--target", str(tmp_path / "a.ply"),
                 "--method", "learned", "--weights", str(tmp_path / "none.pt")]) == 2
    assert "register-train" in capsys.readouterr().err
    assert main(["register-train", "--meshes", str(tmp_path), "--out", str(tmp_path / "w.pt")]) == 2
    assert "no mesh" in capsys.readouterr().err
    from core.errors import TesseraError
    from core.register.learned import save_model

    save_model(Matcher(ModelConfig(geometric=False)), tmp_path / "old.pt", {})
    blob = torch.load(tmp_path / "old.pt", weights_only=True)
    del blob["config"]["geometric"]  # as written before the option existed
    torch.save(blob, tmp_path / "old.pt")
    with pytest.raises(TesseraError, match="register-train"):
        load_model(tmp_path / "old.pt")


def test_register_train_never_overwrites_a_file_of_the_user(tmp_path, capsys):
    mine = tmp_path / "notes.pt"
    mine.write_bytes(b"my own file")
    for out, why in ((mine, "not overwriting"), (tmp_path, "is a folder"), (tmp_path / "no" / "w.pt", "does not exist")):
        assert main(["register-train", "--meshes", str(tmp_path), "--out", str(out)]) == 2
        assert why in capsys.readouterr().err
    assert mine.read_bytes() == b"my own file"


def test_hard_matches_pick_each_points_best_partner_once(pair):
    a, b = pair
    torch.manual_seed(0)
    model = Matcher(ModelConfig()).eval()
    fa, fb = features(a), features(b)
    corr, conf = hard_matches(model, a.coarse, fa, b.coarse, fb)
    with torch.no_grad():
        oa, ob, s = model(*inputs(a, b))
    best_b, best_a = s.argmax(1).numpy(), s.argmax(0).numpy()  # brute force, both ways
    expected = {(i, int(best_b[i])) for i in range(len(fa))} | {(int(best_a[j]), j) for j in range(len(fb))}
    assert {tuple(map(int, c)) for c in corr} == expected and len(corr) == len(expected)
    sa = (torch.softmax(s, 1) * torch.sigmoid(oa)[:, None]).numpy()
    sb = (torch.softmax(s, 0) * torch.sigmoid(ob)[None, :]).numpy()
    for (i, j), c in zip(corr, conf):  # the larger confidence of the ways the pair was found
        ways = [sa[i, j]] * int(best_b[i] == j) + [sb[i, j]] * int(best_a[j] == i)
        assert c == pytest.approx(max(ways), rel=1e-5)


def test_learned_path_registers_a_moved_cloud(pair):
    """Even untrained (the descriptor prior dominates a fresh model) the learned path —
    matches, RANSAC, the classical judging and ICP — brings a moved cloud back."""
    from core.register.learned import register_learned
    from core.register.rigid import rotation_error_deg

    a, b = pair
    T = make_transform(rotation_from_quat([0.3, -0.7, 0.2, 0.6]), [0.4, -0.3, 0.2])  # source_from_target
    rng = np.random.default_rng(0)
    p, _, c = surface_samples(4000, rng)
    src = cloud(apply(T, p[p[:, 0] < 0.2]), c[p[:, 0] < 0.2])
    torch.manual_seed(0)
    est = register_learned(Matcher(ModelConfig()).eval(), src, b, False, np.random.default_rng(0))
    truth = np.linalg.inv(T)
    assert rotation_error_deg(est.target_from_source, truth) < 1.0
    assert np.linalg.norm(est.target_from_source[:3, 3] - truth[:3, 3]) < 0.02
    assert est.fitness > 0.5


def test_register_train_reads_a_corpus_of_trained_pairs(tmp_path, capsys):
    """Trained pairs (here: a known field and its moved copy, as if trained) are read as
    register reads them — block 1 the source, block 0 the target, the corpus's truth
    mapping one onto the other — and join the synthetic pairs."""
    import json

    from core.io.ply import write_ply
    from core.register.train_config import RegisterTrainConfig
    from core.register.train_model import real_pairs
    from datagen.config import MeshesConfig
    from datagen.meshes import main as meshes
    from scipy.spatial import cKDTree
    from tests.helpers.fields import surface_field

    T = make_transform(rotation_from_quat([0.2, 0.9, -0.3, 0.1]), [1.0, 0.5, -2.0])  # block0_from_block1
    obj = tmp_path / "corpus" / "objects" / "00000_thing"
    obj.mkdir(parents=True)
    (obj / "registration.json").write_text(json.dumps({"block0_from_block1": T.tolist()}))
    g = surface_field(3000)
    for b, field in enumerate((g, g.transformed(np.linalg.inv(T)))):
        (tmp_path / "work" / obj.name / f"block_{b}").mkdir(parents=True)
        write_ply(tmp_path / "work" / obj.name / f"block_{b}" / "gaussians.ply", field)
    cfg = RegisterTrainConfig(meshes=tmp_path / "meshes", corpus=tmp_path / "corpus", work=tmp_path / "work",
                              real_repeats=2)
    pairs = real_pairs(cfg)
    assert len(pairs) == 2 and pairs[0].tgt.voxel != pairs[1].tgt.voxel  # the voxel size jittered
    for p in pairs:
        d = cKDTree(p.tgt.coarse).query(apply(p.target_from_source, p.src.coarse))[0]
        assert np.mean(d < 1.5 * p.tgt.voxel) > 0.9
    meshes(MeshesConfig(out=tmp_path / "meshes", count=2, seed=0))
    out = tmp_path / "w.pt"
    mine = tmp_path / "mine"  # a user's folder as --work: refused, untouched
    (mine / obj.name / "block_0").mkdir(parents=True)
    (mine / obj.name / "block_0" / "notes.txt").write_text("mine")
    assert main(["register-train", "--meshes", str(tmp_path / "meshes"), "--corpus", str(tmp_path / "corpus"),
                 "--work", str(mine), "--out", str(out)]) == 2
    assert "holds files Tessera did not write" in capsys.readouterr().err and not out.exists()
    assert (mine / obj.name / "block_0" / "notes.txt").read_text() == "mine"
    from core.io.outdir import write_marker

    write_marker(tmp_path / "work", "register-train")  # as an earlier run of the command left it
    assert main(["register-train", "--meshes", str(tmp_path / "meshes"), "--corpus", str(tmp_path / "corpus"),
                 "--work", str(tmp_path / "work"), "--real-repeats", "2", "--out", str(out), "--pairs", "2",
                 "--epochs", "1", "--samples", "1500"]) == 0
    assert torch.load(out, weights_only=True)["meta"]["real_pairs"] == 2
    assert main(["register-train", "--meshes", str(tmp_path / "meshes"), "--corpus", str(tmp_path / "corpus"),
                 "--out", str(out)]) == 2
    assert "go together" in capsys.readouterr().err


def test_the_shipped_weights_register_a_moved_field(tmp_path):
    """core/register/weights.pt loads safely (weights_only) and registers through the CLI."""
    import json

    from core.io.ply import write_ply
    from core.register.rigid import rotation_error_deg
    from tests.helpers.fields import surface_field

    model = load_model()
    assert sum(p.numel() for p in model.parameters()) < 2_500_000  # ≤ 10 MB of float32
    T = make_transform(rotation_from_quat([0.5, 0.1, -0.7, 0.3]), [0.8, -0.4, 1.1])  # source_from_target
    g = surface_field(6000)
    write_ply(tmp_path / "target.ply", g)
    write_ply(tmp_path / "source.ply", g.transformed(T))
    assert main(["register", "--source", str(tmp_path / "source.ply"), "--target", str(tmp_path / "target.ply"),
                 "--method", "learned", "--out", str(tmp_path / "reg")]) == 0
    rep = json.loads((tmp_path / "reg" / "registration.json").read_text())
    assert rep["method"] == "learned"
    est = np.array(rep["target_from_source"])
    assert rotation_error_deg(est @ T, np.eye(4)) < 0.5 and np.linalg.norm((est @ T)[:3, 3]) < 0.01


def test_register_train_surface_cut_starts_where_register_reads(capsys):
    """``--surface-opacity-max`` may not go below register's own surface cut: every reading
    of a trained pair draws its cut between the two."""
    import dataclasses

    from core.register.field import CleanConfig
    from core.register.train_config import RegisterTrainConfig

    meta = {f.name: f.metadata for f in dataclasses.fields(RegisterTrainConfig)}["surface_opacity_max"]
    assert meta["range"][0] == CleanConfig().surface_opacity == CleanConfig.surface_opacity
    assert main(["register-train", "--meshes", "x", "--surface-opacity-max", str(CleanConfig.surface_opacity / 2)]) == 2
    assert f"--surface-opacity-max must be >= {CleanConfig.surface_opacity}" in capsys.readouterr().err
