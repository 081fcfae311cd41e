"""The package's layering, read from the source with ``ast`` (nothing is imported).

Rules (a module's imports at any level count: module level, inside functions, and under
``if TYPE_CHECKING``; they are followed transitively through the package's own modules):

* nothing at run time imports ``biped_codegen.symbolic`` or sympy, except the benchmark's
  lambdify baseline, inside a function of ``biped_codegen.bench``;
* plant imports neither control nor observer;
* control does not import plant;
* observer imports neither plant nor control;
* symbolic imports nothing of biped_codegen but params (and itself);
* compiled imports none of plant, control, observer.

A package's ``__init__`` that Python runs on the way to a submodule is not followed (the
top-level ``biped_codegen/__init__.py`` imports compiled, params and relabel only).

The last tests check that the constants given one home (R, the point names) are not defined
again elsewhere.
"""

from __future__ import annotations

import ast
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = "biped_codegen"


@dataclass(frozen=True)
class Import:
    """One import statement's target module (absolute), where it is, and whether it sits
    inside a function."""

    target: str
    line: int
    in_function: bool


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def module_sources(root: Path = SRC) -> dict[str, tuple[str, bool]]:
    """Module name -> (source, is_package) for every .py file of the package."""
    out = {}
    for path in sorted((root / PKG).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (path.read_text(), is_pkg)
    return out


def module_imports(source: str, module: str, is_package: bool, known: set[str]) -> list[Import]:
    """Every import of ``source`` (the module ``module``), resolved to absolute names; ``from
    X import y`` names X.y when that is a known module, else X."""
    tree = ast.parse(source)
    found: list[Import] = []
    package = module if is_package else module.rpartition(".")[0]

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef
                                              | ast.Lambda)
            if isinstance(child, ast.Import):
                found.extend(Import(a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    base_name = ".".join(base + ([child.module] if child.module else []))
                else:
                    base_name = child.module or ""
                for a in child.names:
                    sub = f"{base_name}.{a.name}"
                    found.append(Import(sub if sub in known else base_name, child.lineno,
                                        in_function))
            elif isinstance(child, ast.Call):  # __import__("x") / importlib.import_module("x")
                f = child.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(
                    f, ast.Attribute) else ""
                if (name in ("__import__", "import_module") and child.args
                        and isinstance(child.args[0], ast.Constant)
                        and isinstance(child.args[0].value, str)):
                    found.append(Import(child.args[0].value, child.lineno, in_function))
            visit(child, inner)

    visit(tree, False)
    return found


#: (importer, target, only inside a function): imports the rules allow by name.
ALLOWED = (
    ("biped_codegen.bench", "sympy", True),
    ("biped_codegen.bench", "biped_codegen.symbolic", True),
)


def _allowed(importer: str, imp: Import) -> bool:
    return any(importer == who and _within(imp.target, what) and (imp.in_function or not fn)
               for who, what, fn in ALLOWED)


def import_graph(sources: dict[str, tuple[str, bool]]) -> dict[str, list[Import]]:
    """Module -> its imports, minus the allowed ones."""
    known = set(sources)
    return {m: [i for i in module_imports(src, m, is_pkg, known) if not _allowed(m, i)]
            for m, (src, is_pkg) in sources.items()}


def reachable(graph: dict[str, list[Import]], start: str) -> dict[str, list[str]]:
    """Every module reachable from ``start`` (the package's own followed, others as leaves)
    -> the chain that reaches it."""
    chains = {start: [start]}
    todo = deque([start])
    while todo:
        m = todo.popleft()
        for imp in graph.get(m, []):
            if imp.target not in chains:
                chains[imp.target] = chains[m] + [f"{imp.target} (line {imp.line} of {m})"]
                if imp.target in graph:
                    todo.append(imp.target)
    return chains


#: (who, forbidden targets, allowed targets or None): who -> any forbidden is a violation; with
#: an allowed list, any biped_codegen target not in it is one too.
RULES = (
    ("runtime", ("biped_codegen.symbolic", "sympy"), None),
    ("biped_codegen.plant", ("biped_codegen.control", "biped_codegen.observer"), None),
    ("biped_codegen.control", ("biped_codegen.plant",), None),
    ("biped_codegen.observer", ("biped_codegen.plant", "biped_codegen.control"), None),
    ("biped_codegen.symbolic", (), ("biped_codegen.params", "biped_codegen.symbolic")),
    ("biped_codegen.compiled", ("biped_codegen.plant", "biped_codegen.control",
                                "biped_codegen.observer"), None),
)


def violations(sources: dict[str, tuple[str, bool]]) -> list[str]:
    """Every broken rule, with the import chain that breaks it."""
    graph = import_graph(sources)
    out = []
    for who, forbidden, allowed in RULES:
        if who == "runtime":
            importers = [m for m in graph if not _within(m, "biped_codegen.symbolic")]
        else:
            importers = [m for m in graph if _within(m, who)]
        for m in importers:
            for target, chain in reachable(graph, m).items():
                if target == m:
                    continue
                bad = any(_within(target, f) for f in forbidden)
                if allowed is not None and _within(target, PKG):
                    bad = bad or not any(_within(target, a) for a in allowed)
                if bad:
                    out.append(f"{who}: {' -> '.join(chain)}")
    return sorted(set(out))


# -- the package --------------------------------------------------------------------------
def test_the_package_keeps_its_layers():
    found = violations(module_sources())
    assert found == [], "import rules broken:\n" + "\n".join(found)


def test_the_checker_reads_the_real_imports():
    """Not vacuous: the graph has the modules and edges the rules are about, and it sees the
    benchmark's allowed function-level imports of sympy and symbolic."""
    sources = module_sources()
    assert {"biped_codegen.plant", "biped_codegen.observer", "biped_codegen.compiled",
            "biped_codegen.control.series", "biped_codegen.symbolic.derive"} <= set(sources)
    graph = import_graph(sources)
    assert "biped_codegen.compiled" in {i.target for i in graph["biped_codegen.plant"]}
    assert "biped_codegen.params" in {i.target for i in graph["biped_codegen.symbolic.derive"]}
    bench = module_imports(sources["biped_codegen.bench"][0], "biped_codegen.bench", False,
                           set(sources))
    lazy = {i.target for i in bench if i.in_function}
    assert "sympy" in lazy and "biped_codegen.symbolic.derive" in lazy
    assert not [i for i in bench if not i.in_function and _within(i.target, "sympy")]


# -- the checker on made-up sources ----------------------------------------------------------
def _fake(**modules: str) -> dict[str, tuple[str, bool]]:
    """Made-up package: module name (dots as __) -> source; packages end in __init."""
    out = {}
    for key, src in modules.items():
        name = key.replace("__", ".")
        is_pkg = name.endswith(".init")
        out[name.removesuffix(".init")] = (src, is_pkg)
    return out


BASE = dict(
    biped_codegen__init="from biped_codegen.params import Params\n",
    biped_codegen__params="import math\n",
    biped_codegen__compiled="from biped_codegen.params import Params\n",
    biped_codegen__control__init="from biped_codegen.control.series import Controller\n",
    biped_codegen__control__series="from biped_codegen.compiled import load_model\n",
    biped_codegen__observer="from biped_codegen.compiled import load_model\n",
    biped_codegen__plant="from biped_codegen.compiled import load_model\n",
    biped_codegen__bench="def lam():\n    import sympy\n"
                         "    from biped_codegen.symbolic.derive import derive\n",
    biped_codegen__symbolic__init="",
    biped_codegen__symbolic__derive="import sympy\nfrom biped_codegen.params import N_LINKS\n",
)


def test_the_checker_passes_a_clean_made_up_package():
    assert violations(_fake(**BASE)) == []


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        pytest.param({"biped_codegen__plant": "from biped_codegen.control import Controller\n"},
                     "biped_codegen.plant: biped_codegen.plant -> biped_codegen.control",
                     id="plant-imports-control"),
        pytest.param({"biped_codegen__plant": "def f():\n    from . import observer\n"},
                     "biped_codegen.plant: biped_codegen.plant -> biped_codegen.observer",
                     id="plant-imports-observer-relative-in-function"),
        pytest.param({"biped_codegen__plant": "from biped_codegen import relabel\n",
                      "biped_codegen__relabel": "import biped_codegen.control.series\n"},
                     "biped_codegen.plant: biped_codegen.plant -> biped_codegen.relabel",
                     id="plant-reaches-control-through-relabel"),
        pytest.param({"biped_codegen__control__series": "from ..plant import Plant\n"},
                     "biped_codegen.control: biped_codegen.control.series -> "
                     "biped_codegen.plant", id="control-imports-plant-relative"),
        pytest.param({"biped_codegen__observer": "import biped_codegen.control.series\n"},
                     "biped_codegen.observer: biped_codegen.observer -> biped_codegen.control",
                     id="observer-imports-control"),
        pytest.param({"biped_codegen__compiled": "from typing import TYPE_CHECKING\n"
                      "if TYPE_CHECKING:\n    from biped_codegen.plant import Plant\n"},
                     "biped_codegen.compiled: biped_codegen.compiled -> biped_codegen.plant",
                     id="compiled-imports-plant-for-types"),
        pytest.param({"biped_codegen__symbolic__derive": "from biped_codegen import compiled\n"},
                     "biped_codegen.symbolic: biped_codegen.symbolic.derive -> "
                     "biped_codegen.compiled", id="symbolic-imports-compiled"),
        pytest.param({"biped_codegen__plant": "def f():\n    import sympy.physics\n"},
                     "runtime: biped_codegen.plant -> sympy.physics", id="plant-lazy-sympy"),
        pytest.param({"biped_codegen__observer": "import importlib\n"
                      "m = importlib.import_module('biped_codegen.symbolic.derive')\n"},
                     "runtime: biped_codegen.observer -> biped_codegen.symbolic",
                     id="observer-import-module-symbolic"),
        pytest.param({"biped_codegen__bench": "import sympy\n"},
                     "runtime: biped_codegen.bench -> sympy", id="bench-sympy-at-module-level"),
        pytest.param({"biped_codegen__cli": "from biped_codegen import bench\n"
                      "from biped_codegen.symbolic import derive\n"},
                     "runtime: biped_codegen.cli -> biped_codegen.symbolic",
                     id="cli-imports-symbolic"),
    ],
)
def test_the_checker_finds_a_broken_rule(changes, expected):
    found = violations(_fake(**{**BASE, **changes}))
    assert any(v.startswith(expected) for v in found), found


def test_the_benchmark_exception_is_only_for_the_benchmark():
    """bench's lazy imports are allowed; a module importing bench does not inherit a breach,
    but the same lazy import elsewhere is one."""
    clean = _fake(**BASE, biped_codegen__cli="def main():\n    from biped_codegen import bench\n")
    assert violations(clean) == []
    other = _fake(**BASE, biped_codegen__sweep="def f():\n    import sympy\n")
    assert violations(other) == ["runtime: biped_codegen.sweep -> sympy (line 2 of "
                                 "biped_codegen.sweep)"]


# -- one home each ---------------------------------------------------------------------------
def _runtime_trees():
    for name, (src, _) in module_sources().items():
        if not _within(name, "biped_codegen.symbolic"):
            yield name, ast.parse(src)


def test_point_names_have_one_home():
    from biped_codegen.compiled import CompiledModel
    from biped_codegen.symbolic.derive import POINT_NAMES as SYMBOLIC_NAMES
    from biped_codegen.types import POINT_NAMES

    assert CompiledModel.POINT_NAMES is POINT_NAMES
    assert SYMBOLIC_NAMES == POINT_NAMES  # symbolic's own copy (it may import params only)
    homes = []  # modules that assign the names' tuple (looking names up in it is fine)
    for name, tree in _runtime_trees():
        for node in ast.walk(tree):
            value = node.value if isinstance(node, ast.Assign | ast.AnnAssign) else None
            if isinstance(value, ast.Tuple) and all(isinstance(e, ast.Constant)
                                                    for e in value.elts):
                if {e.value for e in value.elts} == set(POINT_NAMES):
                    homes.append(name)
    assert homes == ["biped_codegen.types"], homes


def test_joint_matrix_has_one_home():
    """``np.eye(n, k=-1)`` (the subdiagonal of R) appears only in biped_codegen.joints."""
    homes = []
    for name, tree in _runtime_trees():
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "eye"
                    and any(k.arg == "k" for k in node.keywords)):
                homes.append(name)
    assert homes == ["biped_codegen.joints"], homes


def private_imports(sources: dict[str, tuple[str, bool]]) -> list[str]:
    """``from biped_codegen.X import _name`` across modules (a private name used outside its
    module: it should be public, or live where it is used)."""
    found = []
    for module, (source, _pkg) in sources.items():
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "biped_codegen") and node.module != module:
                found += [f"{module}: from {node.module} import {a.name}"
                          for a in node.names if a.name.startswith("_")]
    return found


def test_no_private_names_cross_modules():
    assert private_imports(module_sources()) == []
    fake = _fake(**{"biped_codegen.a": "_x = 1", "biped_codegen.b": "from biped_codegen.a "
                    "import _x"})
    assert private_imports(fake) == ["biped_codegen.b: from biped_codegen.a import _x"]
