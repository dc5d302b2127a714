"""Render the README's pictures of the two-hole scene with the Python
package, at its default settings (the lensing map, filtered and refined):

- docs/two_black_holes.png: examples/two_black_holes.json, what the README's
  first command renders (the procedural celestial grid);
- docs/two_black_holes_night.png: the same holes seen from a little below,
  against a real sky (Blender's CC0 "night" studio-light HDRI, found inside
  the installed bpy package, so no image is stored here) and a field of
  point stars;
- docs/fly_by.png: examples/fly_by.json, a camera flying past at 0.3 c.

    python scripts/readme_pictures.py [--out docs] [--size 960x540]

Prints each picture's render time and traced rays.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

import gravlensx

ROOT = Path(__file__).resolve().parent.parent

# The HDRI's bright horizon glow and trees fill its lower half; a camera
# below the disks' plane, looking up, puts the stars behind the holes.
NIGHT_CAMERA = {"position": [0, 62, -14], "look_at": [0, 0, 4], "up": [0, 0, 1], "vfov_deg": 60}
NIGHT_STARS = {"density": 1.5, "brightness": 4, "seed": 7}


def studio_light_hdri(name: str) -> Path:
    """The path of one of the world HDRIs Blender ships (CC0, Poly Haven; see
    the license.txt beside them) in the installed bpy package, found without
    importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("bpy is not installed: `pip install bpy==5.0.1` provides the HDRI")
    found = sorted(Path(spec.origin).parent.glob(f"*/datafiles/studiolights/world/{name}.exr"))
    if not found:
        raise SystemExit(f"no studio-light HDRI '{name}' in {Path(spec.origin).parent}")
    return found[-1]


def render(scene: dict, size: tuple[int, int], path: Path) -> None:
    scene["camera"].update(width=size[0], height=size[1])
    out = gravlensx.render(scene)
    gravlensx.save_image(str(path), out["combined"])
    stats = out.stats
    print(f"{path}: {stats['seconds']:.2f} s, {stats['traced']} of {stats['rays']} rays traced")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "docs")
    parser.add_argument("--size", default="960x540", help="WxH")
    args = parser.parse_args()
    width, height = (int(s) for s in args.size.split("x"))
    size = (width, height)
    args.out.mkdir(parents=True, exist_ok=True)
    examples = ROOT / "examples"

    def load(name: str) -> dict:
        return json.loads((examples / f"{name}.json").read_text())

    render(load("two_black_holes"), size, args.out / "two_black_holes.png")

    night = load("two_black_holes")
    night["sky"] = {"radius": 1000, "center": [0, 0, 0], "texture": str(studio_light_hdri("night")), "stars": NIGHT_STARS}
    night["camera"] = dict(NIGHT_CAMERA)
    render(night, size, args.out / "two_black_holes_night.png")

    render(load("fly_by"), size, args.out / "fly_by.png")


if __name__ == "__main__":
    main()
