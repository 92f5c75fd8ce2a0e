"""Pictures of an episode: the gait figure and the robot (MuJoCo render, stick figure fallback)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dogbo.sim.controllers import legs
from dogbo.sim.gait import GaitSignals
from dogbo.sim.robot import Robot


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_gait(signals: GaitSignals, i: int = 0, path: str | Path = "gait.png", title: str = "") -> Path:
    """CoM height, torso pitch, foot heights and stance phases over time of episode ``i``."""
    plt = _pyplot()
    n = int(signals.n_valid[i])
    t = np.arange(n) * signals.dt
    fig, ax = plt.subplots(4, 1, figsize=(9, 7.5), sharex=True, constrained_layout=True)
    ax[0].plot(t, signals.com_z[i, :n], color="k")
    ax[0].set_ylabel("CoM height (m)")
    ax[1].plot(t, np.rad2deg(signals.pitch[i, :n]), color="tab:purple")
    ax[1].set_ylabel("torso pitch (°)")
    for leg, (name, colour) in enumerate((("left", "tab:blue"), ("right", "tab:orange"))):
        ax[2].plot(t, 100 * signals.foot_z[i, :n, leg], color=colour, label=name)
        stance = signals.contact[i, :n, leg]
        ax[3].fill_between(t, leg + 0.1, leg + 0.9, where=stance, color=colour, step="post", lw=0)
    ax[2].set_ylabel("foot height (cm)")
    ax[2].legend(loc="upper right", ncol=2, fontsize=8)
    ax[3].set_yticks([0.5, 1.5], ["left", "right"])
    ax[3].set_ylabel("stance")
    ax[3].set_xlabel("time (s)")
    if title:
        ax[0].set_title(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def render_frames(robot: Robot, qpos: np.ndarray, width: int = 480, height: int = 360) -> list[np.ndarray]:
    """Offscreen MuJoCo renders of ``qpos`` rows (``nframe x nq``) from the side camera."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    m = robot.model
    d = mujoco.MjData(m)
    frames = []
    with mujoco.Renderer(m, height, width) as renderer:
        for q in qpos:
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera="side")
            frames.append(renderer.render().copy())
    return frames


def _stick_points(robot: Robot, q: np.ndarray) -> list[np.ndarray]:
    st = robot.planar(q[None], np.zeros((1, robot.model.nv)))
    hip = np.array([st.x[0], st.z[0]])
    pitch = st.pitch[0]
    out = [np.stack([hip, hip + 0.5 * np.array([np.sin(pitch), np.cos(pitch)])])]
    for leg in (0, 1):
        a_a = pitch + st.thigh[0, leg]
        a_b = a_a + st.knee[0, leg]
        knee = hip + legs.L_SEG * np.array([-np.sin(a_a), -np.cos(a_a)])
        foot = knee + legs.L_SEG * np.array([-np.sin(a_b), -np.cos(a_b)])
        out.append(np.stack([hip, knee, foot]))
    return out


def robot_strip(robot: Robot, qpos: np.ndarray, path: str | Path = "robot.png", nframe: int = 6) -> Path:
    """A strip of ``nframe`` pictures of the robot along an episode (``qpos``: ``nframe_all x nq``).

    Uses MuJoCo's offscreen renderer where an OpenGL context can be had (EGL here), otherwise
    draws the planar stick figure.
    """
    plt = _pyplot()
    qpos = qpos[np.isfinite(qpos).all(1)]
    idx = np.linspace(0, len(qpos) - 1, nframe).round().astype(int)
    path = Path(path)
    try:
        frames = render_frames(robot, qpos[idx])
        fig, axes = plt.subplots(1, nframe, figsize=(2.6 * nframe, 2.4), constrained_layout=True)
        for ax, img in zip(np.atleast_1d(axes), frames):
            ax.imshow(img)
            ax.axis("off")
    except Exception:  # no OpenGL context: draw the stick figure instead
        fig, ax = plt.subplots(figsize=(12, 2.6), constrained_layout=True)
        for j in idx:
            for k, seg in enumerate(_stick_points(robot, qpos[j])):
                ax.plot(seg[:, 0], seg[:, 1], "-o", ms=2, color=["k", "tab:blue", "tab:orange"][k])
        ax.axhline(0, color="0.5", lw=1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
