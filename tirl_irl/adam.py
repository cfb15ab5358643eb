"""The outer optimiser: Adam, written out (torch.optim.Adam's single-tensor update, without weight decay,
amsgrad or maximize).

Why not ``torch.optim.Adam``: the first ``torch.optim`` optimiser a process constructs imports ``torch._dynamo``,
about 1.2 s and 75 MB of resident memory, for every training process and benchmark worker. The update here is
operation for operation the one ``torch.optim.Adam`` runs on CPU tensors, so results are bitwise the same
(tests/test_irl.py checks this against ``torch.optim.Adam(foreach=False)``).
"""

from __future__ import annotations

from typing import Iterable

import torch


class Adam:
    """Adam with torch's defaults (betas 0.9 / 0.999, eps 1e-8). ``param_groups[0]["lr"]`` may be changed
    between steps (learning-rate decay)."""

    def __init__(
        self,
        params: Iterable[torch.nn.Parameter],
        *,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        if not self.params:
            raise ValueError("Adam got no parameters")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr!r}")
        self.param_groups = [{"lr": float(lr)}]
        self.betas, self.eps = betas, float(eps)
        self._m = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self._v = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self._steps = [0] * len(self.params)

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        lr, (beta1, beta2), eps = self.param_groups[0]["lr"], self.betas, self.eps
        for i, p in enumerate(self.params):
            if p.grad is None:  # torch.optim.Adam skips such parameters and does not count their step
                continue
            g, m, v = p.grad, self._m[i], self._v[i]
            self._steps[i] += 1
            step = float(self._steps[i])
            m.lerp_(g, 1 - beta1)
            v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
            step_size = lr / (1 - beta1**step)
            denom = (v.sqrt() / (1 - beta2**step) ** 0.5).add_(eps)
            p.addcdiv_(m, denom, value=-step_size)

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        """The moments as tensors, and the step counts and lr as plain values (for a snapshot)."""
        tensors = {f"m.{i}": m for i, m in enumerate(self._m)} | {f"v.{i}": v for i, v in enumerate(self._v)}
        return tensors, {"steps": list(self._steps), "lr": self.param_groups[0]["lr"]}

    def load_state_dict(self, tensors: dict[str, torch.Tensor], values: dict) -> None:
        n = len(self.params)
        if len(values.get("steps", ())) != n or any(
            f"m.{i}" not in tensors or f"v.{i}" not in tensors for i in range(n)
        ):
            raise ValueError(f"the optimiser state does not match {n} parameters")
        with torch.no_grad():
            for i in range(n):
                self._m[i].copy_(tensors[f"m.{i}"])
                self._v[i].copy_(tensors[f"v.{i}"])
        self._steps = [int(s) for s in values["steps"]]
        self.param_groups[0]["lr"] = float(values["lr"])
