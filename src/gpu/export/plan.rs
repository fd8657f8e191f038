//! The frame plan's JSON: the types `fidnet web` serialises and the native plan player
//! ([`super::player`]) reads back, and their JSON Schema (`plan.schema.json`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::kernels::KernelJson;
use super::FORMAT_VERSION;

/// The frame plan of one image size (`plan-HxW.json`); its JSON Schema is [`plan_schema`].
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Plan {
    /// `fidnet-plan`.
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// Length of the data file.
    pub data_bytes: u64,
    /// The variants, most capable first.
    pub variants: Vec<Variant>,
}

/// One variant of a plan: its kernels, buffers, bind groups, frame steps and outputs.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Variant {
    /// Shown by the page (`f32`, `f16`).
    pub name: String,
    /// WebGPU features its kernels need.
    pub requires: Vec<String>,
    /// The fixed subgroup size its subgroup kernels were built for (`null`: any).
    pub subgroup_size: Option<u32>,
    /// Most points of a frame.
    pub max_points: u32,
    /// The kernels its dispatches name, by index.
    pub kernels: Vec<KernelJson>,
    /// The buffer table, by index.
    pub buffers: Vec<BufferJson>,
    /// The bind groups, by index.
    pub bind_groups: Vec<BindGroupJson>,
    /// The frame's steps in order.
    pub frame: Vec<Step>,
    /// Where the results lie.
    pub output: Output,
}

/// One buffer of the table.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct BufferJson {
    /// Its label.
    pub label: String,
    /// Allocated bytes.
    pub size: u64,
    /// `GPUBufferUsage` bits.
    pub usage: u32,
    /// What it holds (`BufferCategory::name`).
    pub category: String,
    /// Where its initial contents lie in the data file (`null`: none).
    pub init: Option<Range>,
}

/// Bytes of the data file.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
pub struct Range {
    /// First byte.
    pub offset: u64,
    /// Bytes.
    pub size: u64,
}

/// One bind group: a kernel's layout and the buffer region of each binding.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct BindGroupJson {
    /// Index in the variant's kernels.
    pub kernel: u32,
    /// Its bindings.
    pub entries: Vec<BindEntry>,
}

/// One binding of a bind group.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
pub struct BindEntry {
    /// Binding number.
    pub binding: u32,
    /// Index in the buffer table.
    pub buffer: u32,
    /// First byte.
    pub offset: u64,
    /// Bytes bound.
    pub size: u64,
}

/// One step of a frame, tagged by `op`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum Step {
    /// A queue write before the frame's commands: `value` (a symbol the host fills in: `points`,
    /// `pointCount`) or `bytes`.
    #[serde(rename_all = "camelCase")]
    Write {
        /// Buffer index.
        buffer: u32,
        /// First byte.
        offset: u64,
        /// The symbol written.
        #[serde(skip_serializing_if = "Option::is_none")]
        value: Option<WriteSymbol>,
        /// The bytes written.
        #[serde(skip_serializing_if = "Option::is_none")]
        bytes: Option<Vec<u8>>,
    },
    /// `clearBuffer`.
    #[serde(rename_all = "camelCase")]
    Clear {
        /// Buffer index.
        buffer: u32,
        /// First byte.
        offset: u64,
        /// Bytes cleared.
        size: u64,
    },
    /// `copyBufferToBuffer` of `size + perPoint · points` bytes.
    #[serde(rename_all = "camelCase")]
    Copy {
        /// Source buffer index.
        src: u32,
        /// Source offset.
        src_offset: u64,
        /// Destination buffer index.
        dst: u32,
        /// Destination offset.
        dst_offset: u64,
        /// Fixed bytes.
        size: u64,
        /// Bytes per point of the frame.
        per_point: u64,
    },
    /// A compute pass.
    #[serde(rename_all = "camelCase")]
    Pass {
        /// Its label (the stage).
        label: String,
        /// Its dispatches in order.
        dispatches: Vec<Dispatch>,
    },
}

/// What a `write` step writes that the host knows only per frame.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub enum WriteSymbol {
    /// The frame's points (x, y, z, intensity f32 each).
    Points,
    /// The frame's point count (u32).
    PointCount,
}

/// One dispatch of a pass.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Dispatch {
    /// Index in the variant's kernels.
    pub kernel: u32,
    /// Index in the variant's bind groups.
    pub bind_group: u32,
    /// Its grid.
    pub workgroups: WorkgroupsJson,
}

/// Fixed workgroup counts `[x, y, z]`, or the per-point rule the host folds with the frame's point
/// count.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum WorkgroupsJson {
    /// `[x, y, z]`.
    Fixed([u32; 3]),
    /// `{perPoint: {...}}`.
    #[serde(rename_all = "camelCase")]
    PerPoint {
        /// The rule.
        per_point: PerPointRule,
    },
}

/// `g = ⌈n · invocations / group⌉` workgroups as `[min(g, maxX), ⌈g / x⌉, 1]`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct PerPointRule {
    /// Invocations per point.
    pub invocations: u32,
    /// Invocations per workgroup.
    pub group: u32,
    /// Most workgroups along x.
    pub max_x: u32,
}

/// Where the host reads a frame's results.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Output {
    /// The learning class of every point (u32).
    pub labels: At,
    /// The non-finite-logits flag (u32, 0 = none).
    pub non_finite: At,
    /// The learning class of every pixel (u32, H×W).
    pub pixel_labels: At,
    /// The range image (f32, H×W).
    pub range: At,
    /// The logits.
    pub logits: Logits,
}

/// A place in a buffer.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
pub struct At {
    /// Buffer index.
    pub buffer: u32,
    /// First byte.
    pub offset: u64,
}

/// Where the logits lie: chunks C4HW4 (4-channel blocks of H×W pixels) of `element`, as
/// [`crate::gpu::network::GpuNetwork::read_logits`] reads them.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct Logits {
    /// Classes.
    pub classes: u32,
    /// `f32` or `f16`.
    pub element: String,
    /// `c4hw4`.
    pub layout: String,
    /// The chunks, by channel.
    pub chunks: Vec<LogitsChunk>,
}

/// Channels `c0 … c0+count-1` at `offset` of `buffer`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
pub struct LogitsChunk {
    /// Buffer index.
    pub buffer: u32,
    /// First byte.
    pub offset: u64,
    /// First channel.
    pub c0: u32,
    /// Channels.
    pub count: u32,
}

/// The JSON Schema of [`Plan`] (draft 2020-12, derived from the structs), with `format` and
/// `version` fixed to `fidnet-plan` and [`FORMAT_VERSION`] (`fidnet web` writes it as
/// `plan.schema.json`; the browser runtime validates every plan against it and reads the version
/// from it).
pub fn plan_schema() -> serde_json::Value {
    let mut schema = schemars::schema_for!(Plan).to_value();
    if let Some(props) = schema.get_mut("properties").and_then(|p| p.as_object_mut()) {
        props.insert(
            "format".into(),
            serde_json::json!({ "type": "string", "const": "fidnet-plan" }),
        );
        props.insert(
            "version".into(),
            serde_json::json!({ "type": "integer", "const": FORMAT_VERSION }),
        );
    }
    schema
}
