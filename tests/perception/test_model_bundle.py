import dataclasses

import pytest
import torch

from toolaware_core.errors import BundleError
from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.features import proprio_dim
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.perception.voxelizer import UNSEEN


def _inputs(model: PerceptionModel, n: int = 2):
    g = torch.Generator().manual_seed(0)
    vox = (torch.rand(n, *model.grid_shape, generator=g) < 0.1).float()
    prev = torch.rand(n, *model.grid_shape, generator=g)
    pr = torch.randn(n, model.proprio_dim, generator=g) * 0.1
    vox[(torch.rand(n, *model.grid_shape, generator=g) < 0.2) & (vox == 0)] = UNSEEN  # the observation grid
    return vox, prev, pr


def test_model_shapes(tiny_workcell):
    m = PerceptionModel.from_workcell(tiny_workcell)
    out = m(*_inputs(m))
    assert out.latent.shape == (2, m.latent_dim)
    assert out.occ_logits.shape == (2, *tiny_workcell.workspace.grid_shape)
    assert out.v_body.shape == (2,) and out.v_tool.shape == (2,)
    assert ((out.v_body >= 0) & (out.v_body <= 1)).all()
    torch.testing.assert_close(out.v_tool, torch.sigmoid(out.v_tool_logit))


def test_interface_constructor_without_self_distance(workcell):
    m = PerceptionModel(workcell.workspace.grid_shape, proprio_dim(6), 32)
    assert m.in_channels == 2 and m.latent_dim == 32
    out = m(*_inputs(m, 1))
    assert out.occ_logits.shape == (1, 12, 20, 12)


def test_decoder_equals_explicit_upsample_then_conv(tiny_workcell):
    """The cheap decoder (first cell layer on the coarse grid) equals the textbook order."""
    import torch.nn.functional as F

    m = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(visibility_input=True)).eval()
    vox, prev, pr = _inputs(m)
    with torch.no_grad():
        out = m(vox, prev, pr)
        x = torch.stack([vox.clamp_min(0), prev, m.self_channel(pr)], dim=1)
        h1 = F.relu(m.conv1(x))
        d = F.elu(m.dec(out.latent)).reshape(2, m.config.dec_channels, *m.quarter_shape)
        d = F.interpolate(d, scale_factor=2, mode="nearest")[
            :, :, : m.half_shape[0], : m.half_shape[1], : m.half_shape[2]
        ]
        f = F.interpolate(torch.cat([d, h1], 1), scale_factor=2, mode="nearest")
        f = f[:, :, : m.grid_shape[0], : m.grid_shape[1], : m.grid_shape[2]]
        seen = (vox >= 0).float()[:, None]  # the head's visibility input
        ref = m.cell2(F.relu(m.cell1(torch.cat([f, x, seen], 1)))).squeeze(1)
    torch.testing.assert_close(out.occ_logits, ref, atol=1e-5, rtol=1e-5)


def test_bundle_round_trip(tiny_workcell, tmp_path):
    b = ModelBundle.untrained(tiny_workcell, seed=3)
    b.perception.set_proprio_normalizer(torch.full((b.perception.proprio_dim,), 0.5), torch.full((43,), 2.0))
    b.metrics = {"iou_visible": 0.5}
    b = b.with_policy({"hparams": {"latent_dim": 128}, "state_dict": {"w": torch.ones(3)}})
    p = b.save(tmp_path / "m.pt")
    c = ModelBundle.load(p, tiny_workcell)
    assert c.workcell_hash == b.workcell_hash and c.metrics == {"iou_visible": 0.5}
    assert c.policy is not None and torch.equal(c.policy["state_dict"]["w"], torch.ones(3))
    assert not c.trained
    inp = _inputs(b.perception)
    with torch.no_grad():
        o1, o2 = b.perception(*inp), c.perception(*inp)
    torch.testing.assert_close(o1.occ_logits, o2.occ_logits)
    torch.testing.assert_close(o1.v_body, o2.v_body)
    assert float(c.perception.proprio_std[0]) == 2.0


def test_bundle_for_another_workcell_is_refused(tiny_workcell, workcell, tmp_path):
    p = ModelBundle.untrained(tiny_workcell).save(tmp_path / "m.pt")
    with pytest.raises(BundleError, match="hash"):
        ModelBundle.load(p, workcell)
    other = dataclasses.replace(tiny_workcell, name="renamed only")  # the name is not hashed
    ModelBundle.load(p, other)


def test_bundle_bad_files(tiny_workcell, tmp_path):
    with pytest.raises(BundleError, match="does not exist"):
        ModelBundle.load(tmp_path / "none.pt", tiny_workcell)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a bundle")
    with pytest.raises(BundleError, match="cannot be read"):
        ModelBundle.load(bad, tiny_workcell)
    torch.save({"format": "other"}, tmp_path / "o.pt")
    with pytest.raises(BundleError, match="not a Toolaware"):
        ModelBundle.load(tmp_path / "o.pt", tiny_workcell)


def test_config_from_dict_rejects_unknown():
    from toolaware_core.perception.config import PerceptionConfigError

    assert PerceptionConfig.from_dict(PerceptionConfig().to_dict()) == PerceptionConfig()
    with pytest.raises(PerceptionConfigError, match="bogus"):
        PerceptionConfig.from_dict({"bogus": 1})


def test_frozen_perception_matches_eager(tiny_workcell):
    from toolaware_core.perception.model import FrozenPerception

    m = PerceptionModel.from_workcell(tiny_workcell).eval()
    f = FrozenPerception(m)
    inp = _inputs(m, 1)
    with torch.no_grad():
        a, b = m(*inp), f(*inp)
    torch.testing.assert_close(a.occ_logits, b.occ_logits)
    torch.testing.assert_close(a.v_tool, b.v_tool)
    torch.testing.assert_close(a.latent, b.latent)


def test_with_perception_of_takes_the_heads_and_keeps_the_policy(tiny_workcell, workcell):
    """A perception with the same encoder (new decoder and critics, another memory rule) replaces the
    bundle's, the policy stays; another encoder or another workcell is refused, naming what differs."""
    base = ModelBundle.untrained(tiny_workcell, seed=3).with_policy({"marker": [1]})
    cfg = dataclasses.replace(base.perception.config, memory_hold=not base.perception.config.memory_hold)
    heads = ModelBundle.untrained(tiny_workcell, cfg, seed=4)
    enc = {
        k: v for k, v in base.perception.state_dict().items() if not k.startswith(("dec.", "cell", "critic."))
    }
    heads.perception.load_state_dict(enc, strict=False)
    heads.metrics, heads.command = {"iou_visible": 0.9}, "train perception --heads-only"
    got = base.with_perception_of(heads)
    assert got.policy == {"marker": [1]} and got.perception is heads.perception
    assert got.metrics == {"iou_visible": 0.9} and got.extra["perception_from"] == heads.command
    inp = _inputs(base.perception)
    with torch.no_grad():  # the latent the policy reads is the same
        torch.testing.assert_close(got.perception(*inp).latent, base.perception(*inp).latent, rtol=0, atol=0)
        assert not torch.equal(got.perception(*inp).occ_logits, base.perception(*inp).occ_logits)
    other = ModelBundle.untrained(tiny_workcell, seed=5)  # another encoder
    with pytest.raises(BundleError, match="encoder differs .*conv1"):
        base.with_perception_of(other)
    elsewhere = ModelBundle.untrained(workcell, seed=3)
    with pytest.raises(BundleError, match="workcell hash"):
        base.with_perception_of(elsewhere)
