"""Videos of evaluation episodes, drawn headless with MuJoCo's renderer.

``python -m acr_actor render REC.json -o out.gif`` draws the episodes that ``actor --policy FILE
--record REC.json`` recorded (the task's MJCF and, per env step, ``qpos`` and the mocap bodies'
positions); ``python -m acr_actor eval --env gym:ID --policy FILE --video out.gif`` records a
gymnasium env's own frames. ``learner eval RUN --video out.gif`` runs one or the other.

Headless OpenGL: OSMesa by default (``MUJOCO_GL=osmesa``; Debian's ``libosmesa6``), or EGL with
``MUJOCO_GL=egl`` (``libegl1`` and ``libegl-mesa0``). Output by extension: ``.gif`` (Pillow),
``.png`` (the first frame only, a picture), ``.mp4`` (``ffmpeg`` on ``PATH``).
"""

from __future__ import annotations

import ctypes.util
import json
import os
import shutil
import subprocess

import numpy as np


class RenderError(Exception):
    """What is missing or wrong, in one line."""


def setup_gl() -> str:
    """Chooses the headless OpenGL backend before ``mujoco`` is imported, and checks that its
    library is there; returns the backend's name."""
    gl = os.environ.setdefault("MUJOCO_GL", "osmesa")
    if gl == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        if ctypes.util.find_library("OSMesa") is None:
            raise RenderError(
                "rendering needs libOSMesa (Debian: apt-get install libosmesa6; deploy/render-deps.sh does it), "
                "or MUJOCO_GL=egl with libegl1 and libegl-mesa0"
            )
    elif gl == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        if ctypes.util.find_library("EGL") is None:
            raise RenderError("MUJOCO_GL=egl needs libEGL (Debian: apt-get install libegl1 libegl-mesa0)")
    return gl


def _camera(mujoco, model, data, env: str):
    """A free camera on the box around every geom but the floor planes (which would make the
    model's own extent far too large), from above for a maze, from the side otherwise."""
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    mujoco.mj_forward(model, data)
    solid = np.asarray(model.geom_type) != mujoco.mjtGeom.mjGEOM_PLANE
    if solid.any():
        pos = np.asarray(data.geom_xpos)[solid]
        r = np.asarray(model.geom_rbound)[solid][:, None]
        lo, hi = (pos - r).min(axis=0), (pos + r).max(axis=0)
        cam.lookat[:] = 0.5 * (lo + hi)
        extent = float(np.max(hi - lo))
    else:
        extent = float(model.stat.extent)
    if env.startswith("maze"):
        cam.elevation, cam.azimuth, cam.distance = -90.0, 90.0, 1.2 * extent
    else:
        cam.elevation, cam.azimuth, cam.distance = -30.0, 135.0, 1.4 * extent
    return cam


# Colours for the bodies a viewer looks for (the task models set none: every geom is grey),
# by body name; visual only, the physics never reads a geom's colour.
_COLOURS = (("object", (0.85, 0.2, 0.15, 1.0)), ("box", (0.85, 0.2, 0.15, 1.0)), ("spinner", (0.85, 0.2, 0.15, 1.0)),
            ("goal", (0.2, 0.75, 0.25, 1.0)), ("target", (0.2, 0.75, 0.25, 1.0)), ("fingertip", (0.95, 0.8, 0.2, 1.0)),
            ("particle", (0.95, 0.8, 0.2, 1.0)), ("agent", (0.95, 0.8, 0.2, 1.0)))


def _colour(mujoco, model) -> None:
    for g in range(model.ngeom):
        if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("wall"):
            model.geom_rgba[g] = (0.3, 0.35, 0.55, 1.0)
            continue
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) or ""
        for key, rgba in _COLOURS:
            if key in body:
                model.geom_rgba[g] = rgba
                break


def recorded_frames(rec: dict, width: int, height: int, every: int = 1, episodes: int | None = None):
    """The frames of a recording (``actor --record``), one per ``every`` env steps, as
    ``[height, width, 3]`` uint8 arrays."""
    setup_gl()
    import mujoco

    model = mujoco.MjModel.from_xml_string(rec["model_xml"])
    # The task models carry no lights of their own for a camera: a bright headlight instead.
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.7
    model.vis.headlight.specular[:] = 0.2
    _colour(mujoco, model)
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    if model.nq != int(rec["nq"]) or model.nmocap != int(rec["nmocap"]):
        raise RenderError(f"the recording has nq {rec['nq']} and {rec['nmocap']} mocap bodies, its model {model.nq} and {model.nmocap}")
    renderer = mujoco.Renderer(model, height, width)
    first = rec["episodes"][0]["qpos"][0] if rec["episodes"] and rec["episodes"][0]["qpos"] else None
    if first is not None:
        data.qpos[:] = first
    cam = _camera(mujoco, model, data, rec["env"])
    try:
        for ep in rec["episodes"][:episodes]:
            for f, (qpos, mocap) in enumerate(zip(ep["qpos"], ep["mocap_pos"])):
                if f % every:
                    continue
                data.qpos[:] = qpos
                if model.nmocap:
                    data.mocap_pos[:] = np.asarray(mocap, dtype=np.float64).reshape(model.nmocap, 3)
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                yield renderer.render().copy()
    finally:
        renderer.close()


def write_video(frames, out: str, fps: float) -> dict:
    """Writes ``frames`` to ``out`` (``.gif``, ``.png`` or ``.mp4``); returns the figures the
    tests check: frame count, size, how many frames are not blank, how much the last differs
    from the first."""
    ext = os.path.splitext(out)[1].lower()
    if ext not in (".gif", ".png", ".mp4"):
        raise RenderError(f"--video {out}: expected a .gif, .png or .mp4 file")
    if ext == ".mp4" and shutil.which("ffmpeg") is None:
        raise RenderError("an .mp4 needs ffmpeg on PATH (Debian: apt-get install ffmpeg); a .gif needs nothing more")
    frames = list(frames)
    if not frames:
        raise RenderError("no frames to write (the recording has no episode)")
    h, w, _ = frames[0].shape
    if ext == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:], duration=max(20, int(round(1000 / fps))), loop=0)
    elif ext == ".png":
        from PIL import Image

        Image.fromarray(frames[0]).save(out)
    else:
        cmd = ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps:g}", "-i", "-", "-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", out]
        subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), check=True)
    stds = [float(f.std()) for f in frames]
    return {
        "out": out,
        "frames": len(frames) if ext != ".png" else 1,
        "width": w,
        "height": h,
        "fps": fps,
        "nonblank_frames": sum(s > 2.0 for s in stds),
        "first_last_mean_abs_diff": float(np.abs(frames[0].astype(np.int16) - frames[-1].astype(np.int16)).mean()),
    }


def frame_step(step_seconds: float, max_fps: float = 25.0) -> tuple[int, float]:
    """``(every, fps)``: draw one frame per ``every`` env steps so that the video plays in real
    time at no more than ``max_fps`` frames per second."""
    every = max(1, int(round((1.0 / max_fps) / step_seconds)))
    return every, 1.0 / (every * step_seconds)


def render_main(argv) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m acr_actor render",
                                description="Draw the episodes `actor --policy FILE --record REC` recorded; one JSON line.")
    p.add_argument("recording")
    p.add_argument("-o", "--out", required=True, help=".gif, .png (the first frame) or .mp4")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--episodes", type=int, default=None, help="the first N recorded episodes (default: all)")
    a = p.parse_args(argv)
    if not (16 <= a.width <= 4096 and 16 <= a.height <= 4096):
        raise ValueError(f"--width and --height: expected 16..=4096, found {a.width}x{a.height}")
    with open(a.recording) as f:
        rec = json.load(f)
    every, fps = frame_step(float(rec["step_seconds"]))
    stats = write_video(recorded_frames(rec, a.width, a.height, every, a.episodes), a.out, fps)
    stats.update({"env": rec["env"], "gl": os.environ.get("MUJOCO_GL"), "every": every})
    print(json.dumps(stats))
    return 0
