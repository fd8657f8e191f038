//! The default rule (`fidnet::gpu::default_variant`) against the tuner: for each adapter class
//! measured, the rule's choice on every layer shape of the released network equals the variant
//! `fidnet tune` chose in the committed tables (`docs/measurements/default-rule/`), built from the
//! adapter's description so it runs without a GPU; a GPU test checks that the description is what
//! the adapter at hand reports.

mod common;

use fidnet::gpu::{default_variant, AdapterTraits, ConvShape, ConvVariant, GpuContext, Precision};

/// lavapipe (Mesa 22.3.6, LLVM 15) as wgpu describes it: a CPU device with subgroups of a fixed
/// 8 lanes and `SHADER_F16`, no cooperative matrices.
fn lavapipe() -> AdapterTraits {
    AdapterTraits {
        device_type: wgpu::DeviceType::Cpu,
        subgroup: Some(8),
        shader_f16: true,
        coop: false,
    }
}

/// SwiftShader (Chromium's, Subzero) as wgpu describes it.
fn swiftshader() -> AdapterTraits {
    AdapterTraits {
        device_type: wgpu::DeviceType::Cpu,
        subgroup: None,
        shader_f16: false,
        coop: false,
    }
}

/// A discrete GPU with subgroups of 32, f16 and cooperative matrices (an NVIDIA card under Vulkan).
fn discrete_with_coop() -> AdapterTraits {
    AdapterTraits::describe(
        wgpu::DeviceType::DiscreteGpu,
        wgpu::Features::SUBGROUP
            | wgpu::Features::SHADER_F16
            | wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX,
        (32, 32),
        &[wgpu::CooperativeMatrixProperties {
            m_size: 16,
            n_size: 16,
            k_size: 16,
            ab_type: wgpu::CooperativeScalarType::F16,
            cr_type: wgpu::CooperativeScalarType::F32,
            saturating_accumulation: false,
        }],
    )
}

/// One tune-cache line's shape key (`k3s1 512>128 64x512 f32`) as a shape and precision.
fn parse_key(key: &str) -> (ConvShape, Precision) {
    let f: Vec<&str> = key.split(' ').collect();
    let num = |s: &str| -> usize { s.parse().unwrap_or_else(|_| panic!("bad number in {key}")) };
    let (k, s) = f[0][1..].split_once('s').unwrap();
    let (cin, cout) = f[1].split_once('>').unwrap();
    let (h, w) = f[2].split_once('x').unwrap();
    let precision = match f[3] {
        "f32" => Precision::F32,
        "f16" => Precision::F16,
        p => panic!("bad precision {p} in {key}"),
    };
    let shape = ConvShape {
        cin: num(cin),
        cout: num(cout),
        kernel: num(k),
        stride: num(s),
        in_h: num(h),
        in_w: num(w),
    };
    (shape, precision)
}

/// `(shape key, shape, precision, variant)` of every line of a committed tune table.
fn tuned_choices(table: &str) -> Vec<(String, ConvShape, Precision, ConvVariant)> {
    let path = common::repo_path(&format!("docs/measurements/default-rule/{table}"));
    let text = std::fs::read_to_string(&path).unwrap();
    let rows: Vec<_> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            let (shape, precision) = parse_key(f[1]);
            let variant = ConvVariant::from_name(f[2]).unwrap();
            (f[1].to_string(), shape, precision, variant)
        })
        .collect();
    assert!(
        rows.len() >= 20,
        "{} holds {} shapes",
        path.display(),
        rows.len()
    );
    rows
}

/// The rule's choice equals the tuner's on every shape of `table` on an adapter of `traits`.
fn rule_matches_table(traits: &AdapterTraits, table: &str) {
    let differ: Vec<String> = tuned_choices(table)
        .into_iter()
        .filter(|(_, shape, p, tuned)| default_variant(traits, shape, *p) != *tuned)
        .map(|(key, shape, p, tuned)| {
            let rule = default_variant(traits, &shape, p);
            format!("{key}: rule {rule:?}, tuned {tuned:?}")
        })
        .collect();
    assert!(differ.is_empty(), "{table}:\n{}", differ.join("\n"));
}

fn lavapipe_gets_the_tuners_choice_at_64x512() {
    rule_matches_table(&lavapipe(), "tune_lavapipe_64x512.tsv");
}

fn lavapipe_gets_the_tuners_choice_at_64x2048() {
    rule_matches_table(&lavapipe(), "tune_lavapipe_64x2048.tsv");
}

fn swiftshader_gets_the_tuners_choice_at_64x512() {
    rule_matches_table(&swiftshader(), "tune_swiftshader_64x512.tsv");
}

/// Every variant the rule names computes the shape and runs on the class it names it for (so the
/// fallback to `direct-128x128` in the planner never hides a wrong rule).
fn every_choice_computes_its_shape() {
    let classes = [lavapipe(), swiftshader(), discrete_with_coop()];
    for (_, shape, _, _) in tuned_choices("tune_lavapipe_64x512.tsv") {
        for traits in &classes {
            for p in [Precision::F32, Precision::F16] {
                let v = default_variant(traits, &shape, p);
                assert!(v.computes(&shape, p), "{v:?} does not compute {shape:?}");
                let needs_subgroup =
                    [ConvVariant::Subgroup, ConvVariant::WinogradF4Subgroup].contains(&v);
                assert!(
                    !needs_subgroup || traits.subgroup.is_some(),
                    "{v:?} on {traits:?}"
                );
                assert!(v != ConvVariant::Coop || traits.coop, "{v:?} on {traits:?}");
            }
        }
    }
}

/// A discrete GPU with cooperative matrices: `coop-64x64` for f16 activations, `direct-128x128`
/// for f32 (no GPU table yet: the rule this replaced).
fn a_discrete_gpu_keeps_tensor_cores_for_f16_and_the_direct_tile_for_f32() {
    let gpu = discrete_with_coop();
    assert!(gpu.coop && gpu.subgroup == Some(32));
    for (_, shape, _, _) in tuned_choices("tune_lavapipe_64x512.tsv") {
        assert_eq!(
            default_variant(&gpu, &shape, Precision::F16),
            ConvVariant::Coop
        );
        assert_eq!(
            default_variant(&gpu, &shape, Precision::F32),
            ConvVariant::Direct
        );
    }
}

/// The adapter at hand reports the description its class is pinned with above.
fn the_adapter_matches_its_class_description(ctx: &GpuContext) {
    let name = ctx.adapter_info.as_ref().map_or("", |i| i.name.as_str());
    let class = if name.contains("llvmpipe") {
        lavapipe()
    } else if name.contains("SwiftShader") {
        swiftshader()
    } else {
        eprintln!("{}: no class description pinned here", ctx.describe());
        return;
    };
    assert_eq!(AdapterTraits::of(ctx), class, "{}", ctx.describe());
}

test_main!(
    cpu: [
        lavapipe_gets_the_tuners_choice_at_64x512,
        lavapipe_gets_the_tuners_choice_at_64x2048,
        swiftshader_gets_the_tuners_choice_at_64x512,
        every_choice_computes_its_shape,
        a_discrete_gpu_keeps_tensor_cores_for_f16_and_the_direct_tile_for_f32,
    ],
    gpu: [
        the_adapter_matches_its_class_description,
    ],
);
