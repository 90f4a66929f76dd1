"""DeepONet, Vanilla-CNN and LS estimators, and the losses of eq. 8 / eq. 15."""

from __future__ import annotations

import pytest
import torch

from dvl_deeponet.errors import ConfigError
from dvl_deeponet.models.cnn import VanillaCNN
from dvl_deeponet.models.deeponet import DeepONet
from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.physics import beam_matrix
from dvl_deeponet.training.module import VelocityModule, physics_loss, velocity_loss


def fake_batch(b=16, w=4, d=10, missing=False):
    H = beam_matrix().float()
    v = torch.randn(b, 3)
    mask = torch.ones(b, w, 4)
    if missing:
        mask[::2, -1, 0] = 0
    y = (v @ H.T) * mask[:, -1]
    return {"branch": torch.randn(b, w, d), "tau": torch.randn(b, 1), "beams": y[:, None].repeat(1, w, 1),
            "mask": mask, "imu_raw": torch.randn(b, 100, 6), "y": y, "y_full": v @ H.T, "v": v,
            "t": torch.arange(b).float(), "traj": torch.ones(b, dtype=torch.long)}


@pytest.mark.parametrize(("d", "w"), [(10, 2), (4, 2), (10, 20), (4, 1)])
def test_deeponet_shapes(d, w):
    net = DeepONet(in_channels=d, window=w)
    assert net(fake_batch(w=w, d=d)).shape == (16, 3)
    assert net.branch.project.in_features == 64 * w
    assert [m.out_features for m in net.trunk if isinstance(m, torch.nn.Linear)] == [64, 128, 128]
    assert [m.out_features for m in net.head if isinstance(m, torch.nn.Linear)] == [128, 64, 3]


def test_deeponet_uses_tau_and_cnn_does_not():
    batch = fake_batch()
    torch.manual_seed(0)
    deeponet, cnn = DeepONet(10, 4), VanillaCNN(10, 4)
    shifted = batch | {"tau": batch["tau"] + 1.0}
    assert not torch.allclose(deeponet(batch), deeponet(shifted))
    assert torch.equal(cnn(batch), cnn(shifted))
    assert not any("trunk" in name for name, _ in cnn.named_parameters())
    # Same branch and head shapes: the two differ by the trunk alone.
    trunk = sum(p.numel() for p in deeponet.trunk.parameters())
    assert sum(p.numel() for p in deeponet.parameters()) - trunk == sum(p.numel() for p in cnn.parameters())


def test_least_squares_estimator_is_exact_and_parameter_free():
    batch = fake_batch(missing=True)
    ls = LeastSquares()
    assert not ls.learnable
    torch.testing.assert_close(ls(batch), batch["v"], atol=1e-5, rtol=1e-5)  # three beams still determine v


def test_variants_served():
    LeastSquares().check_variant("II")
    with pytest.raises(ConfigError, match=r"model=ls cannot serve variant=III"):
        LeastSquares().check_variant("III")
    with pytest.raises(ConfigError, match=r"model=cnn cannot serve variant=III"):
        VanillaCNN(10, 2).check_variant("III")
    with pytest.raises(ConfigError, match=r"variant=IV: expected one of I, II, III"):
        DeepONet(10, 2).check_variant("IV")


def test_losses_follow_eq_8_and_eq_14():
    H = beam_matrix().float()
    v_hat, v = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.0, 1.0, 2.0]])
    assert velocity_loss(v_hat, v).item() == pytest.approx(6.0)
    y = torch.zeros(1, 4)
    full = physics_loss(v_hat, y, torch.ones(1, 4), H)
    assert full.item() == pytest.approx(((v_hat @ H.T) ** 2).sum().item())
    masked = physics_loss(v_hat, y, torch.tensor([[1.0, 0.0, 1.0, 0.0]]), H)
    assert masked.item() == pytest.approx(((v_hat @ H.T)[0, [0, 2]] ** 2).sum().item())
    module = VelocityModule(DeepONet(10, 4), lambda_vel=1.0, lambda_ls=0.1)
    batch = fake_batch()
    terms = module.losses(batch)
    assert terms["loss"].item() == pytest.approx((terms["loss_vel"] + 0.1 * terms["loss_ls"]).item())
