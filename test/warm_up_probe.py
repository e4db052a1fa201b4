"""In a fresh process (nothing compiled or loaded yet): the shipped model's core warmed up,
then flown through what a flight brings -- waypoints then the goal, clouds in the body, lidar
and odometry frames, a body-frame twist, a wall the shield slows for, a face coming at the UAV,
an odometry gap, the clock going back, the goal reached. Prints, as JSON, what the flight did
and every numba kernel of the package that gained a signature after the warm-up (compiled, or
loaded from numba's disk cache: either is work the warm-up should have done)."""

from __future__ import annotations

import json
import sys

import numpy as np
from numba.core.dispatcher import Dispatcher

from dnav_ros.navigator import NavigatorConfig, NavigatorCore
from dnav_ros.policy import load_policy

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


def signatures() -> dict[str, int]:
    """Each of the package's numba kernels and how many signatures it holds."""
    return {f"{name}.{attr}": len(value.signatures)
            for name, module in list(sys.modules.items()) if name.startswith("dnav_ros")
            for attr, value in list(vars(module).items()) if isinstance(value, Dispatcher)}


def face(x: float, half: float = 0.4, step: float = 0.04) -> np.ndarray:
    """A square of points facing the UAV, ``x`` metres ahead."""
    g = np.arange(-half, half + 1e-9, step)
    y, z = np.meshgrid(g, g)
    return np.stack((np.full(y.size, x), y.ravel(), 1.0 + z.ravel()), 1).astype(np.float32)


def fly(core: NavigatorCore) -> dict[str, object]:
    """The inputs of a short flight, ticked at 10 Hz; what the ticks did."""
    seen: dict[str, object] = {"states": set(), "moving": 0, "interventions": 0, "active": 0}
    core.set_targets(np.array([[0.5, 0.0, 1.0], [2.0, 0.0, 1.0], [6.0, 0.0, 1.0]]), "")
    x, t = 0.0, 0.0
    frames = ("body", core.cfg.lidar_frame, "camera_init")
    for step in range(40):
        t = round(t + 0.1, 6)
        if step == 20:
            t += 1.0  # an odometry gap: the history starts again
        x = min(x + 0.15, 6.0)
        frame = frames[step % 3]
        # A face coming head-on, then a wall the UAV flies at, in the UAV's own frame.
        points = face(3.0 - 0.2 * step) if step < 12 else face(1.2, half=2.0, step=0.05)
        if frame == "camera_init":  # the odometry frame: the cloud registered in the world
            points = points + np.float32([x, 0.0, 0.0])
        core.on_odom(t, t, "camera_init", np.array([x, 0.0, 1.0]), IDENTITY_Q,
                     np.array([1.5, 0.0, 0.0]), twist_in_body=step % 2 == 0)
        core.on_cloud(t, t, frame, points)
        result = core.tick(t)
        seen["states"].add(result.state)
        seen["active"] = max(seen["active"], result.active)
        if result.shield is not None:
            seen["moving"] = max(seen["moving"], int(result.shield.moving))
    core.on_odom(t - 5.0, t - 5.0, "camera_init", np.array([x, 0.0, 1.0]), IDENTITY_Q)
    seen["states"].add(core.tick(t - 5.0).state)  # the clock went back: inputs forgotten
    seen["interventions"] = core.interventions
    seen["states"] = sorted(seen["states"])
    return seen


def main() -> None:
    cfg = NavigatorConfig()
    core = NavigatorCore(cfg, load_policy(cfg.model))
    core.warm_up()
    before = signatures()
    seen = fly(core)
    after = signatures()
    late = sorted(name for name, count in after.items() if count > before.get(name, 0))
    print(json.dumps({"late": late, "kernels": len(after), **seen}))


if __name__ == "__main__":
    main()
