//! `gravlensx_neural`: neural fields from Python. Imported only by
//! `gravlensx.neural` (after `import torch` has loaded libtorch), so a
//! classical render never loads it. Thin like `_core`: arguments checked by
//! name, the GIL released while Rust works, progress polled on this thread.

use std::path::PathBuf;

use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyTuple};

use _core::bridge::{self, input_error, load_scene, scene_error};
use gravlensx_core::render::{Images, Progress, RenderOptions};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::{parse_device, spacetime_hash as hash_of, Fields, FieldsError, FILE_SUFFIX};
use gravlensx_neural::shader::{NeuralOptions, NeuralShader};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;

create_exception!(gravlensx_neural, Cancelled, PyException, "The operation was cancelled.");
create_exception!(gravlensx_neural, FieldsFileError, PyValueError, "A fields file is damaged, truncated or not a fields file.");
create_exception!(gravlensx_neural, FieldsMismatch, PyValueError, "Fields were trained for another spacetime or are incomplete.");

fn py_err(e: FieldsError) -> PyErr {
    match e {
        FieldsError::Invalid(e) => input_error(e),
        FieldsError::Io(_) => PyOSError::new_err(e.to_string()),
        FieldsError::Corrupt(_) => FieldsFileError::new_err(e.to_string()),
        FieldsError::Mismatch(_) => FieldsMismatch::new_err(e.to_string()),
        FieldsError::Torch(_) => PyRuntimeError::new_err(e.to_string()),
    }
}

/// x > 0 (false for NaN).
fn positive(x: f64) -> bool {
    x.partial_cmp(&0.0) == Some(std::cmp::Ordering::Greater)
}

/// A preset, with `overrides` (JSON object) merged over it key by key.
fn config(preset: &str, overrides: Option<&str>) -> PyResult<FieldConfig> {
    let p = Preset::parse(preset)
        .ok_or_else(|| scene_error("preset", format!("must be one of {}, got {preset:?}", Preset::NAMES.join(", "))))?;
    let cfg = FieldConfig::preset(p);
    let Some(text) = overrides else { return Ok(cfg) };
    let mut base = serde_json::to_value(&cfg).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let over: serde_json::Value = serde_json::from_str(text).map_err(|e| scene_error("overrides", format!("not JSON ({e})")))?;
    fn merge(base: &mut serde_json::Value, over: &serde_json::Value, path: &str) -> PyResult<()> {
        let Some(o) = over.as_object() else { return Err(scene_error(format!("overrides{path}"), "must be an object")) };
        for (k, v) in o {
            let field = format!("{path}.{k}");
            let slot = base.get_mut(k).ok_or_else(|| scene_error(format!("overrides{field}"), "unknown setting"))?;
            if slot.is_object() {
                merge(slot, v, &field)?;
            } else {
                *slot = v.clone();
            }
        }
        Ok(())
    }
    merge(&mut base, &over, "")?;
    let cfg: FieldConfig = serde_json::from_value(base).map_err(|e| scene_error("overrides", e.to_string()))?;
    for (name, n) in [("near", &cfg.near), ("far", &cfg.far)] {
        if n.width == 0 || n.rays < 16 || n.epochs == 0 || n.batch_rays == 0 || !positive(n.learning_rate) {
            return Err(scene_error(
                format!("overrides.{name}"),
                "width, epochs and batch_rays must be positive, rays ≥ 16, learning_rate > 0",
            ));
        }
    }
    if cfg.samples_per_ray == 0 || cfg.coarse_samples < 2 || cfg.fine_samples < 2 || !positive(cfg.fd_step) {
        return Err(scene_error("overrides", "samples_per_ray ≥ 1, coarse/fine samples ≥ 2 and fd_step > 0 are required"));
    }
    Ok(cfg)
}

/// Trained neural fields for one spacetime.
#[pyclass(name = "NativeFields", module = "gravlensx_neural")]
struct NativeFields {
    inner: Fields,
}

#[pymethods]
impl NativeFields {
    /// The spacetime hash these fields are keyed by (hex SHA-256).
    #[getter]
    fn hash(&self) -> String {
        self.inner.hash.clone()
    }
    /// Config, layout and training record as JSON text.
    fn metadata(&self) -> String {
        self.inner.metadata_json()
    }
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| self.inner.save(&path)).map_err(py_err)
    }
    /// Raise FieldsMismatch unless these fields belong to the scene.
    #[pyo3(signature = (scene_json, base_dir=None))]
    fn check(&self, scene_json: &str, base_dir: Option<String>) -> PyResult<()> {
        let scene = load_scene(scene_json, base_dir)?;
        self.inner.check_scene(&scene).map_err(py_err)
    }
    /// Render with the fields: (passes dict, stats dict) like `_core.render`
    /// (sampling "map" or "full" as there), stats also count flagged rays
    /// and the seconds spent in the network, the march and the fallback.
    #[pyo3(signature = (scene_json, base_dir=None, camera_json=None, passes=None, samples=1, fallback=true, tolerance=None, batch_rays=16384, trust=None, progress=None, sampling="map", map_tolerance=None, disk_tolerance=None, refine=None, antialias=None, segment_samples=None))]
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        scene_json: &str,
        base_dir: Option<String>,
        camera_json: Option<&str>,
        passes: Option<Vec<String>>,
        samples: i64,
        fallback: bool,
        tolerance: Option<f64>,
        batch_rays: i64,
        trust: Option<Bound<'py, PyDict>>,
        progress: Option<Py<PyAny>>,
        sampling: &str,
        map_tolerance: Option<f64>,
        disk_tolerance: Option<f64>,
        refine: Option<i64>,
        antialias: Option<bool>,
        segment_samples: Option<(i64, i64)>,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
        let scene = load_scene(scene_json, base_dir)?;
        self.inner.check_scene(&scene).map_err(py_err)?;
        let range = NeuralOptions::SEGMENT_SAMPLES;
        let segment_samples = match segment_samples {
            None => None,
            Some((c, f)) if [c, f].iter().all(|&n| n >= *range.start() as i64 && n <= *range.end() as i64) => {
                Some((c as usize, f as usize))
            }
            Some((c, f)) => {
                return Err(scene_error(
                    "segment_samples",
                    format!("(coarse, fine) must each be between {} and {}, got ({c}, {f})", range.start(), range.end()),
                ))
            }
        };
        let camera = bridge::scene_camera(&scene, camera_json)?;
        let passes = bridge::parse_passes(passes)?;
        bridge::check_samples(samples)?;
        let sampling = bridge::sampling(sampling, map_tolerance, disk_tolerance, refine, antialias)?;
        if !(1..=1 << 22).contains(&batch_rays) {
            return Err(scene_error("batch_rays", format!("must be between 1 and 4194304, got {batch_rays}")));
        }
        // The fallback integrator, checked as the classical render checks it.
        let classical = bridge::settings("adaptive", tolerance, None, None)?;
        let trust = match trust {
            None => TrustSettings::default(),
            Some(d) => trust_settings(&d)?,
        };
        let opts = NeuralOptions { fallback, trust, classical, batch_rays: batch_rays as usize, segment_samples };
        let render_opts = RenderOptions { passes: bridge::passes_with_stars(&scene, &passes), samples: samples as u32, sampling };
        let shader = NeuralShader::new(&self.inner, &scene, &camera, &render_opts.passes, opts);
        let mut images = Images::new(camera.width, camera.height, &render_opts.passes);
        let prog = Progress::default();
        let out = bridge::run_with_progress(py, progress, camera.height, &prog.rows_done, &prog.cancel, || {
            gravlensx_core::render(&shader, &camera, &render_opts, &prog, &mut |band| images.add(band))
        })?;
        let stats = out.map_err(|_| Cancelled::new_err("render cancelled"))?;
        let (passes, star_images) = py.detach(|| bridge::add_stars(&scene, &camera, images.passes, &passes));
        let (dict, st) = bridge::render_output(py, passes, &stats)?;
        st.set_item("star_images", star_images)?;
        let c = &shader.counts;
        let get = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
        st.set_item("method", "neural")?;
        st.set_item("fallback", fallback)?;
        st.set_item("flagged", get(&c.flagged))?;
        st.set_item("flagged_conservation", get(&c.flagged_conservation))?;
        st.set_item("flagged_speed", get(&c.flagged_speed))?;
        st.set_item("flagged_critical", get(&c.flagged_critical))?;
        st.set_item("flagged_budget", get(&c.flagged_budget))?;
        st.set_item("flagged_flow", get(&c.flagged_flow))?;
        st.set_item("flagged_spot", get(&c.flagged_spot))?;
        st.set_item("spot_checks", get(&c.spot_checks))?;
        st.set_item("classical_direct", get(&c.direct))?;
        st.set_item("segment_samples", shader.segment_samples())?;
        st.set_item("network_samples", get(&c.network_samples))?;
        st.set_item("network_calls", get(&c.network_calls))?;
        st.set_item("network_flop", get(&c.network_flop))?;
        // Summed over threads, so they may exceed the wall-clock time.
        st.set_item("network_seconds", get(&c.network_ns) as f64 * 1e-9)?;
        st.set_item("network_wait_seconds", get(&c.network_wait_ns) as f64 * 1e-9)?;
        st.set_item("march_seconds", get(&c.march_ns) as f64 * 1e-9)?;
        st.set_item("fallback_seconds", get(&c.fallback_ns) as f64 * 1e-9)?;
        st.set_item("spot_seconds", get(&c.spot_ns) as f64 * 1e-9)?;
        Ok((dict, st))
    }
}

/// The settings of a trust mapping: its `preset` (a name of
/// `TrustSettings::PRESETS`, default strict) with the other keys' thresholds
/// replacing the preset's; a value that is not a number (or, for `preset`,
/// not a string) is refused naming `trust.<name>` (range and names are
/// `TrustSettings::with`'s).
fn trust_settings(d: &Bound<'_, PyDict>) -> PyResult<TrustSettings> {
    let mut base = TrustSettings::default();
    let mut overrides = Vec::new();
    for (k, v) in d.iter() {
        let name: String = k.extract().map_err(|_| scene_error("trust", format!("keys must be strings, got {k}")))?;
        if name == "preset" {
            let preset: String = v
                .extract()
                .map_err(|_| scene_error("trust.preset", format!("must be one of {}, got {v}", TrustSettings::PRESETS.join(", "))))?;
            base = TrustSettings::preset(&preset).map_err(input_error)?;
            continue;
        }
        let value = if v.is_instance_of::<PyBool>() { None } else { v.extract::<f64>().ok() };
        let value = value.ok_or_else(|| scene_error(format!("trust.{name}"), format!("must be a number, got {v}")))?;
        overrides.push((name, value));
    }
    base.with(&overrides).map_err(input_error)
}

/// Train fields for a scene. progress(status: dict) is called about ten
/// times a second with phase, fraction, loss, rays_per_second, samples_per_second and
/// eta_seconds; returning False cancels (best weights so far are kept and the
/// result is marked incomplete), as does Ctrl-C (which raises).
#[pyfunction]
#[pyo3(signature = (scene_json, base_dir=None, preset="fast", device="auto", overrides=None, threads=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn train(
    py: Python<'_>,
    scene_json: &str,
    base_dir: Option<String>,
    preset: &str,
    device: &str,
    overrides: Option<&str>,
    threads: Option<i64>,
    progress: Option<Py<PyAny>>,
) -> PyResult<NativeFields> {
    let scene = load_scene(scene_json, base_dir)?;
    let cfg = config(preset, overrides)?;
    let dev = parse_device(device).map_err(py_err)?;
    if let Some(n) = threads {
        if !(1..=1024).contains(&n) {
            return Err(scene_error("threads", format!("must be between 1 and 1024, got {n}")));
        }
        tch::set_num_threads(n as i32);
    }
    let monitor = Monitor::default();
    let fields = bridge::run_polling(
        py,
        progress.as_ref(),
        &monitor.cancel,
        || Fields::train(&scene, cfg, dev, &monitor),
        |py| {
            let s = monitor.snapshot();
            let d = PyDict::new(py);
            d.set_item("phase", &s.phase)?;
            d.set_item("fraction", (s.fraction * 1000.0).round() / 1000.0)?;
            d.set_item("loss", s.loss)?;
            d.set_item("samples_per_second", s.samples_per_second.round())?;
            d.set_item("rays_per_second", s.rays_per_second.round())?;
            d.set_item("eta_seconds", s.eta_seconds.round())?;
            Ok(Some(PyTuple::new(py, [d])?))
        },
    )?;
    Ok(NativeFields { inner: fields.map_err(py_err)? })
}

/// Load fields saved by `NativeFields.save`.
#[pyfunction]
#[pyo3(signature = (path, device="auto"))]
fn load(py: Python<'_>, path: PathBuf, device: &str) -> PyResult<NativeFields> {
    let dev = parse_device(device).map_err(py_err)?;
    let f = py.detach(|| Fields::load(&path, dev)).map_err(py_err)?;
    Ok(NativeFields { inner: f })
}

/// The hash fields for this scene and preset would have (no training).
#[pyfunction]
#[pyo3(signature = (scene_json, base_dir=None, preset="fast", overrides=None))]
fn spacetime_hash(scene_json: &str, base_dir: Option<String>, preset: &str, overrides: Option<&str>) -> PyResult<String> {
    let scene = load_scene(scene_json, base_dir)?;
    hash_of(&scene, &config(preset, overrides)?).map_err(py_err)
}

/// A preset's full configuration as JSON text.
#[pyfunction]
#[pyo3(signature = (preset, overrides=None))]
fn preset_config(preset: &str, overrides: Option<&str>) -> PyResult<String> {
    serde_json::to_string(&config(preset, overrides)?).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

#[pyfunction]
fn cuda_available() -> bool {
    tch::Cuda::is_available()
}

/// The trust checks' thresholds by name, of the default settings or of a preset.
#[pyfunction]
#[pyo3(signature = (preset="strict"))]
fn trust_defaults<'py>(py: Python<'py>, preset: &str) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in TrustSettings::KEYS.iter().zip(TrustSettings::preset(preset).map_err(input_error)?.values()) {
        d.set_item(k, v)?;
    }
    Ok(d)
}

#[pymodule(name = "gravlensx_neural")]
fn neural_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeFields>()?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(spacetime_hash, m)?)?;
    m.add_function(wrap_pyfunction!(preset_config, m)?)?;
    m.add_function(wrap_pyfunction!(cuda_available, m)?)?;
    m.add_function(wrap_pyfunction!(trust_defaults, m)?)?;
    m.add("Cancelled", m.py().get_type::<Cancelled>())?;
    m.add("FieldsFileError", m.py().get_type::<FieldsFileError>())?;
    m.add("FieldsMismatch", m.py().get_type::<FieldsMismatch>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("PRESETS", PyTuple::new(m.py(), Preset::NAMES)?)?;
    m.add("FILE_SUFFIX", FILE_SUFFIX)?;
    m.add("TRUST_KEYS", PyTuple::new(m.py(), TrustSettings::KEYS)?)?;
    m.add("TRUST_PRESETS", PyTuple::new(m.py(), TrustSettings::PRESETS)?)?;
    Ok(())
}
