"""bpy → the core's scene: sky and disk images Blender holds in memory
(generated, filled from Python, painted, packed) reach the core as Blender
shows them."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

import gravlensx


def traced_sky(scene, image) -> np.ndarray:
    """The combined pass of a hole-free scene whose sky is `image`."""
    from bl_ext.user_default.gravlensx import export

    scene.gravlensx.sky_image = image
    desc = export.scene_to_dict(scene)
    return gravlensx.render(desc, passes=["combined"])["combined"][..., :3]


def fill(image, rgba) -> None:
    image.pixels.foreach_set(np.tile(np.asarray(rgba, np.float32), image.size[0] * image.size[1]))


def test_a_float_image_filled_from_python_is_the_sky(scene):
    img = bpy.data.images.new("white", 64, 32, float_buffer=True)
    fill(img, (1.0, 1.0, 1.0, 1.0))
    assert traced_sky(scene, img).mean() == pytest.approx(1.0, abs=1e-3)


def test_a_byte_image_filled_from_python_is_decoded_from_srgb(scene):
    img = bpy.data.images.new("encoded", 64, 32)
    assert not img.is_float and img.colorspace_settings.name == "sRGB"
    fill(img, (0.5, 0.5, 0.5, 1.0))
    stored = np.array(img.pixels[:4])[0]  # 8 bits: 0.5 → 128/255
    expected = ((stored + 0.055) / 1.055) ** 2.4
    assert traced_sky(scene, img).mean() == pytest.approx(expected, abs=2e-3)


def test_a_generated_colour_image_is_the_sky(scene):
    img = bpy.data.images.new("flat", 32, 16, float_buffer=True)
    img.generated_color = (0.2, 0.4, 0.8, 1.0)  # a colour picked as shown: Blender stores it linear
    shown = np.array(img.pixels[:3])
    assert shown[2] > 0.5 and shown[0] < 0.1
    sky = traced_sky(scene, img)
    assert np.allclose(sky.reshape(-1, 3).mean(axis=0), shown, atol=1e-3)


def test_a_packed_image_is_the_sky_after_its_file_is_gone(scene, tmp_path):
    path = tmp_path / "sky.exr"
    gravlensx.save_image(path, np.full((16, 32, 3), (0.1, 0.6, 0.3), np.float32))
    img = bpy.data.images.load(str(path))
    img.pack()
    path.unlink()
    sky = traced_sky(scene, img)
    assert np.allclose(sky.reshape(-1, 3).mean(axis=0), (0.1, 0.6, 0.3), atol=1e-3)


def test_a_painted_unsaved_image_is_the_sky_and_each_edit_is_a_new_file(scene, tmp_path):
    from bl_ext.user_default.gravlensx import images

    path = tmp_path / "sky.exr"
    gravlensx.save_image(path, np.zeros((16, 32, 3), np.float32))
    img = bpy.data.images.load(str(path))
    assert traced_sky(scene, img).max() == 0.0
    first = images.image_path(img, "sky")
    fill(img, (0.5, 0.25, 1.0, 1.0))  # painted in Blender, not saved
    assert img.is_dirty
    sky = traced_sky(scene, img)
    assert np.allclose(sky.reshape(-1, 3).mean(axis=0), (0.5, 0.25, 1.0), atol=1e-3)
    fill(img, (0.25, 0.25, 0.25, 1.0))
    second, third = images.image_path(img, "sky"), images.image_path(img, "sky")
    assert second == third != first  # a new file only for new pixels: the frame is traced again
