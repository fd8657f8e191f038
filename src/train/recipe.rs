//! The training recipe: how long, in what batches, with which optimizer and learning rate, and
//! the data's augmentation and order. [`Recipe::authors`] is what the authors' code does
//! (`semantic_main.py`, `docs/reference.md` §8): batch 2, 26 epochs, AdamW (β 0.9/0.999, ε 1e-8,
//! weight decay 0.005) with their hand-set rate per pair of epochs, their loss
//! ([`LossRecipe::authors`]), flips and roll, shuffled; [`Recipe::paper`] swaps in the paper's
//! one-cycle rate (peak 2e-3) over 30 epochs.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::train::data::{Augment, Shuffle};
use crate::train::loss::LossRecipe;
use crate::train::network::NetworkGrads;
use crate::train::optim::{AdamState, AdamW, Sgd};
use crate::train::params::LayerParams;

/// The authors' learning rate of epochs `2k` and `2k + 1` (their "policy 1", `epoch // 2`); later
/// epochs keep the last.
pub const AUTHORS_LR: [f64; 13] = [
    4e-4, 8e-4, 1.2e-3, 1.6e-3, 2e-3, 1.6e-3, 1.2e-3, 8e-4, 1.2e-3, 6e-4, 8e-4, 4e-4, 2e-4,
];
/// The authors' epochs (0–25).
pub const AUTHORS_EPOCHS: u64 = 26;
/// The authors' batch.
pub const AUTHORS_BATCH: usize = 2;
/// The authors' AdamW weight decay.
pub const AUTHORS_WEIGHT_DECAY: f64 = 0.005;
/// The paper's one-cycle peak rate.
pub const ONE_CYCLE_PEAK: f64 = 2e-3;
/// The paper's epochs.
pub const PAPER_EPOCHS: u64 = 30;
/// `torch.optim.lr_scheduler.OneCycleLR`'s defaults: the share of steps rising to the peak, the
/// peak over the start, the start over the end.
const ONE_CYCLE_RISE: f64 = 0.3;
const ONE_CYCLE_DIV: f64 = 25.0;
const ONE_CYCLE_FINAL_DIV: f64 = 1e4;

/// How long a run is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Length {
    /// Whole epochs (each visits every scan once).
    Epochs(u64),
    /// Optimizer steps (the last epoch may be cut short).
    Steps(u64),
}

/// The learning rate over the run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    /// [`AUTHORS_LR`], per pair of epochs.
    Authors,
    /// PyTorch's `OneCycleLR` (cosine, 30 % rising, start peak/25, end start/1e4) per step.
    OneCycle {
        /// The peak rate.
        peak: f64,
    },
    /// One rate throughout.
    Constant {
        /// The rate.
        lr: f64,
    },
}

/// The optimizer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// AdamW, β 0.9/0.999, ε 1e-8, decoupled weight decay.
    AdamW,
    /// Plain SGD (no momentum), weight decay added to the gradient.
    Sgd,
}

/// Everything a run's steps depend on besides the data and the starting weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    /// Epochs or steps.
    pub length: Length,
    /// Scans per step (the last batch of an epoch may be smaller).
    pub batch: usize,
    /// The optimizer.
    pub optimizer: OptimizerKind,
    /// The learning rate.
    pub schedule: Schedule,
    /// Weight decay (AdamW's decoupled, SGD's L2).
    pub weight_decay: f64,
    /// The augmentation.
    pub augment: Augment,
    /// The order of the scans.
    pub shuffle: Shuffle,
    /// Train on a random window of this many columns of each (rolled) image instead of all of
    /// it: a smaller step for a CPU budget, as the demo model's recipe does.
    #[serde(default)]
    pub crop_width: Option<usize>,
    /// The seed of the order, the augmentation and a fresh model's weights.
    pub seed: u64,
}

/// A run's steps: how many per epoch and in all.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    /// Scans in the training set.
    pub scans: usize,
    /// Scans per step.
    pub batch: usize,
    /// `⌈scans / batch⌉`.
    pub steps_per_epoch: u64,
    /// Steps of the whole run.
    pub total_steps: u64,
}

impl Plan {
    /// The epoch (0-based) of step `step` (0-based) and the step's place in it.
    pub fn position(&self, step: u64) -> (u64, u64) {
        (step / self.steps_per_epoch, step % self.steps_per_epoch)
    }

    /// Epochs the run touches (the last possibly in part).
    pub fn epochs(&self) -> u64 {
        self.total_steps.div_ceil(self.steps_per_epoch)
    }

    /// Whether `done` steps end an epoch or the run.
    pub fn ends_epoch(&self, done: u64) -> bool {
        done.is_multiple_of(self.steps_per_epoch) || done == self.total_steps
    }

    /// The positions in the epoch's order of the scans of step `index` of that epoch.
    pub fn batch_span(&self, index: u64) -> std::ops::Range<usize> {
        let start = index as usize * self.batch;
        start..(start + self.batch).min(self.scans)
    }
}

impl Recipe {
    /// What the authors' code does.
    pub fn authors() -> Recipe {
        Recipe {
            length: Length::Epochs(AUTHORS_EPOCHS),
            batch: AUTHORS_BATCH,
            optimizer: OptimizerKind::AdamW,
            schedule: Schedule::Authors,
            weight_decay: AUTHORS_WEIGHT_DECAY,
            augment: Augment::Authors,
            shuffle: Shuffle::On,
            crop_width: None,
            seed: 0,
        }
    }

    /// The authors' recipe with the paper's one-cycle rate over its 30 epochs.
    pub fn paper() -> Recipe {
        Recipe {
            length: Length::Epochs(PAPER_EPOCHS),
            schedule: Schedule::OneCycle {
                peak: ONE_CYCLE_PEAK,
            },
            ..Recipe::authors()
        }
    }

    /// The loss (the authors', whatever the rest of the recipe).
    pub fn loss(&self) -> LossRecipe {
        LossRecipe::authors()
    }

    /// Refuses settings no run can follow, naming the flag.
    pub fn validate(&self, width: usize) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidSetting(m));
        match self.length {
            Length::Epochs(0) => return bad("--epochs must be at least 1".into()),
            Length::Steps(0) => return bad("--steps must be at least 1".into()),
            _ => {}
        }
        if self.batch == 0 {
            return bad("--batch must be at least 1".into());
        }
        let rate = |v: f64| v.is_finite() && v >= 0.0;
        match self.schedule {
            Schedule::OneCycle { peak } if !rate(peak) => {
                return bad(format!("the one-cycle peak {peak} is not a rate"))
            }
            Schedule::Constant { lr } if !rate(lr) => {
                return bad(format!("--lr {lr} must be finite and at least 0"))
            }
            _ => {}
        }
        if !rate(self.weight_decay) {
            return bad(format!(
                "--weight-decay {} must be finite and at least 0",
                self.weight_decay
            ));
        }
        if let Some(crop) = self.crop_width {
            if crop == 0 || crop > width {
                return bad(format!(
                    "--crop-width {crop} must be between 1 and the image width {width}"
                ));
            }
        }
        self.augment.check_width(width)
    }

    /// The steps of a run over `scans` scans.
    pub fn plan(&self, scans: usize) -> Plan {
        let steps_per_epoch = scans.div_ceil(self.batch.max(1)).max(1) as u64;
        let total_steps = match self.length {
            Length::Epochs(e) => e * steps_per_epoch,
            Length::Steps(s) => s,
        };
        Plan {
            scans,
            batch: self.batch,
            steps_per_epoch,
            total_steps,
        }
    }

    /// The learning rate of step `step` (0-based) of `plan`.
    pub fn learning_rate(&self, plan: &Plan, step: u64) -> f64 {
        match self.schedule {
            Schedule::Authors => {
                let (epoch, _) = plan.position(step);
                AUTHORS_LR[((epoch / 2) as usize).min(AUTHORS_LR.len() - 1)]
            }
            Schedule::OneCycle { peak } => one_cycle(peak, plan.total_steps, step),
            Schedule::Constant { lr } => lr,
        }
    }
}

/// `OneCycleLR`'s rate at `step` of `total` (two phases, cosine annealing).
fn one_cycle(peak: f64, total: u64, step: u64) -> f64 {
    let start = peak / ONE_CYCLE_DIV;
    let end = start / ONE_CYCLE_FINAL_DIV;
    let rise_end = ONE_CYCLE_RISE * total as f64 - 1.0;
    let last = total as f64 - 1.0;
    let cos = |from: f64, to: f64, pct: f64| {
        to + (from - to) / 2.0 * ((std::f64::consts::PI * pct).cos() + 1.0)
    };
    let t = step as f64;
    if t <= rise_end {
        cos(start, peak, if rise_end > 0.0 { t / rise_end } else { 1.0 })
    } else {
        let span = last - rise_end;
        cos(
            peak,
            end,
            if span > 0.0 {
                (t - rise_end) / span
            } else {
                1.0
            },
        )
    }
}

/// The optimizer's state: AdamW's moments, or nothing for plain SGD; one entry per trainable
/// tensor in [`LayerParams::trainable_mut`] order, layer by layer.
#[derive(Clone, Debug, PartialEq)]
pub enum OptimizerState {
    /// AdamW's per-tensor state.
    AdamW(Vec<AdamState<f32>>),
    /// Plain SGD keeps none.
    Sgd,
}

/// The optimizer of a run with its state.
#[derive(Clone, Debug, PartialEq)]
pub struct Optimizer {
    /// Which.
    pub kind: OptimizerKind,
    /// Its weight decay.
    pub weight_decay: f64,
    /// Its state.
    pub state: OptimizerState,
}

impl Optimizer {
    /// The optimizer before its first step on `params`.
    pub fn new(kind: OptimizerKind, weight_decay: f64, params: &mut [LayerParams<f32>]) -> Self {
        let state = match kind {
            OptimizerKind::AdamW => OptimizerState::AdamW(
                params
                    .iter_mut()
                    .flat_map(|p| p.trainable_mut())
                    .map(|t| AdamState::new(t.len()))
                    .collect(),
            ),
            OptimizerKind::Sgd => OptimizerState::Sgd,
        };
        Optimizer {
            kind,
            weight_decay,
            state,
        }
    }

    /// One step of every trainable tensor along its gradient at rate `lr`.
    pub fn step(
        &mut self,
        params: &mut [LayerParams<f32>],
        grads: &NetworkGrads<f32>,
        lr: f64,
    ) -> Result<()> {
        let tensors = params.iter_mut().flat_map(|p| p.trainable_mut());
        let gradients = grads.layers.iter().flat_map(|g| g.tensors());
        match &mut self.state {
            OptimizerState::AdamW(states) => {
                let adam = AdamW {
                    weight_decay: self.weight_decay,
                    ..AdamW::authors(lr)
                };
                for ((p, g), s) in tensors.zip(gradients).zip(states.iter_mut()) {
                    adam.step(p, g, s)?;
                }
            }
            OptimizerState::Sgd => {
                let sgd = Sgd {
                    weight_decay: self.weight_decay,
                    ..Sgd::plain(lr)
                };
                for (p, g) in tensors.zip(gradients) {
                    sgd.step(p, g, &mut vec![])?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_authors_rate_changes_every_second_epoch() {
        let r = Recipe::authors();
        let plan = r.plan(10); // 5 steps an epoch
        assert_eq!(plan.total_steps, 26 * 5);
        assert_eq!(r.learning_rate(&plan, 0), 4e-4);
        assert_eq!(r.learning_rate(&plan, 9), 4e-4);
        assert_eq!(r.learning_rate(&plan, 10), 8e-4);
        assert_eq!(r.learning_rate(&plan, 8 * 5), 2e-3);
        assert_eq!(r.learning_rate(&plan, 26 * 5 - 1), 2e-4);
    }

    #[test]
    fn one_cycle_starts_peaks_and_ends_as_pytorch() {
        // OneCycleLR(max_lr=2e-3, total_steps=100): lr 8e-5 at step 0, 2e-3 at step 29, 8e-9 at 99.
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-12);
        assert!(close(one_cycle(2e-3, 100, 0), 8e-5));
        assert!(close(one_cycle(2e-3, 100, 29), 2e-3));
        assert!(close(one_cycle(2e-3, 100, 99), 8e-9));
    }

    #[test]
    fn plans_count_partial_batches() {
        let mut r = Recipe::authors();
        r.length = Length::Steps(7);
        let plan = r.plan(5);
        assert_eq!(plan.steps_per_epoch, 3);
        assert_eq!(plan.epochs(), 3);
        assert_eq!(plan.batch_span(2), 4..5);
        assert!(plan.ends_epoch(3) && plan.ends_epoch(7) && !plan.ends_epoch(4));
    }
}
