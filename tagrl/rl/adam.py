"""Adam for the learner: `torch.optim.Adam(fused=True)`'s update without `torch.optim`.

`torch.optim.Optimizer` imports `torch._dynamo` (the compiler, which tagrl never uses) on its
first `add_param_group` and `step`: about 2.4 s of start-up and 60-90 MiB of peak memory in
every training process on the 2-core dev machine (docs/performance.md, Memory). This class
calls the same fused kernel (`torch._fused_adam_`) with the same arguments, so its floats are
torch's bit for bit (`tests/unit/test_adam.py`), and its `state_dict` has `torch.optim.Adam`'s
layout, so a checkpoint written by either loads into the other. Only what the learner uses: no
weight decay, amsgrad, maximize, grad scaling or per-parameter groups; hyperparameters come
from the config.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


class FusedAdam:
    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float, eps: float = 1e-8,
                 betas: tuple[float, float] = (0.9, 0.999)):
        self.params = list(params)
        self.lr, self.eps, self.betas = lr, eps, betas
        # index of a parameter -> its step count and moments, made at its first gradient
        self.state: dict[int, dict[str, torch.Tensor]] = {}

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step for every parameter that has a gradient (others keep their state)."""
        groups: dict[tuple[torch.device, torch.dtype], list[int]] = {}
        for i, p in enumerate(self.params):
            if p.grad is not None:
                groups.setdefault((p.device, p.dtype), []).append(i)
                if i not in self.state:
                    self.state[i] = {
                        "step": torch.zeros((), dtype=torch.float32, device=p.device),
                        "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                        "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
        for live in groups.values():
            steps = [self.state[i]["step"] for i in live]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(
                [self.params[i] for i in live], [self.params[i].grad for i in live],
                [self.state[i]["exp_avg"] for i in live],
                [self.state[i]["exp_avg_sq"] for i in live], [], steps,
                amsgrad=False, lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                weight_decay=0.0, eps=self.eps, maximize=False, grad_scale=None,
                found_inf=None)

    def state_dict(self) -> dict:
        """`torch.optim.Adam(fused=True).state_dict()`'s layout (the moments are not copied)."""
        group = {"lr": self.lr, "betas": self.betas, "eps": self.eps, "weight_decay": 0.0,
                 "amsgrad": False, "maximize": False, "foreach": None, "capturable": False,
                 "differentiable": False, "fused": True, "decoupled_weight_decay": False,
                 "params": list(range(len(self.params)))}
        return {"state": {i: dict(s) for i, s in sorted(self.state.items())},
                "param_groups": [group]}

    def load_state_dict(self, state: dict) -> None:
        """Moments and step counts from `state_dict()`'s layout (ours or torch.optim.Adam's),
        copied onto each parameter's device; a state for other parameters is refused."""
        sizes = [len(g["params"]) for g in state["param_groups"]]
        if sizes != [len(self.params)]:
            raise ValueError(f"optimiser state for parameter groups of sizes {sizes}, "
                             f"not one group of {len(self.params)}")
        loaded = {}
        for i, s in state["state"].items():
            p = self.params[int(i)]
            if s["exp_avg"].shape != p.shape:
                raise ValueError(f"optimiser state of parameter {i}: shape "
                                 f"{tuple(s['exp_avg'].shape)}, not {tuple(p.shape)}")
            loaded[int(i)] = {
                "step": s["step"].to(device=p.device, dtype=torch.float32, copy=True),
                "exp_avg": s["exp_avg"].to(device=p.device, dtype=p.dtype, copy=True),
                "exp_avg_sq": s["exp_avg_sq"].to(device=p.device, dtype=p.dtype, copy=True)}
        self.state = loaded
