"""The architecture rules of the house (issue 27), computed on this repository's sources.

Layers, lower first (a module imports only its own layer or a lower one): ``backend`` and
``config_io``, ``geometry``, ``kalman``, ``association``, ``tracker/``, ``data/``, ``metrics/``,
``envs/``, ``policy/``, ``commands/``, ``cli``. No import circle; no private name imported
across packages; at most 15 top-level modules in ``trackenv/``; no module file name twice
under ``trackenv/`` and ``learners/``; modules at most 500 lines, functions at most 80; the
tracker step's helpers take at most 6 arguments; ``gymnasium``, ``torchrl``, ``ray`` and
``pettingzoo`` only where allowed; ``trackenv`` never imports ``learners`` (the CLI's ``sweep``
loads it by name). Imports under ``if TYPE_CHECKING:`` count.
"""

from __future__ import annotations

import ast
import functools
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("trackenv", "learners")
LAYERS = {  # lower layers first; a module may import its own or a lower rank only
    "trackenv.backend": 0, "trackenv.config_io": 0, "trackenv.geometry": 1, "trackenv.kalman": 2,
    "trackenv.association": 3, "trackenv.tracker": 4, "trackenv.data": 5, "trackenv.metrics": 6,
    "trackenv.envs": 7, "trackenv.policy": 8, "trackenv.commands": 9, "trackenv.cli": 10,
    "trackenv.__main__": 11, "trackenv": 12,
}
ONLY_IN = {  # third-party package -> the module prefixes that may import it
    "gymnasium": ("trackenv.envs", "learners"),
    "torchrl": ("trackenv.envs.torchrl_env", "trackenv.policy", "learners",
                "trackenv.envs.multiagent"),
    "ray": ("trackenv.commands.ray_runs", "learners"),
    "pettingzoo": ("trackenv.envs.multiagent",),
}
LEARNERS_LOADER = "trackenv.commands.sweep"  # loads learners by name, the one exception
MAX_LINES, MAX_FUNCTION_LINES, MAX_TOP_LEVEL, MAX_STEP_ARGS = 500, 80, 15, 6


@dataclass(frozen=True)
class Import:
    """One import statement's target in a module."""

    module: str
    """the importing module (dotted)"""
    target: str
    """the imported module, resolved (dotted)"""
    names: tuple[str, ...]
    """the names of a ``from ... import``"""
    where: str
    """``path:line``"""


@dataclass
class Repository:
    """What the rules read of the sources: modules, their paths and trees, imports."""

    paths: dict[str, Path] = field(default_factory=dict)
    trees: dict[str, ast.Module] = field(default_factory=dict)
    imports: list[Import] = field(default_factory=list)

    def is_package(self, name: str) -> bool:
        return self.paths[name].name == "__init__.py"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module of a (possibly relative) ``from ... import``."""
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


@functools.cache
def repository() -> Repository:
    repo = Repository()
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            name = _module_name(path)
            repo.paths[name] = path
            repo.trees[name] = ast.parse(path.read_text(encoding="utf-8"))
    for name, tree in repo.trees.items():
        rel = repo.paths[name].relative_to(ROOT)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                repo.imports += [Import(name, a.name, (), f"{rel}:{node.lineno}")
                                 for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(node, name, repo.is_package(name))
                repo.imports.append(Import(name, target, tuple(a.name for a in node.names),
                                           f"{rel}:{node.lineno}"))
    return repo


def _layer(name: str) -> int | None:
    """The layer of a trackenv module: its longest prefix in :data:`LAYERS`."""
    ranks = [(len(p), r) for p, r in LAYERS.items() if name == p or name.startswith(p + ".")]
    return max(ranks)[1] if ranks else None


def _edges(imp: Import) -> set[str]:
    """The repository modules an import reaches (``from pkg import mod`` reaches ``pkg.mod``)."""
    repo = repository()
    targets = {f"{imp.target}.{n}" if f"{imp.target}.{n}" in repo.paths else imp.target
               for n in imp.names} or {imp.target}
    return {t for t in targets if t in repo.paths and t != "trackenv"}


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = defaultdict(set)
    for imp in repository().imports:
        graph[imp.module] |= _edges(imp)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_scan_sees_the_package():
    repo = repository()
    assert {"trackenv.tracker.step", "trackenv.envs.rollout", "learners"} <= set(repo.paths)
    assert any(i.target == "trackenv.tracker.bank" for i in repo.imports)
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_circles():
    assert _cycles(_graph()) == []


def test_layers_point_down():
    wrong = []
    for imp in repository().imports:
        if not imp.module.startswith("trackenv"):
            continue
        for target in _edges(imp):
            low, high = _layer(imp.module), _layer(target)
            if target.startswith("trackenv") and None not in (low, high) and high > low:
                wrong.append(f"{imp.where}: {imp.module} (layer {low}) imports {target} "
                             f"(layer {high})")
    assert wrong == []


def test_the_metrics_judge_any_tracker():
    """``metrics`` reads files or arrays: it imports nothing of the filter, the tracker or the
    envs (only ``backend``, ``config_io``, ``geometry`` and ``data``)."""
    judged = ("trackenv.kalman", "trackenv.association", "trackenv.tracker", "trackenv.envs")
    wrong = [f"{imp.where}: {imp.module} imports {target}" for imp in repository().imports
             if imp.module.startswith("trackenv.metrics") for target in _edges(imp)
             if target.startswith(judged)]
    assert wrong == []


def test_no_private_names_across_packages():
    repo = repository()
    wrong = []
    for imp in repo.imports:
        if imp.target.split(".")[0] not in PACKAGES:  # a third party's private name: its own
            continue
        package = imp.module if repo.is_package(imp.module) else imp.module.rpartition(".")[0]
        source = (imp.target if imp.target in repo.paths and repo.is_package(imp.target)
                  else imp.target.rpartition(".")[0])
        wrong += [f"{imp.where}: {n} of {imp.target} in {imp.module}" for n in imp.names
                  if n.startswith("_") and not n.startswith("__") and source != package]
    assert wrong == []


def test_at_most_15_top_level_modules():
    top = sorted(p.name for p in (ROOT / "trackenv").iterdir()
                 if p.suffix == ".py" or (p / "__init__.py").is_file())
    assert len(top) <= MAX_TOP_LEVEL, top


def test_no_module_name_repeats():
    by_name = defaultdict(list)
    for name, path in repository().paths.items():
        if path.name not in ("__init__.py", "__main__.py"):
            by_name[path.stem].append(name)
    assert {stem: where for stem, where in by_name.items() if len(where) > 1} == {}


def test_no_module_over_500_lines():
    long = {name: path.read_text(encoding="utf-8").count("\n")
            for name, path in repository().paths.items()}
    assert {name: n for name, n in long.items() if n > MAX_LINES} == {}


def _functions(tree: ast.Module):
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def test_no_function_over_80_lines():
    long = [f"{name}.{fn.name} ({fn.end_lineno - fn.lineno + 1} lines)"
            for name, tree in repository().trees.items() for fn in _functions(tree)
            if fn.end_lineno - fn.lineno + 1 > MAX_FUNCTION_LINES]
    assert long == []


def test_tracker_step_helpers_take_at_most_6_arguments():
    """The step and the bank's methods (``self`` not counted); the compiled loops
    (``bank_kernels``) take their arrays one by one."""
    wrong = []
    for name, tree in repository().trees.items():
        if name != "trackenv.tracker.step" and not name.startswith("trackenv.tracker.bank"):
            continue
        if name.endswith("kernels"):
            continue
        for fn in _functions(tree):
            a = fn.args
            n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
            n -= bool(a.args and a.args[0].arg in ("self", "cls"))
            if n > MAX_STEP_ARGS:
                wrong.append(f"{name}.{fn.name} takes {n}")
    assert wrong == []


@pytest.mark.parametrize("package", sorted(ONLY_IN))
def test_third_party_packages_only_where_allowed(package):
    wrong = [f"{i.where}: {i.module}" for i in repository().imports
             if i.target.split(".")[0] == package and not i.module.startswith(ONLY_IN[package])]
    assert wrong == []


def test_trackenv_never_imports_learners():
    wrong = [f"{i.where}: {i.module} imports {i.target}" for i in repository().imports
             if i.module.startswith("trackenv") and i.target.split(".")[0] == "learners"
             and i.module != LEARNERS_LOADER]
    assert wrong == []
