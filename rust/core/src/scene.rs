//! The scene file (JSON), the contract between Python, the CLI, the add-on and
//! the tests: parsing, validation with errors that name the offending field,
//! and the runtime scene the renderer uses.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};
use serde::{Deserialize, Deserializer};

use crate::camera::{Camera, Projection};
use crate::disk::{DiskLook, DiskPlane};
use crate::geometry::{Geometry, Mesh};
use crate::observer::{Motion, Observer};
use crate::sky::Sky;
use crate::spacetime::{KerrHole, Spacetime};
use crate::stars::{StarField, MAX_STARS, SPHERE_SQUARE_DEGREES};
use crate::texture::Texture;

/// Largest image side and pixel count a render accepts.
pub const MAX_SIDE: usize = 16384;
pub const MAX_PIXELS: usize = 8192 * 8192;
/// Largest coordinate or radius a scene may use, in M: beyond it double
/// precision cannot resolve a hole's neighbourhood.
pub const MAX_EXTENT: f64 = 1e15;
/// Largest lens shift per axis, in units of the larger image side: Blender
/// limits shift_x and shift_y to ±10 of its fitted side, which is at most the
/// larger side, so no Blender camera exceeds it. A larger value puts the
/// image centre more than ten image sides off the camera's axis: a typo, not
/// a lens.
pub const MAX_SHIFT: f64 = 10.0;
/// A look_at target nearer the camera than this fraction of their distance
/// from the origin gives no viewing direction in double precision.
const LOOK_AT_MIN_GAP: f64 = 1e-12;

/// An input error: which field, and what is wrong with it.
#[derive(Debug, Clone, PartialEq)]
pub struct InputError {
    pub field: String,
    pub message: String,
}

impl InputError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        InputError { field: field.into(), message: message.into() }
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}", self.message)
        } else {
            write!(f, "{}: {}", self.field, self.message)
        }
    }
}

impl std::error::Error for InputError {}

type Result<T> = std::result::Result<T, InputError>;

/// A JSON number, or one of the strings "NaN", "Infinity", "-Infinity" that
/// the Python layer writes for non-finite floats (plain JSON cannot hold
/// them); validation then rejects those with the field's name.
#[derive(Clone, Copy, Debug)]
pub struct Real(pub f64);

impl<'de> Deserialize<'de> for Real {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct RealVisitor;
        impl serde::de::Visitor<'_> for RealVisitor {
            type Value = Real;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E>(self, v: f64) -> std::result::Result<Real, E> {
                Ok(Real(v))
            }
            fn visit_i64<E>(self, v: i64) -> std::result::Result<Real, E> {
                Ok(Real(v as f64))
            }
            fn visit_u64<E>(self, v: u64) -> std::result::Result<Real, E> {
                Ok(Real(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> std::result::Result<Real, E> {
                match s {
                    "NaN" | "nan" => Ok(Real(f64::NAN)),
                    "Infinity" | "inf" => Ok(Real(f64::INFINITY)),
                    "-Infinity" | "-inf" => Ok(Real(f64::NEG_INFINITY)),
                    _ => Err(E::custom(format!("expected a number, got the string {s:?}"))),
                }
            }
        }
        d.deserialize_any(RealVisitor)
    }
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub description: Option<String>,
    pub black_holes: Vec<HoleSpec>,
    #[serde(default)]
    pub sky: Option<SkySpec>,
    #[serde(default)]
    pub camera: Option<CameraSpec>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct HoleSpec {
    #[serde(default)]
    pub name: Option<String>,
    pub position: [Real; 3],
    pub mass: Real,
    #[serde(default)]
    pub spin: Option<[Real; 3]>,
    #[serde(default)]
    pub capture_radius: Option<Real>,
    #[serde(default)]
    pub disk: Option<DiskSpec>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct DiskSpec {
    #[serde(default)]
    pub inner_radius: Option<Real>,
    pub outer_radius: Real,
    #[serde(default)]
    pub texture: Option<String>,
    #[serde(default)]
    pub brightness: Option<Real>,
    #[serde(default)]
    pub relativistic: Option<bool>,
    /// The disk's axis for a hole without spin (a spinning hole's disk lies
    /// in its equatorial plane, so there it must be parallel to the spin).
    #[serde(default)]
    pub normal: Option<[Real; 3]>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct SkySpec {
    #[serde(default)]
    pub radius: Option<Real>,
    #[serde(default)]
    pub center: Option<[Real; 3]>,
    #[serde(default)]
    pub texture: Option<String>,
    #[serde(default)]
    pub brightness: Option<Real>,
    /// A procedural field of point stars.
    #[serde(default)]
    pub stars: Option<StarsSpec>,
}

/// `sky.stars`: {"seed", "density" (per square degree), "brightness",
/// "slope"}; every key optional (`StarField::default`).
#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct StarsSpec {
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub density: Option<Real>,
    #[serde(default)]
    pub brightness: Option<Real>,
    #[serde(default)]
    pub slope: Option<Real>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// "pinhole" (default) or "equirectangular".
    #[serde(default, rename = "type")]
    pub kind: Option<String>,
    pub position: [Real; 3],
    #[serde(default)]
    pub look_at: Option<[Real; 3]>,
    /// Camera-to-world rotation, rows of a 3×3 matrix (Blender's matrix_world.to_3x3()).
    #[serde(default)]
    pub rotation: Option<[[Real; 3]; 3]>,
    #[serde(default)]
    pub up: Option<[Real; 3]>,
    #[serde(default)]
    pub vfov_deg: Option<Real>,
    #[serde(default)]
    pub hfov_deg: Option<Real>,
    pub width: i64,
    pub height: i64,
    /// Lens shift (x, y) in units of the larger image dimension.
    #[serde(default)]
    pub shift: Option<[Real; 2]>,
    /// Pixel width over pixel height (Blender's pixel_aspect_x / _y).
    #[serde(default)]
    pub pixel_aspect: Option<Real>,
    /// How the camera moves (default: at rest).
    #[serde(default)]
    pub motion: Option<MotionSpec>,
}

/// `camera.motion`: {"type": "rest" | "normal_observer" | "orbit" |
/// "free_fall" | "velocity", "hole": k (orbit, free_fall), "velocity":
/// [vx, vy, vz] (velocity), "doppler": true}.
#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct MotionSpec {
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default)]
    pub hole: Option<i64>,
    #[serde(default)]
    pub velocity: Option<[Real; 3]>,
    /// Doppler-shift the received light (aberration applies regardless).
    #[serde(default)]
    pub doppler: Option<bool>,
}

/// The largest object index: 2²⁴ − 1, so the float32 `object` pass holds
/// every index exactly.
pub const MAX_OBJECT_INDEX: i64 = (1 << 24) - 1;

/// The runtime scene.
pub struct Scene {
    pub spacetime: Spacetime,
    pub sky: Sky,
    pub disks: Vec<SceneDisk>,
    pub camera: Option<Camera>,
    /// The surfaces rays end on (`set_geometry`); none from the scene file.
    pub geometry: Option<Geometry>,
    /// Point stars on the sky (`sky.stars`), splatted after the render.
    pub stars: Option<StarField>,
}

pub struct SceneDisk {
    pub hole: usize,
    pub plane: DiskPlane,
    pub look: DiskLook,
}

/// Parse JSON text; relative texture paths resolve against `base_dir`.
pub fn parse_scene(json: &str, base_dir: Option<&Path>) -> Result<Scene> {
    let spec: SceneSpec = from_json(json, "")?;
    build_scene(&spec, base_dir)
}

/// Parse a camera given on its own (JSON text of a `camera` object).
pub fn parse_camera(json: &str) -> Result<Camera> {
    let spec: CameraSpec = from_json(json, "camera")?;
    build_camera(&spec, "camera")
}

fn from_json<T: for<'de> Deserialize<'de>>(json: &str, root: &str) -> Result<T> {
    let de = &mut serde_json::Deserializer::from_str(json);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let path = if path == "." { String::new() } else { path };
        let field = match (root.is_empty(), path.is_empty()) {
            (true, _) => path,
            (false, true) => root.to_string(),
            (false, false) => format!("{root}.{path}"),
        };
        InputError::new(field, e.inner().to_string())
    })
}

fn finite(field: &str, v: Real) -> Result<f64> {
    if !v.0.is_finite() {
        Err(InputError::new(field, format!("must be a finite number, got {}", v.0)))
    } else if v.0.abs() > MAX_EXTENT {
        Err(InputError::new(field, format!("{} exceeds the largest supported magnitude {MAX_EXTENT:e}", v.0)))
    } else {
        Ok(v.0)
    }
}

fn vec3(field: &str, v: &[Real; 3]) -> Result<DVec3> {
    Ok(DVec3::new(finite(field, v[0])?, finite(field, v[1])?, finite(field, v[2])?))
}

/// The scene document (JSON text) with every texture path that `build_scene`
/// would resolve against `base_dir` made absolute, so the document can be
/// used from another directory. Other fields are left as they are.
pub fn absolute_texture_paths(json: &str, base_dir: &Path) -> Result<String> {
    let mut doc: serde_json::Value = from_json(json, "scene")?;
    if !doc.is_object() {
        return Err(InputError::new("scene", "the top level must be an object"));
    }
    let absolute = |field: Option<&mut serde_json::Value>| {
        if let Some(serde_json::Value::String(p)) = field {
            *p = resolve(Some(base_dir), p).to_string_lossy().into_owned();
        }
    };
    if let Some(serde_json::Value::Array(holes)) = doc.get_mut("black_holes") {
        holes.iter_mut().for_each(|hole| absolute(hole.pointer_mut("/disk/texture")));
    }
    absolute(doc.pointer_mut("/sky/texture"));
    Ok(doc.to_string())
}

fn resolve(base: Option<&Path>, p: &str) -> PathBuf {
    let path = Path::new(p);
    match base {
        Some(b) if path.is_relative() => b.join(path),
        _ => path.to_path_buf(),
    }
}

fn load_texture(field: &str, base: Option<&Path>, p: &str) -> Result<Texture> {
    Texture::load(&resolve(base, p)).map_err(|m| InputError::new(field, m))
}

pub fn build_scene(spec: &SceneSpec, base: Option<&Path>) -> Result<Scene> {
    let mut holes = Vec::with_capacity(spec.black_holes.len());
    let mut disks = Vec::new();
    for (i, h) in spec.black_holes.iter().enumerate() {
        let f = |name: &str| format!("black_holes[{i}].{name}");
        let position = vec3(&f("position"), &h.position)?;
        let mass = finite(&f("mass"), h.mass)?;
        if mass <= 0.0 {
            return Err(InputError::new(f("mass"), format!("must be positive, got {mass}")));
        }
        let spin = match &h.spin {
            Some(s) => vec3(&f("spin"), s)?,
            None => DVec3::ZERO,
        };
        let a = spin.length();
        if a > mass * (1.0 + 1e-12) {
            return Err(InputError::new(f("spin"), format!("|spin| = {a} exceeds the mass {mass} (a Kerr hole needs |a| ≤ m)")));
        }
        let spin = if a > mass { spin * (mass / a) } else { spin };
        let a = spin.length();
        let mut axis = if a > 0.0 { spin / a } else { DVec3::Z };
        if let Some(n) = h.disk.as_ref().and_then(|d| d.normal.as_ref()) {
            let field = f("disk.normal");
            let n = vec3(&field, n)?;
            let n = n.try_normalize().ok_or_else(|| InputError::new(field.clone(), "must be a non-zero vector"))?;
            if a > 0.0 && n.dot(axis) < 1.0 - 1e-9 && n.dot(axis) > -1.0 + 1e-9 {
                return Err(InputError::new(field, "must be parallel to the spin: a spinning hole's disk lies in its equatorial plane"));
            }
            if a == 0.0 {
                axis = n;
            }
        }
        let capture = match h.capture_radius {
            Some(c) => {
                let c = finite(&f("capture_radius"), c)?;
                if c < 0.0 {
                    return Err(InputError::new(f("capture_radius"), format!("must be ≥ 0, got {c}")));
                }
                c
            }
            None => 0.0,
        };
        let hole = KerrHole::oriented(position, mass, a, axis, capture);
        if let Some(d) = &h.disk {
            let outer = finite(&f("disk.outer_radius"), d.outer_radius)?;
            let inner = match d.inner_radius {
                Some(v) => finite(&f("disk.inner_radius"), v)?,
                None => hole.isco_prograde(),
            };
            if inner < 0.0 {
                return Err(InputError::new(f("disk.inner_radius"), format!("must be ≥ 0, got {inner}")));
            }
            if !(outer > inner) {
                return Err(InputError::new(f("disk.outer_radius"), format!("must exceed the inner radius {inner}, got {outer}")));
            }
            let brightness = match d.brightness {
                Some(b) => finite(&f("disk.brightness"), b)?,
                None => 1.0,
            };
            if brightness < 0.0 {
                return Err(InputError::new(f("disk.brightness"), format!("must be ≥ 0, got {brightness}")));
            }
            let texture = match &d.texture {
                Some(p) => Some(load_texture(&f("disk.texture"), base, p)?),
                None => None,
            };
            let frame = hole.frame;
            disks.push(SceneDisk {
                hole: i,
                plane: DiskPlane { center: position, frame, inner, outer },
                look: DiskLook { texture, brightness: brightness as f32, relativistic: d.relativistic.unwrap_or(false) },
            });
        }
        holes.push(hole);
    }
    for i in 0..holes.len() {
        for j in 0..i {
            let (hi, hj) = (&holes[i], &holes[j]);
            let d = (hi.position - hj.position).length();
            let reach = hi.exclusion_radius() + hj.exclusion_radius();
            if d <= reach {
                return Err(InputError::new(
                    format!("black_holes[{i}].position"),
                    format!("overlaps black_holes[{j}]: centres {d:.4} apart, their horizons or capture spheres need more than {reach:.4}"),
                ));
            }
        }
    }

    let sky_spec = spec.sky.clone().unwrap_or(SkySpec { radius: None, center: None, texture: None, brightness: None, stars: None });
    let radius = match sky_spec.radius {
        Some(r) => finite("sky.radius", r)?,
        None => 100.0,
    };
    let center = match &sky_spec.center {
        Some(c) => vec3("sky.center", c)?,
        None => DVec3::ZERO,
    };
    if radius <= 0.0 {
        return Err(InputError::new("sky.radius", format!("must be positive, got {radius}")));
    }
    for (i, h) in holes.iter().enumerate() {
        let reach = (h.position - center).length() + h.exclusion_radius();
        if reach >= radius {
            return Err(InputError::new("sky.radius", format!("{radius} does not enclose black_holes[{i}] (needs more than {reach:.4})")));
        }
    }
    let brightness = match sky_spec.brightness {
        Some(b) => finite("sky.brightness", b)?,
        None => 1.0,
    };
    if brightness < 0.0 {
        return Err(InputError::new("sky.brightness", format!("must be ≥ 0, got {brightness}")));
    }
    let texture = match &sky_spec.texture {
        Some(p) => Some(load_texture("sky.texture", base, p)?),
        None => None,
    };
    let sky = Sky { center, radius, texture, brightness: brightness as f32 };
    let stars = match &sky_spec.stars {
        Some(s) => Some(build_stars(s, "sky.stars")?),
        None => None,
    };
    let camera = match &spec.camera {
        Some(c) => Some(build_camera(c, "camera")?),
        None => None,
    };
    let mut scene = Scene { spacetime: Spacetime::new(holes), sky, disks, camera: None, geometry: None, stars };
    if let Some(mut c) = camera {
        scene.check_camera(&mut c, "camera")?;
        scene.camera = Some(c);
    }
    Ok(scene)
}

pub fn build_camera(c: &CameraSpec, root: &str) -> Result<Camera> {
    let mut camera = build_lens(c, root)?;
    if let Some(m) = &c.motion {
        camera.motion = build_motion(m, &format!("{root}.motion"))?;
        camera.shift_light = m.doppler.unwrap_or(true);
    }
    Ok(camera)
}

fn build_motion(m: &MotionSpec, root: &str) -> Result<Motion> {
    let f = |name: &str| format!("{root}.{name}");
    let hole = || match m.hole {
        Some(k) if k >= 0 => Ok(k as usize),
        Some(k) => Err(InputError::new(f("hole"), format!("must be a hole's index (0 or more), got {k}"))),
        None => Err(InputError::new(f("hole"), format!("is required for motion type {:?}", m.kind))),
    };
    let refuse = |name: &str, given: bool| {
        if given {
            Err(InputError::new(f(name), format!("has no effect on motion type {:?}", m.kind)))
        } else {
            Ok(())
        }
    };
    let motion = match m.kind.as_str() {
        "rest" => Motion::AtRest,
        "normal_observer" => Motion::NormalObserver,
        "orbit" => Motion::CircularOrbit { hole: hole()? },
        "free_fall" => Motion::FreeFall { hole: hole()? },
        "velocity" => match &m.velocity {
            Some(v) => Motion::Velocity(vec3(&f("velocity"), v)?),
            None => return Err(InputError::new(f("velocity"), "is required for motion type \"velocity\"")),
        },
        other => {
            return Err(InputError::new(
                f("type"),
                format!("must be \"rest\", \"normal_observer\", \"orbit\", \"free_fall\" or \"velocity\", got {other:?}"),
            ))
        }
    };
    refuse("hole", m.hole.is_some() && !matches!(motion, Motion::CircularOrbit { .. } | Motion::FreeFall { .. }))?;
    refuse("velocity", m.velocity.is_some() && !matches!(motion, Motion::Velocity(_)))?;
    Ok(motion)
}

/// The camera's projection, pose and size (`build_camera` without motion).
fn build_lens(c: &CameraSpec, root: &str) -> Result<Camera> {
    let f = |name: &str| format!("{root}.{name}");
    let position = vec3(&f("position"), &c.position)?;
    for (name, v) in [("width", c.width), ("height", c.height)] {
        if v < 1 || v as usize > MAX_SIDE {
            return Err(InputError::new(f(name), format!("must be between 1 and {MAX_SIDE} pixels, got {v}")));
        }
    }
    let (width, height) = (c.width as usize, c.height as usize);
    if width * height > MAX_PIXELS {
        return Err(InputError::new(f("width"), format!("{width}×{height} exceeds the limit of {MAX_PIXELS} pixels")));
    }
    let kind = c.kind.as_deref().unwrap_or("pinhole");
    let panorama = matches!(kind, "equirectangular" | "panorama");
    // A key that would change nothing is refused, so that no setting is
    // silently dropped: `up` only orients a look_at camera, and a panorama
    // has no field of view, lens shift or pixel aspect.
    if c.up.is_some() {
        if c.rotation.is_some() && c.look_at.is_none() {
            return Err(InputError::new(f("up"), format!("has no effect with {}; give one of them", f("rotation"))));
        }
        if panorama && c.look_at.is_none() {
            return Err(InputError::new(f("up"), format!("has no effect on a panorama without {} (it is world-aligned)", f("look_at"))));
        }
    }
    if panorama {
        let ignored = [
            ("vfov_deg", c.vfov_deg.is_some()),
            ("hfov_deg", c.hfov_deg.is_some()),
            ("shift", c.shift.is_some()),
            ("pixel_aspect", c.pixel_aspect.is_some()),
        ];
        if let Some((name, _)) = ignored.iter().find(|(_, given)| *given) {
            return Err(InputError::new(f(name), "has no effect on an equirectangular camera (it sees the full sphere)"));
        }
    }
    let rotation = match (&c.rotation, &c.look_at) {
        // A panorama sees everything: without an orientation it is world-aligned.
        (None, None) if panorama => DMat3::IDENTITY,
        (Some(_), Some(_)) => {
            return Err(InputError::new(f("rotation"), "give either rotation or look_at, not both"));
        }
        (Some(r), None) => {
            let rows = [vec3(&f("rotation"), &r[0])?, vec3(&f("rotation"), &r[1])?, vec3(&f("rotation"), &r[2])?];
            let m = DMat3::from_cols(rows[0], rows[1], rows[2]).transpose();
            let ortho = (m.transpose() * m - DMat3::IDENTITY).to_cols_array().iter().map(|v| v.abs()).fold(0.0, f64::max);
            if ortho > 1e-6 || m.determinant() < 0.0 {
                return Err(InputError::new(f("rotation"), "must be a proper rotation matrix (orthonormal, determinant +1)"));
            }
            m
        }
        (None, target) => {
            let target = match target {
                Some(t) => vec3(&f("look_at"), t)?,
                None => DVec3::ZERO,
            };
            let up = match &c.up {
                Some(u) => vec3(&f("up"), u)?,
                None => DVec3::Z,
            };
            // A target closer than round-off to the camera gives no viewing
            // direction: that is the target's fault, not `up`'s.
            let gap = (target - position).length();
            if !(gap > LOOK_AT_MIN_GAP * position.length().max(target.length())) || (position - target).try_normalize().is_none() {
                return Err(InputError::new(f("look_at"), format!("coincides with {}", f("position"))));
            }
            Camera::look_at_rotation(position, target, up)
                .ok_or_else(|| InputError::new(f("up"), "is zero or parallel to the viewing direction"))?
        }
    };
    match kind {
        "pinhole" | "perspective" => {
            let aspect = match c.pixel_aspect {
                Some(p) => {
                    let p = finite(&f("pixel_aspect"), p)?;
                    if !(p > 1e-3 && p < 1e3) {
                        return Err(InputError::new(f("pixel_aspect"), format!("must be between 0.001 and 1000, got {p}")));
                    }
                    p
                }
                None => 1.0,
            };
            let shift = match &c.shift {
                Some(s) => {
                    let s = (finite(&f("shift"), s[0])?, finite(&f("shift"), s[1])?);
                    if s.0.abs() > MAX_SHIFT || s.1.abs() > MAX_SHIFT {
                        return Err(InputError::new(
                            f("shift"),
                            format!("must be within ±{MAX_SHIFT} (image sides; Blender's own limit), got [{}, {}]", s.0, s.1),
                        ));
                    }
                    s
                }
                None => (0.0, 0.0),
            };
            let vfov = match (c.vfov_deg, c.hfov_deg) {
                (Some(_), Some(_)) => return Err(InputError::new(f("hfov_deg"), "give vfov_deg or hfov_deg, not both")),
                (Some(v), None) => fov_check(&f("vfov_deg"), finite(&f("vfov_deg"), v)?)?,
                (None, Some(h)) => {
                    let h = fov_check(&f("hfov_deg"), finite(&f("hfov_deg"), h)?)?;
                    2.0 * ((0.5 * h).tan() * height as f64 / (width as f64 * aspect)).atan()
                }
                (None, None) => 60f64.to_radians(),
            };
            let mut cam = Camera::pinhole_vfov(position, rotation, vfov, width, height, shift);
            if let Projection::Pinhole { half_width, .. } = &mut cam.projection {
                *half_width *= aspect;
            }
            Ok(cam)
        }
        "equirectangular" | "panorama" => Ok(Camera {
            position,
            rotation,
            width,
            height,
            projection: Projection::Equirectangular,
            motion: Motion::AtRest,
            shift_light: true,
            observer: None,
        }),
        other => Err(InputError::new(f("type"), format!("must be \"pinhole\" or \"equirectangular\", got {other:?}"))),
    }
}

fn build_stars(s: &StarsSpec, root: &str) -> Result<StarField> {
    let f = |name: &str| format!("{root}.{name}");
    let d = StarField::default();
    let density = match s.density {
        Some(v) => finite(&f("density"), v)?,
        None => d.density,
    };
    let most = MAX_STARS as f64 / SPHERE_SQUARE_DEGREES;
    if !(0.0..=most).contains(&density) {
        return Err(InputError::new(f("density"), format!("must be between 0 and {most:.0} stars per square degree, got {density}")));
    }
    let brightness = match s.brightness {
        Some(v) => finite(&f("brightness"), v)?,
        None => d.brightness,
    };
    if !(brightness >= 0.0) {
        return Err(InputError::new(f("brightness"), format!("must be ≥ 0, got {brightness}")));
    }
    let slope = match s.slope {
        Some(v) => finite(&f("slope"), v)?,
        None => d.slope,
    };
    if !(0.2..=5.0).contains(&slope) {
        return Err(InputError::new(f("slope"), format!("must be between 0.2 and 5, got {slope}")));
    }
    Ok(StarField { seed: s.seed.unwrap_or(d.seed), density, brightness, slope })
}

fn fov_check(field: &str, deg: f64) -> Result<f64> {
    if deg > 0.0 && deg < 179.0 {
        Ok(deg.to_radians())
    } else {
        Err(InputError::new(field, format!("must be between 0 and 179 degrees, got {deg}")))
    }
}

impl Scene {
    /// A tracer for bare rays through this scene's spacetime and sky (disks are
    /// the renderer's business).
    pub fn ray_tracer(&self, settings: crate::trace::TraceSettings) -> crate::trace::Tracer<'_> {
        crate::trace::Tracer::new(&self.spacetime, &self.sky, &[], settings).with_geometry(self.geometry.as_ref())
    }

    /// Check the objects `meshes` (the `geometry` argument: `root`[i] is
    /// meshes[i]) and build their hierarchy into the scene; an empty list
    /// leaves the scene without geometry. Each object needs a vertex and a
    /// triangle, finite vertices within ±`MAX_EXTENT`, vertex indices in
    /// range, and an index in 0 ..= `MAX_OBJECT_INDEX` that no other object has.
    pub fn set_geometry(&mut self, meshes: &[Mesh], root: &str) -> Result<()> {
        let mut seen: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
        for (i, m) in meshes.iter().enumerate() {
            let field = |name: &str| format!("{root}[{i}].{name}");
            if !(0..=MAX_OBJECT_INDEX).contains(&m.index) {
                return Err(InputError::new(field("index"), format!("must be between 0 and {MAX_OBJECT_INDEX}, got {}", m.index)));
            }
            if let Some(j) = seen.insert(m.index, i) {
                return Err(InputError::new(field("index"), format!("{} is already the index of {root}[{j}]", m.index)));
            }
            if m.vertices.len() % 3 != 0 || m.triangles.len() % 3 != 0 {
                return Err(InputError::new(
                    field(if m.vertices.len() % 3 != 0 { "vertices" } else { "triangles" }),
                    "must have shape (N, 3)",
                ));
            }
            let n = m.vertices.len() / 3;
            if n == 0 {
                return Err(InputError::new(field("vertices"), "is empty"));
            }
            if m.triangles.is_empty() {
                return Err(InputError::new(field("triangles"), "is empty"));
            }
            if let Some(k) = m.vertices.iter().position(|v| !(v.is_finite() && (*v as f64).abs() <= MAX_EXTENT)) {
                let v = &m.vertices[3 * (k / 3)..3 * (k / 3) + 3];
                return Err(InputError::new(
                    format!("{}[{}]", field("vertices"), k / 3),
                    format!("must be finite and within ±{MAX_EXTENT:e} M, got {v:?}"),
                ));
            }
            if let Some(k) = m.triangles.iter().position(|&t| t as usize >= n) {
                let t = &m.triangles[3 * (k / 3)..3 * (k / 3) + 3];
                return Err(InputError::new(
                    format!("{}[{}]", field("triangles"), k / 3),
                    format!("vertex index {} out of range for {n} vertices (triangle {t:?})", m.triangles[k]),
                ));
            }
        }
        self.geometry = (!meshes.is_empty()).then(|| Geometry::new(meshes));
        Ok(())
    }

    /// A camera must sit inside the sky and outside every hole's capture
    /// sphere and horizon, and its motion must be possible there; this
    /// resolves the motion into the camera's observer.
    pub fn check_camera(&self, c: &mut Camera, root: &str) -> Result<()> {
        let field = format!("{root}.position");
        if (c.position - self.sky.center).length() >= self.sky.radius {
            return Err(InputError::new(field, format!("is outside the sky sphere (radius {})", self.sky.radius)));
        }
        for (i, h) in self.spacetime.holes.iter().enumerate() {
            let d = (c.position - h.position).length();
            if d <= h.capture_radius {
                return Err(InputError::new(
                    field,
                    format!("is inside the capture sphere of black_holes[{i}] (distance {d:.4} ≤ {})", h.capture_radius),
                ));
            }
            let r = crate::spacetime::kerr_term_local(h.mass, h.a, h.to_local(c.position)).r;
            if r <= h.horizon_radius() {
                return Err(InputError::new(field, format!("is inside the horizon of black_holes[{i}]")));
            }
        }
        c.observer = Observer::new(&self.spacetime, c.position, &c.motion, c.shift_light).map_err(|e| {
            let field = if e.key.is_empty() { format!("{root}.motion") } else { format!("{root}.motion.{}", e.key) };
            InputError::new(field, e.message)
        })?;
        Ok(())
    }
}
