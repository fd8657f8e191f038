//! Kernel choice by measurement for the fast CPU executor, cached per CPU model and vector path.
//!
//! A 3×3 stride-1 layer has several exact alternatives: Winograd F(4×4) or F(6×6) with different
//! runs of tiles per task, or F(2×2). Which is fastest depends on the CPU: forced onto AVX2 + FMA
//! on a Zen 5, F(6×6) beat F(4×4) by 5–14 % on the released 3×3 layers, while on AVX-512 F(4×4)
//! won (`cargo bench --bench cpu_kernels`). [`tune`] times the candidates of every 3×3 stride-1
//! shape of a model at a frame size and keeps the fastest; the choices are stored in a
//! [`TuneFile`] under [`cpu_key`] (the CPU model, the vector path, the precision and the version
//! of these kernels), so a CPU of another model, or another path on the same one, starts from the
//! defaults. Every candidate is covered by the fast-vs-reference label tests (`tests/cpu_fast.rs`).

use std::collections::HashMap;
use std::time::Instant;

use crate::cpu::fast::bf16::Bf16Kernel;
use crate::cpu::fast::layers::WinoKind;
use crate::cpu::fast::simd;
use crate::cpu::fast::{FastOptions, SingleLayer};
use crate::cpu::FeatureMap;
use crate::error::Result;
use crate::io::tune_file::TuneFile;
use crate::model::Model;

/// Version of the fast CPU kernels the cached times belong to: bump it when a kernel changes
/// enough that old measurements no longer tell the fastest.
pub const CPU_KERNEL_VERSION: u32 = 1;

/// File name of the CPU tune cache in the cache directory (`io::tune_file::cache_path`).
pub const CPU_CACHE_NAME: &str = "cpu-tune.tsv";

/// How one 3×3 stride-1 layer runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WinoChoice {
    /// The Winograd variant.
    pub kind: WinoKind,
    /// Tiles per task.
    pub tiles: usize,
}

/// What [`tune`] times for each 3×3 stride-1 shape (im2col is left out: 2–3× slower than any
/// Winograd on every shape and path measured).
pub const CANDIDATES: [WinoChoice; 6] = [
    WinoChoice {
        kind: WinoKind::F4,
        tiles: 24,
    },
    WinoChoice {
        kind: WinoKind::F4,
        tiles: 48,
    },
    WinoChoice {
        kind: WinoKind::F4,
        tiles: 96,
    },
    WinoChoice {
        kind: WinoKind::F6,
        tiles: 24,
    },
    WinoChoice {
        kind: WinoKind::F6,
        tiles: 48,
    },
    WinoChoice {
        kind: WinoKind::F2,
        tiles: 48,
    },
];

impl WinoChoice {
    /// `f4x48` and the like.
    pub fn name(self) -> String {
        let k = match self.kind {
            WinoKind::F2 => "f2",
            WinoKind::F4 => "f4",
            WinoKind::F6 => "f6",
        };
        format!("{k}x{}", self.tiles)
    }

    /// The choice named `s` by [`WinoChoice::name`], if it is one of [`CANDIDATES`].
    pub fn parse(s: &str) -> Option<WinoChoice> {
        CANDIDATES.into_iter().find(|c| c.name() == s)
    }

    /// What `options` runs without a tuned choice.
    pub fn default_of(options: &FastOptions) -> Option<WinoChoice> {
        options.winograd.map(|kind| WinoChoice {
            kind,
            tiles: options.wino_tiles,
        })
    }
}

/// The CPU's model as `/proc/cpuinfo` names it, with its family and model numbers, e.g. `AMD EPYC
/// (family 26 model 2)`; `unknown CPU` where there is no such file.
pub fn cpu_model() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.split(':').next().map(str::trim) == Some(name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    match (field("model name"), field("cpu family"), field("model")) {
        (Some(name), Some(f), Some(m)) => format!("{name} (family {f} model {m})"),
        (Some(name), ..) => name,
        _ => "unknown CPU".into(),
    }
}

/// The cache key of this CPU running `options`: model, vector path, precision, kernel version.
pub fn cpu_key(options: &FastOptions) -> String {
    let precision = options.bf16.map_or("f32".to_string(), |k: Bf16Kernel| {
        format!("bf16 {}", k.name())
    });
    format!(
        "{} | {} | {precision} | cpu kernels v{CPU_KERNEL_VERSION}",
        cpu_model(),
        simd::level().name()
    )
}

/// The key of a 3×3 stride-1 layer with `cin → cout` channels over an `h × w` input.
pub fn shape_key(cin: usize, cout: usize, (h, w): (usize, usize)) -> String {
    format!("k3s1 {cin}>{cout} {h}x{w}")
}

/// The tuned choices the fast executor follows, and the frame size they were keyed at.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CpuTuning {
    /// Choice per [`shape_key`].
    pub choices: HashMap<String, WinoChoice>,
    /// Input rows and columns of the frame the shapes were keyed for.
    pub frame: (usize, usize),
}

impl CpuTuning {
    /// The choices `file` holds under `key` for a frame of `frame` (names this build does not
    /// know, e.g. from a newer fidnet, are left out).
    pub fn from_file(file: &TuneFile, key: &str, frame: (usize, usize)) -> CpuTuning {
        let choices = file
            .choices(key)
            .filter_map(|(shape, c)| Some((shape.to_string(), WinoChoice::parse(c)?)))
            .collect();
        CpuTuning { choices, frame }
    }

    /// The choice for layer `i` of `model`, if it is a tuned 3×3 stride-1 layer.
    pub fn choose(&self, model: &Model, i: usize) -> Option<WinoChoice> {
        let key = layer_key(model, i, self.frame)?;
        self.choices.get(&key).copied()
    }
}

/// [`shape_key`] of layer `i` at `frame`, if it is a single-input 3×3 stride-1 layer.
pub fn layer_key(model: &Model, i: usize, frame: (usize, usize)) -> Option<String> {
    let c = &model.net.convs[i];
    if c.kernel != 3 || c.stride != 1 || c.inputs.len() != 1 {
        return None;
    }
    let size = model.net.shapes(frame.0, frame.1)[c.inputs[0]];
    Some(shape_key(c.cin, c.cout, size))
}

/// The measurements of one shape.
#[derive(Clone, Debug)]
pub struct CpuShapeResult {
    /// Its [`shape_key`].
    pub shape: String,
    /// The layers of that shape (indices into `Network::convs`).
    pub layers: Vec<usize>,
    /// Best wall milliseconds of the layer alone, per candidate.
    pub times: Vec<(WinoChoice, f64)>,
    /// The fastest.
    pub chosen: WinoChoice,
}

/// Times every candidate of every distinct 3×3 stride-1 shape of `model` at `frame` (all threads,
/// the layer alone, best of `reps`) and picks the fastest of each; `progress` sees each result.
pub fn tune(
    model: &Model,
    frame: (usize, usize),
    options: FastOptions,
    reps: usize,
    mut progress: impl FnMut(&CpuShapeResult),
) -> Result<Vec<CpuShapeResult>> {
    let mut shapes: Vec<(String, Vec<usize>)> = vec![];
    for i in 0..model.net.convs.len() {
        let Some(key) = layer_key(model, i, frame) else {
            continue;
        };
        match shapes.iter_mut().find(|(k, _)| *k == key) {
            Some((_, layers)) => layers.push(i),
            None => shapes.push((key, vec![i])),
        }
    }
    let mut out = vec![];
    for (shape, layers) in shapes {
        let times = time_candidates(model, layers[0], frame, options, reps)?;
        let chosen = times
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|t| t.0)
            .unwrap_or(CANDIDATES[1]);
        let r = CpuShapeResult {
            shape,
            layers,
            times,
            chosen,
        };
        progress(&r);
        out.push(r);
    }
    Ok(out)
}

/// Best wall milliseconds of layer `i` alone under each candidate, on seeded noise.
fn time_candidates(
    model: &Model,
    i: usize,
    frame: (usize, usize),
    options: FastOptions,
    reps: usize,
) -> Result<Vec<(WinoChoice, f64)>> {
    let c = &model.net.convs[i];
    let (h, w) = model.net.shapes(frame.0, frame.1)[c.inputs[0]];
    let map = |channels: usize, seed: usize| FeatureMap {
        channels,
        height: h,
        width: w,
        data: (0..channels * h * w)
            .map(|j| ((j * 7919 + seed) % 1000) as f32 / 500.0 - 1.0)
            .collect(),
    };
    let x = map(c.cin, 1);
    let residual = c.residual.map(|_| map(c.cout, 2));
    let start = Instant::now();
    let clock = || start.elapsed().as_secs_f64() * 1e3;
    let mut times = vec![];
    for choice in CANDIDATES {
        let opts = FastOptions {
            winograd: Some(choice.kind),
            wino_tiles: choice.tiles,
            ..options
        };
        let layer = SingleLayer::new(model, i, opts)?;
        times.push((choice, layer.time(&[&x], residual.as_ref(), reps, clock)));
    }
    Ok(times)
}

/// Stores `results` under `key` in `file`.
pub fn record(file: &mut TuneFile, key: &str, results: &[CpuShapeResult]) {
    for r in results {
        let ms = r
            .times
            .iter()
            .find(|t| t.0 == r.chosen)
            .map_or(0.0, |t| t.1);
        file.set(key, &r.shape, &r.chosen.name(), ms);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_candidate_names_itself_and_unknown_names_are_none() {
        for c in CANDIDATES {
            assert_eq!(WinoChoice::parse(&c.name()), Some(c));
        }
        assert_eq!(WinoChoice::parse("f4x49"), None);
        assert_eq!(WinoChoice::parse("direct"), None);
    }

    #[test]
    fn the_default_options_are_a_candidate() {
        let d = WinoChoice::default_of(&FastOptions::default()).unwrap();
        assert!(CANDIDATES.contains(&d), "{d:?}");
    }
}
