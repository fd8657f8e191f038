//! The command line: every subcommand's arguments, and the conversions of closed choices to the
//! library's types.

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand, ValueEnum};

use fidnet::error::Result;
use fidnet::io::scan::{read_scan, Scan, ScanFormat};
use fidnet::sensor::{ProjectionChoice, Sensor, SensorOverrides};
use fidnet::stages::postprocess::{KnnParams, PostProcess};

#[derive(Parser)]
#[command(
    name = "fidnet",
    version,
    about = "FIDNet LiDAR semantic segmentation on any GPU (wgpu) or the CPU"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Project a scan into the 8-channel range image the network reads, and report the counts.
    Project(ProjectArgs),
    /// Print the architecture, parameter count and dtype found in a weight file.
    Info(InfoArgs),
    /// Run the CPU reference and the GPU on the same input and compare them stage by stage.
    Verify(VerifyArgs),
    /// Segment scans: a class for every point, written as SemanticKITTI .label files.
    Segment(SegmentArgs),
    /// Score predictions against ground truth with the semantic-kitti-api protocol.
    Eval(EvalArgs),
    /// Time the whole pipeline (scan in → labels out) per stage on a GPU or the CPU reference.
    Bench(BenchArgs),
    /// Time every convolution kernel variant on each layer shape of the model on this adapter and
    /// store the fastest in the tune cache (used by bench, verify and segment).
    Tune(TuneArgs),
    /// Write the browser version as a static site (page, runtime, frame plan, weights).
    Web(WebArgs),
    /// Train or fine-tune a model on labelled scans (the authors' recipe by default), on the CPU.
    Train(TrainArgs),
    /// Segment the PointCloud2 messages of a ROS 2 bag (MCAP) into a new bag.
    #[cfg(feature = "bag")]
    Bag(BagArgs),
    /// Run as a ROS 2 node (rmw_zenoh protocol; no ROS installation needed).
    #[cfg(feature = "ros")]
    Node(NodeArgs),
}

#[derive(Args)]
pub struct InfoArgs {
    /// A safetensors weight file (or `random`).
    pub weights: String,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum PrecisionArg {
    F32,
    /// GPU only: f16 activation storage.
    F16,
    /// CPU only (fast executor): bf16 inputs and weights, f32 sums, on AMX-BF16 or AVX512-BF16.
    Bf16,
}

impl PrecisionArg {
    /// The library's precision choice.
    pub fn choice(self) -> fidnet::pipeline::PrecisionChoice {
        use fidnet::pipeline::PrecisionChoice;
        match self {
            PrecisionArg::F32 => PrecisionChoice::F32,
            PrecisionArg::F16 => PrecisionChoice::F16,
            PrecisionArg::Bf16 => PrecisionChoice::Bf16,
        }
    }

    /// The GPU precision (bf16 is an error).
    pub fn gpu(self) -> Result<fidnet::gpu::Precision> {
        self.choice().gpu()
    }

    /// The CPU precision: bf16 on the CPU's best bf16 kernel (an error where it has none); f16 is
    /// an error there.
    pub fn cpu(self) -> Result<fidnet::cpu::CpuPrecision> {
        self.choice().cpu()
    }
}

/// Where the kernel choices come from (shared by the subcommands that run the network).
#[derive(Args, Clone)]
pub struct TuneFlags {
    /// The tune cache file (default: $XDG_CACHE_HOME/fidnet/tune.tsv or ~/.cache/fidnet/tune.tsv
    /// on the GPU, cpu-tune.tsv beside it on the CPU).
    #[arg(long)]
    pub tune_cache: Option<PathBuf>,
    /// Run `fidnet tune` for this model and size first (and store it in the cache; on the CPU
    /// with `--device cpu`).
    #[arg(long)]
    pub tune: bool,
    /// First-use tuning: time the variants of the layer shapes this adapter has no tuned choice
    /// for, the largest layers first, for at most about this many seconds, and store the choices
    /// (0: never; the shapes left keep the default rule's kernel until a later run or `fidnet tune`).
    #[arg(long, default_value_t = 0, value_parser = tune_budget())]
    pub tune_budget: u64,
}

fn tune_budget() -> clap::builder::RangedU64ValueParser<u64> {
    clap::builder::RangedU64ValueParser::<u64>::new().range(0..=fidnet::limits::MAX_TUNE_BUDGET_S)
}

/// The model, device and sensor of the streaming commands (`fidnet bag`, `fidnet node`).
#[derive(Args)]
pub struct StreamPipelineArgs {
    /// A safetensors weight file, `demo` (the embedded demo model) or `random`.
    #[arg(long, default_value = fidnet::model::DEMO_NAME)]
    pub weights: String,
    /// Seed for `--weights random`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// auto: a real GPU when there is one, else the CPU (fast executor).
    #[arg(long, value_enum, default_value_t = AutoDeviceArg::Auto)]
    pub device: AutoDeviceArg,
    /// Activation storage precision on the GPU.
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    pub precision: PrecisionArg,
    /// From pixel labels to point labels.
    #[arg(long, value_enum, default_value_t = PostArg::Nla)]
    pub post: PostArg,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    pub adapter: Option<String>,
    /// CPU executor (with --device cpu, and where auto falls back to the CPU).
    #[arg(long, value_enum, default_value_t = CpuExecutorArg::Fast)]
    pub cpu_executor: CpuExecutorArg,
    #[command(flatten)]
    pub sensor: SensorArgs,
    #[command(flatten)]
    pub tuning: TuneFlags,
}

#[derive(Args)]
pub struct TuneArgs {
    /// Weights: a safetensors file, `demo` (the embedded demo model) or `random` (the released shapes, seeded).
    #[arg(long, default_value = "random")]
    pub weights: String,
    /// What to tune: the GPU's convolution kernels, or the fast CPU executor's 3×3 layers (on the
    /// vector path this process runs; cached per CPU model in ~/.cache/fidnet/cpu-tune.tsv).
    #[arg(long, value_enum, default_value_t = TuneDeviceArg::Gpu)]
    pub device: TuneDeviceArg,
    /// Precisions to tune (comma-separated; f32 and f16 on the GPU, f32 and bf16 on the CPU).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "f32")]
    pub precision: Vec<PrecisionArg>,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    pub adapter: Option<String>,
    /// The tune cache file (default: $XDG_CACHE_HOME/fidnet/tune.tsv or ~/.cache/fidnet/tune.tsv;
    /// cpu-tune.tsv beside it for --device cpu).
    #[arg(long)]
    pub tune_cache: Option<PathBuf>,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

#[derive(Args)]
pub struct VerifyArgs {
    /// The scan (default: the bundled sample).
    pub scan: Option<PathBuf>,
    /// A safetensors weight file, `demo` (the embedded demo model) or `random` (released shapes, seeded).
    #[arg(long)]
    pub weights: String,
    /// Seed for `--weights random`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Activation storage precision on the GPU.
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    pub precision: PrecisionArg,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    pub adapter: Option<String>,
    #[command(flatten)]
    pub tuning: TuneFlags,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum TuneDeviceArg {
    Gpu,
    Cpu,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum CpuExecutorArg {
    /// Winograd, blocked layouts, fused epilogues.
    Fast,
    /// The plain direct convolution that `verify` and the golden tests compare against.
    Reference,
}

impl CpuExecutorArg {
    pub fn get(self) -> fidnet::cpu::CpuExecutor {
        match self {
            CpuExecutorArg::Fast => fidnet::cpu::CpuExecutor::Fast,
            CpuExecutorArg::Reference => fidnet::cpu::CpuExecutor::Reference,
        }
    }
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum AutoDeviceArg {
    Auto,
    Gpu,
    Cpu,
}

#[derive(Args)]
pub struct SegmentArgs {
    /// Scans: files, folders of scans, or SemanticKITTI sequence folders (…/sequences/08).
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// A safetensors weight file, `demo` (the embedded demo model) or `random` (released shapes, seeded).
    #[arg(long, default_value = fidnet::model::DEMO_NAME)]
    pub weights: String,
    /// Seed for `--weights random`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// auto: a real GPU when there is one, else the CPU (fast executor; a CPU rasteriser such as
    /// lavapipe is used only when asked for with `gpu`).
    #[arg(long, value_enum, default_value_t = AutoDeviceArg::Auto)]
    pub device: AutoDeviceArg,
    /// f32; f16 activation storage on the GPU; bf16 GEMMs on the CPU (with --device cpu, where the
    /// CPU has AMX-BF16 or AVX512-BF16).
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    pub precision: PrecisionArg,
    /// From pixel labels to point labels.
    #[arg(long, value_enum, default_value_t = PostArg::Nla)]
    pub post: PostArg,
    /// KNN neighbours (1..=search²).
    #[arg(long, default_value_t = 5)]
    pub knn_k: usize,
    /// KNN search window (odd, 1..=15).
    #[arg(long, default_value_t = 5)]
    pub knn_search: usize,
    /// KNN Gaussian sigma (> 0).
    #[arg(long, default_value_t = 1.0)]
    pub knn_sigma: f32,
    /// KNN range cutoff in metres (≥ 0; 0 disables it).
    #[arg(long, default_value_t = 1.0)]
    pub knn_cutoff: f32,
    /// Output folder: NAME.label per scan, or sequences/SS/predictions/NNNNNN.label for sequences.
    #[arg(long, default_value = "fidnet-out")]
    pub out: PathBuf,
    /// Also write pictures beside each .label: NAME.png (range image by class), NAME_bev.png, and
    /// NAME_compare.png (prediction / ground truth / disagreement) when ground truth is found.
    #[arg(long)]
    pub png: bool,
    /// Also write NAME.ply, the labelled cloud coloured by class.
    #[arg(long)]
    pub ply: bool,
    /// Also write the logits as .npy (float32, [20, H, W]): to FILE for a single scan, otherwise as
    /// NAME_logits.npy beside each .label.
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "")]
    pub save_logits: Option<PathBuf>,
    /// Do not evaluate against ground truth found beside the scans.
    #[arg(long)]
    pub no_eval: bool,
    /// The CPU executor when the network runs on the CPU.
    #[arg(long, value_enum, default_value_t = CpuExecutorArg::Fast)]
    pub cpu_executor: CpuExecutorArg,
    /// Stop at the first scan that fails (by default a failing scan is reported and skipped, and the
    /// run exits non-zero at the end with a summary).
    #[arg(long)]
    pub fail_fast: bool,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    pub adapter: Option<String>,
    #[command(flatten)]
    pub sensor: SensorArgs,
    #[command(flatten)]
    pub tuning: TuneFlags,
}

#[derive(Args)]
pub struct BenchArgs {
    /// The scan (default: the bundled sample).
    pub scan: Option<PathBuf>,
    /// Weights: a safetensors file, `demo` (the embedded demo model) or `random` (the released shapes, seeded).
    #[arg(long, default_value = "random")]
    pub weights: String,
    /// f32; f16 activation storage on the GPU; bf16 GEMMs with --cpu (where the CPU has
    /// AMX-BF16 or AVX512-BF16).
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    pub precision: PrecisionArg,
    /// From pixel labels to point labels (KNN with its default parameters).
    #[arg(long, value_enum, default_value_t = PostArg::Nla)]
    pub post: PostArg,
    /// Measured iterations (1..=100000).
    #[arg(long, default_value_t = 20, value_parser = iterations(1))]
    pub iters: usize,
    /// Warm-up iterations (0..=100000).
    #[arg(long, default_value_t = 3, value_parser = iterations(0))]
    pub warmup: usize,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    pub adapter: Option<String>,
    /// List the adapters wgpu finds and exit.
    #[arg(long)]
    pub list_adapters: bool,
    /// Build the GPU pipeline for the scan's size, print every step of one frame (compute passes with
    /// each dispatch's kernel, workgroups, bindings with offsets and uniform bytes; copies, clears and
    /// per-frame writes) and the buffer table, and exit without timing.
    #[arg(long)]
    pub list_dispatches: bool,
    /// Run the cooperative-matrix conv's self-check against the plain kernel (per shape class and
    /// precision), print the results and exit; exits 0 also where cooperative matrices are absent.
    #[arg(long)]
    pub self_check: bool,
    /// Benchmark the CPU instead.
    #[arg(long)]
    pub cpu: bool,
    /// CPU executor for --cpu.
    #[arg(long, value_enum, default_value_t = CpuExecutorArg::Fast)]
    pub cpu_executor: CpuExecutorArg,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub tuning: TuneFlags,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

#[derive(Args)]
pub struct EvalArgs {
    /// Ground truth: a .label file, a labels folder, a sequence folder or a dataset root.
    #[arg(long)]
    pub gt: PathBuf,
    /// Predictions, in the same layout.
    #[arg(long)]
    pub pred: PathBuf,
    /// The scans (for IoU by distance), in the same layout.
    #[arg(long)]
    pub scans: Option<PathBuf>,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Ids that are not SemanticKITTI classes (not keys of learning_map, e.g. 999): `error`
    /// refuses the file naming the count and first point; `warn` scores them as class 0
    /// (unlabeled), as the API does, and reports their count.
    #[arg(long, default_value = "error", value_parser = ["error", "warn"])]
    pub unknown_ids: String,
}

/// Sensor settings shared by every subcommand.
#[derive(Args, Clone)]
pub struct SensorArgs {
    /// Sensor preset (hdl64: SemanticKITTI's HDL-64E; sources in the library's `sensor` module).
    #[arg(long, value_enum, default_value_t = SensorPresetArg::Hdl64)]
    pub sensor: SensorPresetArg,
    /// Image rows (overrides the preset).
    #[arg(long)]
    pub height: Option<u32>,
    /// Image columns (overrides the preset).
    #[arg(long)]
    pub width: Option<u32>,
    /// Upper edge of the vertical FOV in degrees (overrides the preset).
    #[arg(long, allow_hyphen_values = true)]
    pub fov_up: Option<f32>,
    /// Lower edge of the vertical FOV in degrees, e.g. -25 (overrides the preset).
    #[arg(long, allow_hyphen_values = true)]
    pub fov_down: Option<f32>,
    /// Factor bringing the file's intensity to 0..1 (overrides the preset).
    #[arg(long)]
    pub remission_scale: Option<f32>,
    /// Row assignment: auto (ring indices or organized layout when present), spherical, ring.
    #[arg(long, value_enum, default_value_t = ProjectionArg::Auto)]
    pub projection: ProjectionArg,
    /// Scan format, instead of guessing from the extension.
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SensorPresetArg {
    Hdl64,
    Hdl32e,
    Vlp32c,
    #[value(name = "os1-64")]
    Os1_64,
}

impl SensorPresetArg {
    pub fn name(self) -> &'static str {
        match self {
            SensorPresetArg::Hdl64 => "hdl64",
            SensorPresetArg::Hdl32e => "hdl32e",
            SensorPresetArg::Vlp32c => "vlp32c",
            SensorPresetArg::Os1_64 => "os1-64",
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum PostArg {
    /// Nearest label assignment (the authors' default).
    Nla,
    /// RangeNet++ KNN vote (see the --knn-* flags of segment).
    Knn,
    /// Each point takes its pixel's label.
    None,
}

impl PostArg {
    pub fn get(self, knn: KnnParams) -> PostProcess {
        match self {
            PostArg::Nla => PostProcess::Nla,
            PostArg::Knn => PostProcess::Knn(knn),
            PostArg::None => PostProcess::None,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum FormatArg {
    /// KITTI / SemanticKITTI: N×4 float32 (x, y, z, intensity).
    Bin,
    /// nuScenes .pcd.bin: N×5 float32 (x, y, z, intensity, ring).
    Nuscenes,
    /// PCD, ascii or binary.
    Pcd,
    /// PLY, ascii or binary little-endian.
    Ply,
}

impl FormatArg {
    pub fn get(self) -> ScanFormat {
        match self {
            FormatArg::Bin => ScanFormat::KittiBin,
            FormatArg::Nuscenes => ScanFormat::NuScenesBin,
            FormatArg::Pcd => ScanFormat::Pcd,
            FormatArg::Ply => ScanFormat::Ply,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ProjectionArg {
    Auto,
    Spherical,
    Ring,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum DeviceArg {
    Cpu,
    Gpu,
}

impl SensorArgs {
    pub fn sensor(&self) -> Result<Sensor> {
        let mut s = Sensor::preset(self.sensor.name())?.with_overrides(&SensorOverrides {
            height: self.height,
            width: self.width,
            fov_up_deg: self.fov_up,
            fov_down_deg: self.fov_down,
            remission_scale: self.remission_scale,
        });
        s.projection = match self.projection {
            ProjectionArg::Auto => ProjectionChoice::Auto,
            ProjectionArg::Spherical => ProjectionChoice::Spherical,
            ProjectionArg::Ring => ProjectionChoice::Ring,
        };
        s.validate()?;
        Ok(s)
    }

    pub fn read(&self, path: &Path) -> Result<Scan> {
        read_scan(path, self.format.map(FormatArg::get))
    }
}

#[derive(Args)]
pub struct ProjectArgs {
    /// The scan (.bin, .pcd.bin, .pcd, .ply).
    pub scan: PathBuf,
    /// Write the input tensor as .npy (float32, C order, shape [C, H, W]).
    #[arg(long)]
    pub save_input: Option<PathBuf>,
    /// Write a PNG of the range image.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Where to compute it.
    #[arg(long, value_enum, default_value_t = DeviceArg::Cpu)]
    pub device: DeviceArg,
    /// Build the 5-channel input (no normals).
    #[arg(long)]
    pub no_normals: bool,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

/// A count of iterations from `min` to [`fidnet::limits::MAX_BENCH_ITERS`].
fn iterations(min: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new()
        .range(min..=fidnet::limits::MAX_BENCH_ITERS as u64)
}

/// `fidnet bag`.
#[cfg(feature = "bag")]
#[derive(Args)]
pub struct BagArgs {
    /// The input bag (rosbag2 MCAP; zstd/lz4 chunks or none).
    pub input: PathBuf,
    /// The sensor_msgs/msg/PointCloud2 topic to segment.
    #[arg(long)]
    pub topic: String,
    /// The output bag (default: INPUT_STEM.fidnet.mcap beside the input).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Namespace of the output topics: NS/output/pointcloud/{segmentation,visualization,filtered}.
    #[arg(long, default_value = "/fidnet")]
    pub namespace: String,
    /// Also write NS/output/pointcloud/filtered: the input's points without these classes (names
    /// or learning ids, comma-separated, e.g. `road,sidewalk,parking`).
    #[arg(long)]
    pub filter: Option<String>,
    /// Also write NNNNNN.label per scan (SemanticKITTI ids, as `fidnet segment` writes).
    #[arg(long)]
    pub labels_dir: Option<PathBuf>,
    /// Also write NNNNNN_bev.png per scan into this folder: the visualization cloud of the output
    /// bag seen from above (read back from the written bag).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Write the output chunks uncompressed (default zstd).
    #[arg(long)]
    pub no_compression: bool,
    #[command(flatten)]
    pub pipeline: StreamPipelineArgs,
}

/// `fidnet node`.
#[cfg(feature = "ros")]
#[derive(Args)]
pub struct NodeArgs {
    /// Node name; its private namespace `~` is /NAME.
    #[arg(long, default_value = "fidnet")]
    pub name: String,
    /// The input PointCloud2 topic (default ~/input/pointcloud, i.e. /NAME/input/pointcloud).
    #[arg(long)]
    pub input: Option<String>,
    /// ROS domain id (default: $ROS_DOMAIN_ID or 0).
    #[arg(long)]
    pub domain_id: Option<u32>,
    /// Also publish ~/output/pointcloud/filtered without these classes (names or ids, comma-separated).
    #[arg(long)]
    pub filter: Option<String>,
    /// Zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447, the rmw_zenoh router).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable; none by default).
    #[arg(long)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration to start from (endpoints and scouting are still set from the flags).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Exit after this many clouds (default: run until stopped).
    #[arg(long)]
    pub max_clouds: Option<usize>,
    #[command(flatten)]
    pub pipeline: StreamPipelineArgs,
}

/// `fidnet web`: the static site (page, runtime, plans) for WebGPU hosts.
#[derive(Args)]
pub struct WebArgs {
    /// The folder to write the site into (must not exist, or be empty).
    #[arg(long, required_unless_present_any = ["kernels", "list_kernels", "schema"])]
    pub out: Option<PathBuf>,
    /// Instead of a site, write every kernel of the kernel set (WGSL for WebGPU, overrides, entry
    /// point, explicit layout, WebGPU features) to this JSON file.
    #[arg(long, conflicts_with = "out")]
    pub kernels: Option<PathBuf>,
    /// Instead of a site, print the label of every kernel of the kernel set, one a line.
    #[arg(long, conflicts_with_all = ["out", "kernels"])]
    pub list_kernels: bool,
    /// Instead of a site, write the frame plan's JSON Schema (the site's `plan.schema.json`) to
    /// this file.
    #[arg(long, conflicts_with_all = ["out", "kernels", "list_kernels"])]
    pub schema: Option<PathBuf>,
    /// Weights: a safetensors file, `demo` (the embedded demo model) or `random`.
    #[arg(long, default_value = "demo")]
    pub weights: String,
    /// Image sizes to plan, HEIGHTxWIDTH, comma-separated; the first is the page's default.
    #[arg(long, default_value = "64x2048,64x512", value_delimiter = ',')]
    pub size: Vec<String>,
    /// Most points of a scan the site segments (buffers are sized for it).
    #[arg(long, default_value_t = 200_000)]
    pub max_points: u32,
    /// The sample scan offered on the page (default: the bundled sample, embedded in the binary).
    #[arg(long)]
    pub sample: Option<PathBuf>,
    /// The adapter that plans the frames (name contains this); plans use WebGPU's default limits.
    #[arg(long)]
    pub adapter: Option<String>,
}

/// Where `fidnet train` runs.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum TrainDeviceArg {
    /// The CPU reference backward.
    Cpu,
}

/// How a fresh model's weights are drawn.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum InitArg {
    /// PyTorch's own initialisation of the modules (the authors' model sets none).
    Kaiming,
}

/// A fresh model's architecture.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum ArchArg {
    /// The released model's widths.
    Released,
    /// The demo model's (every width a quarter).
    Demo,
}

impl ArchArg {
    pub fn get(self) -> fidnet::train::init::Arch {
        match self {
            ArchArg::Released => fidnet::train::init::Arch::Released,
            ArchArg::Demo => fidnet::train::init::Arch::Demo,
        }
    }
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum OptimizerArg {
    /// AdamW (β 0.9/0.999, ε 1e-8), decoupled weight decay: the authors'.
    Adamw,
    /// Plain SGD (no momentum), weight decay added to the gradient.
    Sgd,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum ScheduleArg {
    /// The authors' rate per pair of epochs (4e-4 … 2e-3 … 2e-4), 26 epochs by default.
    Authors,
    /// The paper's one-cycle (cosine, peak 2e-3), 30 epochs by default.
    Onecycle,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum AugmentArg {
    /// x and y sign flips (p = 0.5 each), a roll by 100..=W−100 columns.
    Authors,
    /// None.
    None,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum OnOffArg {
    On,
    Off,
}

/// The recipe flags a resumed run takes from its run.json (so they conflict with --resume).
const RECIPE_FLAGS: [&str; 26] = [
    "data",
    "out",
    "val",
    "weights",
    "init",
    "arch",
    "seed",
    "epochs",
    "steps",
    "batch",
    "optimizer",
    "lr_schedule",
    "lr",
    "weight_decay",
    "augment",
    "shuffle",
    "crop_width",
    "save_every",
    "sensor",
    "height",
    "width",
    "fov_up",
    "fov_down",
    "remission_scale",
    "projection",
    "format",
];

/// `fidnet train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Training scans with their .label ground truth: files, folders, SemanticKITTI sequences.
    #[arg(required_unless_present_any = ["resume", "dry_run"])]
    pub data: Vec<PathBuf>,
    /// The run folder to create (must not exist, or be empty).
    #[arg(long, required_unless_present_any = ["resume", "dry_run"])]
    pub out: Option<PathBuf>,
    /// Print the memory one training step on the GPU needs at this size (the sensor's rows by
    /// --crop-width or its columns) and batch, by category, and stop: no data read, nothing written.
    #[arg(long, conflicts_with = "resume")]
    pub dry_run: bool,
    /// Go on with the run in this folder from its last complete checkpoint, with its own settings.
    #[arg(long, value_name = "RUN", conflicts_with_all = RECIPE_FLAGS)]
    pub resume: Option<PathBuf>,
    /// Validation scans, segmented and scored after each epoch (mIoU and per class).
    #[arg(long, num_args = 1..)]
    pub val: Vec<PathBuf>,
    /// Fine-tune from these weights: a safetensors file (converted checkpoint, fidnet checkpoint)
    /// or `demo`.
    #[arg(long, conflicts_with = "init")]
    pub weights: Option<String>,
    /// Start from fresh weights instead (with --arch).
    #[arg(long, value_enum)]
    pub init: Option<InitArg>,
    /// The architecture of fresh weights.
    #[arg(long, value_enum, default_value_t = ArchArg::Released, requires = "init", conflicts_with = "weights")]
    pub arch: ArchArg,
    /// Seed of the scan order, the augmentation and fresh weights.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Epochs (default: 26 with the authors' schedule, 30 with onecycle).
    #[arg(long, conflicts_with = "steps")]
    pub epochs: Option<u64>,
    /// Optimizer steps instead of epochs.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Scans per step.
    #[arg(long, default_value_t = fidnet::train::recipe::AUTHORS_BATCH)]
    pub batch: usize,
    #[arg(long, value_enum, default_value_t = OptimizerArg::Adamw)]
    pub optimizer: OptimizerArg,
    /// The learning-rate schedule.
    #[arg(long, value_enum, default_value_t = ScheduleArg::Authors)]
    pub lr_schedule: ScheduleArg,
    /// A constant learning rate instead of the schedule.
    #[arg(long, conflicts_with = "lr_schedule")]
    pub lr: Option<f64>,
    /// Weight decay (AdamW's decoupled; SGD's L2).
    #[arg(long, default_value_t = fidnet::train::recipe::AUTHORS_WEIGHT_DECAY)]
    pub weight_decay: f64,
    #[arg(long, value_enum, default_value_t = AugmentArg::Authors)]
    pub augment: AugmentArg,
    /// on: a new seeded order every epoch; off: the order given, each folder sorted by name.
    #[arg(long, value_enum, default_value_t = OnOffArg::On)]
    pub shuffle: OnOffArg,
    /// Train on a random window of N columns of each image (after the roll) instead of all of it.
    #[arg(long, value_name = "N")]
    pub crop_width: Option<usize>,
    /// A checkpoint every N steps instead of after each epoch.
    #[arg(long, value_name = "N")]
    pub save_every: Option<u64>,
    #[arg(long, value_enum, default_value_t = TrainDeviceArg::Cpu)]
    pub device: TrainDeviceArg,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

impl TrainArgs {
    /// The recipe the flags describe.
    pub fn recipe(&self) -> fidnet::train::recipe::Recipe {
        use fidnet::train::data::{Augment, Shuffle};
        use fidnet::train::recipe::{Length, OptimizerKind, Recipe, Schedule};
        let base = match self.lr_schedule {
            ScheduleArg::Authors => Recipe::authors(),
            ScheduleArg::Onecycle => Recipe::paper(),
        };
        let length = match (self.steps, self.epochs) {
            (Some(s), _) => Length::Steps(s),
            (None, Some(e)) => Length::Epochs(e),
            (None, None) => base.length,
        };
        Recipe {
            length,
            batch: self.batch,
            optimizer: match self.optimizer {
                OptimizerArg::Adamw => OptimizerKind::AdamW,
                OptimizerArg::Sgd => OptimizerKind::Sgd,
            },
            schedule: self
                .lr
                .map_or(base.schedule, |lr| Schedule::Constant { lr }),
            weight_decay: self.weight_decay,
            augment: match self.augment {
                AugmentArg::Authors => Augment::Authors,
                AugmentArg::None => Augment::None,
            },
            shuffle: match self.shuffle {
                OnOffArg::On => Shuffle::On,
                OnOffArg::Off => Shuffle::Off,
            },
            crop_width: self.crop_width,
            seed: self.seed,
        }
    }

    /// Where the weights start: `--weights` or `--init` (one of them is needed).
    pub fn init(&self) -> Result<fidnet::train::Init> {
        match (&self.weights, self.init) {
            (Some(path), _) => Ok(fidnet::train::Init::Weights { path: path.clone() }),
            (None, Some(InitArg::Kaiming)) => Ok(fidnet::train::Init::Kaiming {
                arch: self.arch.get(),
            }),
            (None, None) => Err(fidnet::Error::InvalidSetting(
                "say where the weights start: --weights W (fine-tuning) or --init kaiming \
                 --arch released|demo (from scratch)"
                    .into(),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    /// clap's own check of the definitions (every id a conflict or requirement names exists, …),
    /// which release builds skip at run time.
    #[test]
    fn the_command_line_definitions_are_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
