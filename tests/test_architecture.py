"""The import layers of the package, read from the source with ``ast`` (docs/architecture.md).

Every ``import`` and ``from ... import`` of a ``legtrack`` module, at module level and
inside functions, is mapped to its *unit* (a subpackage such as ``legtrack.fusion``, or a
top-level module such as ``legtrack.pipeline``) and checked against :data:`ALLOWED`, the
table of which unit may import which. The table is a directed acyclic graph: data flows one
way, ``io -> camera, imu -> fusion -> kinematics -> evaluation -> report``, with
``calibration``, ``simulate``, ``orientation`` and ``pipeline`` beside that chain and
``cli`` on top.

Function-local imports of the project's own modules are refused too, unless the
importing module is listed in :data:`LOCAL_IMPORTS` with its reason: a local import is
either a hidden cycle or a start-up cost that must be stated.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "legtrack"

#: The base: leaf modules every unit may import.
BASE = frozenset({"legtrack", "errors", "types", "rotations", "constants", "sigproc", "_jit"})

#: unit -> the units it may import (besides itself and BASE). Lowest layer first.
ALLOWED: dict[str, frozenset] = {
    "legtrack": frozenset(),                       # the root package: __version__ only
    "errors": frozenset(),
    "types": frozenset(),
    "rotations": frozenset(),
    "constants": frozenset(),
    "sigproc": frozenset(),
    "_jit": frozenset(),                           # numba decorators of the kernels
    "io": frozenset(),
    "camera": frozenset({"io"}),
    "imu": frozenset({"io"}),
    "fusion": frozenset({"io", "camera", "imu"}),
    "kinematics": frozenset({"io", "camera", "imu", "fusion"}),
    # the simulator writes sessions and their truth with its own leg model: it does not use
    # the estimator's kinematics, so its ground truth is an independent check of it
    "simulate": frozenset({"io"}),
    # camera and reference clocks against the IMUs: from the camera's joints and the gyroscopes
    "clocks": frozenset({"io", "camera", "imu"}),
    "evaluation": frozenset({"io", "camera", "imu", "clocks", "fusion", "kinematics", "simulate"}),
    "report": frozenset({"io", "camera", "imu", "clocks", "fusion", "kinematics", "simulate", "evaluation"}),
    "calibration": frozenset({"io", "camera", "imu"}),
    "orientation": frozenset({"io", "imu", "fusion"}),
    "pipeline": frozenset({"io", "camera", "imu", "clocks", "fusion", "kinematics"}),
    # many sessions: one pipeline run (and its evaluation) per session
    "batch": frozenset({"io", "camera", "imu", "clocks", "fusion", "kinematics", "simulate", "evaluation",
                        "pipeline"}),
    # live tracking: the streaming filter on the batch filter's events, the camera tracker,
    # the clocks, and the presets of the pipeline (the same parameters as `legtrack track`)
    "live": frozenset({"io", "camera", "imu", "clocks", "fusion", "kinematics", "pipeline"}),
    "cli": frozenset({"io", "camera", "imu", "clocks", "fusion", "kinematics", "simulate", "evaluation", "report",
                      "calibration", "orientation", "pipeline", "batch", "live"}),
}

#: Upward edges allowed as exceptions, each to be removed: (importing module prefix, imported
#: unit) -> why. None today; an entry must name what removes it.
KNOWN_UPWARD: dict = {}

#: Modules (prefix) whose function-local imports of legtrack modules are allowed, and why.
LOCAL_IMPORTS = {
    "legtrack.cli": "`legtrack --help` imports every command module to build the parser; each command "
                    "imports what it runs when it runs (cli/main.py)",
    "legtrack.fusion.driver": "the numba kernel is imported on first use, after the default NUMBA_CACHE_DIR "
                              "is set (fusion/driver.py:_kernel)",
    "legtrack.batch": "`legtrack demo`'s own process uses the process pool only: the pipeline (numba, OpenCV) "
                      "and the evaluation are imported where a session is run (batch.py:run_session)",
}


def _module_name(path: Path, src: Path = SRC) -> str:
    parts = path.relative_to(src).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _unit(module: str) -> str:
    """``legtrack.fusion.batch`` -> ``fusion``; ``legtrack.pipeline`` -> ``pipeline``;
    ``legtrack`` and names defined in ``legtrack/__init__.py`` -> ``legtrack``."""
    parts = module.split(".")
    if len(parts) < 2:
        return "legtrack"
    name = parts[1]
    if (PKG / name).is_dir() or (PKG / f"{name}.py").is_file():
        return name
    return "legtrack"


def _imports(path: Path, src: Path = SRC):
    """The module's name and ``(target module, line, inside a function)`` for every import of
    a legtrack module in it."""
    module = _module_name(path, src)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            local = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, in_function) for a in child.names if a.name.split(".")[0] == "legtrack")
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = ".".join(base[:len(base) - (child.level - 1)])
                    if child.module:
                        out.append((f"{base}.{child.module}", child.lineno, in_function))
                    else:
                        out.extend((f"{base}.{a.name}", child.lineno, in_function) for a in child.names)
                elif child.module and child.module.split(".")[0] == "legtrack":
                    out.append((child.module, child.lineno, in_function))
            visit(child, local)

    visit(tree, False)
    return module, out


def _all_imports():
    files = sorted(PKG.rglob("*.py"))
    assert len(files) > 50, f"found only {len(files)} modules under {PKG}"
    return [(p, *_imports(p)) for p in files]


def _listed(module: str, table: dict, unit: str | None = None):
    for key in table:
        prefix, target = key if isinstance(key, tuple) else (key, None)
        if (module == prefix or module.startswith(prefix + ".")) and (target is None or target == unit):
            return key
    return None


def test_the_layer_table_is_acyclic_and_covers_every_unit():
    units = {_unit(_module_name(p)) for p in PKG.rglob("*.py")}
    assert units <= set(ALLOWED), f"units without a row in ALLOWED: {sorted(units - set(ALLOWED))}"
    for u, deps in ALLOWED.items():
        assert deps <= set(ALLOWED), (u, deps - set(ALLOWED))
    # depth-first search for a cycle (the base is a leaf by construction)
    state: dict = {}

    def walk(u, path):
        state[u] = "open"
        for v in ALLOWED[u]:
            assert state.get(v) != "open", f"cycle in ALLOWED: {' -> '.join(path + [v])}"
            if v not in state:
                walk(v, path + [v])
        state[u] = "done"

    for u in ALLOWED:
        if u not in state:
            walk(u, [u])
    for b in BASE:
        assert not ALLOWED[b], f"{b} is in the base and must import no other unit"


def test_no_upward_import():
    bad, used = [], set()
    for path, module, imports in _all_imports():
        src = _unit(module)
        for target, line, _ in imports:
            dst = _unit(target)
            if dst == src or dst in BASE or dst in ALLOWED[src]:
                continue
            key = _listed(module, KNOWN_UPWARD, dst)
            if key is not None:
                used.add(key)
                continue
            bad.append(f"{path.relative_to(SRC)}:{line}: {module} ({src}) imports {target} ({dst})")
    assert not bad, "imports against the layers (docs/architecture.md):\n" + "\n".join(bad)
    stale = set(KNOWN_UPWARD) - used
    assert not stale, f"KNOWN_UPWARD entries no longer needed (delete them): {sorted(stale)}"


def test_no_unlisted_function_local_import_of_the_package():
    bad, used = [], set()
    for path, module, imports in _all_imports():
        for target, line, local in imports:
            if not local:
                continue
            key = _listed(module, LOCAL_IMPORTS)
            if key is not None:
                used.add(key)
                continue
            bad.append(f"{path.relative_to(SRC)}:{line}: {module} imports {target} inside a function")
    assert not bad, ("function-local imports of legtrack modules (import at module level, or list the "
                     "module in LOCAL_IMPORTS with its reason):\n" + "\n".join(bad))
    stale = set(LOCAL_IMPORTS) - used
    assert not stale, f"LOCAL_IMPORTS entries no longer needed (delete them): {sorted(stale)}"


def _catches_import_error(handler: ast.ExceptHandler) -> bool:
    names = []
    t = handler.type
    for e in (t.elts if isinstance(t, ast.Tuple) else [t]):
        if isinstance(e, ast.Name):
            names.append(e.id)
    return handler.type is None or bool({"ImportError", "ModuleNotFoundError"} & set(names))


def test_no_import_error_fallback_around_the_package():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Try) and any(_catches_import_error(h) for h in node.handlers)):
                continue
            for inner in (n for stmt in node.body for n in ast.walk(stmt)):
                own = (isinstance(inner, ast.ImportFrom) and (inner.level > 0 or (inner.module or "").startswith("legtrack"))) \
                    or (isinstance(inner, ast.Import) and any(a.name.startswith("legtrack") for a in inner.names)) \
                    or (isinstance(inner, ast.Call) and getattr(inner.func, "attr", getattr(inner.func, "id", "")) == "import_module")
                if own:
                    bad.append(f"{path.relative_to(SRC)}:{node.lineno}")
                    break
    assert not bad, "a project module imported under `except ImportError` (a fallback that hides bugs):\n" + "\n".join(bad)


@pytest.mark.parametrize("source, expect", [
    ("from ..fusion import run_fusion\n", [("legtrack.fusion", False)]),
    ("def f():\n    from ..kinematics.chain import x\n", [("legtrack.kinematics.chain", True)]),
    ("import legtrack.io\nfrom . import geometry\n", [("legtrack.io", False), ("legtrack.camera.geometry", False)]),
    ("class A:\n    def m(self):\n        import legtrack.report\n", [("legtrack.report", True)]),
])
def test_the_import_reader_on_known_sources(tmp_path, source, expect):
    """The reader itself: relative levels, packages, methods (a checker that reads nothing passes anything)."""
    root = tmp_path / "src"
    (root / "legtrack" / "camera").mkdir(parents=True)
    f = root / "legtrack" / "camera" / "track.py"
    f.write_text(source)
    module, imports = _imports(f, root)
    assert module == "legtrack.camera.track"
    assert [(t, local) for t, _, local in imports] == expect
