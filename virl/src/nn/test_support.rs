//! Helpers of the layers' tests: comparing fused ops with the layers they replace bit for bit.

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;

/// The bits of every value of `t`, in order.
pub(crate) fn bits(t: &Tensor) -> Vec<u32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
}

/// The bits of `y`, then of the gradients of `sum(y * r)` (`r` fixed weights, the same in
/// every call) for `inputs` and for every variable of `vm` that gets one, by name.
pub(crate) fn output_and_gradient_bits(y: &Tensor, inputs: &[&Var], vm: &VarMap) -> Vec<Vec<u32>> {
    let r: Vec<f32> = (0..y.elem_count()).map(|i| ((i * 7919) % 13) as f32 - 6.0).collect();
    let r = Tensor::from_vec(r, y.dims(), y.device()).unwrap();
    let grads = (y * r).unwrap().sum_all().unwrap().backward().unwrap();
    let data = vm.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut got = vec![bits(y)];
    got.extend(inputs.iter().map(|v| bits(grads.get(v).expect("an input's gradient"))));
    got.extend(names.into_iter().filter_map(|name| grads.get(&data[name]).map(bits)));
    got
}

/// Sets every variable of `vm` whose name starts with `prefix` (a BatchNorm's weight, bias and
/// statistics, `channels` each) to random positive values, so that it is not the identity.
pub(crate) fn move_batch_norm(vm: &VarMap, prefix: &str, channels: usize, dev: &Device) {
    for (name, v) in vm.data().lock().unwrap().iter() {
        if name.starts_with(prefix) {
            v.set(&Tensor::randn(0.4f32, 0.5, channels, dev).unwrap().abs().unwrap()).unwrap();
        }
    }
}

/// `c (+)= a @ b` summed as `matmul_into` promises on every machine: the inner dimension cut
/// into `ceil(k / 512)` equal blocks (the last shorter), each block's products accumulated in
/// order by fused multiply-adds from zero, the blocks' sums added to `c` in order (to zero when
/// not `accumulate`). `a` is `(m, k)` with strides `(rs, cs)`, `b` row-major `(k, n)`.
pub(crate) fn blocked_fma_matmul(
    m: usize,
    n: usize,
    k: usize,
    a: (&[f32], usize, usize),
    b: &[f32],
    c: &mut [f32],
    accumulate: bool,
) {
    let blocks = k.div_ceil(512);
    let len = k.div_ceil(blocks);
    for i in 0..m {
        for j in 0..n {
            let mut out = if accumulate { c[i * n + j] } else { 0.0 };
            for k0 in (0..k).step_by(len) {
                let mut acc = 0f32;
                for t in k0..(k0 + len).min(k) {
                    acc = a.0[i * a.1 + t * a.2].mul_add(b[t * n + j], acc);
                }
                out = if k0 == 0 && !accumulate { acc } else { out + acc };
            }
            c[i * n + j] = out;
        }
    }
}
