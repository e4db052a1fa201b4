"""Network parameters (Fig. 2). Defaults follow the public D-NAV code."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NetworkConfig:
    """Layer sizes and ablation switches of the D-Nav policy.

    CNN kernels/strides are given as (elevation, azimuth): the depth grid is laid out [H, W]
    like an image, the transpose of D-NAV's [azimuth, elevation] layout, so its (5, 3) kernels
    along (azimuth, elevation) appear here as (3, 5).
    """

    cnn_channels: tuple[int, ...] = (16, 16, 16)
    cnn_kernel: tuple[int, int] = (3, 5)
    cnn_strides: tuple[tuple[int, int], ...] = ((1, 1), (1, 2), (2, 2))
    global_features: int = 128  # F_global
    point_mlp: tuple[int, ...] = (32, 8)  # shared per-point MLP 3 -> 32 -> 8, max-pooled
    diff_mlp: tuple[int, ...] = (64, 8)  # Diff-MLP over the T frame features -> F_diff
    state_mlp: tuple[int, ...] = (64,)  # state encoder -> F_state
    action_mlp: tuple[int, ...] = (256, 128)  # Action Net trunk on F_total
    use_global: bool = True  # False: the "local only" ablation
    use_local: bool = True  # False: the "global only" ablation (FHD-style baseline)
    # The global branch also sees the optical flow between consecutive grids (policy/flow.py):
    # with use_local off, the flow-aided (FAF-style) baseline.
    flow: bool = False
    init_log_std: float = -0.5  # Gaussian exploration noise of the actor (training only)

    def __post_init__(self) -> None:
        if not (self.use_global or self.use_local):
            raise ValueError("NetworkConfig: at least one of use_global / use_local must be on")
        if self.flow and not self.use_global:
            raise ValueError("NetworkConfig: flow is an input of the global branch (use_global)")
        if len(self.cnn_strides) != len(self.cnn_channels):
            raise ValueError("NetworkConfig: cnn_strides needs one entry per cnn_channels entry")
