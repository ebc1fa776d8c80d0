"""The imports between the package's layers run one way (issue 11).

Every module's imports are read with ``ast`` -- module-level ones, those inside functions (lazy) and
those under ``if TYPE_CHECKING:`` -- and checked against the layer order below, which the diagram
in equirotor/__init__.py and the table in docs/design.md state too:

* no module imports a module of a higher layer (a lazy import counts as much as any other);
* no lazy import hides a cycle: the module it imports does not, through its own module-level
  imports, import the importing module back;
* lazy imports stay only for the CLI and for optional heavy dependencies.
"""
from __future__ import annotations

import ast
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import equirotor

PKG = Path(equirotor.__file__).resolve().parent
REPO = PKG.parent

#: bottom to top; a module may import its own layer and the layers before it (the package root,
#: equirotor/__init__.py, sits below all of them)
LAYERS = ("dynamics", "tasks", "envs", "symmetry", "nets", "control", "rundir", "algos", "evaluation", "export",
          "sweep", "cli")

#: third-party packages that may be imported inside functions: the optional heavy dependencies,
#: loaded when the feature that needs them is used (torch: symmetry's group actions work without it)
LAZY_THIRD_PARTY = {"ray", "onnx", "onnxruntime", "matplotlib", "mpl_toolkits", "plotly", "tensorboard", "tqdm",
                    "torch", "scipy", "gymnasium", "pettingzoo"}
#: package modules that only wrap a heavy dependency (gymnasium spaces, pettingzoo) and may load lazily
LAZY_FRONT_ENDS = {"equirotor.envs.gym_env", "equirotor.envs.pz_env"}
#: modules whose lazy imports may be of anything (the CLI loads each command's layer on use): the CLI
#: package and every subcommand module in it
LAZY_ANYTHING = {"equirotor.cli"}


def _lazy_anything(module: str) -> bool:
    return module in LAZY_ANYTHING or any(module.startswith(m + ".") for m in LAZY_ANYTHING)
#: lazy imports of package modules that are no cycle and are kept on purpose: the EMLP basis solver (SVD
#: of the generator constraints, scipy) loads only when an emlp network is built
LAZY_PENDING = {
    ("equirotor.nets.builders", "equirotor.nets.emlp"),
}


@dataclass(frozen=True)
class Imp:
    src: str
    target: str  # dotted name: a package module, or the first name of a third-party one
    line: int
    lazy: bool  # inside a function
    type_only: bool  # under ``if TYPE_CHECKING:``

    @property
    def internal(self) -> bool:
        return self.target == "equirotor" or self.target.startswith("equirotor.")

    def __str__(self) -> str:
        kind = "lazy " if self.lazy else ""
        return f"{self.src}:{self.line} {kind}imports {self.target}"


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(mod: str) -> list[Imp]:
    path = MODULES[mod]
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: list[Imp] = []

    def visit(node, lazy: bool, type_only: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                for alias in child.names:
                    name = alias.name
                    out.append(Imp(mod, name if name.startswith("equirotor") else name.split(".")[0],
                                   child.lineno, lazy, type_only))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[:len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                if not target.startswith("equirotor"):
                    out.append(Imp(mod, target.split(".")[0], child.lineno, lazy, type_only))
                    continue
                for alias in child.names:  # ``from . import gym_env`` imports a module
                    sub = f"{target}.{alias.name}"
                    out.append(Imp(mod, sub if sub in MODULES else target, child.lineno, lazy, type_only))
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, True, type_only)
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                visit(child, lazy, True)
            else:
                visit(child, lazy, type_only)

    visit(ast.parse(path.read_text(), str(path)), False, False)
    return out


IMPORTS = [i for m in MODULES for i in _imports(m)]


def _layer(mod: str) -> int:
    parts = mod.split(".")
    return -1 if len(parts) == 1 else LAYERS.index(parts[1])


def test_every_package_has_a_layer():
    tops = sorted({m.split(".")[1] for m in MODULES if "." in m})
    missing = [t for t in tops if t not in LAYERS]
    assert not missing, f"{missing} have no place in LAYERS; add them where they belong"


def test_imports_between_layers_run_one_way():
    up = [f"{i} ({LAYERS[_layer(i.target)]} is above {LAYERS[_layer(i.src)] if _layer(i.src) >= 0 else 'the root'})"
          for i in IMPORTS if i.internal and _layer(i.target) > _layer(i.src)]
    assert not up, "imports from a lower layer into a higher one:\n" + "\n".join(up)


def _module_level_graph() -> dict[str, set]:
    """{module: the package modules its module-level imports name}. (Importing a.b.c also runs a and
    a.b, but a parent package that is being imported is already in sys.modules, so that alone makes
    no failing cycle.)"""
    graph = {m: set() for m in MODULES}
    for i in IMPORTS:
        if i.internal and not i.lazy and not i.type_only:
            graph[i.src].add(i.target)
    return graph


def _reaches(graph: dict, start: str, goal: str) -> bool:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m == goal:
            return True
        if m not in seen:
            seen.add(m)
            todo.extend(graph.get(m, ()))
    return False


def test_no_lazy_import_hides_a_cycle():
    graph = _module_level_graph()
    hidden = [str(i) for i in IMPORTS
              if i.internal and i.lazy and not _lazy_anything(i.src) and _reaches(graph, i.target, i.src)]
    assert not hidden, ("lazy imports whose module imports the importer back (a cycle that only the "
                        "function-level import keeps from failing):\n" + "\n".join(hidden))


def test_lazy_imports_only_for_optional_dependencies_and_the_cli():
    bad = []
    for i in IMPORTS:
        if not i.lazy or _lazy_anything(i.src):
            continue
        if i.internal:
            ok = i.target in LAZY_FRONT_ENDS or (i.src, i.target) in LAZY_PENDING
        else:
            ok = i.target in LAZY_THIRD_PARTY or i.target in sys.stdlib_module_names
        if not ok:
            bad.append(str(i))
    assert not bad, ("imports inside functions outside the CLI that are no optional heavy dependency; "
                     "import them at module level:\n" + "\n".join(bad))


def _probe_imports(source: str, mod: str, tmp_path: Path) -> list[Imp]:
    path = tmp_path / "probe.py"
    path.write_text(source)
    MODULES[mod] = path
    try:
        return _imports(mod)
    finally:
        del MODULES[mod]


def test_the_checker_sees_lazy_relative_and_type_only_imports(tmp_path):
    src = ("from typing import TYPE_CHECKING\n"
           "from . import config\n"
           "if TYPE_CHECKING:\n"
           "    from ..export import api\n"
           "def f():\n"
           "    from ..evaluation.curves import evaluate_benchmark\n"
           "    import onnx\n")
    got = _probe_imports(src, "equirotor.algos._probe", tmp_path)
    mod = "equirotor.algos._probe"
    assert got == [Imp(mod, "typing", 1, False, False), Imp(mod, "equirotor.algos.config", 2, False, False),
                   Imp(mod, "equirotor.export.api", 4, False, True),
                   Imp(mod, "equirotor.evaluation.curves", 6, True, False), Imp(mod, "onnx", 7, True, False)]
    assert [_layer(i.target) > _layer(mod) for i in got if i.internal] == [False, True, True]


def test_the_layer_diagram_and_the_design_table_state_the_same_order():
    doc = equirotor.__doc__ or ""
    line = next(ln for ln in doc.splitlines() if "->" in ln)
    names = [n for part in line.split("->") for n in part.strip().split("/")]
    assert names == list(LAYERS), f"equirotor/__init__.py's diagram {line.strip()!r} is not {LAYERS}"
    design = (REPO / "docs" / "design.md").read_text()
    table = re.findall(r"^\|[^|]+\| `equirotor\.(\w+)` \|", design, flags=re.M)
    assert table == list(LAYERS), f"docs/design.md's layer table lists {table}, not {LAYERS}"


@pytest.mark.parametrize("mod", ["equirotor.algos.trainer", "equirotor.evaluation.policy", "equirotor.rundir"])
def test_the_run_directory_sits_below_its_users(mod):
    # the trainer writes with equirotor.rundir; evaluation and export read with it; none imports the other
    targets = {i.target for i in IMPORTS if i.src == mod and i.internal}
    if mod == "equirotor.rundir":
        assert not {t for t in targets if _layer(t) > LAYERS.index("rundir")}
    else:
        assert any(t.startswith("equirotor.rundir") for t in targets)
    assert not any(t.startswith("equirotor.evaluation") for t in targets if mod.startswith("equirotor.algos"))
