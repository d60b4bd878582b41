"""A serial arm from its URDF: kinematics, limits and a capsule occupancy.

Why: every ROS arm already ships a URDF with its joint limits and collision geometry, so a lab
should not have to hand-code its robot to verify a motion. This module reads one with yourdfpy
(the XML itself is parsed by lxml; nothing here is a hand-written XML parser), extracts the
serial chain from the root link to a tip link, and turns every ``<collision>`` element that moves
with that chain into a capsule that *contains* it — the verification's occupancy is a promise, so
a bound may be larger than the part, never smaller:

* sphere, cylinder, capsule: as they are (a cylinder is bounded by the capsule of its axis and
  radius; ``<capsule radius length>``, an extension some descriptions use, is read as itself);
* box: the capsule along its longest edge whose radius is the half-diagonal of the cross-section;
* mesh: the smallest capsule along one of the vertices' principal axes that contains every
  vertex (so, being convex, the whole mesh), loaded with trimesh, ``scale`` applied.

Links hanging off the chain through fixed joints (flanges, tool frames, covers) move rigidly with
the chain link they hang from and are included. Links behind one moving joint that is not on the
chain (a gripper's fingers) are bounded over that joint's whole range (``_OffChain``); behind two
such joints the geometry is refused, never ignored. A tip link marked ``nmrf:tool="true"`` holds
the default tool (one cylinder from its origin along z), which ``with_tool`` replaces.

Acceleration limits are not part of URDF. A joint may carry one as the attribute
``nmrf:acceleration`` of its ``<limit>`` (namespace ``urn:nmrf:urdf:1``, rad/s² or m/s²); the
shipped LWA 4P description does. Joints without one get ``default_qdd_max``
(:data:`DEFAULT_QDD_MAX`), deliberately low: a fail-safe braking plan that assumes more
deceleration than the drives can give would be tracked badly, one that assumes less only brakes
longer (the verification then proves less, never something false).

Forward kinematics are batched numpy (``frames(q)`` for any leading shape), fast enough to
precompute a recorded path of 10⁴ configurations in milliseconds.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import numpy as np

from nmrf.conventions import QDD_MAX_DEFAULT
from nmrf.errors import InputError
from nmrf.limits import MAX_ANGLE_RAD, MAX_JOINT_ACC, MAX_JOINT_SPEED, MAX_ROBOT_SIZE_M

from .robot import Capsule, SerialRobot, Tool

#: acceleration limit [rad/s² for revolute, m/s² for prismatic joints] of joints whose URDF gives none
DEFAULT_QDD_MAX = QDD_MAX_DEFAULT
#: XML namespace of nmrf's URDF extensions (the ``acceleration`` attribute of ``<limit>``)
NMRF_NS = "urn:nmrf:urdf:1"
MOVING = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class ChainJoint:
    name: str
    type: str                 # revolute, continuous, prismatic or fixed
    parent: str
    child: str
    origin: np.ndarray        # (4, 4) child joint frame in the parent link frame
    axis: np.ndarray          # (3,) unit vector in the joint frame


class UrdfArm(SerialRobot):
    """The serial chain base → tip of a URDF robot, as a ``SerialRobot``.

    ``frames(q)`` returns one homogeneous transform per link on the chain, in the root link's
    frame: index 0 is the root link (identity), index i the child link of the i-th chain joint
    (fixed joints included). ``q`` holds only the moving joints, in chain order (``joint_names``).
    Joint i turns about (or, prismatic, slides along) its URDF axis through the origin of its
    child link's frame. The tool mounts on the tip link: from its origin along its z axis, unless
    the URDF marks a tool link (``nmrf:tool="true"`` on a link hanging from the tip by a fixed
    joint, holding one cylinder/capsule on its z axis from its origin), whose capsule is then the
    default tool that ``with_tool`` replaces.
    """

    def __init__(self, name, source, links, chain, joint_names, joint_types, q_min, q_max, qd_max,
                 qdd_max, shapes, sources, tool=Tool(), tool_frame=None):
        self.name = name
        self.source = source
        self.links = tuple(links)
        self.chain = tuple(chain)
        self.joint_names = tuple(joint_names)
        self.joint_types = tuple(joint_types)
        self.q_min, self.q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        self.qd_max, self.qdd_max = np.asarray(qd_max, float), np.asarray(qdd_max, float)
        self.shapes = tuple(shapes)
        self.shape_sources = tuple(sources)
        #: per joint, where its acceleration limit came from: "urdf" (nmrf:acceleration) or "default"
        self.qdd_source: tuple[str, ...] = ("default",) * len(self.joint_names)
        self.tool = tool
        self.flange_frame = len(self.links) - 1 if tool_frame is None else tool_frame
        self.flange_face_m = 0.0
        moving = [i for i, j in enumerate(self.chain) if j.type in MOVING]
        self.first_moved = tuple(i + 1 for i in moving)     # joint i moves its child frame and all after
        self.axis_frames = self.first_moved                   # its axis passes through that frame's origin
        self._axis = np.array([self.chain[i].axis for i in moving]).reshape(-1, 3)
        self._Rc = np.stack([j.origin[:3, :3] for j in self.chain]) if self.chain else np.zeros((0, 3, 3))
        self._pc = np.stack([j.origin[:3, 3] for j in self.chain]) if self.chain else np.zeros((0, 3))
        self._qi = []
        k = 0
        for j in self.chain:
            if j.type in MOVING:
                self._qi.append(k)
                k += 1
            else:
                self._qi.append(-1)
        self._K = []
        for j in self.chain:
            a = j.axis
            K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            self._K.append((K, K @ K))

    @property
    def tip_link(self) -> str:
        return self.links[-1]

    def frame_of(self, link: str) -> int:
        return self.links.index(link)

    def joint_axes(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Fi = F[..., list(self.axis_frames), :, :]
        return Fi[..., :3, 3], np.einsum("...nij,nj->...ni", Fi[..., :3, :3], self._axis)

    def _prismatic(self) -> np.ndarray:
        return np.array([t == "prismatic" for t in self.joint_types], dtype=bool)

    def lever_arms(self) -> np.ndarray:
        """As ``SerialRobot.lever_arms``, valid with prismatic joints in the chain: a prismatic
        step between frames is at most its offset plus the larger of |lower|, |upper| long (within
        the limits), a prismatic joint's own "lever arm" is 1 (|∂p/∂q| = |d| = 1), and every
        second partial derivative of p is bounded by the largest of these (|z × d| <= 1)."""
        pri = self._prismatic()
        if not pri.any():
            return super().lever_arms()
        step = np.linalg.norm(self._pc, axis=1)
        for i in range(len(self.chain)):
            k = self._qi[i]
            if k >= 0 and pri[k]:
                step[i] += max(abs(self.q_min[k]), abs(self.q_max[k]))
        cum = np.concatenate([[0.0], np.cumsum(step)])
        a = self._arrays()
        ext = np.maximum(np.linalg.norm(a["p1"], axis=1), np.linalg.norm(a["p2"], axis=1)) + a["r"]
        R = np.zeros(self.n_joints)
        for i in range(self.n_joints):
            if pri[i]:
                R[i] = 1.0
                continue
            moved = a["frame"] >= self.first_moved[i]
            if np.any(moved):
                R[i] = float(np.max(cum[a["frame"][moved]] - cum[self.axis_frames[i]] + ext[moved]))
        return R

    def frames(self, q) -> np.ndarray:
        """Transforms of every chain link in the root frame: (..., n_links, 4, 4)."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.n_joints:
            raise ValueError(f"expected {self.n_joints} joint values, got {q.shape[-1]}")
        batch = q.shape[:-1]
        qf = q.reshape(-1, self.n_joints)
        N = qf.shape[0]
        T = np.zeros((N, len(self.links), 4, 4))
        T[:, :, 3, 3] = 1.0
        R = np.broadcast_to(np.eye(3), (N, 3, 3))
        p = np.zeros((N, 3))
        T[:, 0, :3, :3] = R
        for i, j in enumerate(self.chain):
            # (N, 3, 3) @ (3, 3) as one (3N, 3) @ (3, 3) product: batched 3x3 matmuls are slow
            Rf = np.ascontiguousarray(R).reshape(3 * N, 3)
            A = Rf @ self._Rc[i]                                  # (3N, 3)
            p = p + (Rf @ self._pc[i]).reshape(N, 3)
            k = self._qi[i]
            if j.type in ("revolute", "continuous"):
                K, K2 = self._K[i]
                th = qf[:, k]
                s = np.repeat(np.sin(th), 3)[:, None]
                c1 = np.repeat(1.0 - np.cos(th), 3)[:, None]
                A = A + s * (A @ K) + c1 * (A @ K2)
            elif j.type == "prismatic":
                p = p + qf[:, k][:, None] * (A @ j.axis).reshape(N, 3)
            R = A.reshape(N, 3, 3)
            T[:, i + 1, :3, :3] = R
            T[:, i + 1, :3, 3] = p
        return T.reshape(batch + T.shape[1:])


# ------------------------------------------------------------------------------------------ loading

def _where(path: Path, el) -> str:
    line = getattr(el, "sourceline", None)
    return f"{path}:{line}" if line else str(path)


def _describe(el) -> str:
    name = el.get("name")
    return f"<{el.tag} name={name!r}>" if name is not None else f"<{el.tag}>"


def _parse_xml(path: Path):
    from lxml import etree
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the URDF ({exc.strerror or exc})") from None
    try:
        root = etree.fromstring(data, parser=etree.XMLParser(remove_comments=True, resolve_entities=False))
    except etree.XMLSyntaxError as exc:
        raise InputError(f"{path}:{exc.lineno or '?'}: not a URDF: {' '.join(str(exc.msg).split())}") from None
    if etree.QName(root).localname != "robot":
        raise InputError(f"{_where(path, root)}: not a URDF: the root element is <{root.tag}>, expected <robot>")
    for el in root.iter():
        if isinstance(el.tag, str) and "xacro" in (etree.QName(el).namespace or ""):
            raise InputError(f"{_where(path, el)}: <{etree.QName(el).localname}> is a xacro macro, not URDF: "
                             "expand the file first (xacro FILE.urdf.xacro > FILE.urdf)")
    return root


def _named(path: Path, root, tag: str):
    """The <tag> elements of the robot with their names, each present and unique: (name, element)."""
    seen: set[str] = set()
    for el in root.findall(tag):
        name = el.get("name")
        if not name:
            raise InputError(f"{_where(path, el)}: <{tag}> without a name")
        if name in seen:
            raise InputError(f"{_where(path, el)}: {_describe(el)} is defined twice")
        seen.add(name)
        yield name, el


def _check_structure(path: Path, root) -> dict:
    """The checks yourdfpy leaves to its callers, each naming the element (file:line)."""
    joints = {}
    links = dict(_named(path, root, "link"))
    for name, el in _named(path, root, "joint"):
        for tag in ("parent", "child"):
            sub = el.find(tag)
            if sub is None or not sub.get("link"):
                raise InputError(f"{_where(path, el)}: {_describe(el)} has no <{tag} link=...>")
            if sub.get("link") not in links:
                raise InputError(f"{_where(path, sub)}: {_describe(el)} refers to the undefined link "
                                 f"{sub.get('link')!r}")
        joints[name] = el
    if not links:
        raise InputError(f"{path}: the URDF defines no <link>")
    for el in root.iter("geometry"):
        kids = [k for k in el if isinstance(k.tag, str)]
        if len(kids) != 1:
            raise InputError(f"{_where(path, el)}: <geometry> must hold exactly one shape, it holds {len(kids)}")
        if kids[0].tag not in ("box", "cylinder", "sphere", "mesh", "capsule"):
            raise InputError(f"{_where(path, kids[0])}: unsupported geometry <{kids[0].tag}> "
                             "(box, cylinder, sphere, capsule or mesh)")
    return {"links": links, "joints": joints}


def _number(path, el, attr, what) -> float:
    text = el.get(attr)
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{_where(path, el)}: {what}: attribute {attr}={text!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{_where(path, el)}: {what}: attribute {attr}={text!r} is not finite")
    return v


#: (attribute, how many numbers, largest magnitude, must be positive) of every numeric attribute
#: nmrf reads, per element. A value outside is a broken file, not a robot: NaN or 1e300 in an
#: origin would put the arm's capsules nowhere (NaN occupancy verifies nothing, yet looked like
#: data), a velocity limit of 1e300 makes every speed bound infinite, and a shape of size 0 (a
#: zero-length cylinder) has no extent to bound the link it stands for.
_NUMERIC = {
    "origin": (("xyz", 3, MAX_ROBOT_SIZE_M, False), ("rpy", 3, MAX_ANGLE_RAD, False)),
    "axis": (("xyz", 3, MAX_ROBOT_SIZE_M, False),),
    "limit": (("lower", 1, None, False), ("upper", 1, None, False), ("velocity", 1, MAX_JOINT_SPEED, True),
              ("effort", 1, None, False), (f"{{{NMRF_NS}}}acceleration", 1, MAX_JOINT_ACC, True)),
    "cylinder": (("radius", 1, MAX_ROBOT_SIZE_M, True), ("length", 1, MAX_ROBOT_SIZE_M, True)),
    "capsule": (("radius", 1, MAX_ROBOT_SIZE_M, True), ("length", 1, MAX_ROBOT_SIZE_M, False)),
    "sphere": (("radius", 1, MAX_ROBOT_SIZE_M, True),),
    "box": (("size", 3, MAX_ROBOT_SIZE_M, True),),
}


def _check_numbers(path: Path, root) -> None:
    """Every numeric attribute in ``_NUMERIC`` finite and plausible, before yourdfpy parses it:
    one line naming file:line, the element and the attribute."""
    for el in root.iter():
        if not isinstance(el.tag, str):
            continue
        # a fixed joint's <limit> bounds nothing (it does not move): its zeros are common and harmless
        fixed_limit = el.tag == "limit" and el.getparent() is not None and el.getparent().get("type") == "fixed"
        for attr, count, limit, positive in _NUMERIC.get(el.tag, ()):
            text = el.get(attr)
            if text is None:
                continue
            positive = positive and not fixed_limit
            shown = attr.split("}")[-1]
            where = f"{_where(path, el)}: <{el.tag}> {shown}={text[:60]!r}"
            try:
                vals = [float(x) for x in text.split()]
            except ValueError:
                raise InputError(f"{where} is not {'a number' if count == 1 else f'{count} numbers'}") from None
            if len(vals) != count:
                raise InputError(f"{where}: expected {count} number{'s' if count > 1 else ''}, got {len(vals)}")
            if not all(math.isfinite(v) for v in vals):
                raise InputError(f"{where} is not finite")
            if limit is not None and any(abs(v) > limit for v in vals):
                raise InputError(f"{where} is implausible (at most {limit:g} in magnitude)")
            if positive and any(v <= 0 for v in vals):
                raise InputError(f"{where} must be positive (a shape or limit of size 0 bounds nothing)")


def _capsules_as_cylinders(root) -> set:
    """yourdfpy knows no <capsule>: hand it a cylinder of the same radius and length and remember
    which collision elements were capsules (by link name and index)."""
    found = set()
    for link in root.findall("link"):
        for i, col in enumerate(link.findall("collision")):
            geo = col.find("geometry")
            cap = geo.find("capsule") if geo is not None else None
            if cap is not None:
                cap.tag = "cylinder"
                found.add((link.get("name"), i))
    return found


def load_urdf(path, tip_link: str | None = None, default_qdd_max: float = DEFAULT_QDD_MAX) -> UrdfArm:
    """Read ``path`` and return the chain from its root link to ``tip_link`` (default: the one leaf).

    Raises InputError naming the file, line and element for anything it cannot use soundly."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such URDF file")
    if not (math.isfinite(default_qdd_max) and default_qdd_max > 0):
        raise InputError(f"default acceleration limit must be positive, got {default_qdd_max:g}")
    root = _parse_xml(path)
    els = _check_structure(path, root)
    _check_numbers(path, root)
    capsule_keys = _capsules_as_cylinders(root)
    robot = _parsed_robot(path, root)
    links = {lk.name: lk for lk in robot.links}
    by_child, children, base = _tree(path, robot, links, els)
    tip_link = _tip_link(path, links, children, tip_link)
    chain_js = []                    # the chain: walk up from the tip
    n = tip_link
    while n != base:
        j = by_child[n][0]
        chain_js.append(j)
        n = j.parent
    chain_js.reverse()
    chain_links = [base] + [j.child for j in chain_js]
    chain, moving = _chain_joints(path, chain_js, els, default_qdd_max)
    attached = _attached(path, chain_links, children, els, base, tip_link)
    shapes, sources, tool = _collision_shapes(path, attached, links, els, tip_link, capsule_keys)
    kept, kept_sources = _drop_contained(shapes, sources)
    names, types, lo, hi, vel, acc, acc_src = (list(c) for c in zip(*moving)) if moving else ([] for _ in range(7))
    arm = UrdfArm(robot.name, str(path), tuple(chain_links), tuple(chain), tuple(names), tuple(types),
                  np.array(lo), np.array(hi), np.array(vel), np.array(acc), kept, kept_sources, tool)
    arm.qdd_source = tuple(acc_src)
    return arm


def _parsed_robot(path: Path, root):
    """yourdfpy's robot of the checked XML (without meshes or a scene graph)."""
    import yourdfpy
    from lxml import etree
    try:
        urdf = yourdfpy.URDF.load(io.BytesIO(etree.tostring(root)), build_scene_graph=False,
                                  load_meshes=False, load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises bare ValueError/KeyError/AttributeError
        raise InputError(f"{path}: not a usable URDF ({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    return urdf.robot


def _tree(path: Path, robot, links: dict, els: dict) -> tuple[dict[str, list], dict[str, list], str]:
    """(joints by child link, joints by parent link, the root link) of a URDF that must be one tree."""
    by_child: dict[str, list] = {}
    children: dict[str, list] = {n: [] for n in links}
    for j in robot.joints:
        by_child.setdefault(j.child, []).append(j)
        children[j.parent].append(j)
    for child, js in by_child.items():
        if len(js) > 1:
            raise InputError(f"{_where(path, els['joints'][js[1].name])}: link {child!r} is the child of "
                             f"{len(js)} joints ({', '.join(j.name for j in js)}): a closed loop, not a tree")
    roots = [n for n in links if n not in by_child]
    if len(roots) != 1:
        if not roots:
            raise InputError(f"{path}: every link has a parent joint: the joints form a loop")
        raise InputError(f"{path}: the URDF has {len(roots)} root links ({', '.join(sorted(roots))}); "
                         "expected one tree")
    base = roots[0]
    # a loop that does not touch the root would leave links unreachable from it
    seen, stack = set(), [base]
    while stack:
        n = stack.pop()
        seen.add(n)
        stack.extend(j.child for j in children[n])
    if len(seen) != len(links):
        rest = sorted(set(links) - seen)
        raise InputError(f"{path}: links {', '.join(rest)} are not reachable from the root {base!r}: "
                         "their joints form a loop")
    return by_child, children, base


def _tip_link(path: Path, links: dict, children: dict, tip_link: str | None) -> str:
    """The chain's last link: the one asked for, or the URDF's only leaf."""
    leaves = sorted(n for n in links if not children[n])
    if tip_link is None:
        if len(leaves) != 1:
            raise InputError(f"{path}: the robot branches; choose the tip link, one of: {', '.join(leaves)}")
        tip_link = leaves[0]
    if tip_link not in links:
        raise InputError(f"{path}: tip link {tip_link!r} is not a link of the URDF (leaves: {', '.join(leaves)})")
    return tip_link


def _chain_joints(path: Path, chain_js, els: dict, default_qdd_max: float) -> tuple[list, list[tuple]]:
    """The chain's joints, and per moving joint (name, type, lower, upper, velocity and
    acceleration limits, where the acceleration limit comes from: "urdf" or "default")."""
    chain, moving = [], []
    for j in chain_js:
        el = els["joints"][j.name]
        where = f"{_where(path, el)}: {_describe(el)}"
        if j.type not in MOVING + ("fixed",):
            raise InputError(f"{where}: joint type {j.type!r} is not supported on the chain "
                             "(revolute, continuous, prismatic, fixed)")
        if j.mimic is not None and j.type in MOVING:
            raise InputError(f"{where}: <mimic> joints are not supported on the chain")
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
        axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, dtype=float)
        if j.type in MOVING:
            na = float(np.linalg.norm(axis))
            if not (math.isfinite(na) and na > 1e-12):
                raise InputError(f"{where}: <axis> is zero or not finite")
            axis = axis / na
            moving.append((j.name, j.type, *_joint_limits(path, el, j, where, default_qdd_max)))
        chain.append(ChainJoint(j.name, j.type, j.parent, j.child, origin, axis))
    return chain, moving


def _joint_limits(path: Path, el, j, where: str, default_qdd_max: float) -> tuple[float, float, float, float, str]:
    """(lower, upper, velocity, acceleration, its source) of a moving joint's <limit>."""
    lim_el = el.find("limit")
    if lim_el is None:
        raise InputError(f"{where}: has no <limit> (position and velocity limits are required)")
    what = f"<limit> of {_describe(el)}"
    if j.type == "continuous":
        a, b = -math.inf, math.inf
    else:
        for attr in ("lower", "upper"):
            if lim_el.get(attr) is None:
                raise InputError(f"{_where(path, lim_el)}: {what} has no {attr}= position limit")
        a, b = (_number(path, lim_el, k, what) for k in ("lower", "upper"))
        if not a <= b:
            raise InputError(f"{_where(path, lim_el)}: {what}: lower {a:g} > upper {b:g}")
    if lim_el.get("velocity") is None:
        raise InputError(f"{_where(path, lim_el)}: {what} has no velocity= limit")
    v = _number(path, lim_el, "velocity", what)
    if v <= 0:
        raise InputError(f"{_where(path, lim_el)}: {what}: velocity must be positive")
    if lim_el.get(f"{{{NMRF_NS}}}acceleration") is None:
        return a, b, v, float(default_qdd_max), "default"
    av = _number(path, lim_el, f"{{{NMRF_NS}}}acceleration", what)
    if av <= 0:
        raise InputError(f"{_where(path, lim_el)}: {what}: acceleration must be positive")
    return a, b, v, av, "urdf"


def _attached(path: Path, chain_links: list[str], children: dict, els: dict, base: str, tip_link: str) -> list[tuple]:
    """Every link that moves with a chain link: rigidly (behind fixed joints), or behind one moving
    joint off the chain (a gripper finger), whose whole range of motion is then bounded. Per link
    (link, frame index, link pose in the chain frame, off-chain joint or None, that joint's pose)."""
    on_chain = set(chain_links)
    attached = []
    for fi, ln in enumerate(chain_links):
        stack: list[tuple[str, np.ndarray, _OffChain | None, np.ndarray]] = [(ln, np.eye(4), None, np.eye(4))]
        while stack:
            cur, T, sj, Mj = stack.pop()
            attached.append((cur, fi, T, sj, Mj))
            for j in children[cur]:
                if j.child in on_chain:
                    continue
                To = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
                if j.type == "fixed":
                    stack.append((j.child, T @ To, sj, Mj))
                    continue
                el = els["joints"][j.name]
                if sj is not None or j.type not in MOVING:
                    raise InputError(f"{_where(path, el)}: {_describe(el)} ({j.type}) hangs off the chain "
                                     f"{base} → {tip_link} behind another moving joint or is not revolute/prismatic: "
                                     "the geometry behind it cannot be bounded (choose another tip link)")
                # the subtree's poses are taken relative to this joint's frame; the sweep is bounded later
                stack.append((j.child, np.eye(4), _OffChain(path, el, j), T @ To))
    return attached


def _collision_shapes(path: Path, attached: list[tuple], links: dict, els: dict, tip_link: str,
                      capsule_keys) -> tuple[list, list[str], Tool]:
    """The capsules bounding every attached link's collision geometry (with where each comes from),
    and the tool when the tip link is marked as one (nmrf:tool)."""
    tip_el = els["links"][tip_link]
    is_tool = (tip_el.get(f"{{{NMRF_NS}}}tool") or "").strip().lower() in ("true", "1")
    shapes, sources, tool = [], [], Tool()
    for ln, fi, T, sj, Mj in attached:
        link_el = els["links"][ln]
        col_els = link_el.findall("collision")
        bounds = []
        for ci, col in enumerate(links[ln].collisions):
            el = col_els[ci]
            To = np.eye(4) if col.origin is None else np.asarray(col.origin, dtype=float)
            bounds += [(el, b) for b in _bound(path, el, ln, col.geometry, (ln, ci) in capsule_keys, T @ To)]
        if is_tool and ln == tip_link:
            tool = _tool_of(path, tip_el, bounds)
            continue
        for _el, (p1, p2, r, src) in bounds:
            if sj is not None:               # bound the joint's whole range, then place it in the chain frame
                p1, p2, r = sj.sweep(np.asarray(p1), np.asarray(p2), r)
                p1, p2 = Mj[:3, :3] @ p1 + Mj[:3, 3], Mj[:3, :3] @ p2 + Mj[:3, 3]
                src = f"{src} swept over joint {sj.name}"
            shapes.append(Capsule(ln, fi, _xyz(p1), _xyz(p2), float(r)))
            sources.append(src)
    return shapes, sources, tool


def _xyz(p) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


class _OffChain:
    """A moving joint off the chain: capsules behind it (in its frame at q = 0) are bounded over
    its whole range. Prismatic: the capsule moves along the axis over [lower, upper]; the swept
    set is within r of the parallelogram of the end points, so the capsule around its four
    corners, inflated by r, holds it (distance to a segment is convex). Revolute or continuous:
    the capsule around the joint axis over the end points' axial extent, with radius the largest
    distance of an end point from the axis plus r, holds every rotation (limits not needed)."""

    def __init__(self, path, el, joint):
        self.name, self.type = joint.name, joint.type
        axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None else np.asarray(joint.axis, dtype=float)
        na = float(np.linalg.norm(axis))
        if not (math.isfinite(na) and na > 1e-12):
            raise InputError(f"{_where(path, el)}: {_describe(el)}: <axis> is zero or not finite")
        self.axis = axis / na
        if self.type == "prismatic":
            lim = el.find("limit")
            if lim is None or lim.get("lower") is None or lim.get("upper") is None:
                raise InputError(f"{_where(path, el)}: {_describe(el)} has no lower/upper <limit>: the "
                                 "geometry behind it cannot be bounded")
            self.lo = _number(path, lim, "lower", f"<limit> of {_describe(el)}")
            self.hi = _number(path, lim, "upper", f"<limit> of {_describe(el)}")

    def sweep(self, p1, p2, r):
        a = self.axis
        if self.type == "prismatic":
            pts = np.array([p1 + self.lo * a, p1 + self.hi * a, p2 + self.lo * a, p2 + self.hi * a])
            c1, c2, R = capsule_around(pts)
            return c1, c2, R + r
        t = np.array([p1 @ a, p2 @ a])
        rho = max(float(np.linalg.norm(p1 - t[0] * a)), float(np.linalg.norm(p2 - t[1] * a)))
        return t.min() * a, t.max() * a, rho * (1 + 1e-12) + r


def _tool_of(path, el, bounds) -> Tool:
    """The default tool from a tool link: one cylinder or capsule from its origin along +z."""
    where = f"{_where(path, el)}: tool link {el.get('name')!r}"
    if len(bounds) != 1 or bounds[0][1][3] not in ("cylinder", "capsule"):
        raise InputError(f"{where}: needs exactly one <collision> cylinder or capsule (the tool)")
    p1, p2, r, _ = bounds[0][1]
    L = float(p2[2])
    if not (np.allclose(p1, 0.0, atol=1e-9) and np.allclose(p2[:2], 0.0, atol=1e-9) and L >= 0):
        raise InputError(f"{where}: the tool's cylinder must run from the link's origin along +z")
    return Tool(L, float(r))


def _bound(path, el, link, geo, is_capsule, M):
    """Capsules (p1, p2, radius, source) in the chain frame that contain one collision element
    whose frame is M (4x4) in that chain frame."""
    R, t = M[:3, :3], M[:3, 3]
    where = f"{_where(path, el)}: <collision> of link {link!r}"

    def pt(v):
        return R @ np.asarray(v, dtype=float) + t

    def positive(x, what):
        if not (math.isfinite(x) and x >= 0):
            raise InputError(f"{where}: {what} must be finite and non-negative, got {x!r}")
        return x
    if geo.sphere is not None:
        r = positive(float(geo.sphere.radius), "sphere radius")
        return [(t, t, r, "sphere")]
    if geo.cylinder is not None:
        r = positive(float(geo.cylinder.radius), "radius")
        h = positive(float(geo.cylinder.length), "length") / 2
        kind = "capsule" if is_capsule else "cylinder"
        return [(pt([0, 0, -h]), pt([0, 0, h]), r, kind)]
    if geo.box is not None:
        size = np.asarray(geo.box.size, dtype=float).reshape(-1)
        if size.size != 3:
            raise InputError(f"{where}: box size needs three numbers")
        for s in size:
            positive(float(s), "box size")
        k = int(np.argmax(size))
        axis = np.zeros(3)
        axis[k] = size[k] / 2
        rho = 0.5 * float(np.linalg.norm(np.delete(size, k)))
        return [(pt(-axis), pt(axis), rho, "box")]
    if geo.mesh is not None:
        verts = _mesh_vertices(path, el, link, geo.mesh)
        p1, p2, r = capsule_around(verts)
        return [(pt(p1), pt(p2), r, f"mesh {geo.mesh.filename}")]
    raise InputError(f"{where}: no geometry")


def _resolve(path: Path, fname: str) -> Path:
    """A mesh filename from a URDF as a local path: package://PKG/… (looked up in the URDF's
    ancestor folders), file://…, absolute, or relative to the URDF."""
    if fname.startswith("package://"):
        rest = fname[len("package://"):]
        pkg, _, sub = rest.partition("/")
        for anc in [path.parent, *path.parent.parents]:
            if anc.name == pkg and (anc / sub).is_file():
                return anc / sub
            if (anc / pkg / sub).is_file():
                return anc / pkg / sub
        return path.parent / sub
    if fname.startswith("file://"):
        return Path(unquote(urlparse(fname).path))
    p = Path(fname)
    return p if p.is_absolute() else path.parent / p


def _mesh_vertices(path, el, link, mesh) -> np.ndarray:
    import trimesh
    where = f"{_where(path, el)}: <collision> of link {link!r}"
    fname = mesh.filename or ""
    f = _resolve(path, fname)
    if not f.is_file():
        raise InputError(f"{where}: mesh {fname!r} not found (looked for {f})")
    try:
        m: Any = trimesh.load(str(f), force="mesh", process=False)
        if getattr(m, "units", None) not in (None, "meters", "meter", "m"):
            m.convert_units("meters")        # COLLADA <unit meter=...>, applied as ROS tools apply it
        v = np.asarray(m.vertices, dtype=np.float64)
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise InputError(f"{where}: mesh {fname!r} cannot be read ({type(exc).__name__}: {exc})") from None
    if v.ndim != 2 or v.shape[0] == 0 or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: mesh {fname!r} has no usable vertices")
    scale = mesh.scale
    if scale is not None:
        s = np.broadcast_to(np.asarray(scale, dtype=float).reshape(-1), (3,))
        v = v * s
    return v


def capsule_around(points: np.ndarray, margin: float = 1e-9) -> tuple[np.ndarray, np.ndarray, float]:
    """The smallest-volume capsule, among those along one of the points' principal axes (through
    their centroid) with the smallest radius for that axis, that contains every point.

    For axis u, radius R = the largest distance of a point from the axis; the segment [a, b] along
    u is the shortest one within R of every point: a point at axial position t and distance ρ
    needs b >= t - √(R² - ρ²) or a <= t + √(R² - ρ²) when it lies beyond the ends. Since a
    capsule is convex, it then holds the points' convex hull (a mesh's every triangle)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    c = P.mean(axis=0)
    X = P - c
    if P.shape[0] < 2 or float(np.abs(X).max()) == 0.0:
        return c, c.copy(), margin
    _, _, Vt = np.linalg.svd(X, full_matrices=False)
    best = None
    for u in Vt:
        u = u / np.linalg.norm(u)
        t = X @ u
        rho = np.linalg.norm(X - t[:, None] * u, axis=1)
        R = float(rho.max())
        s = np.sqrt(np.maximum(R * R - rho * rho, 0.0))
        b = float(np.max(t - s))
        a = float(np.min(t + s))
        if a > b:                      # short object: one point serves
            a = b = 0.5 * (a + b)
        vol = math.pi * R * R * (b - a) + 4.0 / 3.0 * math.pi * R ** 3
        if best is None or vol < best[0]:
            best = (vol, c + a * u, c + b * u, R)
    assert best is not None                  # Vt has at least one row
    _, p1, p2, R = best
    # pad for rounding: every point must test inside
    R = R * (1 + 1e-9) + margin
    return p1, p2, R


def _drop_contained(shapes: list, sources: list) -> tuple[tuple, tuple]:
    """Drop spheres that another kept shape of the same frame contains (e.g. the end caps that a
    description adds to a cylinder to make it a capsule): fewer shapes, the same occupancy. A
    sphere that sticks out by no more than rounding (1e-9 m) grows its container to hold it."""
    shapes = list(shapes)
    keep = [i for i, s in enumerate(shapes) if s.p1 != s.p2]
    for i, s in enumerate(shapes):
        if s.p1 != s.p2:
            continue
        c = np.asarray(s.p1)
        for k in keep:
            o = shapes[k]
            need = _seg_dist(c, np.asarray(o.p1), np.asarray(o.p2)) + s.radius
            if o.frame == s.frame and need <= o.radius + 1e-9:
                shapes[k] = Capsule(o.link, o.frame, o.p1, o.p2, max(o.radius, need))
                break
        else:
            keep.append(i)
    keep.sort()
    return tuple(shapes[i] for i in keep), tuple(sources[i] for i in keep)


def _seg_dist(p, a, b) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    t = 0.0 if L2 <= 1e-18 else min(max(float((p - a) @ ab) / L2, 0.0), 1.0)
    return float(np.linalg.norm(p - a - t * ab))


#: the LWA 4P as shipped with nmrf (kinematics of ``models/lwa4p.py``, the note's capsules, a tool link)
LWA4P_URDF = Path(__file__).resolve().parent / "data" / "lwa4p.urdf"


def resolve_robot(spec: str, tip_link: str | None = None, default_qdd_max: float = DEFAULT_QDD_MAX):
    """A robot from a built-in name (``lwa4p``) or the path of a URDF file."""
    from .builtin import robot_by_name
    if not spec.lower().endswith(".urdf") and not Path(spec).is_file():
        if tip_link is not None:
            raise InputError(f"tip link {tip_link!r}: only a URDF robot has a choice of tip link")
        return robot_by_name(spec)
    return load_urdf(Path(spec), tip_link=tip_link, default_qdd_max=default_qdd_max)


def default_tool(robot) -> tuple[float, float]:
    """The tool [m] a robot carries unless told otherwise: a URDF's tool link if it has one, else
    the default F/T sensor plus blunt impactor of the LWA 4P (``DEFAULT_TOOL_M``) on the tip link's
    z axis — a tool assumed away would make the occupancy smaller than the robot; ``--tool 0,0``
    says there is none."""
    if isinstance(robot, UrdfArm) and (robot.tool.length > 0 or robot.tool.radius > 0):
        return robot.tool.length, robot.tool.radius
    from .lwa4p import DEFAULT_TOOL_M
    return DEFAULT_TOOL_M


@dataclass(frozen=True)
class MovingMass:
    """The mass of everything a URDF arm moves: every link behind its first moving chain joint."""
    kg: float
    links: tuple[str, ...]        # links whose <inertial> mass is counted
    frames: tuple[str, ...]       # moving links with neither mass nor geometry (frames such as tool0), 0 kg


def moving_mass(arm: UrdfArm) -> MovingMass:
    """Sum of the ``<inertial><mass>`` of every link in the subtree behind the first moving joint
    of ``arm``'s chain (the chain, its flanges and covers, grippers off the chain): ISO/TS 15066's
    moving mass M. A moving link with geometry but no mass is refused: an unknown mass taken as 0
    would make the power-and-force-limiting speed too high."""
    path = Path(arm.source)
    root = _parse_xml(path)
    els = _check_structure(path, root)
    children: dict[str, list[str]] = {}
    for el in els["joints"].values():
        children.setdefault(el.find("parent").get("link"), []).append(el.find("child").get("link"))
    first = next((i for i, j in enumerate(arm.chain) if j.type in MOVING), None)
    if first is None:
        return MovingMass(0.0, (), ())
    stack, order = [arm.chain[first].child], []
    while stack:
        ln = stack.pop()
        order.append(ln)
        stack.extend(reversed(children.get(ln, [])))
    total, counted, frames = 0.0, [], []
    for ln in order:
        el = els["links"][ln]
        m_el = el.find("inertial/mass")
        if m_el is None:
            if el.find("visual") is not None or el.find("collision") is not None:
                raise InputError(f"{_where(path, el)}: {_describe(el)} moves with the arm and has geometry but "
                                 "no <inertial><mass>: its mass is unknown (add it, or give the moving mass)")
            frames.append(ln)
            continue
        m = _number(path, m_el, "value", f"<mass> of {_describe(el)}")
        if m < 0:
            raise InputError(f"{_where(path, m_el)}: <mass> of {_describe(el)} is negative")
        total += m
        counted.append(ln)
    return MovingMass(total, tuple(counted), tuple(frames))
