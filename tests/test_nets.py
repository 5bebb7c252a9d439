"""The reconstructed layouts have exactly the counts the issue and the paper give."""
import pytest
import torch

from tinyio_export import RResNet, TinyIO, TinyIOConfig, reparameterize
from tinyio_export.nets import DPAA, RResNetConfig
from tinyio_export.profile import count_params


def test_tinyio_counts_match_the_reconstruction():
    model = TinyIO().eval()
    assert count_params(model) == 3_569_451
    assert count_params(TinyIO(TinyIOConfig(use_dpaa=False))) == 3_534_466
    assert sum(count_params(m) for m in model.modules() if isinstance(m, DPAA)) == 34_985
    assert count_params(reparameterize(model)) == 2_974_411
    # RepBlocks fused but the head's BN kept: 128 more (its 256 BN params minus the new conv bias).
    assert count_params(TinyIO(deploy=True)) + 128 == 2_974_539


def test_rresnet_has_ronins_parameter_count_and_names():
    model = RResNet()
    assert count_params(model) == 4_634_882
    keys = set(model.state_dict())
    for key in ("input_block.0.weight", "input_block.1.running_mean", "residual_groups.1.0.downsample.0.weight",
                "residual_groups.3.1.bn2.weight", "output_block.transition.0.weight", "output_block.fc.6.bias"):
        assert key in keys


@pytest.mark.parametrize("arch", [TinyIO, RResNet])
def test_shapes(arch):
    model = arch().eval()
    assert model(torch.randn(3, 6, 200)).shape == (3, 2)


def test_sequence_lengths_of_the_default_layout():
    lengths = []
    model = TinyIO().eval()
    hooks = [m.register_forward_hook(lambda m, i, o: lengths.append(o.shape[-1]))
             for m in (model.stem, model.pool, *model.stages, model.end)]
    model(torch.zeros(1, 6, 200))
    for h in hooks:
        h.remove()
    assert lengths == [200, 100, 50, 25, 13, 13]
    assert TinyIOConfig().head_in_dim == 13 and RResNetConfig().head_in_dim == 7
