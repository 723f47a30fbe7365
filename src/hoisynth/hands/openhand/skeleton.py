"""OpenHand's rest skeleton: joint positions, bone radii and anatomical joint frames.

Canonical frame of the RIGHT hand (units: metres), used by every OpenHand array::

    origin  the wrist joint (centre of the radiocarpal joint)
    +x      distal: the fingers point along +x in the rest (flat) pose
    +y      palmar: the palm normal, pointing out of the palm, is +y (the back of the hand faces -y)
    +z      radial: the thumb lies on the +z side

(x, y, z) is a right-handed frame. The left hand is the mirror image through the plane x = 0
(see :func:`~hoisynth.hands.openhand.load_openhand_data`), so its fingers point along -x while
its palm still faces +y and its thumb is still on the +z side.

Proportions are those of an adult right hand: wrist joint to middle fingertip 0.185 m, palm width
about 0.085 m across the metacarpal heads, phalanx lengths following anthropometric ratios
(proximal : middle : distal ~ 1 : 0.62 : 0.5), fingers splayed by a few degrees, thumb
carpometacarpal (CMC) joint on the radial, palmar side of the palm and the thumb rotated about
its own axis so that its pad faces the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoisynth.hands.model_data import MANO_PARENTS, NUM_SKELETON_JOINTS

#: Finger names in the order of ``tip_vertex_ids`` (thumb first, as in MANO's keypoints).
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
#: Skeleton joint ids of each finger's three joints, base to tip (MANO order).
FINGER_JOINTS: dict[str, tuple[int, int, int]] = {
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "pinky": (7, 8, 9),
    "ring": (10, 11, 12),
    "thumb": (13, 14, 15),
}

DISTAL = np.array([1.0, 0.0, 0.0])
PALMAR = np.array([0.0, 1.0, 0.0])
RADIAL = np.array([0.0, 0.0, 1.0])

# Long fingers: MCP joint centre (m), splay angle toward radial (deg), joint-to-joint lengths
# MCP->PIP, PIP->DIP, DIP->fingertip surface (m), and soft-tissue radii at MCP, PIP, DIP and
# near the tip (m).
_LONG_FINGERS: dict[str, tuple[tuple[float, float, float], float, tuple[float, ...], tuple]] = {
    "index": ((0.085, 0.003, 0.0290), 7.0, (0.040, 0.024, 0.021), (0.0098, 0.0089, 0.0079, 0.0071)),
    "middle": (
        (0.090, 0.000, 0.0065),
        1.5,
        (0.045, 0.028, 0.022),
        (0.0100, 0.0091, 0.0081, 0.0073),
    ),
    "ring": (
        (0.085, 0.002, -0.0140),
        -4.0,
        (0.042, 0.027, 0.021),
        (0.0094, 0.0086, 0.0076, 0.0069),
    ),
    "pinky": (
        (0.076, 0.005, -0.0335),
        -10.0,
        (0.033, 0.020, 0.019),
        (0.0084, 0.0076, 0.0068, 0.0062),
    ),
}

# Thumb: CMC joint centre, unnormalised bone directions (metacarpal, proximal, distal), lengths
# CMC->MCP, MCP->IP, IP->tip surface, radii at CMC, MCP, IP, tip, and the direction the thumb
# pad faces (ulnar-palmar: the thumb is pronated so its pad looks at the index finger).
_THUMB_CMC = (0.021, 0.013, 0.021)
_THUMB_DIRS = ((0.76, 0.24, 0.60), (0.86, 0.15, 0.48), (0.92, 0.10, 0.38))
_THUMB_LENGTHS = (0.046, 0.032, 0.029)
_THUMB_RADII = (0.0125, 0.0100, 0.0090, 0.0078)
_THUMB_PAD = (0.0, 0.65, -0.76)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@dataclass
class Skeleton:
    """The designed rest skeleton of the right hand.

    Attributes:
        joints: (16, 3) rest joint centres in MANO's joint order (m).
        tips: (5, 3) fingertip surface points, thumb..pinky (m).
        radii: (16, 2) soft-tissue radius at the start and end of the bone that each joint moves
            (m); row 0 (the wrist/palm) is unused.
        pad_dirs: (16, 3) unit direction the palmar (pad) side of each bone faces.
        frames: (16, 3, 3) anatomical frame of each joint; rows are the flexion axis, the
            abduction axis and the twist (bone) axis, in the canonical frame. A positive rotation
            about the flexion axis curls the bone toward its pad side; a positive rotation about
            the abduction axis moves it toward the thumb (radial side) for the long fingers.
        parents: (16,) MANO parent of each joint.
    """

    joints: np.ndarray
    tips: np.ndarray
    radii: np.ndarray
    pad_dirs: np.ndarray
    frames: np.ndarray
    parents: np.ndarray

    def child_point(self, j: int) -> np.ndarray:
        """(3,) end of the bone moved by joint ``j`` (next joint, or the fingertip)."""
        children = [c for c, p in enumerate(self.parents) if p == j]
        if children:
            return self.joints[children[0]]
        finger = next(f for f, ids in FINGER_JOINTS.items() if ids[2] == j)
        return self.tips[FINGERS.index(finger)]


def _frame(bone_dir: np.ndarray, pad_dir: np.ndarray) -> np.ndarray:
    """Rows (flexion axis, abduction axis, twist axis) for a bone and the side it curls to."""
    d = _unit(bone_dir)
    flex = _unit(np.cross(d, pad_dir))
    abd = np.cross(d, flex)  # rotation about it moves d toward -pad x d, i.e. radially
    return np.stack([flex, abd, d])


def build_skeleton() -> Skeleton:
    """The rest skeleton of OpenHand's right hand (deterministic, no inputs)."""
    joints = np.zeros((NUM_SKELETON_JOINTS, 3))
    tips = np.zeros((5, 3))
    radii = np.zeros((NUM_SKELETON_JOINTS, 2))
    pad = np.tile(PALMAR, (NUM_SKELETON_JOINTS, 1))
    frames = np.tile(np.eye(3), (NUM_SKELETON_JOINTS, 1, 1))
    for name, (mcp, splay, lengths, rad) in _LONG_FINGERS.items():
        a = np.deg2rad(splay)
        d = np.array([np.cos(a), 0.0, np.sin(a)])
        ids = FINGER_JOINTS[name]
        p = np.array(mcp)
        for k, j in enumerate(ids):
            joints[j] = p
            radii[j] = (rad[k], rad[k + 1])
            frames[j] = _frame(d, PALMAR)
            p = p + lengths[k] * d
        tips[FINGERS.index(name)] = p
    thumb_pad = np.array(_THUMB_PAD)
    p = np.array(_THUMB_CMC)
    for k, j in enumerate(FINGER_JOINTS["thumb"]):
        d = _unit(np.array(_THUMB_DIRS[k]))
        pj = _unit(thumb_pad - thumb_pad.dot(d) * d)
        joints[j] = p
        radii[j] = (_THUMB_RADII[k], _THUMB_RADII[k + 1])
        pad[j] = pj
        frames[j] = _frame(d, pj)
        p = p + _THUMB_LENGTHS[k] * d
    tips[0] = p
    return Skeleton(
        joints=joints,
        tips=tips,
        radii=radii,
        pad_dirs=pad,
        frames=frames,
        parents=np.asarray(MANO_PARENTS, dtype=np.int64),
    )


@dataclass(frozen=True)
class PalmFrame:
    """Where the palm is in the rest pose of one side (canonical frame, metres).

    Attributes:
        center: (3,) a point on the palmar skin at the centre of the palm.
        normal: (3,) unit palm normal, pointing out of the palm.
        finger_dir: (3,) unit direction the (straight) fingers point.
        thumb_dir: (3,) unit direction from the palm toward the thumb side.
    """

    center: np.ndarray
    normal: np.ndarray
    finger_dir: np.ndarray
    thumb_dir: np.ndarray


#: Palmar skin point at the palm centre of the right hand (between the thenar and hypothenar).
PALM_CENTER_RIGHT = np.array([0.050, 0.0175, 0.000])


def palm_frame(side: str = "right") -> PalmFrame:
    """The rest-pose palm frame of ``side``; the left hand mirrors x (see module docstring)."""
    c = PALM_CENTER_RIGHT.copy()
    f = DISTAL.copy()
    if side == "left":
        c[0] = -c[0]
        f = -f
    elif side != "right":
        from hoisynth.errors import HoisynthError

        raise HoisynthError(f"unknown hand side {side!r}; use 'right' or 'left'")
    return PalmFrame(center=c, normal=PALMAR.copy(), finger_dir=f, thumb_dir=RADIAL.copy())
