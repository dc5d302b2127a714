"""Hypothesis fuzzing of the Python entry points: arbitrary scenes, numbers and
arrays give a SceneError naming the field at fault, or a finite image; never
another exception, a crash, a hang or a NaN pixel."""

from __future__ import annotations

import copy
import math
import os
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gravlensx

BASE: dict[str, Any] = {
    "black_holes": [
        {
            "position": [-8.0, 0.0, 0.0],
            "mass": 1.0,
            "spin": [0.0, 0.0, 0.9],
            "capture_radius": 1.6,
            "disk": {"inner_radius": 3.0, "outer_radius": 6.0, "relativistic": True},
        },
        {"position": [8.0, 0.0, 0.0], "mass": 0.5, "spin": [0.1, 0.2, -0.3]},
    ],
    "sky": {"radius": 60.0},
    "camera": {"position": [0.0, 30.0, 2.0], "look_at": [0.0, 0.0, 0.0], "vfov_deg": 50.0, "width": 3, "height": 2},
}

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e-300, 1e300, 1e-9, 2.0, 179.0]),
    st.integers(min_value=-(10**20), max_value=10**20),
)
leaf = st.one_of(numbers, st.text(max_size=5), st.none(), st.booleans(), st.just([]), st.just({}))
json_like = st.recursive(
    leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(
            st.sampled_from(
                ["black_holes", "sky", "camera", "mass", "position", "spin", "disk", "radius", "width", "height", "zz"]
            ),
            inner,
            max_size=4,
        ),
    ),
    max_leaves=20,
)


def leaf_paths(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaf_paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from leaf_paths(v, path + (i,))
    else:
        yield path


PATHS = list(leaf_paths(BASE))


def field_name(path: tuple) -> str:
    """A leaf path as the core names fields: black_holes[0].disk.inner_radius."""
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def check_render(scene, replaced: tuple | None = None) -> None:
    """A finite image, or a SceneError; with `replaced` (the path of the one
    value changed in a valid scene), one that names it: the field itself, an
    enclosing one or a sibling, or, for a constraint between two objects
    (overlapping holes, a sky that does not enclose a hole), the other
    object's field with the changed object named in the message."""
    try:
        out = gravlensx.render(scene, max_steps=3000)
    except gravlensx.SceneError as e:
        assert e.message, e
        if replaced is not None:
            name = field_name(replaced)
            parent = name.rsplit(".", 1)[0].split("[")[0] if "." not in name else name.rsplit(".", 1)[0]
            owner = field_name(replaced[:2]) if replaced[0] == "black_holes" else replaced[0]
            names_it = e.field == name or name.startswith(e.field) or e.field.startswith(parent)
            assert names_it or owner in e.message, (name, e.field, e.message)
        if not isinstance(scene, (dict, str)):  # not a scene at all: a number, a list, None
            assert e.field == "scene" and isinstance(e, TypeError), (scene, e)
        return
    for name, arr in out.items():
        assert np.isfinite(arr).all(), name


# FUZZ_EXAMPLES=2000 for a deep run; CI uses the default.
fuzz = settings(
    max_examples=int(os.environ.get("FUZZ_EXAMPLES", "150")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


@fuzz
@given(json_like)
def test_arbitrary_scene_objects(scene):
    check_render(scene)


@fuzz
@given(st.sampled_from(PATHS), leaf)
def test_valid_scene_with_one_value_replaced(path, value):
    scene = copy.deepcopy(BASE)
    node = scene
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    if isinstance(scene["camera"].get("width"), int) and isinstance(scene["camera"].get("height"), int):
        if abs(scene["camera"]["width"] * scene["camera"]["height"]) > 64:
            return  # large but valid images are not what this fuzzes
    check_render(scene, replaced=path)


@fuzz
@given(
    st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=1, max_size=4),
    st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=1, max_size=4),
)
def test_trace_rays_with_arbitrary_arrays(origins, directions):
    try:
        r = gravlensx.trace_rays(BASE, origins, directions, max_steps=3000)
    except ValueError as e:
        assert str(e)
        return
    assert r["status"].shape == (len(origins),)
    assert set(np.unique(r["status"])) <= {0, 1, 2}
    assert np.isfinite(r["position"]).all() and np.isfinite(r["direction"]).all()


@pytest.mark.filterwarnings("ignore:.*rays failed:RuntimeWarning")
@fuzz
@given(
    st.dictionaries(
        st.sampled_from(["method", "tolerance", "step", "max_steps", "samples"]),
        st.one_of(numbers, st.sampled_from(["adaptive", "rk4", "euler", "x"]), st.none(), st.booleans(), st.just([1])),
        max_size=3,
    )
)
def test_arbitrary_settings(kwargs):
    kwargs = {
        k: v
        for k, v in kwargs.items()
        if not (k == "max_steps" and isinstance(v, (int, float)) and math.isfinite(v) and v > 20000)
    }
    try:
        out = gravlensx.render(BASE, passes=["combined"], **kwargs)
    except gravlensx.SceneError as e:
        assert e.message and e.field in kwargs, (kwargs, e.field, e.message)  # names the bad setting
        return
    assert np.isfinite(out["combined"]).all()
