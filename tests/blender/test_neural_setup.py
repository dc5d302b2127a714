"""Neural fields from the extension: the neural wheel bundled in the zip when
given, what is missing said up front, torch installed from the Preferences
(the failure path with a bogus index and a stand-in pip; torch itself is
never downloaded here)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import bpy
import pytest

ROOT = Path(__file__).resolve().parents[2]


def setup_module_of_addon():
    from bl_ext.user_default.gravlensx import neural_setup

    return neural_setup


def fake_wheel(path: Path) -> Path:
    """A minimal gravlensx_neural wheel (an importable stub package)."""
    dist = "gravlensx_neural-0.1.0.dist-info"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("gravlensx_neural/__init__.py", "STUB = True\n")
        z.writestr(f"{dist}/METADATA", "Metadata-Version: 2.1\nName: gravlensx-neural\nVersion: 0.1.0\n")
        z.writestr(
            f"{dist}/WHEEL", "Wheel-Version: 1.0\nRoot-Is-Purelib: false\nTag: cp311-abi3-manylinux_2_34_x86_64\n"
        )
        z.writestr(f"{dist}/RECORD", "")
    return path


def build_zip(tmp_path: Path, installed: Path, neural: Path | None) -> zipfile.ZipFile:
    with zipfile.ZipFile(installed) as z:
        name = next(n for n in z.namelist() if n.startswith("wheels/gravlensx-"))
        wheel = tmp_path / Path(name).name
        wheel.write_bytes(z.read(name))
    out = tmp_path / ("with" if neural else "without")
    cmd = [sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--wheel", str(wheel), "--out", str(out)]
    if neural is not None:
        cmd += ["--neural-wheel", str(neural)]
    run = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return zipfile.ZipFile(run.stdout.strip().splitlines()[-1])


def test_the_zip_bundles_the_neural_wheel_when_given_and_builds_without(installed, tmp_path):
    neural = fake_wheel(tmp_path / "gravlensx_neural-0.1.0-cp311-abi3-manylinux_2_34_x86_64.whl")
    with build_zip(tmp_path, installed, neural) as z:
        manifest = z.read("blender_manifest.toml").decode()
        assert f"./wheels/{neural.name}" in manifest and "./wheels/gravlensx-" in manifest
        assert f"wheels/{neural.name}" in z.namelist()
    # Installed, Blender puts the bundled module on its Python's path.
    bundled = next((tmp_path / "with").glob("*.zip"))
    script = (
        f"import bpy\nbpy.ops.extensions.package_install_files(filepath={str(bundled)!r}, "
        "repo='user_default', enable_on_install=True)\n"
        "import os, sys\n"
        "from bl_ext.user_default.gravlensx import neural_setup\n"
        "site = neural_setup.target_dir()\n"
        "assert os.path.isfile(os.path.join(site, 'gravlensx_neural', '__init__.py')), site\n"
        "assert os.path.realpath(site) in map(os.path.realpath, sys.path), sys.path\n"
        "print('MISSING', neural_setup.missing())\n"
    )
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "profile"))
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    missing = next(line for line in run.stdout.splitlines() if line.startswith("MISSING"))
    # torch is not bundled: missing exactly where this Python has none.
    has_torch = importlib.util.find_spec("torch") is not None
    assert "gravlensx_neural" not in missing and ("torch==2.13.0" in missing) != has_torch
    with build_zip(tmp_path, installed, None) as z:
        manifest = z.read("blender_manifest.toml").decode()
        assert "gravlensx_neural" not in manifest and "./wheels/gravlensx-" in manifest


def test_a_bad_neural_wheel_name_is_refused(installed, tmp_path):
    bad = fake_wheel(tmp_path / "torch-2.13.0-cp311-none-any.whl")
    with pytest.raises(subprocess.CalledProcessError) as e:
        build_zip(tmp_path, installed, bad)
    assert "gravlensx_neural-*.whl" in e.value.stderr


def test_what_is_missing_is_said_before_render_time(scene, monkeypatch):
    setup = setup_module_of_addon()
    # As in a Blender whose Python has no torch (this test's Python may have it).
    monkeypatch.setattr(setup, "_installed_torch", lambda: None)
    lack = setup.missing()
    assert any(m.startswith("torch==2.13.0") for m in lack)
    message = setup.missing_message()
    assert "torch==2.13.0" in message and "Install torch" in message
    from bl_ext.user_default.gravlensx import errors, plan

    scene.gravlensx.method = "NEURAL"
    bpy.ops.gravlensx.black_hole_add(location=(0, 0, 0))
    with pytest.raises(errors.SceneError) as e:
        plan.render_plan(scene)
    assert str(e.value) == f"method: {message}"


def test_installing_from_a_bogus_index_fails_with_pips_reason(scene, tmp_path):
    setup = setup_module_of_addon()
    work = setup.InstallWork(index_url=(tmp_path / "no-index").as_uri(), target=str(tmp_path / "site"))
    seen = []
    with pytest.raises(setup.InstallError) as e:
        work.compute(lambda status: seen.append(status) or True)
    text = str(e.value)
    assert text.startswith("installing torch==2.13.0 failed (pip exit") and "torch" in text.split(":", 1)[1], text
    assert not (tmp_path / "site" / "torch").exists()
    assert seen and all(0 <= s["fraction"] < 1 for s in seen)


def test_the_install_operator_reports_a_failure_in_the_preferences(scene, tmp_path):
    from bl_ext.user_default.gravlensx.state import SESSION

    # An operator that reports an error raises it in a script.
    with pytest.raises(RuntimeError, match="installing torch==2.13.0 failed"):
        bpy.ops.gravlensx.install_torch(index_url=(tmp_path / "no-index").as_uri())
    assert SESSION.install_message.startswith("ERROR: installing torch==2.13.0 failed"), SESSION.install_message


PIP_STANDIN = """
import sys, time
for line in ["Looking in indexes: https://example.invalid", "Collecting torch==2.13.0",
             "  Downloading torch-2.13.0-cp311-none-manylinux_2_28_x86_64.whl (800 MB)",
             "Installing collected packages: torch", "Successfully installed torch-2.13.0"]:
    print(line, flush=True)
    time.sleep(0.05)
"""


def test_install_progress_follows_pip_and_cancel_stops_it(scene, tmp_path, monkeypatch):
    setup = setup_module_of_addon()
    monkeypatch.setattr(setup, "pip_command", lambda target, url="": [sys.executable, "-c", PIP_STANDIN])
    work = setup.InstallWork(target=str(tmp_path / "site"))
    seen = []
    message = work.compute(lambda status: seen.append(status["fraction"]) or True)
    assert message == f"torch==2.13.0 installed in {tmp_path / 'site'}"
    assert seen == sorted(seen) and seen[0] < 0.1 and seen[-1] == 1.0
    with pytest.raises(setup.InstallError, match="cancelled"):
        setup.InstallWork(target=str(tmp_path / "site")).compute(lambda status: False)


def test_the_preferences_draw_with_the_install_button(scene):
    from bl_ext.user_default.gravlensx import ui

    prefs = ui.preferences(bpy.context)
    assert prefs.torch_index_url == ""
    assert hasattr(bpy.ops.gravlensx, "install_torch")
