"""dhsp_lite.optim: the CPU Adam and the cosine schedule match torch's to the bit, and load no compiler."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import torch

from dhsp_lite.optim import CosineLR, CpuAdam, adam


def _net(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.LeakyReLU(0.2), torch.nn.Linear(16, 3))


def _fit(make_opt, schedule: str | None, steps: int = 40) -> tuple[list[torch.Tensor], list[float]]:
    """Fit a small net to random targets; every 7th step leaves the last layer without a gradient."""
    net = _net(0)
    opt = make_opt(net.parameters())
    sched = None
    if schedule == "ours":
        sched = CosineLR(opt, steps, 0.1)
    elif schedule == "torch":
        last = steps - 1
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda k: 0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(k, last) / last))
        )
    gen = torch.Generator().manual_seed(1)
    x, y = torch.randn(64, 5, generator=gen), torch.randn(64, 3, generator=gen)
    lrs = []
    for step in range(steps):
        opt.zero_grad(set_to_none=True)
        if step % 7 == 3:  # only the first layer gets a gradient: the rest must stay put
            loss = net[0](x).square().mean()
        else:
            loss = (net(x) - y).square().mean()
        loss.backward()
        opt.step()
        lrs.append(opt.param_groups[0]["lr"])
        if sched is not None:
            sched.step()
    return [p.detach().clone() for p in net.parameters()], lrs


def test_cpu_adam_gives_torch_adams_weights_to_the_bit() -> None:
    ours, _ = _fit(lambda p: CpuAdam(p, 1e-2), None)
    theirs, _ = _fit(lambda p: torch.optim.Adam(p, lr=1e-2), None)
    start = [p.detach() for p in _net(0).parameters()]
    for a, b, s in zip(ours, theirs, start, strict=True):
        assert torch.equal(a, b)
        assert not torch.equal(a, s)  # the fit moved every tensor


def test_cosine_schedule_writes_lambdalrs_rates_and_weights_to_the_bit() -> None:
    ours, our_lrs = _fit(lambda p: CpuAdam(p, 5e-3), "ours")
    theirs, their_lrs = _fit(lambda p: torch.optim.Adam(p, lr=5e-3), "torch")
    assert our_lrs == their_lrs
    assert our_lrs[0] == pytest.approx(5e-3) and our_lrs[-1] == pytest.approx(5e-4)
    assert all(a > b for a, b in zip(our_lrs, our_lrs[1:], strict=False))
    for a, b in zip(ours, theirs, strict=True):
        assert torch.equal(a, b)


def test_zero_grad_without_none_keeps_zero_tensors() -> None:
    net = _net(0)
    opt = CpuAdam(net.parameters(), 1e-3)
    net(torch.ones(2, 5)).sum().backward()
    opt.zero_grad(set_to_none=False)
    assert all(p.grad is not None and not p.grad.any() for p in net.parameters())
    opt.zero_grad()
    assert all(p.grad is None for p in net.parameters())


def test_adam_picks_the_cpu_optimizer_for_cpu_parameters() -> None:
    assert isinstance(adam(_net(0).parameters(), 1e-3), CpuAdam)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_adam_uses_torchs_optimizer_on_cuda() -> None:
    net = _net(0).cuda()
    assert isinstance(adam(net.parameters(), 1e-3), torch.optim.Adam)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"lr": 0.0}, "learning rate"), ({"lr": 1e-3, "betas": (0.9, 1.0)}, "betas")],
)
def test_cpu_adam_rejects_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CpuAdam(_net(0).parameters(), **kwargs)


def test_cpu_adam_rejects_an_empty_parameter_list() -> None:
    with pytest.raises(ValueError, match="empty"):
        CpuAdam([], 1e-3)


@pytest.mark.parametrize(("steps", "final", "match"), [(1, 0.1, "2 steps"), (10, 0.0, "final")])
def test_cosine_schedule_rejects_bad_settings(steps: int, final: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CosineLR(CpuAdam(_net(0).parameters(), 1e-3), steps, final)


def test_a_seeded_fit_loads_no_compiler() -> None:
    """set_seed plus Adam steps leave torch._dynamo unimported (it costs about 1.7 s per process)."""
    code = (
        "import sys, torch\n"
        "from dhsp_lite.config import set_seed\n"
        "from dhsp_lite.optim import adam\n"
        "set_seed(0)\n"
        "assert torch.are_deterministic_algorithms_enabled()\n"
        "net = torch.nn.Linear(4, 2)\n"
        "opt = adam(net.parameters(), 1e-2)\n"
        "for _ in range(3):\n"
        "    opt.zero_grad(); net(torch.ones(3, 4)).sum().backward(); opt.step()\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr
