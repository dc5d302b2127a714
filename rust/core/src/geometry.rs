//! The scene's triangles: one bounding-volume hierarchy per render over
//! every object's triangles, and the first triangle a straight segment
//! meets. The tracer asks it about the chords of each accepted step
//! (`trace`), so a geodesic ends on the first surface along its path.
//!
//! The hierarchy is `obvhs`'s compressed wide BVH (eight children a node,
//! f32 boxes, four boxes tested at once). It only culls: every triangle
//! whose box the segment may touch is tested exactly, in f64, against the
//! f64 copy of its vertices (Möller–Trumbore, two-sided). The boxes are
//! kept relative to the geometry's centre and padded by `BOX_PAD` of its
//! largest extent, and a segment is clipped to the geometry's box before it
//! is rounded to f32, so the rounding (~10⁻⁷ of the extent) stays far inside
//! the padding: the f32 box tests never lose a triangle that the exact test
//! would hit.

use glam::{DVec3, Vec3A};
use obvhs::aabb::Aabb;
use obvhs::cwbvh::builder::build_cwbvh;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::{Ray, RayHit};
use obvhs::BvhBuildParams;

/// One object's triangles, borrowed from the caller (numpy arrays cross
/// from Python without a copy): world-space vertices in M as x, y, z
/// triples, triangles as triples of vertex indices, the object's index.
/// `scene::Scene::set_geometry` validates them; `Geometry::new` takes them
/// as valid.
#[derive(Clone, Copy, Debug)]
pub struct Mesh<'a> {
    pub index: i64,
    pub vertices: &'a [f32],
    pub triangles: &'a [u32],
}

/// How far before a surface the origin of a ray that continues to it (a
/// Cycles camera ray) is put, M: origin = hit point − HIT_BACKOFF·tangent.
/// Far above f32 rounding at scene distances (~10⁻⁵ M at 100 M), far
/// below any surface detail a render resolves.
pub const HIT_BACKOFF: f64 = 1e-3;

/// A triangle ready for the exact test: a vertex and the two edges from it.
#[derive(Clone, Copy, Debug)]
struct Tri {
    v0: DVec3,
    e1: DVec3,
    e2: DVec3,
    object: i32,
}

/// Where a segment first meets a triangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentHit {
    /// Fraction of the segment from its start, in [0, 1].
    pub u: f64,
    /// The object's index.
    pub object: i32,
    /// The triangle's index among all triangles, in input order (objects in
    /// the order given, each object's triangles in order).
    pub triangle: u32,
}

/// Up to this many triangles are tested one by one, without a hierarchy
/// (obvhs's traversal needs its root to be an inner node: one triangle
/// alone would be missed).
const BRUTE_FORCE_UP_TO: usize = 16;

/// Boxes are padded by this share of the geometry's largest extent, a
/// hundred times the f32 rounding of a clipped segment.
const BOX_PAD: f64 = 1e-5;

/// Every object's triangles and the hierarchy over them.
pub struct Geometry {
    /// Triangles in the hierarchy's order (`bvh.primitive_indices`).
    tris: Vec<Tri>,
    /// For each of `tris`, its index in input order.
    input_index: Vec<u32>,
    /// None for `BRUTE_FORCE_UP_TO` triangles or fewer.
    bvh: Option<CwBvh>,
    lo: DVec3,
    hi: DVec3,
    /// The boxes' origin: the centre of [lo, hi].
    center: DVec3,
    /// Absolute padding of every box, M.
    pad: f64,
    objects: usize,
    /// Each object's box (unpadded), index and proximity tree: what `note_near` measures.
    object_boxes: Vec<(DVec3, DVec3, i32, BoxTree)>,
}

/// A proximity tree has at most about this many leaves (and at least
/// `LEAF_TRIANGLES` triangles in each): each leaf's box is a patch of the
/// object's shape as `note_near` sees it. Coarse enough that a query visits
/// a few dozen boxes, fine enough that the patches hug the surface (a
/// sphere's are about an eighth of its radius thick).
const PROXIMITY_LEAVES: usize = 128;
const LEAF_TRIANGLES: usize = 4;

/// One object's triangles as a tree of boxes (median splits along the
/// longest axis), for the distance from a segment to the object: its leaf
/// boxes hug the surface, so a ray that passes through a concave object's
/// box without meeting the object is not taken as passing it.
#[derive(Clone, Debug, Default)]
struct BoxTree {
    /// Node k's box; a leaf has no children (`kids[k] == None`).
    boxes: Vec<(DVec3, DVec3)>,
    kids: Vec<Option<(u32, u32)>>,
}

impl BoxTree {
    /// The tree over triangles given as (box min, box max, centroid).
    fn new(mut tris: Vec<(DVec3, DVec3, DVec3)>) -> BoxTree {
        let mut tree = BoxTree::default();
        if !tris.is_empty() {
            let leaf = LEAF_TRIANGLES.max(tris.len().div_ceil(PROXIMITY_LEAVES));
            tree.build(&mut tris, leaf);
        }
        tree
    }

    fn build(&mut self, tris: &mut [(DVec3, DVec3, DVec3)], leaf: usize) -> u32 {
        let (lo, hi) =
            tris.iter().fold((DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |(l, h), t| (l.min(t.0), h.max(t.1)));
        let k = self.boxes.len() as u32;
        self.boxes.push((lo, hi));
        self.kids.push(None);
        if tris.len() > leaf {
            let extent = hi - lo;
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = tris.len() / 2;
            tris.select_nth_unstable_by(mid, |a, b| a.2[axis].total_cmp(&b.2[axis]));
            let (left, right) = tris.split_at_mut(mid);
            let l = self.build(left, leaf);
            let r = self.build(right, leaf);
            self.kids[k as usize] = Some((l, r));
        }
        k
    }

    /// Whether the segment a → b comes within `m` of a leaf box (the
    /// leaves' boxes grown by m: a little more, up to √3·m, at their corners).
    fn within(&self, a: DVec3, b: DVec3, m: f64) -> bool {
        if self.boxes.is_empty() {
            return false;
        }
        // A median split halves every level: 64 levels hold any mesh.
        let (mut stack, mut top) = ([0u32; 64], 1usize);
        let grow = DVec3::splat(m);
        while top > 0 {
            top -= 1;
            let k = stack[top] as usize;
            let (lo, hi) = self.boxes[k];
            if !segment_meets_box(a, b, lo - grow, hi + grow) {
                continue;
            }
            match self.kids[k] {
                Some((l, r)) => {
                    stack[top] = r;
                    stack[top + 1] = l;
                    top += 2;
                }
                None => return true,
            }
        }
        false
    }
}

/// The two nearest objects a ray's path has passed, by angular clearance
/// (distance to the object's box over the path length there): what the
/// lensing map needs to know whether a small object may hide between its
/// traced rays. Two, so that the clearance from everything but the object a
/// ray ends on is known at its end.
#[derive(Clone, Copy, Debug)]
pub struct Nearest {
    first: (f64, i32),
    second: (f64, i32),
}

impl Default for Nearest {
    fn default() -> Self {
        Nearest { first: (f64::INFINITY, -1), second: (f64::INFINITY, -1) }
    }
}

impl Nearest {
    /// Note that the path came within angular clearance `c` of `object`.
    pub fn note(&mut self, c: f64, object: i32) {
        if object == self.first.1 {
            self.first.0 = self.first.0.min(c);
        } else if c < self.first.0 {
            self.second = self.first;
            self.first = (c, object);
        } else if object == self.second.1 {
            self.second.0 = self.second.0.min(c);
        } else if c < self.second.0 {
            self.second = (c, object);
        }
    }
    /// Only clearances below this can change what is noted.
    pub fn limit(&self) -> f64 {
        self.second.0
    }
    /// Only clearances below this to `object` can change what is noted.
    pub fn limit_for(&self, object: i32) -> f64 {
        if object == self.first.1 {
            self.first.0
        } else {
            self.second.0
        }
    }
    /// The smallest clearance to any object but `object` (−1: to any).
    pub fn excluding(&self, object: i32) -> f64 {
        if self.first.1 == object && object >= 0 {
            self.second.0
        } else {
            self.first.0
        }
    }
}

/// The default largest clearance measured, radians: larger than any cell of
/// a lensing map (a render sets a tighter one, `sampler::clearance_cap`).
pub const CLEARANCE_CAP: f64 = 1.0;

impl Geometry {
    /// The hierarchy over `meshes` (at least one triangle in all).
    pub fn new(meshes: &[Mesh]) -> Geometry {
        let mut tris = Vec::new();
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for m in meshes {
            let v = |k: u32| {
                let k = 3 * k as usize;
                DVec3::new(m.vertices[k] as f64, m.vertices[k + 1] as f64, m.vertices[k + 2] as f64)
            };
            for t in m.triangles.chunks_exact(3) {
                let (a, b, c) = (v(t[0]), v(t[1]), v(t[2]));
                lo = lo.min(a.min(b).min(c));
                hi = hi.max(a.max(b).max(c));
                tris.push(Tri { v0: a, e1: b - a, e2: c - a, object: m.index as i32 });
            }
        }
        if tris.is_empty() {
            (lo, hi) = (DVec3::ZERO, DVec3::ZERO);
        }
        let center = 0.5 * (lo + hi);
        let pad = BOX_PAD * (hi - lo).max_element();
        let boxes: Vec<Aabb> = tris
            .iter()
            .map(|t| {
                let (a, b, c) = (t.v0 - center, t.v0 + t.e1 - center, t.v0 + t.e2 - center);
                let (l, h) = (a.min(b).min(c) - DVec3::splat(pad), a.max(b).max(c) + DVec3::splat(pad));
                Aabb::new(Vec3A::new(l.x as f32, l.y as f32, l.z as f32), Vec3A::new(h.x as f32, h.y as f32, h.z as f32))
            })
            .collect();
        let bvh = (tris.len() > BRUTE_FORCE_UP_TO)
            .then(|| build_cwbvh(&boxes, BvhBuildParams::medium_build(), &mut std::time::Duration::default()));
        let input_index: Vec<u32> = match &bvh {
            Some(b) => b.primitive_indices.clone(),
            None => (0..tris.len() as u32).collect(),
        };
        let ordered: Vec<Tri> = input_index.iter().map(|&i| tris[i as usize]).collect();
        let objects = meshes.len();
        let object_boxes = meshes
            .iter()
            .filter(|m| !m.triangles.is_empty())
            .map(|m| {
                let v = |k: u32| {
                    let k = 3 * k as usize;
                    DVec3::new(m.vertices[k] as f64, m.vertices[k + 1] as f64, m.vertices[k + 2] as f64)
                };
                let tris: Vec<(DVec3, DVec3, DVec3)> = m
                    .triangles
                    .chunks_exact(3)
                    .map(|t| {
                        let (a, b, c) = (v(t[0]), v(t[1]), v(t[2]));
                        (a.min(b).min(c), a.max(b).max(c), (a + b + c) / 3.0)
                    })
                    .collect();
                let tree = BoxTree::new(tris);
                let (l, h) = tree.boxes[0];
                (l, h, m.index as i32, tree)
            })
            .collect();
        Geometry {
            tris: ordered,
            input_index,
            bvh,
            lo: lo - DVec3::splat(pad),
            hi: hi + DVec3::splat(pad),
            center,
            pad,
            objects,
            object_boxes,
        }
    }

    /// Triangles in all.
    pub fn triangles(&self) -> usize {
        self.tris.len()
    }

    /// Objects in all.
    pub fn objects(&self) -> usize {
        self.objects
    }

    /// The box around every triangle (padded), as (min, max).
    pub fn bounds(&self) -> (DVec3, DVec3) {
        (self.lo, self.hi)
    }

    /// Whether the box [lo, hi] overlaps the geometry's box.
    #[inline]
    pub fn overlaps(&self, lo: DVec3, hi: DVec3) -> bool {
        lo.cmple(self.hi).all() && hi.cmpge(self.lo).all()
    }

    /// Note in `nearest` every object whose shape (its proximity tree's
    /// leaf boxes) the segment a → b passes within `s`·clearance of, for
    /// clearances below what `nearest` already holds and `cap`, and only
    /// while that is above `floor` (`(floor, cap)`: `range`; `s`: the path
    /// length at b, so the clearance is never overstated along the
    /// segment). `slack`: how far the path may stray from the segment; it
    /// is taken off every distance.
    pub fn note_near(&self, a: DVec3, b: DVec3, s: f64, slack: f64, range: (f64, f64), nearest: &mut Nearest) {
        let (floor, cap) = range;
        if !(s > 0.0) || !a.is_finite() || !b.is_finite() {
            return;
        }
        let reach = |c: f64| s * c.min(cap) + slack;
        let m = DVec3::splat(reach(nearest.limit()));
        if !segment_meets_box(a, b, self.lo - m, self.hi + m) {
            return;
        }
        // Clearances are only compared with cells' diagonals, which halve
        // from level to level: each is measured to a factor of two, from
        // below (c where the segment comes within reach(2c) but not reach(c)),
        // by yes-or-no queries that stop at the first leaf in reach.
        for (lo, hi, object, tree) in &self.object_boxes {
            let mut c = nearest.limit_for(*object).min(cap);
            if c <= floor {
                continue;
            }
            let m = DVec3::splat(reach(c));
            if !segment_meets_box(a, b, *lo - m, *hi + m) || !tree.within(a, b, reach(c)) {
                continue;
            }
            while c > floor && tree.within(a, b, reach(0.5 * c)) {
                c *= 0.5;
            }
            nearest.note(0.5 * c, *object);
        }
    }

    /// The first triangle the segment a → b meets (smallest fraction u;
    /// ties to the lower input index), through the hierarchy.
    pub fn first_hit(&self, a: DVec3, b: DVec3) -> Option<SegmentHit> {
        let d = b - a;
        if self.tris.is_empty() || !a.is_finite() || !b.is_finite() || !(d.length_squared() > 0.0) {
            return None;
        }
        let Some(bvh) = &self.bvh else { return self.first_hit_brute_force(a, b) };
        // The part of the segment inside the geometry's box (slabs).
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for k in 0..3 {
            if d[k] == 0.0 {
                if a[k] < self.lo[k] || a[k] > self.hi[k] {
                    return None;
                }
                continue;
            }
            let (ta, tb) = ((self.lo[k] - a[k]) / d[k], (self.hi[k] - a[k]) / d[k]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        if !(t0 <= t1) {
            return None;
        }
        let len = d.length();
        let dir = d / len;
        let start = a + t0 * d - self.center;
        let origin = Vec3A::new(start.x as f32, start.y as f32, start.z as f32);
        let direction = Vec3A::new(dir.x as f32, dir.y as f32, dir.z as f32);
        // The f32 segment may stray by about 10⁻⁷ of the extent: start it a
        // padding early and end it a padding late.
        let slack = self.pad as f32;
        let ray = Ray::new(origin - direction * slack, direction, 0.0, ((t1 - t0) * len) as f32 + 2.0 * slack);
        let mut best: Option<(f64, u32, i32)> = None;
        let mut hit = RayHit::none();
        bvh.ray_traverse(ray, &mut hit, |_, id| {
            let t = &self.tris[id];
            let Some(u) = segment_triangle(a, d, t) else { return f32::INFINITY };
            let k = self.input_index[id];
            if best.is_none_or(|(bu, bk, _)| u < bu || (u == bu && k < bk)) {
                best = Some((u, k, t.object));
            }
            // Prune only boxes wholly beyond this hit (rounded up: never a closer one).
            let along = ((u - t0) * len) as f32 + 2.0 * slack;
            along.next_up()
        });
        best.map(|(u, triangle, object)| SegmentHit { u, object, triangle })
    }

    /// `first_hit` by testing every triangle (the reference in tests).
    pub fn first_hit_brute_force(&self, a: DVec3, b: DVec3) -> Option<SegmentHit> {
        let d = b - a;
        let mut best: Option<SegmentHit> = None;
        for (t, &k) in self.tris.iter().zip(&self.input_index) {
            if let Some(u) = segment_triangle(a, d, t) {
                if best.is_none_or(|h| u < h.u || (u == h.u && k < h.triangle)) {
                    best = Some(SegmentHit { u, object: t.object, triangle: k });
                }
            }
        }
        best
    }
}

/// Whether the segment a → b meets the box [lo, hi] (slabs). A box grown by
/// m on every side holds every point within m of the box, so a segment
/// that misses it is farther than m from the box.
#[inline]
fn segment_meets_box(a: DVec3, b: DVec3, lo: DVec3, hi: DVec3) -> bool {
    let d = b - a;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        if d[k] == 0.0 {
            if a[k] < lo[k] || a[k] > hi[k] {
                return false;
            }
            continue;
        }
        let (ta, tb) = ((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// Möller–Trumbore in f64: the fraction u ∈ [0, 1] of the segment a → a + d
/// at which it meets triangle `t` (either side), or None. Edges and
/// vertices count as the triangle's, so a segment through a shared edge
/// meets one of its two triangles.
#[inline]
fn segment_triangle(a: DVec3, d: DVec3, t: &Tri) -> Option<f64> {
    let p = d.cross(t.e2);
    let det = t.e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = a - t.v0;
    let bu = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&bu) {
        return None;
    }
    let q = s.cross(t.e1);
    let bv = d.dot(q) * inv;
    if !(bv >= 0.0 && bu + bv <= 1.0) {
        return None;
    }
    let u = t.e2.dot(q) * inv;
    (0.0..=1.0).contains(&u).then_some(u)
}
