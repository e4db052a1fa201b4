"""Pictures of a simulated episode: top-down world + trajectory, and one tick's perception."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dnav_ros.perception import Observation
from dnav_ros.sim.env import NavEnv, toward_target


def fly(env: NavEnv, steps: int, tick: int) -> dict[str, object]:
    """Run env 0 with :func:`toward_target` until its episode ends or ``steps`` pass.

    Returns the trajectory (true positions), start, goal and rings, the world geometry as it
    was at ``tick`` (-1: the last tick of the episode), that tick's latest LiDAR scan (world
    frame) and observation.
    """
    env.reset()
    w = env.world
    layout = {
        "start": w.start[0].copy(),
        "goal": w.goal[0].copy(),
        "rings": list(zip(w.ring_centre[0].copy(), w.ring_normal[0].copy(), strict=True)),
    }
    traj = [env.vehicle.position[0].cpu().numpy().copy()]
    frames: list[dict[str, object]] = []
    for _ in range(steps):
        names = ("boxes", "cylinders", "spheres", "capsules")
        world = {k: a[0].copy() for k, a in zip(names, w.arrays(), strict=True)}
        points = env.lidar.points[0].astype(np.float64)
        rot = env.scan_rotation[0].cpu().numpy().astype(np.float64)
        scan = points[env.lidar.valid[0]] @ rot.T + env.scan_position[0].cpu().numpy()
        frames.append({"world": world, "points": scan, "obs": env.obs})
        result = env.step(toward_target(env))
        if bool(result.done[0]):
            break
        traj.append(env.vehicle.position[0].cpu().numpy().copy())
    frame = frames[tick if -len(frames) <= tick < len(frames) else -1]
    return {"trajectory": np.asarray(traj), **layout, **frame}


def _draw_world(ax: object, world: dict[str, np.ndarray], env: NavEnv) -> None:
    """Static obstacles grey, dynamic ones green (as in the paper's Fig. 4), rings purple."""
    from matplotlib.patches import Circle, Polygon

    w = env.world
    box_colour = ["0.35"] * len(world["boxes"])
    for part, colour in (
        (w.lin_boxes, "tab:green"),
        (w.rot_boxes, "tab:olive"),
        (w.ring_boxes, "tab:purple"),
    ):
        box_colour[part] = [colour] * len(box_colour[part])
    for row, colour in zip(world["boxes"], box_colour, strict=True):
        cx, cy, _, hx, hy, _, c, s = row
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        rot = np.array([[c, -s], [s, c]])
        ax.add_patch(Polygon(corners @ rot.T + (cx, cy), color=colour, lw=0))
    for j, (cx, cy, _, _, r) in enumerate(world["cylinders"]):
        colour = "tab:green" if j >= w.n_static_cyl else "0.35"
        ax.add_patch(Circle((cx, cy), r, color=colour, lw=0))
    for row in world["capsules"]:
        ax.plot([row[0], row[3]], [row[1], row[4]], color="tab:orange", lw=1.0)
    for cx, cy, cz, r in world["spheres"]:
        if cz > 0:
            ax.add_patch(Circle((cx, cy), r, color="tab:red"))


def render(env: NavEnv, out: str | Path, steps: int = 1500, tick: int = -1) -> Path:
    """Write a PNG: top-down world, trajectory and that tick's LiDAR points (left); the T depth
    grids, the bin saliency with the Top-K bins marked (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = fly(env, steps, tick)
    obs: Observation = data["obs"]  # type: ignore[assignment]
    cfg, pcfg = env.cfg, env.pcfg
    t = obs.depth.shape[1]
    fig = plt.figure(figsize=(15, 8))
    grid = fig.add_gridspec(t + 1, 2, width_ratios=(1.1, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    _draw_world(ax, data["world"], env)  # type: ignore[arg-type]
    traj = data["trajectory"]
    ax.plot(traj[:, 0], traj[:, 1], color="tab:blue", lw=1.5, label="trajectory")
    pts = data["points"]
    ax.scatter(pts[:, 0], pts[:, 1], s=1, color="tab:cyan", label="LiDAR (tick)")  # type: ignore[index]
    ax.plot(*data["start"][:2], "o", color="tab:blue", label="start")  # type: ignore[index]
    ax.plot(*data["goal"][:2], "*", ms=14, color="gold", mec="k", label="goal")  # type: ignore[index]
    size = cfg.world.size
    ax.set_xlim(0, size[0])
    ax.set_ylim(0, size[1])
    ax.set_aspect("equal")
    ax.set_title(f"{cfg.name}: top-down, {len(traj)} ticks")
    ax.legend(loc="lower left", fontsize=8, framealpha=0.9)

    extent = (-180, 180, pcfg.elevation_min_deg, pcfg.elevation_max_deg)
    for k in range(t):
        a = fig.add_subplot(grid[k, 1])
        depth = obs.depth[0, k].cpu().numpy()
        im = a.imshow(
            depth,
            origin="lower",
            extent=extent,
            aspect="auto",
            vmin=0,
            vmax=pcfg.sensing_radius,
            cmap="viridis",
        )
        a.set_title(f"D_t-{k} (m), azimuth relative to psi_0", fontsize=9)
        fig.colorbar(im, ax=a)
    a = fig.add_subplot(grid[t, 1])
    sal = obs.bin_saliency[0].cpu().numpy()
    im = a.imshow(sal, origin="lower", extent=extent, aspect="auto", cmap="magma")
    fig.colorbar(im, ax=a)
    nb_az = pcfg.n_bins_azimuth
    du = 360.0 / nb_az
    dv = (pcfg.elevation_max_deg - pcfg.elevation_min_deg) / pcfg.n_bins_elevation
    for rank, b in enumerate(obs.top_bins[0].tolist()):
        m, n = b % nb_az, b // nb_az
        x0, y0 = -180 + m * du, pcfg.elevation_min_deg + n * dv
        a.add_patch(plt.Rectangle((x0, y0), du, dv, fill=False, ec="cyan", lw=2))
        a.text(x0 + 2, y0 + 2, f"top{rank + 1}", color="cyan", fontsize=8)
    a.set_title("bin saliency (eq. 7), Top-K bins", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
