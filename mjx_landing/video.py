"""MP4 videos of evaluation episodes, rendered with MuJoCo from recorded ``qpos``.

The camera is the scene's ``follow`` camera (models/husky.xml: it tracks the UGV). Each
frame carries the task and the time; the drone, a few pixels at that distance, is ringed.
MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so a
command line calls ``choose_gl_backend`` before importing anything that imports mujoco;
this module itself imports mujoco only inside ``render``.
"""

import ctypes.util
import glob
import math
import os
import pathlib
import warnings

import numpy as np

from mjx_landing.constants import TERMINATIONS  # names only: MuJoCo must not load before MUJOCO_GL is set

HOLD_S = 1.0
"""Seconds the last frame of each episode is held, with its outcome written on it."""


def choose_gl_backend(environ=os.environ) -> str:
    """Sets ``MUJOCO_GL`` unless the user did: egl with an NVIDIA GPU, else osmesa if
    libOSMesa is installed, else egl (Mesa's EGL renders on a CPU too). Returns it."""
    if environ.get("MUJOCO_GL"):
        return environ["MUJOCO_GL"]
    cpu_only = environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu"
    if not cpu_only and glob.glob("/dev/nvidia[0-9]*"):
        backend = "egl"
    elif ctypes.util.find_library("OSMesa"):
        backend = "osmesa"
    else:
        backend = "egl"
    environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    elif backend == "egl":
        environ.setdefault("PYOPENGL_PLATFORM", "egl")
    return backend


def hold_frames(dt: float) -> int:
    """Frames the last frame is repeated: HOLD_S at one frame per policy step ``dt``."""
    return max(1, round(HOLD_S / dt))


def outcome(records: dict, b: int) -> str:
    """How episode ``b`` of the rollout records ended, in words."""
    words = {"out_of_bounds": "out of bounds", "nonfinite": "physics diverged"}
    for key in TERMINATIONS:
        if records[key][:, b].sum() > 0:
            return words.get(key, key)
    return "timed out"


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one fixed-size bitmap font
        return ImageFont.load_default()


def _project(model, data, cam: int, point, width: int, height: int):
    """Pixel (x, y) of world ``point`` in camera ``cam`` and its distance; None behind it."""
    rel = np.asarray(data.cam_xmat[cam]).reshape(3, 3).T @ (np.asarray(point) - data.cam_xpos[cam])
    if rel[2] >= -1e-6:  # MuJoCo cameras look along their -z axis
        return None
    focal = 0.5 * height / math.tan(math.radians(model.cam_fovy[cam]) / 2)
    depth = -rel[2]
    return width / 2 + focal * rel[0] / depth, height / 2 - focal * rel[1] / depth, depth, focal


def _annotate(frame: np.ndarray, lines: list[str], ring=None) -> np.ndarray:
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    size = max(10, frame.shape[0] // 28)
    font = _font(size)
    if ring is not None:
        x, y, r = ring
        draw.ellipse([x - r, y - r, x + r, y + r], outline=(255, 40, 40), width=max(2, size // 6))
    y = 4
    for line in lines:
        box = draw.textbbox((6, y), line, font=font)
        draw.rectangle([box[0] - 3, box[1] - 2, box[2] + 3, box[3] + 2], fill=(0, 0, 0))
        draw.text((6, y), line, fill=(255, 255, 255), font=font)
        y = box[3] + 5
    return np.asarray(image)


def _write_episode(writer, renderer, mj_model, data, cam, drone_qpos, ep, dt, hold, width, height) -> int:
    import mujoco

    qpos = np.asarray(ep["qpos"])
    steps = qpos.shape[0] - 1
    for t in range(steps + 1 + hold):
        i = min(t, steps)
        data.qpos[:] = qpos[i]
        mujoco.mj_forward(mj_model, data)
        renderer.update_scene(data, camera=cam)
        pixels = renderer.render()
        seen = _project(mj_model, data, cam, qpos[i][drone_qpos:drone_qpos + 3], width, height)
        ring = None
        if seen is not None:
            x, y, depth, focal = seen
            ring = (x, y, max(8.0, focal * 0.15 / depth))
        status = f"t = {i * dt:4.1f} s (step {i}/{steps})"
        if t >= steps:
            status += f": {ep['outcome']}"
        writer.append_data(_annotate(pixels, [ep["title"], status], ring))
    return steps + 1 + hold


def render(path, mj_model, drone_qpos: int, episodes: list[dict], dt: float,
           width: int = 640, height: int = 480, camera: str = "follow") -> int:
    """Writes one MP4 of every episode in turn; returns the number of frames.

    Each of ``episodes`` is a dict: ``qpos`` (steps + 1, nq) from the start state on,
    ``title`` (the first caption line) and ``outcome``. Frames are one policy step
    (``dt``) apart, played in real time; each episode's last frame is held ``HOLD_S``.
    """
    import imageio
    import mujoco

    mj_model.vis.global_.offwidth = max(int(mj_model.vis.global_.offwidth), width)
    mj_model.vis.global_.offheight = max(int(mj_model.vis.global_.offheight), height)
    cam = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        raise ValueError(f"the scene has no camera {camera!r}")
    data = mujoco.MjData(mj_model)
    renderer = mujoco.Renderer(mj_model, height, width)
    hold = hold_frames(dt)
    frames = 0
    try:
        with warnings.catch_warnings():
            # imageio-ffmpeg starts ffmpeg with fork+exec, which JAX warns about; harmless here
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
            writer = imageio.get_writer(str(path), fps=1.0 / dt, codec="libx264", quality=7,
                                        macro_block_size=2, ffmpeg_log_level="error")
            try:
                for ep in episodes:
                    frames += _write_episode(writer, renderer, mj_model, data, cam, drone_qpos, ep,
                                             dt, hold, width, height)
            finally:
                writer.close()
    finally:
        renderer.close()
    return frames


def write(cfg, env, tasks, records, qpos0, stream) -> int:
    """Renders the first episode of each task of an evaluation (``cfg`` an EvalConfig, ``env``
    its LandingEnv, ``records``/``qpos0`` its rollout's) into ``cfg.video``."""
    from mjx_landing import models  # brings MuJoCo: only once MUJOCO_GL is settled

    episodes = []
    for i, (v, w) in enumerate(tasks):
        b = i * cfg.episodes
        steps = int(records["active"][:, b].sum())
        extra = []
        if cfg.action_delay:
            extra.append(f"delay {cfg.action_delay}")
        if cfg.obs_noise:
            extra.append(f"noise {cfg.obs_noise:g}")
        title = f"task v={v:.2f} m/s, w={w:+.2f} rad/s" + (f" ({', '.join(extra)})" if extra else "")
        episodes.append({"qpos": np.concatenate([qpos0[b][None], records["qpos"][:steps, b]]),
                         "title": title, "outcome": outcome(records, b)})
    path = pathlib.Path(cfg.video)
    path.parent.mkdir(parents=True, exist_ok=True)
    print(f"rendering {len(episodes)} episode(s) with MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}...",
          file=stream, flush=True)
    frames = render(path, models.load_model(env.config.physics_dt), env.physics.ids.drone_qpos,
                          episodes, env.dt, cfg.video_width, cfg.video_height)
    print(f"wrote {path} ({frames} frames, {frames * env.dt:.1f} s)", file=stream)
    return frames
