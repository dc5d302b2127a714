//! Stars as points. A star has no extent, so painting it into a sky texture
//! smears it into arcs where lensing magnifies and loses it where lensing
//! demagnifies. Here each star is found in every image the render made of
//! it and splatted there with a pixel-filter kernel, its flux multiplied by
//! that image's magnification.
//!
//! The images come from the rendered exit points: the pixel centres form
//! triangles, each mapping onto a small spherical triangle of exit
//! directions from the sky's centre. A star inside one has an image at the
//! same barycentric point of the pixel triangle, with magnification
//! μ = Ω_image/Ω_source, the two triangles' solid angles (the image's in
//! the camera's own frame, so aberration is part of μ). A triangle whose
//! corners are not all on the sky, which spans more than
//! `MAX_TRIANGLE_SPREAD` or `MAX_STRETCH` pixels of sky, or whose two halves map with different
//! orientation or magnifications more than `MAX_HALF_RATIO` apart, is
//! unresolved (across a shadow edge or a critical curve, around a lens's
//! centre) and yields no image.

use glam::DVec3;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::disk::blackbody_rgb;
use crate::output::{Image, Pass};

/// A point source on the sky: its direction from the sky's centre, its
/// flux (∫ radiance dΩ of its brightest channel, unlensed and at rest) and
/// its colour temperature.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Star {
    pub direction: DVec3,
    pub flux: f64,
    pub temperature: f64,
}

/// A procedural star field (`sky.stars`).
#[derive(Clone, Debug, PartialEq)]
pub struct StarField {
    pub seed: u64,
    /// Stars per square degree over the whole sky.
    pub density: f64,
    /// The faintest star's flux, in units of `FAINTEST_FLUX`.
    pub brightness: f64,
    /// Cumulative counts N(> F) ∝ F^{−slope} (1.5 for stars spread evenly
    /// through Euclidean space), cut at `DYNAMIC_RANGE` × the faintest.
    pub slope: f64,
}

impl Default for StarField {
    fn default() -> Self {
        StarField { seed: 1, density: 0.5, brightness: 1.0, slope: 1.5 }
    }
}

/// Flux of the faintest star at brightness 1: the radiance 0.2 spread over
/// one pixel of a 60° × 1080-row camera ((π/3 / 1080)² sr).
pub const FAINTEST_FLUX: f64 = 0.2 * (std::f64::consts::FRAC_PI_3 / 1080.0) * (std::f64::consts::FRAC_PI_3 / 1080.0);

/// Brightest star over faintest.
pub const DYNAMIC_RANGE: f64 = 1e4;

/// Most stars a field may hold (10⁷: about 240 per square degree).
pub const MAX_STARS: usize = 10_000_000;

/// Square degrees on the whole sphere.
pub const SPHERE_SQUARE_DEGREES: f64 = 41_252.96;

/// Widest spread of sky (radians from its centre) a pixel triangle may map
/// onto and still be trusted to image a star.
pub const MAX_TRIANGLE_SPREAD: f64 = 0.05;

/// Most pixel diagonals (at the image centre) of sky a pixel quad may
/// span: more means a demagnification beyond 1/32² ≈ 10⁻³, where a linear
/// map of the quad is no longer to be trusted (around a lens's centre it
/// maps the quad onto the inside of a circle whose outside is the truth).
pub const MAX_STRETCH: f64 = 32.0;

/// Largest ratio between the sky areas of a pixel quad's two triangles for
/// the quad to be trusted: a larger one means the Jacobian changes too much
/// within a pixel (a critical curve, a lens's centre) for a linear map.
pub const MAX_HALF_RATIO: f64 = 2.0;

/// Standard deviation of the Gaussian splat, in pixels; it is cut off
/// `SPLAT_RADIUS` pixels from the image point and normalised over what is
/// left, so each image keeps its flux exactly.
pub const SPLAT_SIGMA: f64 = 0.6;
/// Images whose splat could raise no pixel's radiance by this much are
/// left out: a third of the smallest step of an 8-bit sRGB picture
/// (linear 1e-4 encodes as 0.33/255): only images far fainter than the
/// faintest star seen directly.
pub const FAINTEST_SHOWN: f64 = 1e-4;
pub const SPLAT_RADIUS: i64 = 2;

/// SplitMix64: a small, fast, well-mixed generator, so a seed gives the
/// same field on every platform.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1].
    fn unit(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
}

impl StarField {
    /// The stars this field holds, the same for the same settings.
    pub fn stars(&self) -> Vec<Star> {
        let count = ((self.density * SPHERE_SQUARE_DEGREES).round() as usize).min(MAX_STARS);
        let mut rng = SplitMix(self.seed);
        let faintest = FAINTEST_FLUX * self.brightness;
        (0..count)
            .map(|_| {
                let z = 2.0 * rng.unit() - 1.0;
                let phi = std::f64::consts::TAU * rng.unit();
                let r = (1.0 - z * z).max(0.0).sqrt();
                // Inverse transform of N(> F) ∝ F^{−slope} between the faintest and DYNAMIC_RANGE times it.
                let floor = DYNAMIC_RANGE.powf(-self.slope);
                let u = floor + (1.0 - floor) * rng.unit();
                let flux = faintest * u.powf(-1.0 / self.slope);
                // Colour temperatures 3000–12000 K, log-uniform.
                let temperature = 3000.0 * 4f64.powf(rng.unit());
                Star { direction: DVec3::new(r * phi.cos(), r * phi.sin(), z), flux, temperature }
            })
            .collect()
    }
}

/// Solid angle of the spherical triangle with unit corners a, b, c
/// (Van Oosterom and Strackee, IEEE Trans. Biomed. Eng. 30, 1983).
pub fn solid_angle(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let numerator = a.dot(b.cross(c)).abs();
    let denominator = 1.0 + a.dot(b) + b.dot(c) + c.dot(a);
    2.0 * numerator.atan2(denominator)
}

/// Stars binned by direction in a uniform grid of cubes over [−1, 1]³: a
/// query for a small cap is a box of a few cells, with no trigonometry.
struct Bins {
    /// Cells along each axis, and the cell size.
    n: usize,
    size: f64,
    start: Vec<u32>,
    order: Vec<u32>,
    /// The stars' directions in `order`, so that a cell's are contiguous.
    dirs: Vec<DVec3>,
}

/// Most cells along an axis (160³ cells: 16 MB of offsets).
const MAX_CELLS: usize = 160;

impl Bins {
    fn new(stars: &[Star]) -> Bins {
        // Cells about twice the mean spacing of the stars on the sphere.
        let spacing = (4.0 * std::f64::consts::PI / stars.len().max(1) as f64).sqrt();
        let n = ((2.0 / (2.0 * spacing)).ceil() as usize).clamp(1, MAX_CELLS);
        let size = 2.0 / n as f64;
        let mut bins = Bins { n, size, start: vec![0; n * n * n + 1], order: vec![0; stars.len()], dirs: Vec::new() };
        let cells: Vec<usize> = stars.iter().map(|s| bins.cell(s.direction)).collect();
        for &c in &cells {
            bins.start[c + 1] += 1;
        }
        for i in 1..bins.start.len() {
            bins.start[i] += bins.start[i - 1];
        }
        let mut fill = bins.start.clone();
        for (k, &c) in cells.iter().enumerate() {
            bins.order[fill[c] as usize] = k as u32;
            fill[c] += 1;
        }
        bins.dirs = bins.order.iter().map(|&k| stars[k as usize].direction).collect();
        bins
    }

    fn axis(&self, v: f64) -> usize {
        (((v + 1.0) / self.size).max(0.0) as usize).min(self.n - 1)
    }

    fn cell(&self, d: DVec3) -> usize {
        (self.axis(d.z) * self.n + self.axis(d.y)) * self.n + self.axis(d.x)
    }

    /// Every star whose direction d has d·c ≥ `cos_reach`, given the
    /// matching straight-line distance `chord`, with its direction.
    fn near(&self, c: DVec3, cos_reach: f64, chord: f64, visit: &mut dyn FnMut(u32, DVec3)) {
        let (lo, hi) = (c - DVec3::splat(chord), c + DVec3::splat(chord));
        for z in self.axis(lo.z)..=self.axis(hi.z) {
            for y in self.axis(lo.y)..=self.axis(hi.y) {
                let row = (z * self.n + y) * self.n;
                let (x0, x1) = (row + self.axis(lo.x), row + self.axis(hi.x));
                for i in self.start[x0] as usize..self.start[x1 + 1] as usize {
                    if self.dirs[i].dot(c) >= cos_reach {
                        visit(self.order[i], self.dirs[i]);
                    }
                }
            }
        }
    }
}

/// One image of a star: where it lands (pixel coordinates, (0, 0) the
/// top-left corner), its magnification, and which star it is.
#[derive(Clone, Copy, Debug)]
pub struct StarImage {
    pub x: f64,
    pub y: f64,
    pub magnification: f64,
    pub star: u32,
}

/// What the splat reads of a finished render: per pixel, whether the ray
/// reached the sky, and the exit point's direction from the sky's centre.
pub struct SkyHits {
    pub width: usize,
    pub height: usize,
    /// Unit exit directions, NaN where the ray did not reach the sky (f32:
    /// the Position pass they come from holds no more).
    exits: Vec<[f32; 3]>,
}

impl SkyHits {
    /// From the Position and Status passes of a render.
    pub fn from_passes(position: &Image, status: &Image, sky_center: DVec3) -> SkyHits {
        let (w, h) = (position.width, position.height);
        let exits = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let p = &position.data[3 * i..3 * i + 3];
                let exit = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - sky_center;
                match (status.data[i] == 0.0).then(|| exit.try_normalize()).flatten() {
                    Some(d) => [d.x as f32, d.y as f32, d.z as f32],
                    None => [f32::NAN; 3],
                }
            })
            .collect();
        SkyHits { width: w, height: h, exits }
    }

    /// The unit exit direction at pixel (col, row), None off the sky.
    #[inline]
    fn exit(&self, col: usize, row: usize) -> Option<DVec3> {
        let [x, y, z] = self.exits[row * self.width + col];
        (!x.is_nan()).then(|| DVec3::new(x as f64, y as f64, z as f64))
    }
}

/// Every image of every star in `stars` that the render `hits` resolved,
/// seen through `camera` (whose frame directions give the images' solid
/// angles), in no particular order.
pub fn find_images(stars: &[Star], camera: &Camera, hits: &SkyHits) -> Vec<StarImage> {
    if stars.is_empty() || hits.width < 2 || hits.height < 2 {
        return Vec::new();
    }
    let bins = Bins::new(stars);
    let (w, h) = (hits.width, hits.height);
    let frame = |x: f64, y: f64| camera.frame_direction(x / w as f64, y / h as f64);
    let (cx, cy) = (0.5 * w as f64, 0.5 * h as f64);
    let pixel = frame(cx, cy).angle_between(frame(cx + 1.0, cy + 1.0));
    let max_spread = MAX_TRIANGLE_SPREAD.min(MAX_STRETCH * pixel);
    let cos_max_spread = max_spread.cos();
    // Stars near each block of BLOCK × BLOCK quads, found once for the
    // block, then for each quarter of it from the block's: most blocks and
    // quarters have none, and their quads are skipped.
    let blocks_down = (h - 1).div_ceil(BLOCK);
    let quads = |cols: std::ops::Range<usize>, rows: std::ops::Range<usize>, near: Option<&[(u32, DVec3)]>, found: &mut Vec<StarImage>| {
        for row in rows {
            for col in cols.clone() {
                let candidates = |c: DVec3, cos_reach: f64, chord: f64, visit: &mut dyn FnMut(u32, DVec3)| match near {
                    Some(list) => list.iter().filter(|(_, d)| d.dot(c) >= cos_reach).for_each(|&(k, d)| visit(k, d)),
                    None => bins.near(c, cos_reach, chord, visit),
                };
                quad_images(hits, camera, cos_max_spread, col, row, &candidates, found);
            }
        }
    };
    (0..blocks_down)
        .into_par_iter()
        .flat_map_iter(|band| {
            let mut found = Vec::new();
            let rows = band * BLOCK..((band + 1) * BLOCK).min(h - 1);
            for block in 0..(w - 1).div_ceil(BLOCK) {
                let cols = block * BLOCK..((block + 1) * BLOCK).min(w - 1);
                let Some((centre, cos_spread)) =
                    cap(hits, cols.clone(), rows.clone()).filter(|&(_, c)| c > (BLOCK as f64 * max_spread).cos())
                else {
                    quads(cols, rows.clone(), None, &mut found);
                    continue;
                };
                let cos_reach = cos_spread - 1e-12;
                let mut near = Vec::new();
                bins.near(centre, cos_reach, (2.0 - 2.0 * cos_reach).max(0.0).sqrt(), &mut |k, d| near.push((k, d)));
                if near.is_empty() {
                    continue;
                }
                let half = BLOCK / 2;
                for sub_rows in [rows.start..(rows.start + half).min(rows.end), (rows.start + half).min(rows.end)..rows.end] {
                    for sub_cols in [cols.start..(cols.start + half).min(cols.end), (cols.start + half).min(cols.end)..cols.end] {
                        if sub_rows.is_empty() || sub_cols.is_empty() {
                            continue;
                        }
                        let Some((c, cos_sub)) = cap(hits, sub_cols.clone(), sub_rows.clone()) else {
                            quads(sub_cols, sub_rows.clone(), Some(&near), &mut found);
                            continue;
                        };
                        let sub: Vec<(u32, DVec3)> = near.iter().copied().filter(|(_, d)| d.dot(c) >= cos_sub - 1e-12).collect();
                        if !sub.is_empty() {
                            quads(sub_cols, sub_rows.clone(), Some(&sub), &mut found);
                        }
                    }
                }
            }
            found
        })
        .collect()
}

/// Offers the stars near a cap (centre, cos_reach, chord) to a visitor.
type Candidates<'a> = dyn Fn(DVec3, f64, f64, &mut dyn FnMut(u32, DVec3)) + 'a;

/// A quad's tangent plane and its corners projected there, once trusted.
type QuadProjection = Option<(TangentPlane, [(f64, f64); 4])>;

/// Pixel quads per side of the blocks `find_images` looks up stars for.
const BLOCK: usize = 8;

/// The cap holding every exit direction of the quads `cols` × `rows`: its
/// centre and the cosine of its radius; None where a corner missed the sky.
fn cap(hits: &SkyHits, cols: std::ops::Range<usize>, rows: std::ops::Range<usize>) -> Option<(DVec3, f64)> {
    let mut sum = DVec3::ZERO;
    for r in rows.start..=rows.end {
        for c in cols.start..=cols.end {
            sum += hits.exit(c, r)?;
        }
    }
    let centre = sum.try_normalize()?;
    let mut cos_spread: f64 = 1.0;
    for r in rows.start..=rows.end {
        for c in cols.start..=cols.end {
            cos_spread = cos_spread.min(centre.dot(hits.exit(c, r)?));
        }
    }
    Some((centre, cos_spread))
}

/// The images in the pixel quad whose top-left corner is pixel (col, row),
/// of the stars `candidates` offers for a cap (centre, cos_reach, chord).
fn quad_images(
    hits: &SkyHits,
    camera: &Camera,
    cos_max_spread: f64,
    col: usize,
    row: usize,
    candidates: &Candidates,
    found: &mut Vec<StarImage>,
) {
    let (w, h) = (hits.width as f64, hits.height as f64);
    let frame = |x: f64, y: f64| camera.frame_direction(x / w, y / h);
    let at = |c: usize, r: usize| hits.exit(c, r);
    let (Some(e00), Some(e10), Some(e01), Some(e11)) = (at(col, row), at(col + 1, row), at(col, row + 1), at(col + 1, row + 1)) else {
        return;
    };
    let Some((centre, cos_spread)) = cap(hits, col..col + 1, row..row + 1) else { return };
    if !(cos_spread > cos_max_spread) {
        return;
    }
    let cos_reach = cos_spread - 1e-12;
    let chord = (2.0 - 2.0 * cos_reach).max(0.0).sqrt();
    let (x0, y0) = (col as f64 + 0.5, row as f64 + 0.5);
    let corners = [(e00, 0.0, 0.0), (e10, 1.0, 0.0), (e11, 1.0, 1.0), (e01, 0.0, 1.0)];
    let mut pixel_frame: Option<[DVec3; 4]> = None;
    // The quad's projection and whether to trust it, worked out for
    // the few quads a star falls near.
    let mut quad: Option<QuadProjection> = None;
    candidates(centre, cos_reach, chord, &mut |k, q| {
        let Some((plane, p)) = quad.get_or_insert_with(|| {
            let plane = TangentPlane::at(centre);
            let p = [e00, e10, e11, e01].map(|e| plane.project(e));
            // Both halves of a resolved quad map with the same
            // orientation and nearly the same magnification; across a
            // critical curve or around a lens's centre they do not.
            let (a1, a2) = (signed_area(p[0], p[1], p[2]), signed_area(p[0], p[2], p[3]));
            let trusted = a1 * a2 > 0.0 && a1.abs().max(a2.abs()) <= MAX_HALF_RATIO * a1.abs().min(a2.abs());
            trusted.then_some((plane, p))
        }) else {
            return;
        };
        let p = *p;
        let pq = plane.project(q);
        for tri in [[0, 1, 2], [0, 2, 3]] {
            let Some(l) = barycentric(pq, tri.map(|i| p[i])) else { continue };
            let [a, b, c] = tri.map(|i| corners[i]);
            let f = pixel_frame.get_or_insert_with(|| [frame(x0, y0), frame(x0 + 1.0, y0), frame(x0 + 1.0, y0 + 1.0), frame(x0, y0 + 1.0)]);
            // det J = source area over image solid angle, both by central
            // differences at the corners, interpolated to the image point:
            // it changes by tens of per cent per pixel near a critical
            // curve, where the triangle's mean would be that far off.
            let at = |t: (DVec3, f64, f64)| {
                let (c, r) = (col + t.1 as usize, row + t.2 as usize);
                Some(source_area_density(hits, c, r)? / camera.pixel_solid_angle((c as f64 + 0.5) / w, (r as f64 + 0.5) / h))
            };
            let magnification = match (at(a), at(b), at(c)) {
                (Some(ja), Some(jb), Some(jc)) => 1.0 / (l[0] * ja + l[1] * jb + l[2] * jc),
                _ => solid_angle(f[tri[0]], f[tri[1]], f[tri[2]]) / solid_angle(a.0, b.0, c.0),
            }
            .abs();
            if magnification.is_finite() {
                found.push(StarImage {
                    x: x0 + l[0] * a.1 + l[1] * b.1 + l[2] * c.1,
                    y: y0 + l[0] * a.2 + l[1] * b.2 + l[2] * c.2,
                    magnification,
                    star: k,
                });
            }
            // The two triangles share an edge: one image per quad and star.
            break;
        }
    });
}

/// The source sky's signed area per pixel² at pixel (col, row), by central
/// differences of the exit directions (negative where the image is
/// mirrored). None at the image's edge or beside a ray that did not reach
/// the sky.
fn source_area_density(hits: &SkyHits, col: usize, row: usize) -> Option<f64> {
    let (w, h) = (hits.width, hits.height);
    if col == 0 || row == 0 || col + 1 >= w || row + 1 >= h {
        return None;
    }
    let e = |c: usize, r: usize| hits.exit(c, r);
    let (centre, right, left, down, up) = (e(col, row)?, e(col + 1, row)?, e(col - 1, row)?, e(col, row + 1)?, e(col, row - 1)?);
    Some(0.25 * centre.dot((right - left).cross(down - up)))
}

/// The gnomonic projection onto the plane tangent to the sphere at a unit
/// direction: it maps great circles to straight lines, so a spherical
/// triangle's inside is the inside of its projection, whichever quad's
/// centre it is seen from.
struct TangentPlane {
    centre: DVec3,
    u: DVec3,
    v: DVec3,
}

impl TangentPlane {
    fn at(centre: DVec3) -> TangentPlane {
        let u = centre.any_orthonormal_vector();
        TangentPlane { centre, u, v: centre.cross(u) }
    }
    fn project(&self, d: DVec3) -> (f64, f64) {
        let s = d / d.dot(self.centre);
        (s.dot(self.u), s.dot(self.v))
    }
}

fn signed_area(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> f64 {
    (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
}

/// Barycentric coordinates of q in the projected triangle `t`; None outside it.
fn barycentric(q: (f64, f64), t: [(f64, f64); 3]) -> Option<[f64; 3]> {
    let area = signed_area(t[0], t[1], t[2]);
    if area == 0.0 {
        return None;
    }
    let l0 = signed_area(q, t[1], t[2]) / area;
    let l1 = signed_area(t[0], q, t[2]) / area;
    let l2 = 1.0 - l0 - l1;
    (l0 >= 0.0 && l1 >= 0.0 && l2 >= 0.0).then_some([l0, l1, l2])
}

/// The stars' radiance (linear RGB, `width` × `height`, row 0 at the top):
/// each image splatted with the Gaussian kernel, flux × magnification ×
/// D⁴ in the colour of a blackbody at D × its temperature, D the camera's
/// Doppler factor along the image's direction (1 at rest), divided by each
/// pixel's solid angle so that radiance × solid angle sums to the flux;
/// and how many images were drawn (those that could raise no pixel by
/// [`FAINTEST_SHOWN`] are not).
pub fn splat(stars: &[Star], images: &[StarImage], camera: &Camera, brightness: f32) -> (Image, usize) {
    const SIDE: usize = (2 * SPLAT_RADIUS + 1) as usize;
    let (w, h) = (camera.width, camera.height);
    // The solid angle of the pixel an image falls in, for its whole splat:
    // a pinhole's changes by about 1 % a pixel at the edge of a 60° field,
    // and the kernel keeps almost all its weight within a pixel.
    let pixel_solid_angle = |x: f64, y: f64| camera.pixel_solid_angle((x.floor() + 0.5) / w as f64, (y.floor() + 0.5) / h as f64);
    // Each image's kernel, worked out in parallel; then added in order, so
    // the sum is the same on any number of threads.
    // (column, row of the pixel the image is in, its RGB over the kernel's
    // weight, the kernel's factors along x and along y from the top-left).
    type Kernel = (i64, i64, [f64; 3], [f64; SIDE], [f64; SIDE]);
    let kernels: Vec<Option<Kernel>> = images
        .par_iter()
        .map(|im| {
            let star = &stars[im.star as usize];
            let doppler = match &camera.observer {
                Some(o) => o.doppler(camera.direction(im.x / w as f64, im.y / h as f64)),
                None => 1.0,
            };
            let colour = blackbody_rgb(star.temperature * doppler);
            let flux = star.flux * im.magnification * doppler.powi(4) * brightness as f64;
            let omega = pixel_solid_angle(im.x, im.y);
            // No pixel can gain more than the whole flux over its solid angle.
            let brightest = colour.iter().fold(0.0f32, |m, &c| m.max(c)) as f64;
            if !(flux.is_finite() && omega > 0.0) || flux * brightest < FAINTEST_SHOWN * omega {
                return None;
            }
            let (cx, cy) = (im.x.floor() as i64, im.y.floor() as i64);
            // The Gaussian is separable: one factor per column and per row
            // (zero off the image).
            let factors = |centre: i64, at: f64, size: usize| {
                std::array::from_fn::<f64, SIDE, _>(|k| {
                    let p = centre + k as i64 - SPLAT_RADIUS;
                    let d = p as f64 + 0.5 - at;
                    if p >= 0 && p < size as i64 {
                        (-(d * d) / (2.0 * SPLAT_SIGMA * SPLAT_SIGMA)).exp()
                    } else {
                        0.0
                    }
                })
            };
            let (gx, gy) = (factors(cx, im.x, w), factors(cy, im.y, h));
            let total: f64 = gx.iter().sum::<f64>() * gy.iter().sum::<f64>();
            if !(total > 0.0) {
                return None;
            }
            let scale = flux / (total * omega);
            Some((cx, cy, colour.map(|c| scale * c as f64), gx, gy))
        })
        .collect();
    let mut out = Image { width: w, height: h, channels: 3, data: vec![0.0; w * h * 3] };
    let mut drawn = 0;
    for (cx, cy, rgb, gx, gy) in kernels.iter().flatten() {
        drawn += 1;
        for (ky, fy) in gy.iter().enumerate() {
            for (kx, fx) in gx.iter().enumerate() {
                let (c, r) = (cx + kx as i64 - SPLAT_RADIUS, cy + ky as i64 - SPLAT_RADIUS);
                if c >= 0 && r >= 0 && c < w as i64 && r < h as i64 {
                    let (i, weight) = ((r as usize * w + c as usize) * 3, fx * fy);
                    for ch in 0..3 {
                        out.data[i + ch] += (weight * rgb[ch]) as f32;
                    }
                }
            }
        }
    }
    (out, drawn)
}

/// The passes a render must develop so that `add_to_passes` can put stars
/// into `wanted` (Position, Status and Alpha beside them; none if `wanted`
/// holds neither Sky nor Combined).
pub fn passes_for(wanted: &[Pass]) -> Vec<Pass> {
    let mut passes = wanted.to_vec();
    if wanted.iter().any(|p| matches!(p, Pass::Sky | Pass::Combined)) {
        for p in [Pass::Position, Pass::Status, Pass::Alpha] {
            if !passes.contains(&p) {
                passes.push(p);
            }
        }
    }
    passes
}

/// Add `field`'s stars to a finished render's passes: the Sky pass gains
/// their radiance, Combined gains it times 1 − alpha (what the disks let
/// through), so `combined = disk + (1 − alpha)·sky` still holds. Reads the
/// Position, Status and Alpha passes ([`passes_for`]); does nothing
/// without them. Returns the number of star images drawn.
pub fn add_to_passes(passes: &mut [(Pass, Image)], field: &StarField, camera: &Camera, sky_center: DVec3, brightness: f32) -> usize {
    let find = |want: Pass| passes.iter().position(|(p, _)| *p == want);
    let (Some(pos), Some(status), Some(alpha)) = (find(Pass::Position), find(Pass::Status), find(Pass::Alpha)) else {
        return 0;
    };
    let stars = field.stars();
    let hits = SkyHits::from_passes(&passes[pos].1, &passes[status].1, sky_center);
    let images = find_images(&stars, camera, &hits);
    let (light, drawn) = splat(&stars, &images, camera, brightness);
    let transmitted: Vec<f32> = passes[alpha].1.data.iter().map(|a| 1.0 - a).collect();
    for (pass, image) in passes.iter_mut() {
        let weight = |i: usize| if *pass == Pass::Combined { transmitted[i] } else { 1.0 };
        if matches!(pass, Pass::Sky | Pass::Combined) {
            let ch = image.channels;
            for i in 0..image.width * image.height {
                for c in 0..3 {
                    image.data[i * ch + c] += weight(i) * light.data[i * 3 + c];
                }
            }
        }
    }
    drawn
}
