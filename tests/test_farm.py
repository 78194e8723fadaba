"""The farm template: an Open Job Description job with one task per job of a
JOBS.json, checked and run locally with the openjd command-line tool."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import BATCH, KICK, OPENJD, PRESET, ROOT, TEMPLATE, WALK, needs_openjd
from scenes import comparable_report, same_document

pytestmark = pytest.mark.blender


@needs_openjd
def test_the_template_passes_openjd_check():
    result = subprocess.run([OPENJD, "check", str(TEMPLATE)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "passes validation" in result.stdout


@needs_openjd
def test_the_template_runs_each_job_as_the_batch_command_does(tmp_path, addon):
    import bpy

    import numpy as np

    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    jobs = [
        {"input": str(WALK), "preset": str(PRESET), "frames": "2:60", "output": "walk.blend",
         "report": "walk.json"},
        {"input": str(KICK), "preset": str(PRESET), "frames": "1:50", "output": "kick.blend",
         "report": "kick.json"},
    ]  # fmt: skip
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    params = {
        "Jobs": str(tmp_path / "jobs.json"),
        "JobCount": 2,
        "Checkout": str(ROOT),
        "Python": sys.executable,
    }
    run = subprocess.run(
        [OPENJD, "run", str(TEMPLATE), "--job-param", json.dumps(params)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert run.stdout.count("spacewarp_batch: wrote") == 2
    for job in jobs:
        name = Path(job["output"]).stem
        by_hand = subprocess.run(
            [sys.executable, str(BATCH), job["input"], "--preset", job["preset"], "--frames",
             job["frames"], "-o", tmp_path / f"{name}-hand.blend", "--report",
             tmp_path / f"{name}-hand.json"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert by_hand.returncode == 0, by_hand.stderr[-2000:]
        farm = json.loads((tmp_path / job["report"]).read_text())
        hand = json.loads((tmp_path / f"{name}-hand.json").read_text())
        assert same_document(comparable_report(farm), comparable_report(hand)), (farm, hand)
        keys = []
        for path in (tmp_path / job["output"], tmp_path / f"{name}-hand.blend"):
            bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
            rig = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
            keys.append(
                {
                    (f.data_path, f.array_index): key_values(f)
                    for f in channelbag(rig, create=False).fcurves
                }
            )
        assert keys[0].keys() == keys[1].keys()
        for key in keys[0]:
            np.testing.assert_array_equal(keys[0][key], keys[1][key])
