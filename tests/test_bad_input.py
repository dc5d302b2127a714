"""Bad input raises gravlensx.SceneError (a ValueError) naming the offending
field in ``.field``; nothing crashes."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import gravlensx

BASE: dict[str, Any] = {
    "black_holes": [
        {"position": [-10, 0, 0], "mass": 1.0, "spin": [0, 0, 0.5], "capture_radius": 1.6, "disk": {"outer_radius": 5}},
        {"position": [10, 0, 0], "mass": 0.5},
    ],
    "sky": {"radius": 100},
    "camera": {"position": [0, 40, 2], "look_at": [0, 0, 0], "vfov_deg": 50, "width": 8, "height": 6},
}


def mutate(path: str, value):
    scene = copy.deepcopy(BASE)
    node: Any = scene
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    last = keys[-1]
    if value is DELETE:
        del node[last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return scene


DELETE = object()

CASES = [
    ("black_holes.0.mass", -1.0, "black_holes[0].mass", "positive"),
    ("black_holes.0.mass", 0.0, "black_holes[0].mass", "positive"),
    ("black_holes.1.spin", [0, 0, 0.6], "black_holes[1].spin", "exceeds the mass"),
    ("black_holes.0.mass", math.nan, "black_holes[0].mass", "finite"),
    ("black_holes.0.position", [0, math.inf, 0], "black_holes[0].position", "finite"),
    ("sky.radius", math.nan, "sky.radius", "finite"),
    ("camera.vfov_deg", math.nan, "camera.vfov_deg", "finite"),
    ("black_holes.1.position", [-9.0, 0, 0], "black_holes[1].position", "overlaps black_holes[0]"),
    ("camera.position", [-10, 1, 0], "camera.position", "capture sphere"),
    ("camera.position", [10.5, 0, 0], "camera.position", "inside the horizon of black_holes[1]"),
    ("camera.position", [0, 150, 0], "camera.position", "outside the sky"),
    ("camera.width", 0, "camera.width", "between 1 and"),
    ("camera.height", 10**9, "camera.height", "between 1 and"),
    ("camera.vfov_deg", 180, "camera.vfov_deg", "between 0 and 179"),
    ("camera.look_at", [0, 40, 2], "camera.look_at", "coincides"),
    ("camera.up", [0, -20, -1], "camera.up", "parallel"),
    ("camera.type", "fisheye", "camera.type", "pinhole"),
    ("black_holes.0.disk.outer_radius", 1.0, "black_holes[0].disk.outer_radius", "inner radius"),
    ("black_holes.0.disk.texture", "/nonexistent/disk.png", "black_holes[0].disk.texture", "cannot open"),
    ("sky.texture", "/nonexistent/sky.exr", "sky.texture", "cannot open"),
    ("black_holes.0.capture_radius", -2, "black_holes[0].capture_radius", "≥ 0"),
    ("sky.radius", 1e20, "sky.radius", "largest supported magnitude"),
    ("sky.radius", 11.0, "sky.radius", "does not enclose"),
    ("black_holes.0.mass", "heavy", "black_holes[0].mass", "number"),
    ("black_holes.0.massive", 3, "black_holes[0]", "unknown field"),
    ("black_holes.0.position", [1, 2], "black_holes[0].position", ""),
    ("black_holes.1.mass", DELETE, "black_holes[1]", "mass"),
]


@pytest.mark.parametrize("path,value,field,words", CASES, ids=[c[2] + ":" + c[3] for c in CASES])
def test_bad_scene_values_name_the_field(path, value, field, words):
    scene = mutate(path, value)
    with pytest.raises(ValueError) as info:
        gravlensx.render(scene, passes=["status"])
    msg = str(info.value)
    assert field in msg, msg
    assert words in msg, msg


# (mutation, value, the exact .field): the core's InputError reaches Python as SceneError.
FIELDS = [
    ("black_holes.0.mass", -1.0, "black_holes[0].mass"),
    ("black_holes.1.spin", [0, 0, 0.6], "black_holes[1].spin"),
    ("sky.radius", math.nan, "sky.radius"),
    ("camera.width", 0, "camera.width"),
    ("camera.up", [0, -20, -1], "camera.up"),
    ("black_holes.0.disk.outer_radius", 1.0, "black_holes[0].disk.outer_radius"),
    ("sky.texture", "/nonexistent/sky.exr", "sky.texture"),
    ("black_holes.0.massive", 3, "black_holes[0].massive"),
]


@pytest.mark.parametrize("path,value,field", FIELDS, ids=[c[2] for c in FIELDS])
def test_scene_errors_carry_the_field(path, value, field):
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.render(mutate(path, value), passes=["status"])
    e = info.value
    assert isinstance(e, ValueError)
    assert e.field == field
    assert e.message and field not in e.message
    assert str(e) == f"{field}: {e.message}"


def test_scene_errors_from_settings_arrays_and_python_carry_the_field():
    cases = [
        (lambda: gravlensx.render(BASE, method="leapfrog"), "method"),
        (lambda: gravlensx.render(BASE, tolerance=0.0), "tolerance"),
        (lambda: gravlensx.render(BASE, passes=["beauty"]), "passes"),
        (lambda: gravlensx.render(BASE, samples=0), "samples"),
        (lambda: gravlensx.trace_rays(BASE, [[0, 40, 0]], [[0, 0, 0]]), "directions[0]"),
        (lambda: gravlensx.trace_rays(BASE, np.zeros((3, 2)), np.ones((3, 3))), "origins"),
        (lambda: gravlensx.sample_rays(BASE, [[0, 40, 0]], [[0, -1, 0]], [1.0, 0.5]), "taus[1]"),
        (lambda: gravlensx.kerr_radii(1.0, 2.0), "a"),
        (lambda: gravlensx.render({"black_holes": []}), "camera"),
        (lambda: gravlensx.render("/nonexistent/scene.json"), "scene"),
        (lambda: gravlensx.render(BASE, trust={"critical_band": 0.1}), "trust"),
        (lambda: gravlensx.save_image("x.png", np.zeros((2, 2, 2))), "image"),
    ]
    for call, field in cases:
        with pytest.raises(gravlensx.SceneError) as info:
            call()
        assert info.value.field == field, (field, str(info.value))


def test_scene_error_pickles_with_its_field():
    import pickle

    e = pickle.loads(pickle.dumps(gravlensx.SceneError("camera.width", "must be between 1 and 16384 pixels, got 0")))
    assert (e.field, e.message, str(e)) == (
        "camera.width",
        "must be between 1 and 16384 pixels, got 0",
        "camera.width: must be between 1 and 16384 pixels, got 0",
    )


def test_the_good_base_scene_renders():
    out = gravlensx.render(BASE)
    assert out["combined"].shape == (6, 8, 4)


def test_unreadable_texture_file(tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png at all")
    scene = mutate("sky.texture", str(bad))
    with pytest.raises(ValueError, match=r"sky\.texture: cannot decode"):
        gravlensx.render(scene)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"method": "leapfrog"}, "method"),
        ({"tolerance": 0.0}, "tolerance"),
        ({"tolerance": math.nan}, "tolerance"),
        ({"step": -0.1}, "step"),
        ({"max_steps": 0}, "max_steps"),
        ({"passes": ["beauty"]}, "passes"),
        ({"samples": 0}, "samples"),
    ],
)
def test_bad_settings_name_the_argument(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        gravlensx.render(BASE, **kwargs)


def test_bad_ray_arrays():
    with pytest.raises(ValueError, match=r"origins: must have shape"):
        gravlensx.trace_rays(BASE, np.zeros((3, 2)), np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"directions\[1\]: must be finite"):
        gravlensx.trace_rays(BASE, np.zeros((2, 3)) + [0, 40, 0], [[0, -1, 0], [np.nan, 0, 0]])
    with pytest.raises(ValueError, match=r"directions\[0\]: must be non-zero"):
        gravlensx.trace_rays(BASE, [[0, 40, 0]], [[0, 0, 0]])
    with pytest.raises(ValueError, match=r"directions: 1 rows, but origins has 2"):
        gravlensx.trace_rays(BASE, [[0, 40, 0], [0, 41, 0]], [[0, -1, 0]])


def test_malformed_json_and_missing_file():
    with pytest.raises(ValueError):
        gravlensx.render('{"black_holes": [')
    with pytest.raises(ValueError, match="scene: cannot read"):
        gravlensx.render("/nonexistent/scene.json")
    with pytest.raises(ValueError, match="camera: the scene has no camera"):
        gravlensx.render({"black_holes": []})


def test_cli_reports_errors_without_a_traceback(tmp_path):
    scene = tmp_path / "bad.json"
    scene.write_text(
        '{"black_holes": [{"position": [0,0,0], "mass": -3}], '
        '"camera": {"position": [0,30,0], "width": 4, "height": 4}}'
    )
    run = subprocess.run(
        [sys.executable, "-m", "gravlensx", "render", str(scene), "-o", str(tmp_path / "x.png")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    assert "black_holes[0].mass: must be positive" in run.stderr
    assert "Traceback" not in run.stderr


def test_cli_renders_an_example(tmp_path):
    example = Path(__file__).resolve().parent.parent / "examples" / "two_black_holes.json"
    out = tmp_path / "two.png"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "gravlensx",
            "render",
            str(example),
            "-o",
            str(out),
            "--width",
            "64",
            "--height",
            "36",
            "-q",
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert out.stat().st_size > 1000
    assert "0 failed" in run.stdout
