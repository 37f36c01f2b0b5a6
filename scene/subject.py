"""The person the drone follows: who they are (`SubjectSpec`), where they are and how they
hold themselves (`SubjectPose`), and an articulated body of simple primitives
(scene/primitives.py) posed by forward kinematics (`body`), whose head centre is the ground
truth the CNN is scored on (`head_pose`).

Frames (docs/design.md): ``world`` is right-handed, z up, origin on the floor below the drone's
take-off point. The subject's own frame has its origin on the floor straight below the
pelvis centre, x along the facing direction, y to the subject's left, z up; a `SubjectPose`
places it in ``world`` by a floor position and a yaw. The torso stays upright in every
posture, so the head centre is always straight above that origin. Lengths in metres, angles
in radians, colours linear RGB in 0..1 (the mono camera renderer converts them to grey).

Posture blends standing (0) into a two-knee kneel (1): both knees and shins rest on the
floor, feet stretched back with their tops on the floor, torso upright, seat lowered
partly toward the heels (`SubjectSpec.kneel_thigh_lean_rad`). The lowest point of the legs
always rests on the floor, so every intermediate posture is supported and nothing ever
goes below z = 0, and the head only ever goes down. Simplification: the pelvis, not the
feet, stays over the floor position, so knees and feet slide a little along the floor
while kneeling; no gait either, a walking subject glides.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

from scene.primitives import RGB, Body, Box, Capsule, Ellipsoid
from scene.truth import Quat, Vec3

# Segment lengths and landmark heights as fractions of stature H, from Drillis & Contini
# (1966), "Body segment parameters", Rep. 1166-03, New York University, as drawn in
# D. A. Winter, "Biomechanics and Motor Control of Human Movement", 4th ed. (2009), Fig. 4.1.
# They chain exactly: hip height 0.530 = thigh 0.245 + shank 0.246 + ankle height 0.039.
HEAD_HEIGHT = 0.130      # vertex to chin
SHOULDER_HEIGHT = 0.818  # shoulder joint above the floor, standing
HIP_HEIGHT = 0.530       # hip joint (greater trochanter) above the floor, standing
ANKLE_HEIGHT = 0.039     # ankle joint above the floor, standing
UPPER_ARM = 0.186        # shoulder to elbow
FOREARM = 0.146          # elbow to wrist
HAND = 0.108             # wrist to fingertip
THIGH = 0.245            # hip to knee
SHANK = 0.246            # knee to ankle
FOOT_LENGTH = 0.152
FOOT_WIDTH = 0.055
SHOULDER_WIDTH = 0.259
HIP_WIDTH = 0.191

# Not in Drillis & Contini: rounded typical adult values (the order of ANSUR II means,
# Gordon et al. 2014) divided by a 1.75 m stature. Widths, depths and limb radii are
# multiplied by `SubjectSpec.build`; lengths and the head are not.
HEAD_LENGTH = 0.113      # glabella to back of the head (semi-axis x = half of it)
HEAD_BREADTH = 0.089     # side to side (semi-axis y = half of it)
TRUNK_DEPTH = 0.120      # chest and pelvis front to back
NECK_RADIUS = 0.032
UPPER_ARM_RADII = (0.025, 0.021)   # at shoulder, at elbow
FOREARM_RADII = (0.021, 0.016)     # at elbow, at wrist
HAND_RADII = (0.016, 0.012)        # at wrist, at fingertip
THIGH_RADII = (0.045, 0.030)       # at hip, at knee
SHANK_RADII = (0.030, 0.020)       # at knee, at ankle
HEEL_FRACTION = 0.2      # of the foot length behind the ankle joint (calcaneus)

# Modelling choices for the primitives (fractions of H), not measurements.
PELVIS_BELOW_HIP = 0.050  # pelvis box bottom below the hip joints
PELVIS_ABOVE_HIP = 0.070  # pelvis box top above the hip joints
TORSO_ABOVE_SHOULDER = 0.015  # top of the trunk (trapezius) above the shoulder joints
TORSO_PELVIS_OVERLAP = 0.020  # torso box reaches this far into the pelvis box: no gap
HAIR_OFFSET = (-0.012, 0.0, 0.006)  # hair ellipsoid centre from the head centre (back, up)
HAIR_SCALE = (1.02, 1.04, 0.96)     # hair semi-axes over head semi-axes
# Face and shirt front: what tells the front from the back at the camera's resolution (a
# head 1.3 m away is ~16 px high). Eyes and brows as one dark band across the upper face,
# a nose, and a contrasting panel on the shirt's front (a print, an open jacket), each in
# the head's or the torso's own frame, as fractions of the head semi-axes or torso size.
EYES_CENTRE = (0.80, 0.0, 0.22)     # of the head semi-axes (x forward, z up)
EYES_RADII = (0.30, 0.72, 0.16)
NOSE_CENTRE = (0.92, 0.0, -0.12)
NOSE_RADII = (0.22, 0.16, 0.26)
FRONT_PANEL_WIDTH = 0.55            # of the torso width
FRONT_PANEL_HEIGHT = 0.70           # of the torso height, centred a little above its middle
FRONT_PANEL_RAISE = 0.08            # of the torso height
FRONT_PANEL_DEPTH = 0.006           # of H: proud of the chest

# Arm pose (rad about the subject's +y, negative = forward): relaxed standing arms hang
# with a slight elbow bend; kneeling, the hands come forward to rest over the thighs.
# Standing, the forearms come forward too (hands held in front, as a person does who
# watches a drone), so that the arms also tell the front from the back from the side.
UPPER_ARM_SWING = (math.radians(-5.0), math.radians(-15.0))  # standing, kneeling
FOREARM_SWING = (math.radians(-40.0), math.radians(-60.0))
# Posture at which the knees reach the floor (the kneel's first phase, see _leg_rotations).
KNEES_DOWN_POSTURE = 0.75


@dataclass(frozen=True, slots=True)
class SubjectSpec:
    """Identity of a subject: size, build and look. Immutable and hashable."""

    id: int
    height_m: float                 # stature, floor to vertex, standing
    skin_rgb: RGB                   # face, neck, hands
    hair_rgb: RGB
    shirt_rgb: RGB                  # torso and upper arms
    sleeve_rgb: RGB                 # forearms (= skin_rgb for short sleeves)
    trousers_rgb: RGB               # pelvis and legs
    shoes_rgb: RGB
    #: The shirt's front panel; None = the shirt's colour contrasted (`contrast_rgb`).
    front_rgb: RGB | None = None
    build: float = 1.0              # scales widths, depths, limb radii; 1 = average
    # Kneeling style: how far the thighs lean back from vertical, seat toward the heels.
    # 0 is a tall kneel (head drops 0.285·H − knee radius, about 0.45 m at 1.75 m); 40°
    # drops it by about 0.31·H, 0.50–0.59 m for the built-ins, as the brief asks.
    kneel_thigh_lean_rad: float = math.radians(40.0)

    def __post_init__(self) -> None:
        if not 1.0 <= self.height_m <= 2.3:
            raise ValueError(f"height_m must be in [1.0, 2.3] m, got {self.height_m}")
        if not 0.7 <= self.build <= 1.4:
            raise ValueError(f"build must be in [0.7, 1.4], got {self.build}")
        if not 0.0 <= self.kneel_thigh_lean_rad <= math.radians(60.0):
            raise ValueError("kneel_thigh_lean_rad must be in [0, 60°], "
                             f"got {self.kneel_thigh_lean_rad}")
        for name in ("skin_rgb", "hair_rgb", "shirt_rgb", "sleeve_rgb", "trousers_rgb",
                     "shoes_rgb", "front_rgb"):
            rgb = getattr(self, name)
            if rgb is None and name == "front_rgb":
                continue
            if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
                raise ValueError(f"{name} must be three values in [0, 1], got {rgb}")


_BUILTIN_SUBJECTS: dict[int, SubjectSpec] = {
    s.id: s
    for s in (
        SubjectSpec(id=1, height_m=1.60, build=0.95, skin_rgb=(0.87, 0.70, 0.58),
                    hair_rgb=(0.55, 0.38, 0.20), shirt_rgb=(0.80, 0.15, 0.15),
                    sleeve_rgb=(0.87, 0.70, 0.58), trousers_rgb=(0.15, 0.20, 0.45),
                    shoes_rgb=(0.90, 0.90, 0.90)),
        SubjectSpec(id=2, height_m=1.75, build=1.0, skin_rgb=(0.62, 0.45, 0.33),
                    hair_rgb=(0.08, 0.06, 0.05), shirt_rgb=(0.85, 0.85, 0.80),
                    sleeve_rgb=(0.85, 0.85, 0.80), trousers_rgb=(0.10, 0.10, 0.12),
                    shoes_rgb=(0.25, 0.15, 0.10)),
        SubjectSpec(id=3, height_m=1.90, build=1.05, skin_rgb=(0.40, 0.27, 0.18),
                    hair_rgb=(0.12, 0.10, 0.09), shirt_rgb=(0.20, 0.45, 0.25),
                    sleeve_rgb=(0.20, 0.45, 0.25), trousers_rgb=(0.55, 0.50, 0.40),
                    shoes_rgb=(0.05, 0.05, 0.05)),
    )
}
BUILTIN_SUBJECT_IDS: tuple[int, ...] = tuple(sorted(_BUILTIN_SUBJECTS))


def contrast_rgb(rgb: RGB) -> RGB:
    """A colour that stands out against `rgb` in a mono camera: half as bright for a light
    colour, halfway to white for a dark one (the split at a mean of 0.45)."""
    if sum(rgb) / 3 > 0.45:
        return tuple(0.5 * c for c in rgb)
    return tuple(0.5 + 0.5 * c for c in rgb)


def builtin_subject(subject_id: int) -> SubjectSpec:
    """The built-in subject with this id (1: 1.60 m, 2: 1.75 m, 3: 1.90 m)."""
    try:
        return _BUILTIN_SUBJECTS[subject_id]
    except KeyError:
        raise KeyError(f"unknown subject id {subject_id!r}; built-in ids are "
                       f"{', '.join(map(str, BUILTIN_SUBJECT_IDS))}") from None


@dataclass(frozen=True, slots=True)
class SubjectPose:
    """Where the subject is: floor point below the pelvis (world, m), facing yaw (rad,
    world, from +x toward +y) and posture (0 = standing, 1 = kneeling)."""

    x_m: float
    y_m: float
    yaw_rad: float
    posture: float



def _swing(angle: float, length: float) -> tuple[float, float]:
    """(x, z) of a segment of this length that hangs straight down at rest, turned by
    `angle` about the subject's +y (positive turns down into backward)."""
    return -length * math.sin(angle), -length * math.cos(angle)


def _pitch_quat(angle: float) -> Quat:
    """Rotation by `angle` about the subject's +y (positive turns forward into down)."""
    return (math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0)


def _shank_rot_on_floor(foot_rot: float, r_knee: float, r_ankle: float, shank_len: float,
                        heel: float, toe: float, below: float, above: float) -> float:
    """Shank rotation that, with the knee on the floor, also rests on the floor the foot
    turned by `foot_rot` (or the ankle, whichever reaches lower)."""
    s, c = math.sin(foot_rot), math.cos(foot_rot)
    drop = max(r_ankle, *(fx * s - fz * c for fx in (-heel, toe) for fz in (-below, above)))
    return math.pi / 2 + math.asin((drop - r_knee) / shank_len)


def _leg_rotations(p: float, lean: float, r_knee: float, r_ankle: float, shank_len: float,
                   heel: float, toe: float, below: float, above: float
                   ) -> tuple[float, float, float]:
    """Sagittal rotations of thigh, shank and foot from standing (rad, see `_swing` and
    `_pitch_quat`) at posture p. Two phases, each linear in p, so that the head only ever
    goes down and the body is always held up by the floor. First the person drops onto the
    knees, thighs vertical, ending on tucked toes (feet vertical; they turn as u², heels
    lifting late, because turning them sooner would lift the body onto tiptoe). Then the
    feet stretch back flat, soles up, the thighs lean back by `lean` and the shins settle
    on the floor, knee and foot both touching it throughout."""
    if p <= KNEES_DOWN_POSTURE:
        u = p / KNEES_DOWN_POSTURE
        shank = _shank_rot_on_floor(math.pi / 2, r_knee, r_ankle, shank_len, heel, toe,
                                    below, above)
        return 0.0, u * shank, u * u * math.pi / 2
    u = (p - KNEES_DOWN_POSTURE) / (1 - KNEES_DOWN_POSTURE)
    foot = math.pi / 2 * (1 + u)
    return (-u * lean,
            _shank_rot_on_floor(foot, r_knee, r_ankle, shank_len, heel, toe, below, above),
            foot)


def _face_part(name: str, head_z: float, head_radii: Vec3, centre: Vec3, radii: Vec3,
               rgb: RGB) -> tuple:
    """An ellipsoid on the face, placed and sized in head semi-axes (subject frame)."""
    return (name, (centre[0] * head_radii[0], centre[1] * head_radii[1],
                   head_z + centre[2] * head_radii[2]),
            tuple(r * a for r, a in zip(radii, head_radii)), (1.0, 0.0, 0.0, 0.0), rgb)


# The cached, posture-only body stores each part as a plain tuple in its dataclass's field
# order: building tuples is several times cheaper than frozen dataclasses, and `body`
# builds the dataclasses once anyway, in world.
_CapsuleFields = tuple[str, Vec3, Vec3, float, float, RGB]
_BoxFields = tuple[str, Vec3, Vec3, Quat, RGB]
_EllipsoidFields = tuple[str, Vec3, Vec3, Quat, RGB]


@dataclass(frozen=True, slots=True)
class _LocalBody:
    """The body in the subject's own frame (see the module docstring)."""

    ellipsoids: tuple[_EllipsoidFields, ...]
    boxes: tuple[_BoxFields, ...]
    capsules: tuple[_CapsuleFields, ...]
    head_z: float   # head centre height above the floor (m)


@dataclass(frozen=True, slots=True)
class _Legs:
    """The leg chain of one posture in the subject's frame: radii (m), the knee and ankle
    from the hip (x forward, z up; m), the foot box, and the hip height that rests the
    lowest point of the legs on the floor."""

    r_hip: float
    r_knee: float
    r_ankle: float
    knee: tuple[float, float]
    ankle: tuple[float, float]
    hip_z: float
    foot_centre: tuple[float, float]
    foot_size: tuple[float, float]   # (heel to toe, sole to top)
    foot_rot: float


def _legs(spec: SubjectSpec, p: float) -> _Legs:
    h, b = spec.height_m, spec.build
    r_hip, r_knee = THIGH_RADII[0] * h * b, THIGH_RADII[1] * h * b
    r_ankle = SHANK_RADII[1] * h * b
    thigh_len, shank_len = THIGH * h, SHANK * h

    heel, toe = HEEL_FRACTION * FOOT_LENGTH * h, (1 - HEEL_FRACTION) * FOOT_LENGTH * h
    # Foot box in its own frame (x heel→toe, z up at rest): from the sole, ANKLE_HEIGHT
    # below the ankle, to r_ankle above it, so that kneeling its top lies on the floor.
    below, above = ANKLE_HEIGHT * h, r_ankle
    thigh_rot, shank_rot, foot_rot = _leg_rotations(
        p, spec.kneel_thigh_lean_rad, r_knee, r_ankle, shank_len, heel, toe, below, above)
    kx, kz = _swing(thigh_rot, thigh_len)             # knee from hip
    sx, sz = _swing(shank_rot, shank_len)
    ax, az = kx + sx, kz + sz                         # ankle from hip
    cf, sf = math.cos(foot_rot), math.sin(foot_rot)

    def foot_point(fx: float, fz: float) -> tuple[float, float]:
        return ax + fx * cf + fz * sf, az - fx * sf + fz * cf

    corners_z = [foot_point(fx, fz)[1] for fx in (-heel, toe) for fz in (-below, above)]
    # Rest the lowest point of the legs on the floor: that sets the hip height.
    hip_z = -min(-r_hip, kz - r_knee, az - r_ankle, *corners_z)
    return _Legs(r_hip, r_knee, r_ankle, (kx, kz), (ax, az), hip_z,
                 foot_point((toe - heel) / 2, (above - below) / 2), (heel + toe, above + below),
                 foot_rot)


def _trunk(spec: SubjectSpec, hip_z: float, shoulder_y: float, r_shoulder: float,
           torso_top: float, torso_bottom: float) -> list[_BoxFields]:
    """Torso, pelvis and the shirt's front panel (which tells the front from the back)."""
    h, b = spec.height_m, spec.build
    boxes: list[_BoxFields] = [
        ("torso", (0.0, 0.0, (torso_top + torso_bottom) / 2),
         (TRUNK_DEPTH * h * b, 2 * (shoulder_y - r_shoulder), torso_top - torso_bottom),
         (1.0, 0.0, 0.0, 0.0), spec.shirt_rgb),
        ("pelvis", (0.0, 0.0, hip_z + (PELVIS_ABOVE_HIP - PELVIS_BELOW_HIP) * h / 2),
         (TRUNK_DEPTH * h * b, HIP_WIDTH * h * b, (PELVIS_ABOVE_HIP + PELVIS_BELOW_HIP) * h),
         (1.0, 0.0, 0.0, 0.0), spec.trousers_rgb),
    ]
    torso_h = torso_top - torso_bottom
    panel_depth = FRONT_PANEL_DEPTH * h
    boxes.append((
        "shirt_front",
        (TRUNK_DEPTH * h * b / 2 + panel_depth / 2, 0.0,
         (torso_top + torso_bottom) / 2 + FRONT_PANEL_RAISE * torso_h),
        (panel_depth, FRONT_PANEL_WIDTH * 2 * (shoulder_y - r_shoulder),
         FRONT_PANEL_HEIGHT * torso_h),
        (1.0, 0.0, 0.0, 0.0),
        spec.front_rgb if spec.front_rgb is not None else contrast_rgb(spec.shirt_rgb)))
    return boxes


def _head_parts(spec: SubjectSpec, head_z: float) -> tuple[_EllipsoidFields, ...]:
    h = spec.height_m
    head_radii = (HEAD_LENGTH * h / 2, HEAD_BREADTH * h / 2, HEAD_HEIGHT * h / 2)
    return (
        ("head", (0.0, 0.0, head_z), head_radii, (1.0, 0.0, 0.0, 0.0), spec.skin_rgb),
        # Hair: a slightly larger ellipsoid set back and up, so the face shows from the
        # front and the back of the head looks different, which the CNN needs for phi.
        ("hair", (HAIR_OFFSET[0] * h, 0.0, head_z + HAIR_OFFSET[2] * h),
         (head_radii[0] * HAIR_SCALE[0], head_radii[1] * HAIR_SCALE[1],
          head_radii[2] * HAIR_SCALE[2]),
         (1.0, 0.0, 0.0, 0.0), spec.hair_rgb),
        _face_part("eyes", head_z, head_radii, EYES_CENTRE, EYES_RADII,
                   tuple(0.35 * c for c in spec.hair_rgb)),
        _face_part("nose", head_z, head_radii, NOSE_CENTRE, NOSE_RADII, spec.skin_rgb),
    )


@functools.lru_cache(maxsize=1024)
def _local_body(spec: SubjectSpec, posture: float) -> _LocalBody:
    """The body in the subject's own frame for one posture. Cached: a flight sees few
    distinct postures (one while standing, one per frame while kneeling)."""
    if not 0.0 <= posture <= 1.0:
        raise ValueError(f"posture must be in [0, 1], got {posture}")
    h, b, p = spec.height_m, spec.build, posture
    legs = _legs(spec, p)
    hip_z, (kx, kz), (ax, az) = legs.hip_z, legs.knee, legs.ankle
    hip_y = HIP_WIDTH * h * b / 2 - legs.r_hip        # thighs flush with the pelvis sides
    r_shoulder = UPPER_ARM_RADII[0] * h * b
    shoulder_y = SHOULDER_WIDTH * h * b / 2 - r_shoulder
    shoulder_z = hip_z + (SHOULDER_HEIGHT - HIP_HEIGHT) * h
    torso_top = shoulder_z + TORSO_ABOVE_SHOULDER * h
    torso_bottom = hip_z + (PELVIS_ABOVE_HIP - TORSO_PELVIS_OVERLAP) * h
    head_z = hip_z + (1 - HEAD_HEIGHT / 2 - HIP_HEIGHT) * h

    ua_rot = UPPER_ARM_SWING[0] + p * (UPPER_ARM_SWING[1] - UPPER_ARM_SWING[0])
    fa_rot = FOREARM_SWING[0] + p * (FOREARM_SWING[1] - FOREARM_SWING[0])
    ex, ez = _swing(ua_rot, UPPER_ARM * h)
    wx, wz = _swing(fa_rot, FOREARM * h)
    tx, tz = _swing(fa_rot, HAND * h)                 # hand in line with the forearm

    capsules: list[_CapsuleFields] = [
        ("neck", (0.0, 0.0, torso_top), (0.0, 0.0, head_z),
         NECK_RADIUS * h * b, NECK_RADIUS * h * b, spec.skin_rgb)]
    boxes = _trunk(spec, hip_z, shoulder_y, r_shoulder, torso_top, torso_bottom)
    foot_q = _pitch_quat(legs.foot_rot)
    foot_cx, foot_cz = legs.foot_centre
    for side, sign in (("l", 1.0), ("r", -1.0)):
        y_leg, y_arm = sign * hip_y, sign * shoulder_y
        hip = (0.0, y_leg, hip_z)
        knee = (kx, y_leg, hip_z + kz)
        ankle = (ax, y_leg, hip_z + az)
        shoulder = (0.0, y_arm, shoulder_z)
        elbow = (ex, y_arm, shoulder_z + ez)
        wrist = (ex + wx, y_arm, shoulder_z + ez + wz)
        tip = (ex + wx + tx, y_arm, shoulder_z + ez + wz + tz)
        capsules += [
            (f"thigh_{side}", hip, knee, legs.r_hip, legs.r_knee, spec.trousers_rgb),
            (f"shank_{side}", knee, ankle, legs.r_knee, legs.r_ankle, spec.trousers_rgb),
            (f"upper_arm_{side}", shoulder, elbow, r_shoulder, UPPER_ARM_RADII[1] * h * b,
             spec.shirt_rgb),
            (f"forearm_{side}", elbow, wrist, FOREARM_RADII[0] * h * b,
             FOREARM_RADII[1] * h * b, spec.sleeve_rgb),
            (f"hand_{side}", wrist, tip, HAND_RADII[0] * h * b, HAND_RADII[1] * h * b,
             spec.skin_rgb),
        ]
        boxes.append((f"foot_{side}", (foot_cx, y_leg, hip_z + foot_cz),
                      (legs.foot_size[0], FOOT_WIDTH * h, legs.foot_size[1]), foot_q,
                      spec.shoes_rgb))
    return _LocalBody(_head_parts(spec, head_z), tuple(boxes), tuple(capsules), head_z)


# The bodies posed last, by the spec's identity (hashing a spec by value costs more than
# the lookup saves; each entry holds its spec, which keeps the id unique) and the pose's
# exact bits (float equality would take −0.0 for 0.0): a subject holding still gets the
# same Body object frame after frame, which is what the renderer's per-body cache keys on.
_POSE_BITS = struct.Struct("4d")
_POSED: dict[tuple[int, bytes], tuple[SubjectSpec, Body]] = {}
_POSED_MAX = 64


def body(spec: SubjectSpec, pose: SubjectPose) -> Body:
    """The subject's body posed in world: local geometry for the posture, turned by the
    facing yaw about the vertical and moved to the floor position. The same spec object
    and pose give the same (immutable) Body object while it is among the last few posed."""
    fields = (pose.x_m, pose.y_m, pose.yaw_rad, pose.posture)
    if not all(type(v) is float for v in fields):
        return _pose_body(spec, pose)   # the key is a float's bits: 0 would pass for 0.0
    key = (id(spec), _POSE_BITS.pack(*fields))
    hit = _POSED.get(key)
    if hit is not None:
        return hit[1]
    if len(_POSED) >= _POSED_MAX:
        _POSED.clear()
    posed = _pose_body(spec, pose)
    _POSED[key] = (spec, posed)
    return posed


def _pose_body(spec: SubjectSpec, pose: SubjectPose) -> Body:
    """`body`, computed."""
    local = _local_body(spec, pose.posture)
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    qw, qz = math.cos(pose.yaw_rad / 2), math.sin(pose.yaw_rad / 2)
    x0, y0 = pose.x_m, pose.y_m

    def pt(v: Vec3) -> Vec3:
        return (x0 + c * v[0] - s * v[1], y0 + s * v[0] + c * v[1], v[2])

    def rot(q: Quat) -> Quat:  # yaw quaternion ⊗ q
        return (qw * q[0] - qz * q[3], qw * q[1] - qz * q[2], qw * q[2] + qz * q[1],
                qw * q[3] + qz * q[0])

    # List comprehensions: this runs every camera frame, and they are faster than
    # generator expressions here.
    return Body(
        tuple([Ellipsoid(name, pt(centre), radii, rot(q), rgb)
               for name, centre, radii, q, rgb in local.ellipsoids]),
        tuple([Box(name, pt(centre), size, rot(q), rgb)
               for name, centre, size, q, rgb in local.boxes]),
        tuple([Capsule(name, pt(a), pt(b), ra, rb, rgb)
               for name, a, b, ra, rb, rgb in local.capsules]),
        (x0, y0, local.head_z),
        pose.yaw_rad,
    )


def head_pose(spec: SubjectSpec, pose: SubjectPose) -> tuple[Vec3, float]:
    """Head centre (world, m) and facing yaw (world, rad): the CNN's ground truth."""
    return (pose.x_m, pose.y_m, _local_body(spec, pose.posture).head_z), pose.yaw_rad
