"""Check the import structure of the Python packages (run by scripts/lint.sh).

Two rules, for each package given (default: the Blender add-on in addon/ and
the Python package in python/gravlensx):

- no import cycle among a package's modules: no module imports a sibling
  that imports it back, directly or through others;
- every import is at module level (in the module body, or in a top-level
  ``if``/``try``), so a module's dependencies are the lines at its top. An
  import inside a function or class is refused unless its line says why it
  must wait: ``# deferred: <reason>`` (a module that loads libtorch, say);
  the summary counts those.

    python scripts/check_imports.py [PACKAGE_DIR ...]

Prints one line per problem and exits 1, or a one-line summary and exits 0.
A package's module is named by its dotted path inside the package
(``tools.bench``); its ``__init__.py`` is the package's own name. Importing
a submodule also runs the package's ``__init__``: that implicit edge is not
counted, only what a module itself names.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_PACKAGES = (ROOT / "addon", ROOT / "python" / "gravlensx")


@dataclass
class Package:
    """One package's modules (dotted names, "" for the package's __init__) and their sibling imports."""

    root: Path
    files: dict[str, Path] = field(default_factory=dict)
    imports: dict[str, dict[str, int]] = field(default_factory=dict)  # module → {sibling: first line}
    nested: list[str] = field(default_factory=list)  # "file:line: ..." for imports inside a def/class
    deferred: list[str] = field(default_factory=list)  # the same, marked "# deferred: <reason>"

    @property
    def name(self) -> str:
        return self.root.name


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def display(package: Package, module: str) -> str:
    return f"{package.name}.{module}" if module else package.name


def resolve(package: Package, module: str, node: ast.ImportFrom | ast.Import) -> Iterator[str]:
    """The package's modules that this import statement names."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            head, _, rest = alias.name.partition(".")
            if head == package.name:
                yield from _longest_module(package, rest)
        return
    if node.level == 0:
        head, _, rest = (node.module or "").partition(".")
        if head != package.name:
            return
        base = rest
    else:
        here = module.split(".") if module else []
        is_package = package.files[module].name == "__init__.py"
        # Level 1 is the module's own package: a package's __init__ is that package.
        up = node.level - 1 if is_package else node.level
        if up > len(here):
            return
        anchor = here[: len(here) - up] if up else here
        base = ".".join(anchor + ([node.module] if node.module else []))
    named = False
    for alias in node.names:
        candidate = f"{base}.{alias.name}" if base else alias.name
        if candidate in package.files:
            named = True
            yield candidate
    if not named or node.module:
        yield from _longest_module(package, base)


def _longest_module(package: Package, dotted: str) -> Iterator[str]:
    parts = dotted.split(".") if dotted else []
    while True:
        candidate = ".".join(parts)
        if candidate in package.files:
            yield candidate
            return
        if not parts:
            return
        parts.pop()


def scan(root: Path) -> Package:
    package = Package(root)
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" not in path.parts:
            package.files[module_name(root, path)] = path
    # A compiled module is known by its stub (_core.pyi): importing it is no import of the package.
    for path in sorted(root.rglob("*.pyi")):
        if "__pycache__" not in path.parts:
            package.files.setdefault(module_name(root, path), path)
    for module, path in package.files.items():
        source = path.read_text(encoding="utf-8")
        lines = source.splitlines()
        tree = ast.parse(source, filename=str(path))
        siblings: dict[str, int] = {}
        for node, nested in walk_imports(tree):
            if nested:
                where = f"{path}:{node.lineno}"
                if deferred_reason(lines[node.lineno - 1]):
                    package.deferred.append(where)
                else:
                    package.nested.append(f"{where}: import inside a function or class (no '# deferred: <reason>')")
            for target in resolve(package, module, node):
                if target != module:
                    siblings.setdefault(target, node.lineno)
        package.imports[module] = siblings
    return package


def deferred_reason(line: str) -> str:
    """The reason a line gives for importing inside a function, or ""."""
    _, marker, reason = line.partition("# deferred:")
    return reason.strip() if marker else ""


def walk_imports(tree: ast.Module) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement, with whether it sits inside a def or class."""

    def visit(node: ast.AST, nested: bool) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, nested
            inner = nested or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda))
            yield from visit(child, inner)

    yield from visit(tree, False)


def cycles(graph: dict[str, dict[str, int]]) -> list[tuple[list[str], list[str]]]:
    """The strongly connected components of more than one module (Tarjan): (their modules, one cycle through them)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[tuple[list[str], list[str]]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                connect(w)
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
                found.append((sorted(component), cycle_through(graph, set(component))))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def cycle_through(graph: dict[str, dict[str, int]], component: set[str]) -> list[str]:
    """One cycle inside a strongly connected component, from its first module back to it."""
    start = min(component)
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if w in component and w not in previous and w != start:
                    previous[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError("a strongly connected component always holds a cycle")


def problems(package: Package) -> list[str]:
    out = list(package.nested)
    for members, cycle in cycles(package.imports):
        steps = [
            f"{display(package, a)} (line {package.imports[a][b]})" for a, b in zip(cycle, cycle[1:], strict=False)
        ]
        names = ", ".join(display(package, m) for m in members)
        out.append(
            f"{package.root}: {len(members)} modules import each other ({names}); "
            f"one cycle: {' -> '.join(steps)} -> {display(package, cycle[-1])}"
        )
    return out


def main(argv: list[str]) -> int:
    roots = [Path(a).resolve() for a in argv] or list(DEFAULT_PACKAGES)
    found: list[str] = []
    modules = deferred = 0
    for root in roots:
        if not (root / "__init__.py").is_file():
            print(f"check_imports: {root} is not a package (no __init__.py)", file=sys.stderr)
            return 2
        package = scan(root)
        modules += len(package.files)
        deferred += len(package.deferred)
        found += problems(package)
    for line in found:
        print(line)
    if found:
        return 1
    print(
        f"check_imports: {modules} modules in {len(roots)} packages: no import cycle, "
        f"no import inside a function but {deferred} marked deferred with a reason"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
