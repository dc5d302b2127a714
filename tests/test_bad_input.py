"""Bad input raises gravlensx.SceneError (a ValueError) naming the offending
field in ``.field``; nothing crashes."""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import gravlensx
from gravlensx import cli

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
    ("sky.stars", {"density": -1}, "sky.stars.density", "between 0 and"),
    ("sky.stars", {"slope": 9}, "sky.stars.slope", "between 0.2 and 5"),
    ("sky.stars", {"brightness": math.nan}, "sky.stars.brightness", "finite"),
    ("sky.stars", {"sparkle": 1}, "sky.stars", "unknown field"),
    ("camera.motion", {"type": "velocity", "velocity": [0, 1.5, 0]}, "camera.motion.velocity", "slower than light"),
    ("camera.motion", {"type": "orbit", "hole": 5}, "camera.motion.hole", "does not exist"),
    ("camera.motion", {"type": "spin"}, "camera.motion.type", "must be"),
    ("camera.motion", {"type": "orbit", "hole": 0, "speed": 2}, "camera.motion", "unknown field"),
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


def test_a_setting_the_method_ignores_is_refused_by_name():
    for kwargs, field in (
        ({"step": 0.1}, "step"),
        ({"method": "rk4", "tolerance": 1e-6}, "tolerance"),
        ({"method": "euler", "tolerance": 1e-6}, "tolerance"),
    ):
        with pytest.raises(gravlensx.SceneError, match="does nothing with method") as e:
            gravlensx.render(BASE, **kwargs)
        assert e.value.field == field
        with pytest.raises(gravlensx.SceneError, match="does nothing with method"):
            gravlensx.trace_rays(BASE, [[0, 0, 0]], [[1, 0, 0]], **kwargs)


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


# The command line: every bad input is `error: <field>: <message>` on stderr
# and exit status 2, from cli.main in this process, so an exception that
# escapes it (the traceback a user would see) fails the test.
ERROR_LINE = re.compile(r"^error: (?P<field>[^:\n]+): (?P<message>\S.*)$")


def cli_error(argv: list[str], capsys) -> tuple[str, str]:
    """Run the command line; (field, message) of the error it reports."""
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, (code, err)
    assert "Traceback" not in err, err
    match = ERROR_LINE.match(err.strip().splitlines()[-1])
    assert match, err
    return match["field"], match["message"]


def scene_file(tmp_path: Path, camera: Any, name: str = "scene.json") -> str:
    path = tmp_path / name
    path.write_text(json.dumps(dict(BASE, camera=camera)), encoding="utf-8")
    return str(path)


def render_argv(tmp_path: Path, scene: str, *flags: str) -> list[str]:
    return ["render", scene, "-o", str(tmp_path / "out.png"), *flags]


def test_cli_camera_without_width_names_the_camera(tmp_path, capsys):
    camera = {k: v for k, v in BASE["camera"].items() if k != "width"}
    field, message = cli_error(render_argv(tmp_path, scene_file(tmp_path, camera)), capsys)
    assert field == "camera" and "width" in message


def test_cli_camera_that_is_not_an_object(tmp_path, capsys):
    field, message = cli_error(render_argv(tmp_path, scene_file(tmp_path, [0, 40, 2])), capsys)
    assert (field, message) == ("camera", "must be an object, got list")


def test_cli_missing_fields_file(tmp_path, capsys):
    argv = render_argv(tmp_path, scene_file(tmp_path, BASE["camera"]), "--method", "neural")
    field, message = cli_error([*argv, "--fields", str(tmp_path / "missing.glxfields")], capsys)
    assert field == "fields" and "missing.glxfields" in message and "No such file" in message


def test_cli_without_torch_names_the_method(tmp_path, capsys, monkeypatch):
    def no_torch():
        raise ImportError("gravlensx.neural needs torch==2.13.0 ...: No module named 'torch'")

    monkeypatch.setattr(gravlensx._optional, "neural", no_torch)
    saved = tmp_path / "two.glxfields"
    saved.write_bytes(b"never read: torch is missing")
    argv = render_argv(tmp_path, scene_file(tmp_path, BASE["camera"]), "--method", "neural", "--fields", str(saved))
    field, message = cli_error(argv, capsys)
    assert field == "method" and "No module named 'torch'" in message


@pytest.mark.parametrize(
    "flags,field",
    [
        (["--width", "x"], "--width"),
        (["--method", "leapfrog"], "--method"),
        (["--width", "0"], "camera.width"),  # 0 is refused, not taken for "the camera's own"
        (["--samples", "100000000000000000000"], "samples"),
        (["--no-fallback"], "fallback"),  # only neural renders have a fallback to turn off
        (["--frobnicate"], "gravlensx"),
    ],
)
def test_cli_bad_flags_name_the_flag(tmp_path, capsys, flags, field):
    assert cli_error(render_argv(tmp_path, scene_file(tmp_path, BASE["camera"]), *flags), capsys)[0] == field


def test_cli_bad_output_names_the_output(tmp_path, capsys):
    (tmp_path / "file").write_text("a file, not a folder")
    scene = scene_file(tmp_path, BASE["camera"])
    for output in (tmp_path / "out.xyz", tmp_path / "file" / "out.png"):
        argv = ["render", scene, "-o", str(output), "-q"]
        assert cli_error(argv, capsys)[0] == "output"


# The Python API.


def test_a_path_inside_a_scene_is_taken_as_its_text(tmp_path):
    sky = tmp_path / "sky.png"
    gravlensx.save_image(sky, np.full((4, 8, 3), 0.5, dtype=np.float32))
    out = gravlensx.render(mutate("sky.texture", sky), passes=["combined"])  # a Path, not a str
    assert out["combined"].shape == (6, 8, 4)
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.render(mutate("sky.texture", tmp_path / "missing.png"))
    assert info.value.field == "sky.texture"
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.render(mutate("black_holes.0.disk", {"outer_radius": {5}}))  # a set: not JSON
    assert info.value.field == "black_holes[0].disk.outer_radius" and isinstance(info.value, TypeError)


def test_a_single_pass_name_is_one_pass():
    assert list(gravlensx.render(BASE, passes="combined")) == ["combined"]
    with pytest.raises(gravlensx.SceneError, match="unknown pass") as info:
        gravlensx.render(BASE, passes="beauty")
    assert info.value.field == "passes" and '"b"' not in info.value.message


@pytest.mark.parametrize("args,field", [(("x", 0.0), "mass"), ((1.0, None), "a"), ((math.nan, 0.0), "mass")])
def test_kerr_radii_names_the_argument(args, field):
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.kerr_radii(*args)
    assert info.value.field == field


@pytest.mark.parametrize("kwargs,field", [({"step": 0.1}, "step"), ({"max_steps": 500}, "max_steps")])
def test_the_neural_method_refuses_what_it_cannot_honour(tmp_path, kwargs, field):
    # Refused before the fields file is read, so neither torch nor a file is needed.
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.render(BASE, method="neural", fields=tmp_path / "unread.glxfields", **kwargs)
    assert info.value.field == field


WRONG_TYPES = [
    ("method", 0.0),
    ("sampling", 3),
    ("tolerance", "x"),
    ("step", [0.1]),
    ("map_tolerance", {}),
    ("disk_tolerance", True),
    ("refine", 2.5),
    ("samples", [1]),
    ("samples", 2.0),
    ("max_steps", "many"),
    ("passes", [1]),
    ("passes", 3),
    ("progress", 3),
    ("fallback", "no"),
]


@pytest.mark.parametrize("field,value", WRONG_TYPES, ids=[f"{f}={v!r}" for f, v in WRONG_TYPES])
@pytest.mark.parametrize("method", ["adaptive", "neural"])
def test_settings_of_the_wrong_type_name_the_argument(tmp_path, field, value, method):
    # The neural path checks them the same way, before its fields are read.
    kwargs: dict[str, Any] = {"method": method, field: value}
    if method == "neural":
        kwargs["fields"] = tmp_path / "unread.glxfields"
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.render(BASE, **kwargs)
    assert info.value.field == field and isinstance(info.value, TypeError), str(info.value)
    assert str(info.value).startswith(f"{field}: ")


@pytest.mark.parametrize("kwargs", [{"refine": 0}, {"refine": 9}, {"refine": 2, "sampling": "full"}])
def test_refine_out_of_range_or_without_the_map_names_itself(kwargs):
    with pytest.raises(gravlensx.SceneError) as info:
        gravlensx.render(BASE, **kwargs)
    assert info.value.field == "refine", str(info.value)


def test_settings_beyond_64_bits_and_ray_settings_name_the_argument():
    for call, field in (
        (lambda: gravlensx.render(BASE, samples=10**20), "samples"),
        (lambda: gravlensx.render(BASE, tolerance=10**400), "tolerance"),
        (lambda: gravlensx.trace_rays(BASE, [[0, 40, 0]], [[0, -1, 0]], method=0.0), "method"),  # type: ignore[arg-type]
        (lambda: gravlensx.sample_rays(BASE, [[0, 40, 0]], [[0, -1, 0]], [1.0], max_steps=1.5), "max_steps"),  # type: ignore[arg-type]
    ):
        with pytest.raises(gravlensx.SceneError) as info:
            call()
        assert info.value.field == field, str(info.value)
