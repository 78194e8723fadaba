"""Spacewarp batch: warp clips headless, for pipelines, crowds and render farms.

Run either way, with the same options and results:

    blender --background INPUT.blend --python scripts/spacewarp_batch.py -- [options]
    python scripts/spacewarp_batch.py INPUT [options]          # with the bpy wheel

INPUT is a .blend (opened with Python script auto-execution off), or a .bvh or
.fbx clip imported with Blender's bundled importers. See ``--help`` (EPILOG
below) for exit codes, the jobs file and an example.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import importlib.util
import json
import math
import os
import re
import shlex
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2
#: A pin or a followed path missed by more than --pin-tolerance (without --allow-miss).
EXIT_PINS_MISSED = 4
#: Exit status after a signal: 128 + its number, as shells report it (SIGINT
#: 130, SIGTERM 143, SIGHUP 129, SIGQUIT 131; the last two where they exist).
EXIT_INTERRUPTED = {
    getattr(signal, name): 128 + getattr(signal, name)
    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
    if hasattr(signal, name)
}
INPUT_KINDS = (".blend", ".bvh", ".fbx")
#: The options that name files this command writes, by argparse name.
OUTPUT_OPTIONS = ("output", "report", "plot", "export_bvh", "export_fbx")
#: Options holding paths: resolved against a jobs file's folder.
PATH_OPTIONS = ("input", "preset", "follow_points", *OUTPUT_OPTIONS)
#: Options that belong to the whole run, never to one job of a jobs file.
RUN_OPTIONS = ("jobs", "workers", "print_jobs", "job_index", "verbose")
#: The most frames one run captures.
MAX_FRAMES = 100_000
#: --amount of --variations by default, in box fractions.
DEFAULT_AMOUNT = 0.02
#: --strict: every output written, but the report found warnings.
EXIT_WARNINGS = 3
#: The largest side input (preset, points or jobs file) read, in bytes.
MAX_SIDE_INPUT = 64 << 20
#: BVH frame times accepted, in seconds: 1 to 1000 frames a second.
BVH_FRAME_TIMES = (0.001, 1.0)
#: The largest magnitude of a BVH motion value (offsets in the clip's units,
#: degrees): beyond it, Blender's single-precision matrices lose the motion.
MAX_BVH_VALUE = 1e7
#: The largest magnitude of a world coordinate given (pin targets, path points),
#: in scene units: 10,000 km in metres, where single precision keeps metres.
MAX_COORDINATE = 1e7

EPILOG = """\
exit status:
  0    every output written
  1    failure (a bug, a full disk, an exporter error): nothing written
  2    bad input (the reason on stderr, one line): nothing written
  3    with --strict: every output written, but the report found warnings
       (stretch, shrink or fold frames, feet out of reach, pins missed, feet
       not planted), named on the summary line
  4    a pin or a followed path missed by more than --pin-tolerance (a line per
       pin on stderr: which, by how much, what would help): nothing written,
       unless --allow-miss (then written, exit 0, the lines kept as warnings)
  130  interrupted by Ctrl+C (SIGINT), 143 by SIGTERM, 129 by SIGHUP, 131 by
       SIGQUIT (128 + the signal's number), also inside Blender's importers and
       exporters: nothing written, no temporary left, no job left running
       (with --jobs, the jobs done before keep their outputs)

Outputs are written under temporary names and renamed together once all exist,
through a handle on each folder taken when it was checked (a folder moved or
replaced by a link meanwhile is a failure, nothing written); no output may be
the input, the preset, the points file or another output, and each is named for
what it writes (-o a .blend, --export-fbx a .fbx, --export-bvh a .bvh). The
last line names every file written.

jobs file (--jobs JOBS.json): a JSON list of objects, one per job, with
"input", "output" and any other option by its long name (dashes or
underscores); relative paths are relative to the jobs file's folder:
  [{"input": "walk.bvh", "output": "walk.blend", "preset": "curve.json",
    "frames": "1:100", "controls": ["walk:Hips"]}]
--jobs runs every job as its own process (--workers at a time) and prints a
line per job as it ends, "[ended/total] job N: ..." (ended: the jobs ended so
far; N: the job's place in the file): "[1/5] job 3: done: ... wrote a.blend",
"[2/5] job 1: bad input (exit 2): ...", "[3/5] job 4: failed (exit 1): ..."
(with its last line; a failure's earlier output follows on stderr), then a
summary; it exits 0 only if every job did, 2 if the only problems were bad
input, else 1. No job's output may be another job's output or input (also
through a link), nor lie in a missing folder: bad input, before any job runs.
A signal stops the running jobs; the lines then say which jobs were done
(their outputs complete, kept), which were stopped (nothing of theirs written)
and which never started, and the summary counts them (exit 128 + the signal's
number). A signal that comes once a job's outputs are all in place changes
nothing: it says what it wrote and exits as it would have. --workers is at
most 4 per CPU; however the run ends (a signal, a job that cannot start), no
job outlives it. --print-jobs prints one
self-contained command line per job instead (one task each on a render farm);
--job-index N runs job N (1-based) of the file in this process.

example:
  spacewarp_batch.py walk.bvh --preset demo/curve_walk.json -o out.blend --report r.json
"""


class BadInput(Exception):
    """Input the batch refuses, with the reason: exit status 2, nothing written.
    The batch's own (options, files, what it checks before Blender works); the
    add-on's ``InputError`` from below exits 2 the same way (``_refused``)."""

    def __str__(self) -> str:
        return one_line(super().__str__())  # one line on stderr, whatever it quotes


class OutputsMoved(Exception):
    """An output's folder is no longer the folder checked (moved away, or
    replaced by a link, during the run): exit status 1, nothing written."""


class PinsMissed(Exception):
    """Pins or a path missed by more than the tolerance: exit 4, nothing
    written (unless --allow-miss); ``lines`` say which, by how much, what helps."""

    def __init__(self, lines: list[str]):
        super().__init__("; ".join(lines))
        self.lines = lines


class Interrupted(BaseException):
    """SIGINT, SIGTERM, SIGHUP or SIGQUIT arrived: unwind (cleaning up), then
    exit 128 + its number.

    A BaseException, so that no ``except Exception`` on the way swallows it."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


#: The signal that arrived, if any: raised again at the next stage, in case it
#: came while Blender ran a Python callback of its own (which swallows errors).
_received: list[int] = []


#: One entry per open ``signals_held`` block, and one while the jobs runner
#: loops: within one, a signal that reaches the handler only waits (raised by
#: the block's end or by ``stop_if_interrupted``, at a point that holds no lock).
_held: list[int] = []


def _interrupt(signum, _frame):
    _received.append(signum)
    if _held:
        return  # inside signals_held: raised as the block ends
    if _received[:-1] and sys.exc_info()[1] is not None:
        return  # a second signal as the first unwinds (in an except block): cleanup goes on
    raise Interrupted(signum)


def stop_if_interrupted() -> None:
    """Raise ``Interrupted`` if a signal arrived and was swallowed on the way."""
    if _received:
        raise Interrupted(_received[0])


def catch_signals() -> None:
    """Ctrl+C, SIGTERM, SIGHUP (the terminal closed) and SIGQUIT unwind the run
    (Blender's own handler ignores the first two; the others would end the
    process on the spot, leaving temporaries and children behind)."""
    for signum in EXIT_INTERRUPTED:
        signal.signal(signum, _interrupt)


@contextlib.contextmanager
def signals_held():
    """The signals above wait within the block, so that cleanup runs whole;
    one that arrived meanwhile is raised as the block ends. Threads started
    within the block never take them (they keep the block's signal mask)."""
    mask = getattr(signal, "pthread_sigmask", None)
    before = len(_received)
    previous = mask(signal.SIG_BLOCK, ()) if mask else None  # the mask as it is
    _held.append(before)
    try:
        if mask:
            mask(signal.SIG_BLOCK, EXIT_INTERRUPTED)
        yield
    finally:
        _held.pop()
        if mask:
            mask(signal.SIG_SETMASK, previous)  # one blocked meanwhile is handled here
    if len(_received) > before and not _held:  # one that came through another thread
        if not (before and sys.exc_info()[1] is not None):  # unless the first one unwinds
            raise Interrupted(_received[before])


def interrupted_status() -> int | None:
    """The exit status of a signal that arrived, if one did: also when it came
    inside Blender's own importer or exporter, which turns it into an error of
    its own (a RuntimeError, a failed import read as bad input)."""
    if not _received:
        return None
    signum = _received[0]
    name = signal.Signals(signum).name
    print(f"spacewarp_batch: interrupted ({name}): nothing written", file=sys.stderr)
    return EXIT_INTERRUPTED[signum]


# -- command line ------------------------------------------------------------------------


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a usage error said in one line on stderr (exit 2), as
    every other bad input is; ``--help`` still prints the usage."""

    def error(self, message: str):
        print(f"spacewarp_batch: {one_line(message)} (see --help)", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)


def parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="spacewarp_batch.py",
        usage="spacewarp_batch.py INPUT -o OUT.blend (--preset PRESET.json | --lattice NAME) "
        "[options]\n       spacewarp_batch.py --jobs JOBS.json [--workers N | --print-jobs | "
        "--job-index N]",
        description="Warp the motion of a clip's controls through a lattice and bake it.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", nargs="?", help="INPUT .blend, .bvh or .fbx (with blender: optional)")
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT.blend",
        help="the .blend to write (required; never the input)",
    )
    p.add_argument(
        "--controls",
        action="append",
        default=[],
        metavar="SPEC",
        help="a control to warp: ARMATURE:BONE_GLOB, ARMATURE:@BONE_COLLECTION or OBJECT; "
        "repeatable. Names may contain ':' (char:rig:foot*): the spec splits at the last "
        "':' whose left part is an existing object (default: every animated armature's "
        "bones that move in world space, the animated bones with no animated ancestor)",
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument(
        "--lattice", help="an existing Spacewarp or plain lattice object in the file"
    )
    source.add_argument("--preset", help="a warp preset PRESET.json to apply")
    source.add_argument(
        "--variations",
        type=int,
        metavar="N",
        help="crowd variations: N warps through random smooth lattices, each baked into "
        "its own copy of the actions (<action>.var01 ...), every cell within the stretch "
        "limits (1 to 1000)",
    )
    p.add_argument("--seed", type=int, help="with --variations: variation n uses SEED + n - 1")
    p.add_argument(
        "--amount",
        type=float,
        help="with --variations: the largest offset of a lattice point, in fractions of "
        "the box (more than 0, at most 0.5; default 0.02, what a 4 x 4 x 4 lattice takes "
        "within the 1.15x stretch limit)",
    )
    p.add_argument(
        "--ground-plane",
        action="store_true",
        help="with --variations: offsets in the ground plane only (no lift)",
    )
    p.add_argument(
        "--interpolation",
        choices=("BEZIER", "LINEAR", "CARDINAL", "CATMULL_ROM", "BSPLINE"),
        help="interpolation of the warp (default: the preset's; for --lattice, the "
        "lattice's own Blender type)",
    )
    p.add_argument(
        "--frames",
        metavar="START:END",
        help="frame range (default: the scene's range within the frames the controls' "
        "animation spans)",
    )
    p.add_argument(
        "--plants",
        choices=("on", "off"),
        default="on",
        help="keep feet planted: each foot held still through the warp while it is on the "
        "ground in the source (FK legs solved by two-bone IK, the root lowered the least "
        "where a foot is out of reach; IK foot controls held)",
    )
    p.add_argument(
        "--feet",
        action="append",
        default=[],
        metavar="ARMATURE:BONE_GLOB",
        help="the foot bones of an armature, repeatable (default: found from the skeleton)",
    )
    p.add_argument(
        "--pin",
        action="append",
        default=[],
        metavar="CONTROL@FRAME=X,Y,Z",
        help="pin a control at a frame to a world point (ARMATURE:BONE@FRAME=X,Y,Z or "
        "OBJECT@FRAME=X,Y,Z, scene units), repeatable: the lattice (built, or --lattice as "
        "its starting shape) is solved to meet every pin before the bake",
    )
    p.add_argument(
        "--still-lattice",
        action="store_true",
        help="meet the pins with one still lattice as well as it can (each miss reported) "
        "instead of keying the lattice where they conflict",
    )
    p.add_argument(
        "--pin-tolerance",
        type=float,
        metavar="UNITS",
        help="how far (scene units) a pin or a followed path may be missed (default: 1%% of "
        "the lattice's diagonal); a larger miss exits 4 with nothing written",
    )
    p.add_argument(
        "--allow-miss",
        action="store_true",
        help="write the outputs even when a pin or the path is missed (each miss reported)",
    )
    follow = p.add_mutually_exclusive_group()
    follow.add_argument(
        "--follow",
        metavar="CURVE_OBJECT",
        help="lay the motion along a curve object of the file (its centre line) as "
        "Blender's Curve modifier bends a mesh: the first control's line of travel follows "
        "the curve, sway and heights kept; with no --preset or --lattice, a lattice is "
        "built around the controls for it",
    )
    follow.add_argument(
        "--follow-points", metavar="PATH.json", help="as --follow, along a JSON list of [x, y, z]"
    )
    p.add_argument("--bake", choices=("keep-keys", "all-frames"), default="keep-keys", help=" ")
    p.add_argument(
        "--target",
        choices=("action", "layer"),
        default="action",
        help="action: into the source actions; layer: the sources untouched, the warp on an "
        "NLA track above each (the report lists the tracks)",
    )
    p.add_argument("--location-tolerance", type=float, default=0.001, help="scene units")
    p.add_argument("--rotation-tolerance", type=float, default=0.1, help="degrees")
    p.add_argument("--report", metavar="REPORT.json", help="the report to write")
    p.add_argument("--plot", metavar="PLOT.png", help="top and side views (needs matplotlib)")
    p.add_argument("--export-bvh", metavar="OUT.bvh", help="also export the warped armature")
    p.add_argument("--export-fbx", metavar="OUT.fbx", help="also export the scene")
    p.add_argument("--jobs", metavar="JOBS.json", help="many clips: see 'jobs file' below")
    p.add_argument(
        "--workers", type=int, default=2, help="parallel jobs with --jobs (at most 4 per CPU)"
    )
    p.add_argument("--print-jobs", action="store_true", help="with --jobs: only print them")
    p.add_argument(
        "--job-index", type=int, metavar="N", help="with --jobs: run only job N (1-based)"
    )
    p.add_argument(
        "--verbose", action="store_true", help="show Blender's and the importers' output"
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit 3 when the report found warnings (stretch, shrink or fold frames, feet "
        "out of reach, pins missed, feet not planted); the outputs are written all the same",
    )
    for action in p._actions:
        if action.default not in (None, [], False, argparse.SUPPRESS) and action.help:
            action.help += f" (default: {action.default})"
    return p


def script_arguments(argv: list[str]) -> tuple[list[str], bool]:
    """The batch's own arguments, and whether Blender runs the script (its
    options come after Blender's ``--``)."""
    if "--" in argv:
        split = argv.index("--")
        if {"--python", "-P"} & set(argv[1:split]):
            return argv[split + 1 :], True
    arguments = argv[1:]
    # "python spacewarp_batch.py -- OPTIONS" works too (the farm template's form).
    return (arguments[1:] if arguments[:1] == ["--"] else arguments), False


def parse_frames(text: str | None):
    if text is None:
        return None
    try:
        start, end = (int(x) for x in text.split(":"))
    except ValueError:
        raise BadInput(
            f"--frames: expected START:END as whole numbers, got {shown(text)}"
        ) from None
    if end <= start:
        raise BadInput(f"--frames: the range must span at least two frames, got {shown(text)}")
    if end - start + 1 > MAX_FRAMES:
        raise BadInput(f"--frames {shown(text)}: more than {MAX_FRAMES:,} frames in one run")
    return start, end


def _output_path(path: str, option: str) -> Path:
    """An output's absolute path, checked: a writable folder, and nothing there
    but (at most) a regular file it may replace."""
    target = Path(os.path.abspath(path))
    _check_name_length(target, option)
    folder = target.parent
    if not folder.is_dir():
        raise BadInput(f"{option}: the folder {folder} does not exist")
    if os.path.realpath(folder).startswith(PSEUDO_FOLDERS):
        raise BadInput(f"{option}: {folder} is not a real folder (the system's /proc or /sys)")
    if not os.access(folder, os.W_OK):
        raise BadInput(f"{option}: cannot write in {folder}")
    if os.path.lexists(target):
        mode = os.stat(target).st_mode if target.exists() else 0
        if stat.S_ISDIR(mode):
            raise BadInput(f"{option}: {target} is a folder")
        if not mode:
            link = shown(os.readlink(target), path=True)
            raise BadInput(f"{option}: {target} is a link to nothing (to {link}, which is missing)")
        if os.path.islink(target):  # /dev/stdout: the rename would put a file in its place
            link = shown(os.readlink(target), path=True)
            raise BadInput(
                f"{option}: {target} is a link (to {link}); an output never replaces a link: "
                "give the file's own path"
            )
        if not stat.S_ISREG(mode):
            raise BadInput(f"{option}: {target} is not a regular file (a device, pipe or socket)")
    return target


#: Folders of the system's pseudo file systems: no output is written there.
PSEUDO_FOLDERS = ("/proc/", "/sys/", "/dev/fd/")


def _check_name_length(path: Path, what: str) -> None:
    """BadInput when the file system refuses ``path`` as too long a name (a part
    over 255 bytes, or all of it over 4096), shown short."""
    try:
        os.lstat(path)
    except OSError as error:
        if error.errno == errno.ENAMETOOLONG:
            raise BadInput(f"{what}: the name is too long: {shown(path, path=True)}") from None


def _same_file(a: Path, b: Path) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    with contextlib.suppress(OSError):
        return os.path.samefile(a, b)
    return False


def check_outputs(args, source: Path | None) -> dict[str, Path]:
    """Every output option's checked path: none the input (also through a link or
    another spelling), no two the same file."""
    outputs = {}
    for option in OUTPUT_OPTIONS:
        value = getattr(args, option)
        if value:
            flag = "-o/--output" if option == "output" else "--" + option.replace("_", "-")
            outputs[option] = (flag, _output_path(value, flag))
    checked = {}
    for option, (flag, path) in outputs.items():
        if source is not None and _same_file(path, source):
            raise BadInput(f"{flag}: {path} is the input; the input is never overwritten")
        for other, other_path in checked.items():
            if _same_file(path, other_path):
                raise BadInput(f"{flag}: {path} is also given as --{other.replace('_', '-')}")
        _check_side_inputs(args, flag, path)
        checked[option] = path
    _check_kinds(checked)
    for path in checked.values():
        OutputFolder.of(path.parent)  # a handle on each folder, as checked
    return checked


#: The suffix each output needs, by argparse name: what its writer writes.
OUTPUT_KINDS = {"output": ".blend", "export_fbx": ".fbx", "export_bvh": ".bvh"}


def _check_kinds(outputs: dict[str, Path]) -> None:
    """BadInput for an output named for another format (-o walk.fbx would be a
    .blend under that name)."""
    for option, suffix in OUTPUT_KINDS.items():
        path = outputs.get(option)
        if path is None or path.suffix.lower() == suffix:
            continue
        flag = "-o/--output" if option == "output" else "--" + option.replace("_", "-")
        if option == "output":
            others = {v: k for k, v in OUTPUT_KINDS.items()}
            other = others.get(path.suffix.lower())
            hint = f"; for a {path.suffix} give --{other.replace('_', '-')}" if other else ""
            raise BadInput(f"{flag}: {path.name} is not OUT.blend (it writes a .blend){hint}")
        raise BadInput(f"{flag}: {path.name} does not end in {suffix} (it writes {suffix})")


def _check_side_inputs(args, flag: str, path: Path) -> None:
    """BadInput for an output that is the preset or the points file read."""
    for option in ("preset", "follow_points"):
        value = getattr(args, option, None)
        if value and _same_file(path, Path(os.path.abspath(value))):
            name = "--" + option.replace("_", "-")
            raise BadInput(f"{flag}: {path} is the {name} file; an input is never overwritten")


def read_json(path: str, what: str):
    """A JSON document from the side input ``path``; BadInput or the add-on's
    InputError (both exit 2) for anything that is not one, or whose objects
    repeat a key."""
    data = read_side_input(path, what)
    return _standalone_kernel("errors").parse_json(data, f"{what}: {shown(path, path=True)}")


def _standalone_kernel(name: str):
    """The add-on's ``kernel/<name>.py`` for a module of the standard library
    only (``messages``, ``errors``, which imports ``messages``), loaded under
    its own name without the rest of the kernel: the jobs runner reads JSON
    and quotes values without NumPy, whose threads must not run where it
    forks the jobs. The kernel, imported later, uses these same modules."""
    if name == "errors":
        _standalone_kernel("messages")
    full = f"spacewarp_addon.kernel.{name}"
    if full not in sys.modules:
        path = ROOT / "spacewarp_addon" / "kernel" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(full, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[full]
            raise
    return sys.modules[full]


def shown(value, path: bool = False) -> str:
    """A user's value as every message shows it: quoted, one line, short (a
    file's ``path`` a little longer)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    messages = _standalone_kernel("messages")
    limit = messages.PATH_LENGTH if path else messages.SHOWN_LENGTH
    return messages.shown(str(value) if path else value, limit)


def one_line(text) -> str:
    """``text`` with its line breaks escaped: a line the batch prints is one line
    (a path or name from elsewhere never prints a line of its own)."""
    text = str(text).replace("\r", "\\r").replace("\n", "\\n")
    # A name's bytes that are not UTF-8 (kept by Python as lone surrogates) as \xNN.
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def read_side_input(path: str, what: str) -> bytes:
    """The bytes of a side input (a preset, points or jobs file): BadInput
    unless it is a regular file of at most ``MAX_SIDE_INPUT`` bytes. Opened
    without blocking and checked through the handle, so a FIFO or a device is
    never waited on or read."""
    try:
        handle = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as error:
        raise BadInput(f"{what}: {error.strerror or error}: {shown(path, path=True)}") from None
    info = os.fstat(handle)
    if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_SIDE_INPUT:
        os.close(handle)
        if stat.S_ISREG(info.st_mode):
            raise BadInput(
                f"{what}: {shown(path, path=True)} is larger than {MAX_SIDE_INPUT >> 20} MB"
            )
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "a device, pipe or socket"
        raise BadInput(f"{what}: {shown(path, path=True)} is not a regular file ({kind})")
    with os.fdopen(handle, "rb") as opened:
        try:
            data = opened.read(MAX_SIDE_INPUT + 1)
        except OSError as error:
            raise BadInput(f"{what}: {error.strerror or error}: {shown(path, path=True)}") from None
    if len(data) > MAX_SIDE_INPUT:  # it grew since
        raise BadInput(f"{what}: {shown(path, path=True)} is larger than {MAX_SIDE_INPUT >> 20} MB")
    return data


def read_points(path: str):
    """World points (N, 3) of a --follow-points JSON list of [x, y, z]."""
    import numpy as np

    data = read_json(path, "--follow-points")
    if not _coordinates(data):
        data = None  # true and false are no coordinates (NumPy would take them as 1 and 0)
    try:
        points = np.array(data, dtype=float)
    except (TypeError, ValueError, OverflowError, RecursionError):
        points = None  # not numbers, ragged, or an integer no float holds
    if points is None or points.ndim != 2 or points.shape[1:] != (3,) or len(points) < 2:
        raise BadInput(
            f"--follow-points: {shown(path, path=True)} must be a list of at least two [x, y, z]"
        )
    if not (np.abs(points) <= MAX_COORDINATE).all():
        raise BadInput(
            f"--follow-points: {shown(path, path=True)} holds numbers that are not finite or "
            f"beyond ±{MAX_COORDINATE:g} scene units"
        )
    return points


def _coordinates(data) -> bool:
    """Whether a JSON document is a list of lists of numbers (no booleans)."""
    return isinstance(data, list) and all(
        isinstance(point, list)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in point)
        for point in data
    )


def _check_variations(args) -> None:
    if args.variations is None:
        for name in ("seed", "amount"):
            if getattr(args, name) is not None:
                raise BadInput(f"--{name} goes with --variations")
        if args.ground_plane:
            raise BadInput("--ground-plane goes with --variations")
        return
    if not 1 <= args.variations <= 1000:
        raise BadInput(f"--variations: expected 1 to 1000, got {args.variations}")
    if args.seed is not None and args.seed < 0:
        raise BadInput(f"--seed: expected a whole number from 0, got {args.seed}")
    amount = DEFAULT_AMOUNT if args.amount is None else args.amount
    if not 0.0 < amount <= 0.5:
        raise BadInput(
            f"--amount: expected more than 0 and at most 0.5 box fractions, got {amount}"
        )


@dataclasses.dataclass(frozen=True)
class Checked:
    """What ``validate`` found: the input, the outputs, the preset, frames,
    pins ((control label, frame, (x, y, z))) and a path's points."""

    source: Path | None
    outputs: dict[str, Path]
    preset: object
    frames: tuple[int, int] | None
    pins: tuple = ()
    path_points: object = None


def parse_pin(spec: str) -> tuple[str, int, tuple[float, float, float]]:
    """(control label, frame, target) of ``CONTROL@FRAME=X,Y,Z``; BadInput when not."""
    left, equals, numbers = spec.rpartition("=")
    control, at, frame = left.rpartition("@")
    if not (equals and at and control):
        raise BadInput(f"--pin {shown(spec)}: expected CONTROL@FRAME=X,Y,Z")
    try:
        frame_number = int(frame)
        target = tuple(float(v) for v in numbers.split(","))
    except ValueError:
        raise BadInput(f"--pin {shown(spec)}: expected CONTROL@FRAME=X,Y,Z with numbers") from None
    if len(target) != 3 or not all(abs(v) <= MAX_COORDINATE for v in target):
        raise BadInput(
            f"--pin {shown(spec)}: the target must be three finite numbers within "
            f"±{MAX_COORDINATE:g} scene units"
        )
    return control, frame_number, target


def _follows(args) -> bool:
    """Whether a path to follow is given (--follow or --follow-points)."""
    return bool(args.follow or args.follow_points)


def validate(args, blender: bool) -> Checked:
    """Everything checkable before Blender works: paths, options, the preset."""
    sys.path.insert(0, str(ROOT))
    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.kernel.preset import Preset

    if args.input is None and not blender:
        raise BadInput("INPUT is required (a .blend, .bvh or .fbx)")
    source = None
    if args.input is not None:
        source = Path(os.path.abspath(args.input))
        _check_name_length(source, "INPUT")
        if not source.is_file():
            raise BadInput(f"INPUT: no file {shown(source, path=True)}")
        if source.suffix.lower() not in INPUT_KINDS:
            raise BadInput(f"INPUT: expected {', '.join(INPUT_KINDS)}, got {shown(source.name)}")
        if source.suffix.lower() == ".bvh":
            _check_bvh(source)
    if not args.output:
        raise BadInput("-o/--output is required")
    outputs = check_outputs(args, source)
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise BadInput("--plot needs matplotlib (pip install matplotlib)") from None
    preset = None
    if args.preset:
        document = read_json(args.preset, "--preset")
        try:
            preset = Preset.from_dict(document)
        except InputError as error:  # a field of the preset: named with the option
            raise BadInput(f"--preset: {error}") from None
    elif not (args.lattice or args.variations is not None or args.pin or _follows(args)):
        raise BadInput(
            "give the warp: --preset PRESET.json, --lattice NAME, --variations N, --pin or --follow"
        )
    _check_variations(args)
    for name in ("location_tolerance", "rotation_tolerance"):
        value = getattr(args, name)
        if not (value > 0 and value < float("inf")):
            raise BadInput(f"--{name.replace('_', '-')}: expected a number > 0, got {value}")
    pins = tuple(parse_pin(spec) for spec in args.pin)
    tolerance = args.pin_tolerance
    if tolerance is not None and not (tolerance > 0 and tolerance < float("inf")):
        raise BadInput(f"--pin-tolerance: expected a number > 0, got {tolerance}")
    path_points = None
    if args.follow_points:
        path_points = read_points(args.follow_points)
    if (pins or args.follow or path_points is not None) and args.variations is not None:
        raise BadInput("--pin and --follow shape one lattice: not with --variations")
    return Checked(source, outputs, preset, parse_frames(args.frames), pins, path_points)


# -- in Blender ------------------------------------------------------------------------


@contextlib.contextmanager
def quiet(verbose: bool):
    """Blender's and the importers' own output (printed by C code too) off
    within the block, unless ``verbose``."""
    if verbose:
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def _enable_addon():
    import addon_utils

    def fail(error):
        raise error

    sys.path.insert(0, str(ROOT))
    addon_utils.enable("spacewarp_addon", default_set=True, handle_error=fail)


def load(source: Path | None, blender: bool) -> None:
    """Open or import INPUT (a .blend Blender opened already is kept)."""
    import bpy

    # No driver expression or text block of a file from elsewhere runs.
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    if source is None:
        return
    kind = source.suffix.lower()
    if kind == ".blend":
        if blender and _same_file(Path(bpy.data.filepath or "."), source):
            return
        try:
            bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False, use_scripts=False)
        except RuntimeError:
            raise BadInput(f"INPUT: {source.name} is not a readable .blend file") from None
        return
    bpy.ops.wm.read_homefile(use_empty=True)
    try:
        if kind == ".bvh":
            result = bpy.ops.import_anim.bvh(
                filepath=str(source), update_scene_duration=True, update_scene_fps=True
            )
        else:
            result = bpy.ops.import_scene.fbx(filepath=str(source))
    except Exception:  # the importers raise anything on a broken file
        raise BadInput(f"INPUT: Blender could not import {source.name}") from None
    if result != {"FINISHED"}:
        raise BadInput(f"INPUT: Blender could not import {source.name}")
    if kind == ".fbx":  # a BVH's numbers were checked in its text already
        _check_finite_animation(source)


def _check_bvh(source: Path) -> None:
    """BadInput unless the file is BVH text of at least two frames, a frame time
    of 1 to 1000 fps and motion numbers all finite and within ``MAX_BVH_VALUE``
    (Blender's importer turns NaN into rotations of its own without a word)."""
    import numpy as np

    name = shown(source.name)
    try:
        data = source.read_bytes()
    except OSError as error:
        raise BadInput(f"INPUT: {error.strerror}: {shown(source, path=True)}") from None
    text = data.decode("utf-8", errors="replace")
    head, _, motion = text.partition("MOTION")
    if not head.lstrip().startswith("HIERARCHY") or not motion:
        raise BadInput(f"INPUT: {name} is not a BVH file (no HIERARCHY and MOTION)")
    _check_bvh_utf8(name, data)
    lines = motion.splitlines()
    frame_time = next((i for i, line in enumerate(lines) if "Frame Time" in line), None)
    if frame_time is None:
        raise BadInput(f"INPUT: {name} is not a BVH file (no Frame Time)")
    _check_bvh_frame_time(name, lines[frame_time])
    first_row = (
        head.count("\n") + 1 + frame_time + 1
    )  # the file's line number of lines[frame_time + 1]
    _check_bvh_rows(name, head, lines[frame_time + 1 :], first_row)
    values = np.array(" ".join(lines[frame_time + 1 :]).split(), dtype=float)
    if not np.isfinite(values).all():
        raise BadInput(f"INPUT: {name} holds non-finite motion values (NaN or inf)")
    if len(values) and np.abs(values).max() > MAX_BVH_VALUE:
        raise BadInput(
            f"INPUT: {name} holds a motion value of {np.abs(values).max():g}, beyond "
            f"the {MAX_BVH_VALUE:g} a clip's offsets and degrees stay within"
        )
    frames = sum(1 for line in lines[frame_time + 1 :] if line.strip())
    if frames < 2:
        held = "only one frame" if frames == 1 else "no frames"
        raise BadInput(f"INPUT: {name} holds {held}; a warp needs at least two")
    _check_bvh_frame_count(name, lines[:frame_time], frames)


def _check_bvh_utf8(name: str, data: bytes) -> None:
    """BadInput naming the line of a BVH's first byte that is not UTF-8 (a
    Latin-1 joint name: Blender's importer fails on it without saying where)."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as error:
        line = data.count(b"\n", 0, error.start) + 1
        byte = data[error.start]
        raise BadInput(
            f"INPUT: {name}: line {line} is not UTF-8 text (byte 0x{byte:02x}; a Latin-1 name?)"
        ) from None


def _check_bvh_rows(name: str, head: str, rows: list[str], first_line: int) -> None:
    """BadInput naming the first motion row (its line number in the file) that
    holds a value that is no number, or more or fewer values than the
    hierarchy's CHANNELS add up to. Blank rows are passed over."""
    import numpy as np

    words = head.split()
    channels = sum(
        int(words[i + 1])
        for i, word in enumerate(words[:-1])
        if word == "CHANNELS" and words[i + 1].isdigit()
    )
    for number, row in enumerate(rows, first_line):
        values = row.split()
        if not values:
            continue
        try:
            numbers = np.array(values, dtype=float)
        except ValueError:
            value = next(v for v in values if not _is_number(v))
            raise BadInput(
                f"INPUT: {name}: line {number}: motion value {shown(value)} is not a number"
            ) from None
        if not np.isfinite(numbers).all():
            raise BadInput(
                f"INPUT: {name}: line {number} holds a non-finite motion value (NaN or inf)"
            )
        if channels and len(values) != channels:
            raise BadInput(
                f"INPUT: {name}: line {number} holds {len(values)} motion values; the "
                f"hierarchy's CHANNELS add up to {channels}"
            )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_bvh_frame_count(name: str, header: list[str], frames: int) -> None:
    """BadInput when the motion holds fewer rows than its ``Frames: N`` line says
    (a file cut short). More rows pass: some exporters (assimp) count one less."""
    said = next((line for line in header if line.strip().startswith("Frames")), None)
    if said is None:
        return
    try:
        count = int(said.partition(":")[2])
    except ValueError:
        return  # not a count: Blender's importer reads the rows alone too
    if frames < count:
        raise BadInput(
            f"INPUT: {name} says Frames: {count} but holds {frames} (the file is cut short)"
        )


def _check_bvh_frame_time(name: str, line: str) -> None:
    """BadInput unless a BVH ``Frame Time: SECONDS`` line is 1 to 1000 fps."""
    low, high = BVH_FRAME_TIMES
    value = line.partition(":")[2].strip()
    try:
        seconds = float(value)
    except ValueError:
        seconds = math.nan
    if not low <= seconds <= high:
        raise BadInput(
            f"INPUT: {name}: Frame Time {shown(value)} is outside {low:g} to {high:g} s "
            f"(1 to 1000 fps)"
        )


def _check_finite_animation(source: Path) -> None:
    """BadInput if an imported clip holds NaN or infinite key values."""
    import bpy

    import numpy as np

    for action in bpy.data.actions:
        for layer in action.layers:
            for strip in layer.strips:
                for bag in strip.channelbags:
                    for fcurve in bag.fcurves:
                        keys = np.empty(2 * len(fcurve.keyframe_points), np.float32)
                        fcurve.keyframe_points.foreach_get("co", keys)
                        if not np.isfinite(keys).all():
                            raise BadInput(
                                f"INPUT: {source.name} holds non-finite values "
                                f"({fcurve.data_path}[{fcurve.array_index}])"
                            )


def resolve(args, checked: Checked):
    """The controls and the frame range; BadInput when they do not make sense."""
    import bpy

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.blender.actions import animation_span
    from spacewarp_addon.scene.blender.controls import default_controls, resolve_control_specs

    scene = bpy.context.scene
    try:
        refs = resolve_control_specs(args.controls) if args.controls else default_controls(scene)
    except InputError as error:  # named with the option
        raise BadInput(f"--controls {error}") from None
    if not refs:
        raise BadInput("--controls: the file has no animated armature; name the controls")
    spans = [s for s in (animation_span(ob) for ob in {r.object() for r in refs}) if s]
    if not spans:
        raise BadInput("--controls: none of the controls is animated")
    first = round(min(a for a, _ in spans))
    last = round(max(b for _, b in spans))
    if checked.frames is not None:
        start, end = checked.frames
        if end < first or start > last:
            raise BadInput(
                f"--frames {start}:{end}: outside the clip, whose animation spans {first} to {last}"
            )
    else:
        start, end = max(scene.frame_start, first), min(scene.frame_end, last)
        if end <= start:
            raise BadInput(
                f"the scene's frames {scene.frame_start} to {scene.frame_end} miss the "
                f"animation ({first} to {last}): give --frames"
            )
        if end - start + 1 > MAX_FRAMES:
            raise BadInput(f"frames {start} to {end}: more than {MAX_FRAMES:,}; give --frames")
    _check_feet(args.feet)
    if checked.outputs.get("export_bvh") and not any(r.object().type == "ARMATURE" for r in refs):
        raise BadInput("--export-bvh: no armature among the controls")
    return refs, (start, end)


def _check_feet(specs: list[str]) -> None:
    """BadInput unless every --feet names an armature and some of its bones
    (the bones: the Build operator's check, InputError)."""
    import bpy

    from spacewarp_addon.scene.blender.controls import split_object_name
    from spacewarp_addon.scene.session import check_feet

    for spec in specs:
        name, glob = split_object_name(spec)
        ob = bpy.data.objects.get(name)
        if ob is None or ob.type != "ARMATURE" or not glob:
            raise BadInput(
                f"--feet {shown(spec)}: expected ARMATURE:BONE_GLOB with an armature object"
            )
        check_feet(spec, [], "--feet")


class Stages:
    """Seconds per stage of a run, for the report's ``timings``."""

    def __init__(self):
        self.timings: dict[str, float] = {}
        self._clock = time.perf_counter()

    def done(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = round(now - self._clock, 4)
        self._clock = now


def _lattice(context, args, checked: Checked, refs, frames):
    """The Spacewarp lattice of the run: built for a preset or variations, or
    the file's own (a plain one adopted)."""
    import bpy

    from spacewarp_addon.scene.capture.samples import has_samples
    from spacewarp_addon.scene.lattice.lattice_object import is_spacewarp_lattice
    from spacewarp_addon.scene.lattice.presets import apply_preset
    from spacewarp_addon.scene.session import LatticeOptions, adopt_lattice, build_lattice

    preset = checked.preset
    plants = {"plants": args.plants == "on", "feet": ";".join(args.feet)}
    if args.variations is not None or preset is not None or not args.lattice:
        _refuse_layered(refs)
    if args.variations is not None or (preset is None and not args.lattice):
        # Variations, or pins and a path alone: a lattice around the controls.
        options = LatticeOptions(interpolation=args.interpolation or "BEZIER", **plants)
        return build_lattice(context, refs, *frames, options)
    if preset is not None:
        options = LatticeOptions(
            preset.resolution,
            preset.padding,
            preset.orientation,
            args.interpolation or preset.interpolation,
            **plants,
        )
        lattice = build_lattice(context, refs, *frames, options)
        apply_preset(lattice, preset)
        return lattice
    lattice = bpy.data.objects.get(args.lattice)
    if lattice is not None and lattice.type != "LATTICE":
        kind = lattice.type.lower().replace("_", " ")
        a = "an" if kind[0] in "aeiou" else "a"
        raise BadInput(f"--lattice: {shown(args.lattice)} is {a} {kind}, not a lattice")
    if lattice is None:
        raise BadInput(f"--lattice: no lattice object called {shown(args.lattice)}")
    if not (is_spacewarp_lattice(lattice) and has_samples(lattice)):
        adopt_lattice(context, lattice, refs, *frames, args.interpolation, LatticeOptions(**plants))
    else:
        if args.interpolation:
            lattice.spacewarp.interpolation = args.interpolation
        lattice.spacewarp.plants = plants["plants"]
    return lattice


def _refuse_layered(refs) -> None:
    """BadInput where a control's object already plays Spacewarp layers, as a
    file the batch wrote with --target layer: a new lattice would stack its warp
    over the one there (a second track), never replace it."""
    from spacewarp_addon.scene.bake.layer import layer_lattice, layer_tracks

    for ob in dict.fromkeys(ref.object() for ref in refs):
        tracks = layer_tracks(ob)
        if tracks:
            name = layer_lattice(tracks[-1]).name
            raise BadInput(
                f"{shown(ob.name)} already plays Spacewarp layers ({len(tracks)}): "
                f"--lattice {shown(name)} bakes that lattice again, its layer replaced "
                "(or start from the source)"
            )


def warp(args, checked: Checked, refs, frames, stages: Stages):
    """Build or adopt the lattice, apply the preset (or draw the variations),
    solve the pins, bake: (lattice, report, variations, pin report or None)."""
    import bpy

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake
    from spacewarp_addon.scene.variations import make_variations

    context = bpy.context
    variations = []
    lattice = _lattice(context, args, checked, refs, frames)
    stages.done("lattice")
    pins = _solve_pins(context, args, checked, refs, frames, lattice)
    if pins is not None and not pins.met and not args.allow_miss:
        raise PinsMissed(pins.misses())
    scale = context.scene.unit_settings.scale_length or 1.0
    settings = BakeSettings(
        "KEEP_KEYS" if args.bake == "keep-keys" else "ALL_FRAMES",
        "REFINE",
        args.location_tolerance / scale,
        args.rotation_tolerance,
        target=args.target.upper(),
    )
    if args.variations is not None and args.target == "layer":
        raise BadInput(
            "--variations with --target layer: a variation is a whole action of its own "
            "(<action>.var01 ...) for a crowd agent of its own, a layer plays over one "
            "object's source; make variations with --target action (the default)"
        )
    if args.variations is not None:
        amount = DEFAULT_AMOUNT if args.amount is None else args.amount
        variations = make_variations(
            context,
            lattice,
            args.variations,
            args.seed or 0,
            amount,
            settings,
            StretchThresholds(),
            args.ground_plane,
        )
        report = variations[0].report
    else:
        report = bake(context, lattice, settings)
    if checked.source is not None and checked.source.suffix.lower() in (".bvh", ".fbx"):
        # Imported at scale 1: lengths are the file's own units, not metres.
        for each in [report, *(v.report for v in variations)]:
            each.unit_system = "NONE"
    stages.done("bake")
    return lattice, report, variations, pins


def _solve_pins(context, args, checked: Checked, refs, frames, lattice):
    """Pin the controls and follow the path, then solve the lattice: the
    PinReport (None without pins); BadInput for pins that make no sense."""

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice
    from spacewarp_addon.scene.lattice.paths import curve_points, follow_path
    from spacewarp_addon.scene.lattice.pins import Pin, solve_lattice, store_pins, stored_pins

    preset_pins = stored_pins(lattice.spacewarp)  # a preset's, solved with it
    if not (checked.pins or args.follow or checked.path_points is not None):
        if not preset_pins:
            return None
        return solve_lattice(context, lattice, tolerance=args.pin_tolerance)
    labels = {ref.label for ref in refs}
    made = list(preset_pins)
    for control, frame, target in checked.pins:
        label = ControlRef.parse(control).label
        if label not in labels:
            raise BadInput(f"--pin {shown(control)}@{frame}: not one of the controls warped")
        if not frames[0] <= frame <= frames[1]:
            raise BadInput(
                f"--pin {shown(control)}@{frame}: outside the frames {frames[0]} to {frames[1]}"
            )
        made.append(Pin(label, frame, target))
    settings = lattice.spacewarp
    settings.still_lattice = args.still_lattice
    points = kernel_lattice(lattice).points.shape[:3]
    freedom = points[0] * points[1] * points[2]
    per_frame = max((sum(p.frame == f for p in made) for f in {p.frame for p in made}), default=0)
    if per_frame > freedom and not args.still_lattice:
        raise BadInput(
            f"--pin: {per_frame} pins at one frame, more than the lattice's {freedom} points "
            "can meet; give --still-lattice to meet them as well as it can"
        )
    store_pins(settings, made)
    try:
        if args.follow or checked.path_points is not None:
            if args.follow:
                path = curve_points(_follow_curve(args.follow))
            else:
                path = checked.path_points
            return follow_path(context, lattice, path, tolerance=args.pin_tolerance)
        return solve_lattice(context, lattice, tolerance=args.pin_tolerance)
    except InputError as error:  # named with the option
        flag = "--follow" if (args.follow or checked.path_points is not None) else "--pin"
        raise BadInput(f"{flag}: {error}") from None


def _follow_curve(name: str):
    """The --follow curve object; BadInput naming what ``name`` is instead, and
    the file's curve objects (the first few)."""
    import bpy

    ob = bpy.data.objects.get(name)
    if ob is not None and ob.type == "CURVE":
        return ob
    what = f"no object {shown(name)}"
    if ob is not None:
        kind = ob.type.lower().replace("_", " ")
        what = f"{shown(name)} is {'an' if kind[0] in 'aeiou' else 'a'} {kind}, not a curve"
    curves = sorted(o.name for o in bpy.data.objects if o.type == "CURVE")
    listed = ", ".join(shown(c) for c in curves[:5]) + (" ..." if len(curves) > 5 else "")
    have = f"the file's curve objects: {listed}" if curves else "the file has no curve objects"
    raise BadInput(f"--follow: {what}; {have}")


def _miss_warnings(pins) -> list[dict]:
    """A report warning per pin (or path end) missed by more than the tolerance."""
    if pins is None:
        return []
    found = [
        {
            "kind": "pin missed",
            "control": pin.control,
            "frame": pin.frame,
            "distance": residual,
            "frames": [pin.frame],
        }
        for pin, residual in zip(pins.pins, pins.residuals, strict=True)
        if residual > pins.tolerance
    ]
    return found + getattr(pins, "extra_warnings", lambda: [])()


def report_document(
    args, checked, refs, frames, lattice, report, timings, variations=(), pins=None
) -> dict:
    """The --report JSON: settings, per control keys and errors, warnings, timings."""
    import bpy

    warnings = report_warnings(lattice, report, refs) + _miss_warnings(pins)
    source = checked.source
    return {
        "input": str(source) if source else bpy.data.filepath,
        "output": str(checked.outputs["output"]),
        "units": _units(report, source),
        "baked": _baked(lattice, report),
        "settings": {
            "controls": [r.label for r in refs],
            "frames": list(frames),
            "lattice": lattice.name,
            "preset": args.preset,
            "interpolation": lattice.spacewarp.interpolation,
            "bake": args.bake,
            "target": args.target,
            "location_tolerance": args.location_tolerance,
            "rotation_tolerance": args.rotation_tolerance,
        },
        "controls": [
            {
                "name": c.label,
                "keys_before": c.keys_before,
                "keys_after": c.keys_after,
                "fell_back": c.fell_back,
                # The F-curves written, at every frame: scene units and degrees.
                "max_location_error": c.curve_position_error,
                "max_rotation_error": c.curve_rotation_error,
                **(
                    {"target_miss": [c.max_position_error, c.max_rotation_error]} if c.notes else {}
                ),
            }
            for c in report.controls
        ],
        "warnings": warnings,
        "target": args.target,
        **({"tracks": report.layers, "layer_note": report.layer_note} if report.layers else {}),
        "captured": report.captured,
        "plants": _plants_document(lattice, report),
        **({"pins": pins.as_dict()} if pins is not None else {}),
        "variations": [
            {
                "number": v.number,
                "seed": v.seed,
                "actions": v.actions,
                "max_stretch": v.max_stretch,
                "draws": v.draws,
                "max_location_error": v.report.curve_position_error,
                "max_rotation_error": v.report.curve_rotation_error,
                "warnings": _stretch_warnings(v.lattice, refs, lattice),
            }
            for v in variations
        ],
        "timings": timings,
    }


def _units(report, source=None) -> dict:
    """What the report's numbers are in: lengths in scene units (stated in
    metres; a BVH's or FBX's own units, imported at scale 1), angles in
    degrees, frames the scene's, timings in seconds."""
    kind = Path(source).suffix.lower() if source else ""
    if kind in (".bvh", ".fbx"):
        length = f"the {kind[1:].upper()} file's units (Blender units)"
    elif report.unit_system == "NONE":
        length = "scene units (Blender units, no unit system)"
    else:
        length = f"scene units ({report.unit_system.lower()}, 1 unit = {report.scale_length:g} m)"
    return {
        "length": length,
        "angle": "degrees",
        "frames": "scene frames",
        "timings": "seconds",
        "stretch": "ratio of lengths (1: unchanged)",
    }


def _baked(lattice, report) -> dict:
    """The controls whose curves the bake wrote: the user's, and the leg bones
    captured only to keep the feet planted."""
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    added = set(plant_setup_of(lattice).added)
    written = [c.label for c in report.controls if c.channels_written]
    out = {
        "controls": [label for label in written if label not in added],
        "leg_bones_for_planted_feet": [label for label in written if label in added],
    }
    if not written:
        out["nothing_changed"] = getattr(report, "unchanged", "") or "the warp moved no control"
    return out


def report_json(document: dict) -> str:
    """The report as JSON text; ValueError for a NaN or an infinity in it (a
    bare ``NaN`` is not JSON, and a number the bake got wrong)."""
    try:
        return json.dumps(document, indent=1, allow_nan=False)
    except ValueError:
        raise ValueError("the report holds a non-finite number (NaN or inf)") from None


def _plants_document(lattice, report) -> dict:
    """Feet kept planted: on or off, the feet (per armature, and why none where
    none were found), their contacts (scene frames) and what stands in each
    (heel, toe), and what it took (root lowered where, by how much, in scene
    units; contacts left on the plain warp and why)."""
    from spacewarp_addon.scene.feet.plants import (
        contact_parts,
        plant_setup_of,
        stored_contacts,
    )

    setup = plant_setup_of(lattice)
    contacts: dict[str, list[list[int]]] = {foot: [] for foot in setup.feet}
    parts: dict[str, list[str]] = {foot: [] for foot in setup.feet}
    stored = stored_contacts(lattice.spacewarp)
    standing = contact_parts(lattice, stored) if stored else {}
    for contact in stored:
        contacts.setdefault(contact.foot, []).append([contact.start, contact.end])
        parts.setdefault(contact.foot, []).append(standing.get(contact, ""))
    done = report.plants.as_dict() if report.plants is not None else {}
    return {
        "enabled": bool(lattice.spacewarp.plants),
        "feet": setup.feet,
        "feet_by_armature": setup.feet_by_armature(),
        "no_feet": {name: f"{why}: name them with --feet" for name, why in setup.missing.items()},
        "contacts": contacts,
        "contact_parts": parts,
        "lowered_frames": done.get("lowered", {}),
        "max_lowering": done.get("max_lowering", {}),
        "out_of_reach_frames": done.get("out_of_reach", {}),
        "kept_plain": done.get("kept_plain", {}),
    }


def _feet_line(lattice, report) -> str:
    """The feet found per armature and their contacts; where none were found,
    why and what to do; the contacts left on the plain warp."""
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    setup = plant_setup_of(lattice)
    held = report.plants.contacts if report.plants is not None else {}
    plain = report.plants.kept_plain if report.plants is not None else {}

    def counts(label: str) -> str:
        kept, holds = len(plain.get(label, [])), held.get(label, 0)
        found = kept + holds
        text = f"{found} contact{'s' * (found != 1)}, {holds} held"
        return text + (f", {kept} kept on the plain warp" if kept else "")

    parts = [
        f"{name}: " + ", ".join(f"{foot} ({counts(f'{name}:{foot}')})" for foot in feet)
        for name, feet in setup.feet_by_armature().items()
    ]
    notes = report.plants.notes() if report.plants is not None else ""
    if not notes:
        notes = "; ".join(
            f"no feet found on '{name}' ({why}): name them with --feet ARMATURE:BONE_GLOB"
            for name, why in setup.missing.items()
        )
    if not parts and not notes:  # only objects warped: no armature to plant
        return "no armature: feet not planted"
    return "feet planted: " + "; ".join([*parts, *([notes] if notes else [])])


def _stretch_warnings(kernel_lattice, refs, lattice_ob) -> list[dict]:
    """The stretch, shrink, fold and outside warnings of one variation's lattice
    on the source, as the lattice's own are found."""
    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.capture.samples import stored_samples
    from spacewarp_addon.scene.diagnostics.warnings import stretch_warnings

    return stretch_warnings(
        kernel_lattice, lattice_ob, stored_samples(lattice_ob), StretchThresholds()
    )


def plot(context, lattice_ob, path: str, variations=()) -> None:
    """Top and side views (see ``plot_figure``) written as a PNG to ``path``."""
    import matplotlib.pyplot as plt

    figure = plot_figure(context, lattice_ob, variations)
    figure.savefig(path, dpi=100, format="png")
    plt.close(figure)


#: The plot's colour key: what each severity colour of the overlay means.
SEVERITY_KEY = (
    "within the stretch limits",
    "near a limit (3/4 of the way)",
    "beyond a limit (stretch above {stretch:g}x or below {shrink:g}x)",
    "folded (the warp turns space inside out)",
)


def plot_figure(context, lattice_ob, variations=()):
    """Top and side views of the warp: the lattice cage (one collection of
    segments, however many points), the source path and the warped path
    coloured by the stretch there, with a colour key; with variations, every
    variation's path of the first control. Axes in the scene's length unit."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    from spacewarp_addon.kernel import StretchThresholds, deform
    from spacewarp_addon.kernel.overlay import DEFAULT_COLORS

    thresholds = StretchThresholds()
    cells, paths, risks = _plot_geometry(context, lattice_ob, thresholds)
    unit = _plot_unit(context.scene.unit_settings)
    figure, axes = plt.subplots(1, 2, figsize=(12, 6))
    extent = np.ptp(paths.point_positions, axis=0)
    along = 0 if extent[0] >= extent[1] else 1  # the side view looks across the motion
    views = ((axes[0], (0, 1), "top view"), (axes[1], (along, 2), "side view"))
    segments = cells.line_positions.reshape(-1, 2, 3)
    half = len(paths.line_positions) // 2
    source, warped = paths.line_positions[:half], paths.line_positions[half:]
    for axis, (a, b), title in views:
        cage = LineCollection(segments[:, :, (a, b)], colors=cells.line_colors[::2], lw=0.5)
        axis.add_collection(cage)
        axis.scatter(source[:, a], source[:, b], s=2, color=(0.4, 0.4, 0.9))
        axis.scatter(warped[:, a], warped[:, b], s=4, c=paths.point_colors[:, :3])
        for variation in variations:
            moved = deform(variation.lattice, source[:, :3])
            axis.scatter(moved[:, a], moved[:, b], s=1, alpha=0.5)
        if len(risks.point_positions):
            where = risks.point_positions
            axis.scatter(where[:, a], where[:, b], s=12, marker="x", c=risks.point_colors[:, :3])
        axis.autoscale_view()
        axis.set_title(title)
        axis.set_xlabel(f"{'XYZ'[a]} ({unit})")
        axis.set_ylabel(f"{'XYZ'[b]} ({unit})")
        axis.set_aspect("equal", adjustable="datalim")
    dot = {"marker": "o", "linestyle": "", "markersize": 5}
    key = [Line2D([], [], color=(0.4, 0.4, 0.9), label="source path", **dot)]
    key += [
        Line2D(
            [], [], color=color[:3], label=f"warped path, {text.format(**vars(thresholds))}", **dot
        )
        for color, text in zip(DEFAULT_COLORS, SEVERITY_KEY, strict=True)
    ]
    key.append(Line2D([], [], color=DEFAULT_COLORS[0][:3], lw=1, label="lattice"))
    if variations:
        key.append(Line2D([], [], color="k", alpha=0.5, label="variations", **dot))
    if len(risks.point_positions):
        key.append(Line2D([], [], color="k", marker="x", linestyle="", label="foot-skate risk"))
    figure.legend(handles=key, loc="lower center", ncol=3, fontsize=8, frameon=False)
    figure.suptitle(f"Motion warped through the lattice {lattice_ob.name!r}")
    figure.tight_layout(rect=(0, 0.1, 1, 1))  # the colour key below the views
    return figure


def _plot_geometry(context, lattice_ob, thresholds):
    """(cage, paths, foot-skate risks) of the lattice as Blender evaluates it,
    as the overlay draws them but for the cage's colour: one grey, where the
    overlay's stretch of every cell takes minutes on a 32 x 32 x 32 lattice."""
    import numpy as np

    from spacewarp_addon.kernel import deform, point_stretch
    from spacewarp_addon.kernel.overlay import lattice_cells, motion_paths, severity
    from spacewarp_addon.scene.capture.samples import stored_samples
    from spacewarp_addon.scene.diagnostics.skate_risks import footskate, risk_geometry
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, warp_options

    options = warp_options(lattice_ob.spacewarp)
    lattice = kernel_lattice(lattice_ob, context.evaluated_depsgraph_get(), **options)
    source = stored_samples(lattice_ob).world_matrices()[..., :3, 3]
    flat = source.reshape(-1, 3)
    warped = deform(lattice, flat).reshape(source.shape)
    stretch = severity(point_stretch(lattice, flat, thresholds), thresholds)
    cage = lattice_cells(lattice, np.zeros([r - 1 for r in lattice.resolution], int))
    paths = motion_paths(source, warped, stretch.reshape(source.shape[:2]))
    return cage, paths, risk_geometry(footskate(context, lattice_ob))


def _plot_unit(units) -> str:
    """The length unit of world coordinates, for axis labels."""
    if units.system == "METRIC" and units.scale_length == 1.0:
        return "m"
    return f"units of {units.scale_length:g} m" if units.system != "NONE" else "units"


class OutputSet:
    """Outputs written under temporary names beside their final ones, then renamed
    all together: either every output appears, or none changes. Temporaries
    never outlive the block (failure, Ctrl+C or SIGTERM included)."""

    def __init__(self, outputs: dict[str, Path]):
        self.outputs = outputs
        self.temporaries: dict[str, str] = {}
        self.folders = {option: OutputFolder.of(path.parent) for option, path in outputs.items()}
        umask = os.umask(0)
        os.umask(umask)
        self.mode = 0o666 & ~umask

    def temporary(self, option: str) -> str:
        """A fresh temporary path for an output (the file does not exist yet)."""
        final = self.outputs[option]
        self.folders[option].check()  # never a temporary in a folder swapped in
        handle, path = tempfile.mkstemp(prefix=".spacewarp-", suffix=final.suffix, dir=final.parent)
        os.close(handle)
        os.unlink(path)  # the writer creates it (Blender would keep a .blend1 of an empty one)
        self.temporaries[option] = path
        return path

    def commit(self) -> list[Path]:
        """Rename every temporary to its output, through the handle on its folder
        opened when the outputs were checked (so a folder swapped for a link on
        the way is refused, never written through); on a failure put back what
        was there."""
        stop_if_interrupted()
        for option in self.temporaries:
            self.folders[option].check()
        backups, done = {}, []
        try:
            for option, path in self.temporaries.items():
                folder, name = self.folders[option], self.outputs[option].name
                temporary = os.path.basename(path)
                folder.check()
                folder.chmod(temporary, self.mode)  # what the umask gives, as for any new file
                if folder.exists(name):
                    folder.check_regular(name)  # never a link or device put there on the way
                    backups[option] = f"{temporary}.previous"
                    folder.link(name, backups[option])
                folder.replace(temporary, name)
                done.append(option)
            _in_place[:] = [self.outputs[option] for option in done]  # a signal now undoes nothing
        except BaseException:
            with signals_held():  # put back whole, even on a second signal
                for option in done:
                    folder, name = self.folders[option], self.outputs[option].name
                    if option in backups:
                        folder.replace(backups.pop(option), name)
                    else:
                        folder.unlink(name)
            raise
        finally:
            for option, backup in backups.items():
                self.folders[option].unlink(backup)
        self.temporaries = {}
        return [self.outputs[option] for option in done]

    def discard(self) -> None:
        """Remove every temporary: in the folder checked, and wherever its path
        leads now (where a writer may have put it after a swap)."""
        if not self.temporaries:
            return
        with signals_held():
            for option, path in self.temporaries.items():
                self.folders[option].unlink(os.path.basename(path))
                Path(path).unlink(missing_ok=True)
            self.temporaries = {}


class OutputFolder:
    """An output's folder as it was checked: a handle on it, opened once, and
    its identity (device, inode). Files are renamed through the handle, so
    they land in that folder whatever its path names later."""

    #: Every folder opened, by its absolute path: the one handle per folder.
    opened: dict[Path, OutputFolder] = {}
    #: Renames and links relative to a folder handle (POSIX; not on Windows).
    HANDLES = {os.open, os.rename, os.link, os.unlink, os.stat} <= os.supports_dir_fd  # replace too

    def __init__(self, path: Path):
        self.path = path
        flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
        self.fd = os.open(path, flags) if self.HANDLES else None
        status = os.stat(path) if self.fd is None else os.fstat(self.fd)
        self.identity = (status.st_dev, status.st_ino)

    @classmethod
    def of(cls, path: Path) -> OutputFolder:
        """The folder at ``path``, opened the first time it is asked for (when
        the outputs are checked, in ``check_outputs``)."""
        if path not in cls.opened:
            cls.opened[path] = cls(path)
        return cls.opened[path]

    def check(self) -> None:
        """OutputsMoved unless the folder's path still names the folder checked."""
        try:
            status = os.stat(self.path)
            now = (status.st_dev, status.st_ino)
        except OSError:
            now = None
        if now != self.identity:
            raise OutputsMoved(
                f"the output folder {self.path} changed during the run (moved, or replaced "
                "by a link): nothing written"
            )

    def _at(self, name: str) -> dict:
        return {"path": self.path / name} if self.fd is None else {"path": name, "dir_fd": self.fd}

    def exists(self, name: str) -> bool:
        try:
            os.stat(**self._at(name), follow_symlinks=False)
        except FileNotFoundError:
            return False
        return True

    def check_regular(self, name: str) -> None:
        """OutputsMoved unless ``name`` here is a regular file itself (not a link,
        device, pipe or socket): the rename would put a file in its place."""
        mode = os.stat(**self._at(name), follow_symlinks=False).st_mode
        if not stat.S_ISREG(mode):
            raise OutputsMoved(
                f"{self.path / name} became a link or not a regular file during the run: "
                "nothing written"
            )

    def chmod(self, name: str, mode: int) -> None:
        if self.fd is None or os.chmod not in os.supports_dir_fd:
            os.chmod(self.path / name, mode)
        else:
            os.chmod(name, mode, dir_fd=self.fd)

    def link(self, name: str, new_name: str) -> None:
        """A second name for ``name`` (a link itself, never what it points to)."""
        if self.fd is None:
            os.link(self.path / name, self.path / new_name, follow_symlinks=False)
        else:
            at = {"src_dir_fd": self.fd, "dst_dir_fd": self.fd}
            os.link(name, new_name, **at, follow_symlinks=False)

    def replace(self, name: str, new_name: str) -> None:
        if self.fd is None:
            os.replace(self.path / name, self.path / new_name)
        else:
            os.replace(name, new_name, src_dir_fd=self.fd, dst_dir_fd=self.fd)

    def unlink(self, name: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(**self._at(name))


def write(
    args, checked: Checked, refs, frames, lattice, report, stages: Stages, variations=(), pins=None
) -> list[Path]:
    """Every output, all together; returns the files written."""
    import bpy

    context = bpy.context
    files = OutputSet(checked.outputs)
    try:
        with quiet(args.verbose):
            _save_blend(files.temporary("output"), checked.outputs["output"])
            if "plot" in checked.outputs:
                with _side_output(checked.outputs["plot"]):
                    plot(context, lattice, files.temporary("plot"), variations)
            if "export_bvh" in checked.outputs:
                with _side_output(checked.outputs["export_bvh"]):
                    _export_bvh(
                        context, refs, frames, files.temporary("export_bvh"), checked.source
                    )
            if "export_fbx" in checked.outputs:
                with _side_output(checked.outputs["export_fbx"]):
                    _export_fbx(files.temporary("export_fbx"), variations)
        stages.done("write")
        if "report" in checked.outputs:
            document = report_document(
                args, checked, refs, frames, lattice, report, stages.timings, variations, pins
            )
            with _side_output(checked.outputs["report"]):
                Path(files.temporary("report")).write_text(report_json(document), encoding="utf-8")
        return files.commit()
    finally:
        files.discard()


def _export_fbx(path: str, variations=()) -> None:
    """The result only, as FBX: each object's action as baked, or with variations
    each variation's, one take each; never the untouched copies a bake keeps
    (``<action>.spacewarp_source``) nor the source actions (Blender's exporter by
    default writes every action of the file that fits an object). Keys at every
    frame, as the exporter samples them, unsimplified."""
    import bpy

    # The active actions the layered objects play as baked: taken as the others'.
    with _played_actions(), _as_strips(_result_actions(variations)):
        bpy.ops.export_scene.fbx(
            filepath=path,
            bake_anim=True,
            bake_anim_use_all_actions=False,
            bake_anim_use_nla_strips=True,
            bake_anim_simplify_factor=0.0,  # its default 1.0 strays 20x the bake's tolerance
        )


def _result_actions(variations) -> list:
    """(object, action) of the result: every variation's actions, or the action
    each animated object plays (the warped ones as baked)."""
    import bpy

    if variations:
        return [
            (bpy.data.objects[ob_name], bpy.data.actions[action_name])
            for variation in variations
            for ob_name, action_name in variation.actions.items()
        ]
    return [
        (ob, ob.animation_data.action)
        for ob in bpy.context.scene.objects
        if ob.animation_data is not None and ob.animation_data.action is not None
    ]


@contextlib.contextmanager
def _played_actions():
    """Within the block, each object that plays Spacewarp layers plays instead
    an action of what they play (its source and layers at their influence),
    baked at every frame of the scene range by Blender's own NLA bake
    evaluation, its NLA tracks muted; the actions are removed after."""
    import bpy

    from bpy_extras import anim_utils

    from spacewarp_addon.scene.bake.layer import layer_tracks, source_track

    scene = bpy.context.scene
    keyed = dict.fromkeys(("do_pose", "do_object", "do_location", "do_rotation", "do_scale"), True)
    options = anim_utils.BakeOptions(
        only_selected=False,
        do_visual_keying=False,  # the channels as the NLA plays them, not the constraints'
        do_constraint_clear=False,
        do_parents_clear=False,
        do_clean=False,
        do_bbone=False,
        do_custom_props=False,
        **keyed,
    )
    layered = [ob for ob in scene.objects if layer_tracks(ob)]
    made, muted = [], []
    try:
        for ob in layered:
            adt = ob.animation_data
            made.append((ob, adt.action_blend_type))
            frames = range(scene.frame_start, scene.frame_end + 1)
            action = anim_utils.bake_action(ob, action=None, frames=frames, bake_options=options)
            action.name = f"{source_track(ob).strips[0].action.name} warped"
        for ob in layered:
            for track in ob.animation_data.nla_tracks:
                muted.append((track, track.mute))
                track.mute = True
        yield
    finally:
        for track, mute in muted:
            track.mute = mute
        for ob, blend in made:
            adt = ob.animation_data
            action = adt.action
            adt.action = None
            adt.action_blend_type = blend
            if action is not None and action.users == 0:
                bpy.data.actions.remove(action)


@contextlib.contextmanager
def _as_strips(results):
    """Within the block, each (object, action) an NLA strip of a track of its own
    on the object, named for the action: the takes the FBX exporter writes (with
    the active actions set aside, as it does). The tracks are removed after."""
    made = []
    try:
        for ob, action in results:
            track = ob.animation_data.nla_tracks.new()
            made.append((ob, track))
            track.name = action.name
            strip = track.strips.new(action.name, int(action.frame_range[0]), action)
            playing = ob.animation_data.action_slot
            if playing is not None and action.slots.get(playing.identifier) is not None:
                strip.action_slot = action.slots[playing.identifier]
        yield
    finally:
        for ob, track in reversed(made):
            ob.animation_data.nla_tracks.remove(track)


def _export_bvh(context, refs, frames, path: str, source: Path | None) -> None:
    """The warped armature as BVH, at the scene's frame rate, with rotation-only
    channels below the root where the clip had them, in the source's axes when
    the source is a BVH clip (Blender's exporter writes its own, Z up)."""
    import bpy

    from spacewarp_addon.kernel.bvh import Y_UP_TO_Z_UP, change_bvh_axes
    from spacewarp_addon.scene.blender.actions import channelbag, path_bone

    armature = next(r.object() for r in refs if r.object().type == "ARMATURE")
    bag = channelbag(armature, create=False)
    roots = {b.name for b in armature.data.bones if b.parent is None}
    moving = {
        path_bone(fc.data_path)
        for fc in (bag.fcurves if bag else ())
        if fc.data_path.endswith(".location")
    }
    context.view_layer.objects.active = armature
    bpy.ops.export_anim.bvh(
        filepath=path,
        frame_start=frames[0],
        frame_end=frames[1],
        root_transform_only=not (moving - roots),
    )
    if source is not None and source.suffix.lower() == ".bvh":
        # The importer's default axes (forward -Z, up Y) undone.
        written = Path(path).read_text(encoding="utf-8")
        Path(path).write_text(change_bvh_axes(written, Y_UP_TO_Z_UP.T), encoding="utf-8")


class CannotWrite(Exception):
    """An output Blender could not write (a full disk, a quota, a size limit): exit 1."""


#: The errors of a write that ran out of room: a full disk, a quota, a file size limit.
NO_ROOM = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


@contextlib.contextmanager
def _side_output(final: Path):
    """CannotWrite, in one line, when writing (the temporary of) the output
    ``final`` runs out of room: an OSError of the writer's own, or one an
    exporter raised inside ``bpy.ops`` (which passes it on as a RuntimeError
    holding the traceback's text)."""
    try:
        yield
    except OSError as error:
        if error.errno not in NO_ROOM:
            raise
        raise _no_room(final, error.errno) from None
    except RuntimeError as error:
        found = re.search(r"OSError: \[Errno (\d+)\]", str(error))
        if found is None or int(found[1]) not in NO_ROOM:
            raise
        raise _no_room(final, int(found[1])) from None


def _no_room(final: Path, number: int) -> CannotWrite:
    return CannotWrite(f"could not write {shown(final, path=True)}: {os.strerror(number)}")


def _save_blend(path: str, final: Path) -> None:
    """Save the file as ``path`` (the temporary of ``final``); CannotWrite, saying
    why where it can, when Blender fails (its own message names the wrong cause:
    "No such file or directory" for a full disk)."""
    import bpy

    try:
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True, compress=False)
    except RuntimeError:
        free = shutil.disk_usage(final.parent).free
        why = (
            f"the disk is full ({free / 2**20:.0f} MB free)"
            if free < 64 << 20
            else "Blender's save failed (a full disk, a quota or a file size limit)"
        )
        raise CannotWrite(f"could not write {shown(final, path=True)}: {why}") from None


def start_threads_without_signals() -> None:
    """Import NumPy with the signals held: the worker threads its BLAS starts
    then never take a signal, so that one always reaches the main thread, where
    ``signals_held`` holds it (while Blender starts up, see ``run``)."""
    with signals_held():
        import numpy  # noqa: F401


def run(args, checked: Checked, blender: bool) -> list[Path]:
    """Load, resolve, warp and write: the files written."""
    stages = Stages()
    with quiet(args.verbose):
        # Python's handler run inside Blender's start-up (C code loading its
        # modules) crashes it: a signal then waits, and unwinds as the block ends.
        with signals_held():
            import bpy  # noqa: F401  (Blender's start-up output is quieted too)

            catch_signals()  # again: importing bpy puts Blender's handler back
            _enable_addon()
        load(checked.source, blender)
    stages.done("load")
    stop_if_interrupted()
    refs, frames = resolve(args, checked)
    stages.done("controls")
    with quiet(args.verbose):
        lattice, report, variations, pins = warp(args, checked, refs, frames, stages)
    for warning in _unplanted_feet(lattice, refs):
        print(f"spacewarp_batch: warning: {warning['note']}", file=sys.stderr, flush=True)
    # A progress line a farm's task log shows: what was baked, and what the report found.
    found = findings(lattice, report, refs, frames, pins)
    print(one_line(summary_line(lattice, report, refs, frames, found)), flush=True)
    if pins is not None:
        for line in pins.misses():  # only with --allow-miss: the rest stopped in warp()
            print(f"spacewarp_batch: warning: {line}", file=sys.stderr, flush=True)
    if lattice.spacewarp.plants:
        print(one_line(f"spacewarp_batch: {_feet_line(lattice, report)}"), flush=True)
    stop_if_interrupted()
    _in_place.warnings = [phrase for phrase, warns in found if warns]
    files = write(args, checked, refs, frames, lattice, report, stages, variations, pins)
    return Written(files, _in_place.warnings)


class Written(list):
    """The files a run wrote (Paths), and the warnings its report found (phrases)."""

    def __init__(self, files, warnings=()):
        super().__init__(files)
        self.warnings = list(warnings)


#: Every output once all are renamed into place (and the report's warnings):
#: a signal after that undoes nothing, and the run says what it wrote.
_in_place = Written([])


def wrote(args, written: Written) -> int:
    """Print the last line, naming every file written; the exit status."""
    print(f"spacewarp_batch: wrote {one_line(', '.join(str(p) for p in written))}")
    return EXIT_WARNINGS if args.strict and written.warnings else EXIT_OK


def summary_line(lattice, report, refs, frames, found) -> str:
    """The run's line: frames and controls captured, what was baked, the
    largest curve error, then everything the report found, by name."""
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    added = set(plant_setup_of(lattice).added)
    baked = [c.label for c in report.controls if c.channels_written]
    legs = sum(1 for label in baked if label in added)
    what = f"baked {len(baked)}"
    if legs:
        own = len(baked) - legs
        held = report.plants is not None and any(report.plants.contacts.values())
        what += f" ({own} control{'s' * (own != 1)} and {legs} leg bone{'s' * (legs != 1)}" + (
            " that keep the feet planted)" if held else ", no foot contact held)"
        )
    line = (
        f"spacewarp_batch: captured {frames[1] - frames[0] + 1} frames of {len(refs)} controls, "
        f"{what}; largest curve error {report.length(report.curve_position_error)}, "
        f"{report.curve_rotation_error:.3g} deg"
    )
    warnings = [phrase for phrase, warns in found if warns]
    notes = [phrase for phrase, warns in found if not warns]
    if warnings:
        line += f"; {len(warnings)} warning{'s' * (len(warnings) != 1)}: " + ", ".join(warnings)
    if notes:
        line += "; " + ", ".join(notes)
    return line


#: Report warnings by kind, as the summary line names them.
WARNING_PHRASES = {
    "stretch": "stretch",
    "shrink": "shrink",
    "fold": "fold",
    "outside": "outside the lattice",
    "overreach": "foot-skate risk (overreach)",
    "slide": "foot-skate risk (slide)",
}


def findings(lattice, report, refs, frames, pins) -> list[tuple[str, bool]]:
    """What the report found, as (phrase, whether it is a warning): frames of
    stretch, shrink and folds, feet out of reach, pins missed, feet not
    planted; the root's lowering and a bake that changed nothing as notes."""
    total = frames[1] - frames[0] + 1
    by_kind: dict[str, set] = {}
    unplanted = 0
    for warning in report_warnings(lattice, report, refs):
        by_kind.setdefault(warning["kind"], set()).update(warning["frames"])
        unplanted += len(warning.get("bones", [])) if warning["kind"] == "feet not planted" else 0
    out = []
    for kind, phrase in WARNING_PHRASES.items():
        if by_kind.get(kind):
            out.append((f"{phrase} on {len(by_kind[kind])} of {total} frames", True))
    plants = report.plants.as_dict() if report.plants is not None else {}
    unreached = set().union(*plants.get("out_of_reach", {}).values())
    if unreached:
        out.append((f"a foot out of reach on {len(unreached)} frames", True))
    if pins is not None:
        missed = [r for r in pins.residuals if not r <= pins.tolerance]
        if missed:
            worst = report.length(max(missed))
            out.append((f"{len(missed)} of {len(pins.residuals)} pins missed (by {worst})", True))
        if getattr(pins, "past_end_line", lambda: "")():
            out.append((f"path too short ({report.length(pins.past_end)} past its end)", True))
        if getattr(pins, "narrowing", 1.0) < 1.0:
            out.append((pins.narrowing_note(), pins.crossing))
    if unplanted:
        out.append((f"{unplanted} feet not planted", True))
    for control in report.controls:
        if control.notes:
            out.append((f"{shown(control.label)} limited (by its constraints or locks)", True))
    written = {c.label for c in report.controls if c.channels_written}  # a locked root: none
    lowering = {r: v for r, v in plants.get("max_lowering", {}).items() if r in written}
    if lowering:
        out.append((f"root lowered by up to {report.length(max(lowering.values()))}", False))
    if not any(c.channels_written for c in report.controls):
        reason = one_line(getattr(report, "unchanged", ""))  # why, where the bake says
        out.append((f"nothing changed{': ' + reason if reason else ''}", False))
    return out


def report_warnings(lattice, report, refs) -> list[dict]:
    """The report's warnings: the lattice's (stretch, shrink, fold, outside,
    foot-skate risks), each limited control's note, feet not planted."""
    import bpy

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.diagnostics.warnings import control_warnings

    warnings = control_warnings(bpy.context, lattice, StretchThresholds())
    for control in report.controls:
        for note in control.notes:
            kind = "constraint" if "constraint" in note else "locked"
            warnings.append({"kind": kind, "control": control.label, "note": note, "frames": []})
    return warnings + _unplanted_feet(lattice, refs)


def _unplanted_feet(lattice, refs) -> list[dict]:
    """A warning per armature with legs that stand but whose feet are not kept
    planted (the feet ``scene.feet.legs.find_legs`` finds, less those planted): its
    "bones" are the feet left free."""
    from spacewarp_addon.scene.feet.legs import control_above, find_legs
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    if not lattice.spacewarp.plants:
        return []
    setup = plant_setup_of(lattice)
    planted = {leg.label for leg in setup.legs} | {foot.label for foot in setup.ik_feet}
    out = []
    for ob in dict.fromkeys(r.object() for r in refs if r.object().type == "ARMATURE"):
        mine = [r for r in refs if r.object_name == ob.name]
        controls = {r.bone_name for r in mine}
        whole = "" in controls  # the armature object itself is warped: every leg moves
        # Legs below no warped control are not moved by the warp: they cannot slide.
        legs = [
            leg
            for leg in find_legs(ob, lattice.spacewarp.feet)
            if whole or control_above(ob.data.bones[leg.thigh], controls, include_self=True)
        ]
        free = [leg.foot for leg in legs if leg.label not in planted]
        if free:
            mine = len(legs) - len(free)
            note = (
                f"{shown(ob.name)}: {len(legs)} legs stand, {mine} feet kept planted; "
                f"{', '.join(map(shown, free))} may slide (give --feet to choose)"
            )
            out.append({"kind": "feet not planted", "control": ob.name, "bones": free,
                        "note": note, "frames": []})  # fmt: skip
    return out


# -- many jobs -------------------------------------------------------------------------


def _job_options() -> dict[str, argparse.Action]:
    """The options a job may set, by argparse name."""
    return {a.dest: a for a in parser()._actions if a.dest not in RUN_OPTIONS and a.dest != "help"}


def read_jobs(jobs_file: str) -> list[list[str]]:
    """Each job of JOBS.json as the batch's own argument list (absolute paths);
    BadInput for a malformed file, naming the job and the key."""
    jobs = read_json(jobs_file, "--jobs")
    if not isinstance(jobs, list) or not jobs:
        raise BadInput("--jobs: expected a non-empty list of jobs")
    folder = Path(os.path.abspath(jobs_file)).parent
    known = _job_options()
    out = []
    for number, job in enumerate(jobs, 1):
        if not isinstance(job, dict) or "input" not in job or "output" not in job:
            raise BadInput(f"--jobs: job {number} needs at least 'input' and 'output'")
        arguments, spelled = [], {}
        for key, value in job.items():
            name = str(key).replace("-", "_")
            action = known.get(name)
            if action is None:
                raise BadInput(f"--jobs: job {number}: unknown option {shown(key)}")
            if name in spelled:  # one option spelled two ways: a key repeated
                raise BadInput(
                    f"--jobs: job {number}: {shown(spelled[name])} and {shown(key)} are the same "
                    "option, given twice"
                )
            spelled[name] = key
            values = value if isinstance(value, list) and _repeatable(action) else [value]
            for item in values:
                if isinstance(item, bool) and action.nargs == 0:
                    if item:
                        arguments.append(action.option_strings[-1])
                    continue
                if not isinstance(item, str | int | float) or isinstance(item, bool):
                    raise BadInput(f"--jobs: job {number}: '{key}' must be a string or number")
                _check_job_value(number, key, action, item)
                text = str(item)
                if name in PATH_OPTIONS:
                    text = str(folder / text)  # absolute: never read as a flag
                if name == "input":
                    arguments.insert(0, text)
                else:
                    arguments.append(f"{action.option_strings[-1]}={text}")
        out.append(arguments)
    return out


def _check_job_value(number: int, key: str, action: argparse.Action, item) -> None:
    """BadInput, when the jobs file is read, for a job's value its option would
    refuse: a flag given other than true or false, a number that is none, a
    choice not offered."""
    if action.nargs == 0:
        raise BadInput(f"--jobs: job {number}: '{key}' is a flag: true or false, not {shown(item)}")
    if action.type in (int, float):
        try:
            action.type(str(item))
        except ValueError:
            kind = "a whole number" if action.type is int else "a number"
            raise BadInput(
                f"--jobs: job {number}: '{key}' must be {kind}, not {shown(item)}"
            ) from None
    if action.choices is not None and str(item) not in action.choices:
        offered = ", ".join(map(str, action.choices))
        raise BadInput(f"--jobs: job {number}: '{key}' must be one of {offered}, not {shown(item)}")


def _repeatable(action: argparse.Action) -> bool:
    """Whether an option may be given more than once (--controls, --pin, --feet):
    a jobs file gives it as a list."""
    return isinstance(action, argparse._AppendAction)


def _command(arguments: list[str], blender: bool) -> list[str]:
    script = str(Path(__file__).resolve())
    if blender:
        import bpy

        return [bpy.app.binary_path, "--background", "--python", script, "--", *arguments]
    return [sys.executable, script, *arguments]


def run_jobs(args, blender: bool) -> int:
    jobs = read_jobs(args.jobs)
    check_jobs(jobs, Path(args.jobs))  # before any job runs or is printed
    if args.job_index is not None:
        if not 1 <= args.job_index <= len(jobs):
            raise BadInput(f"--job-index: expected 1 to {len(jobs)}, got {args.job_index}")
        return main(["spacewarp_batch.py", *jobs[args.job_index - 1]])
    commands = [_command(arguments, blender) for arguments in jobs]
    if args.print_jobs:
        for command in commands:
            print(shlex.join(command))
        return EXIT_OK
    check_job_outputs(jobs)  # here (a farm's machines may mount other folders)
    if args.workers < 1:
        raise BadInput(f"--workers: expected at least 1, got {args.workers}")
    cpus = os.cpu_count() or 1
    if args.workers > cpus * WORKERS_PER_CPU:
        raise BadInput(
            f"--workers: at most {cpus * WORKERS_PER_CPU} ({WORKERS_PER_CPU} per CPU, "
            f"{cpus} CPUs here), got {args.workers}"
        )
    return _run_processes(commands, args.workers)


def check_job_outputs(jobs: list[list[str]]) -> None:
    """BadInput, before any job starts, for a job output whose folder is missing
    or not writable, or that names a folder, device, pipe or socket (each job
    would say so only as it ran)."""
    for number, arguments in enumerate(jobs, 1):
        for flag, path in _job_files(arguments)[1]:
            _output_path(str(path), f"--jobs: job {number}: {flag}")


#: The most --workers per CPU: each job is a Blender process.
WORKERS_PER_CPU = 4


def _job_files(arguments: list[str]) -> tuple[list[Path], list[tuple[str, Path]]]:
    """The files one job of ``read_jobs`` reads (INPUT, --preset, --follow-points)
    and writes ((flag, path) of each output option)."""
    reads, writes = [], []
    for argument in arguments:
        if not argument.startswith("--"):
            reads.append(Path(argument))  # INPUT (read_jobs makes every path absolute)
            continue
        flag, equals, value = argument.partition("=")
        name = flag[2:].replace("-", "_")
        if equals and name in OUTPUT_OPTIONS:
            writes.append((flag, Path(value)))
        elif equals and name in PATH_OPTIONS:
            reads.append(Path(value))
    return reads, writes


def _file_key(path: Path) -> tuple:
    """One key for every spelling of a file: its device and inode when it exists
    (hard links too), else its path with every link resolved."""
    try:
        status = os.stat(path)
    except OSError:
        return ("path", os.path.realpath(path))
    return ("inode", status.st_dev, status.st_ino)


def check_jobs(jobs: list[list[str]], jobs_file: Path) -> None:
    """BadInput if a job's output is another job's output or another job's input
    (INPUT, preset or points file), or the jobs file (which farm tasks read as
    they start), also through a link or another spelling: jobs run in any
    order, so one would overwrite the other."""
    readers: dict[tuple, set[int]] = {}
    for number, arguments in enumerate(jobs, 1):
        for path in _job_files(arguments)[0]:
            readers.setdefault(_file_key(path), set()).add(number)
    writers: dict[tuple, int] = {}
    for number, arguments in enumerate(jobs, 1):
        for flag, path in _job_files(arguments)[1]:
            key = _file_key(path)
            if key == _file_key(jobs_file):
                raise BadInput(f"--jobs: job {number}: {flag} {path} is the jobs file itself")
            other = writers.get(key)
            if other is not None and other != number:
                raise BadInput(f"--jobs: job {number}: {flag} {path} is also job {other}'s output")
            others = sorted(readers.get(key, set()) - {number})
            if others:
                raise BadInput(
                    f"--jobs: job {number}: {flag} {path} is job {others[0]}'s input; "
                    "no job overwrites another's input"
                )
            writers[key] = number


def _run_processes(commands: list[list[str]], workers: int) -> int:
    """Run the commands, ``workers`` at a time; a line per job as it ends
    ("[ended/total] job N: ...") and a summary. However it ends (a signal, a job
    that cannot start: exit 1 in one line, an error) every running job is
    stopped first; after a signal the lines say which jobs finished (their
    outputs stay) and which were stopped (nothing of theirs written)."""
    pending = list(enumerate(commands, 1))
    jobs = JobsRun(len(commands))
    # A signal is only noted here, and raised by stop_if_interrupted where no lock
    # is held: raised by the handler inside Popen.poll() it could leave the job's
    # wait lock taken, and stopping that job would then wait on it forever.
    _held.append(len(_received))
    try:
        while pending or jobs.running:
            stop_if_interrupted()
            while pending and len(jobs.running) < workers:
                number, command = pending.pop(0)
                try:
                    jobs.running[number] = _start(command)
                except OSError as error:  # out of processes or file handles (EMFILE)
                    print(
                        f"spacewarp_batch: could not start job {number} of {jobs.total} "
                        f"({error.strerror or error}): stopped the {len(jobs.running)} running, "
                        "nothing more started",
                        file=sys.stderr,
                    )
                    _stop(jobs.running)
                    return EXIT_FAILURE
            time.sleep(0.05)
            stop_if_interrupted()
            for number in [n for n, (p, _) in jobs.running.items() if p.poll() is not None]:
                jobs.ended(number)
        stop_if_interrupted()
    except Interrupted as interrupted:
        return jobs.interrupted(interrupted, [number for number, _ in pending])
    except BaseException:  # anything else: no job outlives the run
        _stop(jobs.running)
        raise
    finally:
        _held.pop()  # after the cleanup above, which no signal breaks either
    print(jobs.summary())
    if jobs.counts["failed"]:
        return EXIT_FAILURE
    return EXIT_BAD_INPUT if jobs.counts["bad input"] else EXIT_OK


class JobsRun:
    """The jobs of one --jobs run: those running (by job number: the process
    and the temporary file of its output), and those ended, counted by kind."""

    def __init__(self, total: int):
        self.total = total
        self.running: dict[int, tuple[subprocess.Popen, object]] = {}
        self.counts = {"done": 0, "bad input": 0, "failed": 0}
        self.finished: list[int] = []  # exit 0: every output written, complete
        self.stopped: list[int] = []  # stopped by this run: nothing of theirs written
        self.started = time.perf_counter()

    def ended(self, number: int, stopping: bool = False) -> None:
        """Print the line of a job whose process has ended, with its output's
        last line (a failure's earlier lines follow on stderr), and count it."""
        with signals_held():  # the line printed whole, the job counted once
            process, log = self.running[number]
            log.seek(0)
            output = log.read().strip().splitlines()
            code = process.returncode
            kind = self._kind(code, stopping)
            if kind == "stopped":
                self.stopped.append(number)
            else:
                self.counts[kind] += 1
            if code == 0:
                self.finished.append(number)
            ended = sum(self.counts.values()) + len(self.stopped)
            last = output[-1] if output else ""
            status = kind if code == 0 else f"{kind} (exit {code})"
            seconds = (time.perf_counter() - self.started) / ended * (self.total - ended)
            left = "" if stopping else f" (about {seconds:.0f} s left)"
            print(f"[{ended}/{self.total}] job {number}: {status}: {last}{left}", flush=True)
            if (
                kind in ("bad input", "failed") and output[:-1]
            ):  # what led to it (the last line: above)
                sys.stderr.write("\n".join(output[:-1]) + "\n")
                sys.stderr.flush()
            del self.running[number]
            log.close()

    @staticmethod
    def _kind(code: int, stopping: bool) -> str:
        if code == 0:
            return "done"
        if code == EXIT_BAD_INPUT:
            return "bad input"
        if stopping and (code < 0 or code in EXIT_INTERRUPTED.values()):
            return "stopped"  # by this run's SIGTERM (or SIGKILL 5 s later)
        return "failed"  # a job killed by a signal from elsewhere too

    def interrupted(self, interrupted: Interrupted, not_started: list[int]) -> int:
        """After a signal: stop every running job, print each one's line (one
        that ended meanwhile as it ended), which finished and which were
        stopped, and the summary; the signal's exit status."""
        _stop(self.running, close=False)
        for number in sorted(self.running):
            self.ended(number, stopping=True)
        parts = [
            f"{_job_list(self.finished)} done ({'their' if self.finished[1:] else 'its'} "
            "outputs are complete and stay)"
            if self.finished
            else "no job done",
        ]
        if self.stopped:
            parts.append(f"{_job_list(self.stopped)} stopped (nothing of theirs written)")
        if not_started:
            parts.append(f"{_job_list(not_started)} not started")
        print(f"spacewarp_batch: interrupted ({interrupted}): {'; '.join(parts)}", file=sys.stderr)
        print(self.summary(stopped=len(self.stopped), not_started=len(not_started)), flush=True)
        return EXIT_INTERRUPTED[interrupted.signum]

    def summary(self, **interrupted: int) -> str:
        """The last line: how many jobs ended how (and, after a signal, how
        many were stopped and how many never started)."""
        counts = {**self.counts, **{k.replace("_", " "): n for k, n in interrupted.items()}}
        return f"spacewarp_batch: {self.total} jobs: " + ", ".join(
            f"{n} {kind}" for kind, n in counts.items()
        )


def _job_list(numbers: list[int]) -> str:
    """'job 3', 'jobs 1, 4, 5', or the first ten and how many more."""
    numbers = sorted(numbers)
    shown_numbers = ", ".join(map(str, numbers[:10]))
    more = f" and {len(numbers) - 10} more" if len(numbers) > 10 else ""
    return f"job{'s' if len(numbers) > 1 else ''} {shown_numbers}{more}"


def _start(command: list[str]) -> tuple[subprocess.Popen, object]:
    """A job's process, its output (stdout and stderr) into a temporary file."""
    log = tempfile.TemporaryFile(mode="w+")
    # Only where this process runs no threads of its own (the bpy wheel or
    # Blender does): a fork with threads must call nothing before exec.
    die_with_parent = sys.platform == "linux" and "bpy" not in sys.modules
    try:
        process = subprocess.Popen(
            command,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent if die_with_parent else None,
        )
    except BaseException:
        log.close()
        raise
    return process, log


def _die_with_parent() -> None:
    """(Linux, in a job's process before it starts) SIGTERM the job, which then
    cleans up, should the runner die without stopping it (SIGKILL)."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _stop(running: dict, close: bool = True) -> None:
    """Stop every running job: SIGTERM (each cleans up), SIGKILL after 5 s;
    then close their outputs and forget them, unless not ``close``."""
    with signals_held():  # a second Ctrl+C does not leave the rest running
        for process, _ in running.values():
            with contextlib.suppress(OSError):
                process.terminate()
        deadline = time.monotonic() + 5
        for process, _ in running.values():
            try:
                process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if close:
            for _, log in running.values():
                log.close()
            running.clear()


def _refused() -> tuple[type, ...]:
    """What exits 2 (bad input, nothing written): the batch's own BadInput, and
    the add-on's InputError from anywhere below (the add-on is loaded when one
    was raised, and only then looked up: no import before an exception)."""
    errors = sys.modules.get("spacewarp_addon.kernel.errors")
    return (BadInput,) if errors is None else (BadInput, errors.InputError)


def main(argv=None) -> int:
    catch_signals()
    arguments, blender = script_arguments(sys.argv if argv is None else argv)
    try:
        args = parser().parse_args(arguments)
    except SystemExit as exit_status:  # argparse: --help (0) or a usage error (2)
        return int(exit_status.code or 0)
    try:
        if args.jobs:
            return run_jobs(args, blender)
        start_threads_without_signals()
        checked = validate(args, blender)
        written = run(args, checked, blender)
        return wrote(args, written)
    except CannotWrite as error:
        print(f"spacewarp_batch: failed: {error}; nothing written", file=sys.stderr)
        return EXIT_FAILURE
    except _refused() as error:
        if _received:  # the signal came inside Blender's importer, which said "failed"
            return interrupted_status()
        print(f"spacewarp_batch: {one_line(error)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except PinsMissed as missed:
        for line in missed.lines:
            print(f"spacewarp_batch: {line}", file=sys.stderr)
        print("spacewarp_batch: pins missed: nothing written (--allow-miss writes anyway)",
              file=sys.stderr)  # fmt: skip
        return EXIT_PINS_MISSED
    except Interrupted as interrupted:
        if _in_place:  # it came after the outputs were renamed into place: they stay
            print(f"spacewarp_batch: {interrupted} after every output was written",
                  file=sys.stderr)  # fmt: skip
            return wrote(args, _in_place)
        print(f"spacewarp_batch: interrupted ({interrupted}): nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED[interrupted.signum]
    except OutputsMoved as error:
        print(f"spacewarp_batch: {error}", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as error:
        if _received:  # the signal came inside Blender's exporter, which raised its own error
            return interrupted_status()
        import traceback

        traceback.print_exc()
        print(f"spacewarp_batch: failed: {error}", file=sys.stderr)
        return EXIT_FAILURE


def exit_now(status: int) -> None:
    """Exit with ``status`` at once. Blender 4.5's module can deadlock in its
    static destructors at interpreter exit (a file-closing thread it waits for),
    so once bpy is loaded the process ends without running them; every output
    and temporary file is already settled by then."""
    for signum in EXIT_INTERRUPTED:  # the status is settled: a late signal changes nothing
        signal.signal(signum, signal.SIG_IGN)
    sys.stdout.flush()
    sys.stderr.flush()
    if "bpy" in sys.modules:
        remove_blender_temp_dir()
        os._exit(status)
    sys.exit(status)


def remove_blender_temp_dir() -> None:
    """Remove this process's own Blender temporary folder (``bpy.app.tempdir``,
    a ``blender_XXXXXX`` folder in the system's temporary folder), as Blender
    does when it exits: ``os._exit`` skips that. Any other folder is left."""
    folder = Path(sys.modules["bpy"].app.tempdir or ".")
    system = Path(tempfile.gettempdir()).resolve()
    if not folder.name.startswith("blender_") or folder.is_symlink():
        return
    if folder.parent.resolve() == system:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    exit_now(main())
