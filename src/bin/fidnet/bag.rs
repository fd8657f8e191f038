//! `fidnet bag`: segment every PointCloud2 message of a topic in a ROS 2 bag (MCAP) and write a
//! new bag with the original messages plus the segmentation, visualization and filtered clouds.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use fidnet::classes::NAMES;
use fidnet::error::Result;
use fidnet::ros::bag::{self, BagOptions};

use crate::args::BagArgs;
use crate::open::{describe, open_stream_pipeline};

fn default_out(input: &Path) -> PathBuf {
    let stem = input
        .file_name()
        .map(|n| n.to_string_lossy().trim_end_matches(".mcap").to_string())
        .unwrap_or_else(|| "bag".into());
    input.with_file_name(format!("{stem}.fidnet.mcap"))
}

pub fn cmd_bag(a: &BagArgs) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(|| default_out(&a.input));
    let mut opts = BagOptions::new(&a.topic);
    opts.namespace = a.namespace.clone();
    opts.filter = a
        .filter
        .as_deref()
        .map(fidnet::ros::parse_classes)
        .transpose()?;
    opts.labels_dir = a.labels_dir.clone();
    opts.bev_dir = a.png.clone();
    opts.other_inputs = fidnet::io::batch::weight_inputs(&a.pipeline.weights);
    // Refused before the pipeline is opened: no work for a run that cannot write its outputs.
    opts.check_topics()?;
    opts.run_outputs(&a.input, &out).check()?;
    if a.no_compression {
        opts.compression = None;
    }
    let pipe = open_stream_pipeline(&a.pipeline)?;
    println!("device     {}", describe(&pipe));
    println!("input      {} (topic {})", a.input.display(), a.topic);
    let total = std::fs::metadata(&a.input).map(|m| m.len()).unwrap_or(0);
    let tty = std::io::stderr().is_terminal();
    let t0 = Instant::now();
    let report = bag::segment_bag(&a.input, &out, &pipe, &opts, &mut |r, _, _| {
        let line = format!(
            "[scan {}] message {} · {} points · {:.0} ms (network {:.0} ms)",
            r.index + 1,
            r.message,
            r.points,
            r.ms,
            r.segment_ms
        );
        if tty {
            let pct = if total > 0 {
                format!(" {:.0}%", 100.0 * r.bytes_read as f64 / total as f64)
            } else {
                String::new()
            };
            eprint!("\r{line}{pct}   ");
        } else {
            println!("{line}");
        }
    })?;
    if tty {
        eprintln!();
    }
    let secs = t0.elapsed().as_secs_f64();
    let n = report.scans.len();
    let mean = report.scans.iter().map(|s| s.ms).sum::<f64>() / n as f64;
    println!(
        "scans      {n} of {} messages segmented in {secs:.1} s ({mean:.0} ms per scan)",
        report.messages
    );
    println!("wrote      {} ({} messages)", out.display(), report.written);
    for (c, k) in report
        .class_counts
        .iter()
        .enumerate()
        .filter(|(_, k)| **k > 0)
    {
        println!("           {:>2} {:<14} {k}", c, NAMES[c]);
    }
    if let Some(kib) = fidnet::tools::bench::peak_rss_bytes().map(|b| b / 1024) {
        println!("memory     peak resident {:.0} MiB", kib as f64 / 1024.0);
    }
    if let Some(dir) = &a.labels_dir {
        println!(
            "wrote      {} .label files in {}",
            report.labels,
            dir.display()
        );
    }
    if let Some(dir) = &a.png {
        println!(
            "wrote      {} bird's-eye pictures of {} in {}",
            report.pictures,
            opts.out_topic(fidnet::ros::topics::VISUALIZATION),
            dir.display()
        );
    }
    Ok(())
}
