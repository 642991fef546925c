"""The package's shape: no import cycle inside ``bevstack/``.

The import graph is read with ``ast`` (nothing is imported): every ``import`` and ``from ... import``
anywhere in a module (module level, inside functions and classes) is an edge, relative imports are
resolved against the importing module's package, and importing ``a.b.c`` also runs ``a/__init__``
and ``a/b/__init__``, so those are edges too, except the importer's own enclosing packages (they are
already being imported when it runs).  ``from pkg import name`` is an edge to ``pkg.name`` when that
is a module, else to ``pkg``.  Imports under ``if TYPE_CHECKING:`` never run and are not edges.
"""
import ast
import os
from collections import deque
from typing import Dict, List, Set

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def module_files(package_dir: str) -> Dict[str, str]:
    """Dotted module name -> file, for every ``.py`` under ``package_dir`` (a package's name is its
    ``__init__.py``)."""
    top = os.path.basename(os.path.normpath(package_dir))
    files = {}
    for folder, _, names in os.walk(package_dir):
        rel = os.path.relpath(folder, package_dir)
        parts = [top] + ([] if rel == '.' else rel.split(os.sep))
        for name in names:
            if name.endswith('.py'):
                mod = parts if name == '__init__.py' else parts + [name[:-3]]
                files['.'.join(mod)] = os.path.join(folder, name)
    return files


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` except the bodies of ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and 'TYPE_CHECKING' in ast.unparse(child.test):
                stack.extend(child.orelse)
            else:
                stack.append(child)


def _targets(node: ast.AST, module: str, is_package: bool, files: Dict[str, str]) -> List[str]:
    """Dotted names one import statement imports (before resolving to existing modules)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ''
    if node.level:
        package = module.split('.') if is_package else module.split('.')[:-1]
        anchor = package[:len(package) - node.level + 1]
        base = '.'.join(anchor + ([base] if base else []))
    subs = [f'{base}.{a.name}' for a in node.names if f'{base}.{a.name}' in files]
    return subs if len(subs) == len(node.names) else [base] + subs


def import_graph(package_dir: str) -> Dict[str, Set[str]]:
    """Module -> the modules inside the package that importing it runs (see the module docstring)."""
    files = module_files(package_dir)
    edges: Dict[str, Set[str]] = {m: set() for m in files}
    for module, path in files.items():
        is_package = path.endswith('__init__.py')
        with open(path, encoding='utf-8') as f:
            tree = ast.parse(f.read(), filename=path)
        own = {'.'.join(module.split('.')[:i]) for i in range(1, module.count('.') + 2)}
        for node in _runtime_nodes(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for target in _targets(node, module, is_package, files):
                while target and target not in files:  # a name inside a module: the module
                    target = target.rpartition('.')[0]
                parts = target.split('.') if target else []
                for i in range(1, len(parts) + 1):  # the target and the packages it runs first
                    name = '.'.join(parts[:i])
                    if name in files and name not in own:
                        edges[module].add(name)
    return edges


def cycles(edges: Dict[str, Set[str]]) -> List[List[str]]:
    """One shortest cycle per strongly connected component of more than one module (Tarjan)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    components: List[Set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return [_shortest_cycle(edges, comp) for comp in components]


def _shortest_cycle(edges: Dict[str, Set[str]], comp: Set[str]) -> List[str]:
    """A shortest path from the component's first module back to itself, inside the component."""
    start = min(comp)
    parent = {start: None}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in sorted(edges[v] & comp):
            if w == start:
                path = [v]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return path[::-1] + [start]
            if w not in parent:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f'{sorted(comp)} is not strongly connected')


def test_bevstack_has_no_import_cycle():
    found = cycles(import_graph(os.path.join(ROOT, 'bevstack')))
    assert not found, ('import cycles inside bevstack/ (move the shared helper to the module that owns '
                       'it, or import in the other direction):\n' + '\n'.join(' -> '.join(c) for c in found))


def _write(root, files: Dict[str, str]) -> str:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return str(root / 'pkg')


def test_the_walk_finds_a_cycle_through_a_function_level_relative_import(tmp_path):
    pkg = _write(tmp_path, {'pkg/__init__.py': '', 'pkg/a.py': 'from .b import helper\n',
                            'pkg/b.py': 'def helper():\n    from .sub.c import thing\n    return thing\n',
                            'pkg/sub/__init__.py': '', 'pkg/sub/c.py': 'import pkg.a\nthing = 1\n'})
    assert cycles(import_graph(pkg)) == [['pkg.a', 'pkg.b', 'pkg.sub.c', 'pkg.a']]


def test_importing_a_package_is_an_edge_to_its_init(tmp_path):
    pkg = _write(tmp_path, {'pkg/__init__.py': '', 'pkg/models/__init__.py': 'from . import heads\n',
                            'pkg/models/heads.py': 'from ..engine import run\n',
                            'pkg/engine.py': 'from pkg.models.heads import X  # runs pkg/models/__init__ first\n'})
    edges = import_graph(pkg)
    assert edges['pkg.engine'] == {'pkg.models', 'pkg.models.heads'}
    assert edges['pkg.models'] == {'pkg.models.heads'}  # a package's own submodule: no edge back to itself
    assert cycles(edges) == [['pkg.engine', 'pkg.models.heads', 'pkg.engine']]


def test_no_cycle_no_report_and_type_checking_imports_are_not_edges(tmp_path):
    pkg = _write(tmp_path, {'pkg/__init__.py': '', 'pkg/a.py': 'from pkg import b\n',
                            'pkg/b.py': 'from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import a\n'})
    edges = import_graph(pkg)
    assert edges == {'pkg': set(), 'pkg.a': {'pkg.b'}, 'pkg.b': set()}
    assert cycles(edges) == []
