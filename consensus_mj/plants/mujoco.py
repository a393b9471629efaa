"""The ``mujoco`` plant: a team of MJCF robots with velocity servos and wind.

(``plant.wind = "qfrc_applied"`` puts the same force on the slide joints
instead: for these robots, world-aligned slides with the centre of mass on the
yaw axis, the same physics, ``qfrc = J^T f``; MuJoCo's handling of
``xfrc_applied`` costs about a third of a bare step for large teams.)

This is the only module that imports mujoco. ``B`` teams of a batch are
``B n`` robots of one model (contacts off: the copies never interact),
agents block-major: robot ``b n + i`` is agent ``i`` of team ``b``.

Physics. Robot ``i`` on axis ``a`` is a mass on a slide joint with a
velocity servo: ``m q'' = kv (u - q') + f``. The wind force is
``f = kv d`` with ``d`` the exosystem's disturbance (4), so that an
infinitely stiff servo (``kv / m -> inf``) gives exactly the paper's plant
(3) ``q' = u + d``; a finite servo adds a lag
``q' - u = d - (m / kv) q''`` that the observer sees as part of the
disturbance (docs/theory.md, section 4). The force is applied through
``data.xfrc_applied`` (world frame, at the body's centre of mass) at every
physics substep, equal to ``kv`` times the exact mean of ``d`` over that
substep (closed form from the exosystem), so the wind impulse is exact.

A hold is computed before it is stepped: the commands, then every substep's
force (``(S, n, A)``, from the exosystem's state at the sample), then the
``S`` physics steps with nothing computed in between (``MujocoPlant._hold``:
one ``mj_step(nstep=S)`` call when the forcing is the same at every substep,
a loop of ``mj_step`` otherwise, or ``mujoco.rollout``; the same bits
whichever, see ``MujocoPlant.hold_path``).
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
from ..core.enums import PlantKind, Robot, WindTarget
from ..model.exosystem import Exosystem, expm_and_integral
from ..model.formation import nearest_pairs
from ..resources import models_dir
from ..spec.scenario import ScenarioError
from ..spec.robot import check_robot
from ..spec.schema import FORCE_LIMIT_SPEED, MUJOCO_AXES as SLIDE_AXES
from . import MAX_CONTACT_TEAMS, ROBOT_FILE_NAMES
from .base import Teams, extra_wind
from .drive import WHEEL_SPEED_LIMIT, YAW_RATE_LIMIT, wheel_speed_targets

__all__ = ["build_team_xml", "MujocoPlant", "DiffDrivePlant", "ROBOT_FILES", "ActuatorLimits", "BodyWatch",
           "MAX_CONTACT_TEAMS"]

ROBOT_FILES = {Robot(name): file for name, file in ROBOT_FILE_NAMES.items()}
DIFF_DRIVE = Robot.DIFF_DRIVE
# Below this commanded speed [m/s] the planar robots keep their heading.
HEADING_MIN_SPEED = 0.05

# Divergence of a wheeled robot, checked with the plant's warnings (every
# 50 ms of simulated time): chassis z axis tilted beyond TIP_OVER_DEG from
# vertical, chassis lifted more than LIFT_OFF_M above its resting height, or a
# yaw rate above SPIN_OUT_RAD_S (3x the drive's yaw-rate limit, see
# docs/diff_drive.md).
# The drive's wheel-speed and yaw-rate limits: plants/drive.py.
TIP_OVER_DEG = 30.0
LIFT_OFF_M = 0.05
SPIN_OUT_RAD_S = 30.0


def _num(value: float) -> str:
    """Shortest exact text of a float for MJCF."""
    return repr(float(value))


def _rgba(rgb: np.ndarray, alpha: float = 1.0) -> str:
    r, g, b = (np.asarray(rgb, dtype=float) / 255.0).tolist()
    return f"{r:.3f} {g:.3f} {b:.3f} {alpha:g}"


def compile_model(xml: str) -> "mujoco.MjModel":
    """Compile MJCF text (ValueError when MuJoCo refuses it).

    MuJoCo writes MUJOCO_LOG.TXT into the working directory when it refuses a
    model: compile in a scratch directory instead, so nothing is left behind.
    """
    with tempfile.TemporaryDirectory(prefix="consensus-mj-compile-") as scratch, contextlib.chdir(scratch):
        return mujoco.MjModel.from_xml_string(xml)


def load_robot_template(robot: str) -> ET.Element:
    """Parse and check a robot template (bundled name or MJCF path): :func:`consensus_mj.spec.robot.check_robot`.

    Raises
    ------
    ValueError
        The file cannot be parsed or is not what the plant needs, with what is wrong.
    """
    path = models_dir() / ROBOT_FILES[Robot(robot)] if robot in ROBOT_FILES else Path(robot)
    return check_robot(path, wheeled=robot == DIFF_DRIVE)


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
    handle_offset: float | None = None,
    wheel_kv: float | None = None,
    friction: float | None = None,
    team_size: int | None = None,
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
    team_size : int, optional
        Robots per team when ``positions`` holds several teams side by side
        (a packed batch): with contacts, each team's shells get a collision
        bit of their own (``contype = conaffinity = 4 << (team % 29)``), so
        robots touch their teammates and never another team's copies; at
        most :data:`MAX_CONTACT_TEAMS` teams.
    leader_position : ndarray, shape (2,), optional
        Where to put the leader marker (a contact-free mocap body at x0(0); the
        recordings show the moving leader).
    frame : (low, high) arrays of shape (2,), optional
        Region the camera should frame (default: the initial positions).
    handle_offset, wheel_kv, friction : float, optional
        ``robot="diff_drive"`` only (required there; ``plant.*`` of the scenario):
        the controlled point's distance ahead of the axle [m], the wheel
        servo gain [N m s/rad] and the tyre friction coefficient. For this
        robot ``positions`` are the handle points (heading +x), ``kv`` is
        not used and ``mass`` is the total mass (chassis scaled, wheels kept).

    Returns
    -------
    str
        Names: bodies ``agent_<i>`` (i from 1), joints ``agent_<i>_x``,
        ``agent_<i>_y`` (and ``agent_<i>_yaw``), actuators ``agent_<i>_vx``,
        ``agent_<i>_vy`` (and ``agent_<i>_yaw``), the body ``leader``.
        Differential drive: bodies ``agent_<i>`` (free joint
        ``agent_<i>_free``), ``agent_<i>_wheel_left``/``_right`` with hinges
        and actuators of the same names, the site ``agent_<i>_handle``.
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (n, 2), got {positions.shape}")
    n = positions.shape[0]
    arena = ET.parse(models_dir() / "arena.xml").getroot()
    template = load_robot_template(robot)
    arena.set("model", f"team_{n}_{robot}")
    _find(arena, "option").set("timestep", repr(float(timestep)))
    params = _drive_params(robot, handle_offset, wheel_kv, friction)
    _find(arena, "default").append(_robot_defaults(template, kv=kv, contacts=contacts, params=params))
    body_template = _find(template, "worldbody/body[@name='robot']")
    _scale_mass(body_template, mass, params)
    _add_robots(arena, template, body_template, positions, params)
    worldbody = _find(arena, "worldbody")
    if contacts and team_size is not None:
        _team_collision_bits(worldbody, positions.shape[0], team_size)
    _add_leader(worldbody, body_template, leader_position)
    _aim_camera(_find(worldbody, "camera[@name='overview']"),
                frame if frame is not None else (positions.min(axis=0), positions.max(axis=0)))
    ET.indent(arena, space="  ")
    return ET.tostring(arena, encoding="unicode") + "\n"


def _drive_params(robot: str, handle_offset: float | None, wheel_kv: float | None, friction: float | None) -> dict | None:
    """The wheeled robot's parameters (None for the slide robots)."""
    if robot != DIFF_DRIVE:
        return None
    if handle_offset is None or wheel_kv is None or friction is None:
        raise ValueError("a differential-drive team needs handle_offset, wheel_kv and friction")
    return {"handle_offset": float(handle_offset), "wheel_kv": float(wheel_kv), "friction": float(friction)}


def _add_leader(worldbody: ET.Element, body_template: ET.Element, leader_position: np.ndarray | None) -> None:
    """The leader marker: a contact-free mocap sphere at x0(0), sized beside the robot's shell."""
    leader = np.zeros(2) if leader_position is None else np.asarray(leader_position, dtype=float)
    leader_body = ET.SubElement(worldbody, "body", name="leader", mocap="true", pos=f"{_num(leader[0])} {_num(leader[1])} 0.25")
    shell = [float(v) for v in (_find(body_template, "geom[@name='robot_shell']").get("size") or "0.15").split()]
    marker = min(0.09, 0.6 * max(shell[:2]))  # m: 0.09 beside the puck (r 0.15 m), smaller beside a smaller robot
    ET.SubElement(leader_body, "geom", name="leader_marker", type="sphere", size=_num(marker), rgba=_rgba(LEADER_COLOR, 0.9),
                  contype="0", conaffinity="0", group="1")


def _find(element: ET.Element, query: str) -> ET.Element:
    """``element.find(query)``, which the template checks have made sure exists."""
    found = element.find(query)
    if found is None:
        raise ValueError(f"the model has no {query}")
    return found


def _robot_defaults(template: ET.Element, *, kv: float, contacts: bool, params: dict | None) -> ET.Element:
    """The robot's default class with the scenario's servo gain and force limit (or wheel gain and tyre friction)."""
    defaults = copy.deepcopy(_find(template, "default/default[@class='robot']"))
    velocity = _find(defaults, "velocity")
    if params is not None:  # wheel servo gain; the torque limit stays the template's (motor stall torque)
        velocity.set("kv", _num(params["wheel_kv"]))
        tyre = _find(defaults, "default[@class='wheel']/geom")
        mu = (tyre.get("friction") or "1 0.005 0.0001").split()
        tyre.set("friction", " ".join([_num(params["friction"])] + mu[1:]))
    else:
        velocity.set("kv", _num(kv))
        limit = float(kv) * FORCE_LIMIT_SPEED
        velocity.set("forcerange", f"{_num(-limit)} {_num(limit)}")
    geom = _find(defaults, "geom")
    geom.set("contype", "1" if contacts else "0")
    geom.set("conaffinity", "1" if contacts else "0")
    return defaults


def _scale_mass(body: ET.Element, mass: float, params: dict | None) -> None:
    """Set the robot's mass (the wheeled robot's total: its chassis scaled, wheels kept), inertia scaled alike."""
    inertial = _find(body, "inertial")
    if params is not None:
        wheels = sum(float(w.get("mass") or 0.0) for w in body.findall("body/inertial"))
        if not float(mass) > wheels:
            raise ValueError(f"mass {float(mass)} kg is not above the wheels' {wheels} kg")
        chassis = float(mass) - wheels
        scale = chassis / float(inertial.get("mass") or 1.0)
        inertial.set("mass", repr(chassis))
        handle = _find(body, "site[@name='robot_handle']")
        hpos = (handle.get("pos") or "0 0 0").split()
        handle.set("pos", " ".join([_num(params["handle_offset"])] + hpos[1:]))
    else:
        scale = float(mass) / float(inertial.get("mass") or 1.0)
        inertial.set("mass", repr(float(mass)))
    inertia = np.array((inertial.get("diaginertia") or "").split(), dtype=float) * scale
    inertial.set("diaginertia", " ".join(f"{v:.6g}" for v in inertia))


def _add_robots(arena: ET.Element, template: ET.Element, body_template: ET.Element, positions: np.ndarray,
                params: dict | None) -> None:
    """One renamed copy of the robot body and its actuators per agent (``robot_*`` -> ``agent_<i>_*``)."""
    worldbody = _find(arena, "worldbody")
    actuators = ET.SubElement(arena, "actuator")
    actuator_templates = list(_find(template, "actuator"))
    z0 = float((body_template.get("pos") or "0 0 0").split()[2])
    colors = agent_colors(positions.shape[0])
    for i, (x, y) in enumerate(positions):
        prefix = f"agent_{i + 1}"
        body = copy.deepcopy(body_template)
        for element in body.iter():
            for attribute in ("name", "joint"):
                value = element.get(attribute)
                if value is not None and value.startswith("robot"):
                    element.set(attribute, prefix + value[len("robot") :])
        if params is not None:  # positions are the handle points; heading +x
            body.set("pos", f"{_num(x - params['handle_offset'])} {_num(y)} {_num(z0)}")
        else:
            body.set("pos", f"{_num(x)} {_num(y)} {_num(z0)}")
            # ref = the body's initial coordinate: then qpos of a slide joint is the
            # robot's world coordinate (qpos0 = ref puts it at its body position).
            for axis, value in (("x", x), ("y", y)):
                _find(body, f".//joint[@name='{prefix}_{axis}']").set("ref", _num(value))
        _find(body, f"geom[@name='{prefix}_shell']").set("rgba", _rgba(colors[i]))
        worldbody.append(body)
        for act in actuator_templates:
            new = copy.deepcopy(act)
            new.set("name", prefix + (act.get("name") or "")[len("robot") :])
            new.set("joint", prefix + (act.get("joint") or "")[len("robot") :])
            actuators.append(new)


def _team_collision_bits(worldbody: ET.Element, robots: int, team_size: int) -> None:
    """Give each team's robot geoms that collide by default its own collision bit (see :func:`build_team_xml`)."""
    if robots // max(team_size, 1) > MAX_CONTACT_TEAMS:
        raise ValueError(f"at most {MAX_CONTACT_TEAMS} teams with contacts share one model, got {robots // team_size}")
    for i in range(robots):
        bit = str(4 << ((i // team_size) % MAX_CONTACT_TEAMS))
        body = _find(worldbody, f"body[@name='agent_{i + 1}']")
        for geom in body.iter("geom"):
            if geom.get("contype") is None and geom.get("class") is None:  # the class default: robot-robot contacts
                geom.set("contype", bit)
                geom.set("conaffinity", bit)


def _aim_camera(camera: ET.Element, frame: tuple[np.ndarray, np.ndarray]) -> None:
    """Point the overview camera at the region ``frame`` (low, high) from above at 0.6 rad."""
    low, high = (np.asarray(v, dtype=float) for v in frame)
    center = (low + high) / 2.0
    extent = max(float(np.max(high - low)), 2.0)
    tilt = 0.6  # rad from vertical
    distance = 1.3 * extent + 1.0
    camera.set("pos", f"{center[0]:.4g} {center[1] - distance * np.sin(tilt):.4g} {distance * np.cos(tilt):.4g}")
    camera.set("xyaxes", f"1 0 0 0 {np.cos(tilt):.6g} {np.sin(tilt):.6g}")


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


class _HoldStepper:
    """The physics substeps of one hold in one call of MuJoCo's ``rollout``: Python runs once per control step.

    Everything a hold needs is known when it starts: the commands (held) and
    the applied force of every substep (the exosystem is linear, so the
    wind's exact substep means follow from its state at the start of the
    hold: :func:`_substep_mean_rows`). They are written into one control
    array of ``S`` rows (``mjSTATE_CTRL`` and ``mjSTATE_XFRC_APPLIED``, or
    ``mjSTATE_QFRC_APPLIED``), and ``mujoco.rollout`` calls ``mj_step`` ``S``
    times in C on this plant's own ``MjData``, setting each row's inputs
    before its substep (``mj_setState``): the same calls, on the same data,
    in the same order as a Python loop of ``mj_step``, so the same bits
    (``tests/test_mujoco.py`` holds the two paths equal bit for bit).

    What rollout does besides: it starts a call from the full physics state
    and warm start it is given (read here from the data just before, so the
    same), clears the data's warning counters and stops stepping a hold at a
    warning (the counts are summed here: :meth:`warning_counts`), zeroes the
    applied-force field outside the control spec (never written by these
    plants) and puts mocap bodies back at their model positions (the leader
    marker, which the loop never moves).

    Parameters
    ----------
    model, data : the plant's
    substeps : int
        Physics steps per hold ``S``.
    applied : {"xfrc", "qfrc"}
        Which applied-force field the plant writes.
    index : ndarray of int, shape (n, k)
        Where each agent's ``k`` force components go in that field (flat).
    """

    def __init__(self, model, data, *, substeps: int, applied: str, index: np.ndarray) -> None:
        from mujoco import rollout

        S = mujoco.mjtState
        self.model, self.data, self.substeps = model, data, int(substeps)
        field = S.mjSTATE_XFRC_APPLIED if applied == "xfrc" else S.mjSTATE_QFRC_APPLIED
        self.spec = int(S.mjSTATE_CTRL | field)
        self._full = int(S.mjSTATE_FULLPHYSICS)
        nu, ncontrol = model.nu, mujoco.mj_stateSize(model, self.spec)
        self.control = np.zeros((1, self.substeps, ncontrol))
        self._ctrl = self.control[0, :, :nu]  # (S, nu): the held commands, repeated
        rows = self.control[0, :, nu:]  # (S, 6 nbody) or (S, nv)
        index = np.asarray(index)
        self.applied = _substep_view(rows, index)  # (S, n, k)
        self._state0 = np.empty((1, mujoco.mj_stateSize(model, self._full)))
        self._warm = np.empty((1, model.nv))
        self._rollout = rollout.Rollout(nthread=0)  # on the calling thread: a sweep's parallelism is its processes
        # Live views of the data (made once: each attribute access builds a new array object).
        self._data_ctrl, self._data_warm, self._data_warnings = data.ctrl, data.qacc_warmstart, data.warning.number
        self._models, self._datas = [model], [data]
        self._warnings = np.zeros(len(self._data_warnings), dtype=np.int64)

    def reset(self) -> None:
        self.control[...] = 0.0
        self._warnings[...] = 0

    def hold(self) -> None:
        """Step the ``S`` substeps with the forces written into :attr:`applied` and the data's current ``ctrl``."""
        self._ctrl[...] = self._data_ctrl
        mujoco.mj_getState(self.model, self.data, self._state0[0], self._full)
        self._warm[0] = self._data_warm
        self._rollout.rollout(self._models, self._datas, self._state0, self.control, control_spec=self.spec,
                              skip_checks=True, nstep=self.substeps, initial_warmstart=self._warm, state=None,
                              sensordata=None)
        if self._data_warnings.any():  # rollout cleared the counters when it started: keep their sum
            self._warnings += self._data_warnings

    def warning_counts(self) -> np.ndarray:
        """MuJoCo's warning counters summed over the holds since :meth:`reset` (they only grow)."""
        return self._warnings


def _substep_view(rows: np.ndarray, index: np.ndarray):
    """``rows[:, index]`` (S, n, k) as a writable strided view when ``index`` is regular, else a setter."""
    flat = _regular_view(rows[0], index)
    if flat.view is not None:
        item = rows.itemsize
        start = int(index[0, 0])
        n, k = index.shape
        row = int(index[1, 0] - index[0, 0]) if n > 1 else 1
        col = int(index[0, 1] - index[0, 0]) if k > 1 else 1
        return np.lib.stride_tricks.as_strided(rows[:, start:], shape=(rows.shape[0], n, k),
                                               strides=(rows.strides[0], row * item, col * item), writeable=True)
    return _IndexedRows(rows, index)


class _IndexedRows:
    """``rows[:, index] = values`` for an irregular ``index`` (a user robot whose bodies are not evenly spaced)."""

    def __init__(self, rows: np.ndarray, index: np.ndarray) -> None:
        self.rows, self.index = rows, index

    def __setitem__(self, key, values) -> None:
        self.rows[:, self.index] = values


def _substep_mean_rows(exosystem, dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows giving the exact mean of d over each substep of a hold, and expm(W h).

    ``d_mean_j = C Gamma_dt expm(W j dt) xi_k / dt = xi_k @ rows[j]``, rows of shape (S, m).
    """
    phi_dt, gamma_dt = expm_and_integral(exosystem.W, dt)
    rows, power = [], np.eye(exosystem.order)
    for _ in range(substeps):
        rows.append(power.T @ gamma_dt.T @ exosystem.C / dt)
        power = phi_dt @ power
    return np.array(rows), power


class ActuatorLimits:
    """The force limits of a set of MuJoCo actuators, read from the compiled model, checked against the real state.

    MuJoCo's force of an actuator with a fixed gain and an affine bias is
    ``gain ctrl + b0 + b1 length + b2 velocity``, clamped to its
    ``forcerange`` when force-limited; for a joint transmission
    ``length = gear qpos`` and ``velocity = gear qvel``. :meth:`at_limit`
    evaluates exactly that for the current state and the coming controls: the
    force MuJoCo applies in the first physics step of the next hold.

    Parameters
    ----------
    model, data : MjModel, MjData
    actuators : ndarray of int, shape (N, k)
        Actuator ids (robot-major: row ``i`` is robot ``i``).
    """

    def __init__(self, model, data, actuators: np.ndarray) -> None:
        actuators = np.asarray(actuators)
        joints = model.actuator_trnid[actuators, 0]
        gear = model.actuator_gear[actuators, 0]
        self.gain = model.actuator_gainprm[actuators, 0]
        self.b0, self.b1, self.b2 = (model.actuator_biasprm[actuators, j] for j in range(3))
        self.b1, self.b2 = self.b1 * gear, self.b2 * gear  # per unit of qpos and qvel
        limited = model.actuator_forcelimited[actuators].astype(bool)
        self.low = np.where(limited, model.actuator_forcerange[actuators, 0], -np.inf)
        self.high = np.where(limited, model.actuator_forcerange[actuators, 1], np.inf)
        self._qpos = _regular_view(data.qpos, model.jnt_qposadr[joints])
        self._qvel = _regular_view(data.qvel, model.jnt_dofadr[joints])
        self._force = np.empty(self.gain.shape)
        # The bundled servos: f = kv (ctrl - qvel), |f| <= kv v_max: one subtraction, one comparison.
        self.pure_velocity = bool(np.all(self.b0 == 0) and np.all(self.b1 == 0) and np.allclose(self.b2, -self.gain)
                                  and np.all(self.gain > 0) and np.allclose(self.high, -self.low))
        self.speed = self.high / np.where(self.gain > 0, self.gain, 1.0)  # the velocity error at the limit
        self._slowest = float(self.speed.min())
        self._velocity = self._qvel.view  # a strided view of qvel when the layout allows (the bundled robots)

    def at_limit(self, ctrl: np.ndarray) -> np.ndarray | None:
        """Robots with an actuator at its force limit for the controls ``ctrl`` (N, k): (N,) bool, or None when none is."""
        force = self._force
        if self.pure_velocity:  # the hot path: one subtraction, two reductions (a few microseconds for 1000 robots)
            np.subtract(ctrl, self._velocity if self._velocity is not None else self._qvel.get(), out=force)
            if force.max() < self._slowest and force.min() > -self._slowest:
                return None
            np.abs(force, out=force)
            return np.any(force >= self.speed, axis=1)
        np.multiply(self.gain, ctrl, out=force)
        force += self.b0 + self.b1 * self._qpos.get() + self.b2 * self._qvel.get()
        hit = (force >= self.high) | (force <= self.low)
        return np.any(hit, axis=1) if hit.any() else None


class BodyWatch:
    """Smallest centre distance and robot-robot contacts of ``B`` teams of ``n`` robots, physics step by step."""

    def __init__(self, model, body_ids: np.ndarray, teams: int, size: int, *, every_step: bool = True) -> None:
        self.every_step = every_step
        root = model.body_rootid
        agent = np.full(model.nbody, -1, dtype=np.int64)
        agent[np.asarray(body_ids)] = np.arange(len(body_ids))
        self.geom_agent = agent[root[model.geom_bodyid]]  # robot (team-major) of each geom, -1: not a robot's
        self.teams, self.size = teams, size
        self._clear()

    def _clear(self) -> None:
        B = self.teams
        self.distance = np.full(B, np.inf)
        self.i, self.j = np.full(B, -1, dtype=np.int64), np.full(B, -1, dtype=np.int64)
        self.contact = np.zeros(B, dtype=bool)
        self.pair = np.full((B, 2), -1, dtype=np.int64)

    def observe(self, positions: np.ndarray, data) -> None:
        distance, i, j = nearest_pairs(positions)
        closer = distance < self.distance
        if closer.any():
            self.distance = np.where(closer, distance, self.distance)
            self.i, self.j = np.where(closer, i, self.i), np.where(closer, j, self.j)
        if data.ncon:
            robots = self.geom_agent[np.asarray(data.contact.geom[: data.ncon])]  # (ncon, 2)
            touching = (robots >= 0).all(axis=1) & (robots[:, 0] != robots[:, 1])
            for a, b in robots[touching]:
                team = int(a) // self.size
                if not self.contact[team]:
                    self.contact[team] = True
                    self.pair[team] = sorted((int(a) % self.size, int(b) % self.size))

    def report(self) -> tuple:
        out = (self.distance, self.i, self.j, self.contact, self.pair)
        self._clear()
        return out


class MujocoPlant:
    """MuJoCo teams behind :class:`~consensus_mj.plants.base.Plant`.

    ``plant.robot = "diff_drive"`` makes this a :class:`DiffDrivePlant`.

    Parameters
    ----------
    teams : Teams
        What to simulate: the ``[plant]`` table (robot, kv, mass, timestep,
        contacts, wind), the axes, the initial positions and wind states of
        ``B`` teams.

    Raises
    ------
    ScenarioError
        The robot model is unusable (one line naming ``plant.robot``).
    """

    kind = PlantKind.MUJOCO
    _actuator_limits: "ActuatorLimits | None" = None  # built on the first actuator_saturation call

    def __new__(cls, teams: Teams) -> "MujocoPlant":
        if cls is MujocoPlant and teams.config.robot == DIFF_DRIVE:
            cls = DiffDrivePlant
        return super().__new__(cls)

    def __init__(self, teams: Teams) -> None:
        config = teams.config
        self.teams = teams
        self.batch = teams.shape
        B, n, A = self.batch
        N = B * n
        self.n_agents, self.n_axes = N, A
        self.axis_columns = [SLIDE_AXES.index(a) for a in teams.axes]
        origin = np.zeros((N, 2))
        origin[:, self.axis_columns] = np.asarray(teams.positions).reshape(N, A)
        path = np.zeros((len(teams.leader_path), 2))
        path[:, self.axis_columns] = teams.leader_path
        frame = (np.minimum(origin.min(axis=0), path.min(axis=0)), np.maximum(origin.max(axis=0), path.max(axis=0)))
        try:
            self.model_xml = build_team_xml(robot=config.robot, positions=origin, kv=config.kv, mass=config.mass,
                                            timestep=config.timestep, contacts=config.contacts, leader_position=path[0],
                                            frame=frame, team_size=n)
            self.model = compile_model(self.model_xml)
        except ValueError as error:  # a bad template, or MuJoCo refusing the model
            raise ScenarioError(f"{teams.source}: plant.robot: {' '.join(str(error).split())}", where=teams.source,
                                key="plant.robot") from None
        self.data = mujoco.MjData(self.model)
        self.kv = config.kv
        self.substeps = teams.substeps
        self.h = teams.control_period
        self.dt = config.timestep
        self.exosystem = Exosystem(teams.W, teams.C)
        self._index(teams.axes, config.wind)
        # Constant, contiguous factors of the hot path: forces = gain_T @ xi^T.
        rows, hold = _substep_mean_rows(self.exosystem, self.dt, self.substeps)
        self._wind_gain_T = np.ascontiguousarray(self.kv * rows)  # (S, m)
        self._hold_T = np.ascontiguousarray(hold.T)  # expm(W h)^T
        self.extra = extra_wind(teams)
        self._constant_rows = bool(np.all(self._wind_gain_T == self._wind_gain_T[:1]))  # W = 0: d constant
        self.physics_steps = 0
        self.reset()

    def _index(self, axes: tuple[str, ...], wind: WindTarget) -> None:
        """Joint, actuator and body indices, and views into MjData for the hot path."""
        m, N, A = self.model, self.n_agents, self.n_axes
        name = lambda kind, label: mujoco.mj_name2id(m, kind, label)  # noqa: E731
        J, A_, B_ = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_BODY
        agents = range(1, N + 1)
        self.body_ids = np.array([name(B_, f"agent_{i}") for i in agents])
        self.qpos_index = np.array([[m.jnt_qposadr[name(J, f"agent_{i}_{a}")] for a in axes] for i in agents])
        self.qvel_index = np.array([[m.jnt_dofadr[name(J, f"agent_{i}_{a}")] for a in axes] for i in agents])
        self.ctrl_index = np.array([[name(A_, f"agent_{i}_v{a}") for a in axes] for i in agents])
        # Planar: a yaw hinge with its position servo (agent_<i>_yaw joint and actuator).
        self.planar = name(J, "agent_1_yaw") >= 0 and name(A_, "agent_1_yaw") >= 0
        if self.planar:
            self.yaw_qpos = np.array([m.jnt_qposadr[name(J, f"agent_{i}_yaw")] for i in agents])
            self.yaw_ctrl = np.array([name(A_, f"agent_{i}_yaw") for i in agents])
            self.xy_ctrl = np.array([[name(A_, f"agent_{i}_v{a}") for a in SLIDE_AXES] for i in agents])
        # Views into MjData where the layout allows (it does for the bundled robots); fancy indexing otherwise.
        self._qpos = _regular_view(self.data.qpos, self.qpos_index)
        self._ctrl = _regular_view(self.data.ctrl, self.ctrl_index)
        if wind == WindTarget.XFRC:
            body_rows = np.repeat(self.body_ids[:, None] * 6, A, axis=1) + np.array(self.axis_columns)[None, :]
            self._wind_out = _regular_view(self.data.xfrc_applied.reshape(-1), body_rows)
            self._stepper = _HoldStepper(m, self.data, substeps=self.substeps, applied="xfrc", index=body_rows)
        else:  # the same force on the slide joints: qfrc = J^T f, J = the joint axes
            self._wind_out = _regular_view(self.data.qfrc_applied, self.qvel_index)
            self._stepper = _HoldStepper(m, self.data, substeps=self.substeps, applied="qfrc", index=self.qvel_index)

    @property
    def batch_shape(self) -> tuple[int, int, int]:
        return self.batch

    def reset(self) -> None:
        """At rest at the initial positions, with the initial exosystem states."""
        mujoco.mj_resetData(self.model, self.data)
        self._qpos.set(np.asarray(self.teams.positions).reshape(self.n_agents, self.n_axes))  # qpos is the world coordinate (ref)
        mujoco.mj_forward(self.model, self.data)
        # Exosystem states as one (n A, m) matrix: 2-D products are one BLAS
        # call, stacked (n, A, m) ones cost ~10x more at n = 1000. Outputs go
        # to preallocated buffers with views made once (the hot path).
        n, A, S = self.n_agents, self.n_axes, self.substeps
        self._xi = np.array(self.teams.xi0, dtype=float).reshape(-1, self.exosystem.order)
        self._xi_next = np.empty_like(self._xi)
        self._steady = self._steady_forcing()  # decided once: a zero exosystem state stays exactly zero
        self._forces = np.empty((S, n * A))
        self._d = np.empty(n * A)
        self._d_view = self._d.reshape(n, A)
        self.physics_steps = 0
        self._stepper.reset()
        self._warnings = np.array(self._warning_counts(), dtype=np.int64)
        if self._watch is not None:
            self._watch.report()  # forget what an earlier run of this plant saw

    def positions(self) -> np.ndarray:
        """Robot positions, shape (B, n, A): a view of ``qpos``, valid until the next step."""
        return self._qpos.get().reshape(self.batch)

    def headings(self) -> np.ndarray | None:
        """Yaw of each planar robot [rad], shape (B, n); None for point masses."""
        return self.data.qpos[self.yaw_qpos].reshape(self.batch[:2]) if self.planar else None

    @property
    def xi(self) -> np.ndarray:
        """Exosystem states, shape (B, n, A, m) (a view)."""
        return self._xi.reshape(*self.batch, -1)

    def disturbance(self) -> np.ndarray:
        """Wind disturbance ``d = C xi`` (+ the extra winds) now, shape (B, n, A); for recording only (a view, valid until the next call)."""
        np.matmul(self._xi, self.exosystem.C, out=self._d)
        if self.extra is not None:
            self._d += self.extra.value(self.positions(), self._time()).reshape(-1)
        return self._d_view.reshape(self.batch)

    def _time(self) -> float:
        """Time of the current sample, ``k h``."""
        return (self.physics_steps // self.substeps) * self.h

    def _add_extra(self, forces: np.ndarray, gain: float) -> None:
        """Add ``gain`` times the extra winds' substep means of the coming hold (at the sampled positions) to ``forces`` (S, N A)."""
        if self.extra is not None:  # along each robot's commanded path over the hold
            means = self.extra.means(np.array(self.positions()), self._time(), self.dt, self.substeps,
                                     velocity=self._command())
            forces += gain * means.reshape(self.substeps, -1)

    def _command(self) -> np.ndarray:
        """The velocity command of the coming hold (B, n, A)."""
        return self._ctrl.get().reshape(self.batch)

    def wind_forces(self) -> np.ndarray:
        """Forces of the coming hold's substeps, shape (S, n, A) [N] (a view, valid until the next step)."""
        np.matmul(self._wind_gain_T, self._xi.T, out=self._forces)
        self._add_extra(self._forces, self.kv)
        return self._forces.reshape(self.substeps, self.n_agents, self.n_axes)

    # How a hold's S physics steps are taken; every path gives the same bits (tests/test_mujoco.py):
    # "auto" makes one mj_step(nstep=S) call when the forcing is the same over every substep (no wind, or a
    # constant one) and otherwise loops over mj_step in Python, which measured cheaper here than rollout's
    # per-call and per-substep copies (benchmarks/README.md); "loop" always loops; "rollout" always hands
    # the hold to mujoco.rollout (_HoldStepper: Python runs once per hold).
    hold_path: str = "auto"

    def advance(self, u: np.ndarray) -> None:
        """Hold the velocity commands ``u`` (B, n, A) for one control period.

        The hold's substep forces are computed once, before it starts
        (:meth:`wind_forces`, shape (S, n, A)), and the ``S`` physics steps
        run without Python in between (:class:`_HoldStepper`).
        """
        self._ctrl.set(u.reshape(self.n_agents, self.n_axes))
        if self.planar:
            self._steer()
        self._hold(self.wind_forces())
        self._advance_exosystem()

    def _hold(self, forces: np.ndarray) -> None:
        """The hold's ``S`` physics steps with ``forces`` (S, n, k) on the wind's field, the commands as set.

        ``forces`` are every substep's, computed before the hold starts (the
        exosystem is linear; a wind evaluated at the sampled positions is
        known then too): whichever path steps them, no force is computed
        between two physics steps.
        """
        model, data, step, out = self.model, self.data, mujoco.mj_step, self._wind_out
        if self._watch is not None and self._watch.every_step:  # clearance and contacts at every physics step
            for force in forces:
                out.set(force)
                step(model, data)
                self._watch.observe(self.positions(), data)
            return
        if self._watch is not None:  # at the end of the hold: after whichever path steps it
            self._hold_steps(forces)
            self._watch.observe(self.positions(), data)
            return
        self._hold_steps(forces)

    def _hold_steps(self, forces: np.ndarray) -> None:
        """The hold's physics steps by the fastest path (see :attr:`hold_path`)."""
        model, data, step, out = self.model, self.data, mujoco.mj_step, self._wind_out
        if self.hold_path == "rollout":
            self._stepper.applied[...] = forces
            self._stepper.hold()
            return
        if self.hold_path == "auto" and self._steady:  # every substep's force is this one: MuJoCo loops
            out.set(forces[0])
            step(model, data, self.substeps)
            return
        view = out.view
        if view is None:  # an irregular layout (a user robot): fancy indexing
            for force in forces:
                out.set(force)
                step(model, data)
            return
        for force in forces:
            view[...] = force
            step(model, data)

    _watch: "BodyWatch | None" = None

    def watch_bodies(self, *, every_step: bool = True) -> None:
        """From now on, record the smallest centre distance and the robot-robot contacts (MuJoCo's contact list).

        ``every_step``: at every physics step (the holds are then stepped one
        physics step at a time, the same bits as every other path); else at
        the end of each hold. Read with :meth:`body_report`.
        """
        B, n, _ = self.batch
        self._watch = BodyWatch(self.model, self.body_ids, B, n, every_step=every_step)

    def body_report(self) -> tuple | None:
        """Since the last call: per team the smallest centre distance (B,), its pair (B,), (B,), whether robots
        touched (B,) and the first touching pair (B, 2); None when not watching."""
        return None if self._watch is None else self._watch.report()

    def _steady_forcing(self) -> bool:
        """Every substep of every hold has the same force: no wind (its state is 0 and stays 0) or a constant one.

        Extra winds (``[[disturbance.extra]]``) vary within a hold: never steady.
        """
        return self.extra is None and (self._constant_rows or not self._xi.any())

    def _advance_exosystem(self) -> None:
        """The wind's state to the next sample: ``xi_{k+1} = expm(W h) xi_k``."""
        np.matmul(self._xi, self._hold_T, out=self._xi_next)
        self._xi, self._xi_next = self._xi_next, self._xi
        self.physics_steps += self.substeps

    def _warning_counts(self) -> np.ndarray:
        """MuJoCo's warning counters since the last reset (summed over the rollout calls, which clear them)."""
        return self._stepper.warning_counts() if self.hold_path == "rollout" else self.data.warning.number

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
        counts = self._warning_counts()  # one vectorized read of every counter
        if not counts.any():  # counters start at 0 after reset and only grow
            return None
        new = np.flatnonzero(counts > self._warnings)
        if new.size == 0:
            return None
        self._warnings = np.array(counts, dtype=np.int64)
        names = [mujoco.mjtWarning(int(i)).name for i in new]
        return f"MuJoCo warning {', '.join(names)} at t = {self.data.time:.4f} s"


    def actuator_limits(self) -> tuple[str, ...]:
        """The names of the limits :meth:`actuator_saturation` reports, in its order."""
        limits = self._limits()
        kv, high = float(limits.gain.flat[0]), float(limits.high.flat[0])
        return (f"servo force limit {high:g} N (kv x {high / kv:g} m/s)",)

    def _limits(self) -> ActuatorLimits:
        if self._actuator_limits is None:
            self._actuator_limits = ActuatorLimits(self.model, self.data, self.ctrl_index)
        return self._actuator_limits

    def actuator_saturation(self, u: np.ndarray) -> tuple[np.ndarray | None, ...] | None:
        """Which robots reach a limit of their translation servos in the coming hold of commands ``u`` (B, n, A).

        Computed from the real actuator state: the force MuJoCo applies in the
        hold's first physics step (:class:`ActuatorLimits`), where the
        velocity error, hence the servo force, is largest (within a hold it
        only decays toward the wind's ``-d``, far inside the limit). Call
        before :meth:`advance`; it changes nothing.

        Returns
        -------
        tuple of (B, n) bool arrays or None, or None
            One per :meth:`actuator_limits` (None: no robot at that limit); None: no robot at any.
        """
        hit = self._limits().at_limit(u.reshape(self.n_agents, self.n_axes))
        return None if hit is None else (hit.reshape(self.batch[:2]),)


class DiffDrivePlant(MujocoPlant):
    """A team of differential-drive robots (``models/diff_drive_robot.xml``) on a floor with friction.

    The per-axis commands ``u`` (n, 2) are velocities of each robot's handle
    point, a distance ``l = plant.handle_offset`` ahead of the axle; they
    become wheel-speed targets through the handle-point transformation
    (docs/diff_drive.md)::

        [v, omega] = diag(1, 1/l) R(theta)^T u,
        w_R = (v + omega b / 2) / r,  w_L = (v - omega b / 2) / r,

    so that without slip and with ideal wheel servos the handle point obeys
    ``p' = u`` exactly. :meth:`positions` are the handle points,
    :meth:`headings` the chassis yaw. The wind is a world-frame force
    ``c d`` at the handle point, ``c = 2 wheel_kv / r^2`` the drive's
    longitudinal damping (xfrc_applied at the centre of mass plus the torque
    of the offset), which moves the handle point at ``d`` in steady state.

    Raises
    ------
    ScenarioError
        Bad ``plant.handle_offset``, ``wheel_kv``, ``friction`` or
        ``mass``, axes other than x and y, or the control period not a
        multiple of the timestep.
    """

    _rotation: tuple[np.ndarray, np.ndarray, np.ndarray]  # cached by _rotation_columns

    def __init__(self, teams: Teams) -> None:
        config = teams.config
        self.teams = teams
        self.batch = teams.shape
        B, n, A = self.batch
        N = B * n
        params = {"handle_offset": config.handle_offset, "wheel_kv": config.wheel_kv, "friction": config.friction}
        self.params = params
        self.n_agents, self.n_axes = N, A
        self.axis_columns = [0, 1]
        origin = np.asarray(teams.positions, dtype=float).reshape(N, A)
        path = np.asarray(teams.leader_path, dtype=float)
        frame = (np.minimum(origin.min(axis=0), path.min(axis=0)), np.maximum(origin.max(axis=0), path.max(axis=0)))
        try:
            self.model_xml = build_team_xml(
                robot=DIFF_DRIVE, positions=origin, kv=config.kv, mass=config.mass, timestep=config.timestep,
                contacts=config.contacts, leader_position=path[0], frame=frame, team_size=n, **params,
            )
            self.model = compile_model(self.model_xml)
        except ValueError as error:
            key = "plant.mass" if "mass" in str(error) else "plant.robot"
            raise ScenarioError(f"{teams.source}: {key}: {' '.join(str(error).split())}", where=teams.source, key=key) from None
        self.data = mujoco.MjData(self.model)
        self.kv = params["wheel_kv"]
        self.substeps, self.h, self.dt = teams.substeps, teams.control_period, config.timestep
        self.exosystem = Exosystem(teams.W, teams.C)
        self.wind_target = WindTarget.XFRC  # a force off the centre of mass needs its torque: qfrc is not offered
        self.planar = False
        self._index_wheels()
        self.physics_steps = 0
        self.reset()

    def _index_wheels(self) -> None:
        """Free joints, wheel actuators and the drive's geometry from the compiled model."""
        m = self.model
        name = lambda kind, label: mujoco.mj_name2id(m, kind, label)  # noqa: E731
        J, A_, B_, G_, S_ = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_BODY,
                             mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_SITE)
        agents = range(1, self.n_agents + 1)
        self.body_ids = np.array([name(B_, f"agent_{i}") for i in agents])
        free_q = np.array([m.jnt_qposadr[name(J, f"agent_{i}_free")] for i in agents])
        free_v = np.array([m.jnt_dofadr[name(J, f"agent_{i}_free")] for i in agents])
        self.qpos_index = free_q[:, None] + np.arange(7)[None, :]  # x y z qw qx qy qz
        self.qvel_index = free_v[:, None] + np.arange(6)[None, :]  # v (world), omega (body frame)
        self.ctrl_index = np.array([[name(A_, f"agent_{i}_wheel_left"), name(A_, f"agent_{i}_wheel_right")] for i in agents])
        self._qfree = _regular_view(self.data.qpos, self.qpos_index)
        self._vfree = _regular_view(self.data.qvel, self.qvel_index)
        self._ctrl = _regular_view(self.data.ctrl, self.ctrl_index)
        wrench_index = self.body_ids[:, None] * 6 + np.arange(6)[None, :]
        self._wrench = _regular_view(self.data.xfrc_applied.reshape(-1), wrench_index)
        self._wind_out = self._wrench  # what MujocoPlant._hold writes
        self._stepper = _HoldStepper(m, self.data, substeps=self.substeps, applied="xfrc", index=wrench_index)

        # Geometry from the compiled model (agent 1; every agent is a copy).
        tyre = name(G_, "agent_1_tyre_left")
        self.wheel_radius = float(m.geom_size[tyre, 0])
        left, right = name(B_, "agent_1_wheel_left"), name(B_, "agent_1_wheel_right")
        self.track = float(m.body_pos[left, 1] - m.body_pos[right, 1])
        site = name(S_, "agent_1_handle")
        self.handle_body = np.array(m.site_pos[site], dtype=float)  # (l, 0, h) in the chassis frame
        self.handle_offset = float(self.handle_body[0])
        # Lever of the wind from the centre of mass to the handle point (chassis frame).
        self.wind_lever = self.handle_body - m.body_ipos[self.body_ids[0]]
        self.rest_height = float(m.body_pos[self.body_ids[0], 2])
        # Wind: the force c d_mean over each substep, c = 2 kv_wheel / r^2 (the
        # drive's damping against a force along the chassis).
        self.wind_damping = 2.0 * self.kv / self.wheel_radius**2
        rows, hold = _substep_mean_rows(self.exosystem, self.dt, self.substeps)
        self._wind_gain_T = np.ascontiguousarray(self.wind_damping * rows)
        self._hold_T = np.ascontiguousarray(hold.T)
        self._constant_rows = bool(np.all(self._wind_gain_T == self._wind_gain_T[:1]))
        self._positions = np.empty((self.n_agents, 2))
        self.extra = extra_wind(self.teams)

    def reset(self) -> None:
        """At rest, heading +x, handle points at the initial positions; the initial exosystem states."""
        mujoco.mj_resetData(self.model, self.data)
        positions = np.asarray(self.teams.positions, dtype=float).reshape(self.n_agents, 2)
        q = np.zeros((self.n_agents, 7))
        q[:, 0] = positions[:, 0] - self.handle_body[0]
        q[:, 1] = positions[:, 1] - self.handle_body[1]
        q[:, 2] = self.rest_height
        q[:, 3] = 1.0
        self._qfree.set(q)
        mujoco.mj_forward(self.model, self.data)
        n, S = self.n_agents, self.substeps
        self._xi = np.array(self.teams.xi0, dtype=float).reshape(-1, self.exosystem.order)
        self._xi_next = np.empty_like(self._xi)
        self._steady = self._steady_forcing()  # decided once: a zero exosystem state stays exactly zero
        self._forces = np.empty((S, n * 2))
        self._wrenches = np.zeros((S, n, 6))
        self._d = np.empty(n * 2)
        self._d_view = self._d.reshape(n, 2)
        self.physics_steps = 0
        self._stepper.reset()
        self._warnings = np.array(self._warning_counts(), dtype=np.int64)
        if self._watch is not None:
            self._watch.report()  # forget what an earlier run of this plant saw
        self._ex, self._ez = np.empty((n, 3)), np.empty((n, 3))
        self._rotation_at = -1  # physics step of the cached rotation columns
        self._handle_command = np.zeros(self.batch)

    def _rotation_columns(self, *, fresh: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(qpos rows, R[:, 0], R[:, 2]) of each chassis, from its quaternion.

        The measurement (:meth:`positions`) and the divergence checks compute
        them from the state as it is; ``fresh=False`` (the wheel targets and
        the wind's lever in :meth:`advance`, which follows the measurement of
        the same state) reuses them when no physics step was taken since.
        """
        if not fresh and self._rotation_at == self.physics_steps:
            return self._rotation
        q = self._qfree.get()
        w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
        ex, ez = self._ex, self._ez
        ex[:, 0] = 1 - 2 * (y * y + z * z)
        ex[:, 1] = 2 * (x * y + w * z)
        ex[:, 2] = 2 * (x * z - w * y)
        ez[:, 0] = 2 * (x * z + w * y)
        ez[:, 1] = 2 * (y * z - w * x)
        ez[:, 2] = 1 - 2 * (x * x + y * y)
        self._rotation, self._rotation_at = (q, ex, ez), self.physics_steps
        return self._rotation

    def positions(self) -> np.ndarray:
        """Handle points (n, 2): ``p + R (l, 0, h)``, the site ``agent_<i>_handle`` computed from qpos.

        (``site_xpos`` after ``mj_step`` belongs to the state before the last
        integration step; this is the same point for the current state.)
        """
        q, ex, ez = self._rotation_columns()
        l, _, h = self.handle_body
        np.add(q[:, :2], l * ex[:, :2] + h * ez[:, :2], out=self._positions)
        return self._positions.reshape(self.batch)

    def headings(self) -> np.ndarray:
        """Chassis yaw [rad], shape (n,): the direction of its x axis (the measurement's rotation)."""
        _, ex, _ = self._rotation_columns(fresh=False)
        return np.arctan2(ex[:, 1], ex[:, 0]).reshape(self.batch[:2])

    def wheel_targets(self, u: np.ndarray) -> np.ndarray:
        """Wheel-speed targets (n, 2) = (left, right) [rad/s] for handle velocities ``u`` (n, 2)."""
        _, ex, _ = self._rotation_columns(fresh=False)
        norm = np.hypot(ex[:, 0], ex[:, 1])
        return wheel_speed_targets(u, ex[:, 0] / norm, ex[:, 1] / norm, handle_offset=self.handle_offset,
                                   track=self.track, wheel_radius=self.wheel_radius)  # heading in the floor plane

    def advance(self, u: np.ndarray) -> None:
        """Hold the handle-velocity commands ``u`` (n, 2) for one control period."""
        self._handle_command = np.asarray(u, dtype=float).reshape(self.batch)  # the extra wind follows it
        self._ctrl.set(self.wheel_targets(np.asarray(u).reshape(self.n_agents, 2)))
        # Wind wrench at the centre of mass of a force f at the handle point:
        # torque = lever x f, lever = R (handle - com) (held for the period).
        _, ex, ez = self._rotation_columns(fresh=False)
        lever = self.wind_lever[0] * ex + self.wind_lever[2] * ez
        forces = self.wind_forces()  # (S, n, 2), world frame, f_z = 0
        wrench = self._wrenches
        wrench[..., :2] = forces
        wrench[..., 3] = -lever[:, 2] * forces[..., 1]
        wrench[..., 4] = lever[:, 2] * forces[..., 0]
        wrench[..., 5] = lever[:, 0] * forces[..., 1] - lever[:, 1] * forces[..., 0]
        self._hold(wrench)
        self._advance_exosystem()

    def _command(self) -> np.ndarray:
        """The handle-velocity command of the coming hold (B, n, 2)."""
        return self._handle_command

    def wind_forces(self) -> np.ndarray:
        """Forces of the coming hold's substeps, shape (S, n, 2) [N], applied at the handle points."""
        np.matmul(self._wind_gain_T, self._xi.T, out=self._forces)
        self._add_extra(self._forces, self.wind_damping)
        return self._forces.reshape(self.substeps, self.n_agents, 2)

    def actuator_limits(self) -> tuple[str, ...]:
        high = float(self._limits().high.flat[0])
        return (f"wheel torque limit {high:g} N m", f"wheel speed limit {WHEEL_SPEED_LIMIT:g} rad/s",
                f"yaw-rate limit {YAW_RATE_LIMIT:g} rad/s")

    def actuator_saturation(self, u: np.ndarray) -> tuple[np.ndarray | None, ...] | None:
        """Robots reaching the wheel torque (the servo's force range, in the hold's first physics step), the
        wheel-speed or the yaw-rate limit of the drive for handle commands ``u`` (B, n, 2); see
        :meth:`MujocoPlant.actuator_saturation`."""
        u = np.asarray(u).reshape(self.n_agents, 2)
        w = self.wheel_targets(u)
        torque = self._limits().at_limit(w)
        speed = np.abs(w).max(axis=1) >= WHEEL_SPEED_LIMIT * (1 - 1e-12)
        _, ex, _ = self._rotation_columns(fresh=False)
        norm = np.hypot(ex[:, 0], ex[:, 1])
        yaw = np.abs(ex[:, 0] * u[:, 1] - ex[:, 1] * u[:, 0]) / norm / self.handle_offset >= YAW_RATE_LIMIT
        shape = self.batch[:2]
        masks = tuple(None if m is None or not m.any() else m.reshape(shape) for m in (torque, speed, yaw))
        return None if all(m is None for m in masks) else masks

    def warning(self) -> str | None:
        """A MuJoCo warning, or a robot that tipped over, left the floor or spun out; else None."""
        warning = super().warning()
        if warning:
            return warning
        q, _, ez = self._rotation_columns()
        t = self.data.time
        tilt = np.degrees(np.arccos(np.clip(ez[:, 2], -1.0, 1.0)))
        if np.any(tilt > TIP_OVER_DEG):
            i = int(np.argmax(tilt))
            return f"agent {i + 1} tipped over: chassis tilted {tilt[i]:.0f} deg from vertical (limit {TIP_OVER_DEG:g}) at t = {t:.3f} s"
        lift = q[:, 2] - self.rest_height
        if np.any(lift > LIFT_OFF_M):
            i = int(np.argmax(lift))
            return f"agent {i + 1} left the floor: chassis {lift[i]:.3f} m above its resting height (limit {LIFT_OFF_M:g} m) at t = {t:.3f} s"
        yaw_rate = np.abs(self._vfree.get()[:, 5])
        if np.any(yaw_rate > SPIN_OUT_RAD_S):
            i = int(np.argmax(yaw_rate))
            return f"agent {i + 1} spun out: yaw rate {yaw_rate[i]:.1f} rad/s (limit {SPIN_OUT_RAD_S:g}) at t = {t:.3f} s"
        return None
