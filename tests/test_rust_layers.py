"""scripts/check_rust_layers.py: the core keeps to its layers, and the check catches what it names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "check_rust_layers.py"

LAYERS = """# Architecture

```layers
# module  place   owns
top       beside  what everyone uses
middle    stack   the middle
bottom    stack   uses both
```
"""


def run(root: Path | None = None) -> subprocess.CompletedProcess[str]:
    args = [] if root is None else ["--root", str(root)]
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)


def tree(root: Path, files: dict[str, str], layers: str = LAYERS) -> Path:
    """A repository with `layers` as docs/architecture.md and `files` under rust/core/src."""
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "architecture.md").write_text(layers)
    for name, text in {"lib.rs": "pub mod top;\npub mod middle;\npub mod bottom;\n", **files}.items():
        path = root / "rust" / "core" / "src" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_core_keeps_to_the_layers_of_the_architecture_doc():
    result = run()
    assert result.returncode == 0, result.stdout + result.stderr
    assert "none upward" in result.stdout
    assert len(result.stdout.strip().splitlines()) == 1


def test_downward_uses_pass(tmp_path):
    root = tree(
        tmp_path,
        {
            "top.rs": "pub struct T;\n",
            "middle.rs": "use crate::top::T;\n",
            "bottom.rs": "use crate::{middle, top::T};\nfn f() { let _ = crate::middle::g; }\n",
        },
    )
    result = run(root)
    assert result.returncode == 0, result.stdout
    assert "4 uses of other modules" in result.stdout


def test_an_upward_use_is_named_with_file_line_and_both_modules(tmp_path):
    root = tree(
        tmp_path,
        {
            "top.rs": "pub struct T;\n\nuse crate::bottom::B;\n",
            "middle.rs": "",
            "bottom.rs": "use crate::top::T;\npub struct B;\n",
        },
    )
    result = run(root)
    assert result.returncode == 1
    assert "rust/core/src/top.rs:3: module 'top' uses 'bottom'" in result.stdout
    assert len(result.stdout.strip().splitlines()) == 1


def test_groups_paths_and_super_escapes_are_uses_and_comments_are_not(tmp_path):
    root = tree(
        tmp_path,
        {
            "top/mod.rs": "pub mod inner;\n",
            "top/inner.rs": (
                "// crate::bottom is not used here\n"
                'const S: &str = "crate::bottom::B";\n'
                "use super::super::middle::M;\n"
                "mod tests {\n"
                "    use super::*;\n"
                "    fn f() -> crate::bottom::B { todo!() }\n"
                "}\n"
            ),
            "middle.rs": "use crate::{top, bottom::B};\npub struct M;\n",
            "bottom.rs": "pub struct B;\n",
        },
    )
    result = run(root)
    assert result.returncode == 1
    lines = result.stdout.strip().splitlines()
    assert any("rust/core/src/top/inner.rs:3: module 'top' uses 'middle'" in line for line in lines)
    assert any("top/inner.rs:6: module 'top' uses 'bottom'" in line for line in lines)
    assert any("middle.rs:1: module 'middle' uses 'bottom'" in line for line in lines)
    assert len(lines) == 3, result.stdout


def test_a_module_missing_from_the_layers_is_a_problem(tmp_path):
    root = tree(tmp_path, {"top.rs": "", "middle.rs": "", "bottom.rs": "", "stray.rs": "use crate::top::T;\n"})
    result = run(root)
    assert result.returncode == 1
    assert "module 'stray' is not in the layers" in result.stdout
