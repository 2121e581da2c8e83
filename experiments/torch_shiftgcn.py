"""Shift-GCN in PyTorch, written from the reference description, for benchmarks and tests only.

    net = from_state_dict(state_dict.to_original_state_dict(config, params, state), temporal_shift="2tap")
    logits = net(to_original_input(x))                 # x: (N, M, T, V, C) -> input (N, C, T, V, M)

The ``torch`` extra's side of ``python -m experiments.benchmark --against torch`` and an independent
parity check of the shared fixtures (``tests/test_torch_shiftgcn.py``); nothing in ``jaxshift/``
imports it. Module and parameter names are the original's, so a state_dict exported by
:func:`jaxshift.state_dict.to_original_state_dict` loads with ``load_state_dict(strict=True)``; any joint
count, person count and input channel count, like :mod:`jaxshift.model` (the graph adjacency of the
original is never used, so there is none here).

Two temporal shifts (``temporal_shift=``):

* ``"4tap"`` - the original CUDA extension's forward: bilinear sampling of ``(B, C, T, V)`` at
  ``(t*stride + ypos (+0.5 when strided), v + xpos)`` from the four neighbours (floor-based, zero
  padding), for any xpos.
* ``"2tap"`` - linear interpolation along frames only, ``q(t*stride + y1)*(1-dy) + q(... + 1)*dy``:
  the 4-tap forward with xpos taken as 0, as two row gathers. It accepts ``|xpos| <= XPOS_LIMIT``
  (the reference rule never moves xpos from its init of about 1e-8; a larger one raises). It is
  bit for bit the 4-tap forward wherever xpos's joint weight rounds to exactly 0 or 1 in float32:
  ``xpos == 0`` and ``-2**-25 <= xpos < 0``. For other supported xpos the 4-tap output also mixes
  in the neighbouring joint with weight ``|xpos|``, so the two differ by at most about
  ``|xpos| * max|input|`` (tested).

Both backward passes follow the reference rule for the positions: ypos gets ``0.01*sign(g)``, or
``1e-4`` where its gradient ``g`` is exactly 0, and xpos gets 0 (:func:`train_step` gives the 2-tap's
xpos, which its graph does not reach, that zero gradient too, so weight decay still applies to it).
"""

from __future__ import annotations

import math
from typing import Literal, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from jaxshift import model as jax_model
from jaxshift import state_dict as jax_state_dict
from jaxshift.shift import REFERENCE_STEP, REFERENCE_ZERO_STEP, original_shift_in, original_shift_out

TemporalShift = Literal["4tap", "2tap"]
TEMPORAL_SHIFTS: tuple[str, ...] = ("4tap", "2tap")
# Largest |xpos| the 2-tap shift accepts: far above the trained ~1e-10 and the init's 1e-8, far below
# a shift that would move a joint visibly.
XPOS_LIMIT = 2.0**-20


def reference_ypos_gradient(grad: torch.Tensor) -> torch.Tensor:
    """The extension's constraint step: ``0.01*sign(grad)``, ``1e-4`` where ``grad == 0`` exactly."""
    step = torch.full_like(grad, REFERENCE_ZERO_STEP)
    return torch.where(grad != 0, REFERENCE_STEP * torch.sign(grad), step)


def _frame_positions(ypos: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(floor, fraction) of each channel's frame position; the wrapper adds 0.5 when strided."""
    y = ypos + 0.5 if stride != 1 else ypos
    y1 = torch.floor(y)
    return y1.detach().to(torch.int64), y - y1


def _tap_rows(first: torch.Tensor, length_in: int, length_out: int, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """For taps at ``t*stride + first[c]`` (c, t): (flat row ``c*length_in + row``, clamped into range; in-range mask)."""
    channels = first.shape[0]
    rows = torch.arange(length_out, dtype=torch.int64)[None, :] * stride + first[:, None]
    valid = (rows >= 0) & (rows < length_in)
    flat = torch.arange(channels, dtype=torch.int64)[:, None] * length_in + rows.clamp(0, length_in - 1)
    return flat.reshape(-1), valid


class Shift(nn.Module):
    """The temporal Shift op on ``x: (B, C, T, V)`` -> ``(B, C, T // stride, V)``, learnable ``xpos``/``ypos``: (C,)."""

    def __init__(self, channels: int, stride: int, kind: TemporalShift, init_scale: float = 1.0) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"Shift: stride must be 1 or 2 (the original implements only these), got {stride}")
        if kind not in TEMPORAL_SHIFTS:
            raise ValueError(f"Shift: temporal_shift must be one of {TEMPORAL_SHIFTS}, got {kind!r}")
        self.stride, self.kind = stride, kind
        self.xpos = nn.Parameter(torch.empty(channels).uniform_(-1e-8, 1e-8))
        self.ypos = nn.Parameter(torch.empty(channels).uniform_(-init_scale, init_scale))
        self.ypos.register_hook(reference_ypos_gradient)
        self.xpos.register_hook(torch.zeros_like)
        self._checked_xpos: tuple[int, int] | None = None
        self._two_tap_cache: tuple | None = None

    def extra_repr(self) -> str:
        return f"channels={self.ypos.shape[0]}, stride={self.stride}, {self.kind}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._two_tap(x) if self.kind == "2tap" else self._four_tap(x)

    def _check_two_tap_xpos(self) -> None:
        # Checked again only after xpos changed in place (load_state_dict, an optimiser step).
        version = (id(self.xpos), self.xpos._version)
        if self._checked_xpos == version:
            return
        largest = float(self.xpos.detach().abs().max())
        if not largest <= XPOS_LIMIT:
            raise ValueError(f"2-tap temporal shift takes |xpos| <= {XPOS_LIMIT:.3g} (xpos treated as 0); this "
                             f"module has |xpos| up to {largest:.3g}: use temporal_shift='4tap'")
        self._checked_xpos = version

    def _two_tap_operands(self, frames: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(low rows, high rows, low weights, high weights) for ``frames`` input frames."""
        C, length = self.ypos.shape[0], frames // self.stride
        y1, dy = _frame_positions(self.ypos, self.stride)
        low, low_valid = _tap_rows(y1, frames, length, self.stride)
        high, high_valid = _tap_rows(y1 + 1, frames, length, self.stride)
        # Out-of-range taps read a clamped row with weight 0: the zero padding without a padded copy.
        w_low = ((1 - dy)[:, None] * low_valid).reshape(1, C, length, 1)
        w_high = (dy[:, None] * high_valid).reshape(1, C, length, 1)
        return low, high, w_low, w_high

    def _two_tap(self, x: torch.Tensor) -> torch.Tensor:
        self._check_two_tap_xpos()
        B, C, T, V = x.shape
        if torch.is_grad_enabled():
            low, high, w_low, w_high = self._two_tap_operands(T)
        else:
            # Without autograd the operands depend only on ypos: kept until it changes in place.
            key = (id(self.ypos), self.ypos._version, T, x.dtype, torch.is_inference_mode_enabled())
            if self._two_tap_cache is None or self._two_tap_cache[0] != key:
                self._two_tap_cache = (key, self._two_tap_operands(T))
            low, high, w_low, w_high = self._two_tap_cache[1]
        rows = x.reshape(B, C * T, V)
        q_low = rows.index_select(1, low).view(B, C, -1, V)
        q_high = rows.index_select(1, high).view(B, C, -1, V)
        return q_low * w_low + q_high * w_high

    def _four_tap(self, x: torch.Tensor) -> torch.Tensor:
        B, C, T, V = x.shape
        length = T // self.stride
        y1, dy = _frame_positions(self.ypos, self.stride)
        x1f = torch.floor(self.xpos)
        x1, dx = x1f.detach().to(torch.int64), self.xpos - x1f
        joints = torch.arange(V, dtype=torch.int64)
        flat = x.reshape(B, C * T * V)
        out = None
        # q11, q21, q12, q22 in the kernel's order: (row y1 | y2) x (column x1 | x2).
        for row_offset, row_weight in ((0, 1 - dy), (1, dy)):
            rows, row_valid = _tap_rows(y1 + row_offset, T, length, self.stride)
            rows = rows.view(C, length)
            for col_offset, col_weight in ((0, 1 - dx), (1, dx)):
                cols = joints[None, :] + (x1 + col_offset)[:, None]  # (C, V)
                col_valid = (cols >= 0) & (cols < V)
                index = rows[:, :, None] * V + cols.clamp(0, V - 1)[:, None, :]  # (C, length, V)
                valid = row_valid[:, :, None] & col_valid[:, None, :]
                weight = ((col_weight * row_weight)[:, None, None] * valid).reshape(1, C, length, V)
                tap = flat.index_select(1, index.reshape(-1)).view(B, C, length, V) * weight
                out = tap if out is None else out + tap
        return out


class ShiftGCNUnit(nn.Module):
    """Shift_gcn(C_in, D) on ``x: (B, C_in, T, V)`` -> ``(B, D, T, V)``: spatial shift, mask, linear, shift, BN1d(V*D)."""

    def __init__(self, in_channels: int, out_channels: int, num_joints: int) -> None:
        super().__init__()
        C, D, V = in_channels, out_channels, num_joints
        self.Linear_weight = nn.Parameter(torch.empty(C, D).normal_(0, math.sqrt(1.0 / D)))
        self.Linear_bias = nn.Parameter(torch.zeros(1, 1, D))
        self.Feature_Mask = nn.Parameter(torch.zeros(1, V, C))
        # Parameters without gradient, as in the original, so they are in state_dict and named_parameters.
        self.shift_in = nn.Parameter(torch.from_numpy(original_shift_in(V, C)), requires_grad=False)
        self.shift_out = nn.Parameter(torch.from_numpy(original_shift_out(V, D)), requires_grad=False)
        if C != D:
            conv = nn.Conv2d(C, D, 1)
            nn.init.kaiming_normal_(conv.weight, mode="fan_out")
            nn.init.zeros_(conv.bias)
            self.down: nn.Module = nn.Sequential(conv, nn.BatchNorm2d(D))
        else:
            self.down = nn.Identity()
        self.bn = nn.BatchNorm1d(V * D)

    def forward(self, x0: torch.Tensor) -> torch.Tensor:
        B, C, T, V = x0.shape
        D = self.Linear_weight.shape[1]
        h = x0.permute(0, 2, 3, 1).reshape(B * T, V * C).index_select(1, self.shift_in)
        h = h.view(B * T, V, C) * (torch.tanh(self.Feature_Mask) + 1)
        h = torch.matmul(h, self.Linear_weight) + self.Linear_bias
        h = h.reshape(B * T, V * D).index_select(1, self.shift_out)
        h = self.bn(h).view(B, T, V, D).permute(0, 3, 1, 2)
        return F.relu(h + self.down(x0))


class ShiftTCN(nn.Module):
    """Shift_tcn(C, C, stride) on ``x: (B, C, T, V)``: bn, shift, 1x1 conv, relu, strided shift, bn2."""

    def __init__(self, channels: int, stride: int, kind: TemporalShift) -> None:
        super().__init__()
        self.bn = nn.BatchNorm2d(channels)
        self.bn2 = nn.BatchNorm2d(channels)
        self.shift_in = Shift(channels, 1, kind)
        self.shift_out = Shift(channels, stride, kind)
        self.temporal_linear = nn.Conv2d(channels, channels, 1)
        nn.init.kaiming_normal_(self.temporal_linear.weight, mode="fan_out")  # the bias keeps torch's default

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.shift_in(self.bn(x))
        x = F.relu(self.temporal_linear(x))
        return self.bn2(self.shift_out(x))


class ResidualConv(nn.Module):
    """The strided 1x1 conv + BN residual of l5/l8 (reads frames 0, 2, 4, ...)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1, stride=(stride, 1))
        nn.init.kaiming_normal_(self.conv.weight, mode="fan_out")
        nn.init.zeros_(self.conv.bias)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.bn(self.conv(x))


class Block(nn.Module):
    """TCN_GCN_unit: ``relu(tcn1(gcn1(x)) + residual(x))``."""

    def __init__(self, spec: jax_model.BlockSpec, num_joints: int, kind: TemporalShift) -> None:
        super().__init__()
        self.name, self.residual_kind = spec.name, spec.residual
        self.gcn1 = ShiftGCNUnit(spec.in_channels, spec.out_channels, num_joints)
        self.tcn1 = ShiftTCN(spec.out_channels, spec.stride, kind)
        if spec.residual == "conv":
            self.residual = ResidualConv(spec.in_channels, spec.out_channels, spec.stride)

    def forward(self, x: torch.Tensor, captured: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        g = self.gcn1(x)
        if captured is not None:
            captured[f"{self.name}.gcn1"] = g
        y = self.tcn1(g)
        if self.residual_kind == "identity":
            y = y + x
        elif self.residual_kind == "conv":
            y = y + self.residual(x)
        return F.relu(y)


class ShiftGCN(nn.Module):
    """The model: input ``(N, C, T, V, M)`` (the original layout) -> logits ``(N, K)``; T a multiple of 4."""

    def __init__(self, num_class: int, num_point: int, num_person: int = 1, in_channels: int = 3,
                 temporal_shift: TemporalShift = "4tap") -> None:
        super().__init__()
        if temporal_shift not in TEMPORAL_SHIFTS:
            raise ValueError(f"ShiftGCN: temporal_shift must be one of {TEMPORAL_SHIFTS}, got {temporal_shift!r}")
        self.temporal_shift = temporal_shift
        self.data_bn = nn.BatchNorm1d(num_person * num_point * in_channels)
        self.block_names = []
        for spec in jax_model.block_specs(in_channels):
            self.add_module(spec.name, Block(spec, num_point, temporal_shift))
            self.block_names.append(spec.name)
        self.fc = nn.Linear(jax_model.FEATURE_CHANNELS, num_class)
        nn.init.normal_(self.fc.weight, 0, math.sqrt(2.0 / num_class))

    def forward(self, x: torch.Tensor, captured: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        N, C, T, V, M = x.shape
        x = self.data_bn(x.permute(0, 4, 3, 1, 2).reshape(N, M * V * C, T))  # feature m*V*C + v*C + c
        x = x.view(N, M, V, C, T).permute(0, 1, 3, 4, 2).reshape(N * M, C, T, V)  # batch n*M + m
        if captured is not None:
            captured["l1_in"] = x
        for name in self.block_names:
            x = getattr(self, name)(x, captured)
            if captured is not None:
                captured[name] = x
        pooled = x.reshape(N, M, x.shape[1], -1).mean(3).mean(1)
        if captured is not None:
            captured["pooled"] = pooled
        return self.fc(pooled)

    def activations(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Every intermediate under :func:`jaxshift.model.activations`' names (``l1_in``, ``l{i}.gcn1``,
        ``l{i}`` as ``(N*M, C, T, V)``, ``pooled``, ``logits``)."""
        captured: dict[str, torch.Tensor] = {}
        captured["logits"] = self(x, captured)
        return captured


def from_state_dict(sd: Mapping[str, np.ndarray], *, temporal_shift: TemporalShift = "4tap") -> ShiftGCN:
    """A :class:`ShiftGCN` holding an original-format state_dict (numpy arrays by original name),
    its shape read from the state_dict's shapes; loaded with ``strict=True``, dtypes kept."""
    config = jax_state_dict.config_from_state_dict(dict(sd))
    net = ShiftGCN(config.num_classes, config.num_joints, config.num_persons, config.in_channels, temporal_shift)
    dtypes = {np.asarray(value).dtype for value in sd.values() if np.asarray(value).dtype.kind == "f"}
    if dtypes == {np.dtype(np.float64)}:
        net = net.double()
    net.load_state_dict({name: torch.from_numpy(np.array(value)) for name, value in sd.items()}, strict=True)
    return net


def to_original_input(x: np.ndarray | torch.Tensor) -> torch.Tensor:
    """jaxshift's ``(N, M, T, V, C)`` -> the original ``(N, C, T, V, M)``, contiguous."""
    tensor = torch.as_tensor(np.asarray(x)) if not isinstance(x, torch.Tensor) else x
    return tensor.permute(0, 4, 2, 3, 1).contiguous()


def make_sgd(net: ShiftGCN, lr: float, momentum: float = 0.9) -> torch.optim.SGD:
    """The original recipe's optimiser: nesterov SGD, weight decay 1e-3 for ``*Linear_weight``, 0 for
    ``*Feature_Mask`` and 1e-4 for every other trainable parameter (biases, BN, shift positions)."""
    groups: dict[float, list[nn.Parameter]] = {1e-3: [], 0.0: [], 1e-4: []}
    for name, parameter in net.named_parameters():
        if not parameter.requires_grad:
            continue
        decay = 1e-3 if name.endswith("Linear_weight") else 0.0 if name.endswith("Feature_Mask") else 1e-4
        groups[decay].append(parameter)
    return torch.optim.SGD([{"params": params, "weight_decay": decay} for decay, params in groups.items() if params],
                           lr=lr, momentum=momentum, nesterov=True, dampening=0.0)


def train_step(net: ShiftGCN, optimizer: torch.optim.Optimizer, x: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """One training step in train mode: mean cross-entropy, backward with the reference position rule,
    the optimiser's update. Returns the loss (detached)."""
    net.train()
    optimizer.zero_grad(set_to_none=False)
    loss = F.cross_entropy(net(x), labels)
    loss.backward()
    for group in optimizer.param_groups:
        for parameter in group["params"]:
            if parameter.grad is None:  # the 2-tap's xpos: outside its graph, its reference gradient is 0
                parameter.grad = torch.zeros_like(parameter)
    optimizer.step()
    return loss.detach()
