"""What planting costs, in real Blender: the passes that keep contacts on the
plain warp share their work (each leg's source measures, a leg whose target,
weight and root lowering the last pass solved is not solved again), and the
targets are bit for bit those of solving every leg at every pass."""

import numpy as np
import pytest
from conftest import KICK
from scenes import scale_lattice

pytestmark = pytest.mark.blender


def _bend(lattice, share):
    """The path bent in the ground plane: points moved sideways by a parabola
    along the travel (the lattice's longest ground axis), its ends ``share``
    of the travel's length aside (as ``scripts/bench_plants.py`` bends it)."""
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

    rest = kernel_lattice(lattice)
    grid = rest.rest_points
    along = int(np.argmax(rest.box_size[:2]))
    low, length = grid[..., along].min(), np.ptp(grid[..., along])
    moved = grid.copy()
    moved[..., 1 - along] += share * length * (2.0 * (grid[..., along] - low) / length - 1.0) ** 2
    write_points(lattice, rest.with_displacements(moved - grid))


def _planting(bpy, path, factors, frames, bend=0.0):
    """A clip's lattice scaled by ``factors`` about its centre and bent by
    ``bend`` (``_bend``): the planting's inputs (samples, warped targets,
    setup, contacts, lattices, keep axis)."""
    from spacewarp_addon.scene.capture.samples import stored_samples
    from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts
    from spacewarp_addon.scene.lattice.lattice_object import lattices_at, warp_options
    from spacewarp_addon.scene.solve.warp import KEEP_AXIS, warp_targets

    bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True)
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = frames
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    scale_lattice(lattice, factors)
    if bend:
        _bend(lattice, bend)
    settings = lattice.spacewarp
    samples = stored_samples(lattice)
    lattices = lattices_at(bpy.context, lattice, samples.frames, **warp_options(settings))
    keep = KEEP_AXIS[settings.orthogonalize]
    targets = warp_targets(lattices, samples.world_matrices(), keep)[0]
    setup, contacts = plant_setup_of(lattice), stored_contacts(settings)
    return samples, targets, setup, contacts, lattices, keep


def _planted(monkeypatch, inputs, share: bool):
    """The planted targets and report, and how many legs were solved; with
    ``share`` False every pass solves every leg from scratch (as before the
    passes shared their work)."""
    from spacewarp_addon.scene.feet import plants

    calls = []
    solve = plants.solve_leg

    def counted(*args):
        calls.append(len(args))
        return solve(*args)

    monkeypatch.setattr(plants, "solve_leg", counted)
    if not share:

        def solve_again(self, pose, leg, carry, target, weight, lowering):
            self.solved.clear()  # forget the last pass: solve from its source again
            thigh, shin, foot = plants._leg_columns(pose, leg)
            world = pose.world
            return counted(
                world[:, thigh],
                world[:, shin],
                world[:, foot, :3, 3],
                carry,
                target[:, :3, 3],
                pose.targets[:, shin, :3, 3],
                1.0 - weight,
            )

        monkeypatch.setattr(plants._Solves, "solve", solve_again)
        monkeypatch.setattr(
            plants._Solves,
            "root_lowering",
            lambda self, planted, limit: plants.root_lowering(
                planted, plants.UP, limit, plants.LOWERING_RADIUS
            ),
        )
    targets, report = plants.planted_targets(*inputs[:4], True, *inputs[4:])
    monkeypatch.undo()
    return targets, report.as_dict(), len(calls)


@pytest.mark.parametrize(
    "clip, factors, bend",
    [
        # Bent: contacts of both feet kept on the plain warp, the root not lowered.
        (KICK, (1.0, 1.0, 1.0), 0.15),
        # Stretched: contacts kept plain and the root lowered.
        (KICK, (1.15, 1.15, 1.0), 0.0),
    ],
)
def test_passes_that_share_their_work_plant_the_same_bits(
    empty_scene, monkeypatch, clip, factors, bend
):
    import bpy

    inputs = _planting(bpy, clip, factors, (2, 301), bend)
    shared, report, solved = _planted(monkeypatch, inputs, share=True)
    alone, alone_report, alone_solved = _planted(monkeypatch, inputs, share=False)
    assert report["kept_plain"], report  # passes after the first were run
    assert shared.tobytes() == alone.tobytes()
    assert report == alone_report
    assert solved <= alone_solved


def test_a_pass_whose_feet_and_root_are_the_last_ones_solves_no_leg_again(empty_scene, monkeypatch):
    """A pass whose feet's targets and weights (the same arrays) and root
    lowering are the last pass's: no leg solved again, the same pose."""
    import bpy

    from spacewarp_addon.scene.feet import plants

    samples, targets, setup, contacts, lattices, keep = _planting(
        bpy, KICK, (1.15, 1.15, 1.0), (2, 301)
    )
    pose = plants._Pose(
        targets.copy(),
        targets,
        samples.world_matrices(),
        {ref.label: c for c, ref in enumerate(samples.controls)},
        samples.frames,
    )
    held = plants._Holds(pose, setup, contacts, lattices, keep)
    group = plants._group(pose, setup, contacts, setup.legs, ())
    feet = {leg.label: held(leg.label) for leg in setup.legs}
    solves = plants._Solves(pose, setup.legs, plants._plain_feet(pose, group))
    saved = pose.out.copy()
    calls = []
    solve = plants.solve_leg
    monkeypatch.setattr(plants, "solve_leg", lambda *a: calls.append(1) or solve(*a))
    poses, counts = [], []
    for _ in range(2):
        pose.out[:] = saved
        report = plants.PlantReport()
        plants._plant_legs(pose, setup.legs, feet, group.root_column, group.limit, report, solves)
        poses.append(pose.out.copy())
        counts.append(len(calls))
    assert report.lowered  # the root is lowered, and the same at the second pass
    assert counts == [len(setup.legs), len(setup.legs)] and len(setup.legs) == 2
    assert poses[0].tobytes() == poses[1].tobytes()
    assert not np.array_equal(poses[0], saved)  # the legs were solved


@pytest.mark.parametrize("mode", ["ALL_FRAMES", "KEEP_KEYS"])
def test_curve_errors_of_every_control_at_once_are_those_one_at_a_time(empty_scene, mode):
    """The report's curve errors of the kick's root and legs, worked out
    together, are bit for bit those of each control alone."""
    import bpy

    from spacewarp_addon.scene.bake._curve_errors import curve_errors, many_curve_errors
    from spacewarp_addon.scene.bake.curves import BakeSettings, _written_curves, write_solutions
    from spacewarp_addon.scene.session import warp_of

    bpy.ops.import_anim.bvh(filepath=str(KICK), update_scene_fps=True)
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 121
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    scale_lattice(lattice, (1.15, 1.15, 1.0))
    warp = warp_of(bpy.context, lattice)
    frames = warp.samples.frames
    written = write_solutions(warp.controls, frames, BakeSettings(mode))
    controls = []
    for solution in warp.controls:
        fits = written[solution.ref.label]
        unmeasured = [fit for fit in fits if fit.played is None]
        controls.append((solution, fits, _written_curves(solution.ref, unmeasured)))
    assert sum(1 for _, fits, _ in controls if fits) >= 4  # the root and leg bones
    together = many_curve_errors(controls, frames)
    alone = [curve_errors(*control, frames) for control in controls]
    assert together == alone
    assert max(position for position, _ in alone) > 0.0  # float32 keys: not exact
