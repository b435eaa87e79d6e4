"""Optimizer-state surgery for densification, in one helper (clone, split, prune).

Adam keeps ``exp_avg`` and ``exp_avg_sq`` per parameter, row-aligned with the Gaussians;
every change of the Gaussian set must change them the same way.
"""

from __future__ import annotations

from typing import Callable

import torch


def update_gaussians(params: dict[str, torch.nn.Parameter], optimizers: dict[str, torch.optim.Optimizer],
                     param_fn: Callable[[str, torch.Tensor], torch.Tensor],
                     state_fn: Callable[[str, torch.Tensor], torch.Tensor]) -> None:
    """Replace every parameter ``p`` by ``param_fn(name, p)`` and each of its optimizer
    state tensors ``s`` by ``state_fn(name, s)`` (same row operation, new rows zeroed)."""
    for name in list(params):
        new = torch.nn.Parameter(param_fn(name, params[name].data), requires_grad=True)
        opt = optimizers[name]
        old = params[name]
        state = opt.state.pop(old, None)
        opt.param_groups[0]["params"] = [new]
        if state is not None:
            for key, v in state.items():
                if key != "step" and torch.is_tensor(v) and v.shape[:1] == old.shape[:1]:
                    state[key] = state_fn(name, v)
            opt.state[new] = state
        params[name] = new


def select(params, optimizers, keep: torch.Tensor) -> None:
    """Keep only the Gaussians where ``keep [N]`` is True."""
    update_gaussians(params, optimizers, lambda _, p: p[keep], lambda _, s: s[keep])


def append(params, optimizers, new_rows: dict[str, torch.Tensor]) -> None:
    """Append Gaussians (``new_rows[name] [M, ...]``); their optimizer state starts at zero."""
    update_gaussians(params, optimizers, lambda n, p: torch.cat([p, new_rows[n]]),
                     lambda n, s: torch.cat([s, torch.zeros((len(new_rows[n]),) + s.shape[1:], dtype=s.dtype, device=s.device)]))
