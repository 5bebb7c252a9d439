"""Fusion parity on random layouts, in float32 and float64, and the contract of reparameterize()."""
import copy

import pytest
import torch
from conftest import randomize_batchnorm

from tinyio_export import RResNet, TinyIO, TinyIOConfig, reparameterize
from tinyio_export.nets import RepBlock, RResNetConfig
from tinyio_export.reparam import is_deploy_form


def random_config(rng) -> TinyIOConfig:
    n = rng.randint(1, 3)
    return TinyIOConfig(
        window=rng.choice([64, 100, 200]),
        stem_width=rng.choice([8, 16]),
        stem_pool=rng.random() < 0.5,
        stage_widths=tuple(rng.choice([8, 16, 24]) for _ in range(n)),
        stage_depths=tuple(rng.randint(1, 3) for _ in range(n)),
        stage_strides=tuple(rng.choice([1, 2]) for _ in range(n)),
        end_width=rng.choice([16, 32]),
        use_dpaa=rng.random() < 0.7,
        identity_bn=rng.random() < 0.5,
        dpaa_reduction=rng.choice([4, 32]),
        head_transition=8, head_fc=16,
    )


def _parity(model: torch.nn.Module, dtype: torch.dtype, seed: int) -> tuple[float, float]:
    model = model.to(dtype).eval()
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(4, model.config.in_channels, model.config.window, generator=gen).to(dtype) * 3
    deploy = reparameterize(model)
    with torch.no_grad():
        y, y_deploy = model(x), deploy(x)
    assert y_deploy.dtype == dtype
    return (y - y_deploy).abs().max().item(), y.abs().max().item()


@pytest.mark.parametrize("trial", range(12))
def test_parity_on_random_configs(rng, trial):
    for _ in range(trial):
        rng.random()
    config = random_config(rng)
    torch.manual_seed(trial)
    model = randomize_batchnorm(TinyIO(config), seed=trial)
    diff32, ymax32 = _parity(copy.deepcopy(model), torch.float32, trial)
    assert diff32 <= 1e-5 * (1 + ymax32), config
    diff64, ymax64 = _parity(copy.deepcopy(model), torch.float64, trial)
    assert diff64 <= 1e-10 * (1 + ymax64), config


def test_parity_of_the_default_layouts():
    for model in (
        TinyIO(),
        TinyIO(TinyIOConfig(identity_bn=True)),
        RResNet(),
        RResNet(RResNetConfig(group_sizes=(1, 1))),
    ):
        model = randomize_batchnorm(model)
        diff, ymax = _parity(model, torch.float64, 0)
        assert diff <= 1e-10 * (1 + ymax)


def test_deploy_form_has_no_batchnorm_or_branches_and_input_is_untouched():
    model = randomize_batchnorm(TinyIO()).eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    deploy = reparameterize(model)
    assert is_deploy_form(deploy) and not is_deploy_form(model)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in deploy.modules())
    assert all(m.is_fused for m in deploy.modules() if isinstance(m, RepBlock))
    assert not deploy.training
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    # The deploy state_dict loads into the network built in deploy form.
    TinyIO(deploy=True).load_state_dict(deploy.state_dict(), strict=True)


def test_a_model_in_train_mode_is_refused():
    model = TinyIO()
    with pytest.raises(ValueError, match="eval mode"):
        reparameterize(model)
    assert model.training  # not silently switched


def test_identity_kernel_is_exact_for_a_lone_block():
    block = RepBlock(8, 8, 1)
    randomize_batchnorm(block).eval()
    x = torch.randn(2, 8, 30, dtype=torch.float64)
    block = block.double()
    fused = block.reparameterize()
    assert torch.allclose(block(x), fused(x), atol=1e-12)
