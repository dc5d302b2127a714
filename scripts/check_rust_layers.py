"""Check that the Rust core's modules keep to their layers (run by scripts/lint.sh).

docs/architecture.md lists the core's modules in a fenced ``layers`` block,
top to bottom, one a line (``name  stack|beside  what it owns``): a module
may use only the modules listed above it. This script reads that list and
every ``rust/core/src/**/*.rs`` file, finds each reference to another
module of the crate (``use crate::x``, a ``crate::x::`` path, a ``use
crate::{x, y}`` group, and ``super::`` paths that climb out of the file's
own module to the crate root), and names every one that reaches a module
listed below the one that makes it. ``lib.rs``, the crate root, declares and
re-exports the modules and may use all of them. Comments and string
literals are skipped.

    python scripts/check_rust_layers.py [--root REPO]

Prints one line per problem (file, line, both modules) and exits 1, or a
one-line summary and exits 0. A module of ``src/`` missing from the list, or
a listed one that does not exist, is a problem too, so the list stays whole.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PLACES = ("stack", "beside")

_BLOCK = re.compile(r"^```layers[ \t]*\n(.*?)^```", re.MULTILINE | re.DOTALL)
# Comments, then string and char literals: blanked out, newlines kept.
_SKIP = re.compile(
    r"//[^\n]*"
    r"|/\*.*?\*/"
    r'|b?r(?P<hashes>#*)".*?"(?P=hashes)'
    r'|b?"(?:\\.|[^"\\])*"'
    r"|b?'(?:\\.|[^'\\\n])'",
    re.DOTALL,
)
_MOD = re.compile(r"\bmod\s+(\w+)\s*\{")
_PATH = re.compile(r"(?<![\w$])(crate\s*::|(?:super\s*::\s*)+)\s*")
_IDENT = re.compile(r"\s*(\w+)")


@dataclass(frozen=True)
class Use:
    """One reference from `module` (in `path`, at `line`) to the crate's top-level module `target`."""

    path: Path
    line: int
    module: str
    target: str


def read_layers(doc: Path) -> list[tuple[str, str]]:
    """The (module, place) pairs of the doc's ``layers`` block, top to bottom."""
    match = _BLOCK.search(doc.read_text(encoding="utf-8"))
    if match is None:
        raise SystemExit(f"{doc}: no ```layers block")
    layers: list[tuple[str, str]] = []
    for number, raw in enumerate(match.group(1).splitlines(), 1):
        text = raw.split("#", 1)[0].split()
        if not text:
            continue
        if len(text) < 2 or text[1] not in PLACES:
            raise SystemExit(f"{doc}: layers line {number}: expected 'module stack|beside ...', got {raw.strip()!r}")
        layers.append((text[0], text[1]))
    return layers


def blank(source: str) -> str:
    """The source with comments and literals replaced by spaces (newlines kept, so offsets and lines hold)."""
    return _SKIP.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), source)


def file_module(src: Path, path: Path) -> list[str]:
    """The module path of a file: ``trace.rs`` → [trace], ``integrator/mod.rs`` → [integrator]; lib.rs → []."""
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("mod", "lib"):
        parts.pop()
    return parts


def group_names(code: str, start: int) -> list[str]:
    """The first names of the items of a ``{...}`` use group opening at `start`."""
    depth, item, names = 0, "", []
    for ch in code[start:]:
        if ch == "{":
            depth += 1
            if depth == 1:
                continue
        elif ch == "}":
            depth -= 1
            if depth == 0:
                names.append(item)
                break
        if depth == 1 and ch == ",":
            names.append(item)
            item = ""
        elif depth >= 1:
            item += ch
    firsts = [re.match(r"\s*(\w+)", n) for n in names]
    return [m.group(1) for m in firsts if m is not None and m.group(1) != "self"]


def uses_in(src: Path, path: Path, modules: set[str]) -> list[Use]:
    """Every reference of the file to another top-level module of the crate."""
    code = blank(path.read_text(encoding="utf-8"))
    own = file_module(src, path)
    # Inline modules (`mod tests { ... }`) by the brace depth they open at.
    opens = {m.end() - 1: m.group(1) for m in _MOD.finditer(code)}
    found: list[Use] = []
    stack: list[tuple[int, str]] = []
    depth = 0
    refs = {m.start(): m for m in _PATH.finditer(code)}
    for i, ch in enumerate(code):
        if i in refs:
            found.extend(resolve(refs[i], code, own + [name for _, name in stack], path, modules))
        if ch == "{":
            depth += 1
            if i in opens:
                stack.append((depth, opens[i]))
        elif ch == "}":
            if stack and stack[-1][0] == depth:
                stack.pop()
            depth -= 1
    return [u for u in found if own and u.target != own[0]]


def resolve(match: re.Match[str], code: str, here: list[str], path: Path, modules: set[str]) -> list[Use]:
    """The top-level modules a ``crate::`` or ``super::`` path at `match` reaches."""
    head = match.group(1)
    if head.startswith("crate"):
        base: list[str] = []
    else:
        climbs = head.count("super")
        if climbs > len(here):
            return []
        base = here[: len(here) - climbs]
    if base:
        return []  # still inside a top-level module: its own business
    line = code.count("\n", 0, match.start()) + 1
    rest = match.end()
    if code.startswith("{", rest):
        names = group_names(code, rest)
    else:
        ident = _IDENT.match(code, rest)
        names = [ident.group(1)] if ident else []
    own = here[0] if here else ""
    return [Use(path, line, own, n) for n in names if n in modules]


def check(root: Path) -> tuple[list[str], str]:
    """The problems found under `root` and a summary line."""
    doc = root / "docs" / "architecture.md"
    src = root / "rust" / "core" / "src"
    layers = read_layers(doc)
    order = {name: k for k, (name, _) in enumerate(layers)}
    files = sorted(src.rglob("*.rs"))
    present = {file_module(src, f)[0] for f in files if file_module(src, f)}
    problems: list[str] = []
    for name in sorted(present - order.keys()):
        problems.append(f"{src / name}: module '{name}' is not in the layers of {doc}")
    for name in sorted(order.keys() - present):
        problems.append(f"{doc}: layer '{name}' is no module of {src}")
    seen = 0
    for f in files:
        for use in uses_in(src, f, present):
            seen += 1
            if use.module in order and use.target in order and order[use.target] > order[use.module]:
                problems.append(
                    f"{use.path.relative_to(root)}:{use.line}: module '{use.module}' uses '{use.target}', "
                    f"which lies below it in {doc.relative_to(root)}"
                )
    stack = sum(place == "stack" for _, place in layers)
    summary = (
        f"rust layers: {len(files)} files of {len(present)} modules ({stack} in the stack, "
        f"{len(layers) - stack} beside it), {seen} uses of other modules, none upward"
    )
    return problems, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Check that the Rust core's modules keep to their layers.")
    parser.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this script's)")
    args = parser.parse_args(argv)
    problems, summary = check(args.root.resolve())
    for p in problems:
        print(p)
    if problems:
        return 1
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
