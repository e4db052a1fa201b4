"""The scan history of eq. 3: the last T scans and the pose each was taken at.

Each scan is stored once, on arrival, *levelled*: rotated by the full body->world attitude so its
axes are the world's, its origin the UAV position at capture time (eq. 2 without the final yaw
R_z(-psi_0)). Re-expressing scan t-k in the current goal-aligned frame (eq. 3) is then the
translation p_{t-k} - p_t and one yaw rotation by -psi_0, done per tick in
:mod:`dnav_ros.perception.projection`. Because the yaw is applied last and exactly, eq. 3's
R_delta-psi heading residual is accounted for by construction.

Storage is a per-environment ring buffer (a push copies one scan, never the older ones), laid
out coordinate-major [B, T, 3, N] so that the per-tick maths runs on contiguous rows. Points
are stored truncated to ``r_s + history_margin``: one farther than that from where it was seen
cannot come within r_s unless the UAV moved more than the margin over the history window.
Each stored scan keeps its points first, ``counts`` of them, then a far-away sentinel position
in the padding: the torch ops need no validity mask (the range test drops the sentinel) and
the CPU kernels stop at the count.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dnav_ros import backend as backends
from dnav_ros.perception import backends as implementations
from dnav_ros.perception.config import PerceptionConfig

FAR = 1.0e6  # metres: sentinel coordinate of a dropped or padding point


class ScanHistory:
    """Ring buffer of levelled scans, batched over B environments.

    ``points`` [B, T, 3, N], ``positions`` [B, T, 3]; ``head`` [B] is the slot of the newest
    scan. With ``max_points=None`` the point capacity follows the scans (the onboard case:
    clouds of varying size, a batch of one, compacted to the points that can matter).
    ``backend`` (:mod:`dnav_ros.backend`; default by device) runs the per-point
    work of ``push`` and of :func:`~dnav_ros.perception.observation.observe` on this history.
    """

    def __init__(
        self,
        cfg: PerceptionConfig,
        batch_size: int = 1,
        max_points: int | None = None,
        device: torch.device | str = "cpu",
        backend: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.backend = backends.choose(self.device, backend)
        self.ops = implementations.get(self.backend)  # what push and observe call
        self.compact = max_points is None
        t = cfg.history
        self.points = torch.full((batch_size, t, 3, max_points or 0), FAR, device=self.device)
        self.counts = torch.zeros(batch_size, t, dtype=torch.long, device=self.device)
        self.positions = torch.zeros(batch_size, t, 3, device=self.device)
        self.head = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self.filled = torch.zeros(batch_size, dtype=torch.bool, device=self.device)
        self._frames = torch.arange(t, device=self.device)

    @property
    def capacity(self) -> int:
        return self.points.shape[3]

    def stored(self) -> Tensor:
        """The point buffer [B,T,3,N'] without the columns no scan uses (the resize headroom of
        a compact history); a view, so free."""
        if not self.compact:
            return self.points
        return self.points[..., : int(self.counts.max())]

    def order(self) -> Tensor:
        """Slot of frame k for k = 0 (current), 1, ..., T-1: [B, T]."""
        return (self.head[:, None] - self._frames[None, :]) % self.cfg.history

    def reset(self, envs: Tensor) -> None:
        """Forget the history of the envs in bool mask ``envs`` [B]; their next push fills it."""
        self.filled &= ~envs

    def push(
        self,
        points_body: Tensor,
        valid: Tensor | None,
        rotation: Tensor,
        position: Tensor,
        scanned: Tensor | None = None,
        reset: Tensor | None = None,
    ) -> None:
        """Store one new scan per env (eq. 3's PC_t with its pose p_t).

        points_body [B,N,3] in the body frame, valid [B,N] (None: all), rotation [B,3,3]
        body->world, position [B,3]. ``scanned`` [B] picks the envs that got a scan this tick
        (the others keep their history); ``reset`` [B] marks envs whose history is replaced by
        copies of this scan (a new episode starts with zero temporal difference, not with the
        last episode's frames). NaN/inf points are dropped here, so nothing downstream sees them.
        """
        if self.compact and self.batch_size == 1:
            kept = self.ops.level_one(points_body[0], None if valid is None else valid[0],
                                      rotation[0], self.cfg.keep_radius)
            self._push_one(kept, position[0], scanned, reset)
            return
        take = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        if scanned is not None:
            take &= scanned
        fill = take & (~self.filled if reset is None else (reset | ~self.filled))
        advance = take & ~fill
        self.head = torch.where(advance, (self.head + 1) % self.cfg.history, self.head)
        n = points_body.shape[1]
        if self.compact:
            kept = self.counts.clone()
            envs = torch.arange(self.batch_size, device=self.device)
            kept[envs[take], self.head[take]] = 0  # the slot being overwritten
            kept[fill] = 0
            self._fit(max(n, int(kept.max())))
        elif n > self.capacity:
            raise ValueError(f"scans of {n} points, but the history holds {self.capacity}")
        self.ops.store(self, points_body, valid, rotation, take, fill)
        env = take.nonzero().squeeze(1)
        slot = self.head[env]
        self.positions[env, slot] = position[env]
        if bool(fill.any()):
            self.positions[fill] = position[fill][:, None]
        self.filled |= take

    def _push_one(
        self, points: Tensor, position: Tensor, scanned: Tensor | None, reset: Tensor | None
    ) -> None:
        """The onboard case (one env, clouds of any size): the scan's kept points [3,n]
        written with plain slicing (no per-env index tensors)."""
        if scanned is not None and not bool(scanned[0]):
            return
        n = points.shape[1]
        fresh = not bool(self.filled[0]) or (reset is not None and bool(reset[0]))
        head = int(self.head[0]) if fresh else (int(self.head[0]) + 1) % self.cfg.history
        self.head[0] = head
        counts = self.counts[0].tolist()
        kept = [] if fresh else [c for slot, c in enumerate(counts) if slot != head]
        self._fit(max([n, *kept]))
        slots = slice(None) if fresh else head
        self.points[0, slots, :, :n] = points
        self.points[0, slots, :, n:] = FAR
        self.counts[0, slots] = n
        self.positions[0, slots] = position
        self.filled[0] = True

    def _fit(self, needed: int) -> None:
        """Size the buffer to ``needed``, the largest scan that will be in the window after
        this push.

        Grown or shrunk as clouds change, so one huge cloud slows perception only while it is
        part of the history.
        """
        # Hysteresis: grow with 25 % headroom and shrink only below half full, so clouds that
        # grow a little every scan (a wall coming into range) do not reallocate every tick.
        if needed <= self.capacity and 2 * needed >= self.capacity:
            return
        needed += needed // 4
        shared = min(needed, self.capacity)
        points = torch.full(
            (self.batch_size, self.cfg.history, 3, needed), FAR, device=self.device
        )
        points[..., :shared] = self.points[..., :shared]
        self.points = points


def level(points_body: Tensor, valid: Tensor | None, rotation: Tensor, keep_radius: float
          ) -> tuple[Tensor, Tensor]:
    """Eq. 2 without the final yaw, in torch: the scans [B,N,3] in the body frame rotated to
    levelled world axes, [B,3,N] with each scan's kept points (finite, ``valid``, within
    ``keep_radius``) first in their order and :data:`FAR` after, and their counts [B]."""
    levelled = torch.bmm(rotation, points_body.transpose(1, 2))  # [B,3,N]
    levelled = torch.nan_to_num_(levelled, nan=FAR, posinf=FAR, neginf=FAR)
    keep = levelled.square().sum(1) <= keep_radius**2  # [B,N]
    if valid is not None:
        keep &= valid
    # Kept points first, in order (a stable sort of the drop flags), the sentinel after.
    first = torch.sort((~keep).to(torch.uint8), dim=1, stable=True).indices
    levelled = levelled.gather(2, first[:, None, :].expand(-1, 3, -1))
    count = keep.sum(1)
    padding = torch.arange(levelled.shape[2], device=levelled.device) >= count[:, None]
    return levelled.masked_fill_(padding[:, None, :], FAR), count
