"""What neural fields need in Blender's own Python, and installing it.

Neural fields need torch (TORCH, the version the `gravlensx_neural` module
is built against) and the `gravlensx_neural` module (bundled in the
extension zip when the build was given its wheel). `missing()` says what is
not there, for the panel and the render message; `InstallWork` pip-installs
torch into the folder where Blender installs the extensions' wheels, on a
worker thread (jobs.TraceJob), reporting pip's progress and, on failure,
pip's last words."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from importlib import metadata

import bpy

TORCH = "2.13.0"
TORCH_REQUIREMENT = f"torch=={TORCH}"


def _installed_torch() -> str | None:
    """torch's version without importing it (importing loads libtorch)."""
    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return None


def missing() -> list[str]:
    """What neural fields lack in this Python: [] when they can run."""
    out = []
    version = _installed_torch()
    if version is None or importlib.util.find_spec("torch") is None:
        out.append(TORCH_REQUIREMENT)
    elif version.split("+")[0] != TORCH:
        out.append(f"{TORCH_REQUIREMENT} (found torch {version})")
    if importlib.util.find_spec("gravlensx_neural") is None:
        out.append("gravlensx_neural (an extension zip built with --neural-wheel)")
    return out


def missing_message() -> str | None:
    """One line for the panel and errors, or None when nothing is missing."""
    lack = missing()
    if not lack:
        return None
    fix = " (Preferences ▸ Add-ons ▸ GravLensX ▸ Install torch)" if any(m.startswith("torch") for m in lack) else ""
    return "neural fields need " + ", ".join(lack) + " in Blender's Python" + fix


def target_dir() -> str:
    """Where Blender installs the extensions' wheels (on sys.path in Blender)."""
    python = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return bpy.utils.user_resource("EXTENSIONS", path=os.path.join(".local", "lib", python, "site-packages"))


def pip_command(target: str, index_url: str = "") -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--target",
        target,
        "--upgrade",
        "--no-input",
        "--disable-pip-version-check",
        "--progress-bar",
        "off",
        "--retries",
        "1",
        "--timeout",
        "30",
    ]
    if index_url:
        cmd += ["--index-url", index_url]
    return [*cmd, TORCH_REQUIREMENT]


# pip's progress, as the lines it prints: (prefix, fraction done once seen).
PHASES = (
    ("Looking in indexes", 0.02),
    ("Collecting", 0.05),
    ("Downloading", 0.1),
    ("Installing collected", 0.8),
    ("Successfully installed", 1.0),
)


class InstallError(RuntimeError):
    """pip failed: the message ends with what pip said last."""


class InstallWork:
    """pip-install torch (any thread: touches no bpy data once built)."""

    def __init__(self, index_url: str = "", target: str | None = None):
        self.target = target or target_dir()
        self.command = pip_command(self.target, index_url)

    def compute(self, progress=None) -> str:
        os.makedirs(self.target, exist_ok=True)
        proc = subprocess.Popen(self.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert proc.stdout is not None
        done, last = 0.0, list[str]()
        for line in proc.stdout:
            line = line.strip()
            if not line:
                continue
            last = (last + [line])[-4:]
            for prefix, fraction in PHASES:
                if line.startswith(prefix):
                    done = max(done, fraction)
            if progress is not None and progress({"phase": line[:80], "fraction": done}) is False:
                proc.terminate()
                proc.wait()
                raise InstallError(f"installing {TORCH_REQUIREMENT} cancelled")
        code = proc.wait()
        if code != 0:
            said = next((s for s in reversed(last) if "ERROR" in s), last[-1] if last else "no output")
            raise InstallError(f"installing {TORCH_REQUIREMENT} failed (pip exit {code}): {said}")
        importlib.invalidate_caches()
        if self.target not in sys.path:
            sys.path.append(self.target)
        return f"{TORCH_REQUIREMENT} installed in {self.target}"
