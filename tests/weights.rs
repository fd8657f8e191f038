//! Weight files: key names and shapes from the reference (docs/reference.md), dtypes, prefix stripping, BN folding, and every
//! error case naming the tensor.

use std::path::Path;

use fidnet::model::random::{random_state_dict, Topology};
use fidnet::model::weights::{encode_safetensors, WeightFile};
use fidnet::model::{Model, Network, BN_EPS};

type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

fn parse(t: &Tensors, dtype: &str) -> fidnet::Result<Model> {
    let bytes = encode_safetensors(t, dtype).unwrap();
    let wf = WeightFile::from_bytes(&bytes, Path::new("model.safetensors"))?;
    Model::from_weight_file(&wf)
}

fn err(t: &Tensors) -> String {
    parse(t, "F32").unwrap_err().to_string()
}

#[test]
fn released_shapes_have_the_specs_parameter_count_and_layers() {
    let t = random_state_dict(&Topology::released(), 1);
    // 260 entries in the authors' state_dict minus the 42 num_batches_tracked scalars.
    assert_eq!(t.len(), 260 - 42);
    let m = parse(&t, "F32").unwrap();
    assert_eq!(m.net.trainable_params, 6_054_612);
    assert_eq!(m.net.in_channels, 8);
    assert_eq!(m.net.classes, 20);
    assert_eq!(m.net.convs.len(), 4 + 2 * 16 + 4 + 3);
    // ≈338 GMAC at 64×2048 (reference §3.3).
    let gmac = m.net.macs(64, 2048) as f64 / 1e9;
    assert!((gmac - 338.5).abs() < 0.5, "{gmac}");
    // The head's first layer reads [x, x_1, x_2, x_3, x_4] = 512 + 4·128 channels.
    let head = m.net.convs.iter().find(|c| c.inputs.len() > 1).unwrap();
    assert_eq!(
        (head.name.as_str(), head.cin, head.inputs.len()),
        ("semantic_head.conv_1", 1024, 5)
    );
    let shapes = m.net.shapes(64, 2048);
    let out = |name: &str| shapes[m.net.tensors.iter().position(|t| t.name == name).unwrap()];
    assert_eq!(out("layer1.2"), (64, 2048));
    assert_eq!(out("layer2.3"), (32, 1024));
    assert_eq!(out("layer3.5"), (16, 512));
    assert_eq!(out("layer4.2"), (8, 256));
    // Stride-2 layers round up, as PyTorch does.
    let odd = m.net.shapes(13, 37);
    assert_eq!(odd[m.net.logits()], (13, 37));
    assert_eq!(
        odd[m
            .net
            .tensors
            .iter()
            .position(|t| t.name == "layer4.2")
            .unwrap()],
        (2, 5)
    );
}

#[test]
fn five_channel_and_narrow_models_load_from_their_shapes() {
    let mut topo = Topology::narrow(4);
    topo.in_channels = 5;
    let m = parse(&random_state_dict(&topo, 2), "F32").unwrap();
    assert_eq!(m.net.in_channels, 5);
    assert_eq!(
        m.net
            .tensors
            .iter()
            .find(|t| t.name == "x")
            .unwrap()
            .channels,
        128
    );
    // 5-channel released shape: 6,054,420 parameters (reference §3.1).
    let mut five = Topology::released();
    five.in_channels = 5;
    assert_eq!(
        parse(&random_state_dict(&five, 3), "F32")
            .unwrap()
            .net
            .trainable_params,
        6_054_420
    );
}

#[test]
fn f16_bf16_and_module_prefix_load() {
    let t = random_state_dict(&Topology::narrow(16), 4);
    let f32m = parse(&t, "F32").unwrap();
    for dt in ["F16", "BF16"] {
        let m = parse(&t, dt).unwrap();
        assert_eq!(m.dtype, dt);
        assert_eq!(m.net, f32m.net);
        let (a, b) = (&m.params[5].weight, &f32m.params[5].weight);
        let err = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / y.abs().max(1e-2))
            .fold(0.0f32, f32::max);
        assert!(err < if dt == "F16" { 2e-3 } else { 2e-2 }, "{dt}: {err}");
    }
    let prefixed: Tensors = t
        .iter()
        .map(|(n, s, d)| (format!("module.{n}"), s.clone(), d.clone()))
        .collect();
    let m = parse(&prefixed, "F32").unwrap();
    assert_eq!(m.params, f32m.params);
}

#[test]
fn batchnorm_is_folded_as_derived_by_hand() {
    let t = random_state_dict(&Topology::narrow(16), 5);
    let m = parse(&t, "F32").unwrap();
    let get = |n: &str| &t.iter().find(|x| x.0 == n).unwrap().2;
    // backend.conv2 (with bias) + backend.bn, output channel 3, input channel 1.
    let (w, b) = (get("backend.conv2.weight"), get("backend.conv2.bias"));
    let (g, beta, mean, var) = (
        get("backend.bn.weight"),
        get("backend.bn.bias"),
        get("backend.bn.running_mean"),
        get("backend.bn.running_var"),
    );
    let cin = m.net.convs[1].cin;
    let s = g[3] as f64 / (var[3] as f64 + BN_EPS).sqrt();
    let expect_w = (w[3 * cin + 1] as f64 * s) as f32;
    let expect_b = ((b[3] as f64 - mean[3] as f64) * s + beta[3] as f64) as f32;
    assert_eq!(m.params[1].weight[3 * cin + 1], expect_w);
    assert_eq!(m.params[1].bias[3], expect_b);
    // The logits layer has no BN: its parameters are the file's.
    let last = m.params.last().unwrap();
    assert_eq!(&last.weight, get("semantic_head.semantic_output.weight"));
}

#[test]
fn a_missing_tensor_is_named() {
    let mut t = random_state_dict(&Topology::narrow(16), 6);
    t.retain(|x| x.0 != "backend.layer3.2.bn1.running_var");
    let e = err(&t);
    assert!(
        e.contains("model.safetensors")
            && e.contains("missing tensor 'backend.layer3.2.bn1.running_var'"),
        "{e}"
    );
}

#[test]
fn an_unexpected_tensor_is_named() {
    let mut t = random_state_dict(&Topology::narrow(16), 7);
    t.push(("semantic_head.aux.weight".into(), vec![2, 2], vec![0.0; 4]));
    let e = err(&t);
    assert!(
        e.contains("unexpected tensor 'semantic_head.aux.weight'"),
        "{e}"
    );
}

#[test]
fn a_wrong_shape_names_the_tensor_and_both_shapes() {
    let mut t = random_state_dict(&Topology::narrow(16), 8);
    let i = t
        .iter()
        .position(|x| x.0 == "backend.layer2.0.conv2.weight")
        .unwrap();
    let (_, shape, _) = &t[i];
    let mut bad = shape.clone();
    bad[3] = 1;
    let n: usize = bad.iter().product();
    t[i] = (t[i].0.clone(), bad, vec![0.0; n]);
    let e = err(&t);
    assert!(
        e.contains("'backend.layer2.0.conv2.weight'")
            && e.contains("[8, 8, 3, 1]")
            && e.contains("expected [8, 8, 3, 3]"),
        "{e}"
    );
}

#[test]
fn non_weight_files_are_clear_errors() {
    let mut junk = vec![0u8; 4096];
    let mut x = 0x1234_5678u32;
    for b in junk.iter_mut() {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        *b = x as u8;
    }
    for bytes in [
        junk.clone(),
        vec![],
        b"{\"not\": \"safetensors\"}".to_vec(),
        8u64.to_le_bytes().to_vec(),
    ] {
        let e = WeightFile::from_bytes(&bytes, Path::new("junk.bin"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("junk.bin") && e.contains("safetensors"), "{e}");
    }
    // A valid safetensors file of something else.
    let other: Tensors = vec![("encoder.weight".into(), vec![2], vec![1.0, 2.0])];
    let e = err(&other);
    assert!(e.contains("backend.conv1.weight"), "{e}");
    // A missing file.
    let e = Model::load(Path::new("/nonexistent/w.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
}

#[test]
fn the_description_is_derived_not_hand_written() {
    // Adding a block to layer3 in the file adds it to the network: block counts come from the keys.
    let mut topo = Topology::narrow(16);
    topo.blocks = [1, 2, 7, 1];
    let m = parse(&random_state_dict(&topo, 9), "F32").unwrap();
    let n: &Network = &m.net;
    assert_eq!(
        n.convs
            .iter()
            .filter(|c| c.name.starts_with("backend.layer3.") && c.name.ends_with("conv2"))
            .count(),
        7
    );
}
