//! The outbound leg's looser tolerance (`TraceSettings::outbound_slack`):
//! it changes no step before a ray leaves every hole behind, no status, and
//! exit directions only within what the tight trace's own error allows.

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::integrator::Step;
use gravlensx_core::trace::{Method, RayEnd, TraceSettings, DEFAULT_OUTBOUND_SLACK, OUTBOUND_RADIUS};
use gravlensx_core::{parse_camera, parse_scene, Scene, Tracer};

fn two_holes() -> (Scene, Camera) {
    let mut json: serde_json::Value = serde_json::from_str(include_str!("../../../examples/two_black_holes.json")).unwrap();
    json["camera"]["width"] = 64.into();
    json["camera"]["height"] = 36.into();
    (parse_scene(&json.to_string(), None).unwrap(), parse_camera(&json["camera"].to_string()).unwrap())
}

fn settings(slack: f64, tolerance: f64) -> TraceSettings {
    TraceSettings { outbound_slack: slack, tolerance, ..TraceSettings::new(Method::Adaptive) }
}

/// An accepted step: its start state, p_t and size.
type Trace = ([f64; 6], f64, f64);

/// Every camera ray's end and accepted steps.
fn trace_all(tracer: &Tracer, camera: &Camera) -> Vec<(RayEnd, Vec<Trace>)> {
    let (w, h) = (camera.width, camera.height);
    (0..w * h)
        .map(|k| {
            let d = camera.direction(((k % w) as f64 + 0.5) / w as f64, ((k / w) as f64 + 0.5) / h as f64);
            let mut steps = Vec::new();
            let end = tracer.trace_observed(camera.position, d, &mut |_| {}, &mut |p_t, s: &Step| steps.push((s.y0, p_t, s.h)));
            (end, steps)
        })
        .collect()
}

#[test]
fn only_outbound_steps_change_and_no_status_does() {
    let (scene, camera) = two_holes();
    let tight = trace_all(&scene.ray_tracer(settings(1.0, 1e-6)), &camera);
    let slack = trace_all(&scene.ray_tracer(settings(DEFAULT_OUTBOUND_SLACK, 1e-6)), &camera);
    let st = &scene.spacetime;
    let (mut changed, mut tight_evals, mut slack_evals) = (0, 0u64, 0u64);
    for ((te, ts), (se, ss)) in tight.iter().zip(&slack) {
        assert_eq!(te.status, se.status);
        tight_evals += te.evaluations as u64;
        slack_evals += se.evaluations as u64;
        // Up to the first step that starts outbound (judged here from the
        // velocity the Hamiltonian gives) the traces agree bit for bit:
        // every step before it has the same start and size, and it starts
        // where the tight one does.
        let outbound = |&(y, p_t, _): &Trace| {
            let x = DVec3::new(y[0], y[1], y[2]);
            let v = st.phase_derivative(x, [p_t, y[3], y[4], y[5]], false).v;
            let v = DVec3::new(v[1], v[2], v[3]);
            st.holes.iter().all(|hole| (x - hole.position).dot(v) > 0.0 && (x - hole.position).length() > OUTBOUND_RADIUS * hole.mass)
        };
        let key = |s: &Trace| (s.0, s.1);
        match ts.iter().position(outbound) {
            Some(m) => {
                assert!(ss.len() > m && ts[..m] == ss[..m], "a step before the first outbound one changed");
                assert_eq!(key(&ts[m]), key(&ss[m]), "the first outbound step starts elsewhere");
                changed += (ts != ss) as usize;
            }
            None => assert!(ts == ss, "a ray with no outbound step changed"),
        }
    }
    let rays = tight.len();
    assert!(changed > rays / 2, "only {changed} of {rays} rays have an outbound leg");
    let saved = 1.0 - slack_evals as f64 / tight_evals as f64;
    assert!(saved > 0.1, "the slack saves only {:.1} % of the evaluations", 100.0 * saved);
}

#[test]
fn outbound_slack_keeps_exit_directions_converged() {
    let (scene, camera) = two_holes();
    let exits = |s: TraceSettings| -> Vec<RayEnd> { trace_all(&scene.ray_tracer(s), &camera).into_iter().map(|(e, _)| e).collect() };
    let converged = exits(settings(1.0, 1e-10));
    let rms = |ends: &[RayEnd]| {
        let errs: Vec<f64> = ends
            .iter()
            .zip(&converged)
            .filter(|(_, c)| c.status as u8 == 0)
            .map(|(e, c)| e.direction.angle_between(c.direction).powi(2))
            .collect();
        (errs.iter().sum::<f64>() / errs.len() as f64).sqrt()
    };
    let (tight, slack) = (rms(&exits(settings(1.0, 1e-6))), rms(&exits(settings(DEFAULT_OUTBOUND_SLACK, 1e-6))));
    assert!(tight > 0.0 && slack < 1.5 * tight, "exit direction rms: {slack:e} with the slack, {tight:e} without");
}
