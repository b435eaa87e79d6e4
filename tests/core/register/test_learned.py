"""The learned registration: determinism, invariance of its inputs, reproducible training."""

import numpy as np
import pytest
import torch

from core.cli import main
from core.register.classical import cloud_from_points
from core.register.fpfh import voxel_downsample
from core.register.learned import Matcher, ModelConfig, load_model, point_features, predicted_matches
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


def test_forward_is_deterministic_for_a_seed(pair):
    a, b = pair
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = Matcher(ModelConfig()).eval()
        with torch.no_grad():
            outs.append(model(torch.from_numpy(features(a)), torch.from_numpy(features(b))))
    for x, y in zip(*outs):
        assert torch.equal(x, y)
    torch.manual_seed(4)
    other = Matcher(ModelConfig()).eval()
    with torch.no_grad():
        assert not torch.equal(other(torch.from_numpy(features(a)), torch.from_numpy(features(b)))[2], outs[0][2])


def test_tokens_are_invariant_and_predictions_equivariant(pair):
    a, b = pair
    T = make_transform(rotation_from_quat([0.3, -0.7, 0.2, 0.6]), [2.0, -1.0, 0.5])
    torch.manual_seed(0)
    model = Matcher(ModelConfig()).eval()
    np.testing.assert_allclose(point_features(apply(T, a.coarse), a.features, a.colors), features(a), atol=1e-5)
    src, dst, w = predicted_matches(model, a.coarse, features(a), b.coarse, features(b))
    src2, dst2, w2 = predicted_matches(model, apply(T, a.coarse), features(a), b.coarse, features(b))
    n = len(a.coarse)
    np.testing.assert_allclose(dst2[:n], dst[:n], atol=1e-4)  # a's points land at the same places in b
    np.testing.assert_allclose(src2[n:], apply(T, src[n:]), atol=1e-4)  # b's predictions in a move with a
    np.testing.assert_allclose(w2, w, atol=1e-5)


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


def test_register_train_never_overwrites_a_file_of_the_user(tmp_path, capsys):
    mine = tmp_path / "notes.pt"
    mine.write_bytes(b"my own file")
    for out, why in ((mine, "not overwriting"), (tmp_path, "is a folder"), (tmp_path / "no" / "w.pt", "does not exist")):
        assert main(["register-train", "--meshes", str(tmp_path), "--out", str(out)]) == 2
        assert why in capsys.readouterr().err
    assert mine.read_bytes() == b"my own file"
