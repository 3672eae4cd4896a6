"""Serial-chain robot models for product-of-exponentials kinematics (RBOT101 eq. 5.3.15).

A :class:`RobotModel` is the data POE needs: the space-frame screw axes ``S`` (6, n) ``[ω; v]`` at the home
pose (all joints zero), the home pose ``M = T_base_tip(0)``, and the home pose of every link frame in the
chain so that :func:`rbot_kinematics.poe.fk_all` can return all of them.

Frame order: ``frame_names[0]`` is always ``base_frame`` (pose: identity), then every link frame along the
chain in order, ending with ``tip_frame``.  ``frame_joint_count[i]`` is how many joints (from the base) move
frame ``i``: its pose at ``q`` is ``exp([S_1] q_1) ... exp([S_c] q_c) link_frames_home[i]`` with
``c = frame_joint_count[i]``.

Build one with :meth:`RobotModel.from_yaml` (the format is documented in ``rbot_kinematics/data/ur5e.yaml``),
:func:`rbot_kinematics.urdf.model_from_urdf_string` / ``model_from_urdf_file``, or
:func:`rbot_kinematics.loader.load_model` (``"ur5e"``, a ``.urdf`` path or a ``.yaml`` path).  This module
knows nothing of URDF: the importer depends on the model, never the reverse.
"""
from __future__ import annotations

import functools
import pathlib
from dataclasses import dataclass, field, replace
from importlib import resources

import numpy as np

from rbot_geometry import rotations, se3
from rbot_geometry.errors import NotRigidError

from .errors import ModelError

__all__ = ["RobotModel", "JOINT_TYPES", "data_path"]

JOINT_TYPES = ("revolute", "prismatic")


def data_path(name: str) -> pathlib.Path:
    """Path of a file shipped in ``rbot_kinematics/data`` (``ur5e.yaml``, ``ur5e.urdf``)."""
    return pathlib.Path(str(resources.files("rbot_kinematics") / "data" / name))


def _yaml_screw(j: dict, where: str) -> np.ndarray:
    """The (6,) space screw of a YAML joint given by ``screw``, or by ``axis`` (+ ``point`` for revolute)."""
    if "screw" in j:
        s = np.asarray(j["screw"], dtype=float)
        if s.shape != (6,):
            raise ModelError(f"{where}: screw must have 6 numbers, got shape {s.shape}")
        return s
    if "axis" not in j:
        raise ModelError(f"{where}: give either screw or axis (+ point)")
    w = np.asarray(j["axis"], dtype=float)
    if w.shape != (3,) or np.linalg.norm(w) < 1e-12:
        raise ModelError(f"{where}: axis must be a non-zero 3-vector, got {j['axis']}")
    w = w / np.linalg.norm(w)
    if j["type"] != "revolute":
        return np.concatenate([np.zeros(3), w])
    if "point" not in j:
        raise ModelError(f"{where}: a revolute joint given by axis needs a point")
    q = np.asarray(j["point"], dtype=float)
    if q.shape != (3,):
        raise ModelError(f"{where}: point must be a 3-vector, got {j['point']}")
    return np.concatenate([w, -np.cross(w, q)])


def _frozen(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=np.float64, copy=True)
    if arr.shape != shape:
        raise ModelError(f"{name}: expected shape {shape}, got {arr.shape}")
    if np.isnan(arr).any():
        raise ModelError(f"{name}: contains NaN")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A serial chain in product-of-exponentials form (immutable; arrays are read-only copies).

    name:              model name.
    joint_names:       (n,) joint names, base to tip.
    joint_types:       (n,) "revolute" | "prismatic".
    screw_axes:        (6, n) float64, space-frame screw axes ``S_i = [ω; v]`` at home (RBOT101 eq. 5.3.15);
                       revolute: |ω| = 1, v = -ω × q; prismatic: ω = 0, |v| = 1.
    M:                 (4, 4) home pose of ``tip_frame`` in ``base_frame`` (``T_base_tip`` at q = 0).
    frame_names:       (k,) every link frame in chain order; ``frame_names[0] == base_frame``,
                       ``frame_names[-1] == tip_frame``.
    link_frames_home:  (k, 4, 4) home pose of each frame in ``base_frame`` (``[0]`` is the identity).
    frame_joint_count: (k,) number of joints, counted from the base, that move each frame.
    base_frame, tip_frame: names.
    lower, upper:      (n,) joint limits (rad or m; ±inf when unbounded).
    velocity:          (n,) speed limits (rad/s or m/s; inf when unknown).
    """

    name: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    screw_axes: np.ndarray
    M: np.ndarray
    frame_names: tuple[str, ...]
    link_frames_home: np.ndarray
    frame_joint_count: tuple[int, ...]
    base_frame: str
    tip_frame: str
    lower: np.ndarray = field(default=None)
    upper: np.ndarray = field(default=None)
    velocity: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        k = len(self.frame_names)
        set_ = functools.partial(object.__setattr__, self)
        set_("joint_names", tuple(str(s) for s in self.joint_names))
        set_("joint_types", tuple(str(s) for s in self.joint_types))
        set_("frame_names", tuple(str(s) for s in self.frame_names))
        set_("frame_joint_count", tuple(int(c) for c in self.frame_joint_count))
        if len(set(self.joint_names)) != n:
            raise ModelError(f"joint_names: duplicates in {self.joint_names}")
        if len(set(self.frame_names)) != k:
            raise ModelError(f"frame_names: duplicates in {self.frame_names}")
        if len(self.joint_types) != n or any(t not in JOINT_TYPES for t in self.joint_types):
            raise ModelError(f"joint_types: expected {n} of {JOINT_TYPES}, got {self.joint_types}")
        set_("screw_axes", _frozen(self.screw_axes, (6, n), "screw_axes"))
        set_("M", _frozen(self.M, (4, 4), "M"))
        set_("link_frames_home", _frozen(self.link_frames_home, (k, 4, 4), "link_frames_home"))
        for name, default in (("lower", -np.inf), ("upper", np.inf), ("velocity", np.inf)):
            v = getattr(self, name)
            set_(name, _frozen(np.full(n, default) if v is None else v, (n,), name))
        if np.any(self.lower > self.upper):
            bad = [j for j, a, b in zip(self.joint_names, self.lower, self.upper) if a > b]
            raise ModelError(f"lower > upper for joints {bad}")
        if not np.all(np.isfinite(self.screw_axes)):
            raise ModelError("screw_axes: not finite")
        for i, t in enumerate(self.joint_types):
            w, v = self.screw_axes[:3, i], self.screw_axes[3:, i]
            if t == "revolute" and abs(np.linalg.norm(w) - 1.0) > 1e-9:
                raise ModelError(f"joint {self.joint_names[i]!r}: revolute screw axis needs |ω| = 1, "
                                 f"got {np.linalg.norm(w):.6g}")
            if t == "prismatic" and (np.linalg.norm(w) > 1e-12 or abs(np.linalg.norm(v) - 1.0) > 1e-9):
                raise ModelError(f"joint {self.joint_names[i]!r}: prismatic screw axis needs ω = 0, |v| = 1, "
                                 f"got {self.screw_axes[:, i]}")
        if k < 1 or self.frame_names[0] != self.base_frame or self.frame_names[-1] != self.tip_frame:
            raise ModelError(f"frame_names must start with base_frame {self.base_frame!r} and end with tip_frame "
                             f"{self.tip_frame!r}, got {self.frame_names}")
        if len(self.frame_joint_count) != k or list(self.frame_joint_count) != sorted(self.frame_joint_count) \
                or self.frame_joint_count[0] != 0 or self.frame_joint_count[-1] != n or min(self.frame_joint_count) < 0:
            raise ModelError(f"frame_joint_count must be non-decreasing from 0 to {n} over {k} frames, "
                             f"got {self.frame_joint_count}")
        try:
            se3.check_rigid(self.link_frames_home, name="link_frames_home")
        except NotRigidError as exc:
            raise ModelError(f"{exc} (frame {self.frame_names[exc.index[0]]!r})") from None
        if np.abs(self.link_frames_home[0] - np.eye(4)).max() > 1e-12:
            raise ModelError(f"link_frames_home[0] (base frame {self.base_frame!r}) must be the identity")
        if np.abs(self.link_frames_home[-1] - self.M).max() > 1e-12:
            raise ModelError("M must equal link_frames_home[-1] (the tip frame's home pose)")

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @functools.cached_property
    def body_axes(self) -> np.ndarray:
        """(6, n) body-frame screw axes ``B_i = Ad(M⁻¹) S_i`` (for :func:`rbot_kinematics.poe.fk_body`)."""
        B = se3.adjoint(se3.inverse(self.M)) @ self.screw_axes
        B.setflags(write=False)
        return B

    def frame_index(self, name: str) -> int:
        """Index of frame ``name`` in ``frame_names``; raises ModelError listing the known frames."""
        try:
            return self.frame_names.index(name)
        except ValueError:
            raise ModelError(f"frame {name!r} is not in model {self.name!r}; "
                             f"frames: {list(self.frame_names)}") from None

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_yaml(cls, path) -> "RobotModel":
        """Read the YAML model format (documented in ``rbot_kinematics/data/ur5e.yaml``)."""
        import yaml

        p = pathlib.Path(path)
        try:
            doc = yaml.safe_load(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ModelError(f"cannot read YAML model {str(p)!r}: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ModelError(f"YAML model {str(p)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None
        return cls.from_dict(doc, source=str(p))

    @classmethod
    def from_dict(cls, doc, source: str = "<dict>") -> "RobotModel":
        """Build from the parsed YAML mapping (see :meth:`from_yaml`)."""
        if not isinstance(doc, dict):
            raise ModelError(f"{source}: a model is a mapping with name, base_frame, tip_frame, joints, frames")
        missing = [key for key in ("name", "joints", "frames") if key not in doc]
        if missing:
            raise ModelError(f"{source}: missing keys {missing}")
        joints, frames = doc["joints"], doc["frames"]
        if not isinstance(joints, list) or not isinstance(frames, list) or not frames:
            raise ModelError(f"{source}: 'joints' and 'frames' must be lists (frames non-empty)")
        names, types, S, lo, hi, vel = [], [], [], [], [], []
        for idx, j in enumerate(joints):
            where = f"{source}: joints[{idx}]"
            if not isinstance(j, dict) or "name" not in j or "type" not in j:
                raise ModelError(f"{where}: needs name and type")
            jt = j["type"]
            if jt not in JOINT_TYPES:
                raise ModelError(f"{where} ({j['name']}): type must be one of {JOINT_TYPES}, got {jt!r}")
            s = _yaml_screw(j, f"{where} ({j['name']})")
            names.append(j["name"])
            types.append(jt)
            S.append(s)
            lo.append(float(j.get("lower", -np.inf)))
            hi.append(float(j.get("upper", np.inf)))
            vel.append(float(j.get("velocity", np.inf)))
        position = {name: i + 1 for i, name in enumerate(names)}
        fnames, homes, counts = [], [], []
        for idx, f in enumerate(frames):
            where = f"{source}: frames[{idx}]"
            if not isinstance(f, dict) or "name" not in f:
                raise ModelError(f"{where}: needs name")
            after = f.get("after_joint")
            if after is not None and after not in position:
                raise ModelError(f"{where} ({f['name']}): after_joint {after!r} is not a joint of this model")
            xyz = np.asarray(f.get("xyz", [0, 0, 0]), dtype=float)
            rpy = np.asarray(f.get("rpy", [0, 0, 0]), dtype=float)
            if xyz.shape != (3,) or rpy.shape != (3,):
                raise ModelError(f"{where} ({f['name']}): xyz and rpy must be 3-vectors")
            fnames.append(f["name"])
            homes.append(se3.from_rotation_translation(rotations.matrix_from_rpy(rpy), xyz))
            counts.append(0 if after is None else position[after])
        base = doc.get("base_frame", fnames[0])
        tip = doc.get("tip_frame", fnames[-1])
        return cls(
            name=str(doc["name"]),
            joint_names=tuple(names),
            joint_types=tuple(types),
            screw_axes=np.array(S).reshape(len(S), 6).T,
            M=homes[-1],
            frame_names=tuple(fnames),
            link_frames_home=np.array(homes),
            frame_joint_count=tuple(counts),
            base_frame=base,
            tip_frame=tip,
            lower=np.array(lo),
            upper=np.array(hi),
            velocity=np.array(vel),
        )

    # ------------------------------------------------------------------ derived models
    def subchain(self, base_frame: str | None = None, tip_frame: str | None = None) -> "RobotModel":
        """The part of the chain from frame ``base_frame`` to frame ``tip_frame`` (both in ``frame_names``).

        Joints between them are kept; screw axes and home poses are re-expressed in the new base frame
        (``S' = Ad(T_sb⁻¹) S``, ``T' = T_sb⁻¹ T``).  Joints upstream of the new base are dropped.
        """
        b = self.frame_index(base_frame or self.base_frame)
        t = self.frame_index(tip_frame or self.tip_frame)
        if t < b:
            raise ModelError(f"tip frame {self.frame_names[t]!r} comes before base frame "
                             f"{self.frame_names[b]!r} in the chain")
        cb, ct = self.frame_joint_count[b], self.frame_joint_count[t]
        # The new base moves with joints 1..cb; at home its pose is link_frames_home[b], so the screws of the
        # later joints seen from it at home are Ad(T_sb(0)^-1) S (valid for any q of the upstream joints).
        T_bs = se3.inverse(self.link_frames_home[b])
        homes = T_bs @ self.link_frames_home[b : t + 1]
        homes[0] = np.eye(4)
        return RobotModel(
            name=self.name,
            joint_names=self.joint_names[cb:ct],
            joint_types=self.joint_types[cb:ct],
            screw_axes=se3.adjoint(T_bs) @ self.screw_axes[:, cb:ct],
            M=homes[-1],
            frame_names=self.frame_names[b : t + 1],
            link_frames_home=homes,
            frame_joint_count=tuple(c - cb for c in self.frame_joint_count[b : t + 1]),
            base_frame=self.frame_names[b],
            tip_frame=self.frame_names[t],
            lower=self.lower[cb:ct],
            upper=self.upper[cb:ct],
            velocity=self.velocity[cb:ct],
        )

    def with_prefix(self, prefix: str, joints: bool = True) -> "RobotModel":
        """Copy with ``prefix`` prepended to every frame name (and joint name unless ``joints=False``),
        like ur_description's ``tf_prefix``."""
        return replace(
            self,
            frame_names=tuple(prefix + f for f in self.frame_names),
            base_frame=prefix + self.base_frame,
            tip_frame=prefix + self.tip_frame,
            joint_names=tuple(prefix + j for j in self.joint_names) if joints else self.joint_names,
        )
