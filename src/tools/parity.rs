//! The GPU-vs-CPU parity rule (`fidnet verify`, and any embedding that checks a GPU against the
//! CPU reference): a stage passes when `max |gpu − cpu| ≤ tol · (1 + max |cpu|)`, and the labels must
//! agree wherever the CPU's top-2 logit margin exceeds `4 · tol · (1 + max |logit|)`.

use crate::cpu::FeatureMap;
use crate::error::{Error, Result};
use crate::gpu::conv::Precision;

/// The documented tolerance for GPU activations of `precision` (f16 shares the cooperative-matrix
/// conv's self-check tolerance).
pub fn tolerance(precision: Precision) -> f32 {
    match precision {
        Precision::F32 => 1e-4,
        Precision::F16 => crate::gpu::conv::algo::coop::F16_TOLERANCE,
    }
}

/// One stage compared.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageDiff {
    /// `max |gpu − cpu|`.
    pub max_abs: f32,
    /// `max |gpu − cpu| / max(|cpu|, 1e-3)`.
    pub max_rel: f32,
    /// `max |cpu|`.
    pub max_ref: f32,
    /// Within `tol · (1 + max |cpu|)`.
    pub ok: bool,
}

/// Compares a GPU stage with the CPU's; values of different lengths are an error, not a pass.
pub fn compare_stage(what: &str, gpu: &[f32], cpu: &[f32], tol: f32) -> Result<StageDiff> {
    if gpu.len() != cpu.len() {
        return Err(Error::shape(
            format!("{what}: GPU values"),
            cpu.len().to_string(),
            gpu.len(),
        ));
    }
    let (mut e, mut m, mut rel) = (0.0f32, 0.0f32, 0.0f32);
    let mut nan = false;
    for (g, c) in gpu.iter().zip(cpu) {
        let d = (g - c).abs();
        nan |= d.is_nan();
        e = e.max(d);
        m = m.max(c.abs());
        rel = rel.max(d / c.abs().max(1e-3));
    }
    Ok(StageDiff {
        max_abs: e,
        max_rel: rel,
        max_ref: m,
        ok: !nan && e <= tol * (1.0 + m),
    })
}

/// The pixel labels compared.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LabelAgreement {
    /// Pixels whose labels agree.
    pub agree: usize,
    /// Pixels.
    pub total: usize,
    /// Pixels where the CPU's top-2 margin is decisive.
    pub decisive: usize,
    /// Of those, pixels whose labels agree.
    pub decisive_agree: usize,
}

impl LabelAgreement {
    /// Every decisive pixel agrees.
    pub fn ok(&self) -> bool {
        self.decisive == self.decisive_agree
    }
}

/// Compares the GPU's pixel labels with the CPU's (`cpu_labels`, from `cpu_logits`); lengths that
/// differ from the logits' pixel count are an error.
pub fn compare_labels(
    gpu_labels: &[u32],
    cpu_logits: &FeatureMap,
    cpu_labels: &[u32],
    tol: f32,
) -> Result<LabelAgreement> {
    let npix = cpu_logits.height * cpu_logits.width;
    for (what, len) in [
        ("GPU labels", gpu_labels.len()),
        ("CPU labels", cpu_labels.len()),
    ] {
        if len != npix {
            return Err(Error::shape(what, npix.to_string(), len));
        }
    }
    let lg = cpu_logits;
    let lmax = lg.data.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let mut out = LabelAgreement {
        agree: 0,
        total: npix,
        decisive: 0,
        decisive_agree: 0,
    };
    for (p, (&g, &c)) in gpu_labels.iter().zip(cpu_labels).enumerate() {
        let (mut b1, mut b2) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
        for k in 0..lg.channels {
            let v = lg.data[k * npix + p];
            if v > b1 {
                b2 = b1;
                b1 = v;
            } else if v > b2 {
                b2 = v;
            }
        }
        let same = g == c;
        out.agree += same as usize;
        if b1 - b2 > 4.0 * tol * (1.0 + lmax) {
            out.decisive += 1;
            out.decisive_agree += same as usize;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_passes_within_the_tolerance_only() {
        let cpu = [1.0, -2.0, 0.5];
        assert!(
            compare_stage("s", &[1.0, -2.0, 0.5], &cpu, 1e-4)
                .unwrap()
                .ok
        );
        // tol · (1 + 2) = 3e-4: 2e-4 passes, 4e-4 fails.
        assert!(
            compare_stage("s", &[1.0002, -2.0, 0.5], &cpu, 1e-4)
                .unwrap()
                .ok
        );
        assert!(
            !compare_stage("s", &[1.0004, -2.0, 0.5], &cpu, 1e-4)
                .unwrap()
                .ok
        );
        assert!(
            !compare_stage("s", &[f32::NAN, -2.0, 0.5], &cpu, 1e-4)
                .unwrap()
                .ok
        );
        assert!(compare_stage("s", &[1.0, -2.0], &cpu, 1e-4).is_err());
    }

    #[test]
    fn labels_must_agree_where_the_margin_is_decisive() {
        // 2 classes × 3 pixels: margins 1.0, 0.0 (tie), 3.0.
        let logits = FeatureMap {
            channels: 2,
            height: 1,
            width: 3,
            data: vec![1.0, 0.5, 3.0, 0.0, 0.5, 0.0],
        };
        let cpu = [0, 0, 0];
        let a = compare_labels(&[0, 1, 0], &logits, &cpu, 1e-4).unwrap();
        assert_eq!((a.agree, a.decisive, a.decisive_agree), (2, 2, 2));
        assert!(a.ok());
        assert!(!compare_labels(&[1, 0, 0], &logits, &cpu, 1e-4)
            .unwrap()
            .ok());
        assert!(compare_labels(&[0, 0], &logits, &cpu, 1e-4).is_err());
    }
}
