"""The package layout (docs/architecture.md): stages import one way, no cycles, cheap imports.

The import graph is read from the source with :mod:`ast` (every ``import`` and ``from ...
import``, at module level or inside a function), so an import added in a function body to
dodge a cycle is caught as well as one at the top.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "drumpiv"

#: The stages from the bottom up. A module may import its own subpackage and any stage of a
#: strictly lower rank, never one of the same rank or above (docs/architecture.md).
RANK = {
    "drumpiv": 0,  # __init__: the version and the lazy subpackages
    "drumpiv.errors": 0,
    "drumpiv.units": 0,
    "drumpiv.io": 1,
    "drumpiv.cf": 1,
    "drumpiv.camera": 2,
    "drumpiv.model": 2,
    "drumpiv.surface": 3,
    "drumpiv.piv": 4,
    "drumpiv.synthetic": 5,
    "drumpiv.dem": 6,
    "drumpiv.figures": 7,
    "drumpiv.pipeline": 8,
    "drumpiv.campaign": 9,
    "drumpiv.api": 10,
    "drumpiv.cli": 11,
    "drumpiv.__main__": 12,
}

#: Heavy libraries that ``import drumpiv`` and ``drumpiv --help`` must not load (issue #23).
HEAVY = ("numba", "scipy", "xarray", "matplotlib", "openpiv", "dask", "skimage", "h5netcdf")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PKG.rglob("*.py")}


def _imports(path: Path, name: str, modules) -> set[str]:
    """The drumpiv modules ``path`` imports (a ``from X import y`` that names a submodule
    counts as an import of that submodule)."""
    tree = ast.parse(path.read_text())
    out = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "drumpiv"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "drumpiv":
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in modules else mod)
    out.discard(name)
    return out


def _stage(name: str) -> str:
    parts = name.split(".")
    two = ".".join(parts[:2])
    return two if two in RANK else "drumpiv"


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {name: _imports(path, name, mods) for name, path in mods.items()}


def test_every_module_belongs_to_a_stage():
    unknown = sorted(n for n in _modules() if n != "drumpiv" and ".".join(n.split(".")[:2])
                     not in RANK)
    assert not unknown, f"modules outside the stages of RANK (add them, or move them): {unknown}"


def _upward(graph) -> list[str]:
    """The imports of ``graph`` that go up or sideways between stages."""
    wrong = []
    for src, targets in graph.items():
        s = _stage(src)
        for t in targets:
            u = _stage(t)
            if u != s and not RANK[u] < RANK[s]:
                wrong.append(f"{src} -> {t}")
    return sorted(wrong)


def _cycles(graph) -> list[list[str]]:
    """The import cycles of ``graph`` (depth-first; each cycle found once per entry)."""
    state: dict[str, int] = {}
    cycles = []

    def visit(u, stack):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if v not in graph:
                continue
            if state.get(v) == 1:
                cycles.append(stack[stack.index(v):] + [v])
            elif not state.get(v):
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for n in sorted(graph):
        if not state.get(n):
            visit(n, [])
    return cycles


def test_imports_run_down_the_stages(graph):
    wrong = _upward(graph)
    assert not wrong, "imports that go up or sideways between stages:\n" + "\n".join(wrong)


def test_no_import_cycles(graph):
    """No cycle between modules, function-level imports included (the figures/plan cycle of
    issue #23 was one of those)."""
    cycles = _cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_each_subpackage_names_its_public_functions():
    """Every subpackage has a docstring (what the stage takes and gives) and an ``__all__``
    whose names all resolve (lazily, through lazy_loader)."""
    import importlib

    for init in sorted(PKG.glob("*/__init__.py")):
        name = _module_name(init)
        mod = importlib.import_module(name)
        assert mod.__doc__ and len(mod.__doc__.split()) > 20, f"{name}: no docstring"
        assert getattr(mod, "__all__", None), f"{name}: no __all__"
        for attr in mod.__all__:
            assert getattr(mod, attr) is not None, f"{name}.{attr}"


def _loaded_after(code: str) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONSTARTUP"}
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys\n"
         "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    loaded = set(out.stdout.split()[-1000:])
    return sorted(loaded & set(HEAVY))


def test_import_drumpiv_is_cheap():
    assert _loaded_after("import drumpiv") == []


@pytest.mark.parametrize("argv", [["--help"], ["analyze", "--help"], ["fit", "--help"],
                                  ["simulate", "--help"], ["batch", "--help"]])
def test_help_is_cheap(argv):
    code = ("import contextlib, io\nfrom drumpiv.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()):\n    main({argv!r})")
    assert _loaded_after(code) == []


def test_the_layering_check_can_fail(tmp_path):
    """The checks above on drawn graphs: a function-level upward import is read and reported,
    and so is the old figures/plan cycle."""
    mods = {"drumpiv.camera.video": None, "drumpiv.pipeline.run": None}
    p = tmp_path / "drumpiv" / "camera"
    p.mkdir(parents=True)
    f = p / "video.py"
    f.write_text("def f():\n    from drumpiv.pipeline.run import analyze\n")
    got = _imports(f, "drumpiv.camera.video", mods)
    assert got == {"drumpiv.pipeline.run"}
    assert _upward({"drumpiv.camera.video": got, "drumpiv.pipeline.run": set()}) == [
        "drumpiv.camera.video -> drumpiv.pipeline.run"]
    old = {"drumpiv.figures.analysis": {"drumpiv.figures.plan"},
           "drumpiv.figures.plan": {"drumpiv.figures.analysis"}}
    assert _cycles(old) == [["drumpiv.figures.analysis", "drumpiv.figures.plan",
                             "drumpiv.figures.analysis"]]
