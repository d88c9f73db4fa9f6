"""Tests of dhsp_lite.prior2d.dip: the skip network and the sparse-map DIP fit."""

from __future__ import annotations

import pytest
import torch

from dhsp_lite.config import DIPConfig, TextureConfig
from dhsp_lite.prior2d.dip import SkipNet, fit_dip, fit_dip_config, make_input_noise
from dhsp_lite.prior2d.uvmap import sample_map

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _smooth(uv: torch.Tensor) -> torch.Tensor:
    """A smooth 3-channel function of uv (values within about [-0.5, 0.5])."""
    u, v = uv[:, 0], uv[:, 1]
    return torch.stack([0.3 * torch.sin(3 * u), v - 0.5, 0.2 * torch.cos(4 * u * v)], dim=1)


def _points(n: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return 0.05 + 0.9 * torch.rand(n, 2, generator=gen)


def test_skipnet_shapes_and_sigmoid_range() -> None:
    torch.manual_seed(0)
    z = torch.randn(1, 8, 64, 64)
    net = SkipNet(in_channels=8, out_channels=3, channels=8, depth=5, skip_channels=4)
    assert net(z).shape == (1, 3, 64, 64)
    sig = SkipNet(in_channels=8, out_channels=2, channels=8, depth=3, output="sigmoid")
    out = sig(torch.randn(1, 8, 32, 48) * 10)
    assert out.shape == (1, 2, 32, 48)
    assert out.min() > 0 and out.max() < 1
    # Reflection padding everywhere a 3x3 conv pads.
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d) and m.kernel_size == (3, 3)]
    assert convs and all(c.padding_mode == "reflect" for c in convs)


def test_skipnet_rejects_bad_resolution_and_options() -> None:
    net = SkipNet(in_channels=4, channels=4, depth=5)
    with pytest.raises(ValueError, match="divisible"):
        net(torch.zeros(1, 4, 48, 64))
    with pytest.raises(ValueError, match="at least"):
        net(torch.zeros(1, 4, 32, 32))
    with pytest.raises(ValueError, match="output"):
        SkipNet(output="tanh")
    with pytest.raises(ValueError, match="divisible"):
        fit_dip(_points(10, 0), torch.zeros(10, 3), resolution=100, depth=5, steps=1, progress=False)


def test_make_input_noise_statistics() -> None:
    gen = torch.Generator().manual_seed(0)
    z = make_input_noise(32, 64, 64, "normal", 0.1, gen)
    assert z.shape == (1, 32, 64, 64)
    assert float(z.std()) == pytest.approx(0.1, rel=0.02) and abs(float(z.mean())) < 0.003
    zu = make_input_noise(4, 64, 64, "uniform", 0.1, gen)
    assert zu.min() >= 0 and zu.max() <= 0.1 and float(zu.mean()) == pytest.approx(0.05, rel=0.03)
    with pytest.raises(ValueError):
        make_input_noise(4, 8, 8, "laplace")


def test_fit_dip_drives_sparse_loss_down() -> None:
    uv = _points(2000, 0)
    values = _smooth(uv)
    res = fit_dip(uv, values, resolution=64, channels=16, depth=4, steps=100, seed=0, progress=False)
    assert res.image.shape == (3, 64, 64)
    assert len(res.history) == 100
    start = float(values.var(0).mean())  # ~0.029: the loss of a constant map at the mean
    fitted = float(((sample_map(res.image, uv) - values) ** 2).mean())
    # Measured 5e-4 on the clean output after 100 steps (initial loss 0.14).
    assert fitted < 2e-3 and fitted < start / 10
    assert res.history[-1] < res.history[0] / 20
    # Interpolates between points: held-out uvs within 0.04 mean absolute error (measured 0.018).
    held = _points(1000, 1)
    assert float((sample_map(res.image, held) - _smooth(held)).abs().mean()) < 0.04


def test_fit_dip_deterministic_and_snapshots() -> None:
    uv = _points(300, 0)
    values = _smooth(uv)
    kw = dict(resolution=32, channels=8, depth=3, steps=4, progress=False, snapshot_steps=(0, 2))
    a = fit_dip(uv, values, seed=3, **kw)
    b = fit_dip(uv, values, seed=3, **kw)
    c = fit_dip(uv, values, seed=4, **kw)
    assert torch.equal(a.image, b.image) and a.history == b.history
    assert not torch.equal(a.image, c.image)
    assert sorted(a.snapshots) == [0, 2] and a.snapshots[2].shape == (3, 32, 32)
    calls = []
    fit_dip(uv, values, seed=3, callback=lambda s, loss: calls.append(s), **dict(kw, snapshot_steps=()))
    assert calls == [1, 2, 3, 4]


def test_fit_dip_base_and_sigmoid_output() -> None:
    uv = _points(200, 0)
    base = torch.linspace(-1, 1, 3 * 32 * 32).view(3, 32, 32)
    res = fit_dip(
        uv, _smooth(uv), 32, channels=8, depth=3, steps=0, base=base, output_scale=0.0, progress=False
    )
    torch.testing.assert_close(res.image, base)
    with pytest.raises(ValueError, match="base"):
        fit_dip(uv, _smooth(uv), 32, channels=8, depth=3, steps=1, base=base[:2], progress=False)
    col = fit_dip_config(
        uv,
        torch.rand(200, 3),
        TextureConfig(resolution=32, dip=DIPConfig(channels=8, depth=3, steps=3)),
        output="sigmoid",
        progress=False,
    )
    assert col.image.shape == (3, 32, 32) and col.image.min() > 0 and col.image.max() < 1
    with pytest.raises(ValueError, match="same N"):
        fit_dip(uv, torch.zeros(5, 3), 32, depth=3, steps=1, progress=False)


def test_zero_head_starts_exactly_at_base_and_still_learns() -> None:
    uv = _points(500, 0)
    values = _smooth(uv)
    base = torch.full((3, 32, 32), 0.25)
    kw = dict(channels=8, depth=3, base=base, output_scale=0.1, progress=False, snapshot_steps=(0,))
    zero = fit_dip(uv, values, 32, steps=30, zero_head=True, **kw)
    torch.testing.assert_close(zero.snapshots[0], base, rtol=0, atol=0)
    plain = fit_dip(uv, values, 32, steps=0, **kw)
    assert float((plain.image - base).abs().max()) > 1e-3  # a random head starts off the base
    # the body learns from the second step on: the fit moves away from base toward the values
    start = float(((sample_map(base, uv) - values) ** 2).mean())
    assert zero.history[-1] < start / 2
    assert float((zero.image - base).abs().max()) > 1e-2


def test_fit_dip_bf16_channels_last_runs_and_fits() -> None:
    uv = _points(500, 0)
    values = _smooth(uv)
    kw = dict(resolution=32, channels=8, depth=3, steps=30, progress=False)
    ref = fit_dip(uv, values, **kw)
    fast = fit_dip(uv, values, bf16=True, **kw)
    assert fast.image.dtype == torch.float32 and torch.isfinite(fast.image).all()
    # bf16 rounding changes the trajectory but not the outcome: same order of loss (measured within 2x).
    assert fast.history[-1] < fast.history[0] / 5
    assert fast.history[-1] < 5 * ref.history[-1] + 1e-3


def test_fit_dip_average_is_the_moving_average_of_the_step_maps() -> None:
    uv = _points(400, 1)
    values = _smooth(uv)
    # without the perturbation a step's map is the clean map of the weights before that step, i.e. the
    # snapshot of the step before it
    kw = dict(resolution=32, channels=8, depth=3, steps=6, perturb_std=0.0, progress=False, seed=3)
    avg = fit_dip(uv, values, average=0.6, snapshot_steps=range(6), **kw)
    expected = avg.snapshots[0].clone()
    for t in range(1, 6):
        expected = 0.6 * expected + 0.4 * avg.snapshots[t]
    torch.testing.assert_close(avg.image, expected, rtol=0, atol=1e-6)
    last = fit_dip(uv, values, **kw)
    assert avg.history == last.history  # the average only reads the fit
    assert float((avg.image - last.image).abs().max()) > 1e-4  # and is not the last map
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="average"):
            fit_dip(uv, values, average=bad, **kw)
        with pytest.raises(ValueError, match="average"):
            DIPConfig(average=bad)
