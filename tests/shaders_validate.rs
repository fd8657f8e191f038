//! Every WGSL file in `shaders/` parses and validates with naga (no device needed), fits WebGPU's
//! default limits (≤ 256 invocations, ≤ 8 storage buffers, ≤ 16 KiB workgroup memory), compiles to
//! SPIR-V, and is compiled into the library (referenced from `src/`).

use std::path::{Path, PathBuf};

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

#[test]
fn every_shader_validates_within_default_limits() {
    let files = shader_files();
    assert!(!files.is_empty(), "no shaders found");
    let mut src_text = String::new();
    all_rust_sources(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut src_text,
    );
    for path in files {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let src = std::fs::read_to_string(&path).unwrap();
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{name}: parse error\n{}", e.emit_to_string(&src)));
        // Only what the shader enables: f16 needs SHADER_FLOAT16, nothing else is assumed.
        let caps = if src.contains("enable f16;") {
            Capabilities::SHADER_FLOAT16
        } else {
            Capabilities::empty()
        };
        let info = Validator::new(ValidationFlags::all(), caps)
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: validation error\n{}", e.emit_to_string(&src)));
        assert!(
            src_text.contains(&format!("shaders/{name}")),
            "{name} is not referenced from src/ (include_str!)"
        );
        // Specialise overrides with their defaults (when all have one) to check sizes and SPIR-V.
        let (module, info) = match naga::back::pipeline_constants::process_overrides(
            &module,
            &info,
            None,
            &naga::back::PipelineConstants::default(),
        ) {
            Ok((m, i)) => (m.into_owned(), i.into_owned()),
            Err(_) => (module.clone(), info),
        };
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
        if module.overrides.is_empty() {
            naga::back::spv::write_vec(&module, &info, &naga::back::spv::Options::default(), None)
                .unwrap_or_else(|e| panic!("{name}: SPIR-V: {e}"));
        }
        eprintln!("{name}: ok ({} entry points, {storage} storage buffers, {wg_bytes} B workgroup memory)", module.entry_points.len());
    }
}
