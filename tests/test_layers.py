"""The package's layers: one-way imports (kernel <- scene <- ui), no circles,
and scene modules that import on their own."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

pytestmark = pytest.mark.blender

PACKAGE = ROOT / "spacewarp_addon"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(unresolved: list | None = None) -> dict[str, set[str]]:
    """Module -> the package modules it imports (relative imports, lazy ones too);
    relative imports that name no module of the package go to ``unresolved``."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
                if target not in modules and unresolved is not None:
                    unresolved.append(f"{name}: from {'.' * node.level}{node.module or ''}")
                for candidate in (target, *(f"{target}.{a.name}" for a in node.names)):
                    if candidate in modules and candidate != name:
                        deps.add(candidate)
            elif isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
                absolute = node.module if isinstance(node, ast.ImportFrom) else None
                for imported in [*names, absolute]:
                    assert not (imported or "").startswith("spacewarp_addon"), (
                        f"{name} imports the package by its absolute name"
                    )
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_every_relative_import_names_a_module_of_the_package():
    unresolved = []
    _imports(unresolved)
    assert unresolved == []


def test_no_module_imports_one_that_imports_it_back():
    assert _cycles(_imports()) == []


def test_the_cycle_check_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_arrows_run_one_way_kernel_scene_ui():
    layer = {"kernel": 0, "scene": 1, "ui": 2}
    for module, deps in _imports().items():
        parts = module.split(".")
        if len(parts) < 2 or parts[1] not in layer:
            continue
        for dep in deps:
            dep_parts = dep.split(".")
            if len(dep_parts) > 1 and dep_parts[1] in layer:
                assert layer[dep_parts[1]] <= layer[parts[1]], f"{module} imports {dep}"


def test_the_kernel_imports_neither_bpy_nor_mathutils():
    for path in (PACKAGE / "kernel").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module]
            else:
                continue
            for name in names:
                assert name.split(".")[0] not in {"bpy", "mathutils", "bpy_extras"}, path


#: scene/'s subpackages in the order of the data's way through: each imports
#: only those before it. The three outputs (curves, the live preview's
#: channels, the viewport's diagnostics) never import each other; the use
#: cases (``session``, then ``variations``, which bakes through it) come last.
SUBPACKAGE_ORDER = {
    "blender": 0,
    "capture": 1,
    "feet": 2,
    "lattice": 3,
    "solve": 4,
    "bake": 5,
    "preview": 5,
    "diagnostics": 5,
    "session": 6,
    "variations": 7,
}


def _scene_part(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[1] == "scene" else None


def test_scene_subpackages_follow_the_data_flow():
    for module, deps in _imports().items():
        part = _scene_part(module)
        if part is None:
            continue
        assert part in SUBPACKAGE_ORDER, f"{module}: a scene module outside the known subpackages"
        for dep in deps:
            other = _scene_part(dep)
            if other is None or other == part:
                continue
            assert SUBPACKAGE_ORDER[other] < SUBPACKAGE_ORDER[part], f"{module} imports {dep}"


def test_private_modules_are_imported_only_inside_their_subpackage():
    """``scene/<part>/_name.py`` is that part's own: no other part imports it
    (nor does ui/ or a script: they see the public modules)."""
    for module, deps in _imports().items():
        for dep in deps:
            if dep.rpartition(".")[2].startswith("_") and not dep.endswith("__init__"):
                owner = dep.rpartition(".")[0]
                assert module.startswith(owner + "."), f"{module} imports the private {dep}"
    for folder in ("scripts", "spacewarp_addon/ui"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and "scene" in (node.module or ""):
                    last = node.module.rpartition(".")[2]
                    assert not last.startswith("_"), f"{path.name} imports {node.module}"


#: The live preview is imported only by itself, by the session, which pauses it
#: while a bake runs, and by what bakes through the session (variations).
PREVIEW_USERS = {"preview.live", "session", "variations"}

SCENE_MODULES = sorted(
    ".".join(p.relative_to(PACKAGE / "scene").with_suffix("").parts)
    for p in (PACKAGE / "scene").rglob("*.py")
    if p.name != "__init__.py"
)


@pytest.mark.parametrize("module", SCENE_MODULES)
def test_each_scene_module_imports_on_its_own(module):
    code = (
        "import sys, bpy\n"
        f"import spacewarp_addon.scene.{module}\n"
        "print('spacewarp_addon.scene.preview.live' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert result.returncode == 0, result.stderr[-2000:]
    loaded = result.stdout.strip().splitlines()[-1] == "True"
    assert loaded == (module in PREVIEW_USERS)


#: Test files by layer: what each prefix may need.
TEST_LAYERS = ("test_kernel_", "test_scene_", "test_batch", "test_farm", "test_layers")
#: What a kernel test may not import: it runs on NumPy alone.
NOT_IN_KERNEL_TESTS = {"bpy", "mathutils", "bpy_extras", "addon_utils", "scenes"}


def _marked_blender(tree: ast.Module) -> bool:
    return any(
        isinstance(node, ast.Assign)
        and any(getattr(t, "id", None) == "pytestmark" for t in node.targets)
        and "blender" in ast.unparse(node.value)
        for node in tree.body
    )


def _test_imports(tree: ast.Module) -> set[str]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", sorted((ROOT / "tests").glob("test_*.py")), ids=lambda p: p.name)
def test_tests_are_named_and_marked_by_layer(path):
    """``test_kernel_*`` needs NumPy only (no bpy, no scene or ui module, not
    marked); every other test file needs Blender and says so with
    ``pytestmark = pytest.mark.blender``, so ``-m "not blender"`` selects the
    NumPy-only tests. No test module imports another test module's private names."""
    assert path.name.startswith(TEST_LAYERS), f"{path.name}: name it by its layer {TEST_LAYERS}"
    tree = ast.parse(path.read_text())
    imports = _test_imports(tree)
    if path.name.startswith("test_kernel_"):
        assert not _marked_blender(tree), f"{path.name} is a kernel test: NumPy only, not marked"
        roots = {name.split(".")[0] for name in imports}
        assert not roots & NOT_IN_KERNEL_TESTS, f"{path.name} imports {roots & NOT_IN_KERNEL_TESTS}"
        assert not [
            m for m in imports if m.startswith(("spacewarp_addon.scene", "spacewarp_addon.ui"))
        ]
    else:
        assert _marked_blender(tree), f"{path.name} needs bpy: pytestmark = pytest.mark.blender"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("test_"):
            private = [a.name for a in node.names if a.name.startswith("_")]
            assert not private, f"{path.name} imports {private} from {node.module}"


def _names_a_module(dotted: str) -> bool:
    path = ROOT.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _top_level_names(dotted: str) -> set[str]:
    """The names a module (or a package's ``__init__``) defines or imports at its top."""
    path = ROOT.joinpath(*dotted.split("."))
    path = path.with_suffix(".py") if path.with_suffix(".py").is_file() else path / "__init__.py"
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                elements = target.elts if isinstance(target, ast.Tuple) else [target]
                names |= {e.id for e in elements if isinstance(e, ast.Name)}
        elif isinstance(node, ast.Import | ast.ImportFrom):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


@pytest.mark.parametrize("folder", ["scripts", "tests"])
def test_scripts_and_tests_import_what_the_package_has(folder):
    """Every ``spacewarp_addon`` import of a script or test (lazy ones too)
    names a module, and ``from <module> import name`` a submodule or a name the
    module defines."""
    wrong = []
    for path in (ROOT / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                modules = [a.name for a in node.names if a.name.startswith("spacewarp_addon")]
                wrong += [f"{path.name}: import {m}" for m in modules if not _names_a_module(m)]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "spacewarp_addon"
            ):
                if not _names_a_module(node.module):
                    wrong.append(f"{path.name}: from {node.module}")
                    continue
                defined = _top_level_names(node.module)
                for alias in node.names:
                    if alias.name not in defined and not _names_a_module(
                        f"{node.module}.{alias.name}"
                    ):
                        wrong.append(f"{path.name}: from {node.module} import {alias.name}")
    assert wrong == []


def test_every_scene_subpackage_says_what_it_holds():
    for init in (PACKAGE / "scene").glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and len(doc.split()) >= 8, f"{init.parent.name}/__init__.py needs a docstring"
