"""The build step of the Franka Panda arm: example-robot-data's URDF -> an MJCF arm of our model contract.

The Panda is not written by hand: :func:`panda_arm_xml` reads ``panda_description/urdf/panda.urdf``
of the installed ``example-robot-data`` package (found through its distribution files) and writes an
MJCF arm with the same contract as ``models/pa10.xml`` (unprefixed names, attached by
``common.cell`` with the side prefix):

* bodies ``base`` (panda_link0), ``link1`` .. ``link7``, hinges ``j1`` .. ``j7`` (axes, origins,
  ranges, damping and effort limits (``actuatorfrcrange``) from the URDF), custom numeric
  ``vel_limits`` (the URDF's velocity limits, rad/s);
* inertials from the URDF (mass, centre of mass, full inertia tensor);
* one ``position`` actuator ``a1`` .. ``a7`` per joint, gains :data:`KP` / :data:`KV` and armature
  :data:`ARMATURE` (ours: the URDF has neither);
* site ``flange`` on panda_link8 (0.107 m past joint 7), then a wrist force-torque sensor body
  ``ft_body`` (ATI Mini45-like, ours: the Panda has none) turned like the URDF's ``panda_hand``
  (-45 deg about the flange axis), with ``ft_site`` and the sensors ``ft_force`` / ``ft_torque``,
  and the ``hand_mount`` site on its tool face;
* collision geometry: one capsule per link fitted to the vertices of the URDF's collision STL
  (principal axis of the vertex cloud, radius = the 90th percentile of their distance from it),
  ``contype`` 1 like the PA-10's links.  The meshes themselves are not loaded: their convex hulls
  overlap between non-adjacent links at ordinary configurations (the planner would see
  self-collisions everywhere), and capsules are what :func:`common.cell.arm_mjcf` exports.

The URDF's finger joints and hand are dropped: the cell mounts our own gripper
(``models/parallel_gripper.xml``).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

#: the URDF inside the example-robot-data distribution
PANDA_URDF = "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf"
#: the arm's joints in the URDF, in chain order
PANDA_JOINTS = tuple(f"panda_joint{k}" for k in range(1, 8))
#: position-servo stiffness per joint, N m/rad (ours, the order of MuJoCo Menagerie's Panda)
KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
#: position-servo damping per joint, N m s/rad (kv / kp = 0.1 s; the sim feeds kv * qd_ref forward)
KV = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
#: reflected rotor inertia per joint, kg m^2 (ours; the URDF gives none)
ARMATURE = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
#: flange (panda_link8) past joint 7 along its axis, m (the URDF's panda_joint8)
FLANGE_M = 0.107
#: the URDF's panda_hand_joint turns the hand by this about the flange axis, rad
HAND_YAW_RAD = -math.pi / 4
#: wrist force-torque sensor (ATI Mini45-like): radius, half thickness (m), mass (kg)
FT_RADIUS_M, FT_HALF_M, FT_MASS_KG = 0.0225, 0.0079, 0.092
#: capsule radius = this percentile of the collision vertices' distances from the fitted axis
RADIUS_PERCENTILE = 90.0


def urdf_path() -> Path:
    """The Panda URDF of the installed example-robot-data package.

    Raises:
        FileNotFoundError: the package or its URDF is missing.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise FileNotFoundError("package example-robot-data (the Panda URDF) is not installed") from None
    path = Path(dist.locate_file(PANDA_URDF))
    if not path.is_file():
        raise FileNotFoundError(f"example-robot-data has no Panda URDF at {path}")
    return path


def _floats(text: str | None, n: int = 3) -> np.ndarray:
    if text is None:
        return np.zeros(n)
    return np.array([float(v) for v in text.split()], dtype=float)


def _rpy_to_rot(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw (rad) -> (3, 3) rotation ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _quat(rot: np.ndarray) -> np.ndarray:
    from common.geometry import rot_to_quat  # wxyz

    return np.asarray(rot_to_quat(rot), dtype=float)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.ravel(values))


def read_stl(path: Path) -> np.ndarray:
    """(n, 3) vertices of an STL file (binary or ASCII), m as written."""
    raw = path.read_bytes()
    if raw[:5] == b"solid" and b"facet" in raw[:400]:
        verts = [line.split()[1:4] for line in raw.decode("ascii", "replace").splitlines()
                 if line.strip().startswith("vertex")]
        return np.array(verts, dtype=float)
    n = int(np.frombuffer(raw[80:84], dtype="<u4")[0])
    rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    tri = np.frombuffer(raw[84:84 + 50 * n], dtype=rec)
    return tri["v"].reshape(-1, 3).astype(float)


def fit_capsule(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule around a vertex cloud: (from (3,), to (3,), radius) in the cloud's frame, m.

    The axis is the cloud's principal direction through its centroid; the radius is the
    :data:`RADIUS_PERCENTILE` percentile of the vertices' distances from the axis; the segment
    spans the vertices' extent along the axis less the radius at each end (at least a point).
    """
    v = np.unique(np.round(verts, 6), axis=0)
    c = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - c, full_matrices=False)
    axis = vt[0]
    t = (v - c) @ axis
    perp = (v - c) - np.outer(t, axis)
    radius = float(np.percentile(np.linalg.norm(perp, axis=1), RADIUS_PERCENTILE))
    lo, hi = float(t.min()) + radius, float(t.max()) - radius
    if hi < lo:
        lo = hi = 0.5 * (lo + hi)
    return c + lo * axis, c + hi * axis, radius


def _mesh_file(urdf: Path, link: ET.Element) -> Path | None:
    mesh = link.find("collision/geometry/mesh")
    if mesh is None:
        return None
    name = mesh.get("filename", "")
    marker = "panda_description/"
    if marker not in name:
        raise ValueError(f"URDF link {link.get('name')!r}: mesh {name!r} is not in panda_description")
    return urdf.parent.parent / name.split(marker, 1)[1]


def _inertial_xml(link: ET.Element) -> str:
    inertial = link.find("inertial")
    if inertial is None:
        raise ValueError(f"URDF link {link.get('name')!r} has no inertial")
    origin = inertial.find("origin")
    pos = _floats(origin.get("xyz") if origin is not None else None)
    rot = _rpy_to_rot(_floats(origin.get("rpy") if origin is not None else None))
    mass = float(inertial.find("mass").get("value"))
    i = inertial.find("inertia")
    tensor = np.array([[float(i.get("ixx")), float(i.get("ixy")), float(i.get("ixz"))],
                       [float(i.get("ixy")), float(i.get("iyy")), float(i.get("iyz"))],
                       [float(i.get("ixz")), float(i.get("iyz")), float(i.get("izz"))]])
    tensor = rot @ tensor @ rot.T  # into the link frame
    full = (tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2])
    return f'<inertial pos="{_fmt(pos)}" mass="{mass:.12g}" fullinertia="{_fmt(full)}"/>'


def _capsule_xml(urdf: Path, link: ET.Element, name: str) -> str:
    mesh = _mesh_file(urdf, link)
    if mesh is None:
        return ""
    a, b, r = fit_capsule(read_stl(mesh))
    return f'<geom name="{name}_geom" type="capsule" size="{r:.6g}" fromto="{_fmt(a)} {_fmt(b)}"/>'


def panda_arm_xml(urdf: Path | None = None) -> str:
    """The MJCF text of the Panda arm (see the module docstring for the contract)."""
    urdf = urdf or urdf_path()
    root = ET.parse(urdf).getroot()
    links = {el.get("name"): el for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}
    missing = [j for j in PANDA_JOINTS if j not in joints]
    if missing:
        raise ValueError(f"URDF {urdf} lacks joint(s) {missing}")
    vel = []
    head = [f"    <!-- generated by common/urdf_import.py from example-robot-data's {urdf.name} -->",
            '    <body name="base" childclass="panda">',
            "      " + _inertial_xml(links["panda_link0"]),
            "      " + _capsule_xml(urdf, links["panda_link0"], "link0")]
    body, tail, pad = [], [], "      "
    for k, jname in enumerate(PANDA_JOINTS, start=1):
        j = joints[jname]
        if j.get("type") != "revolute":
            raise ValueError(f"URDF joint {jname!r} is {j.get('type')!r}, expected revolute")
        origin = j.find("origin")
        pos = _floats(origin.get("xyz"))
        quat = _quat(_rpy_to_rot(_floats(origin.get("rpy"))))
        axis = _floats(j.find("axis").get("xyz"))
        lim = j.find("limit")
        lo, hi = float(lim.get("lower")), float(lim.get("upper"))
        effort, v = float(lim.get("effort")), float(lim.get("velocity"))
        dyn = j.find("dynamics")
        damping = float(dyn.get("damping", 0.0)) if dyn is not None else 0.0
        vel.append(v)
        child = links[j.find("child").get("link")]
        body += [f'{pad}<body name="link{k}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">',
                 f'{pad}  <joint name="j{k}" axis="{_fmt(axis)}" range="{lo:.12g} {hi:.12g}" '
                 f'damping="{damping:.12g}" armature="{ARMATURE[k - 1]:.12g}" '
                 f'actuatorfrcrange="{-effort:.12g} {effort:.12g}"/>',
                 f"{pad}  " + _inertial_xml(child)]
        cap = _capsule_xml(urdf, child, f"link{k}")
        if cap:
            body.append(f"{pad}  " + cap)
        tail.insert(0, f"{pad}</body>")
        pad += "  "
    # flange, FT sensor, hand mount on link7
    yaw = _quat(_rpy_to_rot(np.array([0.0, 0.0, HAND_YAW_RAD])))
    body += [f'{pad}<site name="flange" pos="0 0 {FLANGE_M}" size="0.005" group="5"/>',
             f'{pad}<body name="ft_body" pos="0 0 {FLANGE_M}" quat="{_fmt(yaw)}">',
             f'{pad}  <inertial pos="0 0 {FT_HALF_M}" mass="{FT_MASS_KG}" '
             f'diaginertia="{_cyl_inertia(FT_MASS_KG, FT_RADIUS_M, FT_HALF_M)}"/>',
             f'{pad}  <geom name="ft_geom" type="cylinder" size="{FT_RADIUS_M} {FT_HALF_M}" '
             f'pos="0 0 {FT_HALF_M}" rgba="0.6 0.6 0.65 1"/>',
             f'{pad}  <site name="ft_site" size="0.006" group="5"/>',
             f'{pad}  <site name="hand_mount" pos="0 0 {2 * FT_HALF_M:.12g}" size="0.005" group="5"/>',
             f"{pad}</body>"]
    actuators = [f'    <position name="a{k}" joint="j{k}" kp="{KP[k - 1]:.12g}" kv="{KV[k - 1]:.12g}" '
                 'inheritrange="1"/>' for k in range(1, 8)]
    lines = ['<mujoco model="panda">',
             '  <compiler angle="radian" autolimits="true"/>',
             "  <custom>",
             "    <!-- joint velocity limits j1..j7 from the URDF, rad/s -->",
             f'    <numeric name="vel_limits" data="{_fmt(vel)}"/>',
             "  </custom>",
             "  <default>",
             '    <default class="panda">',
             '      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.001" '
             'rgba="0.95 0.95 0.95 1" solref="0.005 1" solimp="0.95 0.99 0.001"/>',
             "    </default>",
             "  </default>",
             "  <worldbody>",
             *[ln for ln in head if ln.strip()], *body, *tail, "    </body>",
             "  </worldbody>",
             "  <contact>",
             "    <!-- the base is welded to the world, so MuJoCo's parent-child filter spares it not -->",
             '    <exclude body1="base" body2="link1"/>',
             "  </contact>",
             "  <actuator>", *actuators, "  </actuator>",
             "  <sensor>",
             '    <force name="ft_force" site="ft_site"/>',
             '    <torque name="ft_torque" site="ft_site"/>',
             "  </sensor>",
             "</mujoco>", ""]
    return "\n".join(lines)


def _cyl_inertia(mass: float, radius: float, half: float) -> str:
    ixx = mass * (3 * radius ** 2 + (2 * half) ** 2) / 12
    return _fmt((ixx, ixx, mass * radius ** 2 / 2))


def panda_arm_file(cache_dir: Path) -> Path:
    """The generated Panda arm MJCF in ``cache_dir``, written on first use.

    The file name carries a hash of the URDF, its collision meshes and this module, so an
    edit of either regenerates it.
    """
    urdf = urdf_path()
    h = hashlib.sha256(Path(__file__).read_bytes())
    h.update(urdf.read_bytes())
    for stl in sorted((urdf.parent.parent / "meshes" / "collision").glob("*.stl")):
        h.update(stl.read_bytes())
    path = cache_dir / f"panda_arm_{h.hexdigest()[:16]}.xml"
    if path.is_file():
        return path
    xml = panda_arm_xml(urdf)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix=".xml")  # write-then-rename: concurrent builders
    with os.fdopen(fd, "w") as f:
        f.write(xml)
    os.replace(tmp, path)
    return path
