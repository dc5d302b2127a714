//! Rays meeting the scene's triangles: the BVH against brute force, the
//! chord bound against dense output, flat-space projection, occlusion
//! along bent paths, the lensing map against the full trace, lockstep
//! against one by one. Every test asserts numbers.

use glam::DVec3;
use gravlensx_core::camera::{Camera, Projection};
use gravlensx_core::geometry::{Geometry, Mesh, Nearest, CLEARANCE_CAP, HIT_BACKOFF};
use gravlensx_core::render::{render, ClassicalShader, Image, Images, Pass, Progress, RenderOptions, RenderStats};
use gravlensx_core::sampler::{MapSettings, Sampling};
use gravlensx_core::trace::{chords, step_sag, Method, RayStatus, TraceSettings, CHORD_SAG};
use gravlensx_core::{parse_scene, Scene};

/// A small deterministic generator (xorshift64*), uniform in [0, 1).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
    fn vec(&mut self, lo: f64, hi: f64) -> DVec3 {
        DVec3::new(self.range(lo, hi), self.range(lo, hi), self.range(lo, hi))
    }
    fn unit(&mut self) -> DVec3 {
        loop {
            let v = self.vec(-1.0, 1.0);
            if v.length_squared() > 1e-4 && v.length_squared() <= 1.0 {
                return v.normalize();
            }
        }
    }
}

/// A mesh's vertices and triangles, flat.
type Flat = (Vec<f32>, Vec<u32>);

/// A UV sphere: (vertices, triangles) flat, `rings` × `segments` quads.
fn sphere(center: DVec3, radius: f64, rings: usize, segments: usize) -> Flat {
    let mut v = Vec::new();
    for i in 0..=rings {
        let theta = std::f64::consts::PI * i as f64 / rings as f64;
        for j in 0..segments {
            let phi = std::f64::consts::TAU * j as f64 / segments as f64;
            let p = center + radius * DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            v.extend([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let mut t = Vec::new();
    let at = |i: usize, j: usize| (i * segments + j % segments) as u32;
    for i in 0..rings {
        for j in 0..segments {
            t.extend([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            t.extend([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    (v, t)
}

fn schwarzschild(sky: f64) -> Scene {
    let json = format!(r#"{{"black_holes": [{{"position": [0, 0, 0], "mass": 1}}], "sky": {{"radius": {sky}}}}}"#);
    parse_scene(&json, None).unwrap()
}

fn with_geometry(mut scene: Scene, meshes: &[(i64, &Flat)]) -> Scene {
    let m: Vec<Mesh> = meshes.iter().map(|&(index, (v, t))| Mesh { index, vertices: v, triangles: t }).collect();
    scene.set_geometry(&m, "geometry").unwrap();
    scene
}

fn pass(images: &[(Pass, Image)], p: Pass) -> &Image {
    &images.iter().find(|(q, _)| *q == p).unwrap().1
}

fn images(scene: &Scene, cam: &Camera, passes: &[Pass], sampling: Sampling) -> (Vec<(Pass, Image)>, RenderStats) {
    let opts = RenderOptions { passes: passes.to_vec(), samples: 1, sampling };
    let shader = ClassicalShader::new(scene, cam, &opts.passes, TraceSettings::new(Method::Adaptive));
    let mut images = Images::new(cam.width, cam.height, &opts.passes);
    let stats = render(&shader, cam, &opts, &Progress::default(), &mut |band| images.add(band)).unwrap();
    (images.passes, stats)
}

fn camera(position: DVec3, target: DVec3, vfov_deg: f64, w: usize, h: usize) -> Camera {
    let rot = Camera::look_at_rotation(position, target, DVec3::Z).unwrap();
    Camera::pinhole_vfov(position, rot, vfov_deg.to_radians(), w, h, (0.0, 0.0))
}

#[test]
fn bvh_finds_what_brute_force_finds() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    // A soup of 600 random triangles in a 10 M box, and a sphere beside it.
    let mut v = Vec::new();
    let mut t = Vec::new();
    for k in 0..600u32 {
        let c = rng.vec(-5.0, 5.0);
        for _ in 0..3 {
            let p = c + rng.vec(-1.0, 1.0);
            v.extend([p.x as f32, p.y as f32, p.z as f32]);
        }
        t.extend([3 * k, 3 * k + 1, 3 * k + 2]);
    }
    let soup = (v, t);
    let ball = sphere(DVec3::new(7.0, 0.0, 0.0), 2.0, 24, 48);
    let g = Geometry::new(&[
        Mesh { index: 4, vertices: &soup.0, triangles: &soup.1 },
        Mesh { index: 9, vertices: &ball.0, triangles: &ball.1 },
    ]);
    assert_eq!(g.triangles(), 600 + 2 * 24 * 48);
    let (mut hits, mut on_ball, mut n) = (0, 0, 0);
    for _ in 0..20_000 {
        let a = rng.vec(-8.0, 11.0);
        let len = 10f64.powf(rng.range(-2.0, 1.3));
        let b = a + len * rng.unit();
        let (fast, slow) = (g.first_hit(a, b), g.first_hit_brute_force(a, b));
        assert_eq!(fast, slow, "segment {a} → {b}");
        hits += fast.is_some() as usize;
        on_ball += fast.is_some_and(|h| h.object == 9) as usize;
        n += 1;
    }
    println!("{hits} of {n} segments hit, {on_ball} on the sphere");
    assert!(hits > 500 && on_ball > 50, "{hits} hits, {on_ball} on the sphere");
    // Meshes of 1 … 40 triangles (the smallest are tested one by one).
    let mut small_hits = 0;
    for n in 1..=40u32 {
        let (v, t) = (&soup.0[..9 * n as usize], &soup.1[..3 * n as usize]);
        let small = Geometry::new(&[Mesh { index: 1, vertices: v, triangles: t }]);
        for _ in 0..500 {
            let a = rng.vec(-6.0, 6.0);
            let b = a + 12.0 * rng.unit();
            let h = small.first_hit(a, b);
            assert_eq!(h, small.first_hit_brute_force(a, b), "{n} triangles, segment {a} → {b}");
            small_hits += h.is_some() as usize;
        }
    }
    assert!(small_hits > 200, "{small_hits}");
    // Segments far outside, and degenerate ones, hit nothing.
    assert_eq!(g.first_hit(DVec3::splat(100.0), DVec3::splat(101.0)), None);
    assert_eq!(g.first_hit(DVec3::ZERO, DVec3::ZERO), None);
}

#[test]
fn chords_stay_within_the_bound_of_dense_output() {
    // Rays past a Schwarzschild hole at impact parameters 3.5 … 20 M, some
    // winding close to the photon sphere: every accepted step split as the
    // tracer splits it, each chord against the interpolant at 64 points.
    let scene = schwarzschild(200.0);
    let tracer = scene.ray_tracer(TraceSettings::new(Method::Adaptive));
    let origin = DVec3::new(0.0, -40.0, 0.0);
    let (mut worst, mut steps, mut split, mut most) = (0.0f64, 0usize, 0usize, 1usize);
    for k in 0..64 {
        // Four rays just outside the critical 3√3 M wind around the hole.
        let b = if k < 60 { 3.5 + 16.5 * (k as f64 / 59.0).powi(2) } else { 27f64.sqrt() * (1.0 + 10f64.powi(-(k - 58))) };
        let dir = DVec3::new(b / 40.0, 1.0, 0.3 * b / 40.0).normalize();
        tracer.trace_observed(origin, dir, &mut |_| {}, &mut |_, step| {
            let n = chords(step_sag(step));
            steps += 1;
            split += (n > 1) as usize;
            most = most.max(n);
            for c in 0..n {
                let (ta, tb) = (c as f64 / n as f64, (c + 1) as f64 / n as f64);
                let (a, b) = (step.position_at(ta), step.position_at(tb));
                for s in 1..64 {
                    let p = step.position_at(ta + (tb - ta) * s as f64 / 64.0);
                    let ab = b - a;
                    let u = ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
                    worst = worst.max((p - (a + u * ab)).length());
                }
            }
        });
    }
    println!("{steps} steps, {split} split (up to {most} chords); worst chord distance {worst:.3e} M = {:.3} CHORD_SAG", worst / CHORD_SAG);
    assert!(split > 50 && most >= 4, "the test must exercise splitting: {split} split, at most {most}");
    assert!(worst <= CHORD_SAG, "a chord strays {worst:.3e} M from the dense output");
}

#[test]
fn flat_space_puts_objects_where_the_pinhole_does() {
    // No holes: rays are straight, and a hit's point projects back to the
    // centre of its pixel; the hit pixels are those whose straight ray meets the mesh.
    let mut scene = parse_scene(r#"{"black_holes": [], "sky": {"radius": 100}}"#, None).unwrap();
    let ball = sphere(DVec3::new(1.0, 0.5, -0.3), 2.5, 16, 32);
    let plate = (vec![-6.0f32, 8.0, -4.0, 6.0, 8.0, -4.0, 6.0, 8.0, 4.0, -6.0, 8.0, 4.0], vec![0u32, 1, 2, 0, 2, 3]);
    let meshes = [Mesh { index: 0, vertices: &ball.0, triangles: &ball.1 }, Mesh { index: 7, vertices: &plate.0, triangles: &plate.1 }];
    scene.set_geometry(&meshes, "geometry").unwrap();
    let reference = Geometry::new(&meshes);
    let cam = camera(DVec3::new(0.0, -12.0, 1.0), DVec3::new(0.0, 0.0, 0.0), 50.0, 96, 64);
    let passes = [Pass::Status, Pass::Object, Pass::Position, Pass::Direction];
    let (img, stats) = images(&scene, &cam, &passes, Sampling::Full);
    let (status, object, pos, dir) =
        (pass(&img, Pass::Status), pass(&img, Pass::Object), pass(&img, Pass::Position), pass(&img, Pass::Direction));
    let Projection::Pinhole { half_width, half_height, .. } = cam.projection else { unreachable!() };
    let (mut worst, mut hits, mut mismatched) = (0.0f64, 0usize, 0usize);
    for row in 0..cam.height {
        for col in 0..cam.width {
            let k = row * cam.width + col;
            let d = cam.pixel_direction(col, row);
            let expect = reference.first_hit_brute_force(cam.position, cam.position + 200.0 * d);
            let got = (status.data[k] == 3.0).then_some(object.data[k] as i32);
            if expect.map(|h| h.object) != got {
                mismatched += 1;
                continue;
            }
            if got.is_none() {
                assert_eq!(object.data[k], -1.0);
                continue;
            }
            hits += 1;
            let o = DVec3::new(pos.data[3 * k] as f64, pos.data[3 * k + 1] as f64, pos.data[3 * k + 2] as f64);
            let t = DVec3::new(dir.data[3 * k] as f64, dir.data[3 * k + 1] as f64, dir.data[3 * k + 2] as f64);
            let p = o + HIT_BACKOFF * t;
            let local = cam.rotation.transpose() * (p - cam.position);
            let (x, y) = (local.x / -local.z, local.y / -local.z);
            let fx = 0.5 * (x / half_width + 1.0) * cam.width as f64;
            let fy = 0.5 * (1.0 - y / half_height) * cam.height as f64;
            worst = worst.max((fx - (col as f64 + 0.5)).hypot(fy - (row as f64 + 0.5)));
        }
    }
    println!("{hits} hit pixels, worst projection error {worst:.2e} px, {mismatched} pixels disagree");
    assert_eq!(mismatched, 0);
    assert_eq!(stats.hits as usize, hits);
    assert!(hits > 1000, "{hits}");
    assert!(worst < 0.05, "a hit projects {worst} px from its pixel");
}

#[test]
fn nearer_along_the_bent_path_hides_the_farther() {
    // Two spheres behind a Schwarzschild hole on its axis: each ray meets
    // one, the other or both when alone; with both, it ends on the one it
    // reaches first along its path (the smaller path length).
    let scene = schwarzschild(200.0);
    let near = sphere(DVec3::new(0.0, 12.0, 0.0), 1.5, 24, 48);
    let far = sphere(DVec3::new(0.0, 20.0, 0.0), 5.0, 24, 48);
    let both = with_geometry(schwarzschild(200.0), &[(1, &near), (2, &far)]);
    let only_near = with_geometry(schwarzschild(200.0), &[(1, &near)]);
    let only_far = with_geometry(schwarzschild(200.0), &[(2, &far)]);
    drop(scene);
    let origin = DVec3::new(0.0, -30.0, 0.0);
    let rays: Vec<(DVec3, DVec3)> = (0..4000)
        .map(|k| {
            let (a, r) = (k as f64 * 2.399_963, 0.45 * ((k as f64 + 0.5) / 4000.0).sqrt());
            (origin, DVec3::new(r * a.cos(), 1.0, r * a.sin()).normalize())
        })
        .collect();
    let s = TraceSettings::new(Method::Adaptive);
    let ends = |sc: &Scene| sc.ray_tracer(s).trace_rays(&rays, &mut |_, _| {});
    let (eb, en, ef) = (ends(&both), ends(&only_near), ends(&only_far));
    let (mut both_hit, mut near_first, mut far_first) = (0, 0, 0);
    for i in 0..rays.len() {
        let (n, f) = (en[i].status == RayStatus::Hit, ef[i].status == RayStatus::Hit);
        let expect = match (n, f) {
            (true, true) => {
                both_hit += 1;
                if en[i].path_length <= ef[i].path_length {
                    near_first += 1;
                    Some(1)
                } else {
                    far_first += 1;
                    Some(2)
                }
            }
            (true, false) => Some(1),
            (false, true) => Some(2),
            (false, false) => None,
        };
        let got = (eb[i].status == RayStatus::Hit).then_some(eb[i].object);
        assert_eq!(got, expect, "ray {i}");
        if let Some(obj) = got {
            let alone = if obj == 1 { &en[i] } else { &ef[i] };
            assert_eq!(eb[i].position, alone.position);
        }
    }
    let count = |e: &[gravlensx_core::RayEnd]| e.iter().filter(|x| x.status == RayStatus::Hit).count();
    println!("alone: {} meet the near sphere, {} the far one", count(&en), count(&ef));
    println!("{both_hit} rays meet both spheres alone: {near_first} reach the near one first, {far_first} the far one");
    assert!(near_first > 100, "{near_first}");
}

#[test]
fn lockstep_meets_geometry_as_one_by_one() {
    let ball = sphere(DVec3::new(0.0, 20.0, 0.0), 2.0, 32, 64);
    let scene = with_geometry(schwarzschild(200.0), &[(3, &ball)]);
    let origin = DVec3::new(0.0, -40.0, 0.0);
    let rays: Vec<(DVec3, DVec3)> =
        (0..2500).map(|k| (origin, DVec3::new(0.5 * (k % 50) as f64 / 50.0 - 0.25, 1.0, 0.5 * (k / 50) as f64 / 50.0 - 0.25))).collect();
    let lock = TraceSettings::new(Method::Adaptive);
    let scalar = TraceSettings { lockstep: false, ..lock };
    assert!(scene.ray_tracer(lock).lockstep());
    let a = scene.ray_tracer(lock).trace_rays(&rays, &mut |_, _| {});
    let b = scene.ray_tracer(scalar).trace_rays(&rays, &mut |_, _| {});
    let mut hits = 0;
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.status, x.object, x.position, x.direction, x.steps), (y.status, y.object, y.position, y.direction, y.steps));
        hits += (x.status == RayStatus::Hit) as usize;
    }
    println!("{hits} of {} rays hit", rays.len());
    assert!(hits > 100, "{hits}");
}

#[test]
fn every_method_meets_geometry() {
    // RK4 and the Euler baseline intersect their steps too: their hits agree
    // with the adaptive method's but for rays within a step of a silhouette.
    let ball = sphere(DVec3::new(0.0, 20.0, 0.0), 2.0, 32, 64);
    let scene = with_geometry(schwarzschild(100.0), &[(3, &ball)]);
    let origin = DVec3::new(0.0, -40.0, 0.0);
    let rays: Vec<(DVec3, DVec3)> =
        (0..400).map(|k| (origin, DVec3::new(0.5 * (k % 20) as f64 / 20.0 - 0.25, 1.0, 0.5 * (k / 20) as f64 / 20.0 - 0.25))).collect();
    let reference = scene.ray_tracer(TraceSettings::new(Method::Adaptive)).trace_rays(&rays, &mut |_, _| {});
    let hit = |e: &gravlensx_core::RayEnd| e.status == RayStatus::Hit;
    let n_ref = reference.iter().filter(|e| hit(e)).count();
    for method in [Method::Rk4, Method::Euler] {
        let ends = scene.ray_tracer(TraceSettings::new(method)).trace_rays(&rays, &mut |_, _| {});
        let differ = ends.iter().zip(&reference).filter(|(a, b)| hit(a) != hit(b)).count();
        let far = ends
            .iter()
            .zip(&reference)
            .filter(|(a, b)| hit(a) && hit(b))
            .map(|(a, b)| (a.position - b.position).length())
            .fold(0.0, f64::max);
        println!("{}: {differ} of {} rays differ in hitting, hit points within {far:.2e} M", method.name(), rays.len());
        assert!(differ <= 4, "{differ}");
        assert!(far < 0.05, "{far}");
    }
    assert!(n_ref > 40, "{n_ref}");
}

#[test]
fn the_map_with_geometry_matches_the_full_trace() {
    // A disk around a Schwarzschild hole, a sphere behind it (its Einstein
    // ring and its secondary image) and a plate in front.
    let json = r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1, "disk": {"outer_radius": 10}}], "sky": {"radius": 100}}"#;
    let ball = sphere(DVec3::new(0.0, 20.0, 1.0), 2.0, 48, 96);
    let plate = (vec![4.0f32, -15.0, -1.0, 8.0, -15.0, -1.0, 8.0, -15.0, 2.0, 4.0, -15.0, 2.0], vec![0u32, 1, 2, 0, 2, 3]);
    let scene = with_geometry(parse_scene(json, None).unwrap(), &[(5, &ball), (6, &plate)]);
    let cam = camera(DVec3::new(0.0, -40.0, 3.0), DVec3::ZERO, 40.0, 240, 160);
    let passes = [Pass::Combined, Pass::Status, Pass::Object, Pass::Position, Pass::Direction];
    let (full, fs) = images(&scene, &cam, &passes, Sampling::Full);
    let (map, ms) = images(&scene, &cam, &passes, Sampling::Map(MapSettings::point_sampled()));
    let count = |p: Pass| pass(&full, p).data.iter().zip(&pass(&map, p).data).filter(|(a, b)| a != b).count();
    let (status_diff, object_diff) = (count(Pass::Status), count(Pass::Object));
    // Hit origins: the largest distance between the two renders' over pixels
    // both hit, as seen from the camera, in pixels.
    let pixel = 2.0 * 20f64.to_radians().tan() / cam.height as f64;
    let (fst, fpos, mpos) = (pass(&full, Pass::Status), pass(&full, Pass::Position), pass(&map, Pass::Position));
    let mut worst = 0.0f64;
    for k in 0..fst.data.len() {
        if fst.data[k] == 3.0 && pass(&map, Pass::Status).data[k] == 3.0 {
            let p = |img: &Image| DVec3::new(img.data[3 * k] as f64, img.data[3 * k + 1] as f64, img.data[3 * k + 2] as f64);
            worst = worst.max((p(fpos) - p(mpos)).length() / (p(fpos) - cam.position).length() / pixel);
        }
    }
    let (a, b) = (pass(&full, Pass::Combined), pass(&map, Pass::Combined));
    let peak = a.data.iter().cloned().fold(0.0f32, f32::max) as f64;
    let mse = a.data.iter().zip(&b.data).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.data.len() as f64;
    let psnr = 10.0 * (peak * peak / mse.max(1e-30)).log10();
    println!(
        "hits {} (map {}); status differs at {status_diff}, object at {object_diff} of {} pixels; hit origins within {worst:.3} px; \
         combined PSNR {psnr:.1} dB; map traced {} of {}",
        fs.hits,
        ms.hits,
        fst.data.len(),
        ms.traced,
        ms.rays
    );
    assert!(fs.hits > 1500, "{}", fs.hits);
    assert_eq!(status_diff, 0);
    assert_eq!(object_diff, 0);
    assert!(worst < 0.5, "{worst} px");
    assert!(psnr > 50.0, "{psnr}");
    assert!(ms.traced < fs.traced / 2, "{} of {}", ms.traced, fs.traced);
}

#[test]
fn degenerate_and_far_meshes_build_and_trace() {
    // Zero-area triangles, a mesh at the largest coordinates allowed, and a
    // flat one: the BVH builds, rays trace, and nothing is hit that is not there.
    let zero = (vec![1.0f32; 3 * 120], (0..120).collect::<Vec<u32>>());
    let far = sphere(DVec3::splat(9e14), 1e14, 8, 16);
    let (mut fv, mut ft) = (Vec::new(), Vec::new());
    for k in 0..30u32 {
        fv.extend([k as f32, 5.0, 0.0, k as f32 + 1.0, 5.0, 0.0, k as f32, 5.0, 1.0]);
        ft.extend([3 * k, 3 * k + 1, 3 * k + 2]);
    }
    let flat = (fv, ft);
    let scene = with_geometry(schwarzschild(100.0), &[(0, &zero), (1, &far), (2, &flat)]);
    let rays: Vec<(DVec3, DVec3)> =
        (0..200).map(|k| (DVec3::new(0.0, -20.0, 0.0), DVec3::new((k as f64 - 100.0) / 50.0, 1.0, 0.2))).collect();
    let ends = scene.ray_tracer(TraceSettings::new(Method::Adaptive)).trace_rays(&rays, &mut |_, _| {});
    assert!(ends.iter().all(|e| e.position.is_finite() && e.direction.is_finite()));
    assert!(ends.iter().all(|e| e.status != RayStatus::Hit || e.object == 2));
}

#[test]
fn geometry_is_checked_by_field() {
    let (v, t) = sphere(DVec3::ZERO, 1.0, 4, 8);
    let mut scene = schwarzschild(100.0);
    let mut err = |meshes: &[Mesh]| scene.set_geometry(meshes, "geometry").unwrap_err().field;
    let ok = Mesh { index: 0, vertices: &v, triangles: &t };
    assert_eq!(err(&[ok, Mesh { index: 0, ..ok }]), "geometry[1].index");
    assert_eq!(err(&[Mesh { index: -1, ..ok }]), "geometry[0].index");
    assert_eq!(err(&[ok, Mesh { index: 1, triangles: &[0, 1, 999], ..ok }]), "geometry[1].triangles[0]");
    let mut bad = v.clone();
    bad[7] = f32::NAN;
    assert_eq!(err(&[Mesh { vertices: &bad, ..ok }]), "geometry[0].vertices[2]");
    bad[7] = 3e38;
    assert_eq!(err(&[Mesh { vertices: &bad, ..ok }]), "geometry[0].vertices[2]");
    assert_eq!(err(&[Mesh { vertices: &[], ..ok }]), "geometry[0].vertices");
    assert_eq!(err(&[Mesh { triangles: &[], ..ok }]), "geometry[0].triangles");
    assert!(scene.set_geometry(&[ok], "geometry").is_ok());
    assert!(scene.geometry.is_some());
}

#[test]
fn nearest_keeps_the_two_nearest_objects() {
    // Random sequences of notes over up to 6 objects (clearances on a
    // coarse grid so that ties occur), against each object's smallest
    // clearance: what is left excluding any object, and the limit.
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let (mut checked, mut ties) = (0, 0);
    for seq in 0..2000 {
        let objects = 1 + seq % 6;
        let notes = (rng.next() * 12.0) as usize;
        let mut nearest = Nearest::default();
        let mut best = vec![f64::INFINITY; objects];
        for _ in 0..notes {
            let (c, object) = ((rng.next() * 20.0).floor() / 10.0, (rng.next() * objects as f64) as usize);
            nearest.note(c, object as i32);
            best[object] = best[object].min(c);
        }
        let mut sorted: Vec<f64> = best.clone();
        sorted.sort_by(f64::total_cmp);
        ties += (sorted.len() > 1 && sorted[0] == sorted[1] && sorted[0].is_finite()) as usize;
        let second = sorted.get(1).copied().unwrap_or(f64::INFINITY);
        assert_eq!(nearest.limit(), second, "sequence {seq}: {best:?}");
        for exclude in -1..=objects as i32 {
            let expect = (0..objects).filter(|&o| o as i32 != exclude).map(|o| best[o]).fold(f64::INFINITY, f64::min);
            assert_eq!(nearest.excluding(exclude), expect, "sequence {seq}, excluding {exclude}: {best:?}");
            checked += 1;
        }
    }
    println!("{checked} exclusions checked, {ties} sequences with the two nearest tied");
    assert!(ties > 50, "{ties}");
    assert_eq!(Nearest::default().excluding(-1), f64::INFINITY);
}

/// Status and object passes of a full and a point-sampled map render, and how
/// many pixels differ in either.
fn map_against_full(scene: &Scene, cam: &Camera) -> (usize, Image, RenderStats, RenderStats) {
    let passes = [Pass::Status, Pass::Object];
    let (full, fs) = images(scene, cam, &passes, Sampling::Full);
    let (map, ms) = images(scene, cam, &passes, Sampling::Map(MapSettings::point_sampled()));
    let differ = (0..cam.width * cam.height)
        .filter(|&k| {
            pass(&full, Pass::Status).data[k] != pass(&map, Pass::Status).data[k]
                || pass(&full, Pass::Object).data[k] != pass(&map, Pass::Object).data[k]
        })
        .count();
    (differ, pass(&full, Pass::Object).clone(), fs, ms)
}

#[test]
fn the_map_finds_small_objects_between_its_nodes() {
    // Six spheres 3 … 5 px across (at the lower resolution) at random places
    // in view, in flat space and before a Schwarzschild hole: the default
    // map's status and object passes equal the full render's exactly at
    // two resolutions. Each sphere covers fewer pixels than one 16-px
    // square, and at the lower resolution most of them no node of the first
    // level of refinement (so only the nodes' clearance can make the map
    // look between them).
    let flat = parse_scene(r#"{"black_holes": [], "sky": {"radius": 100}}"#, None).unwrap();
    let (eye, vfov, base) = (DVec3::new(0.0, -30.0, 2.0), 40.0, (161, 113));
    let mut rng = Rng(0x1234_5678_9abc_def1);
    let mut between = 0;
    let mut spheres = 0;
    // The first level's nodes: a coarse cell's corners and midpoints.
    let spacing = MapSettings::default().cell / 2;
    for (name, mut scene) in [("flat space", flat), ("one hole", schwarzschild(100.0))] {
        let low = camera(eye, DVec3::ZERO, vfov, base.0, base.1);
        let pixel = vfov.to_radians() / base.1 as f64;
        let balls: Vec<Flat> = (0..6)
            .map(|_| loop {
                let (col, row) = ((rng.range(0.1, 0.9) * base.0 as f64) as usize, (rng.range(0.1, 0.9) * base.1 as f64) as usize);
                let dist = rng.range(10.0, 45.0);
                let center = eye + dist * low.pixel_direction(col, row);
                // Clear of the hole's shadow and of its strongest lensing.
                if center.length() > 8.0 && (center - eye).normalize().angle_between(-eye.normalize()) > 0.15 {
                    break sphere(center, 0.5 * dist * rng.range(3.0, 5.0) * pixel, 12, 24);
                }
            })
            .collect();
        let meshes: Vec<(i64, &Flat)> = balls.iter().enumerate().map(|(k, b)| (10 + k as i64, b)).collect();
        scene = with_geometry(scene, &meshes);
        for (w, h) in [base, (241, 161)] {
            let cam = camera(eye, DVec3::ZERO, vfov, w, h);
            let (differ, object, fs, ms) = map_against_full(&scene, &cam);
            for k in 0..balls.len() {
                let px: Vec<(usize, usize)> = (0..w * h).filter(|&p| object.data[p] == (10 + k) as f32).map(|p| (p % w, p / w)).collect();
                let node = |c: usize, r: usize| (c.is_multiple_of(spacing) || c == w - 1) && (r.is_multiple_of(spacing) || r == h - 1);
                let on_node = px.iter().any(|&(c, r)| node(c, r));
                println!("{name}, {w}×{h}: sphere {k} covers {} px{}", px.len(), if on_node { "" } else { ", no node" });
                assert!(!px.is_empty() && px.len() < 16 * 16, "{name}, {w}×{h}: sphere {k} covers {} px", px.len());
                if (w, h) == base {
                    between += !on_node as usize;
                    spheres += 1;
                }
            }
            println!("{name}, {w}×{h}: {differ} pixels differ; map traced {} of {} rays, {} hit samples", ms.traced, fs.traced, fs.hits);
            assert_eq!(differ, 0, "{name}, {w}×{h}");
            assert!(ms.traced < fs.traced, "{name}, {w}×{h}: map traced {} of {}", ms.traced, fs.traced);
        }
    }
    println!("{between} of {spheres} sphere images at {}×{} hold no node of the first level", base.0, base.1);
    assert!(3 * between >= 2 * spheres, "{between} of {spheres}");
}

#[test]
fn clearance_is_distance_over_path_length() {
    // Flat space: a ray along +y from `o` ends on a plate at path length s,
    // beside a small triangle whose box comes within d of the ray there
    // (and farther before): its clearance is d/s, measured to a factor of
    // two from below (never overstated: the map then refines). A box beyond
    // CLEARANCE_CAP leaves it infinite, and so does no geometry; the Euler
    // baseline does not measure it (0).
    let mut rng = Rng(0x0dd_ba11_cafe_f00d);
    let plain = parse_scene(r#"{"black_holes": [], "sky": {"radius": 100}}"#, None).unwrap();
    let adaptive = TraceSettings::new(Method::Adaptive);
    let mut worst = 1.0f64;
    for k in 0..40 {
        let o = rng.vec(-2.0, 2.0);
        let (s, d) = (rng.range(3.0, 60.0), rng.range(0.01, 0.3) * 10f64.powf(rng.range(-1.0, 0.0)));
        let side = if k % 2 == 0 { 1.0 } else { -1.0 };
        let q = |x: f64, y: f64, z: f64| [(o.x + x) as f32, (o.y + y) as f32, (o.z + z) as f32];
        // The triangle: x from d to d + 1 beside the ray, y from s − 1 to s, z across it.
        let tri: Flat = ([q(side * d, s - 1.0, -0.5), q(side * (d + 1.0), s, 0.5), q(side * d, s, 0.5)].concat(), vec![0, 1, 2]);
        let plate: Flat = ([q(-5.0, s, -5.0), q(5.0, s, -5.0), q(5.0, s, 5.0), q(-5.0, s, 5.0)].concat(), vec![0, 1, 2, 0, 2, 3]);
        let scene = with_geometry(parse_scene(r#"{"black_holes": [], "sky": {"radius": 100}}"#, None).unwrap(), &[(1, &tri), (2, &plate)]);
        let end = scene.ray_tracer(adaptive).trace(o, DVec3::Y, &mut |_| {});
        assert_eq!((end.status, end.object), (RayStatus::Hit, 2), "ray {k}");
        // The distance and path length the f32 vertices give.
        let (x, y) = ((tri.0[0] as f64 - o.x).abs(), plate.0[1] as f64 - o.y);
        assert!((end.path_length - y).abs() < 1e-9, "ray {k}: path {} vs {y}", end.path_length);
        let ratio = end.clearance / (x / y);
        assert!((0.5..=1.0 + 1e-9).contains(&ratio), "ray {k}: clearance {} vs d/s = {}", end.clearance, x / y);
        worst = worst.min(ratio);
        if k == 0 {
            let euler = scene.ray_tracer(TraceSettings::new(Method::Euler)).trace(o, DVec3::Y, &mut |_| {});
            assert_eq!(euler.clearance, 0.0);
            assert_eq!(plain.ray_tracer(adaptive).trace(o, DVec3::Y, &mut |_| {}).clearance, f64::INFINITY);
        }
    }
    println!("40 rays: clearance at least {worst:.3} of d/s, never above it");
    // The triangle 2·s·CLEARANCE_CAP aside: beyond the cap all along the path.
    let (s, d) = (10.0, 2.0 * 10.0 * CLEARANCE_CAP);
    let tri: Flat = (vec![d as f32, (s - 1.0) as f32, -0.5, (d + 1.0) as f32, s as f32, 0.5, d as f32, s as f32, 0.5], vec![0, 1, 2]);
    let plate: Flat = (vec![-5.0f32, 10.0, -5.0, 5.0, 10.0, -5.0, 5.0, 10.0, 5.0, -5.0, 10.0, 5.0], vec![0, 1, 2, 0, 2, 3]);
    let scene = with_geometry(plain, &[(1, &tri), (2, &plate)]);
    let end = scene.ray_tracer(adaptive).trace(DVec3::ZERO, DVec3::Y, &mut |_| {});
    assert_eq!((end.status, end.object, end.clearance), (RayStatus::Hit, 2, f64::INFINITY));
}
