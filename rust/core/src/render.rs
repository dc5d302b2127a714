//! The renderer: camera → sampler → shader → film. A camera gives each
//! sample its direction, a sampler (full or the lensing map) decides which
//! rays the shader traces, and the film averages samples into the requested
//! passes, band by band. Every pixel is independent of thread count and
//! scheduling, so images are bit-identical across runs.

use rayon::prelude::*;

use crate::camera::Camera;
use crate::film::{Band, Film, BAND_PIXELS};
use crate::sampler::{full_rows, MapBand, MapSettings, SampleGrid, Sampling};
use crate::scene::Scene;
use crate::shader::LensShader;
use crate::trace::TraceSettings;

pub use crate::film::{Cancelled, Image, Pass, Progress, RenderStats};
pub use crate::shader::{ClassicalShader, RayShader};
pub use crate::shading::{RaySample, Shading};

#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub trace: TraceSettings,
    pub passes: Vec<Pass>,
    /// Samples per pixel along each axis (n² rays per pixel on a regular grid).
    pub samples: u32,
    pub sampling: Sampling,
}

impl RenderOptions {
    /// Every sample traced (the reference, and what shaders without a
    /// lensing map use).
    pub fn full(trace: TraceSettings, passes: Vec<Pass>, samples: u32) -> Self {
        RenderOptions { trace, passes, samples, sampling: Sampling::Full }
    }
}

/// Render band by band with the classical tracer, handing each finished band
/// to `sink` (row offset, band) in order from the top, so a caller can stream
/// huge images.
pub fn render_bands(
    scene: &Scene,
    camera: &Camera,
    opts: &RenderOptions,
    progress: &Progress,
    sink: &mut dyn FnMut(usize, &Band),
) -> Result<RenderStats, Cancelled> {
    let shader = ClassicalShader::new(scene, camera, &opts.passes, opts.trace);
    match opts.sampling {
        Sampling::Full => render_bands_with(&shader, camera, &opts.passes, opts.samples, progress, sink),
        Sampling::Map(map) => render_map_bands(&shader, camera, &opts.passes, opts.samples, map, progress, sink),
    }
}

/// Full sampling with any shader: `samples`² rays per pixel, shaded in
/// groups of rows sized to the shader's preferred batch.
pub fn render_bands_with(
    shader: &dyn RayShader,
    camera: &Camera,
    passes: &[Pass],
    samples: u32,
    progress: &Progress,
    sink: &mut dyn FnMut(usize, &Band),
) -> Result<RenderStats, Cancelled> {
    let (w, h) = (camera.width, camera.height);
    let film = Film::new(w, passes, samples);
    let grid = SampleGrid { camera, n: film.samples };
    let nn = film.samples * film.samples;
    // Bands of about 256k pixels bound the memory held for samples; inside a
    // band, rows are grouped to the shader's preferred batch.
    let band_rows = (BAND_PIXELS / w).clamp(1, h);
    let group_rows = shader.preferred_batch().div_ceil(w * nn).clamp(1, band_rows);
    let bands: Vec<Vec<Rows>> = (0..h)
        .step_by(band_rows)
        .map(|b| (b..(b + band_rows).min(h)).step_by(group_rows).map(|r| r..(r + group_rows).min(b + band_rows).min(h)).collect())
        .collect();
    stream(
        &film,
        &bands,
        progress,
        sink,
        |_| Some(()),
        |rows, _| {
            let len = rows.len();
            let out = full_rows(shader, &grid, rows, &film);
            progress.rows_done.fetch_add(len, std::sync::atomic::Ordering::Relaxed);
            Some(out)
        },
    )
}

/// Lensing-map sampling with a shader that serves it: bands one coarse cell
/// high, traced in parallel, developed and handed to `sink` in order.
pub fn render_map_bands(
    shader: &dyn LensShader,
    camera: &Camera,
    passes: &[Pass],
    samples: u32,
    map: MapSettings,
    progress: &Progress,
    sink: &mut dyn FnMut(usize, &Band),
) -> Result<RenderStats, Cancelled> {
    let (w, h) = (camera.width, camera.height);
    let film = Film::new(w, passes, samples);
    let grid = SampleGrid { camera, n: film.samples };
    let cell = map.cell.max(2);
    let map_band = MapBand { shader, grid: &grid, settings: map, film: &film };
    // Enough cell bands at once to keep every thread busy, few enough to bound memory.
    let per_group = (BAND_PIXELS / (w * cell)).max(4 * rayon::current_num_threads()).max(1);
    let cells: Vec<Rows> = (0..h).step_by(cell).map(|r| r..(r + cell).min(h)).collect();
    let groups: Vec<Vec<Rows>> = cells.chunks(per_group).map(|g| g.to_vec()).collect();
    stream(&film, &groups, progress, sink, |bands| map_band.trace_edges(bands, progress), |rows, edges| map_band.run(rows, edges, progress))
}

type Rows = std::ops::Range<usize>;

/// Shade each group's row ranges in parallel (`prepare` runs first, once
/// per group, for what its ranges share; `work` gives a range's samples in
/// pixel order; either gives None when cancelled), then develop the group
/// as one band and hand it to `sink`, groups in order from the top.
fn stream<S: Sync>(
    film: &Film,
    groups: &[Vec<Rows>],
    progress: &Progress,
    sink: &mut dyn FnMut(usize, &Band),
    prepare: impl Fn(&[Rows]) -> Option<S>,
    work: impl Fn(Rows, &S) -> Option<Vec<RaySample>> + Sync,
) -> Result<RenderStats, Cancelled> {
    let t0 = std::time::Instant::now();
    for group in groups {
        let shared = prepare(group).ok_or(Cancelled)?;
        let done: Vec<Option<Vec<RaySample>>> =
            group.par_iter().map(|rows| if progress.cancelled() { None } else { work(rows.clone(), &shared) }).collect();
        if progress.cancelled() || done.iter().any(|r| r.is_none()) {
            return Err(Cancelled);
        }
        let row0 = group[0].start;
        let samples: Vec<RaySample> = done.into_iter().flatten().flatten().collect();
        sink(row0, &film.develop(row0, &samples));
    }
    Ok(film.finish(t0.elapsed().as_secs_f64()))
}

/// Render into full images, one per requested pass, with the classical tracer.
pub fn render(
    scene: &Scene,
    camera: &Camera,
    opts: &RenderOptions,
    progress: &Progress,
) -> Result<(Vec<(Pass, Image)>, RenderStats), Cancelled> {
    collect_bands(camera, &opts.passes, |sink| render_bands(scene, camera, opts, progress, sink))
}

/// Render into full images with any shader, sampling every ray.
pub fn render_with(
    shader: &dyn RayShader,
    camera: &Camera,
    passes: &[Pass],
    samples: u32,
    progress: &Progress,
) -> Result<(Vec<(Pass, Image)>, RenderStats), Cancelled> {
    collect_bands(camera, passes, |sink| render_bands_with(shader, camera, passes, samples, progress, sink))
}

/// Render into full images with a shader that serves the lensing map.
pub fn render_map_with(
    shader: &dyn LensShader,
    camera: &Camera,
    passes: &[Pass],
    samples: u32,
    map: MapSettings,
    progress: &Progress,
) -> Result<(Vec<(Pass, Image)>, RenderStats), Cancelled> {
    collect_bands(camera, passes, |sink| render_map_bands(shader, camera, passes, samples, map, progress, sink))
}

/// Run a banded render and stitch its bands into whole images.
fn collect_bands(
    camera: &Camera,
    passes: &[Pass],
    run: impl FnOnce(&mut dyn FnMut(usize, &Band)) -> Result<RenderStats, Cancelled>,
) -> Result<(Vec<(Pass, Image)>, RenderStats), Cancelled> {
    let (w, h) = (camera.width, camera.height);
    let mut images: Vec<(Pass, Image)> = passes
        .iter()
        .map(|&p| (p, Image { width: w, height: h, channels: p.channels(), data: Vec::with_capacity(w * h * p.channels()) }))
        .collect();
    let stats = run(&mut |_, band| {
        for (img, (_, part)) in images.iter_mut().zip(&band.passes) {
            img.1.data.extend_from_slice(&part.data);
        }
    })?;
    Ok((images, stats))
}
