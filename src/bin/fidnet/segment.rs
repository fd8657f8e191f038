//! `fidnet segment`: a class for every point of every scan, written as `.label` files. The outputs
//! of the whole run are planned and checked first (no output over an input, no two scans writing one
//! file); then a scan that fails is reported and skipped, and the run ends non-zero with a summary
//! (`--fail-fast` stops at the first failure instead).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use fidnet::classes::{NAMES, NUM_CLASSES};
use fidnet::error::{Error, Result};
use fidnet::io::batch::{OutputKinds, ScanJob};
use fidnet::io::output::sibling;
use fidnet::io::scan::Scan;
use fidnet::pipeline::{Pipeline, Segmentation};
use fidnet::sensor::Sensor;
use fidnet::stages::postprocess::{KnnParams, PostProcess};
use fidnet::tools::eval::Confusion;

use crate::args::SegmentArgs;
use crate::{ms, warn_bad_intensities, warn_not_projected};

pub fn cmd_segment(a: &SegmentArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let post = post_from(a)?;
    let mut scans = vec![];
    for s in &a.scans {
        scans.extend(fidnet::io::output::list_scans(s)?);
    }
    let kinds = output_kinds(a);
    let jobs = fidnet::io::batch::plan(&scans, &a.out, &kinds, &weight_files(&a.weights))?;
    remove_stale_temps(&jobs, &weight_files(&a.weights));
    let model = fidnet::model::Model::load_spec(&a.weights, a.seed)?;
    let pipe = open_pipeline(
        model,
        sensor,
        post,
        a,
        fidnet::pipeline::capacity_for_files(&scans),
    )?;
    print_header(&pipe, a);
    let mut run = Run::new(jobs.len());
    for (i, job) in jobs.iter().enumerate() {
        let t = Instant::now();
        match segment_one(&pipe, a, &kinds, job, run.total == 1) {
            Ok(done) => run.add(done),
            Err(e) if run.total == 1 || a.fail_fast => return Err(e),
            Err(e) => {
                eprintln!("error: {e}");
                run.failed.push(job.scan.clone());
            }
        }
        run.progress(i, job, ms(t));
    }
    if pipe.cpu_executor().is_some() {
        // The process ends after this: handing the CPU pipeline's ~650 MiB (64×2048) back buffer
        // by buffer costs ~35 ms that the exit does at once. (A GPU pipeline is dropped: its device
        // is released properly.)
        std::mem::forget(pipe);
    }
    run.finish()
}

fn output_kinds(a: &SegmentArgs) -> OutputKinds {
    OutputKinds {
        pictures: a.png,
        ply: a.ply,
        logits: a
            .save_logits
            .as_ref()
            .map(|p| (!p.as_os_str().is_empty()).then(|| p.clone())),
    }
}

/// The weight file the run reads (none for the embedded `demo` and for `random`).
fn weight_files(weights: &str) -> Vec<PathBuf> {
    match weights {
        fidnet::model::DEMO_NAME | "random" => vec![],
        w => vec![PathBuf::from(w)],
    }
}

/// Removes what interrupted runs of fidnet left in the output folders (its own temporary files, never
/// an input of this run).
fn remove_stale_temps(jobs: &[ScanJob], weights: &[PathBuf]) {
    let removed = fidnet::io::batch::remove_stale_temps(jobs, weights);
    if removed > 0 {
        eprintln!("note: removed {removed} temporary file(s) left by an interrupted run");
    }
}

fn print_header(pipe: &Pipeline, a: &SegmentArgs) {
    match pipe.gpu_context() {
        Some(ctx) => println!("device     GPU: {}", ctx.describe()),
        None => {
            let executor = match pipe.cpu_executor() {
                Some(fidnet::cpu::CpuExecutor::Reference) => "reference executor".to_string(),
                _ => format!(
                    "fast executor, {} kernels{}",
                    fidnet::cpu::fast::simd::level().describe(),
                    match pipe.cpu_tuned_layers() {
                        Some(n) if n > 0 => format!(", {n} layers tuned"),
                        _ => String::new(),
                    }
                ),
            };
            println!(
                "device     CPU ({executor}, {} threads, {})",
                rayon::current_num_threads(),
                pipe.cpu_precision().unwrap_or_default().describe()
            )
        }
    }
    println!(
        "model      {} ({} parameters, {}), post-processing {}",
        a.weights,
        pipe.model().net.trainable_params,
        pipe.model().dtype,
        pipe.post()
    );
}

fn open_pipeline(
    model: fidnet::model::Model,
    sensor: Sensor,
    post: PostProcess,
    a: &SegmentArgs,
    capacity: u32,
) -> Result<Pipeline> {
    let options = crate::open::open_options(
        a.device,
        &a.adapter,
        a.precision,
        a.cpu_executor,
        post,
        capacity,
    );
    crate::open::open_pipeline(model, sensor, &options, &a.tuning)
}

fn post_from(a: &SegmentArgs) -> Result<PostProcess> {
    let p = a.post.get(KnnParams {
        k: a.knn_k,
        search: a.knn_search,
        sigma: a.knn_sigma,
        cutoff: a.knn_cutoff,
    });
    p.validate()?;
    Ok(p)
}

/// What one scan contributed to the run.
struct ScanDone {
    counts: [usize; NUM_CLASSES],
    /// Ground truth and prediction (original ids), when ground truth was found.
    eval: Option<(Vec<u32>, Vec<u32>)>,
}

/// Reads, segments and writes one scan. Nothing is written unless the scan and its ground truth are
/// usable; the scan's outputs are staged and put in place together once all of them are written.
fn segment_one(
    pipe: &Pipeline,
    a: &SegmentArgs,
    kinds: &OutputKinds,
    job: &ScanJob,
    single: bool,
) -> Result<ScanDone> {
    let t = Instant::now();
    let scan = a.sensor.read(&job.scan)?;
    let t_read = ms(t);
    warn_bad_intensities(&scan);
    let seg = pipe.segment(&scan, kinds.logits.is_some())?;
    warn_not_projected(&job.scan, &seg.projection.stats);
    let gt = match (&job.gt, a.no_eval) {
        (Some(g), false) => Some(read_gt(g, &scan)?),
        _ => None,
    };
    let mut stage = fidnet::io::fsutil::Staging::new();
    fidnet::io::output::write_predictions(&stage.path(&job.label)?, &seg.point_labels)?;
    if kinds.pictures {
        write_pictures(&mut stage, &job.label, &scan, &seg, gt.as_deref())?;
    }
    if kinds.ply {
        let ply = stage.path(&sibling(&job.label, ".ply"))?;
        fidnet::tools::viz::write_ply(&ply, &scan.points, &seg.point_labels)?;
    }
    if let (Some(l), Some(path)) = (&seg.logits, &job.logits) {
        let npy = stage.path(path)?;
        fidnet::io::npy::write_f32(&npy, &[l.channels, l.height, l.width], &l.data)?;
    }
    stage.commit()?;
    let counts = class_counts(&seg.point_labels);
    if single {
        print_single(job, &scan, &seg, &counts, t_read, ms(t));
    }
    let eval = match gt {
        Some(raw) => Some((raw, fidnet::io::output::to_original_ids(&seg.point_labels)?)),
        None => None,
    };
    Ok(ScanDone { counts, eval })
}

fn read_gt(path: &Path, scan: &Scan) -> Result<Vec<u32>> {
    let raw = fidnet::io::scan::read_labels(path)?;
    if raw.len() != scan.points.len() {
        return Err(Error::format(
            path,
            format!(
                "has {} labels but {} has {} points",
                raw.len(),
                scan.source.display(),
                scan.points.len()
            ),
        ));
    }
    Ok(raw)
}

fn class_counts(labels: &[u32]) -> [usize; NUM_CLASSES] {
    let mut counts = [0usize; NUM_CLASSES];
    for &l in labels {
        if let Some(c) = counts.get_mut(l as usize) {
            *c += 1;
        }
    }
    counts
}

/// NAME.png (range image by class), NAME_bev.png, and NAME_compare.png when there is ground truth.
fn write_pictures(
    stage: &mut fidnet::io::fsutil::Staging,
    label: &Path,
    scan: &Scan,
    seg: &Segmentation,
    gt: Option<&[u32]>,
) -> Result<()> {
    let p = &seg.projection;
    let (h, w) = (p.height, p.width);
    let rs = fidnet::tools::viz::row_scale_for(h);
    let filled: Vec<bool> = p.range.iter().map(|&r| r > 0.0).collect();
    let img = fidnet::tools::viz::label_image_rgb(&seg.pixel_labels, &filled, h, w, rs);
    fidnet::tools::viz::write_png_rgb(&stage.path(&sibling(label, ".png"))?, w, h * rs, &img)?;
    let bev = fidnet::tools::viz::bev_rgb(&scan.points, &seg.point_labels, 800, 100.0);
    fidnet::tools::viz::write_png_rgb(&stage.path(&sibling(label, "_bev.png"))?, 800, 800, &bev)?;
    if let Some(raw) = gt {
        let gt_learning: Vec<u32> = raw
            .iter()
            .map(|&v| fidnet::tools::eval::learning_class(v))
            .collect();
        let gt_img = fidnet::tools::viz::labels_to_image(&gt_learning, &p.idx);
        let pred_img = fidnet::tools::viz::labels_to_image(&seg.point_labels, &p.idx);
        let (rgb, cw, ch) =
            fidnet::tools::viz::comparison_rgb(&pred_img, &gt_img, &filled, h, w, rs);
        let compare = stage.path(&sibling(label, "_compare.png"))?;
        fidnet::tools::viz::write_png_rgb(&compare, cw, ch, &rgb)?;
    }
    Ok(())
}

fn print_counts(counts: &[usize]) {
    for (c, n) in counts.iter().enumerate().filter(|(_, n)| **n > 0) {
        println!("           {:>2} {:<14} {n}", c, NAMES[c]);
    }
}

fn print_single(
    job: &ScanJob,
    scan: &Scan,
    seg: &Segmentation,
    counts: &[usize],
    t_read: f64,
    total: f64,
) {
    let st = &seg.projection.stats;
    println!(
        "scan       {} ({} points, {} filled pixels, {} share a pixel)",
        job.scan.display(),
        scan.points.len(),
        st.filled_pixels,
        st.shared
    );
    println!("wrote      {}", job.label.display());
    if let Some(l) = &job.logits {
        println!(
            "wrote      {} (float32 logits [classes, H, W])",
            l.display()
        );
    }
    println!("classes    points per predicted class:");
    print_counts(counts);
    println!("time       read {t_read:.2} ms");
    for (name, t) in &seg.times {
        println!("           {name} {t:.2} ms");
    }
    println!("           total {total:.2} ms");
}

/// The run's totals, its progress line and its closing summary.
struct Run {
    total: usize,
    done: usize,
    failed: Vec<PathBuf>,
    class_totals: [usize; NUM_CLASSES],
    confusion: Confusion,
    evaluated: usize,
    progress_line: bool,
    started: Instant,
}

impl Run {
    fn new(total: usize) -> Run {
        Run {
            total,
            done: 0,
            failed: vec![],
            class_totals: [0; NUM_CLASSES],
            confusion: Confusion::new(),
            evaluated: 0,
            progress_line: total > 1 && std::io::stderr().is_terminal(),
            started: Instant::now(),
        }
    }

    fn add(&mut self, d: ScanDone) {
        self.done += 1;
        for (t, c) in self.class_totals.iter_mut().zip(d.counts) {
            *t += c;
        }
        if let Some((gt, pred)) = d.eval {
            // Sizes were checked when the ground truth was read.
            if self.confusion.add(&gt, &pred).is_ok() {
                self.evaluated += 1;
            }
        }
    }

    fn progress(&self, i: usize, job: &ScanJob, total_ms: f64) {
        if self.total == 1 {
            return;
        }
        let (n, scan) = (i + 1, job.scan.display());
        if self.progress_line {
            eprint!("\r[{n}/{}] {scan} {total_ms:.0} ms   ", self.total);
        } else {
            println!(
                "[{n}/{}] {scan} → {} ({total_ms:.0} ms)",
                self.total,
                job.label.display()
            );
        }
    }

    fn finish(self) -> Result<()> {
        if self.progress_line {
            eprintln!();
        }
        if self.total > 1 {
            let secs = self.started.elapsed().as_secs_f64();
            println!(
                "{} of {} scans in {secs:.1} s; points per class:",
                self.done, self.total
            );
            print_counts(&self.class_totals);
        }
        if self.evaluated > 0 {
            println!(
                "evaluation against the ground truth beside {} scan(s) (semantic-kitti-api protocol):",
                self.evaluated
            );
            print!("{}", self.confusion.table());
        }
        if self.failed.is_empty() {
            return Ok(());
        }
        eprintln!("{} of {} scans failed:", self.failed.len(), self.total);
        for f in &self.failed {
            eprintln!("  {}", f.display());
        }
        Err(Error::BatchFailed {
            failed: self.failed.len(),
            total: self.total,
        })
    }
}
