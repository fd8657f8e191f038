//! rosbag2 MCAP files: every `sensor_msgs/msg/PointCloud2` message of one topic segmented, and a new
//! bag written holding the original messages plus, per scan, the segmentation, visualization and
//! (optionally) filtered clouds, with the input's header and timestamps, and schemas and channel
//! metadata (`offered_qos_profiles`, `topic_type_hash`) as rosbag2 writes them.
//!
//! Streaming: messages are read one at a time ([`mcap::io::MessageReader`]), so memory is bounded by
//! the largest chunk or message, not the bag; the output is written to a temporary sibling and
//! renamed into place when complete.

use std::collections::{BTreeMap, HashMap};
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::pointcloud2::{self, PointCloud2};
use crate::error::{Error, Result};
use crate::io::scan::Scan;
use crate::pipeline::{Pipeline, Segmentation};

pub use crate::limits::{MAX_BAG_BYTES, MAX_RECORD_BYTES};

/// The sensor-data QoS profile (keep last 5, best effort, volatile) in rosbag2's
/// `offered_qos_profiles` YAML (enums as numbers, as Humble to Jazzy write them).
pub const SENSOR_DATA_QOS_YAML: &str = "- history: 1
  depth: 5
  reliability: 2
  durability: 2
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: 1
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false";

/// What `segment_bag` does besides reading and writing.
#[derive(Clone, Debug)]
pub struct BagOptions {
    /// The PointCloud2 topic to segment.
    pub topic: String,
    /// Namespace of the output topics (`/fidnet` gives `/fidnet/output/pointcloud/segmentation`).
    pub namespace: String,
    /// Learning classes removed in the filtered cloud; None: no filtered cloud.
    pub filter: Option<Vec<u32>>,
    /// Write `NNNNNN.label` (scan index in the topic) here too.
    pub labels_dir: Option<PathBuf>,
    /// Write `NNNNNN_bev.png` here too: the visualization cloud of the written bag seen from above.
    pub bev_dir: Option<PathBuf>,
    /// Chunk compression of the output.
    pub compression: Option<mcap::Compression>,
    /// Further files the run reads (the weights), which no output may replace.
    pub other_inputs: Vec<PathBuf>,
}

impl BagOptions {
    /// Defaults for `topic`: namespace `/fidnet`, no filter, no labels, zstd chunks.
    pub fn new(topic: &str) -> BagOptions {
        BagOptions {
            topic: topic.into(),
            namespace: "/fidnet".into(),
            filter: None,
            labels_dir: None,
            bev_dir: None,
            compression: Some(mcap::Compression::Zstd),
            other_inputs: vec![],
        }
    }

    /// The output topics of a run: segmentation, visualization and (with a filter) filtered.
    pub fn out_topics(&self) -> Vec<String> {
        let mut v = vec![
            self.out_topic(super::topics::SEGMENTATION),
            self.out_topic(super::topics::VISUALIZATION),
        ];
        if self.filter.is_some() {
            v.push(self.out_topic(super::topics::FILTERED));
        }
        v
    }

    /// Every file of the run, for the output rule ([`crate::io::batch::RunOutputs`]).
    pub fn run_outputs(&self, input: &Path, output: &Path) -> crate::io::batch::RunOutputs {
        let mut run = crate::io::batch::RunOutputs::new()
            .input("bag", input)
            .output("output bag", output);
        for w in &self.other_inputs {
            run = run.input("weights", w);
        }
        if let Some(d) = &self.labels_dir {
            run = run.numbered("label file", d, ".label");
        }
        if let Some(d) = &self.bev_dir {
            run = run.numbered("picture", d, "_bev.png");
        }
        run
    }

    /// Refuses an output topic that is the input topic (the output bag would hold two channels on
    /// one topic).
    pub fn check_topics(&self) -> Result<()> {
        match self.out_topics().into_iter().find(|t| *t == self.topic) {
            Some(t) => Err(Error::InvalidSetting(format!(
                "the output topic {t} is the input topic; choose another --namespace"
            ))),
            None => Ok(()),
        }
    }

    /// The output topic `rel` (see [`super::topics`]).
    pub fn out_topic(&self, rel: &str) -> String {
        format!("/{}/{rel}", self.namespace.trim_matches('/')).replace("//", "/")
    }
}

/// One segmented scan, for progress reports.
#[derive(Clone, Debug)]
pub struct ScanReport {
    /// Index of the scan in the topic (0-based).
    pub index: usize,
    /// Index of the message in the bag (0-based, all topics).
    pub message: usize,
    /// Log time (ns).
    pub log_time: u64,
    /// Points in the cloud.
    pub points: usize,
    /// Decode + segment + encode, milliseconds.
    pub ms: f64,
    /// Segmentation time alone.
    pub segment_ms: f64,
    /// Bytes of the bag read so far.
    pub bytes_read: u64,
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct BagReport {
    /// Messages read (all topics).
    pub messages: usize,
    /// Scans segmented.
    pub scans: Vec<ScanReport>,
    /// Messages written.
    pub written: usize,
    /// Points per learning class over all scans.
    pub class_counts: [usize; crate::classes::NUM_CLASSES],
    /// `.label` files written (with [`BagOptions::labels_dir`]).
    pub labels: usize,
    /// Pictures written (with [`BagOptions::bev_dir`]).
    pub pictures: usize,
}

/// The error for message `index` at `log_time`.
pub fn bag_error(path: &Path, index: usize, log_time: u64, msg: impl std::fmt::Display) -> Error {
    Error::Bag {
        path: path.to_path_buf(),
        msg: format!(
            "message {index} (log time {}.{:09} s): {msg}",
            log_time / 1_000_000_000,
            log_time % 1_000_000_000
        ),
    }
}

fn mcap_error(path: &Path, what: &str, e: mcap::McapError) -> Error {
    Error::Bag {
        path: path.to_path_buf(),
        msg: format!("{what}: {e}"),
    }
}

/// Decodes and checks a PointCloud2 message of the bag and reads it as a scan.
pub fn decode_scan<'a>(
    data: &'a [u8],
    source: PathBuf,
) -> std::result::Result<(PointCloud2<'a>, Scan), String> {
    let cloud = PointCloud2::from_cdr(data).map_err(|e| e.to_string())?;
    let scan = cloud.to_scan(source)?;
    Ok((cloud, scan))
}

/// The three output clouds of one segmented cloud: (relative topic, CDR message).
pub fn output_messages(
    cloud: &PointCloud2<'_>,
    scan: &Scan,
    seg: &Segmentation,
    filter: Option<&[u32]>,
) -> Vec<(&'static str, Vec<u8>)> {
    let l = &seg.point_labels;
    let mut out = vec![
        (
            super::topics::SEGMENTATION,
            pointcloud2::segmentation_cloud(cloud, scan, l).to_cdr(),
        ),
        (
            super::topics::VISUALIZATION,
            pointcloud2::visualization_cloud(cloud, scan, l).to_cdr(),
        ),
    ];
    if let Some(f) = filter {
        out.push((
            super::topics::FILTERED,
            pointcloud2::filtered_cloud(cloud, l, f).to_cdr(),
        ));
    }
    out
}

/// Channel metadata as rosbag2 (Jazzy) writes it for a PointCloud2 topic with sensor-data QoS.
pub fn point_cloud2_channel_metadata() -> BTreeMap<String, String> {
    BTreeMap::from([
        ("offered_qos_profiles".into(), SENSOR_DATA_QOS_YAML.into()),
        ("topic_type_hash".into(), super::typehash::point_cloud2()),
    ])
}

/// A reader counting the bytes read through it.
pub struct Counting<R> {
    inner: R,
    count: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl<R: std::io::Read> std::io::Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count
            .fetch_add(n as u64, std::sync::atomic::Ordering::Relaxed);
        Ok(n)
    }
}

/// The streaming reader of a bag.
pub type BagReader = mcap::io::MessageReader<BufReader<Counting<std::fs::File>>>;

/// Opens an MCAP for streaming reads (a regular file of at most [`MAX_BAG_BYTES`]).
pub fn open_reader(path: &Path) -> Result<BagReader> {
    open_counting(path, Default::default())
}

fn open_counting(
    path: &Path,
    count: std::sync::Arc<std::sync::atomic::AtomicU64>,
) -> Result<BagReader> {
    let len = crate::io::fsutil::check_input(path, MAX_BAG_BYTES, "bag")?;
    super::declared::check_declared_sizes(path, len)?;
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let f = Counting { inner: f, count };
    Ok(mcap::io::MessageReader::new_with_options(
        BufReader::with_capacity(1 << 20, f),
        reader_options(),
    ))
}

/// How every bag is read: records up to [`MAX_RECORD_BYTES`], chunk CRCs checked.
fn reader_options() -> mcap::sans_io::LinearReaderOptions {
    mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(MAX_RECORD_BYTES)
        .with_validate_chunk_crcs(true)
}

/// Reads a bag held in memory as `fidnet bag` reads a file, without segmenting: the declared
/// sizes ([`super::declared`]), every message, and every message on `topic` decoded and checked
/// as a scan. Returns the number of scans; `name` names the bag in errors. What the fuzz target and
/// the mutation test drive.
pub fn read_bag_bytes(data: &[u8], name: &Path, topic: &str) -> Result<usize> {
    super::declared::check_reader(std::io::Cursor::new(data), data.len() as u64, name)?;
    let reader = mcap::io::MessageReader::new_with_options(data, reader_options());
    let mut scans = 0;
    for (i, msg) in reader.enumerate() {
        let msg = msg.map_err(|e| {
            mcap_error(
                name,
                &format!("reading after message {i} (truncated or corrupt bag?)"),
                e,
            )
        })?;
        if msg.channel.topic != topic {
            continue;
        }
        let source = PathBuf::from(format!("{}#{topic}[{scans}]", name.display()));
        decode_scan(&msg.data, source).map_err(|e| bag_error(name, i, msg.log_time, e))?;
        scans += 1;
    }
    Ok(scans)
}

/// Segments every PointCloud2 message of `opts.topic` in `input` and writes `output` (see the
/// module), with the `.label` files and pictures `opts` asks for. Every output is checked against
/// the inputs and the other outputs before anything is read ([`BagOptions::run_outputs`]), and
/// staged: on error nothing is left of the run (an existing file at an output path is untouched),
/// on success all of them are put in place together. `progress` is called after each scan.
pub fn segment_bag(
    input: &Path,
    output: &Path,
    pipe: &Pipeline,
    opts: &BagOptions,
    progress: &mut dyn FnMut(&ScanReport, &Scan, &Segmentation),
) -> Result<BagReport> {
    opts.check_topics()?;
    opts.run_outputs(input, output).check()?;
    let bytes_read = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let reader = open_counting(input, bytes_read.clone())?;
    let mut staging = crate::io::fsutil::Staging::new();
    let tmp = staging.path(output)?;
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| Error::io(&tmp, e))?;
    let writer = mcap::WriteOptions::new()
        .profile("ros2")
        .library(concat!("fidnet ", env!("CARGO_PKG_VERSION")))
        .compression(opts.compression)
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(|e| mcap_error(output, "cannot start the output bag", e))?;
    let mut run = Run {
        input,
        output,
        pipe,
        opts,
        writer,
        channels: HashMap::new(),
        out_channels: HashMap::new(),
        report: BagReport::default(),
        bytes_read,
        staging,
    };
    for (i, msg) in reader.enumerate() {
        let msg = msg.map_err(|e| {
            mcap_error(
                input,
                &format!("reading after message {} (truncated or corrupt bag?)", i),
                e,
            )
        })?;
        run.message(i, &msg, progress)?;
    }
    if run.report.scans.is_empty() {
        return Err(Error::Bag {
            path: input.to_path_buf(),
            msg: format!(
                "no message on topic `{}` ({} messages read)",
                opts.topic, run.report.messages
            ),
        });
    }
    let (mut w, mut staging, mut report) = (run.writer, run.staging, run.report);
    w.finish()
        .map_err(|e| mcap_error(output, "cannot finish the output bag", e))?;
    let file = w
        .into_inner()
        .into_inner()
        .map_err(|e| Error::io(&tmp, e.into_error()))?;
    file.sync_all().map_err(|e| Error::io(&tmp, e))?;
    drop(file);
    if let Some(dir) = &opts.bev_dir {
        report.pictures = stage_pictures(&tmp, output, opts, dir, &mut staging)?;
    }
    staging.commit()?;
    Ok(report)
}

/// Side of the bird's-eye pictures, pixels, and of the square they show, metres.
pub const BEV_PIXELS: usize = 800;
/// See [`BEV_PIXELS`].
pub const BEV_METRES: f32 = 100.0;

/// Stages `DIR/NNNNNN_bev.png` for every visualization cloud of the written bag `written` (the
/// temporary file of `output`); returns how many.
fn stage_pictures(
    written: &Path,
    output: &Path,
    opts: &BagOptions,
    dir: &Path,
    staging: &mut crate::io::fsutil::Staging,
) -> Result<usize> {
    let topic = opts.out_topic(super::topics::VISUALIZATION);
    let mut i = 0usize;
    for_each_cloud(written, &topic, &mut |m, t, cloud| {
        let rgb = visualization_bev(cloud, BEV_PIXELS, BEV_METRES)
            .map_err(|e| bag_error(output, m, t, e))?;
        let png = crate::tools::viz::encode_png_rgb(BEV_PIXELS, BEV_PIXELS, &rgb)?;
        staging.write(&dir.join(format!("{i:06}_bev.png")), &png)?;
        i += 1;
        Ok(())
    })
}

type McapWriter = mcap::Writer<BufWriter<std::fs::File>>;

struct Run<'a> {
    input: &'a Path,
    output: &'a Path,
    pipe: &'a Pipeline,
    opts: &'a BagOptions,
    writer: McapWriter,
    /// Input channel id → output channel id.
    channels: HashMap<u16, u16>,
    /// Output topic → channel id.
    out_channels: HashMap<&'static str, u16>,
    report: BagReport,
    bytes_read: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// The run's outputs until it has succeeded.
    staging: crate::io::fsutil::Staging,
}

impl Run<'_> {
    fn werr(&self, e: mcap::McapError) -> Error {
        mcap_error(self.output, "writing the output bag", e)
    }

    /// The output channel copying input channel `ch`.
    fn copy_channel(&mut self, ch: &mcap::Channel<'_>) -> Result<u16> {
        if let Some(&id) = self.channels.get(&ch.id) {
            return Ok(id);
        }
        if self.opts.out_topics().contains(&ch.topic) {
            return Err(Error::Bag {
                path: self.input.to_path_buf(),
                msg: format!(
                    "the bag already has a topic {} that fidnet would write; choose another --namespace",
                    ch.topic
                ),
            });
        }
        let schema = match &ch.schema {
            Some(s) => self
                .writer
                .add_schema(&s.name, &s.encoding, &s.data)
                .map_err(|e| self.werr(e))?,
            None => 0,
        };
        let id = self
            .writer
            .add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata)
            .map_err(|e| self.werr(e))?;
        self.channels.insert(ch.id, id);
        Ok(id)
    }

    fn out_channel(&mut self, rel: &'static str, input: &mcap::Channel<'_>) -> Result<u16> {
        if let Some(&id) = self.out_channels.get(rel) {
            return Ok(id);
        }
        // The input's schema text when it has one (same type), else fidnet's.
        let def = input
            .schema
            .as_ref()
            .map(|s| s.data.to_vec())
            .unwrap_or_else(|| super::POINT_CLOUD2_MSG_DEFINITION.as_bytes().to_vec());
        let schema = self
            .writer
            .add_schema(pointcloud2::TYPE_NAME, "ros2msg", &def)
            .map_err(|e| self.werr(e))?;
        let id = self
            .writer
            .add_channel(
                schema,
                &self.opts.out_topic(rel),
                "cdr",
                &point_cloud2_channel_metadata(),
            )
            .map_err(|e| self.werr(e))?;
        self.out_channels.insert(rel, id);
        Ok(id)
    }

    fn message(
        &mut self,
        i: usize,
        msg: &mcap::Message<'_>,
        progress: &mut dyn FnMut(&ScanReport, &Scan, &Segmentation),
    ) -> Result<()> {
        self.report.messages += 1;
        let ch = msg.channel.clone();
        let id = self.copy_channel(&ch)?;
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: msg.sequence,
                    log_time: msg.log_time,
                    publish_time: msg.publish_time,
                },
                &msg.data,
            )
            .map_err(|e| self.werr(e))?;
        self.report.written += 1;
        if ch.topic != self.opts.topic {
            return Ok(());
        }
        let err = |m: String| bag_error(self.input, i, msg.log_time, m);
        match &ch.schema {
            Some(s) if s.name == pointcloud2::TYPE_NAME => {}
            Some(s) => {
                return Err(err(format!(
                    "topic `{}` has type {}, not {}",
                    ch.topic,
                    s.name,
                    pointcloud2::TYPE_NAME
                )))
            }
            None => {
                return Err(err(format!("topic `{}` has no schema", ch.topic)));
            }
        }
        if ch.message_encoding != "cdr" {
            return Err(err(format!(
                "message encoding is `{}`, not cdr",
                ch.message_encoding
            )));
        }
        let t = Instant::now();
        let index = self.report.scans.len();
        let source = PathBuf::from(format!(
            "{}#{}[{index}]",
            self.input.display(),
            self.opts.topic
        ));
        let (cloud, scan) = decode_scan(&msg.data, source).map_err(err)?;
        let t_seg = Instant::now();
        let seg = self
            .pipe
            .segment(&scan, false)
            .map_err(|e| err(e.to_string()))?;
        let segment_ms = t_seg.elapsed().as_secs_f64() * 1e3;
        if let Some(d) = &self.opts.labels_dir {
            let ids = crate::io::output::to_original_ids(&seg.point_labels)?;
            let bytes: Vec<u8> = ids.iter().flat_map(|v| v.to_le_bytes()).collect();
            self.staging
                .write(&d.join(format!("{index:06}.label")), &bytes)?;
            self.report.labels += 1;
        }
        for (rel, data) in output_messages(&cloud, &scan, &seg, self.opts.filter.as_deref()) {
            let id = self.out_channel(rel, &ch)?;
            self.writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: id,
                        sequence: index as u32,
                        log_time: msg.log_time,
                        publish_time: msg.publish_time,
                    },
                    &data,
                )
                .map_err(|e| self.werr(e))?;
            self.report.written += 1;
        }
        for &l in &seg.point_labels {
            if let Some(c) = self.report.class_counts.get_mut(l as usize) {
                *c += 1;
            }
        }
        let r = ScanReport {
            index,
            message: i,
            log_time: msg.log_time,
            points: scan.points.len(),
            ms: t.elapsed().as_secs_f64() * 1e3,
            segment_ms,
            bytes_read: self.bytes_read.load(std::sync::atomic::Ordering::Relaxed),
        };
        progress(&r, &scan, &seg);
        self.report.scans.push(r);
        Ok(())
    }
}

/// Writes a bag of PointCloud2 messages on `topic` (rosbag2's schema and metadata), one per
/// `(log_time ns, cloud)`: what tests and tools use to make bags from scan files.
pub fn write_point_cloud_bag(
    path: &Path,
    topic: &str,
    clouds: &[(u64, PointCloud2<'_>)],
    compression: Option<mcap::Compression>,
    chunk_size: Option<u64>,
) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(compression)
        .chunk_size(chunk_size)
        .create(BufWriter::new(file))
        .map_err(|e| mcap_error(path, "create", e))?;
    let schema = w
        .add_schema(
            pointcloud2::TYPE_NAME,
            "ros2msg",
            super::POINT_CLOUD2_MSG_DEFINITION.as_bytes(),
        )
        .map_err(|e| mcap_error(path, "schema", e))?;
    let ch = w
        .add_channel(schema, topic, "cdr", &point_cloud2_channel_metadata())
        .map_err(|e| mcap_error(path, "channel", e))?;
    for (i, (t, c)) in clouds.iter().enumerate() {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: *t,
                publish_time: *t,
            },
            &c.to_cdr(),
        )
        .map_err(|e| mcap_error(path, "message", e))?;
    }
    w.finish().map_err(|e| mcap_error(path, "finish", e))?;
    Ok(())
}

/// Calls `f(message index, log time, cloud)` for every PointCloud2 message of `topic` in the bag
/// at `path` (streaming).
pub fn for_each_cloud(
    path: &Path,
    topic: &str,
    f: &mut dyn FnMut(usize, u64, &PointCloud2<'_>) -> Result<()>,
) -> Result<usize> {
    let mut n = 0;
    for (i, msg) in open_reader(path)?.enumerate() {
        let msg = msg.map_err(|e| mcap_error(path, &format!("reading after message {i}"), e))?;
        if msg.channel.topic != topic {
            continue;
        }
        let cloud =
            PointCloud2::from_cdr(&msg.data).map_err(|e| bag_error(path, i, msg.log_time, e))?;
        f(i, msg.log_time, &cloud)?;
        n += 1;
    }
    Ok(n)
}

/// The learning class whose colour a visualization cloud's packed `rgb` holds (0 when none).
pub fn class_of_rgb(rgb: f32) -> u32 {
    (0..crate::classes::NUM_CLASSES as u32)
        .find(|&c| pointcloud2::packed_rgb(c).to_bits() == rgb.to_bits())
        .unwrap_or(0)
}

/// A bird's-eye picture (`size_px` square, `metres` side) of a visualization cloud, coloured by
/// the `rgb` it carries: what RViz2 or Lichtblick show of the output bag, seen from above.
pub fn visualization_bev(
    cloud: &PointCloud2<'_>,
    size_px: usize,
    metres: f32,
) -> std::result::Result<Vec<u8>, String> {
    cloud.check_layout()?;
    let off = |name: &str| {
        cloud
            .field(name)
            .filter(|f| f.datatype == pointcloud2::datatype::FLOAT32)
            .map(|f| f.offset as usize)
            .ok_or_else(|| format!("visualization cloud lacks a FLOAT32 `{name}` field"))
    };
    let (x, y, z, c) = (off("x")?, off("y")?, off("z")?, off("rgb")?);
    let f = |p: &[u8], o: usize| f32::from_le_bytes(p[o..o + 4].try_into().unwrap());
    let mut points = vec![];
    let mut labels = vec![];
    for p in cloud.point_bytes() {
        points.push([f(p, x), f(p, y), f(p, z), 0.0]);
        labels.push(class_of_rgb(f(p, c)));
    }
    Ok(crate::tools::viz::bev_rgb(
        &points, &labels, size_px, metres,
    ))
}
