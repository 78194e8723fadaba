"""Run the batch command the way ``blender --background INPUT.blend --python
scripts/spacewarp_batch.py -- OPTIONS`` does: Blender has opened INPUT (scripts
off) before the script runs, and the script's options follow ``--`` in sys.argv.

    python as_blender.py INPUT.blend BATCH_SCRIPT [OPTIONS...]
"""

import runpy
import sys

import bpy

source, script, options = sys.argv[1], sys.argv[2], sys.argv[3:]
bpy.ops.wm.open_mainfile(filepath=source, load_ui=False, use_scripts=False)
sys.argv = ["blender", "--background", source, "--python", script, "--", *options]
try:
    runpy.run_path(script, run_name="__main__")
except SystemExit as exit_status:
    sys.exit(exit_status.code)
