//! `fidnet train`: the flags become a `fidnet::train::TrainSpec` for the library's front door
//! (`fidnet::train::start`, or `resume` with `--resume`); this file only reports progress: a bar
//! with the step time and ETA on stderr when it is a terminal, a line per epoch otherwise, and the
//! validations and checkpoints on stdout.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use fidnet::error::{Error, Result};
use fidnet::train::run::{RunInfo, StepDone, Validation};
use fidnet::train::{Observer, TrainSpec};

use crate::args::{FormatArg, TrainArgs};

/// Steps the ETA averages over.
const ETA_WINDOW: usize = 20;
/// Width of the bar, in characters.
const BAR: usize = 24;

pub fn cmd_train(a: &TrainArgs) -> Result<()> {
    if a.dry_run {
        return dry_run(a);
    }
    fidnet::train::memory::keep_freed_memory();
    let mut progress = Progress::new();
    let finished = match &a.resume {
        Some(dir) => fidnet::train::resume(dir, &mut progress)?,
        None => fidnet::train::start(&spec(a)?, &mut progress)?,
    };
    progress.clear_bar();
    println!(
        "final      {} ({} steps, {:.1} s of training)",
        finished.weights.display(),
        finished.steps,
        finished.seconds
    );
    Ok(())
}

/// `--dry-run`: the step's memory plan, by category, in MiB.
fn dry_run(a: &TrainArgs) -> Result<()> {
    let recipe = a.recipe();
    let net = fidnet::train::run::initial_network(&a.init()?, a.seed)?;
    let sensor = a.sensor.sensor()?;
    recipe.validate(sensor.width as usize)?;
    let (height, width) = (
        sensor.height as usize,
        recipe.crop_width.unwrap_or(sensor.width as usize),
    );
    let plan = fidnet::gpu::TrainPlan::new(&net, height, width, recipe.batch, recipe.optimizer);
    let memory = plan.memory();
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    println!(
        "dry run    one training step on the GPU: {height}x{width}, batch {}, {:?}, {} buffers",
        recipe.batch,
        recipe.optimizer,
        plan.buffers.len()
    );
    println!(
        "{:<18} {:>12} {:>14}",
        "category", "buffers MiB", "allocated MiB"
    );
    for (category, listed, placed) in &memory.rows {
        println!(
            "{:<18} {:>12.1} {:>14.1}",
            category.name(),
            mib(*listed),
            mib(*placed)
        );
    }
    let listed: u64 = memory.rows.iter().map(|r| r.1).sum();
    println!(
        "{:<18} {:>12.1} {:>14.1}",
        "total",
        mib(listed),
        mib(memory.total())
    );
    Ok(())
}

fn spec(a: &TrainArgs) -> Result<TrainSpec> {
    let out: PathBuf = a
        .out
        .clone()
        .ok_or_else(|| Error::InvalidSetting("--out RUN names the run folder".into()))?;
    Ok(TrainSpec {
        data: a.data.clone(),
        val: a.val.clone(),
        init: a.init()?,
        recipe: a.recipe(),
        sensor: a.sensor.sensor()?,
        format: a.sensor.format.map(FormatArg::get),
        save_every: a.save_every,
        out,
    })
}

/// The progress report.
struct Progress {
    bar: bool,
    recent: VecDeque<f64>,
    epoch_losses: Vec<f32>,
    epoch_started: Instant,
    dir: PathBuf,
}

impl Progress {
    fn new() -> Progress {
        Progress {
            bar: std::io::stderr().is_terminal(),
            recent: VecDeque::new(),
            epoch_losses: vec![],
            epoch_started: Instant::now(),
            dir: PathBuf::new(),
        }
    }

    /// Ends the bar's line so that the next output starts on its own.
    fn clear_bar(&self) {
        if self.bar {
            eprint!("\r{:width$}\r", "", width = 120);
        }
    }

    fn eta(&self, remaining: u64) -> String {
        let mean = self.recent.iter().sum::<f64>() / self.recent.len().max(1) as f64;
        let s = (mean * remaining as f64).round() as u64;
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    }

    fn draw_bar(&self, s: &StepDone) {
        let (r, total) = (&s.row, s.plan.total_steps);
        let filled = (BAR as u64 * r.step / total.max(1)) as usize;
        eprint!(
            "\rstep {}/{total} epoch {}/{} [{}{}] loss {:.4} lr {:.2e} {:.2} s/step ETA {}   ",
            r.step,
            r.epoch,
            s.plan.epochs(),
            "#".repeat(filled),
            " ".repeat(BAR - filled),
            r.loss,
            r.lr,
            s.step_seconds,
            self.eta(total - r.step)
        );
    }

    fn epoch_line(&mut self, s: &StepDone) {
        let mean = self.epoch_losses.iter().map(|&v| v as f64).sum::<f64>()
            / self.epoch_losses.len().max(1) as f64;
        println!(
            "epoch      {}/{}: steps to {}/{}, mean loss {mean:.4}, {:.1} s, ETA {}",
            s.row.epoch,
            s.plan.epochs(),
            s.row.step,
            s.plan.total_steps,
            self.epoch_started.elapsed().as_secs_f64(),
            self.eta(s.plan.total_steps - s.row.step)
        );
        self.epoch_losses.clear();
        self.epoch_started = Instant::now();
    }
}

impl Observer for Progress {
    fn begin(&mut self, run: &RunInfo) {
        self.dir = run.dir.clone();
        println!("model      {}", run.model);
        println!("parameters {} trainable", run.parameters);
        println!(
            "run        {}: {} scans ({} for validation), {} steps of batch {} ({} per epoch, {} epochs)",
            run.dir.display(),
            run.scans,
            run.val_scans,
            run.plan.total_steps,
            run.plan.batch,
            run.plan.steps_per_epoch,
            run.plan.epochs()
        );
        if run.done > 0 {
            println!("resumed    after step {}", run.done);
        }
    }

    fn step(&mut self, s: &StepDone) {
        self.recent.push_back(s.step_seconds);
        if self.recent.len() > ETA_WINDOW {
            self.recent.pop_front();
        }
        self.epoch_losses.push(s.row.loss);
        if self.bar {
            self.draw_bar(s);
        } else if s.plan.ends_epoch(s.row.step) {
            self.epoch_line(s);
        }
    }

    fn validated(&mut self, v: &Validation) {
        self.clear_bar();
        let c = &v.confusion;
        println!(
            "validation after step {} (epoch {}): mIoU {:.2} % ({:.2} % over the present classes), \
             accuracy {:.2} %",
            v.step,
            v.epoch,
            100.0 * c.miou(),
            100.0 * c.miou_present(),
            100.0 * c.accuracy()
        );
        print!("{}", c.table());
    }

    fn saved(&mut self, path: &Path) {
        self.clear_bar();
        println!("saved      {}", path.display());
    }

    fn stopped(&mut self, kept: &Path) {
        self.clear_bar();
        eprintln!(
            "note: training stopped; the run's last complete checkpoint is {} \
             (`fidnet train --resume {}` goes on from it once the cause is fixed)",
            kept.display(),
            self.dir.display()
        );
    }
}
