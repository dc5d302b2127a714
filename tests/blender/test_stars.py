"""Stars: the setting reaches the core's sky, and an F12 render shows
point stars over the lensed background."""

from __future__ import annotations

from blender_helpers import add_hole, look_along_y, render_pixels


def test_stars_setting_reaches_the_sky_and_the_render(scene, tmp_path):
    from bl_ext.user_default.gravlensx import export

    scene.render.resolution_x, scene.render.resolution_y = 96, 64
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    s = scene.gravlensx
    s.enabled = True
    assert "stars" not in export.scene_to_dict(scene)["sky"]
    plain = render_pixels(scene, tmp_path / "plain.exr")
    s.stars, s.star_density, s.star_brightness, s.star_seed = True, 3.0, 30.0, 4
    assert export.scene_to_dict(scene)["sky"]["stars"] == {"seed": 4, "density": 3.0, "brightness": 30.0}
    starry = render_pixels(scene, tmp_path / "stars.exr")
    added = (starry[..., :3] - plain[..., :3]).max(axis=-1)
    assert added.min() > -1e-4, "stars only add light"
    assert (added > 0.05).sum() > 10, "point stars are visible"
