//! `gravlensx._core`: the Python face of the core. Deliberately thin: it
//! converts arguments, releases the GIL while Rust works, reports progress
//! from the calling thread, and turns every input problem into a
//! `gravlensx.SceneError` (a ValueError) whose `.field` names the culprit.
//! Nothing here panics across the boundary.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize};

use glam::DVec3;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyReadonlyArray2};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use gravlensx_core::geometry::Mesh;
use gravlensx_core::parallel::map_indexed;
use gravlensx_core::render::{ClassicalShader, Images, Pass, Progress, RenderOptions};
use gravlensx_core::sampler::Sampling;
use gravlensx_core::scene::Scene;
use gravlensx_core::trace::trace_batch;

pub mod bridge;
use bridge::{load_scene, run_with_progress, scene_error, settings};

create_exception!(_core, Cancelled, PyException, "The operation was cancelled; nothing was returned.");

/// One object as Python hands it over: (index, vertices (N, 3) float32,
/// triangles (K, 3) uint32), both C-contiguous (`gravlensx._geometry`).
type PyMesh<'py> = (i64, PyReadonlyArray2<'py, f32>, PyReadonlyArray2<'py, u32>);

/// Give `scene` the objects `geometry` (checked by field, `geometry[i]…`):
/// the arrays are read in place, and the hierarchy is built with the GIL
/// released.
fn set_geometry(py: Python<'_>, scene: &mut Scene, geometry: Option<Vec<PyMesh<'_>>>) -> PyResult<()> {
    let Some(objects) = geometry else { return Ok(()) };
    let mut meshes = Vec::with_capacity(objects.len());
    for (i, (index, vertices, triangles)) in objects.iter().enumerate() {
        let slice = |name: &str, shape: &[usize]| -> PyResult<()> {
            if shape.len() != 2 || shape[1] != 3 {
                return Err(scene_error(format!("geometry[{i}].{name}"), format!("must have shape (N, 3), got {shape:?}")));
            }
            Ok(())
        };
        slice("vertices", vertices.as_array().shape())?;
        slice("triangles", triangles.as_array().shape())?;
        let contiguous = |name: &str| scene_error(format!("geometry[{i}].{name}"), "must be C-contiguous");
        let v = vertices.as_slice().map_err(|_| contiguous("vertices"))?;
        let t = triangles.as_slice().map_err(|_| contiguous("triangles"))?;
        meshes.push(Mesh { index: *index, vertices: v, triangles: t });
    }
    py.detach(|| scene.set_geometry(&meshes, "geometry")).map_err(bridge::input_error)
}

/// Render a scene. Returns (passes, stats): passes maps a name to a float32
/// array (H, W, C), row 0 at the top; stats is a dict of counts and seconds.
#[pyfunction]
#[pyo3(signature = (scene_json, base_dir=None, camera_json=None, method="adaptive", tolerance=None, step=None, max_steps=None, passes=None, samples=1, progress=None, sampling="map", map_tolerance=None, disk_tolerance=None, refine=None, antialias=None, geometry=None))]
#[allow(clippy::too_many_arguments)]
fn render<'py>(
    py: Python<'py>,
    scene_json: &str,
    base_dir: Option<String>,
    camera_json: Option<&str>,
    method: &str,
    tolerance: Option<f64>,
    step: Option<f64>,
    max_steps: Option<i64>,
    passes: Option<Vec<String>>,
    samples: i64,
    progress: Option<Py<PyAny>>,
    sampling: &str,
    map_tolerance: Option<f64>,
    disk_tolerance: Option<f64>,
    refine: Option<i64>,
    antialias: Option<bool>,
    geometry: Option<Vec<PyMesh<'py>>>,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
    let mut scene = load_scene(scene_json, base_dir)?;
    let camera = bridge::scene_camera(&scene, camera_json)?;
    let passes = bridge::parse_passes(passes)?;
    bridge::check_samples(samples)?;
    let rendered = bridge::passes_with_stars(&scene, &passes);
    let opts = RenderOptions {
        passes: rendered,
        samples: samples as u32,
        sampling: bridge::sampling(sampling, map_tolerance, disk_tolerance, refine, antialias)?,
    };
    let trace = opts.trace_settings(&camera, settings(method, tolerance, step, max_steps)?);
    set_geometry(py, &mut scene, geometry)?;
    let shader = ClassicalShader::new(&scene, &camera, &opts.passes, trace);
    let mut images = Images::new(camera.width, camera.height, &opts.passes);
    let prog = Progress::default();
    let out = run_with_progress(py, progress, camera.height, &prog.rows_done, &prog.cancel, || {
        gravlensx_core::render(&shader, &camera, &opts, &prog, &mut |band| images.add(band))
    })?;
    let stats = out.map_err(|_| Cancelled::new_err("render cancelled"))?;
    let (passes, star_images) = py.detach(|| bridge::add_stars(&scene, &camera, images.passes, &passes));
    let (dict, st) = bridge::render_output(py, passes, &stats)?;
    st.set_item("star_images", star_images)?;
    st.set_item("method", trace.method.name())?;
    st.set_item("sampling", if matches!(opts.sampling, Sampling::Full) { "full" } else { "map" })?;
    Ok((dict, st))
}

fn rows3(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<DVec3>> {
    let v = a.as_array();
    if v.ncols() != 3 {
        return Err(scene_error(name, format!("must have shape (N, 3), got {:?}", v.shape())));
    }
    v.rows()
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            let p = DVec3::new(r[0], r[1], r[2]);
            if p.is_finite() {
                Ok(p)
            } else {
                Err(scene_error(format!("{name}[{i}]"), format!("must be finite, got {p}")))
            }
        })
        .collect()
}

/// (origin, direction) pairs from two (N, 3) arrays, each row checked.
fn ray_pairs(origins: &PyReadonlyArray2<'_, f64>, directions: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<(DVec3, DVec3)>> {
    let o = rows3("origins", origins)?;
    let d = rows3("directions", directions)?;
    if o.len() != d.len() {
        return Err(scene_error("directions", format!("{} rows, but origins has {}", d.len(), o.len())));
    }
    if let Some(i) = d.iter().position(|v| v.length_squared() == 0.0) {
        return Err(scene_error(format!("directions[{i}]"), "must be non-zero"));
    }
    Ok(o.into_iter().zip(d).collect())
}

/// Trace rays from `origins` along `directions` (both (N, 3) float64),
/// ending on the surfaces of `geometry` where given. Returns a dict: status
/// (N,) uint8, position (N, 3), direction (N, 3), object (N,) int32,
/// steps (N,) uint32, evaluations (N,) uint32.
#[pyfunction]
#[pyo3(signature = (scene_json, origins, directions, base_dir=None, method="adaptive", tolerance=None, step=None, max_steps=None, progress=None, geometry=None))]
#[allow(clippy::too_many_arguments)]
fn trace_rays<'py>(
    py: Python<'py>,
    scene_json: &str,
    origins: PyReadonlyArray2<'py, f64>,
    directions: PyReadonlyArray2<'py, f64>,
    base_dir: Option<String>,
    method: &str,
    tolerance: Option<f64>,
    step: Option<f64>,
    max_steps: Option<i64>,
    progress: Option<Py<PyAny>>,
    geometry: Option<Vec<PyMesh<'py>>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut scene = load_scene(scene_json, base_dir)?;
    let rays = ray_pairs(&origins, &directions)?;
    let s = settings(method, tolerance, step, max_steps)?;
    set_geometry(py, &mut scene, geometry)?;
    let tracer = scene.ray_tracer(s);
    let (done, cancel) = (AtomicUsize::new(0), AtomicBool::new(false));
    let ends = run_with_progress(py, progress, rays.len(), &done, &cancel, || trace_batch(&tracer, &rays, &done, &cancel))?
        .map_err(|_| Cancelled::new_err("tracing cancelled"))?;
    let n = ends.len();
    let status = Array1::from_iter(ends.iter().map(|e| e.status as u8));
    let steps = Array1::from_iter(ends.iter().map(|e| e.steps));
    let evals = Array1::from_iter(ends.iter().map(|e| e.evaluations));
    let pos = Array2::from_shape_fn((n, 3), |(i, k)| ends[i].position[k]);
    let dir = Array2::from_shape_fn((n, 3), |(i, k)| ends[i].direction[k]);
    let out = PyDict::new(py);
    out.set_item("status", status.into_pyarray(py))?;
    out.set_item("position", pos.into_pyarray(py))?;
    out.set_item("direction", dir.into_pyarray(py))?;
    out.set_item("object", Array1::from_iter(ends.iter().map(|e| e.object)).into_pyarray(py))?;
    out.set_item("steps", steps.into_pyarray(py))?;
    out.set_item("evaluations", evals.into_pyarray(py))?;
    Ok(out)
}

/// Sample rays along their path length: the state at each of `taus` (T,),
/// ascending and ≥ 0. Returns position (N, T, 3), direction (N, T, 3) unit
/// tangents, valid (N, T) (False past a ray's end: those rows are zero),
/// status (N,) and path_length (N,).
#[pyfunction]
#[pyo3(signature = (scene_json, origins, directions, taus, base_dir=None, method="adaptive", tolerance=None, step=None, max_steps=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn sample_rays<'py>(
    py: Python<'py>,
    scene_json: &str,
    origins: PyReadonlyArray2<'py, f64>,
    directions: PyReadonlyArray2<'py, f64>,
    taus: numpy::PyReadonlyArray1<'py, f64>,
    base_dir: Option<String>,
    method: &str,
    tolerance: Option<f64>,
    step: Option<f64>,
    max_steps: Option<i64>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let scene = load_scene(scene_json, base_dir)?;
    let rays = ray_pairs(&origins, &directions)?;
    let taus: Vec<f64> = taus.as_array().iter().copied().collect();
    if let Some(i) = taus.iter().position(|t| !(t.is_finite() && *t >= 0.0)) {
        return Err(scene_error(format!("taus[{i}]"), format!("must be finite and ≥ 0, got {}", taus[i])));
    }
    if let Some(i) = taus.windows(2).position(|w| w[1] < w[0]) {
        return Err(scene_error(format!("taus[{}]", i + 1), format!("must not decrease ({} after {})", taus[i + 1], taus[i])));
    }
    let s = settings(method, tolerance, step, max_steps)?;
    let tracer = scene.ray_tracer(s);
    let (done, cancel) = (AtomicUsize::new(0), AtomicBool::new(false));
    let results = run_with_progress(py, progress, rays.len(), &done, &cancel, || {
        map_indexed(rays.len(), &done, &cancel, |i| tracer.sample_path(rays[i].0, rays[i].1, &taus))
    })?
    .map_err(|_| Cancelled::new_err("sampling cancelled"))?;
    let (n, t) = (results.len(), taus.len());
    let mut pos = Array3::<f64>::zeros((n, t, 3));
    let mut dir = Array3::<f64>::zeros((n, t, 3));
    let mut valid = Array2::<bool>::from_elem((n, t), false);
    for (i, (_, samples)) in results.iter().enumerate() {
        for (k, s) in samples.iter().enumerate() {
            if let Some((x, d)) = s {
                for c in 0..3 {
                    pos[[i, k, c]] = x[c];
                    dir[[i, k, c]] = d[c];
                }
                valid[[i, k]] = true;
            }
        }
    }
    let out = PyDict::new(py);
    out.set_item("position", pos.into_pyarray(py))?;
    out.set_item("direction", dir.into_pyarray(py))?;
    out.set_item("valid", valid.into_pyarray(py))?;
    out.set_item("status", Array1::from_iter(results.iter().map(|(e, _)| e.status as u8)).into_pyarray(py))?;
    out.set_item("path_length", Array1::from_iter(results.iter().map(|(e, _)| e.path_length)).into_pyarray(py))?;
    Ok(out)
}

/// The scene's JSON text with its texture paths made absolute against `base_dir`.
#[pyfunction]
fn absolute_texture_paths(scene_json: &str, base_dir: &str) -> PyResult<String> {
    gravlensx_core::absolute_texture_paths(scene_json, std::path::Path::new(base_dir)).map_err(bridge::input_error)
}

/// Validate a scene; returns a summary dict (holes, disks, camera) or raises SceneError.
#[pyfunction]
#[pyo3(signature = (scene_json, base_dir=None))]
fn validate_scene<'py>(py: Python<'py>, scene_json: &str, base_dir: Option<String>) -> PyResult<Bound<'py, PyDict>> {
    let scene = load_scene(scene_json, base_dir)?;
    let out = PyDict::new(py);
    let holes: Vec<(f64, f64, f64, f64)> =
        scene.spacetime.holes.iter().map(|h| (h.mass, h.a, h.horizon_radius(), h.isco_prograde())).collect();
    out.set_item("holes", holes)?;
    out.set_item("disks", scene.disks.len())?;
    out.set_item("has_camera", scene.camera.is_some())?;
    out.set_item("sky_radius", scene.sky.radius)?;
    Ok(out)
}

/// Characteristic radii of a Kerr hole of mass m and spin parameter a (|a| ≤ m),
/// in Boyer–Lindquist r: horizon, prograde ISCO, prograde and retrograde photon orbits.
#[pyfunction]
fn kerr_radii<'py>(py: Python<'py>, mass: f64, a: f64) -> PyResult<Bound<'py, PyDict>> {
    if !(mass.is_finite() && mass > 0.0) {
        return Err(scene_error("mass", format!("must be positive, got {mass}")));
    }
    if !(a.is_finite() && a.abs() <= mass) {
        return Err(scene_error("a", format!("|a| must not exceed the mass {mass}, got {a}")));
    }
    let h = gravlensx_core::spacetime::KerrHole::new(DVec3::ZERO, mass, DVec3::new(0.0, 0.0, a.abs()), 0.0);
    let (pro, retro) = h.photon_orbits();
    let d = PyDict::new(py);
    d.set_item("horizon", h.horizon_radius())?;
    d.set_item("isco_prograde", h.isco_prograde())?;
    d.set_item("photon_prograde", pro)?;
    d.set_item("photon_retrograde", retro)?;
    Ok(d)
}

/// Write an (H, W, C) float32 image as EXR (linear) or PNG/JPEG/TIFF (sRGB 8-bit).
#[pyfunction]
fn save_image(path: PathBuf, image: numpy::PyReadonlyArray3<'_, f32>) -> PyResult<()> {
    let a = image.as_array();
    let (h, w, c) = (a.shape()[0], a.shape()[1], a.shape()[2]);
    let data: Vec<f32> = a.iter().copied().collect();
    gravlensx_core::image_io::save(&path, w, h, c, &data).map_err(|m| scene_error("path", m))
}

/// The core's sRGB encoding (`texture::linear_to_srgb`, what PNG output
/// uses) applied to every value of a float32 array of any shape: clipped to
/// [0, 1], then encoded.
#[pyfunction]
fn linear_to_srgb<'py>(py: Python<'py>, values: numpy::PyReadonlyArrayDyn<'py, f32>) -> Bound<'py, numpy::PyArrayDyn<f32>> {
    values.as_array().mapv(gravlensx_core::texture::linear_to_srgb).into_pyarray(py)
}

/// Run the stress suite (`fast` = the subset the tests use; `only` filters
/// case names). Calls `on_case(report)` as each case finishes; returns all reports.
#[pyfunction]
#[pyo3(signature = (fast=true, only=None, on_case=None))]
fn stress<'py>(py: Python<'py>, fast: bool, only: Option<String>, on_case: Option<Py<PyAny>>) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let to_dict = |py: Python<'py>, r: &gravlensx_core::stress::StressReport| -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("name", &r.name)?;
        d.set_item("rays", r.rays)?;
        d.set_item("escaped", r.escaped)?;
        d.set_item("captured", r.captured)?;
        d.set_item("failed", r.failed)?;
        d.set_item("non_finite", r.non_finite)?;
        d.set_item("wrong", r.wrong)?;
        d.set_item("chaotic", r.chaotic)?;
        d.set_item("max_steps", r.max_steps)?;
        d.set_item("seconds", r.seconds)?;
        d.set_item("null_drift", r.null_drift)?;
        d.set_item("energy_drift", r.energy_drift)?;
        d.set_item("lz_drift", r.lz_drift)?;
        d.set_item("identical", r.identical)?;
        d.set_item("peak_band_bytes", r.peak_band_bytes)?;
        d.set_item("note", &r.note)?;
        Ok(d)
    };
    use gravlensx_core::stress;
    let mut out = Vec::new();
    // One case at a time with the GIL released, so Python sees each report as it lands.
    for case in stress::selected(fast, only.as_deref()) {
        let r = py.detach(|| stress::run_case(&case, stress::settings()));
        let d = to_dict(py, &r)?;
        if let Some(cb) = &on_case {
            cb.call1(py, (d.clone(),))?;
        }
        py.check_signals()?;
        out.push(d);
    }
    Ok(out)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(trace_rays, m)?)?;
    m.add_function(wrap_pyfunction!(sample_rays, m)?)?;
    m.add_function(wrap_pyfunction!(validate_scene, m)?)?;
    m.add_function(wrap_pyfunction!(absolute_texture_paths, m)?)?;
    m.add_function(wrap_pyfunction!(save_image, m)?)?;
    m.add_function(wrap_pyfunction!(stress, m)?)?;
    m.add_function(wrap_pyfunction!(kerr_radii, m)?)?;
    m.add_function(wrap_pyfunction!(linear_to_srgb, m)?)?;
    m.add("Cancelled", m.py().get_type::<Cancelled>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("DEFAULT_TOLERANCE", gravlensx_core::trace::DEFAULT_TOLERANCE)?;
    m.add("DEFAULT_MAP_TOLERANCE", gravlensx_core::sampler::DEFAULT_MAP_TOLERANCE)?;
    m.add("DEFAULT_DISK_TOLERANCE", gravlensx_core::sampler::DEFAULT_DISK_TOLERANCE)?;
    m.add("PASSES", PyTuple::new(m.py(), Pass::ALL.map(Pass::name))?)?;
    m.add("METHODS", PyTuple::new(m.py(), bridge::METHODS.map(|m| m.name()))?)?;
    Ok(())
}
