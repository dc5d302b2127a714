"""scripts/check_imports.py: the real packages pass, and it catches what it names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "check_imports.py"


def run(*packages: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, packages)], capture_output=True, text=True)


def package(root: Path, files: dict[str, str]) -> Path:
    for name, text in {"__init__.py": "", **files}.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_add_on_and_the_python_package_have_no_cycle_and_no_nested_import():
    result = run()
    assert result.returncode == 0, result.stdout + result.stderr
    assert "no import cycle" in result.stdout


def test_a_cycle_through_a_third_module_is_found_and_named(tmp_path):
    pkg = package(
        tmp_path / "pkg",
        {"a.py": "from . import b\n", "b.py": "from .c import thing\n", "c.py": "import os\n\nfrom . import a\n"},
    )
    result = run(pkg)
    assert result.returncode == 1
    assert "3 modules import each other (pkg.a, pkg.b, pkg.c)" in result.stdout
    assert "pkg.a (line 1) -> pkg.b (line 1) -> pkg.c (line 3) -> pkg.a" in result.stdout


def test_importing_a_name_from_the_package_counts_as_importing_its_init(tmp_path):
    # The package's __init__ imports `child`, and `child` takes a name from the package.
    pkg = package(tmp_path / "pkg", {"__init__.py": "from .child import run\n", "child.py": "from . import VALUE\n"})
    result = run(pkg)
    assert result.returncode == 1
    assert "2 modules import each other (pkg, pkg.child)" in result.stdout


def test_an_absolute_import_of_a_subpackage_module_is_an_edge(tmp_path):
    pkg = package(
        tmp_path / "pkg",
        {"tools/__init__.py": "", "tools/bench.py": "import pkg.core\n", "core.py": "from .tools import bench\n"},
    )
    result = run(pkg)
    assert result.returncode == 1
    assert "(pkg.core, pkg.tools.bench)" in result.stdout


def test_an_import_inside_a_function_is_refused(tmp_path):
    pkg = package(tmp_path / "pkg", {"a.py": "import os\n\n\ndef f():\n    import json\n    return json, os\n"})
    result = run(pkg)
    assert result.returncode == 1
    assert f"{pkg / 'a.py'}:5: import inside a function or class (no '# deferred: <reason>')" in result.stdout


def test_a_deferred_import_with_its_reason_is_counted_not_refused(tmp_path):
    pkg = package(tmp_path / "pkg", {"a.py": "def f():\n    import json  # deferred: slow to load\n    return json\n"})
    result = run(pkg)
    assert result.returncode == 0, result.stdout
    assert "but 1 marked deferred with a reason" in result.stdout
    (pkg / "a.py").write_text("def f():\n    import json  # deferred:\n    return json\n")  # no reason given
    assert run(pkg).returncode == 1


def test_layered_imports_pass(tmp_path):
    pkg = package(
        tmp_path / "pkg",
        {
            "__init__.py": "from . import top\n",
            "base.py": "import os\n",
            "middle.py": "from . import base\n",
            "top.py": "from . import base, middle\nfrom .middle import base as b\n",
        },
    )
    result = run(pkg)
    assert result.returncode == 0, result.stdout
    assert "4 modules in 1 packages" in result.stdout
