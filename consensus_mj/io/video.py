"""Start the offscreen renderer (:mod:`consensus_mj.io.render`) in a child process.

MuJoCo chooses its OpenGL back-end when it is first imported, and ``run``
has imported it (for the plant) long before it renders; a child with
``MUJOCO_GL=egl`` (unless the user set ``MUJOCO_GL``) renders instead. Only
the standard library is imported here.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["RenderFailed", "parse_size", "probe", "render_videos", "video_name", "viewer_video_note"]

DEFAULT_SIZE = (960, 540)
DEFAULT_FPS = 25.0


class RenderFailed(Exception):
    """The renderer stopped (no GL, no PyAV, a bad run directory): its one-line message."""


def video_name(label: str) -> str:
    """``video.mp4`` for a single run, ``video_<label>.mp4`` for a comparison's run."""
    return f"video_{label}.mp4" if label else "video.mp4"


def parse_size(text: str) -> tuple[int, int]:
    """``"960x540"`` -> (960, 540); ValueError for anything else (sizes from 16 to 4096)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"expected WIDTHxHEIGHT such as 960x540, got {text!r}") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise ValueError(f"expected sizes from 16 to 4096, got {text!r}")
    return width, height


def _child(args: list[str], *, timeout: float | None) -> subprocess.CompletedProcess[str]:
    """``python -m consensus_mj.io.render ARGS`` with MUJOCO_GL=egl unless set, this package first on the path."""
    package_parent = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_parent, env.get("PYTHONPATH", "")) if p)
    return subprocess.run([sys.executable, "-m", "consensus_mj.io.render", *args], env=env, capture_output=True, text=True, timeout=timeout)


def _failure(done: subprocess.CompletedProcess[str]) -> str:
    """The child's last stderr line, without the command's error prefix."""
    lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
    last = lines[-1] if lines else f"renderer exited with status {done.returncode}"
    return last.removeprefix("consensus-mj: error: ")


def probe() -> None:
    """Raise RenderFailed unless offscreen GL and PyAV's H.264 encoder work (about a second)."""
    done = _child(["--probe"], timeout=120)
    if done.returncode != 0:
        raise RenderFailed(_failure(done))


def render_videos(run_dir: Path, *, size: tuple[int, int] = DEFAULT_SIZE, fps: float = DEFAULT_FPS,
                  labels: list[str] | None = None, axes: list[str] | None = None) -> list[str]:
    """Render every trajectory of ``run_dir`` to MP4 there; return the progress lines of the renderer.

    ``labels`` / ``axes``: the trajectories (``""`` = trajectory.npz) and their axes, when metrics.json is not written yet.
    """
    extra = [] if labels is None or axes is None else ["--labels=" + ",".join(labels), "--axes=" + ",".join(axes)]
    done = _child([str(run_dir), "--size", f"{size[0]}x{size[1]}", "--fps", repr(float(fps)), "--verbose", *extra], timeout=None)
    if done.returncode != 0:
        raise RenderFailed(_failure(done))
    return [line for line in done.stdout.splitlines() if line.strip()]


def viewer_video_note() -> str | None:
    """One line when the rerun viewer here cannot play an embedded video (it decodes H.264 with FFmpeg), else None."""
    if shutil.which("ffmpeg") is not None:
        return None
    return ("the native rerun viewer decodes the embedded video with FFmpeg, which is not on PATH here: install it "
            "(apt install ffmpeg, brew install ffmpeg) to see the MuJoCo camera in the viewer; the video file itself "
            "plays in any video player, and `rerun --web-viewer` plays it in the browser")
