//! Every WGSL kernel, exactly as the library compiles it (imports resolved, generated prelude, f32
//! and f16 variants, every override specialisation), parses and validates with naga (no device
//! needed), fits WebGPU's default limits (≤ 256 invocations, ≤ 8 storage buffers, ≤ 16 KiB workgroup
//! memory) and converts to SPIR-V. Every file in `shaders/` is compiled into the library and covered
//! here. The interface is checked, not copied: every uniform and storage struct a kernel binds has
//! the member offsets and sizes of its Rust `#[repr(C)]` twin, and every binding its name.

use std::path::{Path, PathBuf};

use fidnet::gpu::conv::{self, Precision};
use fidnet::gpu::shader::kernels::{Kernel, WORKGROUP};
use fidnet::gpu::shader::twins::{host_twin, HostStruct};
use naga::valid::{Capabilities, ValidationFlags, Validator};

/// Every `.wgsl` file under `shaders/` (its subfolders included), by its path from there.
fn shader_files() -> Vec<(String, PathBuf)> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).expect("shaders/ exists") {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "wgsl") {
                out.push(path);
            }
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files = vec![];
    walk(&root, &mut files);
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let name = p
                .strip_prefix(&root)
                .unwrap()
                .to_string_lossy()
                .replace('\\', "/");
            (name, p)
        })
        .collect()
}

/// A kernel as compiled: (name, source, override constants).
type Compiled = (String, String, Vec<(&'static str, f64)>);

/// Every kernel as compiled: the library's closed set.
fn kernels() -> Vec<Compiled> {
    Kernel::all()
        .into_iter()
        .map(|k| (format!("{k:?}"), k.source(), k.constants()))
        .collect()
}

/// Only what the kernel enables or uses: f16 needs SHADER_FLOAT16, subgroup built-ins SUBGROUP,
/// cooperative matrices COOPERATIVE_MATRIX; nothing else is assumed.
fn capabilities(src: &str) -> Capabilities {
    let mut caps = Capabilities::empty();
    caps.set(Capabilities::SHADER_FLOAT16, src.contains("enable f16;"));
    caps.set(Capabilities::SUBGROUP, src.contains("@builtin(subgroup_"));
    caps.set(
        Capabilities::COOPERATIVE_MATRIX,
        src.contains("enable wgpu_cooperative_matrix;"),
    );
    caps
}

/// The module of `kernel` with its overrides applied.
fn specialised(kernel: Kernel) -> naga::Module {
    let src = kernel.source();
    let module = naga::front::wgsl::parse_str(&src).unwrap();
    let caps = capabilities(&src);
    let info = Validator::new(ValidationFlags::all(), caps)
        .validate(&module)
        .unwrap();
    let mut pc = naga::back::PipelineConstants::default();
    for (k, v) in kernel.constants() {
        pc.insert(k.to_string(), v);
    }
    naga::back::pipeline_constants::process_overrides(&module, &info, None, &pc)
        .unwrap()
        .0
        .into_owned()
}

/// Constants the host shares with a kernel are generated into its source once, with the host's value:
/// no shader file defines them itself.
#[test]
fn shared_constants_are_defined_once_by_the_host() {
    let mut seen = 0;
    for k in Kernel::all() {
        let src = k.source();
        for (name, value) in k.shared_constants() {
            let defs: Vec<&str> = src
                .lines()
                .filter(|l| l.trim_start().starts_with(&format!("const {name}:")))
                .collect();
            assert_eq!(
                defs,
                vec![format!("const {name}: u32 = {value}u;")],
                "{k:?}: {name}"
            );
            seen += 1;
        }
    }
    // conv (BM, BNB, WG, TM) ×64 (4 tiles), conv_subgroup (SG, SP, SNB, SQ) ×32 (4 subgroup sizes),
    // conv_winograd (WT, WNB) ×4, conv_winograd_reg (WRT, WRB) ×4,
    // conv_winograd_f16 (WT, WNB) ×2, conv_coop (CBM, CBN, CKS) ×24,
    // winograd_f4_input and _output (WM) ×4, fid_upsample_add (FID_SOURCES and two flags) ×2, knn,
    // project_points; and the four epilogue flags of each of the 134 conv-interface kernels; and the
    // training kernels': sgd's three flags, the two BatchNorm tile kernels' BN_TILE, the three
    // train-mode convolution kernels' (forward and gradients) GRAD_TILE and GRAD_STEP, the two Lovász
    // radix kernels' DIGITS.
    let train_constants = 3 + 2 + 4 * 2 + 2;
    let conv_kernels = Kernel::all().iter().filter(|k| k.is_conv()).count();
    assert_eq!(conv_kernels, 64 + 32 + 4 + 4 + 2 + 24 + 4);
    assert_eq!(
        seen,
        64 * 4
            + 32 * 4
            + 4 * 2
            + 4 * 2
            + 2 * 2
            + 24 * 3
            + 4
            + 2 * 3
            + 1
            + 1
            + conv_kernels * 4
            + train_constants
    );
    assert_eq!(
        conv::TILE_CHANNELS / 4,
        32,
        "BNB is the conv's 32 output channel blocks per tile"
    );
}

/// The host binds every kernel by name; the names are the WGSL's, at the WGSL's binding numbers.
#[test]
fn binding_names_match_the_wgsl() {
    for k in Kernel::all() {
        let module = naga::front::wgsl::parse_str(&k.source()).unwrap();
        let mut declared: Vec<(u32, String)> = module
            .global_variables
            .iter()
            .filter_map(|(_, g)| {
                let b = g.binding.as_ref()?;
                assert_eq!(b.group, 0, "{k:?}");
                Some((b.binding, g.name.clone().unwrap_or_default()))
            })
            .collect();
        declared.sort();
        let numbers: Vec<u32> = declared.iter().map(|d| d.0).collect();
        let names: Vec<&str> = declared.iter().map(|d| d.1.as_str()).collect();
        assert_eq!(names, k.bindings(), "{k:?}");
        assert_eq!(
            numbers,
            (0..names.len() as u32).collect::<Vec<_>>(),
            "{k:?}"
        );
    }
    let fid = Kernel::FidUpsampleAdd(Precision::F32);
    let sources = fid
        .bindings()
        .iter()
        .filter(|n| n.starts_with("src"))
        .count();
    assert_eq!(sources, fidnet::gpu::network::plan::FID_SOURCES);
}

/// Every entry point runs the invocations the host states (`WORKGROUP`, the conv tile's, or one
/// subgroup), which
/// its grids and loader roles assume.
#[test]
fn workgroup_sizes_match_the_host() {
    for k in Kernel::all() {
        let module = specialised(k);
        let ep = module
            .entry_points
            .iter()
            .find(|e| e.name == k.entry())
            .unwrap_or_else(|| panic!("{k:?}: no entry point {}", k.entry()));
        let [x, y, z] = ep.workgroup_size;
        assert_eq!(x * y * z, k.invocations(), "{k:?}");
        match k {
            // The direct tiles of 128 and 256 invocations.
            Kernel::Conv(c) if c.family.name() == "conv" => {}
            // One subgroup per workgroup: the lane index is the invocation index.
            Kernel::Conv(c) if c.family.name() == "conv_subgroup" => {
                assert_eq!(x, u32::from(c.params.subgroup), "{k:?}")
            }
            _ => assert_eq!(k.invocations(), WORKGROUP, "{k:?}"),
        }
    }
}

fn validate(name: &str, src: &str, constants: &[(&str, f64)]) {
    let module = naga::front::wgsl::parse_str(src)
        .unwrap_or_else(|e| panic!("{name}: parse error\n{}", e.emit_to_string(src)));
    let caps = capabilities(src);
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
    // Every file is compiled into the library (as it is on disk) and part of some validated kernel.
    for (name, path) in shader_files() {
        let text = std::fs::read_to_string(&path).unwrap();
        let compiled = fidnet::gpu::shader::kernels::shader_file(&name)
            .unwrap_or_else(|_| panic!("{name} is not compiled into the library"));
        assert_eq!(compiled, text, "{name}");
        // Composed verbatim (no text is rewritten).
        let covered = kernels.iter().any(|(_, s, _)| s.contains(text.trim()));
        assert!(covered, "{name} is not part of any validated kernel");
    }
}

/// One struct member as laid out: (name, offset, size).
type Member = (String, usize, usize);

/// The members of the naga struct type `ty`, with offsets and sizes as naga lays them out for WGSL's
/// host-shareable address spaces, and its size.
fn wgsl_members(
    module: &naga::Module,
    ty: naga::Handle<naga::Type>,
) -> Option<(Vec<Member>, usize)> {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let naga::TypeInner::Struct { members, span } = &module.types[ty].inner else {
        return None;
    };
    let mut out = vec![];
    for (i, m) in members.iter().enumerate() {
        // A member's size is up to the next member's offset (or the span) less its trailing padding:
        // its type's size.
        let size = layouter[m.ty].size as usize;
        let name = m.name.clone().unwrap_or_else(|| format!("#{i}"));
        out.push((name, m.offset as usize, size));
    }
    Some((out, *span as usize))
}

/// The struct type behind a binding's type (the struct itself, or the element of an array of them).
fn struct_of(
    module: &naga::Module,
    ty: naga::Handle<naga::Type>,
) -> Option<naga::Handle<naga::Type>> {
    match &module.types[ty].inner {
        naga::TypeInner::Struct { .. } => Some(ty),
        naga::TypeInner::Array { base, .. } => struct_of(module, *base),
        _ => None,
    }
}

/// Every WGSL struct type `ty` contains, itself first (nested struct members and array elements).
fn structs_within(
    module: &naga::Module,
    ty: naga::Handle<naga::Type>,
    out: &mut Vec<naga::Handle<naga::Type>>,
) {
    let Some(s) = struct_of(module, ty) else {
        return;
    };
    if out.contains(&s) {
        return;
    }
    out.push(s);
    if let naga::TypeInner::Struct { members, .. } = &module.types[s].inner {
        for m in members {
            structs_within(module, m.ty, out);
        }
    }
}

/// Compares one WGSL struct with its host twin; returns the differences.
fn compare_layout(
    kernel: &Kernel,
    wgsl: &str,
    members: &[Member],
    span: usize,
    host: &HostStruct,
) -> Vec<String> {
    let mut errors = vec![];
    let what = format!("{kernel:?}: WGSL struct {wgsl} vs Rust {}", host.name);
    if span != host.size {
        errors.push(format!(
            "{what}: size {span} (WGSL) vs {} (Rust)",
            host.size
        ));
    }
    if members.len() != host.members.len() {
        errors.push(format!(
            "{what}: {} members (WGSL) vs {} (Rust)",
            members.len(),
            host.members.len()
        ));
    }
    for (name, offset, size) in members {
        match host.members.iter().find(|m| m.name == name) {
            None => errors.push(format!("{what}: member {name} has no Rust twin")),
            Some(m) if (m.offset, m.size) != (*offset, *size) => errors.push(format!(
                "{what}: member {name} at offset {offset} size {size} (WGSL) vs offset {} size {} (Rust)",
                m.offset, m.size
            )),
            Some(_) => {}
        }
    }
    errors
}

/// The interface is checked, not copied: every struct a kernel binds in a uniform or storage buffer
/// (and every struct inside one) has a Rust `#[repr(C)]` twin with the same size and, member by
/// member and by name, the same offsets and sizes (`offset_of!` against naga's layout); structs the
/// shader keeps to itself (atomics, per-invocation state) are the ones with no binding.
#[test]
fn host_structs_match_the_wgsl_layout() {
    let mut errors = vec![];
    let mut compared = std::collections::BTreeSet::new();
    for k in Kernel::all() {
        let module = naga::front::wgsl::parse_str(&k.source()).unwrap();
        for (_, g) in module.global_variables.iter() {
            let host_shared = matches!(
                g.space,
                naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. }
            );
            if !host_shared || g.binding.is_none() {
                continue;
            }
            let mut structs = vec![];
            structs_within(&module, g.ty, &mut structs);
            for s in structs {
                let name = module.types[s].name.clone().unwrap_or_default();
                let Some(host) = host_twin(&k, &name) else {
                    errors.push(format!(
                        "{k:?}: binding {} holds struct {name}, which has no Rust twin",
                        g.name.clone().unwrap_or_default()
                    ));
                    continue;
                };
                let (members, span) = wgsl_members(&module, s).unwrap();
                errors.extend(compare_layout(&k, &name, &members, span, &host));
                compared.insert((host.name, name));
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    eprintln!("compared: {compared:?}");
    // conv Params, the four layer kernels' Params (+ FID Source), NLA, KNN, projection Params; the
    // training kernels' twelve Params (Lovász's and the softmax backward's the last two), BatchNorm's
    // ChannelStats, TileMoments and GradSums, and the hardest-pixel selection's SelectState.
    assert_eq!(compared.len(), 9 + 16, "{compared:?}");
}
