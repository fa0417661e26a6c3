//! [`Adam`]: `torch.optim.Adam` with its (coupled, L2) weight decay, and a state that can be
//! saved and restored, so an interrupted pretraining resumes exactly.
//!
//! XIRL pretrains with `torch.optim.Adam(lr=1e-5, weight_decay=1e-4)`: the decay is added to the
//! gradient (`g + wd * p`) before the moment estimates, unlike AdamW's decoupled decay (which is
//! what `candle_nn::AdamW` implements). Per parameter, with `t` the step count from 1:
//!
//! ```text
//! g = grad + wd * p;  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
//! p = p - lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
//! ```

use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use candle_nn::VarMap;

use crate::error::{Result, VirlError};
use crate::nn::{map_tasks, planes_per_task, with_values3};

/// Adam's hyper-parameters (torch's defaults but for `lr` and `weight_decay`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// L2 weight decay added to the gradient.
    pub weight_decay: f64,
    /// First-moment decay (0.9).
    pub beta1: f64,
    /// Second-moment decay (0.999).
    pub beta2: f64,
    /// Denominator guard (1e-8).
    pub eps: f64,
}

impl AdamParams {
    /// torch's defaults with this learning rate and weight decay.
    pub fn new(lr: f64, weight_decay: f64) -> Self {
        Self { lr, weight_decay, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
}

/// Adam over every variable of a [`VarMap`], in name order.
pub struct Adam {
    params: AdamParams,
    slots: Vec<Slot>,
    step: u64,
}

impl std::fmt::Debug for Adam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Adam")
            .field("params", &self.params)
            .field("vars", &self.slots.len())
            .field("step", &self.step)
            .finish()
    }
}

impl Adam {
    /// An optimiser over all of `varmap`'s variables, with zero moments.
    pub fn new(varmap: &VarMap, params: AdamParams) -> Result<Self> {
        let data = varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let slots = names
            .into_iter()
            .map(|name| {
                let var = data[name].clone();
                let zeros = var.as_tensor().zeros_like()?;
                Ok(Slot { name: name.clone(), var, m: zeros.clone(), v: zeros })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { params, slots, step: 0 })
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The hyper-parameters.
    pub fn params(&self) -> AdamParams {
        self.params
    }

    /// One update from `grads`; variables without a gradient are left alone (their moments too).
    /// On the CPU (f32) each parameter is updated in place in one pass over its values; elsewhere by
    /// candle ops (the same formula, each step a tensor).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_with(grads, true)
    }

    fn step_with(&mut self, grads: &GradStore, fused: bool) -> Result<()> {
        self.step += 1;
        let p = self.params;
        let t = self.step as i32;
        let (bc1, bc2) = (1.0 - p.beta1.powi(t), 1.0 - p.beta2.powi(t));
        for slot in &mut self.slots {
            let Some(grad) = grads.get(slot.var.as_tensor()) else {
                continue;
            };
            let theta = slot.var.as_tensor();
            let cpu_f32 = |t: &Tensor| t.device().is_cpu() && t.dtype() == candle_core::DType::F32;
            if fused && theta.is_contiguous() && [theta, grad, &slot.m, &slot.v].into_iter().all(cpu_f32) {
                let (m, v) = fused_update(theta, grad, &slot.m, &slot.v, p, bc1, bc2)?;
                slot.m = m;
                slot.v = v;
                continue;
            }
            let g = if p.weight_decay == 0.0 { grad.clone() } else { (grad + (theta * p.weight_decay)?)? };
            slot.m = ((&slot.m * p.beta1)? + (&g * (1.0 - p.beta1))?)?;
            slot.v = ((&slot.v * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let denom = ((&slot.v / bc2)?.sqrt()? + p.eps)?;
            let update = ((&slot.m / bc1)? / denom)?;
            slot.var.set(&(theta - (update * p.lr)?)?)?;
        }
        Ok(())
    }

    /// The moments by name (`m.{param}`, `v.{param}`), for saving.
    pub fn state_tensors(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for s in &self.slots {
            out.insert(format!("m.{}", s.name), s.m.clone());
            out.insert(format!("v.{}", s.name), s.v.clone());
        }
        out
    }

    /// Restores moments and the step count saved by [`Adam::state_tensors`]; every moment must be
    /// present with its parameter's shape.
    pub fn load_state(&mut self, tensors: &BTreeMap<String, Tensor>, step: u64) -> Result<()> {
        let mut restored = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            let get = |key: String| -> Result<Tensor> {
                let t = tensors.get(&key).ok_or_else(|| VirlError::input(format!("optimizer state lacks {key:?}")))?;
                if t.dims() != s.var.as_tensor().dims() {
                    return Err(VirlError::input(format!(
                        "optimizer state {key:?} has shape {:?}, the parameter has {:?}",
                        t.dims(),
                        s.var.as_tensor().dims()
                    )));
                }
                Ok(t.to_device(s.var.as_tensor().device())?)
            };
            restored.push((get(format!("m.{}", s.name))?, get(format!("v.{}", s.name))?));
        }
        for (s, (m, v)) in self.slots.iter_mut().zip(restored) {
            s.m = m;
            s.v = v;
        }
        self.step = step;
        Ok(())
    }
}

/// One Adam update of a CPU f32 parameter in one pass: `theta` updated in place (its storage,
/// which every clone of the variable shares, as `Var::set` writes it), `(m, v)` after the step
/// returned; in f32 with the constants rounded as candle's scalar ops round them. Writing
/// `theta` in place saves `Var::set`'s copy of every parameter on the calling thread (67 MB a
/// step at the `paper` preset).
fn fused_update(
    theta: &Tensor,
    grad: &Tensor,
    m: &Tensor,
    v: &Tensor,
    p: AdamParams,
    bc1: f64,
    bc2: f64,
) -> Result<(Tensor, Tensor)> {
    let n = theta.elem_count();
    if [grad, m, v].iter().any(|t| t.elem_count() != n) {
        return Err(VirlError::input("adam: a gradient or moment of another size than its parameter"));
    }
    let moments = with_values3(grad, m, v, |gr, mv, vv| {
        let op = AdamInPlace { p, bc1, bc2, gr, mv, vv, moments: std::cell::OnceCell::new() };
        theta.inplace_op1(&op)?;
        op.moments.into_inner().ok_or_else(|| candle_core::Error::Msg("adam: the update gave no moments".into()))
    })??;
    let (dims, dev) = (theta.dims(), theta.device());
    Ok((Tensor::from_vec(moments.0, dims, dev)?, Tensor::from_vec(moments.1, dims, dev)?))
}

/// The in-place update of [`fused_update`]: reads the gradient and the moments, writes the
/// parameter's storage and keeps the new moments.
struct AdamInPlace<'a> {
    p: AdamParams,
    bc1: f64,
    bc2: f64,
    gr: &'a [f32],
    mv: &'a [f32],
    vv: &'a [f32],
    /// `(m, v)` after the step, set by the update.
    moments: std::cell::OnceCell<(Vec<f32>, Vec<f32>)>,
}

impl candle_core::InplaceOp1 for AdamInPlace<'_> {
    fn name(&self) -> &'static str {
        "virl-adam"
    }

    fn cpu_fwd(&self, storage: &mut candle_core::CpuStorage, layout: &candle_core::Layout) -> candle_core::Result<()> {
        let candle_core::CpuStorage::F32(values) = storage else {
            candle_core::bail!("adam: f32 parameters only");
        };
        let Some((a, b)) = layout.contiguous_offsets() else {
            candle_core::bail!("adam: contiguous parameters only");
        };
        let th = &mut values[a..b];
        let n = th.len();
        let (p, gr, mv, vv) = (self.p, self.gr, self.mv, self.vv);
        let (b1, b2, ob1, ob2) = (p.beta1 as f32, p.beta2 as f32, (1.0 - p.beta1) as f32, (1.0 - p.beta2) as f32);
        let (ibc1, ibc2, wd, eps, lr) =
            ((1.0 / self.bc1) as f32, (1.0 / self.bc2) as f32, p.weight_decay as f32, p.eps as f32, p.lr as f32);
        let (mut m_new, mut v_new) = (Vec::with_capacity(n), Vec::with_capacity(n));
        // runs of an elementwise task's entries (each entry is updated alone, so the bits do
        // not depend on the partition); zipped slices, no index checks, so the loop is
        // vectorised (IEEE square roots and quotients, as scalar)
        let per_task = planes_per_task(1);
        let runs = th
            .chunks_mut(per_task)
            .zip(m_new.spare_capacity_mut()[..n].chunks_mut(per_task))
            .zip(v_new.spare_capacity_mut()[..n].chunks_mut(per_task))
            .enumerate()
            .collect();
        map_tasks(runs, |(i, ((th_run, m_o), v_o))| {
            let r = i * per_task..i * per_task + th_run.len();
            let ins = gr[r.clone()].iter().zip(&mv[r.clone()]).zip(&vv[r]);
            let outs = th_run.iter_mut().zip(m_o.iter_mut()).zip(v_o.iter_mut());
            for (((&g, &mi), &vi), ((t, m_o), v_o)) in ins.zip(outs) {
                let g = if p.weight_decay == 0.0 { g } else { g + *t * wd };
                let mi = mi * b1 + g * ob1;
                let vi = vi * b2 + (g * g) * ob2;
                let denom = (vi * ibc2).sqrt() + eps;
                *t -= ((mi * ibc1) / denom) * lr;
                m_o.write(mi);
                v_o.write(vi);
            }
        });
        // SAFETY: the tasks' runs cover the first `n` entries of both moments, every one written.
        unsafe {
            m_new.set_len(n);
            v_new.set_len(n);
        }
        self.moments.set((m_new, v_new)).map_err(|_| candle_core::Error::Msg("adam: one update per op".into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn the_fused_cpu_update_matches_the_candle_ops_over_several_steps() {
        let dev = &Device::Cpu;
        let make = || {
            let varmap = VarMap::new();
            let init = Tensor::randn(0f32, 1.0, (7, 5), dev).unwrap();
            let w = varmap.get((7, 5), "w", candle_nn::Init::Const(0.0), DType::F32, dev).unwrap();
            (varmap, w, init)
        };
        let (vm_a, wa, init) = make();
        let (vm_b, wb, _) = make();
        vm_a.data().lock().unwrap()["w"].set(&init).unwrap();
        vm_b.data().lock().unwrap()["w"].set(&init).unwrap();
        let target = Tensor::randn(0f32, 1.0, (7, 5), dev).unwrap();
        let mut a = Adam::new(&vm_a, AdamParams::new(0.05, 0.01)).unwrap();
        let mut b = Adam::new(&vm_b, AdamParams::new(0.05, 0.01)).unwrap();
        for _ in 0..5 {
            let la = (&wa - &target).unwrap().sqr().unwrap().sum_all().unwrap();
            let lb = (&wb - &target).unwrap().sqr().unwrap().sum_all().unwrap();
            a.step_with(&la.backward().unwrap(), true).unwrap();
            b.step_with(&lb.backward().unwrap(), false).unwrap();
        }
        let (pa, pb) =
            (wa.flatten_all().unwrap().to_vec1::<f32>().unwrap(), wb.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        for (x, y) in pa.iter().zip(&pb) {
            assert!((x - y).abs() <= 1e-6 * (1.0 + y.abs()), "{x} vs {y}");
        }
        assert!(pa != init.flatten_all().unwrap().to_vec1::<f32>().unwrap(), "the parameters moved");
        let (sa, sb) = (a.state_tensors(), b.state_tensors());
        for k in ["m.w", "v.w"] {
            let d = (&sa[k] - &sb[k]).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(d <= 1e-6, "{k}: {d}");
        }
    }

    #[test]
    fn the_fused_update_of_a_large_parameter_is_the_formula_to_the_bit_on_any_thread_count() {
        // 2.5 tasks' worth of entries, with weight decay: every entry as the module docs' formula
        // computes it in f32, the constants rounded as in `fused_update`, on 1 and 3 threads
        let n = 5 * planes_per_task(1) / 2;
        let mut rng = virl_rng::SeededRng::seed(7);
        let mut draw = |lo: f32, hi: f32| (0..n).map(|_| rng.uniform(lo, hi)).collect::<Vec<f32>>();
        let (th, gr, mv, vv) = (draw(-1.0, 1.0), draw(-0.1, 0.1), draw(-0.01, 0.01), draw(0.0, 1e-4));
        let p = AdamParams::new(1e-3, 1e-4);
        let (bc1, bc2) = (1.0 - p.beta1.powi(3), 1.0 - p.beta2.powi(3));
        let (b1, b2, ob1, ob2) = (p.beta1 as f32, p.beta2 as f32, (1.0 - p.beta1) as f32, (1.0 - p.beta2) as f32);
        let (ibc1, ibc2, wd, eps, lr) =
            ((1.0 / bc1) as f32, (1.0 / bc2) as f32, p.weight_decay as f32, p.eps as f32, p.lr as f32);
        let mut want = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let g = gr[i] + th[i] * wd;
            let m = mv[i] * b1 + g * ob1;
            let v = vv[i] * b2 + (g * g) * ob2;
            want.0.push(th[i] - ((m * ibc1) / ((v * ibc2).sqrt() + eps)) * lr);
            want.1.push(m);
            want.2.push(v);
        }
        let dev = &Device::Cpu;
        let t = |v: &[f32]| Tensor::from_slice(v, n, dev).unwrap();
        let bits = |t: &Tensor| t.to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            // the parameter is written in place: a clone shares its storage and sees the step
            let th2 = t(&th);
            let view = th2.clone();
            let (m2, v2) = pool.install(|| fused_update(&view, &t(&gr), &t(&mv), &t(&vv), p, bc1, bc2)).unwrap();
            assert_eq!(bits(&th2), bits(&t(&want.0)), "parameters, {threads} threads");
            assert_eq!(bits(&m2), bits(&t(&want.1)), "first moments, {threads} threads");
            assert_eq!(bits(&v2), bits(&t(&want.2)), "second moments, {threads} threads");
        }
    }

    #[test]
    fn matches_torch_adam_by_hand() {
        // One parameter p = [1, -2], loss = sum(p^2) -> grad 2p; lr 0.1, wd 0.5.
        // step 1: g = 2p + 0.5p = 2.5p = [2.5, -5]; m = 0.1 g; v = 0.001 g^2;
        // m_hat = g, v_hat = g^2 -> update = g / (|g| + 1e-8) ~ sign(g): p = [0.9, -1.9]
        // (torch.optim.Adam([p], lr=0.1, weight_decay=0.5) gives the same two steps).
        let varmap = VarMap::new();
        let p = varmap.get(2, "p", candle_nn::Init::Const(0.0), DType::F32, &Device::Cpu).unwrap();
        let var = varmap.data().lock().unwrap()["p"].clone();
        var.set(&Tensor::new(&[1f32, -2.0], &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new(&varmap, AdamParams::new(0.1, 0.5)).unwrap();
        let loss = p.sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let after = var.as_tensor().to_vec1::<f32>().unwrap();
        assert!((after[0] - 0.9).abs() < 1e-6 && (after[1] + 1.9).abs() < 1e-6, "{after:?}");
        // step 2: g = 2.5 p = [2.25, -4.75]; m = 0.9*0.1*g1 + 0.1*g2; v = 0.999*0.001*g1^2 + 0.001*g2^2
        let g1 = [2.5f64, -5.0];
        let g2 = [2.25f64, -4.75];
        let loss = var.as_tensor().sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let after2 = var.as_tensor().to_vec1::<f32>().unwrap();
        for i in 0..2 {
            let m = 0.9 * 0.1 * g1[i] + 0.1 * g2[i];
            let v = 0.999 * 0.001 * g1[i] * g1[i] + 0.001 * g2[i] * g2[i];
            let upd = (m / (1.0 - 0.81)) / ((v / (1.0 - 0.999f64.powi(2))).sqrt() + 1e-8);
            let want = f64::from(after[i]) - 0.1 * upd;
            assert!((f64::from(after2[i]) - want).abs() < 1e-5, "{i}: {} vs {want}", after2[i]);
        }
    }

    #[test]
    fn state_round_trips_and_mismatches_are_errors() {
        let varmap = VarMap::new();
        let p = varmap.get(3, "w", candle_nn::Init::Const(1.0), DType::F32, &Device::Cpu).unwrap();
        let mut opt = Adam::new(&varmap, AdamParams::new(0.01, 0.0)).unwrap();
        opt.step(&p.sum_all().unwrap().backward().unwrap()).unwrap();
        let state = opt.state_tensors();
        let mut fresh = Adam::new(&varmap, AdamParams::new(0.01, 0.0)).unwrap();
        fresh.load_state(&state, opt.steps()).unwrap();
        assert_eq!(fresh.steps(), 1);
        assert_eq!(fresh.state_tensors()["m.w"].to_vec1::<f32>().unwrap(), state["m.w"].to_vec1::<f32>().unwrap());
        let mut bad = state.clone();
        bad.insert("v.w".into(), Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap());
        assert!(fresh.load_state(&bad, 1).is_err());
        bad.remove("v.w");
        assert!(fresh.load_state(&bad, 1).is_err());
    }
}
