//! What every GravLensX extension module shares at the Python boundary (the
//! core's `_core` and the neural fields' module): scene and camera loading
//! with named errors, pass lists, GIL-free work with progress and cancel, and
//! render results as numpy arrays.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use numpy::ndarray::Array3;
use numpy::IntoPyArray;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

use gravlensx_core::camera::Camera;
use gravlensx_core::render::{Image, Pass, RenderStats, Stage};
use gravlensx_core::sampler::{MapSettings, Sampling};
use gravlensx_core::scene::{parse_camera, parse_scene, InputError, Scene};
use gravlensx_core::stars;
use gravlensx_core::trace::{Method, TraceSettings};

/// `gravlensx.SceneError(field, message)`, the one exception for bad input.
/// The class is Python's (python/gravlensx/_errors.py): every extension module
/// that compiles this file raises the same type. Should the import fail (the
/// module used outside its package), a plain ValueError with the same text.
pub fn scene_error(field: impl Into<String>, message: impl Into<String>) -> PyErr {
    static SCENE_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
    let (field, message) = (field.into(), message.into());
    Python::attach(|py| match SCENE_ERROR.import(py, "gravlensx._errors", "SceneError") {
        Ok(cls) => PyErr::from_type(cls.clone(), (field, message)),
        Err(_) => PyValueError::new_err(InputError::new(field, message).to_string()),
    })
}

pub fn input_error(e: InputError) -> PyErr {
    scene_error(e.field, e.message)
}

pub fn load_scene(scene_json: &str, base_dir: Option<String>) -> PyResult<Scene> {
    parse_scene(scene_json, base_dir.map(PathBuf::from).as_deref()).map_err(input_error)
}

/// The classical integrators by the names Python uses, the default first.
pub const METHODS: [Method; 3] = [Method::Adaptive, Method::Rk4, Method::Euler];

/// Integrator settings from keyword arguments, each checked by name.
pub fn settings(method: &str, tolerance: Option<f64>, step: Option<f64>, max_steps: Option<i64>) -> PyResult<TraceSettings> {
    let m = Method::parse(method).ok_or_else(|| {
        let names: Vec<String> = METHODS.iter().map(|m| format!("'{}'", m.name())).collect();
        scene_error("method", format!("must be one of {}, got {method:?}", names.join(", ")))
    })?;
    let mut s = TraceSettings::new(m);
    if let Some(t) = tolerance {
        if !(t.is_finite() && (1e-14..=1e-1).contains(&t)) {
            return Err(scene_error("tolerance", format!("must be between 1e-14 and 0.1, got {t}")));
        }
        s.tolerance = t;
    }
    if let Some(h) = step {
        if !(h.is_finite() && h > 0.0 && h <= 100.0) {
            return Err(scene_error("step", format!("must be positive and at most 100, got {h}")));
        }
        s.step = h;
    }
    if let Some(n) = max_steps {
        if !(1..=100_000_000).contains(&n) {
            return Err(scene_error("max_steps", format!("must be between 1 and 1e8, got {n}")));
        }
        s.max_steps = n as u32;
    }
    Ok(s)
}

/// Sampling from keyword arguments: "map" (the lensing map, with its
/// tolerances, and antialiased unless `antialias` is false: its footprint
/// filters and `refine`² rays in the samples that need them) or "full"
/// (every sample traced), each checked by name.
pub fn sampling(
    name: &str,
    map_tolerance: Option<f64>,
    disk_tolerance: Option<f64>,
    refine: Option<i64>,
    antialias: Option<bool>,
) -> PyResult<Sampling> {
    let mut map = if antialias == Some(false) { MapSettings::point_sampled() } else { MapSettings::default() };
    if let Some(k) = refine {
        if antialias == Some(false) {
            return Err(scene_error("refine", "only used with antialias=True"));
        }
        if !(1..=8).contains(&k) {
            return Err(scene_error("refine", format!("must be between 1 (none) and 8 rays per axis, got {k}")));
        }
        map.refine = k as usize;
    }
    if let Some(t) = map_tolerance {
        if !(t.is_finite() && (1e-9..=0.1).contains(&t)) {
            return Err(scene_error("map_tolerance", format!("must be between 1e-9 and 0.1 rad, got {t}")));
        }
        map.tolerance = t;
    }
    if let Some(t) = disk_tolerance {
        if !(t.is_finite() && (1e-9..=10.0).contains(&t)) {
            return Err(scene_error("disk_tolerance", format!("must be between 1e-9 and 10 M, got {t}")));
        }
        map.disk_tolerance = t;
    }
    match name {
        "map" => Ok(Sampling::Map(map)),
        "full" => {
            for (field, given) in [
                ("map_tolerance", map_tolerance.is_some()),
                ("disk_tolerance", disk_tolerance.is_some()),
                ("refine", refine.is_some()),
                ("antialias", antialias.is_some()),
            ] {
                if given {
                    return Err(scene_error(field, "only used with sampling='map'"));
                }
            }
            Ok(Sampling::Full)
        }
        _ => Err(scene_error("sampling", format!("must be 'map' or 'full', got {name:?}"))),
    }
}

/// The camera given as JSON (checked against the scene), else the scene's own.
pub fn scene_camera(scene: &Scene, camera_json: Option<&str>) -> PyResult<Camera> {
    match camera_json {
        Some(c) => {
            let mut cam = parse_camera(c).map_err(input_error)?;
            scene.check_camera(&mut cam, "camera").map_err(input_error)?;
            Ok(cam)
        }
        None => scene.camera.clone().ok_or_else(|| scene_error("camera", "the scene has no camera and none was given")),
    }
}

/// The passes to render for `wanted`: with the scene's stars, also those
/// their splat reads (`stars::passes_for`).
pub fn passes_with_stars(scene: &Scene, wanted: &[Pass]) -> Vec<Pass> {
    if scene.stars.is_some() {
        stars::passes_for(wanted)
    } else {
        wanted.to_vec()
    }
}

/// A finished render's passes with the scene's stars added, cut to
/// `wanted`, and the number of star images drawn.
pub fn add_stars(scene: &Scene, camera: &Camera, mut passes: Vec<(Pass, Image)>, wanted: &[Pass]) -> (Vec<(Pass, Image)>, usize) {
    let drawn = match &scene.stars {
        Some(field) => stars::add_to_passes(&mut passes, field, camera, scene.sky.center, scene.sky.brightness),
        None => 0,
    };
    passes.retain(|(p, _)| wanted.contains(p));
    (passes, drawn)
}

/// Pass names → passes (default: all), naming an unknown one.
pub fn parse_passes(passes: Option<Vec<String>>) -> PyResult<Vec<Pass>> {
    match passes {
        None => Ok(Pass::ALL.to_vec()),
        Some(names) => names
            .iter()
            .map(|n| {
                Pass::parse(n).ok_or_else(|| {
                    let all: Vec<_> = Pass::ALL.iter().map(|p| p.name()).collect();
                    scene_error("passes", format!("unknown pass {n:?} (known: {})", all.join(", ")))
                })
            })
            .collect(),
    }
}

pub fn check_samples(samples: i64) -> PyResult<()> {
    if !(1..=16).contains(&samples) {
        return Err(scene_error("samples", format!("must be between 1 and 16 per axis, got {samples}")));
    }
    Ok(())
}

/// (passes by name as (H, W, C) float32 arrays, stats dict).
pub fn render_output<'py>(
    py: Python<'py>,
    images: Vec<(Pass, Image)>,
    stats: &RenderStats,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
    let dict = PyDict::new(py);
    for (pass, img) in images {
        let arr =
            Array3::from_shape_vec((img.height, img.width, img.channels), img.data).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        dict.set_item(pass.name(), arr.into_pyarray(py))?;
    }
    let st = PyDict::new(py);
    st.set_item("rays", stats.rays)?;
    st.set_item("traced", stats.traced)?;
    st.set_item("retraced", stats.retraced)?;
    st.set_item("shadow_filled", stats.shadow_filled)?;
    st.set_item("escaped", stats.escaped)?;
    st.set_item("captured", stats.captured)?;
    st.set_item("failed", stats.failed)?;
    st.set_item("hits", stats.hits)?;
    st.set_item("steps", stats.steps)?;
    st.set_item("evaluations", stats.evaluations)?;
    st.set_item("max_steps", stats.max_steps)?;
    st.set_item("seconds", stats.seconds)?;
    let stages = PyDict::new(py);
    for stage in Stage::ALL {
        stages.set_item(stage.name(), stats.stages[stage as usize])?;
    }
    st.set_item("stages", stages)?;
    Ok((dict, st))
}

/// Run `work` on a helper thread with the GIL released; on this thread call
/// `progress(done, total)` about ten times a second. A callback returning
/// False, raising, or a Ctrl-C cancels the work.
pub fn run_with_progress<T: Send>(
    py: Python<'_>,
    progress: Option<Py<PyAny>>,
    total: usize,
    done: &AtomicUsize,
    cancel: &AtomicBool,
    work: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    let value = run_polling(py, progress.as_ref(), cancel, work, |py| {
        let n = done.load(Ordering::Relaxed);
        Ok(Some(PyTuple::new(py, [n, total])?))
    })?;
    if let Some(cb) = &progress {
        cb.call1(py, (total, total))?;
    }
    Ok(value)
}

/// The general form: `args(py)` builds the callback's arguments each poll
/// (None: nothing new to report).
pub fn run_polling<T: Send>(
    py: Python<'_>,
    progress: Option<&Py<PyAny>>,
    cancel: &AtomicBool,
    work: impl FnOnce() -> T + Send,
    args: impl Fn(Python<'_>) -> PyResult<Option<Bound<'_, PyTuple>>> + Sync,
) -> PyResult<T> {
    let mut callback_error: Option<PyErr> = None;
    let mut last: Option<String> = None;
    // One poll: Ctrl-C, and the callback when there is news; False or an
    // exception from it cancels the work.
    let mut poll = |py: Python<'_>| {
        if let Err(e) = py.check_signals() {
            cancel.store(true, Ordering::Relaxed);
            callback_error.get_or_insert(e);
        }
        let (Some(cb), true) = (progress, callback_error.is_none()) else { return };
        let call = args(py).and_then(|a| {
            let Some(a) = a else { return Ok(None) };
            // Only call when something changed since the last call.
            let key = a.repr().map(|r| r.to_string()).unwrap_or_default();
            if last.as_deref() == Some(key.as_str()) {
                return Ok(None);
            }
            last = Some(key);
            cb.call1(py, a).map(Some)
        });
        match call {
            Ok(Some(r)) => {
                if r.bind(py).is(&*pyo3::types::PyBool::new(py, false)) {
                    cancel.store(true, Ordering::Relaxed);
                }
            }
            Ok(None) => {}
            Err(e) => {
                cancel.store(true, Ordering::Relaxed);
                callback_error = Some(e);
            }
        }
    };
    // Once before the work starts, so a cancel is seen however short the work.
    poll(py);
    let result = py.detach(|| {
        std::thread::scope(|scope| {
            // The worker says when it is done, so a short render returns at
            // once rather than at the next poll; a panic drops the sender.
            let (done, finished) = std::sync::mpsc::channel::<()>();
            let handle = scope.spawn(move || {
                let out = work();
                let _ = done.send(());
                out
            });
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = finished.recv_timeout(Duration::from_millis(50)) {
                Python::attach(&mut poll);
            }
            handle.join()
        })
    });
    if let Some(e) = callback_error {
        return Err(e);
    }
    result.map_err(|_| PyRuntimeError::new_err("internal error: the worker thread panicked"))
}
