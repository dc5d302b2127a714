//! Shading: how a ray's events become colour. Disk crossings are composited
//! front to back with the paper's emission–absorption rule, then the sky
//! behind. Every shader (classical, neural) and both samplers (full, lensing
//! map) composite through this one place, so they agree pixel for pixel.

use glam::DVec3;

use crate::camera::Camera;
use crate::disk::{keplerian_redshift, Compositor, PlaneFootprint};
use crate::geometry::HIT_BACKOFF;
use crate::observer::{doppler_shifted, Observer};
use crate::output::Pass;
use crate::scene::Scene;
use crate::sky::Footprint;
use crate::trace::{DiskCrossing, RayStatus};

/// What one camera ray contributes to the film.
#[derive(Clone, Copy, Debug)]
pub struct RaySample {
    pub rgb: [f32; 3],
    pub sky: [f32; 3],
    pub disk: [f32; 3],
    pub alpha: f32,
    /// The disks' transmittance in front of where the ray ends: of the sky
    /// (escaped, 1 − alpha) or of the surface met (status Hit); 0 where
    /// captured or failed.
    pub transmittance: f32,
    /// Unit exit direction (escaped), or the tangent at the surface met
    /// (status Hit: the direction of integration, into the surface).
    pub direction: [f32; 3],
    /// Exit point on the sky sphere, in M (escaped), or the origin of a ray
    /// to the surface met (status Hit: `HIT_BACKOFF` before the hit point
    /// along `direction`); zero otherwise.
    pub position: [f32; 3],
    /// The object met (status Hit), else −1.
    pub object: i32,
    /// Integrator steps and derivative evaluations (0 where the lensing map
    /// interpolated the sample).
    pub steps: u32,
    pub evaluations: u32,
    pub status: RayStatus,
}

impl RaySample {
    /// The mean colour of `samples` (rays inside one sample), as a sample
    /// with no geometry of its own: combined, disk, alpha and transmittance
    /// averaged, and the sky weighted by each ray's 1 − alpha (the share of
    /// the sky it lets through), so that disk + sky·(1 − alpha) = combined
    /// holds for the mean as it does for each ray.
    pub fn mean_colour(samples: &[RaySample]) -> RaySample {
        let mut mean = RaySample {
            rgb: [0.0; 3],
            sky: [0.0; 3],
            disk: [0.0; 3],
            alpha: 0.0,
            transmittance: 0.0,
            direction: [0.0; 3],
            position: [0.0; 3],
            object: -1,
            steps: 0,
            evaluations: 0,
            status: RayStatus::Failed,
        };
        let w = 1.0 / samples.len().max(1) as f32;
        let (mut through, mut sky_through, mut sky) = (0.0f32, [0.0f32; 3], [0.0f32; 3]);
        for s in samples {
            for i in 0..3 {
                mean.rgb[i] += w * s.rgb[i];
                mean.disk[i] += w * s.disk[i];
                sky[i] += w * s.sky[i];
                sky_through[i] += w * (1.0 - s.alpha) * s.sky[i];
            }
            mean.alpha += w * s.alpha;
            mean.transmittance += w * s.transmittance;
            through += w * (1.0 - s.alpha);
        }
        // Where nothing lets the sky through, the plain mean (what shows
        // behind opaque disks when they are taken away).
        mean.sky = if through > 0.0 { sky_through.map(|v| v / through) } else { sky };
        mean
    }

    /// Take `other`'s colours, keeping this sample's geometry (status, exit,
    /// object, counts): a refined sample shows the mean of the rays inside
    /// it where its geometry passes keep its own ray.
    pub fn take_colour(&mut self, other: &RaySample) {
        (self.rgb, self.sky, self.disk, self.alpha, self.transmittance) =
            (other.rgb, other.sky, other.disk, other.alpha, other.transmittance);
    }
}

/// Scene-wide shading state: the scene, the receiving observer, and which
/// parts of the colour the requested passes need.
///
/// Redshifts are computed for the camera at rest; a moving camera's
/// `observer` multiplies each ray's by its Doppler factor D
/// ([`Shading::doppler`], from the ray's direction at the camera), which the
/// callers pass in, since only they know that direction.
pub struct Shading<'a> {
    pub scene: &'a Scene,
    /// u^t of the receiving observer at rest at the camera (the normal
    /// observer's inside an ergoregion).
    pub observer_ut: f64,
    /// The moving camera's observer (None at rest).
    pub observer: Option<Observer>,
    pub need_sky: bool,
    pub need_disk: bool,
}

impl<'a> Shading<'a> {
    pub fn new(scene: &'a Scene, camera: &Camera, passes: &[Pass]) -> Self {
        let wants = |p: Pass| passes.contains(&p);
        let g_cam = scene.spacetime.metric(camera.position);
        Shading {
            scene,
            observer_ut: if g_cam[0][0] < 0.0 { 1.0 / (-g_cam[0][0]).sqrt() } else { 1.0 },
            observer: camera.observer.clone().filter(|o| o.shift_light),
            need_sky: wants(Pass::Combined) || wants(Pass::Sky),
            need_disk: wants(Pass::Combined) || wants(Pass::Disk) || wants(Pass::Alpha) || wants(Pass::Transmittance),
        }
    }

    /// The Doppler factor of the camera ray leaving along the coordinate
    /// direction `dir` (`Observer::doppler`; 1 at rest).
    pub fn doppler(&self, dir: DVec3) -> f64 {
        self.observer.as_ref().map_or(1.0, |o| o.doppler(dir))
    }

    /// The redshift g of a crossing, for the camera at rest (1 for a disk
    /// drawn without relativity).
    pub fn crossing_redshift(&self, c: &DiskCrossing) -> f64 {
        let d = &self.scene.disks[c.disk];
        if d.look.relativistic {
            let g = self.scene.spacetime.metric(c.position);
            keplerian_redshift(&self.scene.spacetime.holes[d.hole], &g, c.position, c.momentum, self.observer_ut)
        } else {
            1.0
        }
    }

    /// Composite one disk crossing (its covariant momentum sets the
    /// redshift) of a camera ray with Doppler factor `doppler`.
    pub fn add_crossing(&self, comp: &mut Compositor, c: &DiskCrossing, doppler: f64) {
        let (u, v) = self.scene.disks[c.disk].plane.plane_coords(c.position);
        self.add_emission(comp, c.disk, u, v, self.crossing_redshift(c), doppler, None);
    }

    /// Composite the emission of disk `disk` at in-plane coordinates (u, v)
    /// seen with redshift g (for the camera at rest) by a camera ray with
    /// Doppler factor `doppler`, which only a relativistic disk takes on;
    /// filtered over the sample's `footprint` on the disk when given.
    #[allow(clippy::too_many_arguments)]
    pub fn add_emission(
        &self,
        comp: &mut Compositor,
        disk: usize,
        u: f64,
        v: f64,
        redshift: f64,
        doppler: f64,
        footprint: Option<PlaneFootprint>,
    ) {
        let d = &self.scene.disks[disk];
        let redshift = if d.look.relativistic { redshift * doppler } else { redshift };
        let (colour, boost) = d.look.emission(&d.plane, u, v, redshift, footprint);
        if colour.iter().all(|v| v.is_finite()) && boost.is_finite() {
            comp.add_crossing(colour, boost);
        }
    }

    /// The sample of a ray that ended with `status` at `position` (the exit
    /// point for the sky, the point on the surface for a hit) travelling
    /// along `direction`, after its crossings; `object` is the surface's
    /// object for a hit (ignored otherwise); the sky is seen with Doppler
    /// factor `doppler`.
    #[allow(clippy::too_many_arguments)]
    pub fn finish(
        &self,
        comp: &Compositor,
        status: RayStatus,
        position: DVec3,
        direction: DVec3,
        object: i32,
        steps: u32,
        evaluations: u32,
        doppler: f64,
    ) -> RaySample {
        self.finish_footprint(comp, status, position, direction, object, steps, evaluations, None, doppler)
    }

    /// [`Shading::finish`] with the sky filtered over the sample's footprint
    /// ([`Footprint`], see [`crate::sky::Sky::radiance_footprint`]).
    #[allow(clippy::too_many_arguments)]
    pub fn finish_footprint(
        &self,
        comp: &Compositor,
        status: RayStatus,
        position: DVec3,
        direction: DVec3,
        object: i32,
        steps: u32,
        evaluations: u32,
        footprint: Option<Footprint>,
        doppler: f64,
    ) -> RaySample {
        let escaped = status == RayStatus::Sky;
        let sky = match footprint {
            _ if !escaped || !self.need_sky => [0.0; 3],
            Some(f) => self.scene.sky.radiance_footprint(position, f),
            None => self.scene.sky.radiance(position),
        };
        let sky = doppler_shifted(sky, doppler);
        let t = comp.transmittance;
        let mut s = RaySample {
            rgb: [0.0; 3],
            sky,
            disk: comp.emitted,
            alpha: if escaped { 1.0 - t } else { 1.0 },
            transmittance: if escaped || status == RayStatus::Hit { t } else { 0.0 },
            direction: [0.0; 3],
            position: [0.0; 3],
            object: -1,
            steps,
            evaluations,
            status,
        };
        for i in 0..3 {
            s.rgb[i] = comp.emitted[i] + t * sky[i];
        }
        if escaped {
            s.direction = [direction.x as f32, direction.y as f32, direction.z as f32];
            s.position = [position.x as f32, position.y as f32, position.z as f32];
        }
        // The core has no materials: a surface hides the background, and what
        // the pixel shows of it is a renderer's (Cycles') business, started at
        // `position` along `direction`; the disks in front are composited.
        if status == RayStatus::Hit {
            let origin = position - HIT_BACKOFF * direction;
            s.direction = [direction.x as f32, direction.y as f32, direction.z as f32];
            s.position = [origin.x as f32, origin.y as f32, origin.z as f32];
            s.object = object;
        }
        s
    }
}
