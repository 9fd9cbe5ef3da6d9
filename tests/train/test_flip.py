"""The test-time flip (``[train] test_flip``): an answer averaged with the mirrored
answer for the mirrored image. Geometric checks: a mirror-symmetric image's Goto and
Lookat lie on its centre column; the flip-averaged model is exactly mirror-equivariant;
validation reports the single pass beside it, and a flying model uses it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fakes import make_fake_run  # noqa: E402

from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.nets import SIZES, GoToNet, PixelOut, averaged, mirrored  # noqa: E402
from datafactory.train.policy import ModelPolicy  # noqa: E402
from datafactory.train.trainer import train  # noqa: E402
from datafactory.train.transforms import MIRROR, flip_pixels, from_unit  # noqa: E402


def _net() -> GoToNet:
    """A lite GoToNet with every weight random (the heads start at zero)."""
    torch.manual_seed(0)
    net = GoToNet(SIZES["lite"]).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return net


def test_mirrored_negates_u_permutes_the_candidates_and_undoes_itself():
    out = PixelOut(
        torch.tensor([[0.5, -0.2, -0.7, 0.1]]), torch.tensor([1.5]), torch.arange(9.0)[None]
    )
    m = mirrored(out)
    torch.testing.assert_close(m.pixels, torch.tensor([[-0.5, -0.2, 0.7, 0.1]]))
    assert m.blocked_logit.item() == 1.5
    assert m.candidate_logits is not None
    assert m.candidate_logits[0].tolist() == MIRROR.astype(float).tolist()  # 2, 1, 0, 5, ...
    back = mirrored(m)
    torch.testing.assert_close(back.pixels, out.pixels)
    assert back.candidate_logits is not None
    torch.testing.assert_close(back.candidate_logits, out.candidate_logits)
    # -u is the pixel flip_pixels gives: the unit frame is symmetric about the centre
    wh = (128, 96)
    px = from_unit(out.pixels.numpy().reshape(2, 2), *wh)
    np.testing.assert_allclose(
        from_unit(m.pixels.numpy().reshape(2, 2), *wh), flip_pixels(px, wh[0]), atol=1e-4
    )
    avg = averaged(out, m)
    torch.testing.assert_close(avg.pixels[0, 0::2], torch.zeros(2))


def test_a_mirror_symmetric_image_is_answered_on_its_centre_column():
    net = _net()
    half = torch.rand(2, 3, 112, 56)
    rgb = torch.cat([half, half.flip(-1)], dim=-1)  # left-right symmetric
    with torch.no_grad():
        out, depth = net.predict_flip(rgb)
        plain = net(rgb).pixels
    torch.testing.assert_close(out.pixels[:, 0::2], torch.zeros(2, 2), atol=1e-6, rtol=0)
    torch.testing.assert_close(depth, depth.flip(-1), atol=1e-6, rtol=0)
    assert plain[:, 0::2].abs().max() > 1e-4  # a random net alone is not symmetric
    # the same for the true-depth path
    d = torch.rand(2, 1, 56, 28) * 5 + 0.5
    with torch.no_grad():
        g = net.pixels_from_depth_flip(torch.cat([d, d.flip(-1)], dim=-1))
    torch.testing.assert_close(g.pixels[:, 0::2], torch.zeros(2, 2), atol=1e-6, rtol=0)


def test_the_flip_averaged_model_answers_a_mirrored_image_with_the_mirrored_answer():
    net = _net()
    rgb = torch.rand(3, 3, 112, 112)
    with torch.no_grad():
        a, da = net.predict_flip(rgb)
        b, db = net.predict_flip(rgb.flip(-1))
    m = mirrored(b)
    torch.testing.assert_close(a.pixels, m.pixels, atol=1e-6, rtol=0)
    torch.testing.assert_close(a.blocked_logit, b.blocked_logit, atol=1e-6, rtol=0)
    torch.testing.assert_close(da, db.flip(-1), atol=1e-6, rtol=0)


def test_validation_reports_the_flip_and_the_single_pass_and_the_model_flies_it(tmp_path: Path):
    run = make_fake_run(tmp_path / "run", scenes=4, per_scene=6)
    base = {"size": "lite", "batch_size": 6, "threads": 2, "val_fraction": 0.25, "device": "cpu"}
    plain = train(run, tmp_path / "a", TrainSection.model_validate({**base, "epochs": 1}))
    flip = train(
        run, tmp_path / "b", TrainSection.model_validate({**base, "epochs": 1, "test_flip": True})
    )
    p, f = plain["final"], flip["final"]
    for src in ("gt", "pred"):
        # the same training (test_flip changes only the answers read), so the single
        # pass is the plain run's figure; the flipped one differs from it
        assert f[f"rmse_px_{src}_depth_single"] == pytest.approx(
            p[f"rmse_px_{src}_depth"], rel=1e-5
        )
        assert f[f"rmse_224px_{src}_depth_single"] == pytest.approx(
            p[f"rmse_224px_{src}_depth"], rel=1e-5
        )
        assert f[f"rmse_px_{src}_depth"] != pytest.approx(p[f"rmse_px_{src}_depth"], rel=1e-6)
        assert f"rmse_px_{src}_depth_single" not in p
    pol = ModelPolicy(tmp_path / "b" / "model.pt")
    assert pol.test_flip and not ModelPolicy(tmp_path / "a" / "model.pt").test_flip
    # it only changes what is read, so a resume may switch it on
    more = TrainSection.model_validate({**base, "epochs": 2, "test_flip": True})
    resumed = train(run, tmp_path / "a", more, resume=True)
    assert resumed["epochs_done"] == 2 and "rmse_px_pred_depth_single" in resumed["final"]
    assert ModelPolicy(tmp_path / "a" / "model.pt").test_flip
