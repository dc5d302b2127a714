//! A moving camera: aberration and Doppler shift against closed forms, in
//! flat space (special relativity) and around a Schwarzschild hole (the
//! static observer's shadow, aberrated). Every test asserts a number.

use glam::DVec3;
use gravlensx_core::observer::{Motion, Observer};
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use gravlensx_core::trace::{Method, RayStatus, TraceSettings, Tracer};
use gravlensx_core::{parse_scene, render, Pass, Progress, RenderOptions};

fn schwarzschild() -> Spacetime {
    Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 0.0)])
}

/// The angle between two directions, accurate near zero (acos is not).
fn angle(a: DVec3, b: DVec3) -> f64 {
    a.cross(b).length().atan2(a.dot(b))
}

/// Directions spread over the sphere (a Fibonacci lattice).
fn sphere_directions(n: usize) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            DVec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

/// The rest-frame direction towards the source seen along `n` by an
/// observer moving with velocity β: the Lorentz boost of the photon's
/// momentum k' = ω(1, −n), x = x' + ((γ − 1)(x'·β̂) + γ|β|t')β̂.
fn rest_frame_source(n: DVec3, beta: DVec3) -> (DVec3, f64) {
    let b = beta.length();
    let gamma = 1.0 / (1.0 - b * b).sqrt();
    let bh = beta / b;
    let k_spatial = -n + ((gamma - 1.0) * (-n).dot(bh) + gamma * b) * bh;
    // ν_camera / ν_rest = 1 / (γ (1 − β·n)).
    (-k_spatial.normalize(), 1.0 / (gamma * (1.0 - beta.dot(n))))
}

#[test]
fn flat_space_directions_follow_the_aberration_formula_and_light_the_doppler_factor() {
    let flat = Spacetime::new(Vec::new());
    let mut worst_angle: f64 = 0.0;
    let mut worst_cos: f64 = 0.0;
    let mut worst_doppler: f64 = 0.0;
    for beta in [DVec3::new(0.3, 0.0, 0.0), DVec3::new(0.1, -0.5, 0.4), DVec3::new(0.0, 0.0, -0.95)] {
        let observer = Observer::new(&flat, DVec3::new(1.0, 2.0, 3.0), &Motion::Velocity(beta), true).unwrap().unwrap();
        for n in sphere_directions(500) {
            let d = observer.ray_direction(n);
            let (expect, doppler) = rest_frame_source(n, beta);
            worst_angle = worst_angle.max(angle(d, expect));
            // The textbook angle form as a second, independent statement.
            let (b, cos_n) = (beta.length(), n.dot(beta.normalize()));
            worst_cos = worst_cos.max((d.dot(beta.normalize()) - (cos_n - b) / (1.0 - b * cos_n)).abs());
            worst_doppler = worst_doppler.max((observer.doppler(d) / doppler - 1.0).abs());
        }
    }
    assert!(worst_angle < 1e-9, "aberration off by {worst_angle:e} rad");
    assert!(worst_cos < 1e-12, "cos θ off by {worst_cos:e}");
    assert!(worst_doppler < 1e-12, "Doppler factor off by {worst_doppler:e} (relative)");
}

#[test]
fn flat_space_traced_rays_leave_along_the_aberrated_directions() {
    // Through the scene contract, the camera and the tracer: no holes, so
    // every ray leaves straight along its rest-frame direction.
    let beta = DVec3::new(0.0, 0.6, -0.2);
    let json = format!(
        r#"{{"black_holes": [], "camera": {{"position": [0, 0, 0], "look_at": [0, 1, 0], "vfov_deg": 90,
            "width": 24, "height": 16, "motion": {{"type": "velocity", "velocity": [{}, {}, {}]}}}}}}"#,
        beta.x, beta.y, beta.z
    );
    let scene = parse_scene(&json, None).unwrap();
    let cam = scene.camera.clone().unwrap();
    let mut rest = cam.clone();
    rest.observer = None;
    let tracer = Tracer::new(&scene.spacetime, &scene.sky, &[], TraceSettings::new(Method::Adaptive));
    let mut worst: f64 = 0.0;
    for row in 0..cam.height {
        for col in 0..cam.width {
            let end = tracer.trace(cam.position, cam.pixel_direction(col, row), &mut |_| {});
            assert_eq!(end.status, RayStatus::Sky);
            let (expect, _) = rest_frame_source(rest.pixel_direction(col, row), beta);
            worst = worst.max(angle(end.direction, expect));
        }
    }
    assert!(worst < 1e-9, "exit directions off by {worst:e} rad");
}

#[test]
fn moving_camera_sky_is_boosted_by_d_to_the_fourth_in_every_sampling() {
    // Looking straight ahead along the motion: no aberration at the image
    // centre, and D = √((1 + β)/(1 − β)) there.
    let make = |motion: &str| {
        let json = format!(
            r#"{{"black_holes": [], "sky": {{"radius": 100}}, "camera": {{"position": [0, 0, 0], "look_at": [1, 0, 0],
                "vfov_deg": 20, "width": 33, "height": 33{motion}}}}}"#
        );
        parse_scene(&json, None).unwrap()
    };
    let rest = make("");
    let moving = make(r#", "motion": {"type": "velocity", "velocity": [0.5, 0, 0]}"#);
    let d = (1.5f64 / 0.5).sqrt();
    let rest_rgb = gravlensx_core::observer::doppler_shifted([1.0; 3], 1.0);
    let seen = gravlensx_core::observer::doppler_shifted([1.0; 3], d);
    assert!(seen[2] > seen[1] && seen[1] > seen[0] && seen[0] > 4.0 * rest_rgb[0], "blue-tinted and brighter: {seen:?}");
    for sampling in [gravlensx_core::Sampling::Full, gravlensx_core::Sampling::Map(gravlensx_core::MapSettings::point_sampled())] {
        let sky = |scene: &gravlensx_core::Scene| {
            let cam = scene.camera.clone().unwrap();
            let shader = render::ClassicalShader::new(scene, &cam, &[Pass::Sky], TraceSettings::new(Method::Adaptive));
            let opts = RenderOptions { passes: vec![Pass::Sky], samples: 1, sampling };
            let mut images = render::Images::new(cam.width, cam.height, &opts.passes);
            render(&shader, &cam, &opts, &Progress::default(), &mut |b| images.add(b)).unwrap();
            let img = &images.passes[0].1;
            let at = |c: usize| img.data[(16 * 33 + 16) * img.channels + c];
            [at(0), at(1), at(2)]
        };
        let (a, b) = (sky(&rest), sky(&moving));
        for c in 0..3 {
            let ratio = b[c] / a[c];
            let expect = seen[c] / rest_rgb[c];
            assert!((ratio / expect - 1.0).abs() < 1e-4, "{sampling:?} channel {c}: {ratio} against {expect}");
        }
    }
}

/// The static observer's frame direction of the coordinate direction `n`
/// (the camera's pixel convention) at (r, 0, 0) outside a Schwarzschild
/// hole of unit mass, in Kerr–Schild form g = η + (2/r) l l, l = (1, x̂):
/// the angle from −x̂ (towards the hole) to the source, positive towards +ŷ.
fn static_frame_angle(r: f64, n: DVec3) -> f64 {
    let h = 2.0 / r;
    // Past-directed null v = (vt, n): −vt² + 1 + h (vt + n_x)² = 0.
    let (qa, qb, qc) = (h - 1.0, 2.0 * h * n.x, 1.0 + h * n.x * n.x);
    let disc = (qb * qb - 4.0 * qa * qc).sqrt();
    let vt = [(-qb + disc) / (2.0 * qa), (-qb - disc) / (2.0 * qa)].into_iter().find(|&t| t < 0.0).unwrap();
    // Future-directed photon k = −v; static frame e_x ∝ (h/(1 − h), 1), e_y.
    let k = [-vt, -n.x, -n.y];
    let (gtt, gtx, gxx) = (h - 1.0, h, 1.0 + h);
    let inner = |a: [f64; 2], b: [f64; 2]| gtt * a[0] * b[0] + gtx * (a[0] * b[1] + a[1] * b[0]) + gxx * a[1] * b[1];
    let ex = [h / (1.0 - h), 1.0];
    let ex_norm = inner(ex, ex).sqrt();
    let kx = inner([k[0], k[1]], ex) / ex_norm;
    let ky = k[2];
    // The source lies opposite to the photon's frame velocity.
    (-ky).atan2(kx)
}

/// Where the shadow ends along the image's horizontal line through the hole,
/// on the side `sign` (+1: towards +ŷ): bisection on the traced status.
fn shadow_edge(st: &Spacetime, observer: &Observer, eye: DVec3, sign: f64) -> DVec3 {
    let mut s = TraceSettings::new(Method::Adaptive);
    s.tolerance = 1e-10;
    s.max_steps = 200_000;
    let tracer = Tracer::to_sphere(st, DVec3::ZERO, 1000.0, &[], s);
    let pixel = |psi: f64| DVec3::new(-psi.cos(), sign * psi.sin(), 0.0);
    let captured = |psi: f64| tracer.trace(eye, observer.ray_direction(pixel(psi)), &mut |_| {}).status == RayStatus::Captured;
    let (mut lo, mut hi) = (0.0, 1.5);
    assert!(captured(lo) && !captured(hi));
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if captured(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    pixel(0.5 * (lo + hi))
}

/// The static observer's shadow radius at r (Synge 1966):
/// sin α = 3√3 M √(1 − 2M/r) / r.
fn synge_shadow(r: f64) -> f64 {
    (27f64.sqrt() * (1.0 - 2.0 / r).sqrt() / r).asin()
}

/// A source at angle θ from the velocity in the static frame appears at θ'
/// with cos θ' = (cos θ + v)/(1 + v cos θ) to an observer moving at v
/// relative to it. Perlick & Tsupko (Phys. Rep. 947, 2022, Sec. 7) build the
/// shadows of moving observers from the static one in just this way.
fn aberrated(theta: f64, v: f64) -> f64 {
    ((theta.cos() + v) / (1.0 + v * theta.cos())).acos()
}

#[test]
fn orbiting_camera_sees_the_static_shadow_aberrated_by_its_orbital_speed() {
    let st = schwarzschild();
    let r = 10.0;
    let eye = DVec3::new(r, 0.0, 0.0);
    let observer = Observer::new(&st, eye, &Motion::CircularOrbit { hole: 0 }, true).unwrap().unwrap();
    // Circular geodesic: u^t = 1/√(1 − 3M/r) (Kerr–Schild t differs from
    // Schwarzschild t by a function of r alone), dφ/dt = √(M/r³).
    let u = observer.four_velocity();
    assert!((u[0] - 1.0 / (1.0 - 3.0 / r).sqrt()).abs() < 1e-12, "u^t = {}", u[0]);
    assert!((u[2] / u[0] - r * r.powf(-1.5)).abs() < 1e-12 && u[1].abs() < 1e-15);
    // Speed relative to the static observer: v = √(M/(r − 2M)).
    let v = (1.0 / (r - 2.0)).sqrt();
    let alpha = synge_shadow(r);
    let half = std::f64::consts::FRAC_PI_2;
    for sign in [1.0, -1.0] {
        let edge = shadow_edge(&st, &observer, eye, sign);
        let seen = static_frame_angle(r, edge);
        // The edge towards +ŷ (the motion) is at θ = π/2 − α from it in the static frame.
        let expect = half - aberrated(half - sign * alpha, v);
        assert!((seen - expect).abs() < 1e-6, "edge {sign:+}: {seen} rad, aberration predicts {expect} (static {alpha})");
        assert!((seen - sign * alpha).abs() > 0.05, "the shadow moved with the camera");
    }
}

#[test]
fn falling_camera_sees_the_shadow_shrink_by_its_infall_speed() {
    let st = schwarzschild();
    let r = 12.0;
    let eye = DVec3::new(r, 0.0, 0.0);
    let observer = Observer::new(&st, eye, &Motion::FreeFall { hole: 0 }, true).unwrap().unwrap();
    // From rest at infinity: Killing energy −u_t = 1 per unit mass.
    let u = observer.four_velocity();
    let h = 2.0 / r;
    let u_t = (h - 1.0) * u[0] + h * u[1];
    assert!((u_t + 1.0).abs() < 1e-12 && u[2] == 0.0 && u[1] < 0.0, "u_t = {u_t}, u = {u:?}");
    // Towards the hole at v = √(2M/r) relative to the static observer.
    let v = h.sqrt();
    let alpha = synge_shadow(r);
    let expect = aberrated(alpha, v);
    for sign in [1.0, -1.0] {
        let seen = static_frame_angle(r, shadow_edge(&st, &observer, eye, sign)).abs();
        assert!((seen - expect).abs() < 1e-6, "edge {sign:+}: {seen} rad, aberration predicts {expect} (static {alpha})");
    }
}

#[test]
fn at_rest_and_zero_velocity_trace_the_same_rays() {
    let st = schwarzschild();
    let eye = DVec3::new(3.0, 4.0, 1.0);
    assert!(Observer::new(&st, eye, &Motion::AtRest, true).unwrap().is_none());
    let still = Observer::new(&st, eye, &Motion::Velocity(DVec3::ZERO), true).unwrap().unwrap();
    let mut worst: f64 = 0.0;
    for n in sphere_directions(200) {
        worst = worst.max(angle(still.ray_direction(n), n)).max((still.doppler(n) - 1.0).abs());
    }
    assert!(worst < 1e-12, "zero velocity departs from rest by {worst:e}");
}

#[test]
fn normal_observer_inside_the_ergoregion_keeps_every_pixel_a_ray() {
    // At r = 1.6 M on a Kerr a = 0.9 equator nothing is at rest: the
    // reference is the normal observer, and a velocity relative to it maps
    // every direction to a traceable one, one to one.
    let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 0.9), 0.0)]);
    let eye = DVec3::new(1.6, 0.0, 0.0);
    let normal = Observer::new(&st, eye, &Motion::NormalObserver, true).unwrap().unwrap();
    let n = normal.four_velocity();
    let dragged = DVec3::new(n[1], n[2], n[3]) / n[0];
    let ring = Observer::new(&st, eye, &Motion::Velocity(dragged + DVec3::new(0.0, 0.05, 0.0)), true).unwrap().unwrap();
    let mut worst: f64 = 0.0;
    for n in sphere_directions(300) {
        worst = worst.max(angle(normal.ray_direction(n), n));
        let d = ring.ray_direction(n);
        assert!(d.is_finite() && ring.doppler(d) > 0.0, "pixel {n} gave {d}");
    }
    assert!(worst < 1e-12, "the normal observer is the reference there: {worst:e}");
}

#[test]
fn impossible_motions_name_their_field() {
    let scene = |hole: &str, motion: &str, eye: &str| {
        let json = format!(
            r#"{{"black_holes": [{hole}], "camera": {{"position": {eye}, "look_at": [0, 0, 0], "width": 8, "height": 8,
                "motion": {motion}}}}}"#
        );
        parse_scene(&json, None).err().map(|e| e.to_string()).unwrap_or_default()
    };
    let hole = r#"{"position": [0, 0, 0], "mass": 1}"#;
    let spinning = r#"{"position": [0, 0, 0], "mass": 1, "spin": [0, 0, 0.5]}"#;
    for (hole, motion, eye, field, words) in [
        (hole, r#"{"type": "warp"}"#, "[10, 0, 0]", "camera.motion.type", "must be"),
        (hole, r#"{"type": "velocity", "velocity": [1.2, 0, 0]}"#, "[10, 0, 0]", "camera.motion.velocity", "slower than light"),
        (hole, r#"{"type": "velocity"}"#, "[10, 0, 0]", "camera.motion.velocity", "required"),
        (hole, r#"{"type": "orbit"}"#, "[10, 0, 0]", "camera.motion.hole", "required"),
        (hole, r#"{"type": "orbit", "hole": 2}"#, "[10, 0, 0]", "camera.motion.hole", "does not exist"),
        (hole, r#"{"type": "orbit", "hole": -1}"#, "[10, 0, 0]", "camera.motion.hole", "index"),
        (hole, r#"{"type": "orbit", "hole": 0}"#, "[10, 0, 3]", "camera.motion", "equatorial plane"),
        (hole, r#"{"type": "orbit", "hole": 0}"#, "[2.5, 0, 0]", "camera.motion", "photon orbit"),
        (spinning, r#"{"type": "free_fall", "hole": 0}"#, "[10, 0, 0]", "camera.motion", "non-spinning"),
        (hole, r#"{"type": "rest", "hole": 0}"#, "[10, 0, 0]", "camera.motion.hole", "no effect"),
        (hole, r#"{"type": "orbit", "hole": 0, "velocity": [0, 0, 0]}"#, "[10, 0, 0]", "camera.motion.velocity", "no effect"),
    ] {
        let err = scene(hole, motion, eye);
        assert!(err.contains(field) && err.contains(words), "{motion} at {eye}: {err:?}");
    }
}
