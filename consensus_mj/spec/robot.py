"""What a robot MJCF must be for the plant that moves it, checked without MuJoCo (ElementTree only).

A slide robot (``models/point_mass_robot.xml``, ``planar_robot.xml`` and a
user's file named by ``plant.robot``) has a default class ``robot`` with
``<velocity>`` and ``<geom>`` defaults, a body ``robot`` with an
``<inertial>`` and a shell geom ``robot_shell``, slide joints ``robot_x``
along x and ``robot_y`` along y, and velocity servos ``robot_vx`` on
``robot_x`` and ``robot_vy`` on ``robot_y`` (an optional hinge and
actuator ``robot_yaw``). The plant writes the commands to those actuators
and reads positions from those joints: an actuator that drives another
joint, a motor instead of a velocity servo or a joint along another axis
would run a different loop from the one certified, so each is refused.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["check_robot", "footprint_radius", "footprint_of", "MAX_NESTING"]

# Deepest element nesting a robot file may have (the bundled ones use 5); deeper ones are refused, not recursed into.
MAX_NESTING = 64

# What a template must contain (element described -> ElementTree query).
_SLIDE_TEMPLATE = {
    "default class 'robot' with <velocity> and <geom>": "default/default[@class='robot']/velocity",
    "<geom> default in class 'robot'": "default/default[@class='robot']/geom",
    "body 'robot'": "worldbody/body[@name='robot']",
    "<inertial> with mass and diaginertia in body 'robot'": "worldbody/body[@name='robot']/inertial[@mass][@diaginertia]",
    "geom 'robot_shell' in body 'robot' (its visible shape)": "worldbody/body[@name='robot']/geom[@name='robot_shell']",
    "slide joint 'robot_x'": "worldbody/body[@name='robot']//joint[@name='robot_x']",
    "slide joint 'robot_y'": "worldbody/body[@name='robot']//joint[@name='robot_y']",
    "actuator 'robot_vx'": "actuator/*[@name='robot_vx']",
    "actuator 'robot_vy'": "actuator/*[@name='robot_vy']",
}
# The differential-drive template (models/diff_drive_robot.xml): a chassis on
# a free joint, wheel bodies with hinges and velocity servos, the handle site,
# and default classes 'wheel' (tyre geom) and 'caster'.
_WHEELED_TEMPLATE = {
    "default class 'robot' with <velocity> and <geom>": "default/default[@class='robot']/velocity",
    "<geom> default in class 'robot'": "default/default[@class='robot']/geom",
    "<geom> default in class 'wheel'": "default/default[@class='robot']/default[@class='wheel']/geom",
    "body 'robot'": "worldbody/body[@name='robot']",
    "<inertial> with mass and diaginertia in body 'robot'": "worldbody/body[@name='robot']/inertial[@mass][@diaginertia]",
    "free joint 'robot_free' in body 'robot'": "worldbody/body[@name='robot']/freejoint[@name='robot_free']",
    "site 'robot_handle' in body 'robot'": "worldbody/body[@name='robot']/site[@name='robot_handle']",
    "geom 'robot_shell' in body 'robot'": "worldbody/body[@name='robot']/geom[@name='robot_shell']",
    "wheel body 'robot_wheel_left' with an <inertial>": "worldbody/body[@name='robot']/body[@name='robot_wheel_left']/inertial",
    "wheel body 'robot_wheel_right' with an <inertial>": "worldbody/body[@name='robot']/body[@name='robot_wheel_right']/inertial",
    "hinge 'robot_wheel_left'": ".//joint[@name='robot_wheel_left']",
    "hinge 'robot_wheel_right'": ".//joint[@name='robot_wheel_right']",
    "actuator 'robot_wheel_left'": "actuator/velocity[@name='robot_wheel_left']",
    "actuator 'robot_wheel_right'": "actuator/velocity[@name='robot_wheel_right']",
}
# Slide axes the plant moves the robot along, and the servo on each.
_AXES = {"robot_x": ("robot_vx", (1.0, 0.0, 0.0)), "robot_y": ("robot_vy", (0.0, 1.0, 0.0))}


def _depth(root: ET.Element) -> int:
    """Deepest nesting of the element tree (iteratively: no recursion into a hostile file)."""
    deepest, stack = 0, [(root, 1)]
    while stack:
        element, depth = stack.pop()
        deepest = max(deepest, depth)
        if deepest > MAX_NESTING:
            return deepest
        stack.extend((child, depth + 1) for child in element)
    return deepest


def _numbers(name: str, what: str, text: str | None, count: int, *, positive: bool = False) -> list[float]:
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError:
        values = []
    if len(values) != count or not all(np.isfinite(values)):
        raise ValueError(f"robot model {name}: {what}: expected {count} finite number(s), got {text!r}")
    if positive and not all(v > 0 for v in values):
        raise ValueError(f"robot model {name}: {what}: expected number(s) > 0, got {text!r}")
    return values


def _check_slides(root: ET.Element, name: str) -> None:
    """Each slide joint along its axis, each servo a ``<velocity>`` on the joint its name promises."""
    defaults = root.find("default/default[@class='robot']/joint")
    default_type = defaults.get("type") if defaults is not None else None
    for joint_name, (actuator_name, axis) in _AXES.items():
        joint = root.find(f"worldbody/body[@name='robot']//joint[@name='{joint_name}']")
        assert joint is not None  # the template check found it
        kind = joint.get("type") or default_type or "hinge"
        if kind != "slide":
            raise ValueError(f"robot model {name}: joint {joint_name!r} is a {kind} joint, expected a slide joint")
        direction = np.array(_numbers(name, f"joint {joint_name!r} axis", joint.get("axis", "0 0 1"), 3))
        if not np.allclose(direction / max(np.linalg.norm(direction), 1e-300), axis, atol=1e-9):
            raise ValueError(f"robot model {name}: joint {joint_name!r} slides along {joint.get('axis', '0 0 1')}, "
                             f"expected {' '.join(f'{v:g}' for v in axis)}")
        actuator = root.find(f"actuator/*[@name='{actuator_name}']")
        assert actuator is not None
        if actuator.tag != "velocity":
            raise ValueError(f"robot model {name}: actuator {actuator_name!r} is a <{actuator.tag}>, expected a "
                             "<velocity> servo (the plant commands velocities)")
        if actuator.get("joint") != joint_name:
            raise ValueError(f"robot model {name}: actuator {actuator_name!r} drives joint {actuator.get('joint')!r}, "
                             f"expected {joint_name!r}")


def check_robot(path: Path, *, wheeled: bool = False) -> ET.Element:
    """Parse a robot MJCF and check it is what the plant needs (module docstring); returns its root element.

    Raises
    ------
    ValueError
        One line: what is missing or wrong, naming the file.
    """
    name = Path(path).name
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError, RecursionError) as error:
        raise ValueError(f"cannot read robot model {path} ({error})") from None
    if _depth(root) > MAX_NESTING:
        raise ValueError(f"robot model {name}: elements nested more than {MAX_NESTING} deep")
    for what, query in (_WHEELED_TEMPLATE if wheeled else _SLIDE_TEMPLATE).items():
        if root.find(query) is None:
            raise ValueError(f"robot model {name} has no {what}")
    body = root.find("worldbody/body[@name='robot']")
    inertial = body.find("inertial") if body is not None else None
    assert body is not None and inertial is not None
    _numbers(name, "inertial mass", inertial.get("mass"), 1, positive=True)
    _numbers(name, "inertial diaginertia", inertial.get("diaginertia"), 3, positive=True)
    _numbers(name, "body 'robot' pos", body.get("pos", "0 0 0"), 3)
    if not wheeled:
        _check_slides(root, name)
    return root


def _shell_extent(geom: ET.Element, defaults: ET.Element | None) -> tuple[np.ndarray, float]:
    """The shell's centre (x, y) in the body frame and the radius of the disc about it that covers it in the floor plane."""
    kind = geom.get("type") or (defaults.get("type") if defaults is not None else None) or "sphere"
    size = [float(v) for v in (geom.get("size") or (defaults.get("size") if defaults is not None else None)
                               or "0.15").split()]
    pos = [float(v) for v in (geom.get("pos") or "0 0 0").split()]
    radius = float(np.hypot(size[0], size[1])) if kind == "box" and len(size) > 1 else float(size[0])
    return np.array(pos[:2]), radius


def footprint_radius(path: Path, *, wheeled: bool = False, handle_offset: float = 0.0) -> float:
    """:func:`footprint_of` memoized by the file's identity (path, size, modification time): sweeps settle it per point."""
    info = os.stat(path)
    return _footprint(str(path), info.st_size, info.st_mtime_ns, wheeled, float(handle_offset))


@lru_cache(maxsize=64)
def _footprint(path: str, size: int, mtime: int, wheeled: bool, handle_offset: float) -> float:
    return footprint_of(Path(path), wheeled=wheeled, handle_offset=handle_offset)


def footprint_of(path: Path, *, wheeled: bool = False, handle_offset: float = 0.0) -> float:
    """Radius [m] of the disc about the robot's controlled point that covers the robot in the floor plane.

    A slide robot's controlled point is its body origin: the disc covers its
    shell geom (``robot_shell``: a cylinder's or sphere's radius, a box's
    half diagonal). A wheeled robot is controlled at its handle point,
    ``handle_offset`` ahead of the axle: the disc covers the shell and the
    wheels (each wheel body's position plus its tyre's radius and half width)
    in every heading. Reads a file :func:`check_robot` has accepted.
    """
    root = ET.parse(path).getroot()
    body = root.find("worldbody/body[@name='robot']")
    assert body is not None  # check_robot found it
    defaults = root.find("default/default[@class='robot']/geom")
    shell = body.find("geom[@name='robot_shell']")
    assert shell is not None
    centre, radius = _shell_extent(shell, defaults)
    handle = np.array([handle_offset, 0.0]) if wheeled else np.zeros(2)
    corners = [np.linalg.norm(centre - handle) + radius]
    if wheeled:
        tyre = root.find("default/default[@class='robot']/default[@class='wheel']/geom")
        rim = root.find("default/default[@class='robot']/default[@class='rim']/geom")
        r = float(((tyre.get("size") if tyre is not None else None) or "0.033").split()[0])
        half_width = float(((rim.get("size") if rim is not None else None) or "0.033 0.009").split()[-1])
        for wheel in body.findall("body"):
            xy = np.array([float(v) for v in (wheel.get("pos") or "0 0 0").split()][:2])
            corners.append(float(np.linalg.norm(xy - handle)) + float(np.hypot(r, half_width)))
    return float(max(corners))
