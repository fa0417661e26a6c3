//! candle-core's backward pass as the workspace patches it (vendor/README.md): the first
//! gradient to reach a node is stored as it is, later ones are summed into it. Checked against
//! gradients computed by hand, on graphs where a node is reached once, twice, through a rule
//! that subtracts and through a strided view.

use candle_core::{Device, Tensor, Var};

fn var(values: &[f32], dims: &[usize]) -> Var {
    Var::from_tensor(&Tensor::from_slice(values, dims, &Device::Cpu).unwrap()).unwrap()
}

fn grad_of(grads: &candle_core::backprop::GradStore, v: &Var) -> Vec<f32> {
    grads.get(v.as_tensor()).expect("a gradient").flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn a_node_reached_twice_sums_both_gradients() {
    // y = sum(x * 3 + x * x): dy/dx = 3 + 2x
    let x = var(&[1.0, -2.0, 0.5], &[3]);
    let t = x.as_tensor();
    let y = ((t * 3.0).unwrap() + (t * t).unwrap()).unwrap().sum_all().unwrap();
    let grads = y.backward().unwrap();
    assert_eq!(grad_of(&grads, &x), vec![5.0, -1.0, 4.0]);
}

#[test]
fn a_subtracted_first_gradient_is_negated_and_later_ones_add() {
    // y = sum((a - b) + 4 b): dy/da = 1, dy/db = -1 + 4; the first gradient to reach `b` is the
    // subtraction's or the product's, whichever the graph's order visits first
    let a = var(&[2.0, 7.0], &[2]);
    let b = var(&[-1.0, 3.0], &[2]);
    let (ta, tb) = (a.as_tensor(), b.as_tensor());
    let y = ((ta - tb).unwrap() + (tb * 4.0).unwrap()).unwrap().sum_all().unwrap();
    let grads = y.backward().unwrap();
    assert_eq!(grad_of(&grads, &a), vec![1.0, 1.0]);
    assert_eq!(grad_of(&grads, &b), vec![3.0, 3.0]);
    // b reached only through the subtraction: its first gradient is negated
    let y = (ta - tb).unwrap().sqr().unwrap().sum_all().unwrap();
    let grads = y.backward().unwrap();
    // d/db (a - b)^2 = -2 (a - b)
    assert_eq!(grad_of(&grads, &b), vec![-6.0, -8.0]);
}

#[test]
fn a_gradient_through_a_strided_view_is_stored_contiguous() {
    // y = sum(x^T * w) for x (2, 3), w (3, 2): dy/dx = w^T, reaching x through a transpose
    let x = var(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3]);
    let w = Tensor::from_slice(&[10f32, 20.0, 30.0, 40.0, 50.0, 60.0], (3, 2), &Device::Cpu).unwrap();
    let y = (x.as_tensor().t().unwrap() * &w).unwrap().sum_all().unwrap();
    let grads = y.backward().unwrap();
    let g = grads.get(x.as_tensor()).unwrap();
    assert!(g.is_contiguous(), "a stored gradient is contiguous, as a sum into zeros was");
    assert_eq!(g.dims(), &[2, 3]);
    assert_eq!(grad_of(&grads, &x), vec![10.0, 30.0, 50.0, 20.0, 40.0, 60.0]);
}

#[test]
fn a_broadcast_variable_sums_its_gradient_over_the_broadcast_rows() {
    // y = sum((m + bias) * r) for m (2, 3), bias (3,): dy/dbias = the column sums of r
    let bias = var(&[0.0, 0.0, 0.0], &[3]);
    let m = Tensor::zeros((2, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    let r = Tensor::from_slice(&[1f32, 2.0, 3.0, 4.0, 5.0, 6.0], (2, 3), &Device::Cpu).unwrap();
    let y = (m.broadcast_add(bias.as_tensor()).unwrap() * &r).unwrap().sum_all().unwrap();
    let grads = y.backward().unwrap();
    assert_eq!(grad_of(&grads, &bias), vec![5.0, 7.0, 9.0]);
}

#[test]
fn the_workspace_builds_against_the_patched_backward() {
    // y = sum(a + b): both operands' first (and only) gradient is the sum's own, stored as it
    // is; upstream's candle-core adds each into fresh zeros, two new tensors. If this fails, the
    // workspace's `[patch.crates-io]` is gone (the gradients are still right, only slower).
    let a = var(&[1.0, 2.0], &[2]);
    let b = var(&[3.0, 4.0], &[2]);
    let grads = (a.as_tensor() + b.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap();
    let (ga, gb) = (grads.get(a.as_tensor()).unwrap(), grads.get(b.as_tensor()).unwrap());
    assert_eq!(ga.id(), gb.id(), "the first gradient is stored, not summed into zeros");
    assert_eq!(grad_of(&grads, &a), vec![1.0, 1.0]);
}
