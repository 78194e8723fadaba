"""Bad input is told to the user once, where the user's action ends (an
operator's report, the batch's exit 2), with nothing changed; a bug is never
told as bad input (it stays a traceback)."""

import sys
import textwrap

import numpy as np
import pytest
from conftest import PRESET, ROOT, WALK, batch, one_line_bad_input

pytestmark = pytest.mark.blender


def _module(addon, name: str):
    """The add-on's own module ``name`` (as the registered operators import it)."""
    return sys.modules[f"{addon.__name__}.{name}"]


def _built(bpy):
    """A Spacewarp lattice around an empty keyed along X over frames 1 to 12."""
    ob = bpy.data.objects.new("Mover", None)
    bpy.context.scene.collection.objects.link(ob)
    for frame, x in ((1, 0.0), (6, 1.0), (12, 2.5)):
        ob.location = (x, 0.2 * x, 0.0)
        ob.keyframe_insert("location", frame=frame)
    result = bpy.ops.spacewarp.build_lattice(
        controls="Mover", use_scene_range=False, frame_start=1, frame_end=12, plants=False
    )
    assert result == {"FINISHED"}
    lattice = bpy.context.view_layer.objects.active
    assert lattice.spacewarp.is_warp
    return ob, lattice


def _keys(ob) -> list:
    from spacewarp_addon.scene.blender.actions import channelbag

    return [tuple(k.co) for fc in channelbag(ob, create=False).fcurves for k in fc.keyframe_points]


def _co_deform(ob) -> np.ndarray:
    flat = np.empty(len(ob.data.points) * 3, dtype=np.float32)
    ob.data.points.foreach_get("co_deform", flat)
    return flat


def test_stored_samples_of_a_lattice_with_and_without_them(empty_scene):
    import bpy

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.capture.samples import has_samples, stored_samples

    _, lattice = _built(bpy)
    assert has_samples(lattice)
    samples = stored_samples(lattice)
    assert [ref.label for ref in samples.controls] == ["Mover"]
    assert samples.frames.tolist() == list(range(1, 13))
    plain = bpy.data.objects.new("Plain", bpy.data.lattices.new("Plain"))
    assert not has_samples(plain) and not has_samples(None)
    with pytest.raises(
        InputError, match=r"^'Plain' has no captured motion: build the lattice again$"
    ):
        stored_samples(plain)


def test_detect_contacts_without_captured_motion_says_so_and_changes_nothing(empty_scene):
    import bpy

    _, lattice = _built(bpy)
    item = lattice.spacewarp.contacts.add()
    item.foot, item.start, item.end = "rig:foot.L", 3, 5
    del lattice["_spacewarp_samples"]
    message = (
        f"Cannot detect contacts: '{lattice.name}' has no captured motion: build the lattice again"
    )
    with pytest.raises(RuntimeError, match=message) as error:
        bpy.ops.spacewarp.detect_contacts()
    assert "Traceback" not in str(error.value)
    assert [(c.foot, c.start, c.end) for c in lattice.spacewarp.contacts] == [("rig:foot.L", 3, 5)]


def test_a_lattice_scaled_flat_is_reported_by_bake_and_nothing_is_baked(empty_scene):
    import bpy

    mover, lattice = _built(bpy)
    before = _keys(mover)
    lattice.scale.z = 0.0
    bpy.context.view_layer.update()
    with pytest.raises(RuntimeError, match="the lattice box has zero size along an axis") as error:
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    assert "Traceback" not in str(error.value)
    assert _keys(mover) == before
    assert not len(lattice.spacewarp.sources)


def test_bad_pins_are_reported_and_the_lattice_keeps_its_shape(empty_scene):
    import bpy

    _, lattice = _built(bpy)
    before = _co_deform(lattice)
    with pytest.raises(RuntimeError, match="has no pins: add one first"):
        bpy.ops.spacewarp.solve_pins(lattice=lattice.name)
    with pytest.raises(RuntimeError, match="Nobody: not a control of"):
        bpy.ops.spacewarp.add_pin(lattice=lattice.name, control="Nobody")
    np.testing.assert_array_equal(_co_deform(lattice), before)
    assert not len(lattice.spacewarp.pins)


@pytest.mark.parametrize(
    ("operator", "name", "kind"),
    [
        ("revert", "revert", ValueError),
        ("solve_pins", "solve_lattice", ValueError),
        ("check_lattice", "kernel_lattice", ValueError),
        ("detect_contacts", "redetect_contacts", KeyError),
    ],
)
def test_a_bug_under_an_operator_is_not_reported_as_bad_input(
    empty_scene, addon, monkeypatch, operator, name, kind
):
    import bpy

    _, lattice = _built(bpy)

    def broken(*_args, **_options):
        raise kind("a bug, not the user's input")

    monkeypatch.setattr(_module(addon, "ui.operators"), name, broken)
    call = getattr(bpy.ops.spacewarp, operator)
    options = {} if operator == "detect_contacts" else {"lattice": lattice.name}
    with pytest.raises(RuntimeError) as error:
        call(**options)
    text = str(error.value)
    assert "Traceback" in text and f"{kind.__name__}: " in text, text


def test_a_preview_that_cannot_start_is_switched_off_and_says_why(empty_scene, addon, capfd):
    import bpy

    mover, lattice = _built(bpy)
    del lattice["_spacewarp_samples"]
    location = tuple(mover.location)
    lattice.spacewarp.preview = True
    assert not lattice.spacewarp.preview
    assert lattice.name not in _module(addon, "scene.preview.live").running
    assert tuple(mover.location) == location
    said = capfd.readouterr().err
    assert f"Spacewarp: Live preview off: '{lattice.name}' has no captured motion" in said


def test_unmodeled_is_no_input_error_and_non_finite_keys_is_one(addon):
    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.blender.actions import NonFiniteKeys
    from spacewarp_addon.scene.capture.constraint_model import Unmodeled

    assert not issubclass(Unmodeled, ValueError)
    assert issubclass(NonFiniteKeys, InputError)


#: The batch with the layer bake replaced: it raises an InputError deep in the
#: scene (``input``) or a plain ValueError, as a bug would (``bug``).
_BATCH_WITH_DEEP_ERROR = textwrap.dedent(
    """
    import sys

    root, mode = sys.argv[1], sys.argv[2]
    sys.path[:0] = [root + "/scripts", root]
    import spacewarp_batch
    from spacewarp_addon.scene.bake import layer
    from spacewarp_addon.scene.blender.actions import NonFiniteKeys

    def bake_layer(*_args, **_options):
        if mode == "input":
            raise NonFiniteKeys("location[0]: the keys to write are not all finite numbers")
        raise ValueError("a bug deep in the bake")
        yield

    layer.bake_layer = bake_layer
    spacewarp_batch.exit_now(spacewarp_batch.main([sys.argv[0], *sys.argv[3:]]))
    """
)


def test_the_batch_exits_2_for_an_input_error_deep_in_the_scene_and_1_for_a_bug(tmp_path):
    script = tmp_path / "batch_with_deep_error.py"
    script.write_text(_BATCH_WITH_DEEP_ERROR)
    out = tmp_path / "out.blend"
    options = ("--preset", PRESET, "--frames", "1:20", "--plants", "off", "--target", "layer")
    refused = batch(ROOT, "input", WALK, *options, "-o", out, script=script)
    line = one_line_bad_input(refused)
    assert line == ("spacewarp_batch: location[0]: the keys to write are not all finite numbers"), (
        refused.stderr[-2000:]
    )
    assert not out.exists()
    failed = batch(ROOT, "bug", WALK, *options, "-o", out, script=script)
    assert failed.returncode == 1, failed.stderr[-2000:]
    assert "Traceback" in failed.stderr and "ValueError: a bug deep in the bake" in failed.stderr
    assert not out.exists()


def test_the_preview_prepares_its_weights_again_only_for_another_rest_lattice(
    empty_scene, addon, monkeypatch
):
    import bpy

    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

    live = _module(addon, "scene.preview.live")
    mover, lattice = _built(bpy)
    rest = kernel_lattice(lattice)
    points = rest.rest_points.copy()
    points[..., 2] += 0.3 * np.arange(points.shape[0])[:, None, None]  # a shear along X
    write_points(lattice, rest.with_points(points))
    context = bpy.context
    context.scene.frame_set(6)
    preview = live.start(context, lattice)
    first = preview._warp
    before = tuple(mover.location)
    lattice.scale.x *= 1.5  # another rest box: the weights are computed again
    context.view_layer.update()
    preview.refresh(context)
    preview.apply(context)
    assert preview._warp is not first
    shown = tuple(mover.location)
    assert shown != pytest.approx(before, abs=1e-3)  # the warp moved with the box
    live.stop(context, lattice.name)
    live.start(context, lattice)
    assert tuple(mover.location) == pytest.approx(shown, abs=1e-6)  # float32 channels
    # A ValueError of a bug is not taken for a changed rest lattice.
    preview = live.running[lattice.name]

    def broken(_lattice):
        raise ValueError("a bug, not another rest lattice")

    monkeypatch.setattr(preview._warp, "warp", broken)
    lattice.scale.y *= 1.5
    context.view_layer.update()
    with pytest.raises(ValueError, match="a bug"):
        preview.refresh(context)
    live.stop(context, lattice.name)


def test_the_jobs_runner_reads_json_through_the_kernel_without_loading_numpy(tmp_path):
    import subprocess

    jobs = tmp_path / "jobs.json"
    jobs.write_text('[{"input": "a.bvh", "output": "a.blend", "output": "b.blend"}]')
    probe = (
        "import sys\n"
        f"sys.path.insert(0, {str(ROOT / 'scripts')!r})\n"
        "import spacewarp_batch\n"
        "try:\n"
        f"    spacewarp_batch.read_jobs({str(jobs)!r})\n"
        "except spacewarp_batch._refused() as error:\n"
        "    print(error)\n"
        "print('numpy' in sys.modules)\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    said, numpy_loaded = result.stdout.splitlines()
    assert said == f"--jobs: {str(jobs)!r} has a duplicate key 'output'"
    assert numpy_loaded == "False"
