//! Ray shaders turn camera directions into what the film needs. The classical
//! shader integrates every ray with the tracer; neural fields (their own
//! crate) are another. A shader serves the two samplers:
//! - [`RayShader::shade_rays`]: finished samples, for the full sampler;
//! - [`LensShader::lens_records`]: the ray's geometry alone (status, exit
//!   point and direction, every disk-plane crossing), which the lensing map
//!   interpolates between traced rays and then shades with [`Shading`].

use glam::DVec3;

use crate::camera::Camera;
use crate::disk::{Compositor, DiskPlane, PlaneFootprint};
use crate::output::Pass;
use crate::scene::Scene;
use crate::shading::{RaySample, Shading};
use crate::sky::Footprint;
use crate::trace::{RayStatus, TraceSettings, Tracer};

/// Turns camera rays into samples.
pub trait RayShader: Sync {
    /// Shade the camera rays leaving the camera along the unit directions `dirs`.
    fn shade_rays(&self, dirs: &[DVec3]) -> Vec<RaySample>;
    /// Rays the shader wants per call (the samplers group rays to reach it).
    fn preferred_batch(&self) -> usize {
        1
    }
}

/// One crossing of a disk's plane near its annulus.
#[derive(Clone, Copy, Debug)]
pub struct PlaneHit {
    pub disk: u32,
    /// In-plane coordinates (u, v) relative to the disk's centre, in M.
    pub uv: [f64; 2],
    /// Redshift g there (1 for disks drawn without relativity).
    pub redshift: f64,
}

/// A camera ray's geometry: everything the film needs, before colour.
#[derive(Clone, Debug)]
pub struct RayRecord {
    pub status: RayStatus,
    /// Sky: the exit point on the sky sphere. Hit: the point on the surface.
    /// Captured or failed: where it stopped.
    pub exit_point: DVec3,
    /// Unit exit direction (Sky), the tangent at the surface (Hit: the
    /// direction of integration), else zero.
    pub direction: DVec3,
    /// Captured: the hole nearest to where the ray stopped (which shadow it
    /// is in). Hit: the object's index. Else 0.
    pub hole: u32,
    /// Every crossing of a disk plane, in order along the ray.
    pub hits: Vec<PlaneHit>,
    pub steps: u32,
    pub evaluations: u32,
    /// Traced by a shader's classical fallback because its own method was
    /// not trusted for this ray (the neural shader's flagged rays).
    pub fallback: bool,
    /// The path's angular clearance from every object but the one it met
    /// (`trace::RayEnd::clearance`); infinite without geometry.
    pub clearance: f64,
    /// The path's closest approach to a hole, in its masses
    /// (`trace::RayEnd::approach`); 0 where not measured.
    pub approach: f64,
}

/// A shader that can serve the lensing map.
pub trait LensShader: RayShader {
    /// The geometry of the rays along `dirs`.
    fn lens_records(&self, dirs: &[DVec3]) -> Vec<RayRecord>;
    /// `lens_records` for rays that refine map cells: `fallback_around[k]`
    /// says every corner of ray k's cell was a `fallback` record. A shader
    /// with a fallback may trace those rays with it at once, instead of
    /// spending its own method on rays it would most likely distrust too.
    fn lens_records_refining(&self, dirs: &[DVec3], fallback_around: &[bool]) -> Vec<RayRecord> {
        let _ = fallback_around;
        self.lens_records(dirs)
    }
    /// `lens_records_refining` for rays inside a sample, which only colour
    /// it (each a fraction of one pixel; the sample's status and geometry
    /// stay its own ray's): a shader may integrate them with its tolerance
    /// loosened by `slack`.
    fn lens_records_within(&self, dirs: &[DVec3], fallback_around: &[bool], slack: f64) -> Vec<RayRecord> {
        let _ = slack;
        self.lens_records_refining(dirs, fallback_around)
    }
    /// How records become colour.
    fn shading(&self) -> &Shading<'_>;
}

impl Shading<'_> {
    /// The sample of a ray with geometry `rec` (traced or interpolated),
    /// the sky filtered over `footprint` when given ([`Shading::finish_footprint`])
    /// and its disk crossings over theirs (`disk_footprints[k]` for
    /// `rec.hits[k]`; point sampled where missing), seen by the camera with
    /// Doppler factor `doppler` ([`Shading::doppler`]).
    pub fn shade_record(
        &self,
        rec: &RayRecord,
        footprint: Option<Footprint>,
        disk_footprints: &[Option<PlaneFootprint>],
        doppler: f64,
    ) -> RaySample {
        let mut comp = Compositor::default();
        if self.need_disk {
            for (k, h) in rec.hits.iter().enumerate() {
                if self.scene.disks[h.disk as usize].plane.annulus_contains(h.uv) {
                    let footprint = disk_footprints.get(k).copied().flatten();
                    self.add_emission(&mut comp, h.disk as usize, h.uv[0], h.uv[1], h.redshift, doppler, footprint);
                }
            }
        }
        let object = if rec.status == RayStatus::Hit { rec.hole as i32 } else { -1 };
        self.finish_footprint(&comp, rec.status, rec.exit_point, rec.direction, object, rec.steps, rec.evaluations, footprint, doppler)
    }
}

/// The classical shader: every ray integrated by the tracer.
pub struct ClassicalShader<'a> {
    pub shading: Shading<'a>,
    pub origin: DVec3,
    /// The disks' planes when a pass needs disks (none otherwise).
    pub planes: Vec<DiskPlane>,
    settings: TraceSettings,
}

impl<'a> ClassicalShader<'a> {
    pub fn new(scene: &'a Scene, camera: &Camera, passes: &[Pass], settings: TraceSettings) -> Self {
        let shading = Shading::new(scene, camera, passes);
        let planes = if shading.need_disk { scene.disks.iter().map(|d| d.plane.clone()).collect() } else { Vec::new() };
        ClassicalShader { shading, origin: camera.position, planes, settings }
    }

    fn tracer(&self, settings: TraceSettings) -> Tracer<'_> {
        let scene = self.shading.scene;
        Tracer::new(&scene.spacetime, &scene.sky, &self.planes, settings).with_geometry(scene.geometry.as_ref())
    }

    /// The records of the rays along `dirs`, traced with `settings`.
    fn records(&self, dirs: &[DVec3], settings: TraceSettings) -> Vec<RayRecord> {
        let mut hits: Vec<Vec<PlaneHit>> = vec![Vec::new(); dirs.len()];
        let ends = self.tracer(settings).trace_rays_plane_crossings(&self.rays(dirs), &mut |i, c| {
            // The tracer reports only crossings in the window the map records.
            let (u, v) = self.planes[c.disk].plane_coords(c.position);
            hits[i].push(PlaneHit { disk: c.disk as u32, uv: [u, v], redshift: self.shading.crossing_redshift(c) });
        });
        let st = &self.shading.scene.spacetime;
        ends.iter()
            .zip(hits)
            .map(|(end, hits)| RayRecord {
                status: end.status,
                exit_point: end.position,
                direction: end.direction,
                // Only a captured ray's shadow and a hit's object need naming;
                // the map compares them for those alone.
                hole: match end.status {
                    RayStatus::Captured => st.nearest_hole(end.position).1 as u32,
                    RayStatus::Hit => end.object as u32,
                    _ => 0,
                },
                hits,
                steps: end.steps,
                evaluations: end.evaluations,
                fallback: false,
                clearance: end.clearance,
                approach: end.approach,
            })
            .collect()
    }

    /// Trace and shade one camera ray.
    pub fn shade(&self, dir: DVec3) -> RaySample {
        self.shade_rays(&[dir]).remove(0)
    }

    /// Trace one camera ray's geometry, with every disk-plane crossing.
    pub fn record(&self, dir: DVec3) -> RayRecord {
        self.lens_records(&[dir]).remove(0)
    }

    fn rays(&self, dirs: &[DVec3]) -> Vec<(DVec3, DVec3)> {
        dirs.iter().map(|&d| (self.origin, d)).collect()
    }
}

impl RayShader for ClassicalShader<'_> {
    /// The rays traced together (`Tracer::trace_rays`: in lockstep where it can).
    fn shade_rays(&self, dirs: &[DVec3]) -> Vec<RaySample> {
        let mut comps = vec![Compositor::default(); dirs.len()];
        let doppler: Vec<f64> = dirs.iter().map(|&d| self.shading.doppler(d)).collect();
        let ends =
            self.tracer(self.settings).trace_rays(&self.rays(dirs), &mut |i, c| self.shading.add_crossing(&mut comps[i], c, doppler[i]));
        ends.iter()
            .zip(&comps)
            .zip(&doppler)
            .map(|((end, comp), &d)| {
                self.shading.finish(comp, end.status, end.position, end.direction, end.object, end.steps, end.evaluations, d)
            })
            .collect()
    }
}

impl LensShader for ClassicalShader<'_> {
    fn lens_records(&self, dirs: &[DVec3]) -> Vec<RayRecord> {
        self.records(dirs, self.settings)
    }
    fn lens_records_within(&self, dirs: &[DVec3], _fallback_around: &[bool], slack: f64) -> Vec<RayRecord> {
        // Inbound legs no looser than every other ray's: the slacks do not compound there.
        let inbound_slack = (self.settings.inbound_slack / slack).max(1.0);
        self.records(dirs, TraceSettings { tolerance: self.settings.tolerance * slack, inbound_slack, ..self.settings })
    }
    fn shading(&self) -> &Shading<'_> {
        &self.shading
    }
}
