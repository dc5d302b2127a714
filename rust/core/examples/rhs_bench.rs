//! Microbenchmark of the ray ODE's right-hand side (`PathLengthRhs::eval`,
//! i.e. `Spacetime::phase_derivative` plus the path-length scaling) and of one
//! Dormand–Prince step, for 1, 2, 3 and 8 holes with spins along z and tilted,
//! at states on real rays 3–60 M from the holes. It also measures this core's
//! floating-point peak with an FMA-throughput loop, for the ratio.
//!
//!   cargo run --release -p gravlensx-core --example rhs_bench [-- --quick]
//!
//! Outside the `BEGIN lockstep` … `END lockstep` blocks it uses only APIs that
//! exist since the first release of the RHS: drop those blocks and the same
//! file runs on older checkouts for comparisons.

use std::hint::black_box;
use std::time::Instant;

use gravlensx_core::geodesic::{ray_start, PathLengthRhs};
use gravlensx_core::integrator::dopri5::Dopri5;
use gravlensx_core::integrator::{Rhs, Y};
use gravlensx_core::spacetime::Spacetime;
use gravlensx_core::{parse_camera, parse_scene, Method, TraceSettings, Tracer};

#[path = "../tests/common/scenes.rs"]
mod scenes;
use scenes::{scene as spacetime, Lcg};

/// Ray states (p_t, y) at 3–60 M from a random hole, random directions.
fn states(st: &Spacetime, count: usize, rng: &mut Lcg) -> Vec<(f64, Y)> {
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let h = &st.holes[(rng.next() * st.holes.len() as f64) as usize % st.holes.len()];
        let d = 3.0 + 57.0 * rng.next() * rng.next();
        let x = h.position + rng.unit() * d;
        if let Some(s) = ray_start(st, x, rng.unit()) {
            out.push((s.p_t, s.y));
        }
    }
    out
}

/// Fastest of `runs` timings of `f` (seconds): the least disturbed by other
/// processes on a shared machine.
fn best_time(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[0]
}

/// ns per `eval` over the state set.
fn time_eval(st: &Spacetime, set: &[(f64, Y)], reps: usize) -> f64 {
    let secs = best_time(7, || {
        let mut acc = 0.0;
        for _ in 0..reps {
            for (p_t, y) in set {
                let rhs = PathLengthRhs { spacetime: st, p_t: *p_t };
                acc += black_box(rhs.eval(black_box(y)))[3];
            }
        }
        black_box(acc);
    });
    secs * 1e9 / (reps * set.len()) as f64
}

/// ns per accepted Dormand–Prince step (first step from each state, h = 0.05 M) and evaluations per step.
fn time_step(st: &Spacetime, set: &[(f64, Y)], reps: usize) -> (f64, f64) {
    let mut evals = 0u64;
    let mut steps = 0u64;
    let secs = best_time(7, || {
        evals = 0;
        steps = 0;
        for _ in 0..reps {
            for (p_t, y) in set {
                let rhs = PathLengthRhs { spacetime: st, p_t: *p_t };
                let mut stepper = Dopri5::new(1e-6, 0.05);
                if let Ok((s, n)) = stepper.step(&rhs, black_box(y), 1e3, 1e-13) {
                    black_box(s.y1);
                    evals += n as u64;
                    steps += 1;
                }
            }
        }
    });
    (secs * 1e9 / steps as f64, evals as f64 / steps as f64)
}

// BEGIN lockstep
/// ns per evaluation inside one Dormand–Prince attempt (h = 0.05 M, six
/// evaluations and the stage sums), one ray at a time and four in lockstep.
fn time_lockstep(st: &Spacetime, set: &[(f64, Y)], reps: usize) -> (f64, f64) {
    use gravlensx_core::integrator::dopri5::attempt;
    use gravlensx_core::integrator::lockstep::attempt4;
    use gravlensx_core::lanes::F4;
    let k1: Vec<Y> = set.iter().map(|(p_t, y)| PathLengthRhs { spacetime: st, p_t: *p_t }.eval(y)).collect();
    let one = best_time(7, || {
        for _ in 0..reps {
            for ((p_t, y), k) in set.iter().zip(&k1) {
                let rhs = PathLengthRhs { spacetime: st, p_t: *p_t };
                black_box(attempt(&rhs, black_box(y), k, 0.05, 1e-6, 1e-13, 0.0).err);
            }
        }
    });
    let lanes = |v: &[Y]| -> [F4; 6] { std::array::from_fn(|c| F4(std::array::from_fn(|l| v[l][c]))) };
    let groups: Vec<(F4, [F4; 6], [F4; 6])> = (0..set.len() / 4)
        .map(|g| {
            let ys: Vec<Y> = set[4 * g..4 * g + 4].iter().map(|s| s.1).collect();
            (F4(std::array::from_fn(|l| set[4 * g + l].0)), lanes(&ys), lanes(&k1[4 * g..4 * g + 4]))
        })
        .collect();
    let four = best_time(7, || {
        for _ in 0..reps {
            for (p_t, y, k) in &groups {
                let rhs = PathLengthRhs { spacetime: st, p_t: *p_t };
                black_box(attempt4(&rhs, black_box(y), k, F4([0.05; 4]), F4([1e-6; 4]), F4([1e-13; 4]), F4([0.0; 4])).err);
            }
        }
    });
    let evals = (reps * set.len() * 6) as f64;
    (one * 1e9 / evals, four * 1e9 / evals)
}
// END lockstep

/// Peak double-precision FLOP/s of one core: 4-wide FMA (AVX2) on 10
/// independent accumulators, 2 FLOP per lane, and the scalar mul+add peak
/// (what code built for baseline x86-64, as this crate is, can reach).
#[cfg(target_arch = "x86_64")]
fn peak() -> (f64, f64) {
    use std::arch::x86_64::*;
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fma_loop(iters: u64) -> f64 {
        let m = _mm256_set1_pd(0.999_999_9);
        let c = _mm256_set1_pd(1e-9);
        let mut a = [_mm256_set1_pd(1.0); 10];
        for _ in 0..iters {
            for acc in a.iter_mut() {
                *acc = _mm256_fmadd_pd(*acc, m, c);
            }
        }
        let mut out = [0.0; 4];
        let mut s = a[0];
        for v in &a[1..] {
            s = _mm256_add_pd(s, *v);
        }
        _mm256_storeu_pd(out.as_mut_ptr(), s);
        out.iter().sum()
    }
    fn scalar_loop(iters: u64) -> f64 {
        let m = black_box(0.999_999_9);
        let c = black_box(1e-9);
        let mut a = [1.0f64; 12];
        for _ in 0..iters {
            for acc in a.iter_mut() {
                *acc = *acc * m + c;
            }
        }
        a.iter().sum()
    }
    let iters = 20_000_000u64;
    let vector = if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        let s = best_time(5, || {
            black_box(unsafe { fma_loop(black_box(iters)) });
        });
        (iters * 10 * 4 * 2) as f64 / s
    } else {
        f64::NAN
    };
    let s = best_time(5, || {
        black_box(scalar_loop(black_box(iters)));
    });
    (vector, (iters * 12 * 2) as f64 / s)
}

#[cfg(not(target_arch = "x86_64"))]
fn peak() -> (f64, f64) {
    (f64::NAN, f64::NAN)
}

/// Where a ray's time goes apart from the RHS: the paper's two-hole scene
/// (examples/two_black_holes.json, run from the repository root), every 16th
/// pixel of its camera at 320×180, traced adaptively with and without its disk
/// planes. Prints ns per ray, evaluations per ray, and the share of the time
/// that `evaluations × ns/eval` (ns/eval measured on states along these rays' paths) explains.
fn trace_overhead(quick: bool) {
    let Ok(text) = std::fs::read_to_string("examples/two_black_holes.json") else {
        println!("(examples/two_black_holes.json not found: run from the repository root for the trace section)");
        return;
    };
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("scene JSON");
    json["camera"]["width"] = 320.into();
    json["camera"]["height"] = 180.into();
    let scene = parse_scene(&json.to_string(), Some(std::path::Path::new("examples"))).expect("scene");
    let camera = parse_camera(&json["camera"].to_string()).expect("camera");
    let stride = if quick { 61 } else { 16 };
    let rays: Vec<_> = (0..320 * 180).step_by(stride).map(|i| camera.pixel_direction(i % 320, i / 320)).collect();
    let planes: Vec<_> = scene.disks.iter().map(|d| d.plane.clone()).collect();
    // States visited by these rays, to time the RHS where the rays spend their evaluations.
    let st = &scene.spacetime;
    let tracer = |disks| Tracer::to_sphere(st, scene.sky.center, scene.sky.radius, disks, TraceSettings::new(Method::Adaptive));
    let mut visited: Vec<(f64, Y)> = Vec::new();
    for (k, d) in rays.iter().enumerate().step_by(8) {
        let mut n = 0;
        tracer(&planes).trace_observed(camera.position, *d, &mut |_| {}, &mut |p_t, s| {
            n += 1;
            if n % 4 == k % 4 {
                visited.push((p_t, s.y1));
            }
        });
    }
    let ns_eval = time_eval(st, &visited, if quick { 5 } else { 50 });
    for (label, disks) in [("no disks", &[][..]), ("with disks", &planes[..])] {
        let t = tracer(disks);
        let mut evals = 0u64;
        let mut steps = 0u64;
        let secs = best_time(5, || {
            evals = 0;
            steps = 0;
            for d in &rays {
                let end = t.trace(camera.position, *d, &mut |c| {
                    black_box(c);
                });
                evals += end.evaluations as u64;
                steps += end.steps as u64;
            }
        });
        let ns_ray = secs * 1e9 / rays.len() as f64;
        let per_ray = evals as f64 / rays.len() as f64;
        println!(
            "trace {label:10}: {ns_ray:9.0} ns/ray, {per_ray:6.1} evals/ray, {:6.1} steps/ray, {ns_eval:6.1} ns/eval on their states, RHS share {:4.1} %",
            steps as f64 / rays.len() as f64,
            100.0 * per_ray * ns_eval / ns_ray
        );
        // BEGIN lockstep
        let origins: Vec<_> = rays.iter().map(|&d| (camera.position, d)).collect();
        let secs4 = best_time(5, || {
            black_box(t.trace_rays(&origins, &mut |_, c| {
                black_box(c);
            }));
        });
        println!(
            "trace {label:10}: {:9.0} ns/ray four rays in lockstep, {:.2}x the one-ray trace",
            secs4 * 1e9 / rays.len() as f64,
            secs / secs4
        );
        // END lockstep
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // `--count N REPS`: only evaluate the N-hole set (spins along z) REPS times, no timing:
    // for instruction counts under valgrind --tool=callgrind (difference two REPS).
    if let Some(i) = args.iter().position(|a| a == "--count") {
        let n: usize = args[i + 1].parse().expect("holes");
        let reps: usize = args[i + 2].parse().expect("reps");
        let st = spacetime(n, args.iter().any(|a| a == "--tilted"));
        let set = states(&st, 512, &mut Lcg(12345 + n as u64));
        let mut acc = 0.0;
        for _ in 0..reps {
            for (p_t, y) in &set {
                acc += black_box(PathLengthRhs { spacetime: &st, p_t: *p_t }.eval(black_box(y)))[3];
            }
        }
        println!("{acc}");
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let (reps, step_reps) = if quick { (20, 2) } else { (200, 20) };
    let (vector_peak, scalar_peak) = peak();
    println!("peak per core: {:.2} GFLOP/s (AVX2 FMA), {:.2} GFLOP/s (scalar mul+add)", vector_peak * 1e-9, scalar_peak * 1e-9);
    println!("holes | spins   | ns/eval | ns/step | evals/step");
    for n in [1usize, 2, 3, 8] {
        for tilted in [false, true] {
            let st = spacetime(n, tilted);
            let mut rng = Lcg(12345 + n as u64);
            let set = states(&st, 512, &mut rng);
            let ns_eval = time_eval(&st, &set, reps);
            let (ns_step, evals) = time_step(&st, &set, step_reps);
            let spin = if tilted { "tilted" } else { "along z" };
            println!("{n:5} | {spin:7} | {ns_eval:7.1} | {ns_step:7.1} | {evals:.2}");
            // BEGIN lockstep
            if PathLengthRhs::lockstep(&st) {
                let (one, four) = time_lockstep(&st, &set, step_reps);
                println!("      |  one Dormand–Prince attempt (6 evaluations) per ray: {one:7.1} ns/eval one ray, {four:7.1} ns/eval four in lockstep ({:.2}x)", one / four);
            }
            // END lockstep
        }
    }
    trace_overhead(quick);
}
