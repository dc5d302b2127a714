//! Samplers decide which camera rays are shaded. Both work on the grid of
//! camera samples (n × n per pixel, centred in their sub-pixels):
//!
//! - **full**: every sample is a ray, shaded by the shader;
//! - **map**: the lensing map. Most of a lensed picture is a smooth map from
//!   the camera's sample grid to the ray's geometry (status, exit point and
//!   direction, disk-plane hits with their redshift), so only the rays the
//!   picture needs are traced:
//!   1. a coarse lattice of rays every `cell` pixels;
//!   2. for each cell, rays at its edge midpoints and centre, each compared
//!      with the bilinear prediction from the cell's corners;
//!   3. a cell passes when all nine rays share one class (status, capturing
//!      hole, and the sequence of disk planes crossed near their annuli) and
//!      every check is within tolerance of its prediction, or the error of
//!      the fill below, bounded from third differences through the next
//!      traced nodes beyond the cell, is within tolerance; it is then filled
//!      by biquadratic interpolation through the nine traced rays (exact at
//!      all of them). Whether an interpolated disk-plane point lies on the
//!      annulus is decided per sample, so disk edges need no refinement
//!      (where the third differences passed the cell, the samples within
//!      their bound of a disk's edge are traced);
//!   4. a cell that fails is split in four and the children checked the same
//!      way, down to single samples, which are traced.
//!
//!   A captured cell (one shadow, no disk in front) is filled without
//!   interpolating anything. Interpolated samples are shaded from their
//!   interpolated geometry, so the sky texture and the disk are looked up
//!   per sample at full resolution. Failed rays (status 2) never pass a cell,
//!   so every failure is a traced ray.
//!
//! The map also knows each sample's footprint on the sky: the differences
//! of its exit point to its neighbours' (traced or interpolated), the map's
//! Jacobian at one sample's spacing, and the same for each disk crossing's
//! in-plane point. Textures are filtered over it (anisotropic trilinear,
//! [`crate::texture::Texture::sample_footprint`]), the procedural looks
//! analytically ([`crate::sky::procedural_sky_filtered`],
//! [`crate::disk::procedural_disk_filtered`]), so detail finer than a pixel
//! averages out instead of aliasing. Where no filter can stand for a
//! sample (an edge between things seen, a footprint too large for the map
//! to be linear across it: near the photon rings), the sample is shaded
//! from `refine`² rays inside it ([`MapBand::mark`], [`MapBand::refine`]).
//! The full sampler point-samples sky and disks (it is the reference, bit
//! for bit the per-ray trace).
//!
//! The image is processed in bands one coarse cell high, in parallel; a band
//! asks the shader for all the rays of one refinement level at once, telling
//! it which rays refine a cell whose corners all came from the shader's
//! fallback ([`LensShader::lens_records_refining`]: the neural shader then
//! traces them classically at once).

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use glam::DVec3;

use crate::camera::Camera;
use crate::disk::{DiskPlane, PlaneFootprint};
use crate::film::Film;
use crate::output::{Cancelled, Progress, Stage};
use crate::parallel;
use crate::scene::SceneDisk;
use crate::shader::{LensShader, RayRecord, RayShader};
use crate::shading::RaySample;
use crate::sky::Footprint;
use crate::trace::RayStatus;

/// How camera samples become rays.
#[derive(Clone, Copy, Debug)]
pub enum Sampling {
    /// Trace every sample.
    Full,
    /// Trace the lensing map and interpolate where it is smooth.
    Map(MapSettings),
}

/// Default largest exit-direction error of an interpolated sample, radians:
/// with the integrator's default tolerance it keeps every ray status of the
/// converged trace, costs about what looser tolerances cost, and is more
/// accurate than they are (benchmarks/map_tolerance.md has the measurements).
pub const DEFAULT_MAP_TOLERANCE: f64 = 1e-2;
/// Default largest error of an interpolated disk hit, M in the disk's plane.
pub const DEFAULT_DISK_TOLERANCE: f64 = 5e-2;

/// Rays per axis inside a sample the map refines (interpolated ones; traced
/// ones take one fewer): 35 dB in the photon rings' annulus for ~1.4x the
/// rays of a 1080p frame (benchmarks/film_quality.md).
pub const DEFAULT_REFINE: usize = 4;

/// Factor on the integrator's tolerance for the rays that only colour a
/// refined sample (its sub-rays, and the probe that picks which sample of
/// an edge is refined): each stands for a fraction of one pixel, and the
/// sample's status and geometry stay its own ray's. 1000 (1e-3 at the
/// default tolerance) cuts the evaluations the refinement adds to the 1080p
/// frame from 19.7 M to 7.4 M at the same PSNR in the rings' annulus
/// (benchmarks/film_quality.md).
pub const DEFAULT_REFINE_SLACK: f64 = 1000.0;

/// Closest approach to a hole, in its masses, beyond which a ray may keep
/// a loose trace ([`MapSettings::far_slack`]): 1.5 times the largest Kerr
/// photon orbit (4 M, retrograde and extremal). Such a ray winds around no
/// hole, so errors of the looser tolerance move its exit and crossings but
/// cannot change what it ends in. 8 M saves 2 % of the evaluations less, at
/// the same PSNR (benchmarks/far_nodes.md).
pub const FAR_APPROACH: f64 = 6.0;

/// [`MapSettings::far_slack`]'s default. At 1920×1080 on the two-hole scene,
/// with every inbound step tight, 10 takes 8 % of the map's evaluations off
/// at the PSNR against a converged trace of every node tight; 30 and 100
/// take 11 % and 14 %, for 1.7 and 7 dB (their outbound legs compound with
/// `TraceSettings::outbound_slack`). Beside `TraceSettings::inbound_slack`,
/// whose 30× a far node's inbound leg keeps (the two do not compound), 10
/// takes about 3.5 % off (tests/lensing_map.rs at 480×270).
pub const DEFAULT_FAR_SLACK: f64 = 10.0;

/// Largest step between neighbouring samples' exit directions, radians,
/// across which the sky is filtered rather than refined: a third of the
/// procedural sky's 15° cells. Beyond it the map is far from linear across
/// one sample (near a critical curve), so a filter over its footprint would
/// average the wrong part of the sky.
pub const SKY_FOOTPRINT_LIMIT: f64 = 0.15;

/// The same for a disk: the largest step between neighbouring samples'
/// points on the disk, relative to the radius there.
pub const DISK_FOOTPRINT_LIMIT: f64 = 0.5;

/// Largest error of an interpolated surface point, in samples' spacing on
/// the surface (the cell's corners'): a renderer's ray from it meets the
/// surface within a quarter of a pixel's footprint of the traced one.
pub const HIT_TOLERANCE: f64 = 0.25;

/// The lensing map's error control.
#[derive(Clone, Copy, Debug)]
pub struct MapSettings {
    /// Largest exit-point and exit-direction error of an interpolated
    /// sample's bilinear prediction, radians on the sky.
    pub tolerance: f64,
    /// The same for disk hits: M in the disk's plane.
    pub disk_tolerance: f64,
    /// The same for a disk hit's redshift, relative.
    pub redshift_tolerance: f64,
    /// Spacing of the coarse lattice in pixels (≥ 2).
    pub cell: usize,
    /// Filter the sky and the disks over each sample's footprint on them
    /// (its exit point's, or its in-plane point's, differences to the
    /// neighbouring samples), instead of point sampling them.
    pub filter: bool,
    /// Rays per axis inside each sample that no filter can stand for
    /// ([`MapBand::mark`]: an edge between things seen, a footprint too
    /// large for the map to be linear across it); the sample's colours are
    /// their mean. 1 adds none; passes of geometry alone never refine.
    pub refine: usize,
    /// Factor on the tolerance of the rays traced for refined samples
    /// ([`DEFAULT_REFINE_SLACK`]; 1: the tolerance of every other ray).
    pub refine_slack: f64,
    /// Also pass a cell whose checks miss the bilinear prediction where the
    /// error of its biquadratic fill, bounded from third differences through
    /// the next nodes beyond it ([`MapBand::cubic_error`]), is within the
    /// same tolerances. false: the bilinear check alone.
    pub cubic_check: bool,
    /// Factor on the tolerance of a node whose cell's corners all reached
    /// the sky without coming within [`FAR_APPROACH`] masses of a hole
    /// ([`DEFAULT_FAR_SLACK`]; 1: every node at the tolerance). A node
    /// that does come nearer, or does not reach the sky, is traced again at
    /// the tolerance, so statuses and critical curves stay the tight trace's.
    pub far_slack: f64,
}

impl Default for MapSettings {
    fn default() -> Self {
        MapSettings {
            tolerance: DEFAULT_MAP_TOLERANCE,
            disk_tolerance: DEFAULT_DISK_TOLERANCE,
            redshift_tolerance: 1e-3,
            cell: 32,
            filter: true,
            refine: DEFAULT_REFINE,
            refine_slack: DEFAULT_REFINE_SLACK,
            cubic_check: true,
            far_slack: DEFAULT_FAR_SLACK,
        }
    }
}

impl MapSettings {
    /// The map without its filters and refined samples: every sample shaded
    /// from its own ray (traced or interpolated), point sampled as the full
    /// trace shades, so the two compare ray for ray (what the map's
    /// interpolation is tested by).
    pub fn point_sampled() -> Self {
        MapSettings { filter: false, refine: 1, ..Default::default() }
    }
}

/// The clearances from other objects the lensing map asks a ray about
/// (`TraceSettings::clearance_floor` and `clearance_cap`), radians: at most
/// half the angular diagonal of its coarse cell at the image centre (what
/// `MapBand::smooth` compares a coarse cell's clearances with), and
/// none finer than half the angle its smallest checked cell spans (three
/// samples, at `samples` per pixel and axis); (0, 0) for full sampling,
/// which asks none.
pub fn clearance_range(sampling: &Sampling, camera: &Camera, samples: u32) -> (f64, f64) {
    let Sampling::Map(s) = sampling else { return (0.0, 0.0) };
    let (w, h) = (camera.width as f64, camera.height as f64);
    let centre = camera.direction(0.5, 0.5);
    let cell = s.cell.max(2) as f64;
    let corner = camera.direction((0.5 + cell / w).min(1.0), (0.5 + cell / h).min(1.0));
    let three = camera.direction((0.5 + 3.0 / (samples.max(1) as f64 * w)).min(1.0), 0.5);
    (0.5 * centre.angle_between(three), 0.5 * centre.angle_between(corner))
}

/// The camera's sample grid: `width·n` × `height·n` samples, (i, j) from the
/// top-left, sample (i, j) in pixel (i / n, j / n).
pub struct SampleGrid<'a> {
    pub camera: &'a Camera,
    pub n: usize,
}

impl SampleGrid<'_> {
    pub fn width(&self) -> usize {
        self.camera.width * self.n
    }
    pub fn height(&self) -> usize {
        self.camera.height * self.n
    }
    /// The direction of sample (i, j).
    pub fn direction(&self, i: usize, j: usize) -> DVec3 {
        self.direction_within(i, j, (0.5, 0.5))
    }
    /// The direction through the point (ox, oy) of sample (i, j)'s own
    /// area, fractions of it from its top-left corner.
    pub fn direction_within(&self, i: usize, j: usize, (ox, oy): (f64, f64)) -> DVec3 {
        if self.n == 1 {
            // A sample a pixel: the same numbers without four integer divisions.
            return self.camera.direction((i as f64 + ox) / self.camera.width as f64, (j as f64 + oy) / self.camera.height as f64);
        }
        let n = self.n as f64;
        let (col, sx) = (i / self.n, i % self.n);
        let (row, sy) = (j / self.n, j % self.n);
        let fx = (col as f64 + (sx as f64 + ox) / n) / self.camera.width as f64;
        let fy = (row as f64 + (sy as f64 + oy) / n) / self.camera.height as f64;
        self.camera.direction(fx, fy)
    }
    /// The directions of pixel rows `rows`, in pixel order.
    pub fn pixel_order(&self, rows: std::ops::Range<usize>) -> impl Iterator<Item = (usize, usize)> + '_ {
        let n = self.n;
        rows.flat_map(move |row| {
            (0..self.camera.width).flat_map(move |col| (0..n).flat_map(move |sy| (0..n).map(move |sx| (col * n + sx, row * n + sy))))
        })
    }
}

/// Full sampling of pixel rows `rows`: every sample shaded, in pixel order.
pub fn full_rows(shader: &dyn RayShader, grid: &SampleGrid, rows: std::ops::Range<usize>, film: &Film) -> Vec<RaySample> {
    let dirs: Vec<DVec3> = grid.pixel_order(rows).map(|(i, j)| grid.direction(i, j)).collect();
    let shaded = film.timed(Stage::Integration, || shader.shade_rays(&dirs));
    for s in &shaded {
        film.count_traced(s.steps as u64, s.evaluations as u64);
    }
    shaded
}

/// What the corners of the cell a node refines were.
#[derive(Clone, Copy)]
struct Around {
    /// All fallback records (`LensShader::lens_records_refining`).
    fallback: bool,
    /// All far from every hole ([`far_from_holes`]).
    far: bool,
}

/// A record of a ray that reached the sky and never came within
/// [`FAR_APPROACH`] masses of a hole.
fn far_from_holes(r: &RayRecord) -> bool {
    r.status == RayStatus::Sky && r.approach >= FAR_APPROACH
}

/// A cell of the sample grid between corner samples (i0, j0) and (i1, j1).
#[derive(Clone, Copy, Debug)]
struct Cell {
    i0: usize,
    i1: usize,
    j0: usize,
    j1: usize,
}

/// The corners and, where the cell is wide enough, the midpoint of a side.
fn nodes_1d(a: usize, b: usize) -> ([usize; 3], usize) {
    if b <= a {
        ([a, a, a], 1)
    } else if b - a == 1 {
        ([a, b, b], 2)
    } else {
        ([a, (a + b) / 2, b], 3)
    }
}

impl Cell {
    fn xnodes(&self) -> ([usize; 3], usize) {
        nodes_1d(self.i0, self.i1)
    }
    fn ynodes(&self) -> ([usize; 3], usize) {
        nodes_1d(self.j0, self.j1)
    }
    /// The corner samples, in the order of the bilinear weights
    /// (i0, j0), (i1, j0), (i0, j1), (i1, j1).
    fn corners(&self) -> [(usize, usize); 4] {
        [(self.i0, self.j0), (self.i1, self.j0), (self.i0, self.j1), (self.i1, self.j1)]
    }
    /// Every sample of the cell is a node.
    fn atomic(&self) -> bool {
        self.i1 - self.i0 <= 2 && self.j1 - self.j0 <= 2
    }
    fn split(&self) -> Vec<Cell> {
        let (xs, nx) = self.xnodes();
        let (ys, ny) = self.ynodes();
        let xr: Vec<(usize, usize)> = if nx == 3 { vec![(xs[0], xs[1]), (xs[1], xs[2])] } else { vec![(self.i0, self.i1)] };
        let yr: Vec<(usize, usize)> = if ny == 3 { vec![(ys[0], ys[1]), (ys[1], ys[2])] } else { vec![(self.j0, self.j1)] };
        let mut out = Vec::with_capacity(4);
        for &(j0, j1) in &yr {
            for &(i0, i1) in &xr {
                out.push(Cell { i0, i1, j0, j1 });
            }
        }
        out
    }
}

/// Lagrange weights of the nodes `xs[..n]` at x.
fn lagrange(xs: &[usize; 3], n: usize, x: usize) -> [f64; 3] {
    let mut w = [0.0; 3];
    let x = x as f64;
    for a in 0..n {
        let mut l = 1.0;
        for b in 0..n {
            if a != b {
                l *= (x - xs[b] as f64) / (xs[a] as f64 - xs[b] as f64);
            }
        }
        w[a] = l;
    }
    w
}

/// Where sub-ray `s` of `n` × `n` (row by row) lies in its sample's area,
/// (0, 0) to (1, 1): the centres of an n × n grid.
fn sub_offset(n: usize, s: usize) -> (f64, f64) {
    (((s % n) as f64 + 0.5) / n as f64, ((s / n) as f64 + 0.5) / n as f64)
}

/// Two records can share a cell: same status, same capturing hole when
/// captured, same object when they met a surface, and the same sequence of
/// disk planes crossed near their annuli. (So a silhouette splits cells
/// down to traced samples, and hit points and tangents are interpolated
/// only among rays that met the same object.)
fn same_class(a: &RayRecord, b: &RayRecord) -> bool {
    a.status == b.status
        && a.status != RayStatus::Failed
        && (!matches!(a.status, RayStatus::Captured | RayStatus::Hit) || a.hole == b.hole)
        && a.hits.len() == b.hits.len()
        && a.hits.iter().zip(&b.hits).all(|(x, y)| x.disk == y.disk)
}

/// Two records show the same thing: the same end (and shadow or surface),
/// and the same disks crossed on their annuli, in order. Crossings off every
/// annulus change nothing seen (where only they differ, the map refines
/// but the picture needs no more rays).
fn looks_alike(a: &RayRecord, b: &RayRecord, disks: &[SceneDisk]) -> bool {
    let end = |r: &RayRecord| if matches!(r.status, RayStatus::Captured | RayStatus::Hit) { r.hole } else { u32::MAX };
    a.status == b.status && end(a) == end(b) && disks_shown(a, disks).eq(disks_shown(b, disks))
}

/// The disks a record crosses on their annuli, in order.
fn disks_shown<'r>(r: &'r RayRecord, disks: &'r [SceneDisk]) -> impl Iterator<Item = u32> + 'r {
    r.hits.iter().filter(|h| disks[h.disk as usize].plane.annulus_contains(h.uv)).map(|h| h.disk)
}

/// How far the in-plane point `uv` lies outside the annulus of `plane`, M (0 on it).
fn off_annulus(plane: &DiskPlane, uv: [f64; 2]) -> f64 {
    let r = (uv[0] * uv[0] + uv[1] * uv[1]).sqrt();
    (plane.inner - r).max(r - plane.outer).max(0.0)
}

/// A sample's footprint along one image axis: the step between its point
/// `e` (a unit exit vector on the sky, an in-plane point on a disk) and its
/// neighbour's ahead or behind where they have one, the shorter of the two
/// (a neighbour across a fold of the map is not this sample's footprint);
/// no step with neither.
fn difference(e: DVec3, ahead: Option<DVec3>, behind: Option<DVec3>) -> [DVec3; 2] {
    match (ahead, behind) {
        (Some(a), Some(b)) => {
            if (a - e).length_squared() <= (e - b).length_squared() {
                [e, a]
            } else {
                [b, e]
            }
        }
        (Some(a), None) => [e, a],
        (None, Some(b)) => [b, e],
        (None, None) => [e, e],
    }
}

/// The footprint of sample (i, j) of a grid `width` wide with rows
/// `j_lo ..= j_hi`, from `exit` (unit exit vectors on the sky, None where a
/// ray did not reach it; or points on a disk): [`difference`] along each
/// axis. None where the sample itself has no point.
fn grid_footprint(
    exit: &dyn Fn(usize, usize) -> Option<DVec3>,
    (i, j): (usize, usize),
    width: usize,
    (j_lo, j_hi): (usize, usize),
) -> Option<Footprint> {
    let e = exit(i, j)?;
    let dx = difference(e, (i + 1 < width).then(|| exit(i + 1, j)).flatten(), (i > 0).then(|| exit(i - 1, j)).flatten());
    let dy = difference(e, (j < j_hi).then(|| exit(i, j + 1)).flatten(), (j > j_lo).then(|| exit(i, j - 1)).flatten());
    Some([dx, dy])
}

/// A band's unit exit vectors on the sky, by slot (None where a ray did not
/// reach it): each sample's footprint there is taken from them where it is
/// asked for, so no footprint is stored per sample.
struct SkyExits<'e> {
    exits: Vec<Option<DVec3>>,
    at: &'e dyn Fn(usize, usize) -> usize,
    width: usize,
    /// The band's sample rows, first and last.
    span: (usize, usize),
}

impl SkyExits<'_> {
    /// Sample (i, j)'s footprint on the sky ([`grid_footprint`]).
    fn footprint(&self, i: usize, j: usize) -> Option<Footprint> {
        grid_footprint(&|i, j| self.exits[(self.at)(i, j)], (i, j), self.width, self.span)
    }
}

/// The coarse lattice's rows of a group of bands, each traced once for the
/// bands that share or see it ([`MapBand::trace_edges`]).
pub struct BandEdges {
    /// Sample columns traced on each row.
    cols: Vec<usize>,
    /// Sample rows in order, each with its `cols.len()` records.
    rows: Vec<(usize, Vec<RayRecord>)>,
}

impl BandEdges {
    /// The records traced on sample row j, where this traced it.
    fn row(&self, j: usize) -> Option<&[RayRecord]> {
        let k = self.rows.binary_search_by_key(&j, |(row, _)| *row).ok()?;
        Some(&self.rows[k].1)
    }
    /// The record traced at sample (i, j), where this traced it.
    fn get(&self, i: usize, j: usize) -> Option<&RayRecord> {
        let col = self.cols.binary_search(&i).ok()?;
        self.row(j)?.get(col)
    }
}

/// The traced records a band's cell checks may look at: its own, and the
/// shared edge rows' beyond it.
struct Traced<'s> {
    slots: &'s [Option<RayRecord>],
    traced: &'s [bool],
    edges: &'s BandEdges,
    /// The band's sample rows, first and last.
    span: (usize, usize),
    width: usize,
}

impl Traced<'_> {
    /// The record at sample (i, j) where it was traced (not filled).
    fn get(&self, i: usize, j: usize) -> Option<&RayRecord> {
        let (j_lo, j_hi) = self.span;
        if i >= self.width {
            None
        } else if (j_lo..=j_hi).contains(&j) {
            let k = (j - j_lo) * self.width + i;
            if self.traced[k] {
                self.slots[k].as_ref()
            } else {
                None
            }
        } else {
            self.edges.get(i, j)
        }
    }
}

/// What the fill interpolates at a node: the exit point's and direction's
/// departures from the straight line (a surface's point and tangent
/// themselves), and each disk hit's in-plane point and redshift.
struct NodeValue {
    exit: DVec3,
    dir: DVec3,
    hits: Vec<[f64; 3]>,
}

/// How far an interpolated sample is off (or may be), per quantity the
/// cell checks compare with their tolerances.
#[derive(Clone, Debug, Default)]
struct FillError {
    /// Exit point: radians on the sky, or M for a surface's point.
    exit: f64,
    /// Direction (unit vectors' difference).
    dir: f64,
    /// Per disk hit: in-plane point, M.
    uv: Vec<f64>,
    /// Per disk hit: redshift, absolute.
    redshift: Vec<f64>,
}

impl FillError {
    fn max(mut self, o: &FillError) -> FillError {
        self.exit = self.exit.max(o.exit);
        self.dir = self.dir.max(o.dir);
        for (a, b) in self.uv.iter_mut().zip(&o.uv).chain(self.redshift.iter_mut().zip(&o.redshift)) {
            *a = a.max(*b);
        }
        self
    }
    fn scaled(mut self, k: f64) -> FillError {
        self.exit *= k;
        self.dir *= k;
        for a in self.uv.iter_mut().chain(self.redshift.iter_mut()) {
            *a *= k;
        }
        self
    }
    fn scaled_sum(mut self, o: &FillError, k: f64) -> FillError {
        self.exit += k * o.exit;
        self.dir += k * o.dir;
        for (a, b) in self.uv.iter_mut().zip(&o.uv).chain(self.redshift.iter_mut().zip(&o.redshift)) {
            *a += k * b;
        }
        self
    }
    /// The size of the third difference of four equally spaced nodes'
    /// values, per quantity.
    fn third_difference(v: [&NodeValue; 4]) -> FillError {
        let d3 = |a: DVec3, b: DVec3, c: DVec3, d: DVec3| (a - 3.0 * b + 3.0 * c - d).length();
        let uv = |n: &NodeValue, k: usize| DVec3::new(n.hits[k][0], n.hits[k][1], 0.0);
        let z = |n: &NodeValue, k: usize| n.hits[k][2];
        let hits = 0..v[0].hits.len();
        FillError {
            exit: d3(v[0].exit, v[1].exit, v[2].exit, v[3].exit),
            dir: d3(v[0].dir, v[1].dir, v[2].dir, v[3].dir),
            uv: hits.clone().map(|k| d3(uv(v[0], k), uv(v[1], k), uv(v[2], k), uv(v[3], k))).collect(),
            redshift: hits.map(|k| (z(v[0], k) - 3.0 * z(v[1], k) + 3.0 * z(v[2], k) - z(v[3], k)).abs()).collect(),
        }
    }
    fn is_finite(&self) -> bool {
        self.exit.is_finite() && self.dir.is_finite() && self.uv.iter().chain(&self.redshift).all(|x| x.is_finite())
    }
}

/// How far a cell's interpolated samples may be off, per quantity of
/// [`FillError`].
struct Allowance {
    /// Exit point and direction on the sky, radians, where the cell's rays
    /// reached it.
    sky: Option<f64>,
    /// A surface's point and tangent, where the cell's rays met one: its
    /// distance from the camera and its points' spacing per sample (see
    /// [`HIT_TOLERANCE`]).
    surface: Option<(f64, f64)>,
    /// Per disk hit: its in-plane point, M, and its redshift where it is
    /// seen (on the annulus).
    disk: Vec<(f64, Option<f64>)>,
}

/// The largest error of a sample filled past the bilinear check (by
/// [`MapSettings::cubic_check`]), in the spacing of its neighbours' points on
/// the sky or a disk (the cell's corners', per sample, the closest): what a
/// sharp line there may move by. A tenth of a sample keeps the point-sampled
/// 960×540 two-hole frame within 0.1 dB of the bilinear check alone against
/// the converged trace; a quarter loses 0.8 dB (benchmarks/map_check.md).
pub const CUBIC_FOOTPRINT_TOLERANCE: f64 = 0.1;

/// The Lagrange remainder's bound on the quadratic through three equally
/// spaced nodes (spacing h), per third difference over h³: the node
/// polynomial's largest size over the nodes' span, 2h³/(3√3), over 3!.
const QUADRATIC_REMAINDER: f64 = 0.06415;

/// The factor on that bound for a third derivative measured beside the
/// cell rather than in it (it may change across the cell by as much).
const THIRD_DIFFERENCE_MARGIN: f64 = 2.0;

/// The Lebesgue constant of that quadratic (its largest weight sum, 5/4):
/// how much the second axis's interpolation can grow the first axis's error.
const QUADRATIC_LEBESGUE: f64 = 1.25;

/// The lensing map of one band of pixel rows.
pub struct MapBand<'a> {
    pub shader: &'a dyn LensShader,
    pub grid: &'a SampleGrid<'a>,
    pub settings: MapSettings,
    pub film: &'a Film<'a>,
}

impl MapBand<'_> {
    /// The first and last sample rows of the band of pixel rows `rows`:
    /// a band's last row is the next band's first.
    fn span(&self, rows: &std::ops::Range<usize>) -> (usize, usize) {
        let n = self.grid.n;
        let j_hi = if rows.end == self.grid.camera.height { self.grid.height() - 1 } else { rows.end * n };
        (rows.start * n, j_hi)
    }

    /// The coarse cells' columns: the lattice's sample columns.
    fn lattice(&self) -> Vec<(usize, usize)> {
        let gw = self.grid.width();
        let stride = self.settings.cell.max(2) * self.grid.n;
        let mut xs: Vec<usize> = (0..gw.saturating_sub(1)).step_by(stride).collect();
        xs.push(gw - 1);
        if xs.len() == 1 {
            xs.push(gw - 1);
        }
        xs.windows(2).map(|w| (w[0], w[1])).collect()
    }

    /// The sample columns every band traces first on its first and last
    /// rows: the lattice and its cells' edge midpoints.
    fn edge_columns(&self) -> Vec<usize> {
        let mut cols: Vec<usize> = Vec::new();
        for (i0, i1) in self.lattice() {
            let (xn, nx) = nodes_1d(i0, i1);
            for &i in &xn[..nx] {
                if cols.last() != Some(&i) {
                    cols.push(i);
                }
            }
        }
        cols
    }

    /// Trace the coarse lattice's nodes of the bands of `bands` (consecutive
    /// row ranges), each once and in parallel: on their first and middle
    /// rows and the last band's last row, the [`MapBand::edge_columns`]. A
    /// band's first row is the one before's last, traced once for both, and
    /// each band's cell checks see the rows of the bands beside it
    /// ([`MapBand::cubic_error`]). Hand the result to [`MapBand::run`] of
    /// each band.
    pub fn trace_edges(&self, bands: &[std::ops::Range<usize>], progress: &Progress) -> Result<BandEdges, Cancelled> {
        let cols = self.edge_columns();
        let mut rows: Vec<usize> = bands.iter().map(|r| self.span(r).0).collect();
        rows.extend(bands.last().map(|r| self.span(r).1));
        rows.dedup();
        let trace = |want: &[(usize, Vec<bool>)]| {
            parallel::try_map(want, &progress.cancel, |(j, fallback_around)| {
                let dirs: Vec<DVec3> = cols.iter().map(|&i| self.grid.direction(i, *j)).collect();
                let recs = self.film.timed(Stage::Integration, || self.shader.lens_records_refining(&dirs, fallback_around));
                for r in &recs {
                    self.film.count_traced(r.steps as u64, r.evaluations as u64);
                }
                Ok((*j, recs))
            })
        };
        let none = vec![false; cols.len()];
        let edge_rows: Vec<(usize, Vec<bool>)> = rows.iter().map(|&j| (j, none.clone())).collect();
        let mut edges = BandEdges { cols: cols.clone(), rows: trace(&edge_rows)? };
        // The middle rows, each node told whether its cell's corners (of
        // the first cell that has it, as `run` would ask) were fallbacks.
        let lattice = self.lattice();
        let mid_rows: Vec<(usize, Vec<bool>)> = bands
            .iter()
            .filter_map(|r| {
                let (j_lo, j_hi) = self.span(r);
                let (yn, ny) = nodes_1d(j_lo, j_hi);
                (ny == 3).then_some((yn[1], j_lo, j_hi))
            })
            .map(|(j, j_lo, j_hi)| {
                let fallback = |i: usize| {
                    let &(i0, i1) = lattice.iter().find(|&&(i0, i1)| (i0..=i1).contains(&i)).expect("edge columns lie on the lattice");
                    [(i0, j_lo), (i1, j_lo), (i0, j_hi), (i1, j_hi)].iter().all(|&(i, j)| edges.get(i, j).is_some_and(|r| r.fallback))
                };
                (j, cols.iter().map(|&i| fallback(i)).collect())
            })
            .collect();
        edges.rows.extend(trace(&mid_rows)?);
        edges.rows.sort_by_key(|(j, _)| *j);
        Ok(edges)
    }

    /// Trace and interpolate pixel rows `rows` (at most `cell` of them),
    /// with their edge rows from [`MapBand::trace_edges`]; samples in pixel
    /// order.
    pub fn run(&self, rows: std::ops::Range<usize>, edges: &BandEdges, progress: &Progress) -> Result<Vec<RaySample>, Cancelled> {
        let gw = self.grid.width();
        let (j_lo, j_hi) = self.span(&rows);
        let mut active: Vec<Cell> = self.lattice().into_iter().map(|(i0, i1)| Cell { i0, i1, j0: j_lo, j1: j_hi }).collect();

        let band_rows = j_hi - j_lo + 1;
        let mut slots: Vec<Option<RayRecord>> = vec![None; band_rows * gw];
        let at = |i: usize, j: usize| (j - j_lo) * gw + i;
        let mut traced = vec![false; band_rows * gw];
        let (yn, ny) = nodes_1d(j_lo, j_hi);
        for &j in &yn[..ny] {
            let recs = edges.row(j).expect("trace_edges covers every band's lattice rows");
            for (&i, rec) in edges.cols.iter().zip(recs) {
                traced[at(i, j)] = true;
                slots[at(i, j)] = Some(rec.clone());
            }
        }
        // Cells are many and small: their checks and fills are timed here
        // and added to the film's counters once.
        let (mut checking, mut filling) = (Duration::ZERO, Duration::ZERO);
        let mut near_edges: Vec<(usize, usize)> = Vec::new();
        while !active.is_empty() {
            parallel::check(&progress.cancel)?;
            // Every node of every active cell that is not traced yet, once.
            // With each, whether its cell's corners were all fallback records,
            // and whether they were all far from every hole.
            let mut want: Vec<(usize, usize)> = Vec::new();
            let mut around: Vec<Around> = Vec::new();
            for c in &active {
                let (xn, nx) = c.xnodes();
                let (yn, ny) = c.ynodes();
                let corners = c.corners().map(|(i, j)| slots[at(i, j)].as_ref());
                let fallback = corners.iter().all(|r| r.is_some_and(|r| r.fallback));
                let far = corners.iter().all(|r| r.is_some_and(far_from_holes));
                for &j in &yn[..ny] {
                    for &i in &xn[..nx] {
                        if !traced[at(i, j)] {
                            traced[at(i, j)] = true;
                            want.push((i, j));
                            around.push(Around { fallback, far });
                        }
                    }
                }
            }
            if !want.is_empty() {
                let dirs: Vec<DVec3> = want.iter().map(|&(i, j)| self.grid.direction(i, j)).collect();
                let recs = self.film.timed(Stage::Integration, || self.trace_nodes(&dirs, &around));
                for (&(i, j), rec) in want.iter().zip(recs) {
                    self.film.count_traced(rec.steps as u64, rec.evaluations as u64);
                    slots[at(i, j)] = Some(rec);
                }
            }
            let mut next = Vec::new();
            for c in active {
                if c.atomic() {
                    continue;
                }
                let t0 = Instant::now();
                let known = Traced { slots: &slots, traced: &traced, edges, span: (j_lo, j_hi), width: gw };
                let verdict = self.smooth(&c, &known);
                let t1 = Instant::now();
                checking += t1 - t0;
                if let Some(edge_bands) = verdict {
                    self.fill(&c, &mut slots, &at, (gw, j_hi), &edge_bands, &mut near_edges);
                    filling += t1.elapsed();
                } else {
                    next.extend(c.split());
                }
            }
            // The filled samples too close to a disk's edge to tell its side.
            if !near_edges.is_empty() {
                let dirs: Vec<DVec3> = near_edges.iter().map(|&(i, j)| self.grid.direction(i, j)).collect();
                let recs = self.film.timed(Stage::Integration, || self.shader.lens_records(&dirs));
                for ((i, j), rec) in near_edges.drain(..).zip(recs) {
                    self.film.count_traced(rec.steps as u64, rec.evaluations as u64);
                    traced[at(i, j)] = true;
                    slots[at(i, j)] = Some(rec);
                }
            }
            active = next;
        }
        self.film.add_time(Stage::MapChecks, checking);
        self.film.add_time(Stage::Fill, filling);
        let span = (j_lo, j_hi);
        // Refined samples change colours only: passes of geometry alone (a
        // Lensed Scene's map) need none.
        let shading = self.shader.shading();
        let refining = self.settings.refine > 1 && (shading.need_sky || shading.need_disk);
        let filtering = self.settings.filter && shading.need_sky;
        let exits = self.film.timed(Stage::Shading, || (refining || filtering).then(|| self.sky_exits(&slots, &at, span)));
        let marked = match &exits {
            Some(exits) if refining => self.mark(rows.clone(), &slots, &at, exits, span),
            _ => Vec::new(),
        };
        let refined = self.refine(&marked, &slots, &at, span);
        let shown = exits.as_ref().filter(|_| filtering);
        let out = self.film.timed(Stage::Shading, || self.shade(rows.clone(), &slots, &at, span, shown, (&marked, &refined)));
        progress.rows_done.fetch_add(rows.len(), Ordering::Relaxed);
        Ok(out)
    }

    /// The records of the nodes along `dirs`, refining cells with corners
    /// `around`: a node amid far corners first at the tolerance loosened by
    /// `far_slack`, again at the tolerance if it was not far itself. The
    /// loose traces dropped are counted here, as retraced.
    fn trace_nodes(&self, dirs: &[DVec3], around: &[Around]) -> Vec<RayRecord> {
        let fallback: Vec<bool> = around.iter().map(|a| a.fallback).collect();
        let slack = self.settings.far_slack;
        if slack == 1.0 || !around.iter().any(|a| a.far) {
            return self.shader.lens_records_refining(dirs, &fallback);
        }
        let (loose, mut tight): (Vec<usize>, Vec<usize>) = (0..dirs.len()).partition(|&k| around[k].far);
        let dirs_of = |ks: &[usize]| ks.iter().map(|&k| dirs[k]).collect::<Vec<_>>();
        let fallback_of = |ks: &[usize]| ks.iter().map(|&k| fallback[k]).collect::<Vec<_>>();
        let mut out: Vec<Option<RayRecord>> = vec![None; dirs.len()];
        for (&k, rec) in loose.iter().zip(self.shader.lens_records_within(&dirs_of(&loose), &fallback_of(&loose), slack)) {
            if far_from_holes(&rec) {
                out[k] = Some(rec);
            } else {
                self.film.count_retraced(rec.steps as u64, rec.evaluations as u64);
                tight.push(k);
            }
        }
        for (&k, rec) in tight.iter().zip(self.shader.lens_records_refining(&dirs_of(&tight), &fallback_of(&tight))) {
            out[k] = Some(rec);
        }
        out.into_iter().map(|r| r.expect("every node traced")).collect()
    }

    /// A record's exit point as a unit vector from the sky's centre, where
    /// it reached the sky.
    fn sky_exit(&self, r: &RayRecord) -> Option<DVec3> {
        (r.status == RayStatus::Sky).then(|| self.unit_exit(r).0)
    }

    /// The band's samples' exits on the sky (sample rows `span`), from
    /// which each sample's footprint there is taken.
    fn sky_exits<'e>(&self, slots: &[Option<RayRecord>], at: &'e dyn Fn(usize, usize) -> usize, span: (usize, usize)) -> SkyExits<'e> {
        let exits = slots.iter().map(|r| r.as_ref().and_then(|r| self.sky_exit(r))).collect();
        SkyExits { exits, at, width: self.grid.width(), span }
    }

    /// The samples of pixel rows `rows` that are shaded from rays inside
    /// them ([`MapBand::refine`]) instead of from their own records, in
    /// pixel order:
    /// - where the map is far from linear across the sample
    ///   ([`MapBand::too_wide`]);
    /// - at an edge between two samples that show different things (a
    ///   shadow's rim, a silhouette, a disk's rim or its image, a change in
    ///   the disks crossed; [`looks_alike`]): the one of the two whose half
    ///   the edge lies in, which one ray at their midpoint tells (both where
    ///   it shows a third thing).
    ///
    /// Failed rays are never refined: they are reported as they are. Only
    /// the band's rows are seen (its last, the next band's first, is filled
    /// here too, but shaded by the next band), so an edge between two bands
    /// refines the sample above it, whichever half it lies in.
    fn mark(
        &self,
        rows: std::ops::Range<usize>,
        slots: &[Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
        exits: &SkyExits,
        (j_lo, j_hi): (usize, usize),
    ) -> Vec<(usize, usize)> {
        let t0 = Instant::now();
        let gw = self.grid.width();
        let disks = &self.shader.shading().scene.disks;
        let last_shaded = if j_hi + 1 == self.grid.height() { j_hi } else { j_hi - 1 };
        let usable = |i: usize, j: usize| slots[at(i, j)].as_ref().filter(|r| r.status != RayStatus::Failed);
        let mut marked = vec![false; slots.len()];
        // Edges between rows and columns: (sample, its neighbour right or below).
        let mut edges: Vec<((usize, usize), (usize, usize))> = Vec::new();
        for (i, j) in self.grid.pixel_order(rows.clone()) {
            let Some(rec) = usable(i, j) else { continue };
            if self.too_wide(i, j, slots, at, exits, (j_lo, j_hi)) {
                marked[at(i, j)] = true;
            }
            for (ni, nj) in [(i + 1 < gw).then(|| (i + 1, j)), (j < j_hi).then(|| (i, j + 1))].into_iter().flatten() {
                if usable(ni, nj).is_some_and(|other| !looks_alike(rec, other, disks)) {
                    if nj > last_shaded {
                        marked[at(i, j)] = true;
                    } else {
                        edges.push(((i, j), (ni, nj)));
                    }
                }
            }
        }
        self.film.add_time(Stage::MapChecks, t0.elapsed());
        let midpoints: Vec<DVec3> =
            edges.iter().map(|&((i, j), (ni, _))| self.grid.direction_within(i, j, if ni > i { (1.0, 0.5) } else { (0.5, 1.0) })).collect();
        // Between two fallback records, the shader's fallback traces at once.
        let fallback: Vec<bool> =
            edges.iter().map(|&(a, b)| [a, b].iter().all(|&(i, j)| usable(i, j).is_some_and(|r| r.fallback))).collect();
        let slack = self.settings.refine_slack;
        let probes = self.film.timed(Stage::Integration, || self.shader.lens_records_within(&midpoints, &fallback, slack));
        let t0 = Instant::now();
        for (&(a, b), probe) in edges.iter().zip(&probes) {
            self.film.count_traced(probe.steps as u64, probe.evaluations as u64);
            let (ra, rb) = (usable(a.0, a.1).expect("an edge's samples"), usable(b.0, b.1).expect("an edge's samples"));
            let (in_a, in_b) = (looks_alike(probe, ra, disks), looks_alike(probe, rb, disks));
            // The midpoint shows what `a` shows: the edge is in b's half.
            marked[at(b.0, b.1)] |= !in_b;
            marked[at(a.0, a.1)] |= !in_a;
        }
        let out = self.grid.pixel_order(rows).filter(|&(i, j)| marked[at(i, j)]).collect();
        self.film.add_time(Stage::MapChecks, t0.elapsed());
        out
    }

    /// Whether the map is too far from linear across sample (i, j) for a
    /// filter over its footprint to stand for it: its footprint on the sky
    /// ([`SKY_FOOTPRINT_LIMIT`]) or on a disk ([`DISK_FOOTPRINT_LIMIT`], to
    /// a neighbour crossing the same disks) is too large.
    fn too_wide(
        &self,
        i: usize,
        j: usize,
        slots: &[Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
        exits: &SkyExits,
        (j_lo, j_hi): (usize, usize),
    ) -> bool {
        let gw = self.grid.width();
        let Some(rec) = slots[at(i, j)].as_ref() else { return false };
        let disks = &self.shader.shading().scene.disks;
        let neighbours =
            [(i + 1 < gw).then(|| (i + 1, j)), (i > 0).then(|| (i - 1, j)), (j < j_hi).then(|| (i, j + 1)), (j > j_lo).then(|| (i, j - 1))];
        for (ni, nj) in neighbours.into_iter().flatten() {
            let Some(other) = slots[at(ni, nj)].as_ref().filter(|o| same_class(rec, o)) else { continue };
            for (a, b) in rec.hits.iter().zip(&other.hits) {
                let plane = &disks[a.disk as usize].plane;
                // Squared lengths: libm's hypot costs several times a sqrt.
                let radius2 = (a.uv[0] * a.uv[0] + a.uv[1] * a.uv[1]).max(plane.inner * plane.inner);
                let (du, dv) = (a.uv[0] - b.uv[0], a.uv[1] - b.uv[1]);
                if plane.annulus_contains(a.uv) && du * du + dv * dv > DISK_FOOTPRINT_LIMIT * DISK_FOOTPRINT_LIMIT * radius2 {
                    return true;
                }
            }
        }
        exits.footprint(i, j).is_some_and(|f| f.iter().any(|[a, b]| (*b - *a).length_squared() > SKY_FOOTPRINT_LIMIT * SKY_FOOTPRINT_LIMIT))
    }

    /// The colours of the `marked` samples from `refine` × `refine` rays
    /// inside each (sky and disks filtered over each ray's footprint among
    /// them), averaged over the rays that did not fail; in the order of
    /// `marked`, None where every ray failed. Where a sample and its eight
    /// neighbours share a class (a disk's rim, a large footprint), the rays
    /// are interpolated bilinearly among the four samples around each, as
    /// the map interpolates; elsewhere (an edge between classes) they are
    /// traced.
    fn refine(
        &self,
        marked: &[(usize, usize)],
        slots: &[Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
        (j_lo, j_hi): (usize, usize),
    ) -> Vec<Option<RaySample>> {
        if marked.is_empty() {
            return Vec::new();
        }
        let gw = self.grid.width();
        // Traced rays are the costly ones, at the edges of shadows: one
        // fewer per axis there.
        let per_axis = |interpolated: bool| if interpolated { self.settings.refine } else { (self.settings.refine - 1).max(2) };
        let inside = |(i, j): (usize, usize), n: usize| (0..n * n).map(move |s| self.grid.direction_within(i, j, sub_offset(n, s)));
        let get = |i: usize, j: usize| slots[at(i, j)].as_ref();
        let smooth_around = |i: usize, j: usize| {
            let rec = get(i, j).expect("marked samples have records");
            i > 0
                && i + 1 < gw
                && j > j_lo
                && j < j_hi
                && (j - 1..=j + 1).all(|nj| (i - 1..=i + 1).all(|ni| get(ni, nj).is_some_and(|r| same_class(rec, r))))
        };
        let interpolated: Vec<bool> = marked.iter().map(|&(i, j)| smooth_around(i, j)).collect();
        let n_traced = per_axis(false);
        let traced_samples: Vec<(usize, usize)> =
            marked.iter().zip(&interpolated).filter(|(_, &interp)| !interp).map(|(&at, _)| at).collect();
        let sub_rays = self.trace_sub_rays(&traced_samples, n_traced, slots, at);
        let mut traced = sub_rays.into_iter();
        let shading = self.shader.shading();
        self.film.timed(Stage::Shading, || {
            marked
                .iter()
                .zip(&interpolated)
                .map(|(&(i, j), &interp)| {
                    let n = per_axis(interp);
                    let dirs: Vec<DVec3> = inside((i, j), n).collect();
                    let sub: Vec<RayRecord> = if interp {
                        (0..n * n).map(|s| self.interpolate_within(i, j, sub_offset(n, s), dirs[s], slots, at)).collect()
                    } else {
                        traced.next().expect("sub-rays for every traced sample")
                    };
                    let (filter_sky, filter_disks) = (self.settings.filter && shading.need_sky, self.settings.filter && shading.need_disk);
                    let exits: Vec<Option<DVec3>> = sub.iter().map(|r| if filter_sky { self.sky_exit(r) } else { None }).collect();
                    let mut on_disks = Vec::new();
                    // A ray that failed says nothing of the sample's colour: it
                    // is left out (the sample's own ray never failed: failed
                    // rays are not refined), and with none left the sample
                    // keeps its own colour.
                    let shaded: Vec<RaySample> = (0..n * n)
                        .filter(|&s| sub[s].status != RayStatus::Failed)
                        .map(|s| {
                            let at_sub = (s % n, s / n);
                            let footprint = grid_footprint(&|a, b| exits[b * n + a], at_sub, n, (0, n - 1));
                            if filter_disks {
                                self.disk_footprints(&|a, b| Some(&sub[b * n + a]), at_sub, n, (0, n - 1), &mut on_disks);
                            }
                            shading.shade_record(&sub[s], footprint, &on_disks, shading.doppler(dirs[s]))
                        })
                        .collect();
                    (!shaded.is_empty()).then(|| RaySample::mean_colour(&shaded))
                })
                .collect()
        })
    }

    /// The `n` × `n` records inside each of `samples` (row by row at
    /// [`sub_offset`]; with n odd, the middle one is the sample's own ray).
    /// With n odd they are traced in two rounds: first the rays at even
    /// positions on both axes (the four corners, for n = 3), then those of
    /// the rest whose even neighbours do not all show what the sample's own
    /// ray shows ([`same_class`] and [`looks_alike`]). The others are
    /// blended from those neighbours: an edge passes between rays that
    /// agree only where it cuts a sliver off the sample.
    fn trace_sub_rays(
        &self,
        samples: &[(usize, usize)],
        n: usize,
        slots: &[Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
    ) -> Vec<Vec<RayRecord>> {
        let own = |k: usize| slots[at(samples[k].0, samples[k].1)].as_ref().expect("marked samples have records");
        let own_index = (n % 2 == 1).then_some(n * n / 2);
        let even = |s: usize| (s % n).is_multiple_of(2) && (s / n).is_multiple_of(2);
        // The even positions around position s (s itself where it is even).
        let around = |s: usize| {
            let axis = |c: usize| if c % 2 == 1 { vec![c - 1, c + 1] } else { vec![c] };
            axis(s / n).into_iter().flat_map(|b| axis(s % n).into_iter().map(move |a| b * n + a)).collect::<Vec<usize>>()
        };
        let mut subs: Vec<Vec<Option<RayRecord>>> =
            (0..samples.len()).map(|k| (0..n * n).map(|s| (Some(s) == own_index).then(|| own(k).clone())).collect()).collect();
        let in_fallback: Vec<bool> = (0..samples.len()).map(|k| own(k).fallback).collect();
        let round = (samples, n, in_fallback.as_slice());
        self.trace_into(&mut subs, round, &|_, s| own_index.is_none() || even(s));
        let disks = &self.shader.shading().scene.disks;
        let blendable: Vec<Vec<bool>> = subs
            .iter()
            .enumerate()
            .map(|(k, sub)| {
                let alike = |q: usize| sub[q].as_ref().is_some_and(|r| same_class(r, own(k)) && looks_alike(r, own(k), disks));
                (0..n * n).map(|s| own_index.is_some() && around(s).into_iter().all(alike)).collect()
            })
            .collect();
        self.trace_into(&mut subs, round, &|k, s| !blendable[k][s]);
        subs.into_iter()
            .map(|sub| {
                (0..n * n)
                    .map(|s| {
                        sub[s].clone().unwrap_or_else(|| {
                            let parts: Vec<&RayRecord> =
                                around(s).into_iter().map(|q| sub[q].as_ref().expect("the even sub-rays are traced")).collect();
                            let w = 1.0 / parts.len() as f64;
                            self.blend(&parts.iter().map(|&r| (r, w)).collect::<Vec<_>>())
                        })
                    })
                    .collect()
            })
            .collect()
    }

    /// Traces the sub-rays still missing in `subs` (those of `samples[k]`,
    /// `n` × `n` each, at position s where `wanted(k, s)`) at the
    /// refinement's tolerance; `in_fallback[k]` says whether samples[k] is
    /// a fallback record (the shader's fallback then traces its rays at once).
    fn trace_into(
        &self,
        subs: &mut [Vec<Option<RayRecord>>],
        (samples, n, in_fallback): (&[(usize, usize)], usize, &[bool]),
        wanted: &dyn Fn(usize, usize) -> bool,
    ) {
        let asked: Vec<(usize, usize)> = subs
            .iter()
            .enumerate()
            .flat_map(|(k, sub)| sub.iter().enumerate().filter(move |(s, r)| r.is_none() && wanted(k, *s)).map(move |(s, _)| (k, s)))
            .collect();
        if asked.is_empty() {
            return;
        }
        let dirs: Vec<DVec3> =
            asked.iter().map(|&(k, s)| self.grid.direction_within(samples[k].0, samples[k].1, sub_offset(n, s))).collect();
        let fallback: Vec<bool> = asked.iter().map(|&(k, _)| in_fallback[k]).collect();
        let slack = self.settings.refine_slack;
        let traced = self.film.timed(Stage::Integration, || self.shader.lens_records_within(&dirs, &fallback, slack));
        for (&(k, s), r) in asked.iter().zip(traced) {
            self.film.count_traced(r.steps as u64, r.evaluations as u64);
            subs[k][s] = Some(r);
        }
    }

    /// The record of the ray along `dir`, through the point `(ox, oy)` of
    /// sample (i, j)'s area: bilinear among the four samples around it
    /// (which share the sample's class), as [`MapBand::fill`] interpolates
    /// (departures from the straight line on the sky, points themselves on
    /// a surface, in-plane points and redshifts on the disks).
    fn interpolate_within(
        &self,
        i: usize,
        j: usize,
        (ox, oy): (f64, f64),
        dir: DVec3,
        slots: &[Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
    ) -> RayRecord {
        let (tx, ty) = (ox - 0.5, oy - 0.5);
        let (ni, nj) = (if tx < 0.0 { i - 1 } else { i + 1 }, if ty < 0.0 { j - 1 } else { j + 1 });
        let (wx, wy) = (tx.abs(), ty.abs());
        let quad = [((i, j), (1.0 - wx) * (1.0 - wy)), ((ni, j), wx * (1.0 - wy)), ((i, nj), (1.0 - wx) * wy), ((ni, nj), wx * wy)];
        let get = |i: usize, j: usize| slots[at(i, j)].as_ref().expect("the neighbours of an interpolated sample have records");
        let mut rec = self.blend(&quad.map(|((qi, qj), w)| (get(qi, qj), w)));
        if rec.status == RayStatus::Sky {
            // On the sky, the departures from the straight lines are what is
            // smooth across the map's samples.
            let (mut exit, mut direction) = (DVec3::ZERO, DVec3::ZERO);
            for &((qi, qj), w) in &quad {
                let (e, d) = self.residual(get(qi, qj), qi, qj);
                exit += w * e;
                direction += w * d;
            }
            let sky = &self.shader.shading().scene.sky;
            let (se, sd) = self.straight_along(dir);
            rec.exit_point = sky.center + sky.radius * (se + exit).normalize_or_zero();
            rec.direction = (sd + direction).normalize_or_zero();
        }
        rec
    }

    /// The weighted mean of records of one class ([`same_class`]; weights
    /// summing to 1): their points on the sky sphere or a surface and their
    /// directions, each disk crossing's in-plane point and redshift; the
    /// first record's class and flags, no steps of its own.
    fn blend(&self, parts: &[(&RayRecord, f64)]) -> RayRecord {
        let mut rec = parts[0].0.clone();
        rec.steps = 0;
        rec.evaluations = 0;
        if matches!(rec.status, RayStatus::Sky | RayStatus::Hit) {
            rec.exit_point = parts.iter().map(|&(r, w)| w * r.exit_point).sum();
            rec.direction = parts.iter().map(|&(r, w)| w * r.direction).sum::<DVec3>().normalize_or_zero();
        }
        if rec.status == RayStatus::Sky {
            let sky = &self.shader.shading().scene.sky;
            rec.exit_point = sky.center + sky.radius * (rec.exit_point - sky.center).normalize_or_zero();
        }
        for (h, hit) in rec.hits.iter_mut().enumerate() {
            let (mut uv, mut redshift) = ([0.0; 2], 0.0);
            for &(r, w) in parts {
                let q = &r.hits[h];
                uv = [uv[0] + w * q.uv[0], uv[1] + w * q.uv[1]];
                redshift += w * q.redshift;
            }
            (hit.uv, hit.redshift) = (uv, redshift);
        }
        rec
    }

    /// The footprints on the disks of sample (i, j)'s crossings on their
    /// annuli, into `out` (one per crossing, None off the annulus): for each
    /// image axis, the step of the in-plane point to the neighbour whose
    /// crossing of the same index is of the same disk, the shorter of the
    /// two ([`difference`], as on the sky). `record` gives the records of a
    /// grid `width` wide with rows `j_lo ..= j_hi`.
    fn disk_footprints<'r>(
        &self,
        record: &dyn Fn(usize, usize) -> Option<&'r RayRecord>,
        (i, j): (usize, usize),
        width: usize,
        rows: (usize, usize),
        out: &mut Vec<Option<PlaneFootprint>>,
    ) {
        out.clear();
        let Some(rec) = record(i, j) else { return };
        let disks = &self.shader.shading().scene.disks;
        for (k, hit) in rec.hits.iter().enumerate() {
            if !disks[hit.disk as usize].plane.annulus_contains(hit.uv) {
                out.push(None);
                continue;
            }
            let point = |i: usize, j: usize| {
                let h = record(i, j)?.hits.get(k).filter(|h| h.disk == hit.disk)?;
                Some(DVec3::new(h.uv[0], h.uv[1], 0.0))
            };
            let steps = grid_footprint(&point, (i, j), width, rows).map(|f| f.map(|[a, b]| [b.x - a.x, b.y - a.y]));
            out.push(steps);
        }
    }

    /// Shade the band's samples of pixel rows `rows` (sample rows `span` in
    /// `slots`) from their records, in pixel order; the sky filtered over
    /// their footprints from `shown` (None: point sampled) and, when the map
    /// filters, the disks over theirs ([`MapBand::disk_footprints`]). The
    /// `marked` samples take their colours from `refined`
    /// ([`MapBand::refine`]), their geometry from their own records.
    fn shade(
        &self,
        rows: std::ops::Range<usize>,
        slots: &[Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
        span: (usize, usize),
        shown: Option<&SkyExits>,
        (marked, refined): (&[(usize, usize)], &[Option<RaySample>]),
    ) -> Vec<RaySample> {
        let shading = self.shader.shading();
        let filter_disks = self.settings.filter && shading.need_disk;
        let (mut next, mut on_disks) = (0, Vec::new());
        self.grid
            .pixel_order(rows)
            .map(|(i, j)| {
                let rec = slots[at(i, j)].as_ref().expect("the map covers every sample of its band");
                let colour = if marked.get(next) == Some(&(i, j)) {
                    next += 1;
                    refined[next - 1].as_ref()
                } else {
                    None
                };
                let doppler = if shading.observer.is_some() { shading.doppler(self.grid.direction(i, j)) } else { 1.0 };
                // A refined colour replaces this one: no filter is worth running for it.
                let footprint = if colour.is_none() { shown.and_then(|e| e.footprint(i, j)) } else { None };
                on_disks.clear();
                if filter_disks && colour.is_none() && !rec.hits.is_empty() {
                    self.disk_footprints(&|i, j| slots[at(i, j)].as_ref(), (i, j), self.grid.width(), span, &mut on_disks);
                }
                let mut sample = shading.shade_record(rec, footprint, &on_disks, doppler);
                if let Some(colour) = colour {
                    sample.take_colour(colour);
                }
                sample
            })
            .collect()
    }

    /// Where the straight line of sample (i, j) would leave the sky (unit
    /// vector from its centre), and its direction. The map interpolates the
    /// rays' departures from these, which are exact in flat space and smooth
    /// wherever lensing is, instead of the camera projection's own curvature.
    fn straight(&self, i: usize, j: usize) -> (DVec3, DVec3) {
        self.straight_along(self.grid.direction(i, j))
    }

    /// [`MapBand::straight`] of the camera ray along `d`.
    fn straight_along(&self, d: DVec3) -> (DVec3, DVec3) {
        let sky = &self.shader.shading().scene.sky;
        let oc = self.grid.camera.position - sky.center;
        let b = d.dot(oc);
        let t = -b + (b * b - (oc.length_squared() - sky.radius * sky.radius)).max(0.0).sqrt();
        ((oc + t * d) / sky.radius, d)
    }

    /// The exit point as a unit vector from the sky's centre, and the direction.
    fn unit_exit(&self, r: &RayRecord) -> (DVec3, DVec3) {
        ((r.exit_point - self.shader.shading().scene.sky.center).normalize_or_zero(), r.direction)
    }

    /// A traced sample's departure from its straight line.
    fn residual(&self, r: &RayRecord, i: usize, j: usize) -> (DVec3, DVec3) {
        let (e, d) = self.unit_exit(r);
        let (se, sd) = self.straight(i, j);
        (e - se, d - sd)
    }

    /// Whether the cell's nine traced rays share a class and its fill is
    /// within tolerance: its checks lie within tolerance of the bilinear
    /// prediction from its corners, or (with
    /// [`MapSettings::cubic_check`]) the fill's error bound from third
    /// differences ([`MapBand::cubic_error`]) is. Where it is, the width
    /// per disk hit of the band about the disk's edges in which the fill
    /// traces its samples instead (M in the disk's plane; 0 where no edge
    /// crosses the cell, none for the bilinear check's pass).
    fn smooth(&self, c: &Cell, known: &Traced) -> Option<Vec<f64>> {
        let get = |i, j| known.get(i, j).expect("nodes are traced before they are judged");
        let corner_at = c.corners();
        let corners = corner_at.map(|(i, j)| get(i, j));
        let (xn, nx) = c.xnodes();
        let (yn, ny) = c.ynodes();
        let first = corners[0];
        let nodes = || yn[..ny].iter().flat_map(|&j| xn[..nx].iter().map(move |&i| get(i, j)));
        if !nodes().all(|r| same_class(first, r)) {
            return None;
        }
        // An object smaller than the spacing of the nodes may lie between
        // them: a cell passes only where every node's path keeps clear of
        // every other object by half the cell's angular diagonal (twice the
        // farthest any of the cell's rays lies from a node, a quarter of
        // the diagonal, for rays that spread up to twice as fast as in flat
        // space; a clearance is measured to a factor of two from below).
        if nodes().any(|r| r.clearance.is_finite()) {
            let (a, b) = (self.grid.direction(c.i0, c.j0), self.grid.direction(c.i1, c.j1));
            let diagonal = a.angle_between(b);
            if nodes().any(|r| r.clearance < 0.5 * diagonal) {
                return None;
            }
        }
        // How far each hit stays off its disk's annulus over the cell's nodes
        // (0 where one of them is on it): a hit that stays off only has to
        // stay off, so its error may be up to half that, and its redshift is
        // never seen.
        let disks = &self.shader.shading().scene.disks;
        let margin: Vec<f64> = (0..first.hits.len())
            .map(|k| nodes().map(|r| off_annulus(&disks[r.hits[k].disk as usize].plane, r.hits[k].uv)).fold(f64::INFINITY, f64::min))
            .collect();
        let escaped = first.status == RayStatus::Sky;
        let hit = first.status == RayStatus::Hit;
        let eye = self.grid.camera.position;
        // Points' spacing per sample along the cell's edges, the closest
        // and the largest. A surface's largest (a lensed image is stretched
        // along one axis) is what a renderer's ray from an interpolated
        // point may be off by at most `HIT_TOLERANCE` of.
        let spacing = |p: [DVec3; 4]| {
            let (di, dj) = ((c.i1 - c.i0).max(1) as f64, (c.j1 - c.j0).max(1) as f64);
            [(p[1] - p[0]).length() / di, (p[3] - p[2]).length() / di, (p[2] - p[0]).length() / dj, (p[3] - p[1]).length() / dj]
                .into_iter()
                .fold((f64::INFINITY, 0.0), |(lo, hi): (f64, f64), d| (lo.min(d), hi.max(d)))
        };
        let footprint = if hit { spacing(corners.map(|r| r.exit_point)).1 } else { 0.0 };
        let tol = self.settings.tolerance;
        let disk_limit = |k: usize| self.settings.disk_tolerance.max(0.5 * margin[k]);
        let redshift_limit = |k: usize, z: f64| (margin[k] == 0.0).then(|| self.settings.redshift_tolerance * z.abs());
        let allowance = |r: &RayRecord| Allowance {
            sky: escaped.then_some(tol),
            surface: hit.then(|| ((r.exit_point - eye).length(), footprint)),
            disk: r.hits.iter().enumerate().map(|(k, h)| (disk_limit(k), redshift_limit(k, h.redshift))).collect(),
        };
        let res: Vec<(DVec3, DVec3)> = (0..4).map(|k| self.residual(corners[k], corner_at[k].0, corner_at[k].1)).collect();
        let bilinear_within = || {
            for &j in &yn[..ny] {
                for &i in &xn[..nx] {
                    let is_corner = (i == c.i0 || i == c.i1) && (j == c.j0 || j == c.j1);
                    if is_corner {
                        continue;
                    }
                    let r = get(i, j);
                    let tx = if c.i1 > c.i0 { (i - c.i0) as f64 / (c.i1 - c.i0) as f64 } else { 0.0 };
                    let ty = if c.j1 > c.j0 { (j - c.j0) as f64 / (c.j1 - c.j0) as f64 } else { 0.0 };
                    let w = [(1.0 - tx) * (1.0 - ty), tx * (1.0 - ty), (1.0 - tx) * ty, tx * ty];
                    let blend = |f: &dyn Fn(&RayRecord) -> DVec3| -> DVec3 { (0..4).map(|k| w[k] * f(corners[k])).sum() };
                    let mut err = FillError::default();
                    if escaped {
                        let (straight_exit, straight_dir) = self.straight(i, j);
                        let exit = (straight_exit + (0..4).map(|k| w[k] * res[k].0).sum::<DVec3>()).normalize_or_zero();
                        let dir = (straight_dir + (0..4).map(|k| w[k] * res[k].1).sum::<DVec3>()).normalize_or_zero();
                        err.exit = (exit - self.unit_exit(r).0).length();
                        err.dir = (dir - r.direction).length();
                    }
                    // A surface's point, and its tangent.
                    if hit {
                        err.exit = (blend(&|q| q.exit_point) - r.exit_point).length();
                        err.dir = (blend(&|q| q.direction).normalize_or_zero() - r.direction).length();
                    }
                    for (k, h) in r.hits.iter().enumerate() {
                        let uv = blend(&|q| DVec3::new(q.hits[k].uv[0], q.hits[k].uv[1], q.hits[k].redshift));
                        err.uv.push(((uv.x - h.uv[0]).powi(2) + (uv.y - h.uv[1]).powi(2)).sqrt());
                        err.redshift.push((uv.z - h.redshift).abs());
                    }
                    if !self.allows(&allowance(r), &err) {
                        return false;
                    }
                }
            }
            true
        };
        if bilinear_within() {
            return Some(Vec::new());
        }
        if !self.settings.cubic_check {
            return None;
        }
        // The cubic bound: against the nearest surface point, the smallest
        // redshifts, and a fraction of the points' spacing on the sky and
        // the disks.
        let err = self.cubic_error(c, first, known)?;
        let near = nodes().map(|r| (r.exit_point - eye).length()).fold(f64::INFINITY, f64::min);
        let allowance = Allowance {
            sky: escaped.then(|| tol.min(CUBIC_FOOTPRINT_TOLERANCE * spacing(corners.map(|r| self.unit_exit(r).0)).0)),
            surface: hit.then_some((near, footprint)),
            disk: (0..first.hits.len())
                .map(|k| {
                    let uv = spacing(corners.map(|r| DVec3::new(r.hits[k].uv[0], r.hits[k].uv[1], 0.0))).0;
                    let z = nodes().map(|r| r.hits[k].redshift.abs()).fold(f64::INFINITY, f64::min);
                    let limit = self.settings.disk_tolerance.min(CUBIC_FOOTPRINT_TOLERANCE * uv).max(0.5 * margin[k]);
                    (limit, redshift_limit(k, z))
                })
                .collect(),
        };
        if !(err.is_finite() && self.allows(&allowance, &err)) {
            return None;
        }
        // Where a disk's edge crosses the cell, which side of it a filled
        // sample lies on is decided from its interpolated point: within the
        // bound of the edge it is traced instead.
        let edge_bands = (0..first.hits.len())
            .map(|k| {
                let on = |r: &RayRecord| disks[r.hits[k].disk as usize].plane.annulus_contains(r.hits[k].uv);
                if margin[k] == 0.0 && !nodes().all(on) {
                    err.uv[k]
                } else {
                    0.0
                }
            })
            .collect();
        Some(edge_bands)
    }

    /// Whether an interpolated sample off by `err` is within `a`.
    fn allows(&self, a: &Allowance, err: &FillError) -> bool {
        let tol = self.settings.tolerance;
        if a.sky.is_some_and(|limit| err.exit > limit || err.dir > limit) {
            return false;
        }
        // A surface's point counts as an angle seen from the camera and in
        // its points' spacing.
        if let Some((distance, footprint)) = a.surface {
            if !(err.exit / distance <= tol && err.exit <= HIT_TOLERANCE * footprint) || err.dir > tol {
                return false;
            }
        }
        a.disk
            .iter()
            .zip(err.uv.iter().zip(&err.redshift))
            .all(|(&(uv_limit, z_limit), (&uv, &z))| uv <= uv_limit && z_limit.is_none_or(|limit| z <= limit))
    }

    /// A bound on the error of the cell's biquadratic fill, from third
    /// differences: along each axis where the cell has a midpoint, each
    /// line of its nodes and the next node beyond the cell on either side
    /// (at the nodes' spacing, traced, and of the cell's class) give the
    /// third derivative there, and the quadratic's remainder
    /// ([`QUADRATIC_REMAINDER`], with [`THIRD_DIFFERENCE_MARGIN`]) the error
    /// along that line; the larger side's, the largest line's. The two axes' add, the second grown by
    /// the first axis's interpolation ([`QUADRATIC_LEBESGUE`]). None where
    /// an axis has no such side (the cell's checks then decide alone).
    fn cubic_error(&self, c: &Cell, first: &RayRecord, known: &Traced) -> Option<FillError> {
        let value_at = |i: usize, j: usize| -> Option<NodeValue> {
            let r = known.get(i, j)?;
            same_class(first, r).then(|| self.node_value(r, i, j))
        };
        let (xn, nx) = c.xnodes();
        let (yn, ny) = c.ynodes();
        let mut axes: Vec<FillError> = Vec::with_capacity(2);
        for along_x in [true, false] {
            let ((ax, na), (lines, nl)) = if along_x { ((xn, nx), (yn, ny)) } else { ((yn, ny), (xn, nx)) };
            if na < 3 {
                continue;
            }
            let h = ax[1] - ax[0];
            if ax[2] - ax[1] != h {
                return None;
            }
            let point = |t: usize, line: usize| if along_x { (t, line) } else { (line, t) };
            // The largest third difference over the lines, with the nodes
            // in `order` along the axis; None where one is missing.
            let side = |order: [usize; 4]| -> Option<FillError> {
                let mut worst: Option<FillError> = None;
                for &line in &lines[..nl] {
                    let v: Vec<NodeValue> = order.iter().map(|&t| point(t, line)).map(|(i, j)| value_at(i, j)).collect::<Option<_>>()?;
                    let d3 = FillError::third_difference([&v[0], &v[1], &v[2], &v[3]]);
                    worst = Some(match worst {
                        Some(w) => w.max(&d3),
                        None => d3,
                    });
                }
                worst
            };
            let before = ax[0].checked_sub(h).and_then(|b| side([b, ax[0], ax[1], ax[2]]));
            let after = side([ax[0], ax[1], ax[2], ax[2] + h]);
            axes.push(match (before, after) {
                (Some(b), Some(a)) => b.max(&a),
                (Some(e), None) | (None, Some(e)) => e,
                (None, None) => return None,
            });
        }
        let mut axes = axes.into_iter();
        let mut total = axes.next()?;
        if let Some(second) = axes.next() {
            total = total.scaled_sum(&second, QUADRATIC_LEBESGUE);
        }
        Some(total.scaled(THIRD_DIFFERENCE_MARGIN * QUADRATIC_REMAINDER))
    }

    /// [`NodeValue`] of traced record `r` at sample (i, j).
    fn node_value(&self, r: &RayRecord, i: usize, j: usize) -> NodeValue {
        let hits = r.hits.iter().map(|h| [h.uv[0], h.uv[1], h.redshift]).collect();
        let (exit, dir) = if r.status == RayStatus::Hit { (r.exit_point, r.direction) } else { self.residual(r, i, j) };
        NodeValue { exit, dir, hits }
    }

    /// Fill the samples the cell owns that are not traced, by biquadratic
    /// (Lagrange) interpolation through its traced nodes. A cell owns
    /// [i0, i1) × [j0, j1), its right edge where it is the grid's last
    /// column (of `gw`), and its bottom edge where it is the band's last row
    /// `j_hi` (so the band knows that row when it compares neighbours; the
    /// next band shades it). Samples whose interpolated point on disk k lies
    /// within `edge_bands[k]` of the disk's edges go to `near_edges`, to be
    /// traced.
    fn fill(
        &self,
        c: &Cell,
        slots: &mut [Option<RayRecord>],
        at: &dyn Fn(usize, usize) -> usize,
        (gw, j_hi): (usize, usize),
        edge_bands: &[f64],
        near_edges: &mut Vec<(usize, usize)>,
    ) {
        let (xn, nx) = c.xnodes();
        let (yn, ny) = c.ynodes();
        let i_end = if c.i1 == gw - 1 { c.i1 + 1 } else { c.i1 };
        let j_end = if c.j1 == j_hi { c.j1 + 1 } else { c.j1 };
        let template = slots[at(c.i0, c.j0)].clone().expect("corners are traced");
        let center = self.shader.shading().scene.sky.center;
        let radius = self.shader.shading().scene.sky.radius;
        let shadow = template.status == RayStatus::Captured && template.hits.is_empty();
        let disks = &self.shader.shading().scene.disks;
        // The nodes' values once: departures of the exit point (unit vector)
        // and direction from the straight line, per-hit uv and redshift.
        let mut node_vals: Vec<NodeValue> = Vec::with_capacity(nx * ny);
        for &j in &yn[..ny] {
            for &i in &xn[..nx] {
                node_vals.push(self.node_value(slots[at(i, j)].as_ref().expect("nodes are traced"), i, j));
            }
        }
        let mut filled = 0u64;
        // The weights along x, once per column rather than per sample.
        let wxs: Vec<[f64; 3]> = (c.i0..i_end).map(|i| lagrange(&xn, nx, i)).collect();
        for j in c.j0..j_end {
            let wy = lagrange(&yn, ny, j);
            for i in c.i0..i_end {
                if slots[at(i, j)].is_some() {
                    continue;
                }
                // The band's last row is the next band's to count.
                filled += (j < j_hi || j_hi + 1 == self.grid.height()) as u64;
                let mut rec = template.clone();
                rec.steps = 0;
                rec.evaluations = 0;
                if !shadow {
                    let wx = wxs[i - c.i0];
                    let mut exit = DVec3::ZERO;
                    let mut dir = DVec3::ZERO;
                    for h in rec.hits.iter_mut() {
                        (h.uv, h.redshift) = ([0.0; 2], 0.0);
                    }
                    for b in 0..ny {
                        for a in 0..nx {
                            let w = wx[a] * wy[b];
                            let v = &node_vals[b * nx + a];
                            exit += w * v.exit;
                            dir += w * v.dir;
                            for (h, v) in rec.hits.iter_mut().zip(&v.hits) {
                                h.uv = [h.uv[0] + w * v[0], h.uv[1] + w * v[1]];
                                h.redshift += w * v[2];
                            }
                        }
                    }
                    let near_edge = rec.hits.iter().zip(edge_bands).any(|(h, &band)| {
                        let plane = &disks[h.disk as usize].plane;
                        let r = (h.uv[0] * h.uv[0] + h.uv[1] * h.uv[1]).sqrt();
                        (r - plane.inner).abs() < band || (r - plane.outer).abs() < band
                    });
                    if near_edge {
                        near_edges.push((i, j));
                    }
                    if rec.status == RayStatus::Sky {
                        let (se, sd) = self.straight(i, j);
                        rec.exit_point = center + radius * (se + exit).normalize_or_zero();
                        rec.direction = (sd + dir).normalize_or_zero();
                    } else if rec.status == RayStatus::Hit {
                        rec.exit_point = exit;
                        rec.direction = dir.normalize_or_zero();
                    }
                }
                slots[at(i, j)] = Some(rec);
            }
        }
        if shadow {
            self.film.count_shadow_filled(filled);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Node values along one axis at sample x: a cubic and a sine.
    fn value(x: usize) -> NodeValue {
        let x = x as f64;
        NodeValue {
            exit: DVec3::new(1e-6 * x.powi(3), 0.0, 0.0),
            dir: DVec3::new((0.2 * x).sin(), 0.0, 0.0),
            hits: vec![[x.powi(3), 0.0, 0.0]],
        }
    }

    /// The largest error of the quadratic through nodes 4, 8, 12 of `f`,
    /// over the samples between them.
    fn quadratic_error(f: &dyn Fn(usize) -> f64) -> f64 {
        let xs = [4, 8, 12];
        (4..=12)
            .map(|x| {
                let w = lagrange(&xs, 3, x);
                (w[0] * f(4) + w[1] * f(8) + w[2] * f(12) - f(x)).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_third_difference_bound_holds_on_a_cubic_and_a_sine() {
        // As `cubic_error` takes it: the larger side's, with the margin.
        let v = [0, 4, 8, 12, 16].map(value);
        let sides = [[&v[0], &v[1], &v[2], &v[3]], [&v[1], &v[2], &v[3], &v[4]]].map(FillError::third_difference);
        let bound = sides[0].clone().max(&sides[1]).scaled(THIRD_DIFFERENCE_MARGIN * QUADRATIC_REMAINDER);
        // On a cubic the remainder is exact: its largest size (between the
        // samples, which come within 3 % of it) is the bound without the
        // margin.
        let cubic = quadratic_error(&|x| (x as f64).powi(3));
        let exact = bound.uv[0] / THIRD_DIFFERENCE_MARGIN;
        assert!(cubic <= exact && cubic >= 0.97 * exact, "{cubic} against {exact}");
        assert!((bound.exit - 1e-6 * bound.uv[0]).abs() < 1e-12 * bound.uv[0]);
        // A sine whose third derivative changes sign inside the span.
        let sine = quadratic_error(&|x| (0.2 * x as f64).sin());
        assert!(sine <= bound.dir && sine >= 0.1 * bound.dir, "{sine} against {}", bound.dir);
    }
}
