"""Optical flow of the stacked depth grid: the input of the flow-aided (FAF-style) baseline.

The paper compares D-Nav with FAF ("Flow-aided flight through dynamic clutters from point to
motion", Xu et al.), which adds optical flow computed on the LiDAR's depth image to the
policy's input. This module gives the global branch that input: for each pair of consecutive
frames of the grid V in R^{T x H x W} (Sec. III.C), the Lucas-Kanade flow (u along azimuth,
v along elevation, in cells per frame) over each cell's 3 x 3 neighbourhood. The frames are
already aligned to the current goal frame, so static structure gives no flow and what remains
is the motion of dynamic obstacles -- at the grid's resolution, the coarse flow the paper
argues against.

The flow is computed inside the network from the depth it already receives, so an exported
model is self-contained and the navigator's perception is unchanged.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Tikhonov term of the 2 x 2 normal equations: a cell whose neighbourhood has no gradient
# (open sky, a flat wall seen square on) gets zero flow instead of a division by ~0. In the
# units of the inverse depth the branch feeds (0..1), an edge of 0.1 summed over its window
# gives ~1e-2: 1e-4 biases such an edge's flow by about 1 %.
REGULARISATION = 1e-4
# Lucas-Kanade linearises over about a cell; a larger solution is an ill-posed window, not a
# faster obstacle, and is clipped so that it cannot dominate the CNN's input.
LIMIT = 2.0  # cells per frame


def _wrap(x: Tensor) -> Tensor:
    """[..., H, W] -> [..., H, W + 2]: one column more on each side, round the azimuth (the
    grid spans 360 deg)."""
    return torch.cat((x[..., -1:], x, x[..., :1]), dim=-1)


def _gradients(x: Tensor) -> tuple[Tensor, Tensor]:
    """Spatial derivatives of [..., H, W] in units per cell: central differences, round the
    azimuth, and one-sided ones at the elevation's edge rows, where the grid ends."""
    a = _wrap(x)
    gx = 0.5 * (a[..., 2:] - a[..., :-2])
    gy = torch.cat((x[..., 1:2, :] - x[..., :1, :],
                    0.5 * (x[..., 2:, :] - x[..., :-2, :]),
                    x[..., -1:, :] - x[..., -2:-1, :]), dim=-2)
    return gx, gy


def _box(x: Tensor) -> Tensor:
    """Sum over each cell's 3 x 3 neighbourhood: round the azimuth, and only the rows that
    exist at the elevation's edges."""
    a = _wrap(x)
    rows = a[..., :-2] + a[..., 1:-1] + a[..., 2:]
    zero = torch.zeros_like(rows[..., :1, :])
    p = torch.cat((zero, rows, zero), dim=-2)
    return p[..., :-2, :] + p[..., 1:-1, :] + p[..., 2:, :]


def depth_flow(grid: Tensor, regularisation: float = REGULARISATION, limit: float = LIMIT
               ) -> Tensor:
    """Lucas-Kanade flow between consecutive frames of ``grid`` [B, T, H, W] (frame 0 the
    newest): [B, 2 (T - 1), H, W], the pairs (0, 1), (1, 2), ... as (u, v) channels each,
    clipped to +-``limit`` (the constants are arguments so that TorchScript compiles them in).

    A frame is the one before it moved by d = (u, v): V_k(x) = V_{k+1}(x - d), so to first
    order g_x u + g_y v = -(V_k - V_{k+1}), solved in least squares over the 3 x 3 window. The
    spatial gradients g are averaged over the pair's two frames, which makes the estimate
    exact to second order where the differences are central (a shifted parabola gives d
    exactly) and to first order at the edge rows (a shifted ramp gives d in every row).
    """
    gx, gy = _gradients(grid)
    gx = 0.5 * (gx[:, :-1] + gx[:, 1:])
    gy = 0.5 * (gy[:, :-1] + gy[:, 1:])
    gt = grid[:, :-1] - grid[:, 1:]
    sxx = _box(gx * gx) + regularisation
    syy = _box(gy * gy) + regularisation
    sxy = _box(gx * gy)
    sxt = _box(gx * gt)
    syt = _box(gy * gt)
    det = sxx * syy - sxy * sxy
    u = (sxy * syt - syy * sxt) / det
    v = (sxy * sxt - sxx * syt) / det
    return torch.stack((u, v), dim=2).flatten(1, 2).clamp(-limit, limit)
