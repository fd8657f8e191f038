//! Every WGSL kernel, exactly as the library compiles it (include files prepended, f32 and f16
//! variants, every override specialisation), parses and validates with naga (no device needed), fits
//! WebGPU's default limits (≤ 256 invocations, ≤ 8 storage buffers, ≤ 16 KiB workgroup memory) and
//! converts to SPIR-V. Every file in `shaders/` is compiled into the library and covered here.

use std::path::{Path, PathBuf};

use fidnet::gpu::conv::{self, Precision};
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn shader_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("shaders/ exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "wgsl"))
        .collect();
    files.sort();
    files
}

fn all_rust_sources(dir: &Path, out: &mut String) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            all_rust_sources(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push_str(&std::fs::read_to_string(&p).unwrap());
        }
    }
}

/// A kernel as compiled: (name, source, override constants).
type Kernel = (String, String, Vec<(&'static str, f64)>);

/// Every kernel as compiled.
fn kernels() -> Vec<Kernel> {
    let mut k = vec![];
    for ks in fidnet::gpu::projection::shader_sources() {
        k.push((ks.name.to_string(), ks.wgsl, ks.constants));
    }
    for p in [Precision::F32, Precision::F16] {
        for (kernel, stride) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
            k.push((
                format!("conv {p:?} {kernel}x{kernel}/{stride}"),
                conv::shader_source(p),
                conv::specialisation(kernel, stride).to_vec(),
            ));
        }
        for (name, src) in fidnet::gpu::layers::shader_sources(p) {
            k.push((format!("{name} {p:?}"), src, vec![]));
        }
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for name in ["nla.wgsl", "knn.wgsl"] {
        k.push((
            name.to_string(),
            std::fs::read_to_string(dir.join(name)).unwrap(),
            vec![],
        ));
    }
    k
}

fn validate(name: &str, src: &str, constants: &[(&str, f64)]) {
    let module = naga::front::wgsl::parse_str(src)
        .unwrap_or_else(|e| panic!("{name}: parse error\n{}", e.emit_to_string(src)));
    // Only what the kernel enables: f16 needs SHADER_FLOAT16, nothing else is assumed.
    let caps = if src.contains("enable f16;") {
        Capabilities::SHADER_FLOAT16
    } else {
        Capabilities::empty()
    };
    let info = Validator::new(ValidationFlags::all(), caps)
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: validation error\n{}", e.emit_to_string(src)));
    let mut pc = naga::back::PipelineConstants::default();
    for (k, v) in constants {
        pc.insert(k.to_string(), *v);
    }
    let (module, info) =
        naga::back::pipeline_constants::process_overrides(&module, &info, None, &pc)
            .unwrap_or_else(|e| panic!("{name}: overrides {constants:?}: {e}"));
    for ep in &module.entry_points {
        let [x, y, z] = ep.workgroup_size;
        assert!(
            x * y * z <= 256,
            "{name}:{} workgroup {x}×{y}×{z} > 256 invocations",
            ep.name
        );
    }
    let storage = module
        .global_variables
        .iter()
        .filter(|(_, g)| matches!(g.space, naga::AddressSpace::Storage { .. }))
        .count();
    assert!(storage <= 8, "{name}: {storage} storage buffers > 8");
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let wg_bytes: u32 = module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == naga::AddressSpace::WorkGroup)
        .map(|(_, g)| layouter[g.ty].size)
        .sum();
    assert!(
        wg_bytes <= 16384,
        "{name}: {wg_bytes} bytes of workgroup memory > 16 KiB"
    );
    naga::back::spv::write_vec(&module, &info, &naga::back::spv::Options::default(), None)
        .unwrap_or_else(|e| panic!("{name}: SPIR-V: {e}"));
    eprintln!(
        "{name}: ok ({} entry points, {storage} storage buffers, {wg_bytes} B workgroup memory)",
        module.entry_points.len()
    );
}

#[test]
fn every_kernel_validates_within_default_limits() {
    let kernels = kernels();
    for (name, src, constants) in &kernels {
        validate(name, src, constants);
    }
    // Every file is compiled into the library and part of some validated kernel.
    let mut src_text = String::new();
    all_rust_sources(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut src_text,
    );
    for path in shader_files() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            src_text.contains(&format!("shaders/{name}")),
            "{name} is not referenced from src/ (include_str!)"
        );
        let f16 = text.replace("alias ActVec = vec4<f32>;", "alias ActVec = vec4<f16>;");
        let covered = kernels
            .iter()
            .any(|(_, s, _)| s.contains(text.trim()) || s.contains(f16.trim()));
        assert!(covered, "{name} is not part of any validated kernel");
    }
}
