"""Which bones are feet, on rigs nobody here built: every skeleton family of the
shared motion library (trimmed copies in tests/data/), and rigs built here the
way studios' rigs are (twist and share bones, namespaces, duplicate chains,
four legs)."""

from pathlib import Path

import numpy as np
import pytest
from conftest import DATA
from scenes import BVH_CLIPS, armature_in_edit_mode, mirrored

pytestmark = pytest.mark.blender


def _import(bpy, name, up="Y"):
    forward = "-Z" if up == "Y" else "Y"
    bpy.ops.import_anim.bvh(
        filepath=str(DATA / name), update_scene_fps=True, axis_up=up, axis_forward=forward
    )
    rig = bpy.context.active_object
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, int(rig.animation_data.action.frame_range[1])
    scene.frame_set(1)
    return rig


#: (clip, up axis that stands it, the feet's (thigh, shin, foot) of the left side)
FAMILIES = [(clip, up, [leg]) for clip, up, leg in BVH_CLIPS]


def _mirrored(names):
    """Each left leg's names and its right leg's, sorted."""
    return sorted(side for left in names for side in (left, mirrored(left)))


@pytest.mark.parametrize(
    ("clip", "up", "legs"), FAMILIES, ids=[f[0].split(".")[0] for f in FAMILIES]
)
def test_the_feet_of_every_skeleton_family_are_found_and_their_contacts(
    empty_scene, clip, up, legs
):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.feet.legs import find_legs
    from spacewarp_addon.scene.feet.plants import (
        contact_parts,
        plant_setup_of,
        stored_contacts,
    )

    rig = _import(bpy, clip, up)
    found = sorted((leg.thigh, leg.shin, leg.foot) for leg in find_legs(rig))
    assert found == _mirrored(legs)
    # Built as a user would: the root only; the legs found, their contacts with
    # the part of the foot that stands (heel, toe or both).
    root = rig.data.bones[0].name
    ref = ControlRef(rig.name, root)
    assert bpy.ops.spacewarp.build_lattice(controls=ref.label) == {"FINISHED"}
    lattice = bpy.context.active_object
    setup = plant_setup_of(lattice)
    assert sorted(leg.foot for leg in setup.legs) == sorted(f for _, _, f in _mirrored(legs))
    assert setup.missing == {}
    contacts = stored_contacts(lattice.spacewarp)
    parts = contact_parts(lattice, contacts)
    assert set(parts.values()) <= {"heel", "toe", "heel and toe"}
    if clip != "mh_walk1.bvh":  # an in-place cycle: its feet slide back on a treadmill
        for leg in setup.legs:
            assert [c for c in contacts if c.foot == leg.label], leg.foot


def test_a_clip_lying_down_has_no_feet_and_the_report_says_how_to_name_them(empty_scene):
    import bpy

    from spacewarp_addon.scene.feet.legs import find_legs
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    rig = _import(bpy, "fair_zombie_trim.bvh", up="Y")  # a Z-up file read Y-up
    assert find_legs(rig) == []  # no arm or spine guessed for a leg
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips") == {"FINISHED"}
    lattice = bpy.context.active_object
    why = plant_setup_of(lattice).missing[rig.name]
    assert "lying down" in why
    frames = (lattice.spacewarp.frame_start, lattice.spacewarp.frame_end)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    report = lattice.spacewarp.report
    assert f"no feet found on '{rig.name}'" in report and "--feet" in report, report
    assert frames[1] > frames[0]
    # The panel says so too, and names the field that names them.
    from spacewarp_addon.scene.feet.plants import feet_rows

    rows = feet_rows(lattice)
    assert (f"{rig.name}: no feet found ({why})", "ERROR") in rows, rows
    assert any("Feet field" in text for text, _ in rows), rows


# -- rigs built here -------------------------------------------------------------------


def _armature(bpy, name, bones):
    """An armature object from (name, parent, head, tail[, deform]) rows (metres, Z up)."""
    ob, data = armature_in_edit_mode(bpy, name)
    for row in bones:
        bone_name, parent, head, tail = row[:4]
        eb = data.edit_bones.new(bone_name)
        eb.head, eb.tail = head, tail
        eb.use_deform = row[4] if len(row) > 4 else True
        if parent:
            eb.parent = data.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    return ob


def _body(spine, arm, pelvis="pelvis", prefix=""):
    """A torso, a head and A-pose arms above a pelvis at 1 m (rows for ``_armature``)."""
    rows = [
        (f"{prefix}{spine[0]}", pelvis, (0, 0, 1.0), (0, 0, 1.2)),
        (f"{prefix}{spine[1]}", f"{prefix}{spine[0]}", (0, 0, 1.2), (0, 0, 1.45)),
        (f"{prefix}{spine[2]}", f"{prefix}{spine[1]}", (0, 0, 1.45), (0, 0, 1.6)),
        (f"{prefix}head", f"{prefix}{spine[2]}", (0, 0, 1.6), (0, 0, 1.8)),
    ]
    for side, x in (("l", 1), ("r", -1)):
        names = [n.format(side=side, SIDE=side.upper()) for n in arm]
        rows += [
            (names[0], f"{prefix}{spine[2]}", (0.05 * x, 0, 1.45), (0.18 * x, 0, 1.45)),
            (names[1], names[0], (0.18 * x, 0, 1.45), (0.35 * x, 0, 1.2)),
            (names[2], names[1], (0.35 * x, 0, 1.2), (0.5 * x, 0, 0.98)),
            (names[3], names[2], (0.5 * x, 0, 0.98), (0.57 * x, 0, 0.88)),
        ]
    return rows


def _ue_rig(bpy):
    """Unreal-mannequin-style: root at the floor, thigh/calf twist leaves, ball, IK foot helpers."""
    rows = [
        ("root", None, (0, 0, 0), (0, 0.1, 0)),
        ("pelvis", "root", (0, 0, 0.95), (0, 0, 1.0)),
        *_body(
            ("spine_01", "spine_02", "spine_03"),
            ("clavicle_{side}", "upperarm_{side}", "lowerarm_{side}", "hand_{side}"),
        ),
        ("ik_foot_root", "root", (0, 0, 0), (0, 0.1, 0), False),
    ]
    for side, x in (("l", 1), ("r", -1)):
        rows += [
            (f"thigh_{side}", "pelvis", (0.1 * x, 0, 0.95), (0.1 * x, 0.02, 0.52)),
            (
                f"thigh_twist_01_{side}",
                f"thigh_{side}",
                (0.1 * x, 0.01, 0.74),
                (0.1 * x, 0.015, 0.6),
            ),
            (f"calf_{side}", f"thigh_{side}", (0.1 * x, 0.02, 0.52), (0.1 * x, 0, 0.1)),
            (f"calf_twist_01_{side}", f"calf_{side}", (0.1 * x, 0.01, 0.3), (0.1 * x, 0.005, 0.18)),
            (f"foot_{side}", f"calf_{side}", (0.1 * x, 0, 0.1), (0.1 * x, -0.12, 0.03)),
            (f"ball_{side}", f"foot_{side}", (0.1 * x, -0.12, 0.03), (0.1 * x, -0.2, 0.03)),
            (f"ik_foot_{side}", "ik_foot_root", (0.1 * x, 0, 0.1), (0.1 * x, -0.12, 0.03), False),
        ]
    return _armature(bpy, "UE", rows)


def _cc_rig(bpy):
    """Character-Creator-style: CC_Base_ names, twist chains in thighs and calves, a
    knee share bone, a hip bone at the floor above the pelvis."""
    rows = [
        ("CC_Base_BoneRoot", None, (0, 0, 0), (0, 0, 0.05)),
        ("CC_Base_Hip", "CC_Base_BoneRoot", (0, 0, 0.98), (0, 0, 1.0)),
        ("CC_Base_Pelvis", "CC_Base_Hip", (0, 0, 0.98), (0, 0, 0.9)),
        *_body(
            ("CC_Base_Waist", "CC_Base_Spine01", "CC_Base_Spine02"),
            (
                "CC_Base_{SIDE}_Clavicle",
                "CC_Base_{SIDE}_Upperarm",
                "CC_Base_{SIDE}_Forearm",
                "CC_Base_{SIDE}_Hand",
            ),
            pelvis="CC_Base_Hip",
        ),
    ]
    for side, x in (("L", 1), ("R", -1)):
        p = f"CC_Base_{side}_"
        rows += [
            (f"{p}Thigh", "CC_Base_Pelvis", (0.1 * x, 0, 0.95), (0.1 * x, 0.02, 0.52)),
            (f"{p}ThighTwist01", f"{p}Thigh", (0.1 * x, 0, 0.95), (0.1 * x, 0.01, 0.74)),
            (f"{p}ThighTwist02", f"{p}ThighTwist01", (0.1 * x, 0.01, 0.74), (0.1 * x, 0.02, 0.52)),
            (f"{p}Calf", f"{p}Thigh", (0.1 * x, 0.02, 0.52), (0.1 * x, 0, 0.1)),
            (f"{p}CalfTwist01", f"{p}Calf", (0.1 * x, 0.02, 0.52), (0.1 * x, 0.01, 0.31)),
            (f"{p}CalfTwist02", f"{p}CalfTwist01", (0.1 * x, 0.01, 0.31), (0.1 * x, 0, 0.1)),
            (f"{p}KneeShareBone", f"{p}Calf", (0.1 * x, 0.04, 0.52), (0.1 * x, 0.08, 0.52)),
            (f"{p}Foot", f"{p}Calf", (0.1 * x, 0, 0.1), (0.1 * x, -0.12, 0.03)),
            (f"{p}ToeBase", f"{p}Foot", (0.1 * x, -0.12, 0.03), (0.1 * x, -0.2, 0.03)),
        ]
    return _armature(bpy, "CC", rows)


def _mixamo_rig(bpy):
    """Mixamo-style with its ``mixamorig:`` namespace and toe-end leaves, and a
    duplicate ORG- chain that does not deform over its legs."""
    m = "mixamorig:"
    rows = [
        (f"{m}Hips", None, (0, 0, 0.98), (0, 0, 1.0)),
        *_body(
            ("Spine", "Spine1", "Spine2"),
            (m + "{SIDE}Shoulder", m + "{SIDE}Arm", m + "{SIDE}ForeArm", m + "{SIDE}Hand"),
            pelvis=f"{m}Hips",
            prefix=m,
        ),
    ]
    rows = [(r[0].replace("{SIDE}", ""), *r[1:]) for r in rows]
    for side, x in (("Left", 1), ("Right", -1)):
        for pre, deform in ((m, True), (f"{m}ORG-", False)):
            rows += [
                (
                    f"{pre}{side}UpLeg",
                    f"{m}Hips",
                    (0.1 * x, 0, 0.95),
                    (0.1 * x, 0.02, 0.52),
                    deform,
                ),
                (
                    f"{pre}{side}Leg",
                    f"{pre}{side}UpLeg",
                    (0.1 * x, 0.02, 0.52),
                    (0.1 * x, 0, 0.1),
                    deform,
                ),
                (
                    f"{pre}{side}Foot",
                    f"{pre}{side}Leg",
                    (0.1 * x, 0, 0.1),
                    (0.1 * x, -0.12, 0.03),
                    deform,
                ),
                (
                    f"{pre}{side}ToeBase",
                    f"{pre}{side}Foot",
                    (0.1 * x, -0.12, 0.03),
                    (0.1 * x, -0.2, 0.03),
                    deform,
                ),
                (
                    f"{pre}{side}Toe_End",
                    f"{pre}{side}ToeBase",
                    (0.1 * x, -0.2, 0.03),
                    (0.1 * x, -0.22, 0.03),
                    deform,
                ),
            ]
    return _armature(bpy, "char:rig", rows)


def test_feet_of_rigs_with_twist_and_share_bones_namespaces_and_duplicate_chains(empty_scene):
    import bpy

    from spacewarp_addon.scene.feet.legs import find_legs

    def legs(ob):
        return sorted((leg.thigh, leg.shin, leg.foot) for leg in find_legs(ob))

    assert legs(_ue_rig(bpy)) == [("thigh_l", "calf_l", "foot_l"), ("thigh_r", "calf_r", "foot_r")]
    assert legs(_cc_rig(bpy)) == [
        (f"CC_Base_{s}_Thigh", f"CC_Base_{s}_Calf", f"CC_Base_{s}_Foot") for s in "LR"
    ]
    m = "mixamorig:"
    assert legs(_mixamo_rig(bpy)) == [
        (f"{m}{s}UpLeg", f"{m}{s}Leg", f"{m}{s}Foot") for s in ("Left", "Right")
    ]
    # Named feet skip the twist bones above them too; a namespace needs no escaping.
    named = find_legs(bpy.data.objects["CC"], "*_L_Foot")
    assert [(leg.thigh, leg.shin) for leg in named] == [("CC_Base_L_Thigh", "CC_Base_L_Calf")]
    named = find_legs(bpy.data.objects["char:rig"], "mixamorig:RightFoot")
    assert [leg.shin for leg in named] == ["mixamorig:RightLeg"]


# -- four legs ---------------------------------------------------------------------------

#: A dog-sized quadruped (metres): hips and shoulders 0.55 m high, legs 0.3 + 0.27 m.
HIP_HEIGHT, THIGH, SHIN, STRIDE, CYCLE = 0.55, 0.3, 0.27, 0.3, 24


def _quadruped(bpy):
    rows = [
        ("pelvis", None, (0, 0.3, HIP_HEIGHT), (0, 0.15, HIP_HEIGHT)),
        ("spine", "pelvis", (0, 0.15, HIP_HEIGHT), (0, -0.3, HIP_HEIGHT)),
        ("neck", "spine", (0, -0.3, HIP_HEIGHT), (0, -0.45, 0.75)),
        ("head", "neck", (0, -0.45, 0.75), (0, -0.62, 0.72)),
        ("tail", "pelvis", (0, 0.3, HIP_HEIGHT), (0, 0.45, 0.5)),
    ]
    for end, parent, y in (("hind", "pelvis", 0.3), ("front", "spine", -0.3)):
        for side, x in (("L", 1), ("R", -1)):
            n = f"{end}.{side}"
            knee = (0.1 * x, y, HIP_HEIGHT - THIGH)
            ankle = (0.1 * x, y, HIP_HEIGHT - THIGH - SHIN)
            rows += [
                (f"thigh_{n}", parent, (0.1 * x, y, HIP_HEIGHT), knee),
                (f"shin_{n}", f"thigh_{n}", knee, ankle),
                (f"paw_{n}", f"shin_{n}", ankle, (0.1 * x, y - 0.07, 0.0)),
            ]
    return _armature(bpy, "dog", rows)


def _leg_angles(hip, foot):
    """Thigh and shin angles (about X, radians from straight down) of a planar
    two-bone leg reaching from ``hip`` to ``foot`` (y, z), the knee forward."""
    dy, dz = foot[0] - hip[0], foot[1] - hip[1]
    d = min(np.hypot(dy, dz), (THIGH + SHIN) * 0.999)
    reach = np.arctan2(dy, -dz)
    inner = np.arccos((THIGH**2 + d**2 - SHIN**2) / (2 * THIGH * d))
    knee = np.arccos((THIGH**2 + SHIN**2 - d**2) / (2 * THIGH * SHIN))
    return reach + inner, -(np.pi - knee)


def _walk(bpy, rig, frames=72):
    """A walk keyed by hand on every frame: the body travels -Y at a steady pace,
    above its feet; each paw stands still for half its stride and swings
    forward, lifted, in the other half (diagonal pairs together), level."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    pose = rig.pose.bones
    speed = STRIDE / CYCLE
    ground = HIP_HEIGHT - THIGH - SHIN + 0.02  # the ankles, the legs a little bent
    for f in range(1, frames + 1):
        pose["pelvis"].location = (0, speed * (f - 1), 0)  # the pelvis's Y is the body's -Y
        pose["pelvis"].keyframe_insert("location", frame=f)
        for end, y, phase in (("hind", 0.3, 0), ("front", -0.3, CYCLE // 2)):
            for side, shift in (("L", 0), ("R", CYCLE // 2)):
                offset = (phase + shift) % CYCLE
                u = f - 1 + offset  # the leg's own time
                t, step = (u % CYCLE) / CYCLE, u // CYCLE
                if t < 0.5:  # stance: the paw still on the ground
                    paw, lift = -STRIDE * step, 0.0
                else:  # swing: forward by a stride, lifted
                    s = (t - 0.5) * 2
                    paw, lift = -STRIDE * (step + s), 0.06 * np.sin(np.pi * s)
                hip = (y - speed * (f - 1), HIP_HEIGHT)
                foot = (y + paw - STRIDE / 4 + speed * offset, ground + lift)
                thigh, shin = _leg_angles(hip, foot)
                # The paw kept level (flat on the ground in its stance).
                angles = (thigh, shin, -(thigh + shin))
                for bone, angle in zip(("thigh", "shin", "paw"), angles, strict=True):
                    pb = pose[f"{bone}_{end}.{side}"]
                    pb.rotation_mode = "XYZ"
                    pb.rotation_euler = (angle, 0.0, 0.0)
                    pb.keyframe_insert("rotation_euler", frame=f)
    scene.frame_set(1)


def test_a_four_legged_walk_has_four_feet_each_with_its_contacts(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture
    from spacewarp_addon.scene.feet.legs import find_legs
    from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts

    rig = _quadruped(bpy)
    _walk(bpy, rig)
    legs = find_legs(rig)
    assert sorted(leg.foot for leg in legs) == sorted(
        f"paw_{e}.{s}" for e in ("hind", "front") for s in "LR"
    )
    # The walk is a quadruped's: the body above its feet, each paw still in its stance.
    frames = range(1, 73)
    paws = [ControlRef(rig.name, leg.foot) for leg in legs]
    world = capture(bpy.context, [ControlRef(rig.name, "pelvis"), *paws], frames).world_matrices()
    assert (world[:, 0, 2, 3] > world[:, 1:, 2, 3].max(axis=1) + 0.3).all()
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:pelvis") == {"FINISHED"}
    lattice = bpy.context.active_object
    setup = plant_setup_of(lattice)
    assert len(setup.legs) == 4
    contacts = stored_contacts(lattice.spacewarp)
    for leg in setup.legs:
        mine = [c for c in contacts if c.foot == leg.label]
        assert 2 <= len(mine) <= 4, (leg.foot, mine)


def test_feet_kept_planted_are_no_slide_risk_after_an_effector_that_is_not(empty_scene):
    import bpy

    from spacewarp_addon.scene.diagnostics.skate_risks import footskate

    rig = _import(bpy, "cmu_12_03_walk.bvh")
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 121
    # Only the right foot is planted: the left toe (earlier in the skeleton) is
    # an FK effector that can slide, the right one (below a planted foot) cannot.
    assert bpy.ops.spacewarp.build_lattice(
        controls=f"{rig.name}:Hips", feet=f"{rig.name}:RightFoot"
    ) == {"FINISHED"}
    lattice = bpy.context.active_object
    slides = {r["bone"] for r in footskate(bpy.context, lattice)["risks"] if r["kind"] == "slide"}
    assert "LeftToeBase" in slides
    assert not slides & {"RightFoot", "RightToeBase"}


def _drift(bpy, lattice, shift=0.3):
    """The lattice's points keyed to drift ``shift`` sideways (X) over the range."""
    scene, data = bpy.context.scene, lattice.data
    for frame, x in ((scene.frame_start, 0.0), (scene.frame_end, shift)):
        for i, point in enumerate(data.points):
            point.co_deform = (point.co[0] + x / lattice.scale[0], *point.co[1:])
            data.keyframe_insert(f"points[{i}].co_deform", frame=frame)


def test_paws_still_in_the_source_stay_still_under_an_animated_lattice(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    rig = _quadruped(bpy)
    _walk(bpy, rig)
    frames = range(1, 73)
    paws = [ControlRef(rig.name, f"paw_{e}.{s}") for e in ("hind", "front") for s in "LR"]

    def paw_points():
        world = capture(bpy.context, paws, frames).world_matrices()
        tips = world[..., :3, :3] @ np.array([0.0, 0.073, 0.0]) + world[..., :3, 3]
        return np.concatenate([world[..., :3, 3], tips], axis=1)  # heels and toes (F, 8, 3)

    source = paw_points()
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:pelvis") == {"FINISHED"}
    lattice = bpy.context.active_object
    _drift(bpy, lattice)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    baked = paw_points()
    for k in range(source.shape[1]):
        steps = np.linalg.norm(np.diff(source[:, k], axis=0), axis=1)
        still = steps < 1e-7  # frame to frame, in the source
        assert still.sum() >= 20
        moved = np.linalg.norm(np.diff(baked[:, k], axis=0), axis=1)[still]
        assert moved.max() < 1e-5, (k, moved.max())  # still after the bake
    # The body drifts with the lattice: the paws' swing carries them along.
    assert np.abs(baked[-1, :, 0] - source[-1, :, 0]).min() > 0.2


def _foot_slides(bpy, lattice, rig, frames):
    """Per contact of each planted foot: the foot's mean speed (units a frame)."""
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture
    from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts

    legs = plant_setup_of(lattice).legs
    world = capture(bpy.context, [ControlRef(rig.name, leg.foot) for leg in legs], frames)
    heels = world.world_matrices()[..., :3, 3]
    out = {}
    for i, leg in enumerate(legs):
        for c in stored_contacts(lattice.spacewarp):
            if c.foot == leg.label:
                a, b = c.start - frames[0], c.end - frames[0] + 1
                out[(leg.label, c.start)] = np.linalg.norm(
                    np.diff(heels[a:b, i], axis=0), axis=1
                ).mean()
    return out


def test_a_contact_planting_would_make_worse_keeps_the_plain_warp_and_says_so(empty_scene):
    """Strides stretched 2.2x, beyond the legs' reach, and a contact an animator
    put over a swing by mistake: contact by contact, never worse than off."""
    import bpy

    from scenes import scale_lattice

    from spacewarp_addon.scene.feet.plants import add_contact, plant_setup_of, stored_contacts
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice
    from spacewarp_addon.scene.session import warp_of

    rig = _import(bpy, "cmu_12_03_walk.bvh")
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 2, 241
    frames = range(2, 242)
    slides = {}
    for plants in (False, True):
        ok = bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips", plants=True)
        assert ok == {"FINISHED"}
        lattice = bpy.context.active_object
        lattice.spacewarp.plants = plants
        foot = f"{rig.name}:LeftFoot"
        ends = sorted(
            (c.start, c.end) for c in stored_contacts(lattice.spacewarp) if c.foot == foot
        )
        gap = ends[0][1] + 1, ends[1][0] - 1
        swing = (gap[0] + (gap[1] - gap[0]) // 5, gap[1] - (gap[1] - gap[0]) // 5)
        add_contact(lattice.spacewarp, foot, *swing)
        factors = np.ones(3)
        factors[np.argmax(kernel_lattice(lattice).box_size[:2])] = 2.2
        scale_lattice(lattice, factors)
        assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
        slides[plants] = _foot_slides(bpy, lattice, rig, frames)
        if not plants:
            assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
            bpy.data.objects.remove(lattice)
    report = warp_of(bpy.context, lattice).plants
    assert [swing[0], swing[1], "slides more than the plain warp"] in report.kept_plain[foot]
    assert report.out_of_reach  # the stretched strides: reported, planted as near as they reach
    assert "kept on the plain warp at frames" in lattice.spacewarp.report
    # The panel's rows: the feet found, the contacts per foot, the one kept plain.
    from spacewarp_addon.scene.feet.plants import feet_rows

    rows = [text for text, _ in feet_rows(lattice)]
    assert rows[0] == f"{rig.name}: feet LeftFoot, RightFoot", rows
    for side in ("LeftFoot", "RightFoot"):
        count = sum(1 for c in stored_contacts(lattice.spacewarp) if c.foot.endswith(side))
        assert count > 1 and f"    {side}: {count} contacts" in rows, rows
    kept = f"    LeftFoot {swing[0]}-{swing[1]} kept on the plain warp (slides more than the"
    assert any(text.startswith(kept) for text in rows), rows
    height = plant_setup_of(lattice).heights[rig.name]
    for key, planted in slides[True].items():
        assert planted <= slides[False][key] * 1.02 + 1e-6 * height, key
    # The real contacts are held: less slide than off, as near as the legs reach.
    held = [k for k in slides[True] if k != (foot, swing[0])]
    assert sum(slides[True][k] for k in held) < 0.8 * sum(slides[False][k] for k in held)


def test_the_batch_names_the_feet_and_their_contacts_or_says_none_were_found(tmp_path):
    import json
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    batch, preset = root / "scripts" / "spacewarp_batch.py", root / "demo" / "curve_walk.json"

    def run(clip, frames):
        report = tmp_path / f"{clip}.json"
        result = subprocess.run(
            [
                sys.executable,
                str(batch),
                DATA / clip,
                "--frames",
                frames,
                "--preset",
                preset,
                "-o",
                tmp_path / f"{clip}.blend",
                "--report",
                report,
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, result.stderr[-3000:]
        return result.stdout, json.loads(report.read_text())["plants"]

    # A Z-up clip read Y-up lies down: no foot is guessed, and both say so.
    out, plants = run("fair_zombie_trim.bvh", "1:60")
    assert "no feet found on 'fair_zombie_trim'" in out and "--feet" in out
    assert "--feet" in plants["no_feet"]["fair_zombie_trim"] and plants["feet"] == []
    # Feet with toes: named per armature, each contact with what stands in it.
    out, plants = run("boxing_toes_trim.bvh", "1:150")
    assert plants["feet_by_armature"] == {"boxing_toes_trim": ["LeftAnkle", "RightAnkle"]}
    assert "boxing_toes_trim: LeftAnkle (" in out
    for foot, parts in plants["contact_parts"].items():
        assert len(parts) == len(plants["contacts"][foot]) >= 1
        assert set(parts) <= {"heel", "toe", "heel and toe"}
    assert plants["kept_plain"] == {} and plants["no_feet"] == {}


def _knees(bpy, rig, legs, frames):
    """(legs, F - 1) frame-to-frame change of each leg's knee angle (degrees)."""
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    refs = [ControlRef(rig.name, b) for leg in legs for b in (leg.thigh, leg.shin, leg.foot)]
    joints = capture(bpy.context, refs, frames).world_matrices()[..., :3, 3]
    out = []
    for i in range(len(legs)):
        hip, knee, ankle = (joints[:, 3 * i + k] for k in range(3))
        a, b = hip - knee, ankle - knee
        cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        out.append(np.abs(np.diff(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))))
    return np.array(out)


def test_a_stretched_kick_turns_the_knee_no_faster_than_the_source(empty_scene):
    """The soccer kick stretched 1.15x along its travel: the kicking foot's warp
    runs beyond the leg's reach in a frame or two; the knee turns no more than
    5 degrees a frame beyond the source's (it snapped 14 before), and the
    planted feet still slide no more than with plants off."""
    import bpy

    from scenes import scale_lattice

    from spacewarp_addon.scene.feet.plants import plant_setup_of
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

    rig = _import(bpy, "cmu_10_01_soccer_kick.bvh")
    scene = bpy.context.scene
    scene.frame_start = 2
    frames = range(2, scene.frame_end + 1)
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips") == {"FINISHED"}
    lattice = bpy.context.active_object
    legs = plant_setup_of(lattice).legs
    assert len(legs) == 2
    source = _knees(bpy, rig, legs, frames)
    factors = np.ones(3)
    factors[np.argmax(kernel_lattice(lattice).box_size[:2])] = 1.15
    scale_lattice(lattice, factors)
    slides = {}
    for plants in (False, True):
        lattice.spacewarp.plants = plants
        assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
        slides[plants] = _foot_slides(bpy, lattice, rig, frames)
    beyond = _knees(bpy, rig, legs, frames) - source
    assert beyond.max() <= 5.0, beyond.max()
    for key, planted in slides[True].items():
        assert planted <= slides[False][key] * 1.02 + 1e-7, key
