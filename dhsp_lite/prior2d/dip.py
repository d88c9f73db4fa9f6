"""Deep Image Prior: the skip U-Net of Ulyanov et al. fitted to a sparse UV map.

The network maps a fixed noise image z (input_channels, H, W) to a dense map
(C, H, W). It is fitted only through the values known at scattered uvs: the
loss is the mean squared error between the bilinear read of the output at
each point's uv (:func:`dhsp_lite.prior2d.uvmap.sample_map`) and the point's value.
Every step adds fresh noise eps ~ N(0, perturb_std) to z (DIP's input
regularisation); the returned image is the output for the clean z (or, with
``average``, a moving average of the maps of the steps, as DIP's denoising code).

Final-image convention (decided here): the image in :class:`DIPResult` is
computed with **batch-norm in train mode** (statistics of the current
feature maps, exactly what the loss saw during fitting; the running averages
of a few hundred steps lag behind the weights) and no perturbation, under
``torch.no_grad``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from dhsp_lite.config import Prior2DConfig, TextureConfig, pick_device
from dhsp_lite.memory import keep_freed_memory
from dhsp_lite.optim import adam
from dhsp_lite.prior2d.uvmap import sample_map

__all__ = ["DIPResult", "SkipNet", "fit_dip", "fit_dip_config", "make_input_noise"]


def _conv(cin: int, cout: int, kernel: int, stride: int = 1) -> nn.Conv2d:
    pad = (kernel - 1) // 2
    return nn.Conv2d(
        cin, cout, kernel, stride=stride, padding=pad, padding_mode="reflect" if pad else "zeros"
    )


def _cba(cin: int, cout: int, kernel: int, stride: int = 1) -> nn.Sequential:
    """Conv (reflection padding) + BatchNorm + LeakyReLU(0.2)."""
    return nn.Sequential(
        _conv(cin, cout, kernel, stride), nn.BatchNorm2d(cout), nn.LeakyReLU(0.2, inplace=True)
    )


class _Level(nn.Module):
    """One scale of the skip net: skip branch + (down, deeper levels, up) branch, then merge."""

    def __init__(self, cin: int, channels: int, skip_channels: int, inner: _Level | None) -> None:
        super().__init__()
        self.skip = _cba(cin, skip_channels, 1) if skip_channels > 0 else None
        self.down = nn.Sequential(_cba(cin, channels, 3, stride=2), _cba(channels, channels, 3))
        self.inner = inner
        merged = skip_channels + channels
        self.bn = nn.BatchNorm2d(merged)
        self.up = nn.Sequential(_cba(merged, channels, 3), _cba(channels, channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = self.down(x)
        if self.inner is not None:
            d = self.inner(d)
        d = F.interpolate(d, size=x.shape[-2:], mode="bilinear", align_corners=False)
        y = torch.cat([self.skip(x), d], dim=1) if self.skip is not None else d
        return self.up(self.bn(y))


class SkipNet(nn.Module):
    """Encoder-decoder with skip connections (Ulyanov et al., "Deep Image Prior").

    Per level (``depth`` of them): down = conv3x3 stride 2 + BN + LeakyReLU,
    conv3x3 + BN + LeakyReLU; skip = conv1x1 to ``skip_channels`` + BN +
    LeakyReLU; up = bilinear x2, concat(skip, up), BN, conv3x3 + BN +
    LeakyReLU, conv1x1 + BN + LeakyReLU. A final conv1x1 maps to
    ``out_channels``, followed by identity (``"linear"``) or a sigmoid.
    All 3x3 convs use reflection padding. This is the authors' ``skip``
    model with ``num_channels_down = num_channels_up = [channels] * depth``,
    ``num_channels_skip = [skip_channels] * depth``, ``need1x1_up=True``.

    Args:
        in_channels: channels of the input noise.
        out_channels: channels of the output map.
        channels: width of every level.
        depth: number of down / up levels; inputs must have H and W
            divisible by ``2**depth`` and at least ``2**(depth + 1)``.
        skip_channels: width of the skip branches (0 disables them).
        output: ``"linear"`` or ``"sigmoid"``.

    Raises:
        ValueError: for non-positive sizes or an unknown output.
    """

    def __init__(
        self,
        in_channels: int = 32,
        out_channels: int = 3,
        channels: int = 32,
        depth: int = 5,
        skip_channels: int = 4,
        output: str = "linear",
    ) -> None:
        super().__init__()
        if min(in_channels, out_channels, channels, depth) <= 0 or skip_channels < 0:
            raise ValueError("in_channels, out_channels, channels and depth must be > 0, skip_channels >= 0")
        if output not in ("linear", "sigmoid"):
            raise ValueError(f"output must be 'linear' or 'sigmoid', got {output!r}")
        self.depth = depth
        self.output = output
        inner: _Level | None = None
        for level in reversed(range(depth)):
            inner = _Level(in_channels if level == 0 else channels, channels, skip_channels, inner)
        self.body = inner
        self.head = nn.Conv2d(channels, out_channels, 1)

    def check_resolution(self, height: int, width: int) -> None:
        """Raise ValueError unless (height, width) suit the network depth."""
        step = 2**self.depth
        for side in (height, width):
            if side % step or side < 2 * step:
                raise ValueError(
                    f"resolution {height}x{width} must be divisible by 2**depth = {step} and at least "
                    f"{2 * step} (depth {self.depth})"
                )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(B, in_channels, H, W) noise -> (B, out_channels, H, W) map."""
        self.check_resolution(z.shape[-2], z.shape[-1])
        y = self.head(self.body(z))
        return torch.sigmoid(y) if self.output == "sigmoid" else y


def make_input_noise(
    channels: int,
    height: int,
    width: int,
    kind: str = "normal",
    scale: float = 0.1,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """The fixed DIP input z, shape (1, channels, H, W).

    Args:
        channels: number of noise channels (paper: 32).
        height: image height.
        width: image width.
        kind: ``"normal"`` (paper: N(0, 0.1), read as std ``scale``) or
            ``"uniform"`` (authors' code: U(0, 1) * ``scale``).
        scale: std (normal) or range (uniform).
        generator: torch generator for reproducible noise (on ``device``).
        device: device of the tensor.

    Returns:
        The noise tensor.

    Raises:
        ValueError: for an unknown kind.
    """
    shape = (1, channels, height, width)
    if kind == "normal":
        return torch.randn(shape, generator=generator, device=device) * scale
    if kind == "uniform":
        return torch.rand(shape, generator=generator, device=device) * scale
    raise ValueError(f"input noise kind must be 'normal' or 'uniform', got {kind!r}")


@dataclass
class DIPResult:
    """Outcome of :func:`fit_dip`.

    Attributes:
        image: (C, H, W) dense map for the clean input (``base`` added when given), or with
            ``average`` the moving average of the step maps.
        history: loss (MSE on the sparse values) at every step.
        snapshots: step -> (C, H, W) map after that many steps.
        net: the fitted network (to continue or inspect).
        noise: (1, input_channels, H, W) the fixed input z.
    """

    image: torch.Tensor
    history: list[float] = field(default_factory=list)
    snapshots: dict[int, torch.Tensor] = field(default_factory=dict)
    net: SkipNet | None = None
    noise: torch.Tensor | None = None


def fit_dip(
    uv: torch.Tensor,
    values: torch.Tensor,
    resolution: int,
    channels: int = 32,
    depth: int = 5,
    steps: int = 300,
    lr: float = 1e-2,
    input_channels: int = 32,
    input_noise: str = "normal",
    input_scale: float = 0.1,
    perturb_std: float = 0.02,
    output: str = "linear",
    base: torch.Tensor | None = None,
    output_scale: float = 1.0,
    zero_head: bool = False,
    bf16: bool = False,
    average: float | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    snapshot_steps: Sequence[int] = (),
    callback: Callable[[int, float], None] | None = None,
) -> DIPResult:
    """Fit a DIP skip net so that its output, read at ``uv``, matches ``values``.

    The map is ``base + output_scale * net(z + eps)`` (``base`` defaults to
    zero). Use ``base`` for a residual fit, e.g. the current mesh's own
    position map from :func:`dhsp_lite.prior2d.uvmap.mesh_to_map`: the fit then
    starts near the mesh and only learns offsets (with a small
    ``output_scale``, e.g. 0.1, the start is close to the mesh itself). A
    residual map did no harm at ~100 steps in the prototype but overfit
    noise as steps grew: keep steps low.

    Args:
        uv: (N, 2) uv of the known values.
        values: (N, C) known values.
        resolution: side of the square map (divisible by ``2**depth``).
        channels: network width.
        depth: network depth.
        steps: Adam steps.
        lr: Adam learning rate (paper: 1e-2).
        input_channels: channels of z (paper: 32).
        input_noise: ``"normal"`` or ``"uniform"`` (see :func:`make_input_noise`).
        input_scale: scale of z.
        perturb_std: std of the fresh noise added to z every step (0 disables).
        output: ``"linear"`` (XYZ) or ``"sigmoid"`` (colors in (0, 1)).
        base: optional (C, H, W) map added to the network output.
        output_scale: factor on the network output before adding ``base``.
        zero_head: start the last 1x1 convolution at zero weights and bias, so that the first
            map is exactly ``base`` (a residual fit then starts *at* the current mesh instead of
            at base + a random offset it must first unlearn; the body still learns from the
            second step on). With a sigmoid output the first map is 0.5 everywhere.
        bf16: run the network under bfloat16 autocast in the channels-last memory format (the
            two together measured faster on a CPU with AVX-512 bf16; the loss and the map stay
            float32).
        average: return an exponential moving average of the step maps (each step's map as the
            loss saw it, perturbation included) with this weight, started at the first step's map,
            as the DIP paper's denoising code does (weight 0.99 there); None: the map of the last
            weights for the clean z. Snapshots stay clean maps.
        seed: seed of the weights, z and the perturbations (deterministic on CPU).
        device: torch device.
        progress: show a tqdm bar.
        snapshot_steps: steps after which to store a copy of the clean map.
        callback: called as ``callback(step, loss)`` after every step.

    Returns:
        The :class:`DIPResult`.

    Raises:
        ValueError: for mismatched shapes, a bad resolution or option.
    """
    device = pick_device(device)
    uv = torch.as_tensor(uv, dtype=torch.float32, device=device)
    values = torch.as_tensor(values, dtype=torch.float32, device=device)
    if values.dim() == 1:
        values = values[:, None]
    if uv.dim() != 2 or uv.shape[1] != 2 or len(uv) != len(values) or len(uv) == 0:
        raise ValueError(
            f"uv must be (N, 2) and values (N, C) with the same N > 0, got {tuple(uv.shape)}, "
            f"{tuple(values.shape)}"
        )
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if average is not None and not 0 < average < 1:
        raise ValueError(f"average must be in (0, 1) or None, got {average}")
    n_out = values.shape[1]
    if base is not None:
        base = torch.as_tensor(base, dtype=torch.float32, device=device)
        if base.shape != (n_out, resolution, resolution):
            raise ValueError(
                f"base must have shape {(n_out, resolution, resolution)}, got {tuple(base.shape)}"
            )

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = SkipNet(input_channels, n_out, channels, depth, output=output).to(device)
    if zero_head:
        with torch.no_grad():
            net.head.weight.zero_()
            net.head.bias.zero_()
    net.check_resolution(resolution, resolution)
    gen = torch.Generator(device=device).manual_seed(seed + 1)
    z = make_input_noise(input_channels, resolution, resolution, input_noise, input_scale, gen, device)
    if bf16:
        net = net.to(memory_format=torch.channels_last)
        z = z.contiguous(memory_format=torch.channels_last)
    opt = adam(net.parameters(), lr)

    def run(x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=bf16):
            return net(x).float()

    def compose(raw: torch.Tensor) -> torch.Tensor:
        out = raw[0] * output_scale if output_scale != 1.0 else raw[0]
        return out + base if base is not None else out

    def clean_image() -> torch.Tensor:  # batch-norm in train mode: the module docstring's convention
        with torch.no_grad():
            return compose(run(z)).detach().clone()

    history: list[float] = []
    mean: torch.Tensor | None = None  # the moving average of the step maps (``average``)
    snapshots: dict[int, torch.Tensor] = {}
    wanted = set(int(s) for s in snapshot_steps)
    if 0 in wanted:
        snapshots[0] = clean_image()
    net.train()
    keep_freed_memory()  # each step's tensors reuse the last step's memory (no page faults)
    for step in tqdm(range(1, steps + 1), disable=not progress, desc="DIP", leave=False):
        opt.zero_grad(set_to_none=True)
        zin = z + perturb_std * torch.randn(z.shape, generator=gen, device=device) if perturb_std > 0 else z
        img = compose(run(zin))
        loss = F.mse_loss(sample_map(img, uv), values)
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
        if average is not None:
            frame = img.detach()
            mean = frame.clone() if mean is None else mean.mul_(average).add_(frame, alpha=1.0 - average)
        if step in wanted:
            snapshots[step] = clean_image()
        if callback is not None:
            callback(step, history[-1])
    image = mean if mean is not None else clean_image()
    return DIPResult(image=image, history=history, snapshots=snapshots, net=net, noise=z)


def fit_dip_config(
    uv: torch.Tensor,
    values: torch.Tensor,
    cfg: Prior2DConfig | TextureConfig,
    output: str = "linear",
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    **kwargs,
) -> DIPResult:
    """:func:`fit_dip` with the map side ``cfg.resolution`` and the network and fit of ``cfg.dip``.

    ``kwargs`` (``base``, ``output_scale``, ``zero_head``, ``snapshot_steps``, ``callback``, ...)
    are passed on and override the config.

    Args:
        uv: (N, 2) uvs.
        values: (N, C) values.
        cfg: the stage config (:class:`Prior2DConfig` or :class:`TextureConfig`).
        output: ``"linear"`` or ``"sigmoid"``.
        seed: seed.
        device: torch device.
        progress: show a progress bar.
        **kwargs: further :func:`fit_dip` arguments.

    Returns:
        The :class:`DIPResult`.
    """
    dip = cfg.dip
    args = dict(
        resolution=cfg.resolution, channels=dip.channels, depth=dip.depth, steps=dip.steps, lr=dip.lr,
        input_channels=dip.input_channels, input_noise=dip.input_noise, input_scale=dip.input_scale,
        perturb_std=dip.perturb_std, bf16=dip.bf16, average=dip.average,
    )
    args.update(kwargs)
    return fit_dip(uv, values, output=output, seed=seed, device=device, progress=progress, **args)
