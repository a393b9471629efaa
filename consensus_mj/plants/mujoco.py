"""The ``mujoco`` plant: a team of MJCF robots with velocity servos and wind.

(``plant.wind = "qfrc_applied"`` puts the same force on the slide joints
instead; see :class:`consensus_mj.scenario.PlantConfig`.)

This is the only module that imports mujoco.

Physics. Robot ``i`` on axis ``a`` is a mass on a slide joint with a
velocity servo: ``m q'' = kv (u - q') + f``. The wind force is
``f = kv d`` with ``d`` the exosystem's disturbance (4), so that an
infinitely stiff servo (``kv / m -> inf``) gives exactly the paper's plant
(3) ``q' = u + d``; a finite servo adds a lag
``q' - u = d - (m / kv) q''`` that the observer sees as part of the
disturbance (NOTES.md, robots). The force is applied through
``data.xfrc_applied`` (world frame, at the body's centre of mass) at every
physics substep, equal to ``kv`` times the exact mean of ``d`` over that
substep (closed form from the exosystem), so the wind impulse is exact.
"""

from __future__ import annotations

import contextlib
import copy
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from ..colors import LEADER_COLOR, agent_colors
from ..model.exosystem import expm_and_integral
from ..resources import models_dir
from ..spec.scenario import ScenarioError
from ..spec.setup import MUJOCO_AXES as SLIDE_AXES, Setup, physics_substeps

__all__ = ["build_team_xml", "MujocoPlant", "ROBOT_FILES"]

ROBOT_FILES = {"point_mass": "point_mass_robot.xml", "planar": "planar_robot.xml"}
# Force limit of the translation servo, as a speed: kv * 25 m/s (above any
# command of the bundled scenarios; a saturating servo breaks the theory).
FORCE_LIMIT_SPEED = 25.0
# Below this commanded speed [m/s] the planar robots keep their heading.
HEADING_MIN_SPEED = 0.05


def _num(value: float) -> str:
    """Shortest exact text of a float for MJCF."""
    return repr(float(value))


def _rgba(rgb: np.ndarray, alpha: float = 1.0) -> str:
    r, g, b = (np.asarray(rgb, dtype=float) / 255.0).tolist()
    return f"{r:.3f} {g:.3f} {b:.3f} {alpha:g}"


def load_robot_template(robot: str) -> ET.Element:
    """Parse and check a robot template (bundled name or MJCF path).

    A template has a default class ``robot`` holding ``<velocity>`` and
    ``<geom>`` defaults, a body ``robot`` with an ``<inertial>``, slide
    joints ``robot_x`` and ``robot_y``, and actuators ``robot_vx``,
    ``robot_vy`` (see ``models/point_mass_robot.xml``).

    Raises
    ------
    ValueError
        The file cannot be parsed or misses one of these, with what is missing.
    """
    path = models_dir() / ROBOT_FILES[robot] if robot in ROBOT_FILES else robot
    try:
        template = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as error:
        raise ValueError(f"cannot read robot model {path} ({error})") from None
    required = {
        "default class 'robot' with <velocity> and <geom>": "default/default[@class='robot']/velocity",
        "<geom> default in class 'robot'": "default/default[@class='robot']/geom",
        "body 'robot'": "worldbody/body[@name='robot']",
        "<inertial> with mass and diaginertia in body 'robot'": "worldbody/body[@name='robot']/inertial[@mass][@diaginertia]",
        "slide joint 'robot_x'": ".//joint[@name='robot_x']",
        "slide joint 'robot_y'": ".//joint[@name='robot_y']",
        "actuator 'robot_vx'": "actuator/*[@name='robot_vx']",
        "actuator 'robot_vy'": "actuator/*[@name='robot_vy']",
    }
    for what, query in required.items():
        if template.find(query) is None:
            raise ValueError(f"robot model {Path(path).name} has no {what}")
    body = template.find("worldbody/body[@name='robot']")
    if body.find("geom[@name='robot_shell']") is None:
        raise ValueError(f"robot model {Path(path).name} has no geom 'robot_shell' in body 'robot' (its visible shape)")
    inertial = body.find("inertial")
    _positive_numbers(path, "inertial mass", inertial.get("mass"), 1)
    _positive_numbers(path, "inertial diaginertia", inertial.get("diaginertia"), 3)
    _numbers(path, "body 'robot' pos", body.get("pos", "0 0 0"), 3)
    return template


def _numbers(path, what: str, text: str | None, count: int) -> list[float]:
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError:
        values = []
    if len(values) != count or not all(np.isfinite(values)):
        raise ValueError(f"robot model {Path(path).name}: {what}: expected {count} finite number(s), got {text!r}")
    return values


def _positive_numbers(path, what: str, text: str | None, count: int) -> list[float]:
    values = _numbers(path, what, text, count)
    if not all(v > 0 for v in values):
        raise ValueError(f"robot model {Path(path).name}: {what}: expected number(s) > 0, got {text!r}")
    return values


def build_team_xml(
    *,
    robot: str,
    positions: np.ndarray,
    kv: float,
    mass: float,
    timestep: float,
    contacts: bool,
    leader_position: np.ndarray | None = None,
    frame: tuple[np.ndarray, np.ndarray] | None = None,
) -> str:
    """MJCF text of a team: the arena plus one copy of the robot per agent.

    Parameters
    ----------
    robot : str
        ``"point_mass"``, ``"planar"`` or a path to a robot template
        (see :func:`load_robot_template`).
    positions : ndarray, shape (n, 2)
        Initial (x, y) of each robot [m]; bodies are placed there.
    kv : float
        Servo gain [N s/m]. mass : float, robot mass [kg].
    timestep : float
        Physics timestep [s].
    contacts : bool
        Robot-robot contacts.
    leader_position : ndarray, shape (2,), optional
        Where to put the leader marker (a contact-free mocap body at x0(0); the
        recordings show the moving leader).
    frame : (low, high) arrays of shape (2,), optional
        Region the camera should frame (default: the initial positions).

    Returns
    -------
    str
        Names: bodies ``agent_<i>`` (i from 1), joints ``agent_<i>_x``,
        ``agent_<i>_y`` (and ``agent_<i>_yaw``), actuators ``agent_<i>_vx``,
        ``agent_<i>_vy`` (and ``agent_<i>_yaw``), the body ``leader``.
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (n, 2), got {positions.shape}")
    n = positions.shape[0]
    arena = ET.parse(models_dir() / "arena.xml").getroot()
    template = load_robot_template(robot)
    arena.set("model", f"team_{n}_{robot}")
    arena.find("option").set("timestep", repr(float(timestep)))

    # Robot defaults, with the scenario's kv and force limit.
    robot_defaults = copy.deepcopy(template.find("default/default[@class='robot']"))
    velocity = robot_defaults.find("velocity")
    velocity.set("kv", _num(kv))
    limit = float(kv) * FORCE_LIMIT_SPEED
    velocity.set("forcerange", f"{_num(-limit)} {_num(limit)}")
    geom = robot_defaults.find("geom")
    geom.set("contype", "1" if contacts else "0")
    geom.set("conaffinity", "1" if contacts else "0")
    arena.find("default").append(robot_defaults)

    body_template = template.find("worldbody/body[@name='robot']")
    inertial = body_template.find("inertial")
    scale = float(mass) / float(inertial.get("mass"))
    inertial.set("mass", repr(float(mass)))
    inertia = np.array(inertial.get("diaginertia").split(), dtype=float) * scale
    inertial.set("diaginertia", " ".join(f"{v:.6g}" for v in inertia))
    z0 = float(body_template.get("pos").split()[2])
    actuator_templates = list(template.find("actuator"))

    worldbody = arena.find("worldbody")
    actuators = ET.SubElement(arena, "actuator")
    colors = agent_colors(n)
    for i in range(n):
        prefix = f"agent_{i + 1}"
        body = copy.deepcopy(body_template)
        for element in body.iter():
            for attribute in ("name", "joint"):
                value = element.get(attribute)
                if value is not None and value.startswith("robot"):
                    element.set(attribute, prefix + value[len("robot") :])
        body.set("pos", f"{_num(positions[i, 0])} {_num(positions[i, 1])} {_num(z0)}")
        # ref = the body's initial coordinate: then qpos of a slide joint is the
        # robot's world coordinate (qpos0 = ref puts it at its body position).
        for axis, value in (("x", positions[i, 0]), ("y", positions[i, 1])):
            body.find(f".//joint[@name='{prefix}_{axis}']").set("ref", _num(value))
        body.find("geom[@name='" + prefix + "_shell']").set("rgba", _rgba(colors[i]))
        worldbody.append(body)
        for act in actuator_templates:
            new = copy.deepcopy(act)
            new.set("name", prefix + act.get("name")[len("robot") :])
            new.set("joint", prefix + act.get("joint")[len("robot") :])
            actuators.append(new)

    leader = np.zeros(2) if leader_position is None else np.asarray(leader_position, dtype=float)
    leader_body = ET.SubElement(worldbody, "body", name="leader", mocap="true", pos=f"{_num(leader[0])} {_num(leader[1])} 0.25")
    ET.SubElement(leader_body, "geom", name="leader_marker", type="sphere", size="0.09", rgba=_rgba(LEADER_COLOR, 0.9), contype="0", conaffinity="0", group="1")

    low, high = frame if frame is not None else (positions.min(axis=0), positions.max(axis=0))
    center = (np.asarray(low) + np.asarray(high)) / 2.0
    extent = max(float(np.max(np.asarray(high) - np.asarray(low))), 2.0)
    tilt = 0.6  # rad from vertical
    distance = 1.3 * extent + 1.0
    camera = worldbody.find("camera[@name='overview']")
    camera.set("pos", f"{center[0]:.4g} {center[1] - distance * np.sin(tilt):.4g} {distance * np.cos(tilt):.4g}")
    camera.set("xyaxes", f"1 0 0 0 {np.cos(tilt):.6g} {np.sin(tilt):.6g}")

    ET.indent(arena, space="  ")
    return ET.tostring(arena, encoding="unicode") + "\n"


class _regular_view:
    """Read and write ``array.flat[index]`` for an (n, A) index array, through a
    strided view when the indices are regular (one basic-slicing view costs
    ~0.4 us against ~3 us for fancy indexing on MjData arrays)."""

    def __init__(self, array: np.ndarray, index: np.ndarray) -> None:
        self.array = array.reshape(-1)
        self.index = np.asarray(index)
        self.view = None
        n, k = self.index.shape
        start = int(self.index[0, 0])
        row = int(self.index[1, 0] - self.index[0, 0]) if n > 1 else 1
        col = int(self.index[0, 1] - self.index[0, 0]) if k > 1 else 1
        regular = start + row * np.arange(n)[:, None] + col * np.arange(k)[None, :]
        if row > 0 and col > 0 and np.array_equal(regular, self.index):
            itemsize = self.array.itemsize
            self.view = np.lib.stride_tricks.as_strided(
                self.array[start:], shape=(n, k), strides=(row * itemsize, col * itemsize), writeable=True
            )

    def get(self) -> np.ndarray:
        return self.view if self.view is not None else self.array[self.index]

    def set(self, values: np.ndarray) -> None:
        if self.view is not None:
            self.view[...] = values
        else:
            self.array[self.index] = values


class MujocoPlant:
    """MuJoCo team behind :class:`~consensus_mj.plants.base.Plant`.

    Parameters
    ----------
    setup : Setup
        Realized scenario; ``plant.*`` keys choose robot, kv, mass, timestep
        and contacts.

    Raises
    ------
    ScenarioError
        The control period is not an integer multiple of the timestep, an
        axis is not x or y (:func:`~consensus_mj.spec.setup.physics_substeps`),
        or the robot model is unusable.
    """

    kind = "mujoco"

    def __init__(self, setup: Setup) -> None:
        s = setup.scenario
        config = s.plant
        substeps = physics_substeps(s)
        self.n_agents, self.n_axes = s.n_agents, s.n_axes
        self.axis_columns = [SLIDE_AXES.index(a) for a in s.axes]
        origin = np.zeros((s.n_agents, 2))
        origin[:, self.axis_columns] = setup.initial_positions
        t_ref = np.linspace(0.0, s.duration, 200)
        path = np.zeros((200, 2))
        path[:, self.axis_columns] = setup.reference.position(t_ref)
        frame = (np.minimum(origin.min(axis=0), path.min(axis=0)), np.maximum(origin.max(axis=0), path.max(axis=0)))
        leader = path[0]
        try:
            self.model_xml = build_team_xml(
                robot=config.robot,
                positions=origin,
                kv=config.kv,
                mass=config.mass,
                timestep=config.timestep,
                contacts=config.contacts,
                leader_position=leader,
                frame=frame,
            )
            # MuJoCo writes MUJOCO_LOG.TXT into the working directory when it
            # refuses a model: compile in a scratch directory instead.
            with tempfile.TemporaryDirectory(prefix="consensus-mj-compile-") as scratch, contextlib.chdir(scratch):
                self.model = mujoco.MjModel.from_xml_string(self.model_xml)
        except ValueError as error:  # a bad template, or MuJoCo refusing the model
            raise ScenarioError(f"{s.source}: plant.robot: {' '.join(str(error).split())}") from None
        self.data = mujoco.MjData(self.model)
        self.kv = config.kv
        self.substeps = substeps
        self.h = s.control_period
        self.dt = config.timestep
        self.exosystem = s.exosystem

        m = self.model
        name = lambda kind, label: mujoco.mj_name2id(m, kind, label)  # noqa: E731
        J, A_, B_ = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_BODY
        agents = range(1, s.n_agents + 1)
        self.body_ids = np.array([name(B_, f"agent_{i}") for i in agents])
        self.qpos_index = np.array([[m.jnt_qposadr[name(J, f"agent_{i}_{a}")] for a in s.axes] for i in agents])
        self.qvel_index = np.array([[m.jnt_dofadr[name(J, f"agent_{i}_{a}")] for a in s.axes] for i in agents])
        self.ctrl_index = np.array([[name(A_, f"agent_{i}_v{a}") for a in s.axes] for i in agents])
        # Planar: a yaw hinge with its position servo (agent_<i>_yaw joint and actuator).
        self.planar = name(J, "agent_1_yaw") >= 0 and name(A_, "agent_1_yaw") >= 0
        if self.planar:
            self.yaw_qpos = np.array([m.jnt_qposadr[name(J, f"agent_{i}_yaw")] for i in agents])
            self.yaw_ctrl = np.array([name(A_, f"agent_{i}_yaw") for i in agents])
            self.xy_ctrl = np.array([[name(A_, f"agent_{i}_v{a}") for a in SLIDE_AXES] for i in agents])
        # Views into MjData for the hot path where the layout allows (it does
        # for the bundled robots); fancy indexing otherwise.
        self._qpos = _regular_view(self.data.qpos, self.qpos_index)
        self._ctrl = _regular_view(self.data.ctrl, self.ctrl_index)
        if config.wind == "xfrc_applied":
            body_rows = np.repeat(self.body_ids[:, None] * 6, s.n_axes, axis=1) + np.array(self.axis_columns)[None, :]
            self._wind_out = _regular_view(self.data.xfrc_applied.reshape(-1), body_rows)
        else:  # the same force on the slide joints: qfrc = J^T f, J = the joint axes
            self._wind_out = _regular_view(self.data.qfrc_applied, self.qvel_index)
        self.wind_target = config.wind

        # Wind: kv times the exact mean of d over each substep j of a hold,
        # d_mean_j = C Gamma_dt expm(W j dt) xi_k / dt  ->  xi_k @ wind_rows[j].
        phi_dt, gamma_dt = expm_and_integral(self.exosystem.W, self.dt)
        rows, power = [], np.eye(self.exosystem.order)
        for _ in range(substeps):
            rows.append(power.T @ gamma_dt.T @ self.exosystem.C / self.dt)
            power = phi_dt @ power
        # Constant, contiguous factors of the hot path: forces = gain_T @ xi^T.
        self._wind_gain_T = np.ascontiguousarray(self.kv * np.array(rows))  # (S, m)
        self._hold_T = np.ascontiguousarray(power.T)  # expm(W h)^T
        self.physics_steps = 0
        self._warnings = np.array(self.data.warning.number, dtype=np.int64)

    def reset(self, positions: np.ndarray, xi0: np.ndarray) -> None:
        """Rest at ``positions`` (n, A), exosystem states ``xi0`` (n, A, m)."""
        mujoco.mj_resetData(self.model, self.data)
        self._qpos.set(positions)  # qpos of the slide joints is the world coordinate (ref)
        mujoco.mj_forward(self.model, self.data)
        # Exosystem states as one (n A, m) matrix: 2-D products are one BLAS
        # call, stacked (n, A, m) ones cost ~10x more at n = 1000. Outputs go
        # to preallocated buffers with views made once (the hot path).
        n, A, S = self.n_agents, self.n_axes, self.substeps
        self._xi = np.array(xi0, dtype=float).reshape(-1, self.exosystem.order)
        self._xi_next = np.empty_like(self._xi)
        self._forces = np.empty((S, n * A))
        self._force_views = [self._forces[j].reshape(n, A) for j in range(S)]
        self._d = np.empty(n * A)
        self._d_view = self._d.reshape(n, A)
        self.physics_steps = 0
        self._warnings = np.array(self.data.warning.number, dtype=np.int64)

    def positions(self) -> np.ndarray:
        """Robot positions, shape (n, A): a view of ``qpos``, valid until the next step."""
        return self._qpos.get()

    def headings(self) -> np.ndarray | None:
        """Yaw of each planar robot [rad], shape (n,); None for point masses."""
        return self.data.qpos[self.yaw_qpos] if self.planar else None

    @property
    def xi(self) -> np.ndarray:
        """Exosystem states, shape (n, A, m) (a view)."""
        return self._xi.reshape(self.n_agents, self.n_axes, -1)

    def disturbance(self) -> np.ndarray:
        """Wind disturbance ``d = C xi`` now, shape (n, A); for recording only (a view, valid until the next call)."""
        np.matmul(self._xi, self.exosystem.C, out=self._d)
        return self._d_view

    def wind_forces(self) -> np.ndarray:
        """Forces of the coming hold's substeps, shape (S, n, A) [N] (a view, valid until the next step)."""
        np.matmul(self._wind_gain_T, self._xi.T, out=self._forces)
        return self._forces.reshape(self.substeps, self.n_agents, self.n_axes)

    def advance(self, u: np.ndarray) -> None:
        """Hold the velocity commands ``u`` (n, A) for one control period."""
        model, data, step = self.model, self.data, mujoco.mj_step
        self._ctrl.set(u)
        if self.planar:
            self._steer()
        self.wind_forces()  # fills the views in self._force_views
        view = self._wind_out.view
        if view is not None:
            for force in self._force_views:
                view[...] = force
                step(model, data)
        else:
            for force in self._force_views:
                self._wind_out.set(force)
                step(model, data)
        np.matmul(self._xi, self._hold_T, out=self._xi_next)
        self._xi, self._xi_next = self._xi_next, self._xi
        self.physics_steps += self.substeps

    def _steer(self) -> None:
        """Point each planar robot's yaw target along its commanded velocity."""
        d = self.data
        command = d.ctrl[self.xy_ctrl]
        speed = np.hypot(command[:, 0], command[:, 1])
        yaw = d.qpos[self.yaw_qpos]
        desired = np.arctan2(command[:, 1], command[:, 0])
        target = yaw + np.angle(np.exp(1j * (desired - yaw)))  # nearest equivalent angle
        moving = speed > HEADING_MIN_SPEED
        d.ctrl[self.yaw_ctrl[moving]] = target[moving]

    def warning(self) -> str | None:
        """A MuJoCo warning raised since the last call, or None.

        A warning such as mjWARN_BADQACC makes MuJoCo reset the state, so
        samples taken since the previous call are not trustworthy.
        """
        counts = self.data.warning.number  # one vectorized read of every counter
        if not counts.any():  # counters start at 0 after reset and only grow
            return None
        new = np.flatnonzero(counts > self._warnings)
        if new.size == 0:
            return None
        self._warnings = np.array(counts, dtype=np.int64)
        if new.size == 0:
            return None
        names = [mujoco.mjtWarning(int(i)).name for i in new]
        return f"MuJoCo warning {', '.join(names)} at t = {self.data.time:.4f} s"
