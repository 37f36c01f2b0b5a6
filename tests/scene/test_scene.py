"""Room, subject body, behaviours and the scene description, against hand-computed answers."""

import itertools
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from scene.behaviour import Behaviour, BehaviourError, builtin_behaviour
from scene.primitives import Body
from scene.room import SURFACE_NAMES, Room
from scene.rotation import quat_to_matrix
from scene.snapshot import scene_at
from scene.subject import (
    BUILTIN_SUBJECT_IDS,
    SubjectPose,
    body,
    builtin_subject,
    head_pose,
)
from sitl.scene_markers import scene_update

POSTURES = [i / 20 for i in range(21)]
SUBJECTS = [builtin_subject(i) for i in BUILTIN_SUBJECT_IDS]


def _kf(t, x=6.0, y=0.0, yaw=math.pi, posture=0.0):
    return {"t": t, "x": x, "y": y, "yaw": yaw, "posture": posture}


def _close(a, b, tol=1e-9):
    return all(abs(p - q) <= tol for p, q in zip(a, b, strict=True))


def _lowest_z(b: Body) -> float:
    """Lowest point of every primitive: capsule end spheres (a tapered capsule is their
    hull), box corners, ellipsoid support along −z."""
    zs = [min(k.a[2] - k.radius_a, k.b[2] - k.radius_b) for k in b.capsules]
    zs += [c[2] for o in b.boxes for c in o.corners()]
    for e in b.ellipsoids:
        r = quat_to_matrix(e.orientation)
        zs.append(e.centre[2] - math.sqrt(sum((r[2][i] * e.radii[i]) ** 2 for i in range(3))))
    return min(zs)


def _in_box(box, p, tol=1e-9):
    r = quat_to_matrix(box.orientation)
    d = [p[i] - box.centre[i] for i in range(3)]
    local = [sum(r[i][j] * d[i] for i in range(3)) for j in range(3)]  # Rᵀ·d
    return all(abs(local[j]) <= box.size[j] / 2 + tol for j in range(3))


# ---- subjects ---------------------------------------------------------------------------

@pytest.mark.parametrize("sid, stature, head_z", [(1, 1.60, 1.496), (2, 1.75, 1.63625),
                                                  (3, 1.90, 1.7765)])
def test_standing_head_centre_is_stature_minus_half_head_height(sid, stature, head_z):
    # Drillis & Contini: head (vertex to chin) is 0.130 H, so its centre is at 0.935 H.
    s = builtin_subject(sid)
    assert s.height_m == stature
    (x, y, z), yaw = head_pose(s, SubjectPose(6.0, 0.5, 2.0, 0.0))
    assert (x, y, yaw) == (6.0, 0.5, 2.0)
    assert z == pytest.approx(head_z, abs=1e-9)
    head = body(s, SubjectPose(6.0, 0.5, 2.0, 0.0)).ellipsoids[0]
    assert head.name == "head" and head.centre[2] + head.radii[2] == pytest.approx(stature)


def test_builtin_subjects_differ_and_unknown_id_is_a_clear_error():
    assert len({(s.height_m, s.shirt_rgb, s.skin_rgb) for s in SUBJECTS}) == 3
    with pytest.raises(KeyError, match=r"unknown subject id 7.*1, 2, 3"):
        builtin_subject(7)


@pytest.mark.parametrize("spec", SUBJECTS, ids=lambda s: f"subject{s.id}")
@pytest.mark.parametrize("yaw", [0.0, 1.0, math.pi, -2.5])
def test_body_parts_are_connected_in_every_posture(spec, yaw):
    for p in POSTURES:
        b = body(spec, SubjectPose(5.0, -1.0, yaw, p))
        caps = {k.name: k for k in b.capsules}
        boxes = {o.name: o for o in b.boxes}
        for side in "lr":
            chain = [caps[f"{n}_{side}"] for n in ("thigh", "shank")]
            chain2 = [caps[f"{n}_{side}"] for n in ("upper_arm", "forearm", "hand")]
            for c in (chain, chain2):
                for prox, dist in itertools.pairwise(c):
                    assert _close(prox.b, dist.a) and prox.radius_b == dist.radius_a
            assert _in_box(boxes["pelvis"], caps[f"thigh_{side}"].a)
            assert _in_box(boxes[f"foot_{side}"], caps[f"shank_{side}"].b)
            # The shoulder sphere of the upper arm touches the side of the torso.
            sh = caps[f"upper_arm_{side}"]
            torso = boxes["torso"]
            gap = math.dist(sh.a[:2], torso.centre[:2]) - torso.size[1] / 2
            assert gap == pytest.approx(sh.radius_a, abs=1e-9)
        neck = caps["neck"]
        torso = boxes["torso"]
        assert _close(neck.a, (torso.centre[0], torso.centre[1],
                               torso.centre[2] + torso.size[2] / 2))
        assert _close(neck.b, b.head_position)
        assert _close(b.ellipsoids[0].centre, b.head_position)
        # The torso overlaps the pelvis: no gap at the waist.
        assert (torso.centre[2] - torso.size[2] / 2
                < boxes["pelvis"].centre[2] + boxes["pelvis"].size[2] / 2)


@pytest.mark.parametrize("spec", SUBJECTS, ids=lambda s: f"subject{s.id}")
def test_body_rests_on_the_floor_and_never_goes_below_it(spec):
    for p in [i / 200 for i in range(201)]:
        low = _lowest_z(body(spec, SubjectPose(6.0, 0.0, 0.7, p)))
        assert low == pytest.approx(0.0, abs=1e-9), p  # supported, not floating or sunk


@pytest.mark.parametrize("spec", SUBJECTS, ids=lambda s: f"subject{s.id}")
def test_kneeling_geometry(spec):
    h = spec.height_m
    stand = head_pose(spec, SubjectPose(0, 0, 0, 0.0))[0][2]
    kneel_body = body(spec, SubjectPose(0, 0, 0, 1.0))
    assert 0.5 <= stand - kneel_body.head_position[2] <= 0.6
    caps = {k.name: k for k in kneel_body.capsules}
    boxes = {o.name: o for o in kneel_body.boxes}
    for side in "lr":
        shank, thigh = caps[f"shank_{side}"], caps[f"thigh_{side}"]
        # Shins on the floor: both ends touch it; they point backwards (facing +x).
        assert shank.a[2] - shank.radius_a == pytest.approx(0.0, abs=1e-9)
        assert shank.b[2] - shank.radius_b == pytest.approx(0.0, abs=1e-9)
        assert shank.b[0] < shank.a[0] - 0.2 * h
        # Thighs lean back by the spec's angle; knees forward of the hips.
        lean = math.atan2(thigh.b[0] - thigh.a[0], thigh.a[2] - thigh.b[2])
        assert lean == pytest.approx(spec.kneel_thigh_lean_rad)
        # Feet flat, soles up, tops on the floor, toes backwards.
        foot = boxes[f"foot_{side}"]
        assert min(c[2] for c in foot.corners()) == pytest.approx(0.0, abs=1e-9)
        assert max(c[2] for c in foot.corners()) == pytest.approx(foot.size[2])
        assert foot.centre[0] < shank.b[0]
    # Torso upright: the head is straight above the pelvis.
    assert _close(kneel_body.head_position[:2], boxes["pelvis"].centre[:2])
    # Hands stay clear of the floor.
    assert min(caps[f"hand_{s}"].b[2] for s in "lr") > 0.1


def test_head_only_goes_down_while_kneeling():
    for spec in SUBJECTS:
        zs = [head_pose(spec, SubjectPose(0, 0, 0, i / 400))[0][2] for i in range(401)]
        assert all(b <= a + 1e-12 for a, b in itertools.pairwise(zs))


def test_yaw_turns_the_whole_body_about_the_floor_point():
    spec = builtin_subject(2)
    facing_x = body(spec, SubjectPose(6.0, 0.0, 0.0, 0.0))
    facing_back = body(spec, SubjectPose(6.0, 0.0, math.pi, 0.0))
    for a, b in zip(facing_x.capsules, facing_back.capsules, strict=True):
        assert _close((a.a[0] - 6.0, a.a[1], a.a[2]), (6.0 - b.a[0], -b.a[1], b.a[2]))
    # Toes point where the subject faces: facing −x (towards the drone) they are at −x.
    foot = {o.name: o for o in facing_back.boxes}["foot_l"]
    ankle = {k.name: k for k in facing_back.capsules}["shank_l"].b
    assert foot.centre[0] < ankle[0]
    # Left is +y when facing +x, −y when facing −x.
    left = {k.name: k for k in facing_back.capsules}["thigh_l"]
    assert left.a[1] < 0


def test_an_unchanged_pose_gives_the_same_body_object_and_a_new_pose_a_new_body():
    spec = builtin_subject(2)
    first = body(spec, SubjectPose(6.0, 0.0, math.pi, 0.0))
    assert body(spec, SubjectPose(6.0, 0.0, math.pi, 0.0)) is first   # equal, not the same
    twin = replace(spec)    # an equal spec object poses afresh: the same values
    assert body(twin, SubjectPose(6.0, 0.0, math.pi, 0.0)) == first
    for pose in (SubjectPose(6.0, 0.0, math.pi, 0.5), SubjectPose(6.0, 1e-9, math.pi, 0.0),
                 SubjectPose(6.0, 0.0, math.pi - 1e-9, 0.0)):
        moved = body(spec, pose)
        assert moved != first and moved == body(twin, pose)
    # Exact, not equal, floats: the yaw (the facing truth) keeps the sign of its zero, and
    # a pose typed with ints keeps them in the head position.
    assert math.copysign(1.0, body(spec, SubjectPose(6.0, 0.0, -0.0, 0.0)).head_yaw) == -1.0
    assert math.copysign(1.0, body(spec, SubjectPose(6.0, 0.0, 0.0, 0.0)).head_yaw) == 1.0
    assert type(body(spec, SubjectPose(6, 0, 0, 0.0)).head_position[0]) is int


def test_bad_subject_values_are_rejected():
    with pytest.raises(ValueError, match="height_m"):
        builtin_subject(1).__class__(id=9, height_m=3.0, skin_rgb=(1, 1, 1),
                                     hair_rgb=(0, 0, 0), shirt_rgb=(1, 1, 1),
                                     sleeve_rgb=(1, 1, 1), trousers_rgb=(1, 1, 1),
                                     shoes_rgb=(1, 1, 1))
    with pytest.raises(ValueError, match="posture"):
        body(builtin_subject(1), SubjectPose(0, 0, 0, 1.5))


# ---- behaviours -------------------------------------------------------------------------

def test_stand_never_moves():
    stand = builtin_behaviour("stand")
    spec = builtin_subject(2)
    first = scene_at(Room(), spec, stand, -5.0)
    assert first.pose == SubjectPose(6.0, 0.0, math.pi, 0.0)
    for t in np.linspace(-5.0, 60.0, 131):
        s = scene_at(Room(), spec, stand, float(t))
        assert s.pose == first.pose and s.body == first.body


@pytest.mark.parametrize("spec", SUBJECTS, ids=lambda s: f"subject{s.id}")
def test_kneel_starts_at_6_s_takes_1_s_and_drops_the_head_half_a_metre(spec):
    kneel = builtin_behaviour("kneel")

    def z(t):
        return scene_at(Room(), spec, kneel, t).head_position[2]

    stand_z = z(-2.0)
    assert z(0.0) == z(5.0) == z(6.0) == stand_z
    kneel_z = z(7.0)
    assert 0.5 <= stand_z - kneel_z <= 0.6
    assert z(7.0) == z(8.0) == z(60.0)
    ts = np.linspace(6.0, 7.0, 101)
    zs = [z(float(t)) for t in ts]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(zs))
    assert stand_z - zs[1] < 0.01 * (stand_z - kneel_z)   # starts gently
    assert zs[50] < stand_z - 0.3 * (stand_z - kneel_z)   # well under way at 6.5 s
    assert scene_at(Room(), spec, kneel, 6.5).head_position[:2] == (6.0, 0.0)
    assert scene_at(Room(), spec, kneel, 6.5).head_yaw == pytest.approx(math.pi)


def test_interpolation_at_hand_computed_times():
    b = Behaviour.from_dict({"name": "hand", "keyframes": [
        _kf(-1.0, x=2.0, y=1.0, yaw=0.0, posture=0.0),
        _kf(3.0, x=6.0, y=-1.0, yaw=1.0, posture=1.0)]})
    p = b.at(0.0)                               # u = 0.25
    assert p.x_m == pytest.approx(3.0) and p.y_m == pytest.approx(0.5)
    assert p.yaw_rad == pytest.approx(0.25)
    assert p.posture == pytest.approx(3 * 0.25**2 - 2 * 0.25**3)  # 0.15625, smooth-step
    assert b.at(1.0).posture == pytest.approx(0.5)
    assert b.at(-10.0) == SubjectPose(2.0, 1.0, 0.0, 0.0)          # holds the first
    assert b.at(100.0) == SubjectPose(6.0, -1.0, 1.0, 1.0)         # holds the last
    assert b.at(3.0) == b.at(100.0) and b.at(-1.0) == b.at(-10.0)


@pytest.mark.parametrize("y0, y1, quarter, half", [
    (170.0, -170.0, 175.0, 180.0),     # across +π: turns +20°, not −340°
    (-170.0, 170.0, -175.0, 180.0),    # across −π: turns −20°; −180° wraps to +180°
    (350.0, 10.0, 355.0, 0.0),         # angles beyond ±π are fine too
])
def test_yaw_takes_the_shortest_arc(y0, y1, quarter, half):
    b = Behaviour.from_dict({"name": "turn", "keyframes": [
        {"t": 0.0, "x": 6.0, "y": 0.0, "yaw_deg": y0, "posture": 0.0},
        {"t": 4.0, "x": 6.0, "y": 0.0, "yaw_deg": y1, "posture": 0.0}]})
    off = math.remainder(b.at(1.0).yaw_rad - math.radians(quarter), math.tau)
    assert off == pytest.approx(0.0, abs=1e-12)
    assert b.at(2.0).yaw_rad == pytest.approx(math.radians(half) if half != 180.0 else math.pi)
    assert all(-math.pi < b.at(t).yaw_rad <= math.pi for t in np.linspace(-1, 5, 61))


WALK_TOML = """
name = "walk"
description = "Walks 2 m to the subject's right, turns back to face the drone, kneels."
[[keyframes]]
t = 0.0
x = 6.0
y = 0.0
yaw_deg = 180.0
posture = 0.0
[[keyframes]]
t = 2.0
x = 6.0
y = 2.0
yaw_deg = 90.0
posture = 0.0
[[keyframes]]
t = 3.0
x = 6.0
y = 2.0
yaw_deg = 180.0
posture = 0.0
[[keyframes]]
t = 4.0
x = 6.0
y = 2.0
yaw_deg = 180.0
posture = 1.0
"""


def test_a_user_written_walk_behaviour_works(tmp_path):
    path = tmp_path / "walk.toml"
    path.write_text(WALK_TOML)
    walk = Behaviour.from_file(path)
    assert walk.name == "walk" and len(walk.keyframes) == 4
    spec, room = builtin_subject(3), Room()
    mid = scene_at(room, spec, walk, 1.0)
    assert mid.head_position[:2] == pytest.approx((6.0, 1.0))
    assert mid.head_yaw == pytest.approx(math.radians(135.0))
    assert mid.head_position[2] == pytest.approx(0.935 * 1.90)
    end = scene_at(room, spec, walk, 10.0)
    assert end.head_position[:2] == pytest.approx((6.0, 2.0))
    assert end.head_yaw == pytest.approx(math.pi) and end.pose.posture == 1.0
    assert Behaviour.from_dict(walk.to_dict()) == walk


def test_a_behaviour_leaving_the_room_is_reported():
    b = Behaviour.from_dict({"name": "away", "keyframes": [_kf(0.0), _kf(1.0, x=20.0)]})
    scene_at(Room(), builtin_subject(1), b, 0.1)  # x = 7.4 m, inside
    with pytest.raises(ValueError, match=r"away.*outside the room"):
        scene_at(Room(), builtin_subject(1), b, 1.0)


@pytest.mark.parametrize("d, key", [
    ({"name": "b", "keyframes": [_kf(0.0)], "speed": 1}, "speed"),
    ({"name": "b", "keyframes": [{**_kf(0.0), "z": 1.0}]}, r"keyframes\[0\].*unknown key.*z"),
    ({"name": "b", "keyframes": [_kf(0.0), _kf(1.0), _kf(1.0)]}, r"keyframes\[2\]\.t"),
    ({"name": "b", "keyframes": [_kf(1.0), _kf(0.5)]}, r"keyframes\[1\]\.t"),
    ({"name": "b", "keyframes": [_kf(0.0), _kf(1.0, posture=1.5)]}, r"keyframes\[1\]\.posture"),
    ({"name": "b", "keyframes": [_kf(0.0, posture=-0.1)]}, r"keyframes\[0\]\.posture"),
    ({"name": "b", "keyframes": [{"t": 0.0, "y": 0.0, "yaw": 0.0, "posture": 0.0}]},
     r"keyframes\[0\]\.x is missing"),
    ({"name": "b", "keyframes": [{**_kf(0.0), "yaw_deg": 10.0}]}, r"keyframes\[0\].*yaw"),
    ({"name": "b", "keyframes": [{"t": 0.0, "x": 0.0, "y": 0.0, "posture": 0.0}]},
     r"keyframes\[0\].*yaw"),
    ({"name": "b", "keyframes": [{**_kf(0.0), "x": "6"}]}, r"keyframes\[0\]\.x must be a number"),
    ({"name": "b", "keyframes": [{**_kf(0.0), "t": True}]}, r"keyframes\[0\]\.t must be a number"),
    ({"name": "b", "keyframes": [{**_kf(0.0), "x": float("nan")}]}, r"keyframes\[0\]\.x"),
    ({"name": "b", "keyframes": []}, "keyframes"),
    ({"name": "b"}, "keyframes"),
    ({"keyframes": [_kf(0.0)]}, "name"),
])
def test_bad_behaviours_raise_errors_naming_the_key(d, key):
    with pytest.raises(BehaviourError, match=key):
        Behaviour.from_dict(d)


def test_bad_toml_and_unknown_builtin():
    with pytest.raises(BehaviourError, match="bad TOML"):
        Behaviour.from_toml("t = = 1", default_name="oops")
    with pytest.raises(KeyError, match=r"unknown behaviour 'dance'.*stand, kneel"):
        builtin_behaviour("dance")


# ---- room -------------------------------------------------------------------------------

def test_default_room_holds_the_paper_setup():
    room = Room()
    assert (room.size_x_m, room.size_y_m, room.height_m) == (10.0, 8.0, 3.0)
    assert room.contains(0.0, 0.0) and room.contains(6.0, 0.0)
    surfaces = room.surfaces()
    assert tuple(s.name for s in surfaces) == SURFACE_NAMES
    centre = (3.0, 0.0, 1.5)
    for s in surfaces:
        # The inward normal points from the surface towards the room centre.
        d = [centre[i] - s.corner[i] for i in range(3)]
        assert sum(d[i] * s.normal[i] for i in range(3)) > 0
        assert sum(s.edge_u[i] * s.normal[i] for i in range(3)) == 0.0
    with pytest.raises(ValueError, match="take-off point"):
        Room(origin_x_m=1.0)


def test_random_room_look_is_reproducible_from_the_generator():
    a = Room().with_random_look(np.random.default_rng(7))
    b = Room().with_random_look(np.random.default_rng(7))
    c = Room().with_random_look(np.random.default_rng(8))
    assert a == b and a != c
    assert (a.size_x_m, a.origin_x_m) == (Room().size_x_m, Room().origin_x_m)


# ---- scene and Foxglove -----------------------------------------------------------------

SCENE_ENTITY_FIELDS = {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                       "arrows", "cubes", "spheres", "cylinders", "lines", "triangles",
                       "texts", "models"}


def _rotate_z(q):
    """World direction of a primitive's own +z for a foxglove {x, y, z, w} quaternion."""
    r = quat_to_matrix((q["w"], q["x"], q["y"], q["z"]))
    return (r[0][2], r[1][2], r[2][2])


def test_scene_update_follows_the_foxglove_schema():
    scene = scene_at(Room(), builtin_subject(2), builtin_behaviour("kneel"), 6.5)
    msg = scene_update(scene, 12_345_678_901)
    assert set(msg) == {"deletions", "entities"} and msg["deletions"] == []
    json.dumps(msg)  # plain JSON types only
    ents = {e["id"]: e for e in msg["entities"]}
    assert set(ents) == {"room", "subject"}
    for e in ents.values():
        assert set(e) == SCENE_ENTITY_FIELDS
        assert e["frame_id"] == "world" and e["frame_locked"] is False
        assert e["timestamp"] == {"sec": 12, "nsec": 345_678_901}
        assert e["lifetime"] == {"sec": 0, "nsec": 0}
        assert all(set(m) == {"key", "value"} for m in e["metadata"])
        for kind, fields in (("cubes", {"pose", "size", "color"}),
                             ("spheres", {"pose", "size", "color"}),
                             ("cylinders", {"pose", "size", "bottom_scale", "top_scale",
                                            "color"})):
            for prim in e[kind]:
                assert set(prim) == fields
                assert set(prim["pose"]) == {"position", "orientation"}
                assert set(prim["pose"]["position"]) == {"x", "y", "z"}
                q = prim["pose"]["orientation"]
                assert set(q) == {"x", "y", "z", "w"}
                assert math.hypot(*q.values()) == pytest.approx(1.0)
                assert set(prim["size"]) == {"x", "y", "z"}
                assert set(prim["color"]) == {"r", "g", "b", "a"}
                assert all(0.0 <= c <= 1.0 for c in prim["color"].values())
    assert len(ents["room"]["cubes"]) == 5             # floor and four walls
    b = scene.body
    assert len(ents["subject"]["cylinders"]) == len(b.capsules)
    assert len(ents["subject"]["spheres"]) == len(b.ellipsoids) + 2 * len(b.capsules)
    assert len(ents["subject"]["cubes"]) == len(b.boxes)
    # Each cylinder runs from its capsule's a (bottom) to b (top) along its own z.
    for k, cyl in zip(b.capsules, ents["subject"]["cylinders"], strict=True):
        axis = [k.b[i] - k.a[i] for i in range(3)]
        length = math.sqrt(sum(v * v for v in axis))
        assert cyl["size"]["z"] == pytest.approx(length)
        assert _close(_rotate_z(cyl["pose"]["orientation"]), [v / length for v in axis], 1e-9)
        r = max(k.radius_a, k.radius_b)
        assert cyl["bottom_scale"] * r == pytest.approx(k.radius_a)
        assert cyl["top_scale"] * r == pytest.approx(k.radius_b)
    head = ents["subject"]["spheres"][0]
    assert _close([head["pose"]["position"][c] for c in "xyz"], scene.head_position)


def test_scene_is_deterministic():
    args = (Room(), builtin_subject(1), builtin_behaviour("kneel"))
    for t in (-1.0, 6.3, 6.77, 9.0):
        a, b = scene_at(*args, t), scene_at(*args, t)
        assert a == b
        assert json.dumps(scene_update(a, 5)) == json.dumps(scene_update(b, 5))
