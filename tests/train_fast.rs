//! The training's fast path (`fidnet::train::fast`) against the plain references it twins, in f32:
//! every convolution shape of the released architecture (forward, data, weight and bias
//! gradients), the element-wise steps, and a whole network's forward and backward.
//! `cargo test --release --test train_fast -- --nocapture` prints the errors.

use fidnet::model::random::{random_state_dict, Rng, Topology};
use fidnet::model::shape::ConvShape;
use fidnet::model::weights::{RawTensor, WeightFile};
use fidnet::model::Network;
use fidnet::train::batchnorm::{batch_norm_train_backward, batch_norm_train_forward};
use fidnet::train::conv::{conv2d_backward, conv2d_forward};
use fidnet::train::fast::{conv as fast_conv, elementwise, Kernels};
use fidnet::train::fid::{upsample_backward, upsample_forward};
use fidnet::train::loss::{segmentation_loss, LossRecipe};
use fidnet::train::network::{backward, forward_train_with};
use fidnet::train::params::{params_from_weights, LayerParams};
use fidnet::train::pointwise::{leaky_relu_backward, leaky_relu_forward};
use fidnet::train::Dims;

/// Largest relative L2 error of a fast result against its reference, f32 both.
const TOLERANCE: f64 = 1e-5;

/// The same for a whole network's tensors (forty layers of differently ordered f32 sums).
const NETWORK_TOLERANCE: f64 = 3e-5;

/// `‖ours − reference‖₂ / max(‖reference‖₂, floor)`, summed in f64.
fn rel_l2(ours: &[f32], reference: &[f32], floor: f64) -> f64 {
    assert_eq!(ours.len(), reference.len());
    let (mut diff, mut norm) = (0.0f64, 0.0f64);
    for (&a, &b) in ours.iter().zip(reference) {
        diff += (a as f64 - b as f64).powi(2);
        norm += (b as f64).powi(2);
    }
    diff.sqrt() / norm.sqrt().max(floor)
}

fn random(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

fn weight_file(topo: &Topology, seed: u64) -> WeightFile {
    WeightFile {
        path: "random test model".into(),
        tensors: random_state_dict(topo, seed)
            .into_iter()
            .map(|(name, shape, data)| {
                let t = RawTensor {
                    shape,
                    data,
                    dtype: "F32".into(),
                };
                (name, t)
            })
            .collect(),
    }
}

/// Every distinct (cin, cout, kernel, stride) of the released network, from its one description.
fn released_conv_shapes() -> Vec<(usize, usize, usize, usize)> {
    let net = Network::from_weights(&weight_file(&Topology::released(), 1)).unwrap();
    let mut shapes: Vec<_> = net
        .convs
        .iter()
        .map(|c| (c.cin, c.cout, c.kernel, c.stride))
        .collect();
    shapes.sort();
    shapes.dedup();
    shapes
}

#[test]
fn every_released_convolution_shape_matches_the_reference() {
    let mut rng = Rng::new(7);
    let shapes = released_conv_shapes();
    assert!(shapes.len() >= 10, "{shapes:?}");
    println!("\nfast vs reference convolutions, f32, relative L2 (batch 2)");
    println!(
        "{:<24} {:>10} {:>10} {:>10} {:>10}",
        "cin→cout k s  H×W", "forward", "data", "weight", "bias"
    );
    let mut worst = 0.0f64;
    // Odd sizes (borders, partial panels and stride-2 remainders) and one wider than a task's run.
    for (cin, cout, kernel, stride) in shapes {
        for (h, w) in [(5, 7), (6, 300)] {
            let shape = ConvShape {
                cin,
                cout,
                kernel,
                stride,
                in_h: h,
                in_w: w,
            };
            if (h, w) == (6, 300) && cin * cout > 128 * 512 {
                continue;
            }
            let batch = 2;
            let x = random(&mut rng, batch * shape.input_len());
            let wt = random(&mut rng, shape.weight_len());
            let b = random(&mut rng, cout);
            let dy = random(&mut rng, batch * shape.output_len());
            let y_ref = conv2d_forward(&x, batch, &shape, &wt, Some(&b)).unwrap();
            let g_ref = conv2d_backward(&x, batch, &shape, &wt, &dy).unwrap();
            let y = fast_conv::forward(&x, batch, &shape, &wt, Some(&b));
            let dx = fast_conv::input_gradient(&dy, batch, &shape, &wt);
            let (dw, db) = fast_conv::weight_gradient(&x, batch, &shape, &dy);
            let errors = [
                rel_l2(&y, &y_ref, 0.0),
                rel_l2(&dx, &g_ref.input, 0.0),
                rel_l2(&dw, &g_ref.weight, 0.0),
                rel_l2(&db, &g_ref.bias, 0.0),
            ];
            let label = format!("{cin}→{cout} k{kernel} s{stride} {h}×{w}");
            println!(
                "{label:<24} {:>10.2e} {:>10.2e} {:>10.2e} {:>10.2e}",
                errors[0], errors[1], errors[2], errors[3]
            );
            for e in errors {
                assert!(e <= TOLERANCE, "{label}: {errors:?}");
                worst = worst.max(e);
            }
        }
    }
    println!("worst {worst:.2e}");
}

#[test]
fn element_wise_steps_match_the_reference() {
    let mut rng = Rng::new(8);
    let dims = Dims::new(2, 5, 7, 33);
    let x: Vec<f32> = random(&mut rng, dims.len())
        .iter()
        .map(|v| 3.0 * v + 0.5)
        .collect();
    let dy = random(&mut rng, dims.len());
    let gamma = random(&mut rng, 5);
    let beta = random(&mut rng, 5);
    let (y_ref, s_ref) = batch_norm_train_forward(&x, dims, &gamma, &beta).unwrap();
    let (y, s) = elementwise::batch_norm_forward(&x, dims, &gamma, &beta).unwrap();
    let g_ref = batch_norm_train_backward(&x, dims, &gamma, &s_ref, &dy).unwrap();
    let g = elementwise::batch_norm_backward(&x, dims, &gamma, &s, &dy).unwrap();
    let mut errors = vec![
        ("batchnorm forward", rel_l2(&y, &y_ref, 0.0)),
        ("batchnorm mean", rel_l2(&s.mean, &s_ref.mean, 0.0)),
        ("batchnorm var", rel_l2(&s.var, &s_ref.var, 0.0)),
        ("batchnorm dx", rel_l2(&g.input, &g_ref.input, 0.0)),
        ("batchnorm dgamma", rel_l2(&g.gamma, &g_ref.gamma, 0.0)),
        ("batchnorm dbeta", rel_l2(&g.beta, &g_ref.beta, 0.0)),
    ];
    let mut leaky = x.clone();
    elementwise::leaky_relu_in_place(&mut leaky);
    errors.push(("leaky relu", rel_l2(&leaky, &leaky_relu_forward(&x), 0.0)));
    let mut dleaky = dy.clone();
    elementwise::leaky_relu_backward_in_place(&leaky, &mut dleaky).unwrap();
    let dleaky_ref = leaky_relu_backward(&leaky, &dy).unwrap();
    errors.push(("leaky relu backward", rel_l2(&dleaky, &dleaky_ref, 0.0)));
    let (oh, ow) = (13, 70);
    let up = elementwise::upsample_forward(&x, dims, oh, ow).unwrap();
    let up_ref = upsample_forward(&x, dims, oh, ow).unwrap();
    errors.push(("upsample", rel_l2(&up, &up_ref, 0.0)));
    let dup_y = random(&mut rng, up.len());
    let dup = elementwise::upsample_backward(&dup_y, dims, oh, ow).unwrap();
    let dup_ref = upsample_backward(&dup_y, dims, oh, ow).unwrap();
    errors.push(("upsample backward", rel_l2(&dup, &dup_ref, 0.0)));
    for (name, e) in errors {
        println!("{name:<22} {e:.2e}");
        assert!(e <= TOLERANCE, "{name}: {e:.3e}");
    }
}

/// A narrow model of the released topology, wide enough that every GEMM has several row blocks
/// and output-channel panels.
fn narrow() -> Topology {
    Topology {
        in_channels: 8,
        stem: [16, 24, 40, 48],
        widths: [36; 4],
        blocks: [2, 1, 2, 1],
        head: [40, 28],
        classes: 20,
    }
}

#[test]
fn a_whole_network_matches_the_reference() {
    let wf = weight_file(&narrow(), 21);
    let net = Network::from_weights(&wf).unwrap();
    let params: Vec<LayerParams<f32>> = params_from_weights(&net, &wf).unwrap();
    let mut rng = Rng::new(22);
    let dims = Dims::new(2, 8, 16, 72);
    let input = random(&mut rng, dims.len());
    let labels: Vec<u32> = (0..dims.pixels())
        .map(|_| (rng.next_f32() * 20.0) as u32 % 20)
        .collect();
    let mask: Vec<f32> = (0..dims.pixels()).map(|_| rng.uniform(0.0, 0.8)).collect();
    let reference = forward_train_with(&net, &params, &input, dims, Kernels::Reference).unwrap();
    let fast = forward_train_with(&net, &params, &input, dims, Kernels::Fast).unwrap();
    assert_eq!(fast.kernels(), Kernels::Fast);
    let logits_err = rel_l2(fast.logits(&net), reference.logits(&net), 0.0);
    // One upstream gradient for both (the loss's hard-pixel selection and Lovász sort are
    // discontinuous in the logits; the backward is what is compared).
    let logit_dims = reference.dims(&net, net.logits());
    let loss = segmentation_loss(
        reference.logits(&net),
        &labels,
        &mask,
        logit_dims,
        &LossRecipe::authors(),
    )
    .unwrap();
    let g_ref = backward(&net, &params, &reference, &loss.grad_logits).unwrap();
    let g_fast = backward(&net, &params, &fast, &loss.grad_logits).unwrap();
    // A conv bias before a train-mode BatchNorm has a gradient that is zero in exact arithmetic
    // (the batch mean removes it): both paths must leave it at rounding noise, below 1e-4 of the
    // largest gradient norm; every other tensor is compared.
    let norm = |v: &[f32]| v.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
    let largest = g_ref
        .layers
        .iter()
        .flat_map(|l| l.tensors())
        .map(|t| norm(t))
        .fold(0.0, f64::max);
    let mut errors = vec![("logits".to_string(), logits_err)];
    for (i, c) in net.convs.iter().enumerate() {
        let (a, b) = (&g_fast.layers[i], &g_ref.layers[i]);
        for (j, (ta, tb)) in a.tensors().iter().zip(b.tensors()).enumerate() {
            let kinds: &[&str] = match c.has_bias {
                true => &["weight", "bias", "gamma", "beta"],
                false => &["weight", "gamma", "beta"],
            };
            let name = format!("{} {}", c.name, kinds[j]);
            if kinds[j] == "bias" && c.bn.is_some() {
                let noise = norm(ta).max(norm(tb)) / largest;
                assert!(noise <= 1e-4, "{name}: {noise:.3e} of the largest gradient");
                continue;
            }
            errors.push((name, rel_l2(ta, tb, 0.0)));
        }
        if let (Some(sa), Some(sb)) = (fast.batch_stats(i), reference.batch_stats(i)) {
            errors.push((
                format!("{} batch mean", c.name),
                rel_l2(&sa.mean, &sb.mean, 0.0),
            ));
            errors.push((
                format!("{} batch var", c.name),
                rel_l2(&sa.var, &sb.var, 0.0),
            ));
        }
    }
    errors.push(("input".into(), rel_l2(&g_fast.input, &g_ref.input, 0.0)));
    errors.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (name, worst) = errors.last().unwrap();
    println!(
        "\nwhole network fast vs reference: {} tensors, median {:.2e}, worst {worst:.2e} ({name})",
        errors.len(),
        errors[errors.len() / 2].1
    );
    for (name, e) in errors.iter().rev().take(8) {
        println!("  {name:<40} {e:.2e}");
    }
    assert!(*worst <= NETWORK_TOLERANCE, "{name}: {worst:.3e}");
}
