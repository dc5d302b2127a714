//! Training rays per region, integrated by the core and sampled along τ.
//!
//! Start distributions follow the paper (near: anywhere inside the ball and
//! on its boundary heading in; far: anywhere in the far region and on a shell
//! just outside each ball heading out), with more weight where the renderer
//! actually starts segments: the region boundaries. Targets are the position
//! x(τ) and the finite-difference chord (x(τ + ε) − x(τ))/ε the renderer
//! uses, so training and rendering measure velocity the same way.

use std::sync::atomic::{AtomicBool, AtomicUsize};

use glam::DVec3;
use gravlensx_core::parallel;
use gravlensx_core::scene::Scene;
use gravlensx_core::spacetime::Spacetime;
use gravlensx_core::trace::{Method, RayStatus, TraceSettings, Tracer};

use crate::config::{FieldConfig, Generator};
use crate::layout::{Layout, Region};
use crate::rng::Rng;

/// Samples of one region: per ray a start (p, d) and S samples (τ, x, v).
#[derive(Clone, Debug, Default)]
pub struct RegionData {
    pub rays: usize,
    pub samples: usize,
    /// (rays, 6): p then d.
    pub starts: Vec<f32>,
    /// (rays, S).
    pub taus: Vec<f32>,
    /// (rays, S, 3).
    pub positions: Vec<f32>,
    /// (rays, S, 3).
    pub velocities: Vec<f32>,
}

/// The bare tracer that ends training rays where the region's data ends.
struct RegionTracer {
    spacetime: Spacetime,
    sky_center: DVec3,
    sky_radius: f64,
    settings: TraceSettings,
}

impl RegionTracer {
    fn new(scene: &Scene, layout: &Layout, cfg: &FieldConfig, region: Region) -> RegionTracer {
        let mut settings = match cfg.generator {
            Generator::Adaptive => TraceSettings::new(Method::Adaptive),
            Generator::Euler => TraceSettings::new(Method::Euler),
        };
        settings.tolerance = cfg.tolerance;
        // Training targets are traced once, at the tolerance asked for on
        // every leg, in and out: the networks learn their errors.
        settings.outbound_slack = 1.0;
        settings.inbound_slack = 1.0;
        // ...and followed to their capture spheres, the far region's at its
        // near balls: the networks learn where rays stop.
        settings.certain_capture = false;
        let mut spacetime = scene.spacetime.clone();
        match region {
            Region::Near(k) => {
                RegionTracer { spacetime, sky_center: layout.center(k), sky_radius: layout.near[k].radius + cfg.near_run_out, settings }
            }
            Region::Far => {
                // Far rays stop a little inside each near ball (the paper's 18 of 20).
                for (h, n) in spacetime.holes.iter_mut().zip(&layout.near) {
                    h.capture_radius = n.radius - cfg.far_run_in;
                }
                RegionTracer {
                    spacetime,
                    sky_center: DVec3::from_array(layout.sky_center),
                    sky_radius: layout.sky_radius + cfg.far_run_in,
                    settings,
                }
            }
        }
    }
    fn tracer(&self) -> Tracer<'_> {
        Tracer::to_sphere(&self.spacetime, self.sky_center, self.sky_radius, &[], self.settings)
    }
}

/// A unit direction making angle α with `axis` (sin α = s), random about it.
fn direction_at(axis: DVec3, sin_alpha: f64, rng: &mut Rng) -> DVec3 {
    let (u, v) = axis.any_orthonormal_pair();
    let phi = std::f64::consts::TAU * rng.uniform();
    let s = sin_alpha.clamp(0.0, 1.0);
    (axis * (1.0 - s * s).sqrt() + (u * phi.cos() + v * phi.sin()) * s).normalize()
}

/// The start of training ray `index` of `region`.
pub fn start_of(layout: &Layout, cfg: &FieldConfig, region: Region, rng: &mut Rng, capture: &[f64]) -> (DVec3, DVec3) {
    match region {
        Region::Near(k) => {
            let c = layout.center(k);
            let r = layout.near[k].radius;
            if rng.uniform() < cfg.boundary_share {
                // On the far field's boundary heading in: impact parameters
                // half uniform (more rays near the hole), half isotropic flux,
                // and optionally a share aimed at the photon orbits.
                let n = rng.unit_vector();
                let r0 = r - layout.margin;
                let u = rng.uniform();
                let m = layout.near[k].mass;
                let b = if cfg.critical_share > 0.0 && rng.uniform() < cfg.critical_share {
                    (m * (1.5 + 6.5 * u)).min(r0)
                } else if rng.uniform() < 0.5 {
                    r0 * u
                } else {
                    r0 * u.sqrt()
                };
                (c + n * r0, direction_at(-n, b / r0, rng))
            } else {
                let r_min = (0.4 * r).max(2.0 * capture[k]);
                let u = rng.uniform();
                let rad = (r_min.powi(3) + u * (r.powi(3) - r_min.powi(3))).cbrt();
                (c + rng.unit_vector() * rad, rng.unit_vector())
            }
        }
        Region::Far => {
            let sky_c = DVec3::from_array(layout.sky_center);
            let anywhere = |rng: &mut Rng| loop {
                let p = sky_c + rng.unit_vector() * layout.sky_radius * rng.uniform().cbrt();
                if layout.region_of(p) == Region::Far && layout.past_boundary(Region::Far, p, None) < 0.0 {
                    return p;
                }
            };
            if cfg.far_aimed_share > 0.0 && !layout.near.is_empty() && rng.uniform() < cfg.far_aimed_share {
                // Aimed at a point near a hole, as camera rays are.
                let k = (rng.uniform() * layout.near.len() as f64) as usize % layout.near.len();
                let reach = 2.5 * layout.near[k].radius * rng.uniform().cbrt();
                let target = layout.center(k) + rng.unit_vector() * reach;
                let p = anywhere(rng);
                let d = (target - p).normalize_or_zero();
                return (p, if d == DVec3::ZERO { rng.unit_vector() } else { d });
            }
            if rng.uniform() < 0.5 && !layout.near.is_empty() {
                // Leaving a near ball: on its far-side boundary, heading out.
                let k = (rng.uniform() * layout.near.len() as f64) as usize % layout.near.len();
                let n = rng.unit_vector();
                let mut d = rng.unit_vector();
                if d.dot(n) < 0.0 {
                    d = -d;
                }
                (layout.center(k) + n * (layout.near[k].radius + layout.margin), d)
            } else {
                // Anywhere in the far region.
                let p = anywhere(rng);
                (p, rng.unit_vector())
            }
        }
    }
}

/// One training ray: start (p, d) as 6 floats, and per sample τ, position
/// (3 floats) and velocity (3 floats).
type RaySamples = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);

/// Generate `rays` training rays for `region` (stream `stream` of the seed).
/// Returns None if cancelled. `done` counts finished rays.
#[allow(clippy::too_many_arguments)]
pub fn generate(
    scene: &Scene,
    layout: &Layout,
    cfg: &FieldConfig,
    region: Region,
    rays: usize,
    stream: u64,
    done: &AtomicUsize,
    cancel: &AtomicBool,
) -> Option<RegionData> {
    let rt = RegionTracer::new(scene, layout, cfg, region);
    let tracer = rt.tracer();
    let capture: Vec<f64> = scene.spacetime.holes.iter().map(|h| h.exclusion_radius()).collect();
    let s = cfg.samples_per_ray;
    let eps = cfg.fd_step;
    let tau_max = match region {
        Region::Near(k) => cfg.near_tau_max * layout.near[k].radius,
        Region::Far => 0.0,
    };
    let one = |i: usize| -> Option<RaySamples> {
        let mut rng = Rng::new(cfg.seed, stream, i as u64);
        let (p, d) = start_of(layout, cfg, region, &mut rng, &capture);
        let end = tracer.trace(p, d, &mut |_| {});
        if end.status == RayStatus::Failed || end.path_length <= 2.0 * eps {
            return None;
        }
        let captured = end.status == RayStatus::Captured && matches!(region, Region::Near(_));
        let on_ray = end.path_length - eps;
        let mut taus: Vec<f64> = (0..s)
            .map(|j| {
                // Captured near rays also learn to stay put after capture.
                if captured && j % 5 == 4 && tau_max > end.path_length {
                    end.path_length + rng.uniform() * (tau_max - end.path_length)
                } else {
                    rng.uniform() * on_ray
                }
            })
            .collect();
        taus.sort_by(f64::total_cmp);
        let mut query: Vec<f64> = taus.iter().flat_map(|&t| [t, t + eps]).filter(|&t| t <= on_ray + eps).collect();
        query.sort_by(f64::total_cmp);
        let (_, states) = tracer.sample_path(p, d, &query);
        let lookup = |t: f64| -> Option<DVec3> {
            let i = query.partition_point(|&q| q < t);
            states.get(i).copied().flatten().map(|(x, _)| x)
        };
        let (mut tv, mut xv, mut vv) = (Vec::with_capacity(s), Vec::with_capacity(3 * s), Vec::with_capacity(3 * s));
        for &t in &taus {
            let (x, v) = if t > on_ray {
                (end.position, DVec3::ZERO)
            } else {
                let (Some(x0), Some(x1)) = (lookup(t), lookup(t + eps)) else { return None };
                (x0, (x1 - x0) / eps)
            };
            tv.push(t as f32);
            xv.extend_from_slice(&x.as_vec3().to_array());
            vv.extend_from_slice(&v.as_vec3().to_array());
        }
        let start = vec![p.x as f32, p.y as f32, p.z as f32, d.x as f32, d.y as f32, d.z as f32];
        Some((start, tv, xv, vv))
    };
    let out = parallel::map_indexed(rays, done, cancel, one).ok()?;
    let mut data = RegionData { samples: s, ..Default::default() };
    for (start, t, x, v) in out.into_iter().flatten() {
        data.starts.extend(start);
        data.taus.extend(t);
        data.positions.extend(x);
        data.velocities.extend(v);
        data.rays += 1;
    }
    Some(data)
}
