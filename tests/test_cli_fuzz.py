"""Hypothesis fuzzing of the command line, in this process (``cli.main``):
arbitrary scene files and arbitrary ``gravlensx render`` arguments end in an
image (exit 0) or in ``error: <field>: <message>`` on stderr (exit 2); never
in a traceback. Each test prints how many invocations it ran and how many
ended in a traceback (must be 0).

Images are tiny (a valid camera larger than 64 pixels is rendered at 3×2),
so that the few invocations that reach a render stay cheap.
CLI_FUZZ_EXAMPLES sets the invocations per test (two tests; CI: 5000 each).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import os
import re
import traceback
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gravlensx import cli

SCENE: dict[str, Any] = {
    "black_holes": [
        {
            "position": [-6.0, 0.0, 0.0],
            "mass": 1.0,
            "spin": [0.0, 0.0, 0.7],
            "disk": {"inner_radius": 3.0, "outer_radius": 5.0},
        },
        {"position": [6.0, 0.0, 0.0], "mass": 0.5},
    ],
    "sky": {"radius": 50.0},
    "camera": {"position": [0.0, 25.0, 2.0], "look_at": [0.0, 0.0, 0.0], "vfov_deg": 50.0, "width": 3, "height": 2},
}

ERROR_LINE = re.compile(r"^error: [^:\n]+: \S")

# Invocations run and those that ended in a traceback, over the module.
COUNTS = {"invocations": 0, "tracebacks": 0, "rendered": 0}

fuzz = settings(
    max_examples=int(os.environ.get("CLI_FUZZ_EXAMPLES", "5000")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)


def invoke(argv: list[str]) -> None:
    """Run the command line once: exit 0, or exit 2 with the error line last on stderr."""
    out, err = io.StringIO(), io.StringIO()
    COUNTS["invocations"] += 1
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main(argv)
            except SystemExit as e:  # not a traceback; its message is checked below like any other
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except BaseException:  # what a user would see as a traceback
        COUNTS["tracebacks"] += 1
        raise AssertionError(f"traceback from gravlensx {argv}:\n{traceback.format_exc()}") from None
    text = err.getvalue()
    assert "Traceback" not in text, (argv, text)
    if code == 0:
        COUNTS["rendered"] += "rays in" in out.getvalue()
        return
    assert code == 2, (argv, code, text)
    lines = text.strip().splitlines()
    assert lines and ERROR_LINE.match(lines[-1]), (argv, text)


def fuzzed(run: Any, capsys: Any, what: str) -> None:
    """Run a fuzz test, then print its figures: invocations, tracebacks (0, or it failed), renders."""
    before = dict(COUNTS)
    try:
        run()
    finally:
        ran = {k: COUNTS[k] - before[k] for k in COUNTS}
        with capsys.disabled():
            print(
                f"\nCLI fuzz, {what}: {ran['invocations']} invocations, {ran['tracebacks']} tracebacks "
                f"({ran['rendered']} rendered); this module: {COUNTS['invocations']} invocations, "
                f"{COUNTS['tracebacks']} tracebacks"
            )


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli_fuzz")
    paths = {
        "scene": root / "scene.json",
        "valid": root / "valid.json",
        "not_json": root / "not_json.json",
        "not_utf8": root / "latin1.json",
        "not_object": root / "list.json",
        "fields": root / "garbage.glxfields",
        "a_file": root / "a_file",
        "folder": root / "folder",
    }
    paths["valid"].write_text(json.dumps(SCENE), encoding="utf-8")
    paths["not_json"].write_text('{"black_holes": [', encoding="utf-8")
    paths["not_utf8"].write_bytes(b'{"sky": {"texture": "\xe9"}}')
    paths["not_object"].write_text("[1, 2]", encoding="utf-8")
    paths["fields"].write_bytes(b"not a fields file")
    paths["a_file"].write_text("a file, not a folder", encoding="utf-8")
    paths["folder"].mkdir()
    return paths


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 3, 2.5, 1e-300, 1e300, 179, 10**20]),
)
leaf = st.one_of(numbers, st.text(max_size=4), st.none(), st.booleans(), st.just([]), st.just({}))
json_like = st.recursive(
    leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(
            st.sampled_from(["black_holes", "sky", "camera", "mass", "position", "width", "height", "radius", "zz"]),
            inner,
            max_size=4,
        ),
    ),
    max_leaves=16,
)


def leaf_paths(node: Any, path: tuple = ()) -> list[tuple]:
    """Every path into SCENE, leaves and the objects and lists above them."""
    out = [path] if path else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += leaf_paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += leaf_paths(v, path + (i,))
    return out


DELETE = object()


@st.composite
def scene_texts(draw) -> str | bytes:
    """A scene file's content: the valid scene with one value replaced or
    removed, an arbitrary JSON value, or text that is not JSON at all."""
    kind = draw(st.sampled_from(["replaced", "replaced", "replaced", "arbitrary", "raw"]))
    if kind == "raw":
        return draw(st.one_of(st.binary(max_size=40), st.just("[" * 5000), st.just('{"sky": 1' + "0" * 5000 + "}")))
    if kind == "arbitrary":
        return json.dumps(draw(json_like))
    scene = copy.deepcopy(SCENE)
    path = draw(st.sampled_from(leaf_paths(SCENE)))
    value = draw(st.one_of(leaf, json_like, st.just(DELETE)))
    node: Any = scene
    for k in path[:-1]:
        node = node[k]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return json.dumps(scene)


def small(scene_text: str | bytes) -> list[str]:
    """--width 3 --height 2 when the file's camera is a valid one of more than 64 pixels."""
    try:
        camera = json.loads(scene_text).get("camera")
        w, h = camera["width"], camera["height"]
        big = all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h)) and w * h > 64
    except Exception:  # not JSON, not an object, no such camera: nothing to shrink
        return []
    return ["--width", "3", "--height", "2"] if big else []


def test_arbitrary_scene_files(files, capsys):
    out = files["scene"].with_suffix(".png")

    @fuzz
    @given(text=scene_texts(), quiet=st.booleans())
    def run(text: str | bytes, quiet: bool) -> None:
        # A new file each time: rewriting one in place waits for the disk (ext4 flushes a truncated file).
        path = files["scene"].with_name(f"scene{COUNTS['invocations']}.json")
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
        try:
            invoke(["render", str(path), "-o", str(out), *small(text), *(["-q"] if quiet else [])])
        finally:
            path.unlink()

    fuzzed(run, capsys, "scene files")


def flags(files: dict[str, Path]) -> st.SearchStrategy[list[str]]:
    """Flags with values mostly wrong: few invocations reach a render."""
    reals = ["0", "-1", "nan", "inf", "1e-3", "0.5", "x", "", "1e400", "--"]
    values: dict[str, list[str]] = {
        "--width": ["0", "-3", "2", "100000", "x", "1.5", ""],
        "--height": ["0", "-3", "2", "100000", "x", "1.5", ""],
        "--method": ["adaptive", "rk4", "euler", "neural", "leapfrog", ""],
        "--fields": [
            str(files["fields"]),
            str(files["folder"]),
            str(files["scene"].with_name("missing.glxfields")),
            "",
        ],
        "--tolerance": reals,
        "--step": reals,
        "--samples": ["0", "-1", "1", "2", "100000000000000000000", "x"],
        "--sampling": ["map", "full", "neither"],
        "--map-tolerance": reals,
        "-o": [str(files["folder"] / name) for name in ("out.xyz", "out.exr", "")]
        + [str(files["a_file"] / "x.png"), ""],
    }
    with_value = st.sampled_from(sorted(values)).flatmap(
        lambda flag: st.sampled_from(values[flag]).map(lambda v: [flag, v])
    )
    alone = st.sampled_from(["--all-passes", "-q", "--no-fallback", "--frobnicate", "-", "--width", "x"]).map(
        lambda f: [f]
    )
    return st.lists(st.one_of(with_value, with_value, alone), max_size=5).map(lambda parts: sum(parts, []))


def test_arbitrary_render_arguments(files, capsys):
    scenes = ["valid", "valid", "valid", "not_json", "not_utf8", "not_object", "folder", "missing", ""]
    heads = [
        ["render", "{scene}", "-o", str(files["scene"].with_suffix(".png"))],
        ["render", "{scene}"],
        ["render"],
        [],
        ["rendr", "{scene}"],
        ["--help"],
        ["render", "--help"],
    ]

    @fuzz
    @given(scene=st.sampled_from(scenes), head=st.sampled_from(heads), tail=flags(files))
    def run(scene: str, head: list[str], tail: list[str]) -> None:
        path = "" if scene == "" else str(files.get(scene, files["folder"] / "missing.json"))
        invoke([path if part == "{scene}" else part for part in head] + tail)

    fuzzed(run, capsys, "render arguments")
