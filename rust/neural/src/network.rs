//! One region's field: (p, d, τ) ↦ x(τ).
//!
//! Inputs as the paper: Fourier features [x, sin 2^k π x, cos 2^k π x] of the
//! normalised start position and of the direction, and τ. The position is
//! taken relative to the region (the hole for a near field), so a field's
//! inputs are the same wherever the hole sits. τ enters the first layer
//! linearly, so the (p, d) part is computed once per ray and shared by all its
//! samples. Residual MLP with softplus, then the output is a correction to the
//! straight line: x = p + τ d + τ · net, exact at τ = 0 by construction, so
//! the network only learns the bending.

use glam::DVec3;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::config::NetConfig;

pub struct FieldNet {
    pub vs: nn::VarStore,
    first: nn::Linear,
    tau_weight: Tensor,
    blocks: Vec<(nn::Linear, nn::Linear)>,
    out: nn::Linear,
    frequencies: usize,
    dropout: f64,
    center: [f32; 3],
    scale: f32,
    tau_scale: f32,
}

fn xavier(fan_in: usize, fan_out: usize) -> nn::LinearConfig {
    nn::LinearConfig {
        ws_init: nn::Init::Randn { mean: 0.0, stdev: (2.0 / (fan_in + fan_out) as f64).sqrt() },
        bs_init: Some(nn::Init::Const(0.0)),
        bias: true,
    }
}

impl FieldNet {
    /// A freshly initialised network (Xavier-normal) on `device`.
    pub fn new(cfg: &NetConfig, frequencies: usize, dropout: f64, norm: (DVec3, f64, f64), device: Device) -> FieldNet {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let enc = 6 * (2 * frequencies + 1);
        let w = cfg.width;
        let first = nn::linear(&root / "first", enc as i64, w as i64, xavier(enc + 1, w));
        let tau_weight = root.var("tau_weight", &[1, w as i64], nn::Init::Randn { mean: 0.0, stdev: (2.0 / (enc + 1 + w) as f64).sqrt() });
        let blocks = (0..cfg.blocks)
            .map(|i| {
                let b = &root / format!("block{i}");
                (nn::linear(&b / "a", w as i64, w as i64, xavier(w, w)), nn::linear(&b / "b", w as i64, w as i64, xavier(w, w)))
            })
            .collect();
        let out = nn::linear(&root / "out", w as i64, 3, xavier(w, 3));
        let (c, s, ts) = norm;
        FieldNet {
            vs,
            first,
            tau_weight,
            blocks,
            out,
            frequencies,
            dropout,
            center: c.as_vec3().to_array(),
            scale: s as f32,
            tau_scale: ts as f32,
        }
    }

    fn encode(&self, x: &Tensor) -> Vec<Tensor> {
        let mut parts = vec![x.shallow_clone()];
        for k in 0..self.frequencies {
            let arg = x * (std::f64::consts::PI * (1u64 << k) as f64);
            parts.push(arg.sin());
            parts.push(arg.cos());
        }
        parts
    }

    /// Positions for rays with starts p, d (R, 3) at path lengths taus (R, K): (R, K, 3).
    pub fn forward(&self, p: &Tensor, d: &Tensor, taus: &Tensor, train: bool) -> Tensor {
        let dev = p.device();
        let center = Tensor::from_slice(&self.center).to_device(dev).view([1, 3]);
        let pn = (p - &center) / self.scale as f64;
        let mut feats = self.encode(&pn);
        feats.extend(self.encode(d));
        let h_ray = self.first.forward(&Tensor::cat(&feats, 1)); // (R, W)
        let t = taus / self.tau_scale as f64; // (R, K)
        let (r, k) = (taus.size()[0], taus.size()[1]);
        let w = h_ray.size()[1];
        let mut h = (h_ray.unsqueeze(1) + t.unsqueeze(2) * self.tau_weight.view([1, 1, w])).view([r * k, w]);
        for (a, b) in &self.blocks {
            let y = b.forward(&a.forward(&h).softplus());
            let y = if self.dropout > 0.0 { y.dropout(self.dropout, train) } else { y };
            h = h + y;
        }
        let bend = self.out.forward(&h.softplus()).view([r, k, 3]);
        p.unsqueeze(1) + (d.unsqueeze(1) + bend) * taus.unsqueeze(2)
    }

    /// Inference on host data: rays (p, d) and their τs (K per ray), in f32.
    pub fn positions(&self, starts: &[[f32; 6]], taus: &[f32], k: usize) -> Vec<f32> {
        if starts.is_empty() {
            return Vec::new();
        }
        let dev = self.vs.device();
        let flat: Vec<f32> = starts.iter().flatten().copied().collect();
        let s = Tensor::from_slice(&flat).view([starts.len() as i64, 6]).to_device(dev);
        let t = Tensor::from_slice(taus).view([starts.len() as i64, k as i64]).to_device(dev);
        let x = tch::no_grad(|| self.forward(&s.narrow(1, 0, 3), &s.narrow(1, 3, 3), &t, false));
        Vec::<f32>::try_from(x.to_device(Device::Cpu).to_kind(Kind::Float).view([-1])).unwrap_or_default()
    }

    /// Multiply–adds per sample of one forward pass (the per-ray first layer
    /// amortised away), for the training-compute report.
    pub fn macs_per_sample(&self) -> f64 {
        let w = self.tau_weight.size()[1] as f64;
        (2 * self.blocks.len()) as f64 * w * w + 3.0 * w + w
    }
}
