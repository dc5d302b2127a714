//! Whether a neural prediction can be trusted, ray by ray (the paper has no
//! such estimate). Three physics checks, each cheap next to the network:
//!
//! - conservation: inside a near field the photon's constants about that
//!   hole, ξ = L_z/E and Carter's η = Q/E², would be conserved but for the
//!   other holes' pull, which moves them by about 2 M across a near ball of
//!   the three-hole scene (median; 0.5 M on two holes). The predicted exit
//!   state must carry the entry's constants plus that pull, integrated
//!   along the network's own coarse samples of the segment (`pull_along`);
//!   what is left on exact rays is about 0.005 M, so the check flags the
//!   network's errors, not the physics.
//!   The check flags; it does not turn the exit direction onto the entry's
//!   constants: the networks' direction errors go with their exit-point
//!   errors, and turning the direction alone lowered the fields-alone image
//!   from 25.07 to 24.29 dB (two holes, `fast`; 24.42 turning only the
//!   rays the check flags);
//! - speed: τ is Euclidean path length, so the finite-difference velocity of
//!   the predicted path must have unit length;
//! - the critical curve: rays entering a near field close to the shadow's
//!   edge wind about the photon orbits, where the exit direction changes
//!   without bound with the entry; no smooth network resolves them; and a
//!   predicted capture must be one the entry constants allow.
//!
//! - flow consistency (applied by the shader): a network restarted from its
//!   own mid-segment state must reach the exit it predicted in one go. An
//!   error in the deflection angle within the ray's plane keeps ξ and η (the
//!   exit impact parameter is unchanged), so the conservation check cannot
//!   see it, and near fields in the hole frame make most of their errors of
//!   that kind; two predictions of the same exit from different inputs
//!   disagree about it. Errors the network makes the same way from both
//!   inputs stay unseen;
//! - spot checks (with fallback, by the shader): the trusted rays of each
//!   tile of the image (`spot_spacing` pixels on a side) are represented by
//!   the one nearest its centre, traced classically; its exit error on the
//!   sky and on the disks is measured in pixels of the view. A ray is
//!   trusted only if the spots of the tiles around it (the four whose
//!   centres bracket it) see what it sees (status, disks crossed) and their
//!   errors agree within `spot_tolerance` pixels; its sky exit is then
//!   corrected by their interpolated error. Errors of the fields are smooth
//!   across the image except at shadow, ring and disk edges, and there
//!   neighbouring spots disagree with the network or with each other.
//!
//! A ray failing any check is traced classically (the fallback), so a
//! rendered pixel with fallback is the classical pixel or the trusted neural one.

use glam::DVec3;
use gravlensx_core::camera::{Camera, Projection};
use gravlensx_core::geodesic;
use gravlensx_core::scene::{InputError, Scene};
use gravlensx_core::shader::RayRecord;
use gravlensx_core::sky::direction_to_equirect;
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use gravlensx_core::trace::RayStatus;

#[derive(Clone, Copy, Debug)]
pub struct TrustSettings {
    /// Largest change of ξ or √η across a near field, in units of the hole's mass.
    pub invariant_tolerance: f64,
    /// Largest |speed − 1| of the predicted path.
    pub speed_tolerance: f64,
    /// Rays whose radial potential minimum is within this of zero are near-critical.
    pub critical_band: f64,
    /// Largest flow-consistency drift of a segment's exit, radians on the sky.
    pub flow_tolerance: f64,
    /// Largest disagreement of neighbouring spot checks' sky-exit errors,
    /// and largest disk-hit error of a spot, in pixels of the view
    /// (infinite: no spot checks).
    pub spot_tolerance: f64,
    /// Side of a spot check's image tile, in pixels of the view (≥ 1; one
    /// spot per tile).
    pub spot_spacing: f64,
}

impl Default for TrustSettings {
    fn default() -> Self {
        TrustSettings {
            invariant_tolerance: 0.25,
            speed_tolerance: 0.03,
            critical_band: 0.03,
            flow_tolerance: 0.02,
            spot_tolerance: 1.0,
            spot_spacing: 4.0,
        }
    }
}

impl TrustSettings {
    /// The named settings: `strict` (the default) keeps a pixel's exit within
    /// about one pixel of the classical ray's wherever it trusts one; `lean`
    /// trusts more rays for less accuracy (no conservation check, spots may
    /// disagree by 2 px), for devices where a flagged ray costs more than
    /// its network samples (benchmarks/neural.md compares the two).
    pub const PRESETS: [&'static str; 2] = ["strict", "lean"];

    /// The settings named `name` (one of `PRESETS`), refused as `trust.preset`.
    pub fn preset(name: &str) -> Result<TrustSettings, InputError> {
        match name {
            "strict" => Ok(TrustSettings::default()),
            "lean" => Ok(TrustSettings { invariant_tolerance: f64::INFINITY, spot_tolerance: 2.0, ..TrustSettings::default() }),
            _ => Err(InputError::new("trust.preset", format!("unknown preset {name:?}; known: {}", Self::PRESETS.join(", ")))),
        }
    }

    /// The thresholds' names, as Python and the add-on spell them, in `values()` order.
    pub const KEYS: [&'static str; 6] =
        ["invariant_tolerance", "speed_tolerance", "critical_band", "flow_tolerance", "spot_tolerance", "spot_spacing"];

    pub fn values(&self) -> [f64; 6] {
        [self.invariant_tolerance, self.speed_tolerance, self.critical_band, self.flow_tolerance, self.spot_tolerance, self.spot_spacing]
    }

    /// These settings with some thresholds replaced by name; an unknown name
    /// or a value that is not finite and ≥ 0 is refused as `trust.<name>`.
    pub fn with(mut self, overrides: &[(String, f64)]) -> Result<TrustSettings, InputError> {
        for (name, v) in overrides {
            let field = format!("trust.{name}");
            let slot = match name.as_str() {
                "invariant_tolerance" => &mut self.invariant_tolerance,
                "speed_tolerance" => &mut self.speed_tolerance,
                "critical_band" => &mut self.critical_band,
                "flow_tolerance" => &mut self.flow_tolerance,
                "spot_tolerance" => &mut self.spot_tolerance,
                "spot_spacing" => {
                    if !(v.is_finite() && *v >= 1.0) {
                        return Err(InputError::new(field, format!("must be a finite number of pixels ≥ 1, got {v}")));
                    }
                    &mut self.spot_spacing
                }
                _ => return Err(InputError::new(field, format!("unknown threshold; known: {}", Self::KEYS.join(", ")))),
            };
            // Infinite turns a check off (spot checks; the others never flag then).
            if v.is_nan() || *v < 0.0 {
                return Err(InputError::new(field, format!("must be a number ≥ 0 (inf: off), got {v}")));
            }
            *slot = *v;
        }
        Ok(self)
    }
}

/// (ξ, η) of the photon moving along `dir` at `x`, about `hole`.
pub fn photon_constants(st: &Spacetime, hole: &KerrHole, x: DVec3, dir: DVec3) -> Option<(f64, f64)> {
    let g = st.metric(x);
    let p = gravlensx_core::metric::null_momentum(&g, dir)?;
    let (xi, eta) = geodesic::kerr_constants(hole, x, p);
    (xi.is_finite() && eta.is_finite()).then_some((xi, eta))
}

/// How fast (ξ, η) about `hole` change per unit path length τ for the
/// photon at `x` moving along `dir`, under the scene's whole metric: zero
/// for a lone hole, the other holes' pull otherwise. A central difference
/// of `kerr_constants` along the Hamiltonian flow (x, p) → (x + h v, p + h ṗ).
pub fn constants_rate(st: &Spacetime, hole: &KerrHole, x: DVec3, dir: DVec3) -> Option<(f64, f64)> {
    let p = gravlensx_core::metric::null_momentum(&st.metric(x), dir)?;
    let flow = st.phase_derivative(x, p, false);
    let v = DVec3::new(flow.v[1], flow.v[2], flow.v[3]);
    // dτ/dλ: the ray's Euclidean speed along its own direction.
    let speed = v.dot(dir.normalize());
    if !(speed.is_finite() && speed.abs() > 0.0) {
        return None;
    }
    // A step of 1e-3 M in τ: round-off of η (≲ 10³ M²) stays ~1e-10.
    let h = 1e-3 / speed;
    let at = |s: f64| {
        let q = [p[0], p[1] + s * flow.dp.x, p[2] + s * flow.dp.y, p[3] + s * flow.dp.z];
        geodesic::kerr_constants(hole, x + v * s, q)
    };
    let (a, b) = (at(h), at(-h));
    let rate = ((a.0 - b.0) / 2e-3, (a.1 - b.1) / 2e-3);
    (rate.0.is_finite() && rate.1.is_finite()).then_some(rate)
}

/// What the other holes' pull does to (ξ, η) about `hole` along a path
/// given by positions at path lengths (τ, x), from the start (direction
/// `start_dir`) to the end (`end_dir`): `constants_rate` integrated by the
/// trapezoid rule, the directions between the ends from the positions (the
/// derivative of the parabola through each point and its neighbours). On
/// camera rays through the near balls of the three-hole scene, with the
/// shader's six coarse samples, it leaves 0.004 M of a drift of 2.1 M
/// (medians; `drift_tracks_the_other_holes_pull`). None where a rate is not finite.
pub fn pull_along(st: &Spacetime, hole: &KerrHole, path: &[(f64, DVec3)], start_dir: DVec3, end_dir: DVec3) -> Option<(f64, f64)> {
    let m = path.len();
    if m < 2 || path.iter().any(|(t, x)| !(t.is_finite() && x.is_finite())) {
        return None;
    }
    let direction = |j: usize| -> DVec3 {
        if j == 0 {
            return start_dir;
        }
        if j == m - 1 {
            return end_dir;
        }
        let ((t0, x0), (t1, x1), (t2, x2)) = (path[j - 1], path[j], path[j + 1]);
        let (h0, h1) = (t1 - t0, t2 - t1);
        ((x2 - x1) * (h0 / (h1 * (h0 + h1))) + (x1 - x0) * (h1 / (h0 * (h0 + h1)))).normalize_or_zero()
    };
    let rates = path.iter().enumerate().map(|(j, &(_, x))| constants_rate(st, hole, x, direction(j))).collect::<Option<Vec<_>>>()?;
    let mut sum = (0.0, 0.0);
    for j in 1..m {
        let h = path[j].0 - path[j - 1].0;
        sum.0 += 0.5 * h * (rates[j - 1].0 + rates[j].0);
        sum.1 += 0.5 * h * (rates[j - 1].1 + rates[j].1);
    }
    Some(sum)
}

/// Change of the constants between two states, as an impact-parameter-like
/// length in units of the hole's mass.
pub fn constants_drift(hole: &KerrHole, a: (f64, f64), b: (f64, f64)) -> f64 {
    let root = |eta: f64| eta.signum() * eta.abs().sqrt();
    ((a.0 - b.0).abs().max((root(a.1) - root(b.1)).abs())) / hole.mass
}

/// True where a ray with constants (ξ, η) about `hole` is near its critical curve.
pub fn near_critical(hole: &KerrHole, c: (f64, f64), band: f64) -> bool {
    geodesic::critical_curve_distance(hole.mass, hole.a, c.0, c.1).abs() < band
}

/// Whether a lone hole could capture a ray with constants (ξ, η): its radial
/// potential stays positive down to the horizon (distance ≥ 0; the
/// near-critical band is flagged by `near_critical` anyway).
pub fn may_be_captured(hole: &KerrHole, c: (f64, f64)) -> bool {
    geodesic::critical_curve_distance(hole.mass, hole.a, c.0, c.1) >= 0.0
}

/// Where the camera sees the direction `d`: (column, row) in pixels of the
/// view, fractional, pixel centres at +0.5 (the inverse of
/// `Camera::direction`); None behind a pinhole.
pub fn image_point(cam: &Camera, d: DVec3) -> Option<(f64, f64)> {
    let l = cam.rotation.transpose() * d;
    let (fx, fy) = match cam.projection {
        Projection::Pinhole { half_width, half_height, shift_x, shift_y } => {
            if l.z >= 0.0 {
                return None;
            }
            let span = 2.0 * half_width.max(half_height);
            let (x, y) = (l.x / -l.z - shift_x * span, l.y / -l.z - shift_y * span);
            (0.5 * (x / half_width + 1.0), 0.5 * (1.0 - y / half_height))
        }
        Projection::Equirectangular => direction_to_equirect(l.normalize_or_zero()),
    };
    (fx.is_finite() && fy.is_finite()).then_some((fx * cam.width as f64, fy * cam.height as f64))
}

/// The angle a pixel of the view subtends at the image point (x, y) (the
/// larger of its two sides, radians).
pub fn pixel_angle(cam: &Camera, x: f64, y: f64) -> f64 {
    let (w, h) = (cam.width as f64, cam.height as f64);
    let a = cam.direction(x / w, y / h);
    a.angle_between(cam.direction((x + 1.0) / w, y / h)).max(a.angle_between(cam.direction(x / w, (y + 1.0) / h)))
}

/// A neural record's error against the classical one, in pixels of a view
/// whose pixel subtends `pixel` radians: (the sky exit's angle about the
/// sky's centre, the largest disk hit's offset in its plane over a pixel's
/// footprint at the disk's distance from `origin`). Both infinite where the
/// status differs, either failed, or they cross the disks' annuli
/// differently (or NaN); the sky's zero where both are captured.
pub fn spot_error(scene: &Scene, origin: DVec3, pixel: f64, neural: &RayRecord, classical: &RayRecord) -> (f64, f64) {
    const OFF: (f64, f64) = (f64::INFINITY, f64::INFINITY);
    let sky = match (neural.status, classical.status) {
        (RayStatus::Sky, RayStatus::Sky) => {
            let c = scene.sky.center;
            (neural.exit_point - c).angle_between(classical.exit_point - c) / pixel
        }
        (RayStatus::Captured, RayStatus::Captured) => 0.0,
        _ => return OFF,
    };
    let (a, b) = (annulus_hits(scene, neural), annulus_hits(scene, classical));
    if a.len() != b.len() {
        return OFF;
    }
    let mut disk: f64 = 0.0;
    for ((da, ua), (db, ub)) in a.iter().zip(&b) {
        if da != db {
            return OFF;
        }
        let footprint = pixel * (scene.disks[*da as usize].plane.center - origin).length();
        disk = disk.max((ua[0] - ub[0]).hypot(ua[1] - ub[1]) / footprint);
    }
    if sky.is_nan() || disk.is_nan() {
        OFF
    } else {
        (sky, disk)
    }
}

/// The crossings of a record that land on a disk's annulus (the ones that
/// shine): (disk, in-plane coordinates), in order along the ray.
pub fn annulus_hits(scene: &Scene, rec: &RayRecord) -> Vec<(u32, [f64; 2])> {
    rec.hits.iter().filter(|h| scene.disks[h.disk as usize].plane.annulus_contains(h.uv)).map(|h| (h.disk, h.uv)).collect()
}

/// What a ray sees, coarsely: its status and the disks whose annuli it
/// crosses, in order. Rays whose spots see otherwise lie across a shadow's
/// or a disk's edge from them.
pub fn signature(scene: &Scene, rec: &RayRecord) -> (RayStatus, Vec<u32>) {
    (rec.status, annulus_hits(scene, rec).into_iter().map(|h| h.0).collect())
}

/// A tile of the spot-check lattice: (column, row) of tiles.
pub type Tile = (i64, i64);

/// The tile side for a batch: `spacing` pixels where the batch covers its
/// part of the image densely, wider where its rays are sparser (the lensing
/// map's lattice), so that a tile holds about `spacing`² rays either way.
pub fn batch_spacing(points: &[(f64, f64)], spacing: f64) -> f64 {
    if points.is_empty() {
        return spacing;
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in points {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let per_ray = (x1 - x0 + 1.0) * (y1 - y0 + 1.0) / points.len() as f64;
    spacing * per_ray.max(1.0).sqrt()
}

/// The tile holding the image point (x, y).
pub fn tile_of(x: f64, y: f64, spacing: f64) -> Tile {
    ((x / spacing).floor() as i64, (y / spacing).floor() as i64)
}

/// A ray placed in the view: its index in the batch and its image point.
pub type Placed = (usize, (f64, f64));

/// The spot of each tile: of the placed rays, the one nearest the tile's centre.
pub fn tile_spots(points: &[Placed], spacing: f64) -> std::collections::HashMap<Tile, Placed> {
    let mut best: std::collections::HashMap<Tile, (f64, Placed)> = std::collections::HashMap::new();
    for &(i, (x, y)) in points {
        let t = tile_of(x, y, spacing);
        let c = ((t.0 as f64 + 0.5) * spacing, (t.1 as f64 + 0.5) * spacing);
        let d = (x - c.0).powi(2) + (y - c.1).powi(2);
        let e = best.entry(t).or_insert((f64::INFINITY, (i, (x, y))));
        if d < e.0 {
            *e = (d, (i, (x, y)));
        }
    }
    best.into_iter().map(|(t, (_, spot))| (t, spot)).collect()
}

/// The tiles whose spots vouch for a ray at (x, y): the 2×2 whose centres
/// bracket it (its own among them).
pub fn bracketing_tiles(x: f64, y: f64, spacing: f64) -> [Tile; 4] {
    let (i, j) = ((x / spacing - 0.5).floor() as i64, (y / spacing - 0.5).floor() as i64);
    [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)]
}

/// The rotation (axis times angle) about the sky's centre that takes a
/// neural sky exit to the classical one; None unless both reached the sky.
pub fn exit_rotation(sky_center: DVec3, neural: &RayRecord, classical: &RayRecord) -> Option<DVec3> {
    if neural.status != RayStatus::Sky || classical.status != RayStatus::Sky {
        return None;
    }
    let (a, b) = ((neural.exit_point - sky_center).normalize_or_zero(), (classical.exit_point - sky_center).normalize_or_zero());
    let axis = a.cross(b);
    let r = axis.normalize_or_zero() * a.angle_between(b);
    r.is_finite().then_some(r)
}

/// Bilinear weights of the four `bracketing_tiles` of (x, y), in their order.
pub fn bracketing_weights(x: f64, y: f64, spacing: f64) -> [f64; 4] {
    let (u, v) = (x / spacing - 0.5, y / spacing - 0.5);
    let (u, v) = (u - u.floor(), v - v.floor());
    [(1.0 - u) * (1.0 - v), u * (1.0 - v), (1.0 - u) * v, u * v]
}

/// A sky exit turned by the rotation `r` (axis times angle) about the sky's centre.
pub fn rotate_exit(rec: &mut RayRecord, sky_center: DVec3, r: DVec3) {
    let q = glam::DQuat::from_scaled_axis(r);
    rec.exit_point = sky_center + q * (rec.exit_point - sky_center);
    rec.direction = q * rec.direction;
}
