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
//!
//! Beyond the paper, a near field may work in its hole's frame: e1 the
//! radial unit vector of the start, e2 the direction's part perpendicular to
//! it, e3 = e1 × e2. Its inputs are then the radius, the direction's angle to
//! the radial (cos, sin), and the hole's spin and the other holes' pull in
//! that frame; it predicts the bending in that frame. For a lone
//! non-spinning hole the bending depends on radius, angle and τ alone and
//! stays in the (e1, e2) plane, so the network no longer has to learn the
//! rotation symmetry from data.
//!
//! Beyond the paper, a field may add a prior w(p, d, τ) (see `prior`): the
//! holes' bending of the ray outside their cores, x = p + τ d + w + τ · net,
//! so the network learns only the remainder.

use glam::DVec3;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::config::NetConfig;
use crate::infer::{Dense, HostNet};
use crate::kernels::Kernels;
use crate::prior::Prior;

pub struct FieldNet {
    pub vs: nn::VarStore,
    first: nn::Linear,
    tau_weight: Tensor,
    blocks: Vec<(nn::Linear, nn::Linear)>,
    out: nn::Linear,
    frequencies: usize,
    dropout: f64,
    place: Placement,
    scale: f32,
    tau_scale: f32,
    prior: Option<Prior>,
    /// What `frame` was made from, for `host`.
    frame_axes: Option<([f64; 3], [f64; 3])>,
}

/// Where a field measures its inputs from: the region's centre and, for a
/// near field in its hole frame, that frame. Holes sharing one network
/// (`FieldConfig::share_near`) each train it through their own placement.
pub struct Placement {
    center: [f32; 3],
    frame: Option<HoleFrame>,
}

impl Clone for Placement {
    fn clone(&self) -> Placement {
        let frame = self.frame.as_ref().map(|f| HoleFrame { spin: f.spin.shallow_clone(), pull: f.pull.shallow_clone() });
        Placement { center: self.center, frame }
    }
}

/// A near field's hole frame: the hole's spin over its mass and the unit
/// pull of the other holes, both in world axes (turned into the ray's frame
/// per ray).
struct HoleFrame {
    spin: Tensor,
    pull: Tensor,
}

fn dot(a: &Tensor, b: &Tensor) -> Tensor {
    (a * b).sum_dim_intlist(-1, true, Kind::Float)
}

impl HoleFrame {
    fn new(spin: [f64; 3], pull: [f64; 3], device: Device) -> HoleFrame {
        let t = |v: [f64; 3]| Tensor::from_slice(&v.map(|x| x as f32)).view([1, 3]).to_device(device);
        HoleFrame { spin: t(spin), pull: t(pull) }
    }

    /// For starts `rel` (relative to the hole, normalised) and directions d,
    /// both (R, 3): the frame-invariant inputs (R, 9) and the frame's axes as
    /// rows (R, 3, 3).
    fn inputs(&self, rel: &Tensor, d: &Tensor) -> (Tensor, Tensor) {
        let dev = rel.device();
        let r = dot(rel, rel).sqrt().clamp_min(1e-9);
        let e1 = rel / &r;
        let along = dot(d, &e1);
        // A ray (almost) along the radial has no plane of its own: it takes
        // a fixed perpendicular instead, so the frame stays defined.
        let x_axis = Tensor::from_slice(&[1f32, 0.0, 0.0]).view([1, 3]).to_device(dev);
        let y_axis = Tensor::from_slice(&[0f32, 1.0, 0.0]).view([1, 3]).to_device(dev);
        let helper = x_axis.expand_as(&e1).where_self(&e1.narrow(1, 0, 1).abs().lt(0.9), &y_axis.expand_as(&e1));
        let fixed = &helper - dot(&helper, &e1) * &e1;
        let perp = d - &along * &e1;
        let perp = perp.where_self(&dot(&perp, &perp).gt(1e-6), &fixed);
        let e2 = &perp / dot(&perp, &perp).sqrt();
        let e3 = e1.linalg_cross(&e2, 1);
        let (spin, pull) = (self.spin.to_device(dev), self.pull.to_device(dev));
        let local = |v: &Tensor| Tensor::cat(&[dot(v, &e1), dot(v, &e2), dot(v, &e3)], 1);
        let inputs = Tensor::cat(&[r, along, dot(d, &e2), local(&spin), local(&pull)], 1);
        (inputs, Tensor::stack(&[e1, e2, e3], 1))
    }
}

/// A tensor's values on the host as f32, flattened (empty if they cannot be read).
fn host_floats(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view([-1])).unwrap_or_default()
}

/// Xavier-normal weights for a layer of `fan_in` → `fan_out`, or zeros
/// where `random` is false (weights about to be loaded: no draws).
fn xavier(fan_in: usize, fan_out: usize, random: bool) -> nn::LinearConfig {
    nn::LinearConfig { ws_init: xavier_init(fan_in + fan_out, random), bs_init: Some(nn::Init::Const(0.0)), bias: true }
}

fn xavier_init(fans: usize, random: bool) -> nn::Init {
    if random {
        nn::Init::Randn { mean: 0.0, stdev: (2.0 / fans as f64).sqrt() }
    } else {
        nn::Init::Const(0.0)
    }
}

impl FieldNet {
    /// A freshly initialised network (Xavier-normal) on `device`; `prior`
    /// the field's weak-field prior (None: none);
    /// `frame` the (spin, pull) of a near field's hole frame (None: world axes).
    /// The weights are drawn from torch's generator: hold `train::torch_rng`
    /// while seeding it and calling this, so no training beside it draws
    /// in between. With `random` false every weight is zero and nothing is
    /// drawn: for weights about to be loaded (no lock, no wait for a training).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &NetConfig,
        frequencies: usize,
        dropout: f64,
        norm: (DVec3, f64, f64),
        prior: Option<Prior>,
        frame: Option<([f64; 3], [f64; 3])>,
        device: Device,
        random: bool,
    ) -> FieldNet {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let scalars = if frame.is_some() { 9 } else { 6 };
        let enc = scalars * (2 * frequencies + 1);
        let w = cfg.width;
        let first = nn::linear(&root / "first", enc as i64, w as i64, xavier(enc + 1, w, random));
        let tau_weight = root.var("tau_weight", &[1, w as i64], xavier_init(enc + 1 + w, random));
        let blocks = (0..cfg.blocks)
            .map(|i| {
                let b = &root / format!("block{i}");
                (
                    nn::linear(&b / "a", w as i64, w as i64, xavier(w, w, random)),
                    nn::linear(&b / "b", w as i64, w as i64, xavier(w, w, random)),
                )
            })
            .collect();
        let out = nn::linear(&root / "out", w as i64, 3, xavier(w, 3, random));
        let (c, s, ts) = norm;
        FieldNet {
            vs,
            first,
            tau_weight,
            blocks,
            out,
            frequencies,
            dropout,
            place: Placement { center: c.as_vec3().to_array(), frame: frame.map(|(s, p)| HoleFrame::new(s, p, device)) },
            scale: s as f32,
            tau_scale: ts as f32,
            prior,
            frame_axes: frame,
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
        let x = self.forward_learned(p, d, taus, train);
        match self.prior_offset(p, d, taus) {
            Some(w) => x + w,
            None => x,
        }
    }

    /// The weak-field prior's share of `forward` (None without a prior).
    /// Training subtracts it from the targets once instead of in every step.
    /// Computed on the host (`Prior::offsets`, the same numbers as `HostNet`).
    pub fn prior_offset(&self, p: &Tensor, d: &Tensor, taus: &Tensor) -> Option<Tensor> {
        let prior = self.prior.as_ref()?;
        let (r, k) = (taus.size()[0], taus.size()[1]);
        let (starts, taus_host) = (host_floats(&Tensor::cat(&[p, d], 1)), host_floats(taus));
        if starts.len() != 6 * r as usize || taus_host.len() != (r * k) as usize {
            return None;
        }
        let starts: Vec<[f32; 6]> = starts.chunks_exact(6).map(|c| std::array::from_fn(|i| c[i])).collect();
        let w = prior.offsets(&starts, &taus_host, k as usize);
        Some(Tensor::from_slice(&w).view([r, k, 3]).to_device(p.device()))
    }

    /// This network's own placement (for training it on another hole's rays
    /// through `forward_learned_at`).
    pub fn placement(&self) -> Placement {
        self.place.clone()
    }

    /// `forward` without the prior: the straight line plus the learned bending.
    pub fn forward_learned(&self, p: &Tensor, d: &Tensor, taus: &Tensor, train: bool) -> Tensor {
        self.forward_learned_at(&self.place, p, d, taus, train)
    }

    /// `forward_learned` with the inputs measured from `place`.
    pub fn forward_learned_at(&self, place: &Placement, p: &Tensor, d: &Tensor, taus: &Tensor, train: bool) -> Tensor {
        let dev = p.device();
        let center = Tensor::from_slice(&place.center).to_device(dev).view([1, 3]);
        let pn = (p - &center) / self.scale as f64;
        let (feats, axes) = match &place.frame {
            Some(f) => {
                let (inputs, axes) = f.inputs(&pn, d);
                (self.encode(&inputs), Some(axes))
            }
            None => {
                let mut feats = self.encode(&pn);
                feats.extend(self.encode(d));
                (feats, None)
            }
        };
        let h_ray = self.first.forward(&Tensor::cat(&feats, 1)); // (R, W)
        let t = taus / self.tau_scale as f64; // (R, K)
        let (r, k) = (taus.size()[0], taus.size()[1]);
        let w = h_ray.size()[1];
        let mut h = (h_ray.unsqueeze(1) + t.unsqueeze(2) * self.tau_weight.view([1, 1, w])).view([r * k, w]);
        for (a, b) in &self.blocks {
            let y = b.forward(&a.forward(&h).softplus());
            let y = if self.dropout > 0.0 { y.dropout(self.dropout, train) } else { y };
            // Not `h += y`: autograd needs the h that the softplus above read.
            #[allow(clippy::assign_op_pattern)]
            {
                h = h + y;
            }
        }
        let bend = self.out.forward(&h.softplus()).view([r, k, 3]);
        // Bending predicted in the hole frame, back to world axes.
        let bend = match &axes {
            Some(e) => bend.matmul(e),
            None => bend,
        };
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
        host_floats(&x)
    }

    /// The same function for plain-Rust inference on the CPU, with the
    /// current weights.
    pub fn host(&self) -> HostNet {
        let data = host_floats;
        let dense = |l: &nn::Linear| {
            let s = l.ws.size();
            let b = l.bs.as_ref().map_or_else(|| vec![0.0; s[0] as usize], data);
            Dense::new(data(&l.ws), b, s[1] as usize, s[0] as usize)
        };
        let v3 = |v: [f64; 3]| v.map(|x| x as f32);
        HostNet {
            first: dense(&self.first),
            tau_weight: data(&self.tau_weight),
            blocks: self.blocks.iter().map(|(a, b)| (dense(a), dense(b))).collect(),
            out: dense(&self.out),
            frequencies: self.frequencies,
            center: self.place.center,
            scale: self.scale,
            tau_scale: self.tau_scale,
            prior: self.prior.clone(),
            frame: self.frame_axes.map(|(s, p)| (v3(s), v3(p))),
            kernels: Kernels::detect(),
        }
    }

    /// Multiply–adds of the per-ray first layer (the encoded (p, d) to the width).
    pub fn macs_per_ray(&self) -> f64 {
        let s = self.first.ws.size();
        (s[0] * s[1]) as f64
    }

    /// Multiply–adds per sample of one forward pass (the per-ray first layer
    /// amortised away), for the training-compute report.
    pub fn macs_per_sample(&self) -> f64 {
        let w = self.tau_weight.size()[1] as f64;
        (2 * self.blocks.len()) as f64 * w * w + 3.0 * w + w
    }
}
