"""Offscreen rendering of a simulated trial (MuJoCo's renderer) to an animated GIF.

MuJoCo's renderer needs an OpenGL context: headless, set ``MUJOCO_GL=egl`` (works on machines
with EGL, GPU or not; ``osmesa`` needs libOSMesa) *before* ``mujoco`` is first imported.
``hoisynth simulate --render`` sets ``MUJOCO_GL=egl`` when it is unset.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from hoisynth._io import atomic_write_bytes
from hoisynth.errors import HoisynthError
from hoisynth.sim.motion import HumanMotion
from hoisynth.sim.retarget import Retargeting
from hoisynth.sim.robots import load_robot
from hoisynth.sim.scene import build_scene
from hoisynth.sim.simulate import SimConfig

__all__ = ["render_trial"]


def render_trial(
    motion: HumanMotion,
    traj: Retargeting,
    config: SimConfig,
    out: str | Path,
    trial: int = 0,
    size: tuple[int, int] = (320, 240),
    every: int = 2,
) -> Path:
    """Simulate ``trial`` again and write every ``every``-th frame to the GIF ``out``.

    Returns the path. The camera looks at the object's start from the person's side (-y).
    """
    from hoisynth.sim.rollout import run_trial

    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise HoisynthError(f"--render {out}: only .gif is written; pass a .gif name")
    scale = traj.world_scale
    robots = {s: load_robot(traj.robot, s) for s in traj.hands}
    names = {s: h.joint_names for s, h in traj.hands.items()}
    parts = None if motion.parts is None else [p * scale for p in motion.parts]
    scene = build_scene(
        robots, names, motion.vertices * scale, motion.faces, scale, config.scene, parts
    )
    m = scene.model
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), size[0])
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), size[1])
    try:
        renderer = mujoco.Renderer(m, height=size[1], width=size[0])
    except Exception as e:  # no OpenGL context
        raise HoisynthError(
            f"MuJoCo cannot render here ({type(e).__name__}: {e}); set MUJOCO_GL=egl (or osmesa) "
            "before starting"
        ) from None
    cam = mujoco.MjvCamera()
    cam.lookat[:] = motion.object_pos[0] * scale + np.array([0.0, 0.0, 0.08 * scale])
    cam.distance, cam.azimuth, cam.elevation = 0.75 * scale, 90.0, -25.0
    frames: list[np.ndarray] = []

    def grab(t: int, data: mujoco.MjData) -> None:
        if t % every == 0:
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())

    try:
        run_trial(scene, traj, motion.object_pos[0] * scale, motion.object_rot[0],
                  motion.num_frames, config.seed, trial, config.control, on_frame=grab)  # fmt: skip
    finally:
        renderer.close()
    import imageio.v3 as iio

    data = iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                       duration=int(round(1000 * every / motion.fps)), loop=0)  # fmt: skip
    atomic_write_bytes(out, data)
    return out
