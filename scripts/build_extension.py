"""Build the Blender extension zip: dist/gravlensx-<version>-<platform>.zip.

Builds the gravlensx wheel (abi3, so one wheel serves Blender 4.2 to 5.x on
this platform), stages addon/ with the wheel and a manifest that names it,
and packs it with Blender's own extension builder (bl_pkg/cli/blender_ext.py,
shipped in the bpy package; it runs on plain Python).

    python scripts/build_extension.py [--wheel path/to/gravlensx-*.whl]
                                      [--neural-wheel path/to/gravlensx_neural-*.whl]

With --neural-wheel the zip also bundles the neural-fields module (built by
scripts/build_neural.sh); torch itself is not bundled (GBs): the extension's
Preferences install it into Blender's Python.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def blender_platform() -> str:
    machine = platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64", "arm64": "arm64"}.get(machine, machine)
    system = {"linux": "linux", "darwin": "macos", "windows": "windows"}[platform.system().lower()]
    return f"{system}-{arch}"


def blender_ext_script() -> Path:
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("error: the bpy package is needed for Blender's extension builder (pip install bpy==5.0.1)")
    base = Path(list(spec.submodule_search_locations)[0])
    found = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        sys.exit(f"error: blender_ext.py not found under {base}")
    return found[-1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", help="use this gravlensx wheel instead of building one")
    parser.add_argument("--neural-wheel", help="also bundle this gravlensx_neural wheel (neural fields)")
    parser.add_argument("--out", default=str(ROOT / "dist"))
    args = parser.parse_args()

    build = ROOT / "build" / "extension"
    shutil.rmtree(build, ignore_errors=True)
    (build / "wheels").mkdir(parents=True)
    if args.wheel:
        wheel = Path(args.wheel)
    else:
        subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-w", str(build / "built")], check=True)
        wheel = next((build / "built").glob("gravlensx-*.whl"))
    shutil.copy(wheel, build / "wheels" / wheel.name)
    wheels = [wheel.name]
    if args.neural_wheel:
        neural = Path(args.neural_wheel)
        if not neural.name.startswith("gravlensx_neural-") or neural.suffix != ".whl":
            sys.exit(f"error: --neural-wheel must be a gravlensx_neural-*.whl, got {neural}")
        shutil.copy(neural, build / "wheels" / neural.name)
        wheels.append(neural.name)
    stage = build / "gravlensx"
    shutil.copytree(ROOT / "addon", stage, ignore=shutil.ignore_patterns("__pycache__", "wheels"))
    shutil.move(str(build / "wheels"), stage / "wheels")
    manifest = (stage / "blender_manifest.toml").read_text()
    plat = blender_platform()
    listed = ", ".join(f'"./wheels/{name}"' for name in wheels)
    manifest = re.sub(r"(?m)^wheels = \[\]$", f"wheels = [{listed}]\nplatforms = [\"{plat}\"]", manifest)
    (stage / "blender_manifest.toml").write_text(manifest)
    version = re.search(r'(?m)^version = "([^"]+)"', manifest).group(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"gravlensx-{version}-{plat}.zip"
    subprocess.run([sys.executable, str(blender_ext_script()), "build", "--source-dir", str(stage),
                    "--output-filepath", str(target)], check=True)
    print(target.resolve())
    return 0


if __name__ == "__main__":
    sys.exit(main())
