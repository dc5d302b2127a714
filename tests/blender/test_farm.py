"""Render farms: workers that render disjoint frames of one saved .blend at
the same time, sharing its folder (its lensing maps, its fields), each with
a fresh Blender profile, as `blender -b shot.blend -s 1 -e 4 -j 2 -a` beside
`-s 2 -e 4 -j 2`; and workers killed with SIGKILL in the middle of writing.
Every frame must equal the same frame of a serial render."""

from __future__ import annotations

import importlib.util
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import bpy
import numpy as np
import pytest
from blender_helpers import add_hole, load_pixels, uv_world

HAS_CUSTOM_CAMERA = "CUSTOM" in bpy.types.Camera.bl_rna.properties["type"].enum_items.keys()
HAS_TORCH = importlib.util.find_spec("torch") is not None
FRAMES = (1, 2, 3, 4)

# A worker: install the extension into its own profile, open the shared
# .blend, render the frames first:last:step into `out`; `kill_at` > 0 makes
# the n-th image file the extension writes die half-written (SIGKILL).
WORKER = textwrap.dedent("""
    import os, signal, sys
    import bpy
    zip_path, blend, frames, out, kill_at = sys.argv[1:6]
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    import gravlensx
    if int(kill_at):
        real, written = gravlensx.save_image, []
        def dying(path, pixels):
            written.append(path)
            if len(written) == int(kill_at):
                with open(path, "wb") as f:
                    f.write(b"half an image")
                os.kill(os.getpid(), signal.SIGKILL)
            real(path, pixels)
        gravlensx.save_image = dying
    bpy.ops.wm.open_mainfile(filepath=blend)
    scene = bpy.context.scene
    scene.render.filepath = out
    scene.frame_start, scene.frame_end, scene.frame_step = map(int, frames.split(":"))
    bpy.ops.render.render(animation=True)
    from bl_ext.user_default.gravlensx.errors import last_error
    assert last_error() is None, last_error()
    print("WORKER OK")
""")


def start(installed: Path, blend: Path, frames: str, out: Path, profile: Path, kill_at: int = 0) -> subprocess.Popen:
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(profile))
    args = [sys.executable, "-c", WORKER, str(installed), str(blend), frames, str(out) + "/frame_", str(kill_at)]
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(worker: subprocess.Popen) -> tuple[int, str, str]:
    out, err = worker.communicate(timeout=600)
    return worker.returncode, out, err


def ok(worker: subprocess.Popen) -> str:
    code, out, err = finish(worker)
    assert code == 0 and "WORKER OK" in out, (code, out[-2000:], err[-2000:])
    return out


def frames_in(folder: Path) -> dict[int, np.ndarray]:
    return {n: load_pixels(folder / f"frame_{n:04d}.exr") for n in FRAMES}


def shot(scene, tmp_path: Path, output: str, method: str) -> Path:
    """A saved .blend: a camera panning past two holes over four frames,
    before a sky whose colour names its direction; returns its path."""
    scene.render.resolution_x, scene.render.resolution_y = 48, 32
    scene.cycles.samples = 2
    scene.cycles.seed = 7
    scene.cycles.use_denoising = False
    scene.render.image_settings.file_format = "OPEN_EXR"
    uv_world(scene, tmp_path)
    add_hole((-8.0, 0, 0))
    add_hole((8.0, 0, 1), mass=0.6, spin=0.5)
    cam = scene.camera
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)
    for frame, x in zip(FRAMES, (-3.0, -1.0, 1.0, 3.0), strict=True):
        cam.location = (x, -50.0, 0.0)
        cam.keyframe_insert("location", frame=frame)
    s = scene.gravlensx
    s.output, s.method, s.sky_radius = output, method, 80.0
    s.map_dir, s.fields_dir = "//gravlensx_map", "//gravlensx_fields"
    s.neural_preset = "TEST"
    s.enabled = True
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    scene.frame_set(1)
    farm = tmp_path / "farm"
    farm.mkdir()
    blend = farm / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    if method == "NEURAL":
        assert bpy.ops.gravlensx.train_fields() == {"FINISHED"}  # saved beside the .blend, shared by the workers
    return blend


def serial(installed: Path, blend: Path, tmp_path: Path) -> dict[int, np.ndarray]:
    """The frames of one worker rendering them all, from a copy of the shot
    in its own folder (its own maps; the same fields)."""
    alone = tmp_path / "alone"
    shutil.copytree(blend.parent, alone, ignore=shutil.ignore_patterns("gravlensx_map", "out*"))
    ok(start(installed, alone / blend.name, "1:4:1", tmp_path / "serial", tmp_path / "profile-serial"))
    return frames_in(tmp_path / "serial")


CASES = [
    pytest.param(
        "SCENE",
        "ADAPTIVE",
        marks=pytest.mark.skipif(not HAS_CUSTOM_CAMERA, reason="Lensed Scene needs Blender 4.5 or later"),
        id="lensed-scene-classical",
    ),
    pytest.param(
        "IMAGE",
        "NEURAL",
        marks=pytest.mark.skipif(not HAS_TORCH, reason=f"no torch in this Blender's Python ({sys.executable})"),
        id="image-neural",
    ),
    pytest.param("IMAGE", "ADAPTIVE", id="image-classical"),
]


@pytest.mark.parametrize(("output", "method"), CASES)
def test_two_workers_rendering_alternate_frames_at_once_equal_a_serial_render(
    scene, tmp_path, installed, output, method
):
    blend = shot(scene, tmp_path, output, method)
    reference = serial(installed, blend, tmp_path)
    workers = [
        start(installed, blend, "1:4:2", tmp_path / "out", tmp_path / "profile-a"),
        start(installed, blend, "2:4:2", tmp_path / "out", tmp_path / "profile-b"),
    ]
    logs = [ok(w) for w in workers]
    farm = frames_in(tmp_path / "out")
    for n in FRAMES:
        assert np.array_equal(farm[n], reference[n]), (n, np.abs(farm[n] - reference[n]).max())
    assert np.abs(farm[1] - farm[4]).mean() > 0.01  # the frames differ: the camera pans
    if method == "NEURAL":  # both workers rendered with the one fields file (the summary line says so)
        assert all("traced rays classical" in log for log in logs), logs
    if output == "SCENE":
        maps = blend.parent / "gravlensx_map"
        assert len(list(maps.glob("*.json"))) == len(FRAMES)  # one manifest a frame, none torn
        assert not list(maps.glob(".*part*"))  # no temporary file left


@pytest.mark.skipif(not HAS_CUSTOM_CAMERA, reason="Lensed Scene needs Blender 4.5 or later")
def test_a_worker_killed_while_writing_a_map_leaves_the_next_render_correct(scene, tmp_path, installed):
    blend = shot(scene, tmp_path, "SCENE", "ADAPTIVE")
    reference = serial(installed, blend, tmp_path)
    # Killed half-way through the second file of frame 1's map (the first is whole).
    code, out, err = finish(start(installed, blend, "1:4:1", tmp_path / "dead", tmp_path / "profile-dead", kill_at=2))
    assert code == -9, (code, out[-2000:], err[-2000:])
    maps = blend.parent / "gravlensx_map"
    assert not list(maps.glob("*.json"))  # no manifest: the map is not taken as traced
    ok(start(installed, blend, "1:4:1", tmp_path / "out", tmp_path / "profile-next"))
    farm = frames_in(tmp_path / "out")
    for n in FRAMES:
        assert np.array_equal(farm[n], reference[n]), n
    # A map damaged after it was written is traced again, with a warning.
    damaged = sorted(maps.glob("*_position.exr"))[0]
    damaged.write_bytes(damaged.read_bytes()[:-64] + bytes(64))
    log = ok(start(installed, blend, "1:4:1", tmp_path / "again", tmp_path / "profile-again"))
    assert "does not match its files; tracing it again" in log
    again = frames_in(tmp_path / "again")
    for n in FRAMES:
        assert np.array_equal(again[n], reference[n]), n


@pytest.mark.skipif(not HAS_TORCH, reason=f"no torch in this Blender's Python ({sys.executable})")
def test_damaged_fields_are_trained_again_with_a_warning(scene, tmp_path, installed):
    blend = shot(scene, tmp_path, "IMAGE", "NEURAL")
    reference = serial(installed, blend, tmp_path)
    (saved,) = (blend.parent / "gravlensx_fields").glob("*.glxfields")
    whole = saved.read_bytes()
    saved.write_bytes(whole[: len(whole) // 2])  # torn, as a copy cut short would leave it
    log = ok(start(installed, blend, "1:4:1", tmp_path / "out", tmp_path / "profile-next"))
    assert log.count("cannot be used") == 1 and "training them again" in log, log[-2000:]
    # Training is seeded: the fields trained again render what the first ones did.
    farm = frames_in(tmp_path / "out")
    for n in FRAMES:
        assert np.array_equal(farm[n], reference[n]), n
    assert not [p for p in saved.parent.iterdir() if p != saved]  # no temporary file left
