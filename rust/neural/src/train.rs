//! Training one region's network: Adam, one-cycle learning rate, loss
//! MSE(x) + w·MSE(v) with v the finite-difference chord, validation after
//! every epoch, and the best validated weights kept (also when cancelled).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::nn::OptimizerConfig;
use tch::{nn, Device, Kind, Tensor};

use crate::config::{FieldConfig, NetConfig};
use crate::data::RegionData;
use crate::network::{FieldNet, Placement};

/// Live state of a training run, read by the caller's progress reporter.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Status {
    pub phase: String,
    /// Overall fraction done, 0…1.
    pub fraction: f64,
    pub loss: f64,
    pub samples_per_second: f64,
    /// Training rays (each with all its samples) through the optimiser per second.
    pub rays_per_second: f64,
    pub eta_seconds: f64,
}

#[derive(Default)]
pub struct Monitor {
    pub cancel: AtomicBool,
    pub status: Mutex<Status>,
}

impl Monitor {
    pub fn set(&self, f: impl FnOnce(&mut Status)) {
        if let Ok(mut s) = self.status.lock() {
            f(&mut s);
        }
    }
    pub fn snapshot(&self) -> Status {
        self.status.lock().map(|s| s.clone()).unwrap_or_default()
    }
    pub fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// torch's random generator is one per process, and initialisation, the
/// shuffles and dropout all draw from it: whoever seeds it holds this lock
/// until done drawing, so a network's draws depend on its seed alone, also
/// where several train at once (the tests do; each training uses every core
/// anyway, so they then run one at a time).
pub fn torch_rng() -> MutexGuard<'static, ()> {
    static RNG: Mutex<()> = Mutex::new(());
    RNG.lock().unwrap_or_else(PoisonError::into_inner)
}

/// What training one region produced.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RegionReport {
    pub region: String,
    pub rays: usize,
    pub validation_rays: usize,
    /// (epoch, mean training loss, validation loss).
    pub curve: Vec<(usize, f64, f64)>,
    /// RMS position error on the validation rays (M), at the best epoch.
    pub position_rms: f64,
    /// RMS error of the finite-difference velocity (unit speed) there.
    pub velocity_rms: f64,
    pub data_seconds: f64,
    pub train_seconds: f64,
    /// Samples seen by the optimiser (each with its τ + ε partner).
    pub samples_seen: f64,
    /// Floating-point operations spent in training (forward + backward ≈ 3 × forward).
    pub train_flops: f64,
    pub completed: bool,
    /// Times a diverging epoch was undone (best weights back, learning rate halved).
    #[serde(default)]
    pub rollbacks: usize,
    /// The region whose network this one shares (`FieldConfig::share_near`;
    /// trained there, on both regions' rays): its report holds the training,
    /// this one the data and the validation on this region's own rays.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shared_with: Option<String>,
}

/// One region's rays for a network, and the placement its inputs are
/// measured from; a shared network trains on several.
pub struct TrainingSet<'a> {
    pub train: &'a RegionData,
    pub val: &'a RegionData,
    pub place: Placement,
}

/// A region's data as device tensors.
pub struct DeviceData {
    starts: Tensor,
    taus: Tensor,
    positions: Tensor,
    velocities: Tensor,
    rays: i64,
    place: Placement,
}

impl DeviceData {
    /// The data on `device`, seen from `place`, with `net`'s weak-field prior
    /// (if any) taken off the targets, so training steps evaluate only the
    /// learned part.
    pub fn new(d: &RegionData, place: Placement, net: &FieldNet, fd: f64, device: Device) -> DeviceData {
        let (r, s) = (d.rays as i64, d.samples as i64);
        let data = DeviceData {
            starts: Tensor::from_slice(&d.starts).view([r, 6]).to_device(device),
            taus: Tensor::from_slice(&d.taus).view([r, s]).to_device(device),
            positions: Tensor::from_slice(&d.positions).view([r, s, 3]).to_device(device),
            velocities: Tensor::from_slice(&d.velocities).view([r, s, 3]).to_device(device),
            rays: r,
            place,
        };
        tch::no_grad(|| {
            let chunk = 4096i64;
            let mut i = 0;
            while i < r {
                let n = chunk.min(r - i);
                let st = data.starts.narrow(0, i, n);
                let taus = data.taus.narrow(0, i, n);
                let both = Tensor::cat(&[&taus, &(&taus + fd)], 1);
                if let Some(w) = net.prior_offset(&st.narrow(1, 0, 3), &st.narrow(1, 3, 3), &both) {
                    let w0 = w.narrow(1, 0, s);
                    let dw = (w.narrow(1, s, s) - &w0) / fd;
                    let (mut x, mut v) = (data.positions.narrow(0, i, n), data.velocities.narrow(0, i, n));
                    let _ = x.g_sub_(&w0);
                    let _ = v.g_sub_(&dw);
                }
                i += n;
            }
        });
        data
    }
}

/// Loss terms (position MSE, velocity MSE) of `net` on rays `idx` of `data`
/// (whose targets have the prior taken off: see `DeviceData::new`).
fn losses(net: &FieldNet, data: &DeviceData, idx: &Tensor, fd: f64, train: bool) -> (Tensor, Tensor) {
    let st = data.starts.index_select(0, idx);
    let taus = data.taus.index_select(0, idx);
    let s = taus.size()[1];
    let both = Tensor::cat(&[&taus, &(&taus + fd)], 1);
    let x = net.forward_learned_at(&data.place, &st.narrow(1, 0, 3), &st.narrow(1, 3, 3), &both, train);
    let x0 = x.narrow(1, 0, s);
    let v = (x.narrow(1, s, s) - &x0) / fd;
    let ex = (x0 - data.positions.index_select(0, idx)).square().mean(Kind::Float);
    let ev = (v - data.velocities.index_select(0, idx)).square().mean(Kind::Float);
    (ex, ev)
}

/// Validation (position MSE, velocity MSE) in chunks, without gradients.
fn validate(net: &FieldNet, data: &DeviceData, fd: f64) -> (f64, f64) {
    if data.rays == 0 {
        return (f64::NAN, f64::NAN);
    }
    tch::no_grad(|| {
        let (mut sx, mut sv) = (0.0, 0.0);
        let chunk = 2048i64;
        let mut i = 0;
        while i < data.rays {
            let n = chunk.min(data.rays - i);
            let idx = Tensor::arange_start(i, i + n, (Kind::Int64, data.starts.device()));
            let (ex, ev) = losses(net, data, &idx, fd, false);
            sx += ex.double_value(&[]) * n as f64;
            sv += ev.double_value(&[]) * n as f64;
            i += n;
        }
        (sx / data.rays as f64, sv / data.rays as f64)
    })
}

/// One-cycle schedule: linear warm-up from lr/25 over the first 30 % of
/// steps, cosine annealing to lr/10⁴ after.
pub fn one_cycle(step: usize, total: usize, lr: f64) -> f64 {
    let f = step as f64 / total.max(1) as f64;
    if f < 0.3 {
        lr / 25.0 + (lr - lr / 25.0) * f / 0.3
    } else {
        let c = (f - 0.3) / 0.7;
        lr / 1e4 + (lr - lr / 1e4) * 0.5 * (1.0 + (std::f64::consts::PI * c).cos())
    }
}

/// An epoch whose validation loss exceeds the best by this factor is undone.
const DIVERGED: f64 = 1.25;

fn restore(net: &FieldNet, snap: &[(String, Tensor)]) {
    let vars = net.vs.variables();
    tch::no_grad(|| {
        for (k, t) in snap {
            if let Some(v) = vars.get(k) {
                let mut v = v.shallow_clone();
                v.copy_(t);
            }
        }
    });
}

/// Validation over several sets: the ray-weighted mean of their losses,
/// and each set's own.
fn validate_all(net: &FieldNet, sets: &[DeviceData], fd: f64) -> ((f64, f64), Vec<(f64, f64)>) {
    let each: Vec<(f64, f64)> = sets.iter().map(|d| validate(net, d, fd)).collect();
    let rays: i64 = sets.iter().map(|d| d.rays).sum();
    let (mut sx, mut sv) = (0.0, 0.0);
    for (d, (x, v)) in sets.iter().zip(&each).filter(|(d, _)| d.rays > 0) {
        sx += x * d.rays as f64;
        sv += v * d.rays as f64;
    }
    ((sx / rays as f64, sv / rays as f64), each)
}

/// Train `net` in place on `sets` (one per region it serves). Each step
/// takes its batch from one set, the sets' batches shuffled together.
/// `progress_span` is the (start, length) of this network in the overall
/// fraction reported to the monitor. Returns each set's validation (position
/// MSE, velocity MSE) with the kept weights.
#[allow(clippy::too_many_arguments)]
pub fn train_region(
    net: &mut FieldNet,
    sets: &[TrainingSet],
    ncfg: &NetConfig,
    cfg: &FieldConfig,
    monitor: &Monitor,
    progress_span: (f64, f64),
    report: &mut RegionReport,
) -> Result<Vec<(f64, f64)>, tch::TchError> {
    let device = net.vs.device();
    let data: Vec<DeviceData> = sets.iter().map(|s| DeviceData::new(s.train, s.place.clone(), net, cfg.fd_step, device)).collect();
    let vdata: Vec<DeviceData> = sets.iter().map(|s| DeviceData::new(s.val, s.place.clone(), net, cfg.fd_step, device)).collect();
    let mut opt = nn::Adam::default().build(&net.vs, ncfg.learning_rate)?;
    // Halved at every rollback.
    let mut lr_scale = 1.0;
    let batch = ncfg.batch_rays.max(1) as i64;
    // (set, first ray) of every batch of an epoch.
    let batches: Vec<(usize, i64)> =
        data.iter().enumerate().flat_map(|(i, d)| (0..(d.rays + batch - 1) / batch).map(move |b| (i, b * batch))).collect();
    let steps_per_epoch = batches.len().max(1);
    let total = steps_per_epoch * ncfg.epochs;
    let t0 = Instant::now();
    let mut best: Option<(f64, Vec<(String, Tensor)>)> = None;
    // Each set's validation at the best epoch.
    let mut best_each: Option<Vec<(f64, f64)>> = None;
    let mut step = 0usize;
    let samples = sets.first().map_or(0, |s| s.train.samples);
    let samples_per_step = (batch * 2 * samples as i64) as f64;
    let macs = net.macs_per_sample();
    report.rays = sets.iter().map(|s| s.train.rays).sum();
    report.validation_rays = sets.iter().map(|s| s.val.rays).sum();
    report.completed = false;
    'epochs: for epoch in 0..ncfg.epochs {
        let perms: Vec<Tensor> = data.iter().map(|d| Tensor::randperm(d.rays, (Kind::Int64, device))).collect();
        // One set keeps its batches in order (its permutation already mixes the rays).
        let order: Vec<usize> = if data.len() > 1 {
            Vec::<i64>::try_from(Tensor::randperm(batches.len() as i64, (Kind::Int64, Device::Cpu)))
                .unwrap_or_default()
                .into_iter()
                .map(|i| i as usize)
                .collect()
        } else {
            (0..batches.len()).collect()
        };
        let mut sum = 0.0;
        let mut count = 0usize;
        for &o in &order {
            if monitor.cancelled() {
                break 'epochs;
            }
            let (set, first) = batches[o];
            let n = batch.min(data[set].rays - first);
            if n <= 0 {
                continue;
            }
            let idx = perms[set].narrow(0, first, n);
            let (ex, ev) = losses(net, &data[set], &idx, cfg.fd_step, true);
            let loss = ex + ev * cfg.velocity_weight;
            opt.set_lr(one_cycle(step, total, ncfg.learning_rate) * lr_scale);
            opt.zero_grad();
            loss.backward();
            opt.clip_grad_norm(10.0);
            opt.step();
            let l = loss.double_value(&[]);
            sum += l;
            count += 1;
            step += 1;
            report.samples_seen += samples_per_step;
            if step.is_multiple_of(20) || step == total {
                let el = t0.elapsed().as_secs_f64();
                let f = step as f64 / total as f64;
                monitor.set(|s| {
                    s.fraction = progress_span.0 + progress_span.1 * f;
                    s.loss = l;
                    s.samples_per_second = report.samples_seen / el.max(1e-9);
                    s.rays_per_second = s.samples_per_second / (2 * samples).max(1) as f64;
                    s.eta_seconds = el / f.max(1e-9) * (1.0 - f);
                });
            }
        }
        let ((vx, vv), each) = validate_all(net, &vdata, cfg.fd_step);
        let vloss = vx + cfg.velocity_weight * vv;
        report.curve.push((epoch, sum / count.max(1) as f64, vloss));
        if best.as_ref().is_none_or(|(b, _)| vloss < *b || b.is_nan()) {
            let snap = net.vs.variables().into_iter().map(|(k, t)| (k, t.detach().copy())).collect();
            best = Some((vloss, snap));
            best_each = Some(each);
            report.position_rms = vx.sqrt();
            report.velocity_rms = vv.sqrt();
        } else if let Some((b, snap)) = &best {
            // A step near the peak learning rate can throw the network into
            // a state it never leaves (the loss stalls well above its best,
            // and dead softplus units fill the CPU with denormals): undo the
            // epoch, with a fresh optimiser at half the rate.
            // Not below the threshold, NaN included.
            if vloss.partial_cmp(&(DIVERGED * b)) != Some(std::cmp::Ordering::Less) {
                restore(net, snap);
                lr_scale *= 0.5;
                opt = nn::Adam::default().build(&net.vs, ncfg.learning_rate * lr_scale)?;
                report.rollbacks += 1;
            }
        }
    }
    if let Some((_, snap)) = &best {
        restore(net, snap);
    }
    report.train_seconds += t0.elapsed().as_secs_f64();
    report.train_flops += report.samples_seen * macs * 2.0 * 3.0;
    report.completed = !monitor.cancelled();
    // Cancelled before an epoch ended: the weights as they are.
    Ok(best_each.unwrap_or_else(|| vdata.iter().map(|d| validate(net, d, cfg.fd_step)).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prior::{PointMass, Prior, PriorKind};
    use glam::DVec3;

    /// Taking the prior off the targets once gives the losses of evaluating
    /// it in every forward pass against the raw targets.
    #[test]
    fn prior_off_the_targets_gives_the_same_losses() {
        let cfg = NetConfig { width: 16, blocks: 1, rays: 0, epochs: 0, batch_rays: 0, learning_rate: 0.0 };
        let prior = [PointMass::new([5.0, 0.0, 0.0], 1.0, 4.0), PointMass::new([-7.0, 2.0, 0.0], 0.5, 4.0)];
        let rng = torch_rng();
        tch::manual_seed(3);
        let net =
            FieldNet::new(&cfg, 2, 0.0, (DVec3::ZERO, 50.0, 100.0), Prior::new(PriorKind::Integrated, &prior), None, Device::Cpu, true);
        drop(rng);
        let (rays, samples, fd) = (5usize, 4usize, 0.06);
        let wave = |i: usize, f: f32| ((i as f32) * f).sin();
        let data = RegionData {
            rays,
            samples,
            starts: (0..rays * 6).map(|i| if i % 6 < 3 { 30.0 * wave(i, 1.3) } else { wave(i, 0.7) + 0.1 }).collect(),
            taus: (0..rays * samples).map(|i| 1.0 + 20.0 * wave(i, 0.9).abs()).collect(),
            positions: (0..rays * samples * 3).map(|i| 25.0 * wave(i, 0.31)).collect(),
            velocities: (0..rays * samples * 3).map(|i| wave(i, 0.53)).collect(),
        };
        let idx = Tensor::arange(rays as i64, (Kind::Int64, Device::Cpu));
        let (ex, ev) = losses(&net, &DeviceData::new(&data, net.placement(), &net, fd, Device::Cpu), &idx, fd, false);
        // Directly: the full forward (with the prior) against the raw targets.
        let (r, s) = (rays as i64, samples as i64);
        let st = Tensor::from_slice(&data.starts).view([r, 6]);
        let taus = Tensor::from_slice(&data.taus).view([r, s]);
        let x = net.forward(&st.narrow(1, 0, 3), &st.narrow(1, 3, 3), &Tensor::cat(&[&taus, &(&taus + fd)], 1), false);
        let x0 = x.narrow(1, 0, s);
        let v = (x.narrow(1, s, s) - &x0) / fd;
        let ex2 = (x0 - Tensor::from_slice(&data.positions).view([r, s, 3])).square().mean(Kind::Float);
        let ev2 = (v - Tensor::from_slice(&data.velocities).view([r, s, 3])).square().mean(Kind::Float);
        let (a, b, c, d) = (ex.double_value(&[]), ex2.double_value(&[]), ev.double_value(&[]), ev2.double_value(&[]));
        assert!(net.prior_offset(&st.narrow(1, 0, 3), &st.narrow(1, 3, 3), &taus).is_some());
        assert!((a - b).abs() < 1e-5 * b && (c - d).abs() < 1e-4 * d, "position {a} vs {b}, velocity {c} vs {d}");
    }
}
