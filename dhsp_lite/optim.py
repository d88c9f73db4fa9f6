"""Adam and a cosine learning-rate decay, without loading torch's compiler on the CPU.

Every step of ``torch.optim.Adam`` (like every ``torch.optim`` optimizer) imports ``torch._dynamo``
the first time it runs, to keep the compiler out of the step: about 1.7 s on a 2-core machine, a
fifth of a whole ``ci`` run (``docs/BENCH_PIPELINE.md``), spent before the first fit moves. On the
CPU, :func:`adam` returns :class:`CpuAdam` instead: the same arithmetic as torch's CPU Adam (its
single-tensor path, the one torch takes for CPU tensors), op for op, so the weights after any
number of steps are the same to the bit (``tests/test_optim.py``). On any other device it returns
``torch.optim.Adam`` itself, whose multi-tensor or fused kernels are faster there and whose import
is a small part of a GPU run.

:class:`CosineLR` is ``torch.optim.lr_scheduler.LambdaLR`` with a cosine factor: it writes the same
learning rate into the optimizer's ``param_groups`` at every step and works with both optimizers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch


class CpuAdam:
    """Adam (Kingma & Ba), no weight decay or AMSGrad, with ``torch.optim.Adam``'s CPU arithmetic.

    Attributes:
        param_groups: one group, ``{"params": [...], "lr": float}``; a schedule may write ``"lr"``.
    """

    def __init__(
        self,
        params: Iterable[torch.nn.Parameter],
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        """Args:
            params: the parameters to fit (CPU tensors).
            lr: learning rate, > 0.
            betas: decay rates of the first and second moment averages, each in [0, 1).
            eps: added to the root of the second moment.

        Raises:
            ValueError: no parameters, a parameter that is not on the CPU, or a rate out of range.
        """
        params = list(params)
        if not params:
            raise ValueError("CpuAdam got an empty parameter list")
        if any(p.device.type != "cpu" for p in params):
            raise ValueError("CpuAdam takes CPU parameters only; use dhsp_lite.optim.adam for any device")
        if not lr > 0:
            raise ValueError(f"learning rate must be > 0, got {lr}")
        if not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"betas must lie in [0, 1), got {betas}")
        self.param_groups = [{"params": params, "lr": float(lr)}]
        self.betas = (float(betas[0]), float(betas[1]))
        self.eps = float(eps)
        # per parameter: (steps taken, first moment, second moment), made at its first gradient
        self._state: dict[int, list] = {}

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Forget the gradients (set them to None, or to zero with ``set_to_none=False``)."""
        for p in self.param_groups[0]["params"]:
            if p.grad is None:
                continue
            if set_to_none:
                p.grad = None
            else:
                p.grad.detach_()
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step on every parameter that has a gradient (those without are left alone)."""
        group = self.param_groups[0]
        lr = group["lr"]
        beta1, beta2 = self.betas
        for p in group["params"]:
            grad = p.grad
            if grad is None:
                continue
            state = self._state.get(id(p))
            if state is None:
                zeros = torch.zeros_like(p, memory_format=torch.preserve_format)
                state = self._state[id(p)] = [0, zeros, zeros.clone()]
            state[0] += 1
            step = float(state[0])  # torch counts in a float32 tensor and reads it back as a float
            exp_avg, exp_avg_sq = state[1], state[2]
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            step_size = lr / bias_correction1
            denom = (exp_avg_sq.sqrt() / bias_correction2**0.5).add_(self.eps)
            p.addcdiv_(exp_avg, denom, value=-step_size)


def adam(params: Iterable[torch.nn.Parameter], lr: float) -> CpuAdam | torch.optim.Adam:
    """Adam for ``params``: :class:`CpuAdam` when they are all on the CPU, else ``torch.optim.Adam``.

    Args:
        params: the parameters to fit.
        lr: learning rate.

    Returns:
        An optimizer with ``zero_grad(set_to_none=True)``, ``step()`` and ``param_groups``.
    """
    params = list(params)
    if params and all(p.device.type == "cpu" for p in params):
        return CpuAdam(params, lr)
    return torch.optim.Adam(params, lr=lr)


class CosineLR:
    """A cosine decay of the learning rate from its value to ``final`` times it over ``steps`` steps.

    The rate of step ``k`` (0-based) is ``base * factor(k)`` with
    ``factor(k) = final + (1 - final) * (1 + cos(pi * min(k, steps - 1) / (steps - 1))) / 2``,
    written when the schedule is made (k = 0) and by each :meth:`step` after an optimizer step, as
    ``LambdaLR`` writes it.
    """

    def __init__(self, optimizer: CpuAdam | torch.optim.Optimizer, steps: int, final: float) -> None:
        """Args:
            optimizer: the optimizer; its current learning rates are the start.
            steps: number of steps of the fit, ≥ 2.
            final: learning-rate factor at the last step, in (0, 1].

        Raises:
            ValueError: fewer than 2 steps or ``final`` outside (0, 1].
        """
        if steps < 2:
            raise ValueError(f"a cosine schedule needs at least 2 steps, got {steps}")
        if not 0.0 < final <= 1.0:
            raise ValueError(f"final learning-rate factor must lie in (0, 1], got {final}")
        self.optimizer = optimizer
        self.last = steps - 1
        self.final = float(final)
        self.base = [g["lr"] for g in optimizer.param_groups]
        self.count = 0
        self._write()

    def factor(self, step: int) -> float:
        """The learning-rate factor of step ``step``."""
        last = self.last
        return self.final + (1.0 - self.final) * 0.5 * (1.0 + math.cos(math.pi * min(step, last) / last))

    def _write(self) -> None:
        for group, base in zip(self.optimizer.param_groups, self.base, strict=True):
            group["lr"] = base * self.factor(self.count)

    def step(self) -> None:
        """Move to the next step's rate (call after each optimizer step)."""
        self.count += 1
        self._write()
