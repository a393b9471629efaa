"""Offscreen MuJoCo video of a run: replay ``trajectory*.npz`` through ``model.xml``.

Run as a child process (``python -m consensus_mj.io.render RUN_DIR``), never
imported by a process that may already have imported mujoco: MuJoCo picks
its OpenGL back-end (``MUJOCO_GL``: egl, osmesa) when it is first imported,
so this module sets ``MUJOCO_GL=egl`` (unless given) before importing it.
:func:`consensus_mj.io.video.render_videos` starts the child.

Each frame sets ``qpos`` of every robot's slide joints (their ``ref`` is the
initial position, so qpos is the world coordinate) and yaw hinge from the
stored samples nearest to the frame time, moves the ``leader`` mocap body to
x0, runs ``mj_forward`` and renders through a free camera that tracks the
team and the leader (centre and size of their bounding box, smoothed over
about a second). Frame ``k`` shows sim time ``k / fps``; frames are encoded
H.264 (yuv420p, no B-frames, a key frame every 2 s) with PyAV into
``video.mp4`` (``video_<label>.mp4`` for ``trajectory_<label>.npz``).

Exit status: 0 done; 2 no GL back-end, no PyAV, or an unusable run directory
(one line on stderr).
"""

from __future__ import annotations

import os
import sys

if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:  # pragma: no cover - a programming error
    raise ImportError("consensus_mj.io.render must be imported before mujoco (it sets MUJOCO_GL)")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import time  # noqa: E402
from fractions import Fraction  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from .video import video_name  # noqa: E402

EXIT_BAD_INPUT = 2
# Tracking camera: looks down at ELEVATION degrees from the south; its
# distance frames the team's box (plus MARGIN m); smoothed with time constant SMOOTH_S.
ELEVATION, AZIMUTH, MARGIN, SMOOTH_S = -50.0, 90.0, 0.4, 1.0
MIN_EXTENT = 1.5  # m: the smallest box framed (a converged team is a few robot widths)


class RenderError(Exception):
    """No GL back-end, no PyAV, or nothing to render: one line."""


def _gl_error(error: BaseException) -> RenderError:
    backend = os.environ.get("MUJOCO_GL", "egl")
    hint = ("install the EGL library (Debian: libegl1, with Mesa's libegl-mesa0) or try MUJOCO_GL=osmesa (Debian: libosmesa6)"
            if backend == "egl" else "install the OSMesa library (Debian: libosmesa6) or try MUJOCO_GL=egl (Debian: libegl1)")
    text = " ".join(str(error).split()) or type(error).__name__
    return RenderError(f"no OpenGL back-end for offscreen rendering (MUJOCO_GL={backend}: {text}); {hint}")


def probe() -> None:
    """Raise RenderError unless an offscreen GL context and PyAV's H.264 encoder are there."""
    try:
        import av

        av.codec.Codec("libx264", "w")
    except ImportError:
        raise RenderError("rendering needs PyAV: python -m pip install 'consensus_mj[render]'") from None
    except Exception as error:  # noqa: BLE001 - av raises its own types
        raise RenderError(f"PyAV has no H.264 encoder (libx264): {error}") from None
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1' type='sphere'/></worldbody></mujoco>")
        with mujoco.Renderer(model, 16, 16) as renderer:
            renderer.render()
    except Exception as error:  # noqa: BLE001 - GL back-ends fail in many ways
        raise _gl_error(error) from None


def _labels(run_dir: Path) -> list[tuple[str, Path, dict]]:
    """[(label, trajectory path, run metrics)]: ("", trajectory.npz) or one per compare run (checked)."""
    from .outputs import OutputError
    from .runread import load_run_dir

    try:
        return [(run.label, run.trajectory, run.metrics) for run in load_run_dir(run_dir)]
    except OutputError as error:
        raise RenderError(str(error)) from None


class _Camera:
    """A free camera on the team's bounding box (agents and leader), smoothed."""

    def __init__(self, mujoco, model, aspect: float) -> None:
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.elevation, self.cam.azimuth = ELEVATION, AZIMUTH
        fovy = np.radians(float(model.vis.global_.fovy))
        # Distance at which a box of size 1 fits the narrower field of view.
        self.per_metre = 0.5 / np.tan(fovy / 2) / min(1.0, aspect) * 1.15
        self.center = None
        self.distance = None

    def update(self, points: np.ndarray, dt: float) -> None:
        low, high = points.min(axis=0), points.max(axis=0)
        center = (low + high) / 2
        distance = max(float(np.max(high - low)) + 2 * MARGIN, MIN_EXTENT) * self.per_metre
        # The centre follows at once (the leader moves at up to 3 m/s); the zoom is smoothed.
        self.center = center
        if self.distance is None:
            self.distance = distance
        else:
            self.distance += (1.0 - np.exp(-dt / SMOOTH_S)) * (distance - self.distance)
        self.cam.lookat[:] = [self.center[0], self.center[1], 0.05]
        self.cam.distance = self.distance


def _encoder(path: Path, width: int, height: int, fps: float):
    import av

    container = av.open(str(path), mode="w", format="mp4")
    rate = Fraction(fps).limit_denominator(1001)
    stream = container.add_stream("libx264", rate=rate)
    stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
    stream.codec_context.time_base = 1 / rate
    stream.codec_context.gop_size = max(1, int(round(2 * fps)))
    # No B-frames: frame order = display order (what the Rerun viewer decodes best).
    stream.options = {"crf": "23", "preset": "veryfast", "bf": "0", "tune": "animation"}
    return container, stream


def render_trajectory(model_xml: Path, trajectory: Path, axes: list[str], out: Path, *, size: tuple[int, int], fps: float) -> int:
    """Render one trajectory to ``out`` (atomically); return the number of frames."""
    import av
    import mujoco

    width, height = (max(2, v - v % 2) for v in size)  # yuv420p needs even sizes
    try:
        model = mujoco.MjModel.from_xml_path(str(model_xml))
    except ValueError as error:
        raise RenderError(f"{model_xml}: {' '.join(str(error).split())}") from None
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    try:
        with np.load(trajectory) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as error:
        raise RenderError(f"{trajectory}: cannot read trajectory ({error})") from None
    t, x, x_ref = arrays["t"], arrays["x"], arrays["x_ref"]
    heading = arrays.get("heading")
    n = x.shape[1]
    joint = lambda label: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, label)  # noqa: E731
    ids = np.array([[joint(f"agent_{i + 1}_{a}") for a in axes] for i in range(n)])
    if (ids < 0).any():
        raise RenderError(f"{model_xml}: has no joints agent_<i>_<axis> for {n} agents on axes {', '.join(axes)} (not this run's model)")
    qpos = model.jnt_qposadr[ids]  # (n, A)
    yaw = None
    if heading is not None and joint("agent_1_yaw") >= 0:
        yaw = model.jnt_qposadr[[joint(f"agent_{i + 1}_yaw") for i in range(n)]]
    leader_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "leader")
    mocap = int(model.body_mocapid[leader_body]) if leader_body >= 0 else -1
    columns = ["xy".index(a) for a in axes]
    mujoco.mj_forward(model, data)
    rest = data.xpos[[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"agent_{i + 1}") for i in range(n)], :2].copy()

    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    frames = np.arange(0, int(np.floor(t[-1] * fps + 1e-9)) + 1) if len(t) else np.arange(0)
    samples = np.clip(np.round(frames / fps / dt).astype(int), 0, len(t) - 1)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as error:  # noqa: BLE001
        raise _gl_error(error) from None
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # the CPU rasterizer: shadows cost ~half the frame
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    camera = _Camera(mujoco, model, width / height)
    container, stream = _encoder(tmp, width, height, fps)
    try:
        for k, row in enumerate(samples):
            data.qpos[qpos] = x[row]
            if yaw is not None:
                data.qpos[yaw] = heading[row]
            points = rest.copy()
            points[:, columns] = x[row]
            if mocap >= 0:
                data.mocap_pos[mocap, columns] = x_ref[row]
                points = np.vstack([points, data.mocap_pos[mocap, :2]])
            mujoco.mj_forward(model, data)
            camera.update(points, 1.0 / fps)
            renderer.update_scene(data, camera=camera.cam)
            frame = av.VideoFrame.from_ndarray(renderer.render(), format="rgb24")
            frame.pts = k
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    except BaseException:
        container.close()
        tmp.unlink(missing_ok=True)
        raise
    finally:
        renderer.close()
    container.close()
    os.replace(tmp, out)
    return len(samples)


def render_run_dir(run_dir: Path, *, size: tuple[int, int] = (960, 540), fps: float = 25.0, quiet: bool = True,
                   labels: list[str] | None = None, axes: list[str] | None = None) -> list[Path]:
    """Render every trajectory of a run directory; return the MP4 files written.

    ``labels`` and ``axes`` (a run writing its directory: metrics.json comes
    last) name the trajectories and their axes; default from metrics.json.
    """
    run_dir = Path(run_dir)
    model_xml = run_dir / "model.xml"
    if not model_xml.is_file():
        raise RenderError(f"{model_xml}: no MuJoCo model (render needs a run on the mujoco plant)")
    written = []
    if labels is not None and axes is not None:
        items = [(label, run_dir / (f"trajectory_{label}.npz" if label else "trajectory.npz"), {"axes": axes}) for label in labels]
    else:
        items = _labels(run_dir)
    for label, trajectory, metrics in items:
        out = run_dir / video_name(label)
        start = time.perf_counter()
        frames = render_trajectory(model_xml, trajectory, list(metrics["axes"]), out, size=size, fps=fps)
        wall = time.perf_counter() - start
        if not quiet:
            print(f"rendered {out.name}: {frames} frames {size[0]}x{size[1]} at {fps:g} fps in {wall:.1f} s "
                  f"({1e3 * wall / max(frames, 1):.0f} ms per frame)", flush=True)
        written.append(out)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m consensus_mj.io.render")
    parser.add_argument("run_dir", type=Path, nargs="?")
    parser.add_argument("--size", default="960x540")
    parser.add_argument("--fps", type=float, default=25.0)
    parser.add_argument("--probe", action="store_true", help="only check that GL and PyAV work")
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--labels", help="comma-separated trajectory labels ('' = trajectory.npz); default from metrics.json")
    parser.add_argument("--axes", help="comma-separated axes, with --labels")
    args = parser.parse_args(argv)
    try:
        probe()
        if args.probe:
            return 0
        width, height = (int(v) for v in args.size.lower().split("x"))
        labels = None if args.labels is None else args.labels.split(",")
        axes = None if args.axes is None else args.axes.split(",")
        render_run_dir(args.run_dir, size=(width, height), fps=args.fps, quiet=not args.verbose, labels=labels, axes=axes)
    except RenderError as error:
        print(f"consensus-mj: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
