"""The shape of the package: an acyclic import graph, a kernel package that is a leaf,
and no module that takes another module's private (underscore) names.

The graph is read from the source with :mod:`ast`, function-local imports and
imports under ``if TYPE_CHECKING:`` included (a lazy import or an annotation
still makes one module depend on another).
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "adjointdoc"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str, modules: set[str]) -> set[str]:
    """The package modules that ``path`` imports, anywhere in the file."""
    is_package = path.name == "__init__.py"
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = name.split(".") if is_package else name.split(".")[:-1]
                    parts = parts[: len(parts) - child.level + 1]
                    base = ".".join([*parts, base] if base else parts)
                targets = [base] + [f"{base}.{a.name}" for a in child.names]
            else:
                visit(child)
                continue
            for t in targets:
                # "from a.b import c" names a function c, or a module a.b.c: the deepest
                # module of the package that the name reaches is the one imported
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                # importing a.b.c runs the __init__ of every package above it, unless
                # the importer sits inside that package (its __init__ already ran)
                while t and t != name and not name.startswith(t + "."):
                    found.add(t)
                    t = t.rpartition(".")[0]

    visit(ast.parse(path.read_text(encoding="utf-8")))
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (the package root itself left out).

    ``adjointdoc/__init__.py`` re-exports names lazily and every module imports
    it implicitly, so it is not a node.
    """
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    modules = set(paths)
    graph = {m: _imports(p, m, modules) for m, p in paths.items()}
    graph.pop("adjointdoc")
    return {m: {d for d in deps if d != "adjointdoc"} for m, deps in graph.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as a list of modules (first == last), or [] if there is none."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str]:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (found := visit(d)):
                return found
        stack.pop()
        state[m] = 2
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_sees_lazy_imports():
    graph = import_graph()
    # the command line loads the paper pipeline inside its command only
    assert "adjointdoc.paper" in graph["adjointdoc.cli.commands"]
    assert "adjointdoc._kernels.transport" in graph["adjointdoc.pairs"]


def test_the_import_graph_is_acyclic():
    cycle = _cycle(import_graph())
    assert not cycle, " -> ".join(cycle)


def test_the_graph_sees_annotation_imports(tmp_path):
    mod = tmp_path / "m.py"
    mod.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                   "    from adjointdoc.grid import Grid\n")
    assert _imports(mod, "adjointdoc.m", {"adjointdoc.grid", "adjointdoc.m"}) == {
        "adjointdoc.grid"}


def private_imports() -> list[str]:
    """``module: target.name`` for every underscore name a module imports from another.

    The kernel modules inside ``adjointdoc._kernels`` may share names among
    themselves; every other module imports only public names.
    """
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    found = []
    for name, path in sorted(paths.items()):
        parts = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.ImportFrom):
                continue
            base = node.module or ""
            if node.level:
                up = parts[: len(parts) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            if not base.startswith("adjointdoc"):
                continue
            kernels = name.startswith("adjointdoc._kernels") and base.startswith(
                "adjointdoc._kernels")
            for alias in node.names:
                private = alias.name.startswith("_") and not alias.name.startswith("__")
                if private and not kernels:
                    found.append(f"{name}: {base}.{alias.name}")
    return found


def test_no_module_imports_another_modules_private_names():
    hits = private_imports()
    assert not hits, "\n".join(hits)


#: words of a lab notebook (machines, loads, what was tried) that belong in docs/devnotes/
_NOTEBOOK = re.compile(r"EPYC|Xeon|at load|(was|were|and) not kept|was tried|shared machine|"
                       r"this machine", re.I)


def test_the_notebook_words_stay_in_the_devnotes():
    root = PACKAGE.parent
    files = [*PACKAGE.rglob("*.py"), root / "README.md", *(root / "docs").glob("*.md")]
    hits = [f"{p.relative_to(root)}:{i}" for p in files
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if _NOTEBOOK.search(line)]
    assert not hits, hits


def test_the_kernel_package_is_a_leaf():
    """``adjointdoc._kernels`` imports nothing from the rest of the package."""
    graph = import_graph()
    kernels = {m for m in graph if m.startswith("adjointdoc._kernels")}
    outside = {m: sorted(d for d in graph[m] if d not in kernels) for m in kernels}
    assert kernels and not any(outside.values()), outside


def test_a_new_study_method_is_one_decorated_function():
    """Register a toy method; run_case, a Study and the resource estimate all take it."""
    import numpy as np

    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.methods import METHODS, MethodResult, register
    from adjointdoc.resources import estimate_case
    from adjointdoc.scenario import Scenario
    from adjointdoc.studies import Study, run_case

    @register("toy_uniform", label="Toy: the uniform density", cost="evaluation")
    def toy(case):
        phi = case.scenario.grid.uniform()
        K = case.scenario.n_intervals
        return MethodResult(density=np.repeat(phi[None], K + 1, axis=0),
                            control=np.zeros((K, 2, *phi.shape)),
                            P_t=probability(phi, case.model, case.scenario.grid),
                            iterations=case.budget.iterations, status="toy")

    try:
        sc = Scenario.quick(nx=12, ny=12, horizon_hours=2.0, n_headings=4, n_speeds=1)
        rec = run_case(sc.to_dict(), "toy_uniform", maxiter=3)
        # an independent evaluation of the same density
        want = probability(sc.grid.uniform(), TargetModel.from_scenario(sc), sc.grid)
        assert rec["P_t"] == want and rec["iterations"] == 3 and rec["status"] == "toy"
        assert Study(name="toy", base=sc, methods=("toy_uniform",)).methods == ("toy_uniform",)
        assert estimate_case(sc, "toy_uniform").operations > 0
    finally:
        METHODS.pop("toy_uniform")


#: words that point at files outside the repository (notes, issue trackers, shared folders)
#: (spelled in pieces, so that no other search of the repository finds them here)
_OUTSIDE = re.compile("|".join([r"\.\./" + "shared", r"\b" + "shared/", r"\bDES" + r"IGN\b",
                                "STY" + r"LE\.md", "NUMBA" + "_NOTES", r"\bissues? \d+",
                                r"\bissue item", r"\bthe issue\b", r"\bissue's\b"]))


def _tracked_text_files() -> list[Path]:
    root = PACKAGE.parent
    try:
        out = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True,
                             check=True).stdout.split()
        files = [root / f for f in out]
    except (OSError, subprocess.CalledProcessError):  # not a checkout: every file below
        files = [p for p in root.rglob("*") if p.is_file() and ".git" not in p.parts
                 and ".venv" not in p.parts]
    text = []
    for p in files:
        if p.suffix in {".png", ".gif", ".nc", ".npz", ".zarr"} or not p.is_file():
            continue
        try:
            p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        text.append(p)
    return text


def test_the_pattern_finds_outside_references():
    for text in ("see ../" + "shared/x.md", "DES" + "IGN section 2", "STY" + "LE.md",
                 "NUMBA" + "_NOTES pitfall", "(issue 5)", "as the issue asks"):
        assert _OUTSIDE.search(text), text
    for text in ("the design of the solver", "an issue of scale", "shared by all substeps"):
        assert not _OUTSIDE.search(text), text


def test_no_text_refers_to_files_outside_the_repository():
    here = Path(__file__).resolve()  # this file holds the pattern and its own test cases
    hits = [f"{p.relative_to(PACKAGE.parent)}:{i}: {line.strip()}"
            for p in _tracked_text_files() if p.resolve() != here
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if _OUTSIDE.search(line)]
    assert not hits, "\n".join(hits)


def test_help_loads_neither_numpy_nor_numba():
    """``adjointdoc --help`` builds the whole parser from NumPy-free modules."""
    import os
    import sys

    code = ("import sys\nfrom adjointdoc.cli import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'numba', 'scipy', 'xarray') if m in sys.modules))")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True).stdout
    assert "usage: adjointdoc" in out
    assert out.strip().splitlines()[-1] == "[]", out.strip().splitlines()[-1]
