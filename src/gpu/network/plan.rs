//! Lowering [`Network`] to the GPU's steps: plain data, made and tested without a device.
//!
//! Every layer becomes a [`Step::Conv`], except the FID head. Its first layer reads the concatenation
//! `[x, x_1, up(x_2), …]`, which is never materialised: it is the sum of one 1×1 conv per source.
//! The head (that layer and the 1×1 layers after it) is pixel-local, so it runs in row bands: each band
//! gathers its rows of the full-resolution sources ([`Step::CopyRows`]), accumulates their 1×1
//! slices, adds the upsampled coarse partials ([`Step::FidAdd`]; each coarse slice is convolved at its
//! own resolution as soon as its source's other readers are done) and runs the rest of the head, then
//! scatters its logits rows. Neither the 1024-channel concatenation nor the 512-channel head
//! activation ever exists at full size.
//!
//! The plan also knows each step's reads and writes (hence tensor lifetimes, see
//! [`Plan::lifetimes`]), its stage name and its floating-point operations.

use crate::error::{Error, Result};
use crate::model::{stage_of, Activation, Network, TensorId, INPUT};

/// How many coarse partials one [`Step::FidAdd`] adds (the sources `fid_upsample_add.wgsl` binds).
pub const FID_SOURCES: usize = 3;

/// The largest head band, in bytes of its widest tensor.
pub const BAND_BYTES: u64 = 32 << 20;

/// How a tensor is split into channel chunks (each one binding).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Chunking {
    /// Split at the binding budget ([`Budget::max_binding`]).
    Binding,
    /// One binding, read whole by its kernel (the input and the logits: 8 and 20 channels); limited
    /// only by the device ([`Budget::device_max`]).
    Whole,
    /// The head's chunking ([`Plan::head_chunk`]), shared by head bands and coarse partials so that
    /// their chunks line up.
    Head,
}

/// A tensor of the plan: the network's own, or one the lowering made (bands, partials).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlanTensor {
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// How it is split into bindings.
    pub chunking: Chunking,
}

/// Byte limits the lowering sizes bands and chunks by.
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    /// Bytes of one stored element (4 channels of one pixel).
    pub element_bytes: u64,
    /// Largest binding a chunked tensor may use (the device's, or less in tests).
    pub max_binding: u64,
    /// Largest binding the device allows.
    pub device_max: u64,
}

impl Budget {
    /// Channels per chunk so that one chunk of an `h × w` tensor fits `limit` bytes; a multiple of 4.
    pub fn chunk_channels(&self, channels: usize, h: usize, w: usize, limit: u64) -> Result<usize> {
        let per_block = (h * w) as u64 * self.element_bytes;
        let blocks = (limit / per_block.max(1)) as usize;
        if blocks == 0 {
            return Err(Error::Limit {
                what: format!("a {h}×{w} feature map's storage binding per 4 channels"),
                limit: format!("{limit} bytes (the device's storage binding limit)"),
                found: format!("{per_block} bytes"),
            });
        }
        Ok((blocks * 4).min(channels.div_ceil(4) * 4))
    }
}

/// One convolution dispatch group: a layer, or one input slice of the head's first layer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConvStep {
    /// Index into [`Network::convs`].
    pub conv: usize,
    /// Input slice of that layer (0 unless it is the head's first layer).
    pub slice: usize,
    /// Input tensor.
    pub input: TensorId,
    /// Output tensor.
    pub output: TensorId,
    /// Added in the epilogue.
    pub residual: Option<TensorId>,
    /// 1 or 2.
    pub stride: usize,
    /// LeakyReLU in the epilogue.
    pub leaky: bool,
    /// `output += conv` instead of `output = conv`.
    pub accumulate: bool,
    /// Bias, residual and activation.
    pub epilogue: bool,
}

/// `target ← act(target + bias + Σ up(partials))`; `target` holds rows `row0..` of `full_h`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FidAddStep {
    /// The head's first layer.
    pub conv: usize,
    /// The band accumulated into.
    pub target: TensorId,
    /// Coarse partial sums (at most [`FID_SOURCES`]).
    pub partials: Vec<TensorId>,
    /// Add the head bias.
    pub bias: bool,
    /// LeakyReLU after adding.
    pub leaky: bool,
    /// First image row of the band.
    pub row0: usize,
    /// Rows of the full image.
    pub full_h: usize,
}

/// Rows `src_row0 .. + rows` of `src` into rows `dst_row0 ..` of `dst` (same width and channels).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CopyRowsStep {
    /// The layer the copy belongs to (for its stage).
    pub conv: usize,
    /// Source tensor.
    pub src: TensorId,
    /// Destination tensor.
    pub dst: TensorId,
    /// First source row.
    pub src_row0: usize,
    /// First destination row.
    pub dst_row0: usize,
    /// Rows copied.
    pub rows: usize,
}

/// A GPU step before buffers are assigned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Step {
    /// Planar f32 input → C4HW4 [`INPUT`].
    Pack,
    /// A convolution.
    Conv(ConvStep),
    /// The head's upsample-and-add epilogue.
    FidAdd(FidAddStep),
    /// A row copy (head bands).
    CopyRows(CopyRowsStep),
    /// Logits → labels.
    Argmax,
}

impl Step {
    /// Tensors the step reads (an accumulating conv reads its output).
    pub fn reads(&self, logits: TensorId) -> Vec<TensorId> {
        match self {
            Step::Pack => vec![],
            Step::Conv(c) => {
                let mut r = vec![c.input];
                r.extend(c.residual);
                if c.accumulate {
                    r.push(c.output);
                }
                r
            }
            Step::FidAdd(f) => {
                let mut r = f.partials.clone();
                r.push(f.target);
                r
            }
            Step::CopyRows(c) => vec![c.src],
            Step::Argmax => vec![logits],
        }
    }

    /// The tensor the step writes.
    pub fn writes(&self) -> Option<TensorId> {
        match self {
            Step::Pack => Some(INPUT),
            Step::Conv(c) => Some(c.output),
            Step::FidAdd(f) => Some(f.target),
            Step::CopyRows(c) => Some(c.dst),
            Step::Argmax => None,
        }
    }

    /// The stage of the timing table the step belongs to.
    pub fn stage(&self, net: &Network) -> String {
        match self {
            Step::Pack => "input".into(),
            Step::Argmax => "argmax".into(),
            Step::Conv(ConvStep { conv, .. })
            | Step::FidAdd(FidAddStep { conv, .. })
            | Step::CopyRows(CopyRowsStep { conv, .. }) => stage_of(&net.convs[*conv].name),
        }
    }
}

/// The network lowered for one input size and byte budget.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Every tensor: the network's ([`Network::tensors`], same ids) then the lowering's.
    pub tensors: Vec<PlanTensor>,
    /// The steps in execution order.
    pub steps: Vec<Step>,
    /// Rows per head band (the image height without a banded head).
    pub band_rows: usize,
    /// Channels per chunk of [`Chunking::Head`] tensors.
    pub head_chunk: usize,
    /// The logits tensor.
    pub logits: TensorId,
}

/// The FID head: its first layer, the chain of layers after it, and how its sources split.
struct Head {
    first: usize,
    chain: Vec<usize>,
    pixel_local: bool,
    /// Input slices at the output resolution.
    fine: Vec<usize>,
    /// `(slice, partial tensor)` of the coarse input slices.
    coarse: Vec<(usize, TensorId)>,
    /// `(layer after which, slice)`: when each coarse partial is convolved.
    triggers: Vec<(usize, usize)>,
}

/// The state of one lowering.
struct Lowering<'a> {
    net: &'a Network,
    budget: Budget,
    height: usize,
    width: usize,
    tensors: Vec<PlanTensor>,
    steps: Vec<Step>,
}

impl Plan {
    /// Lowers `net` for `height × width` inputs.
    pub fn lower(net: &Network, height: usize, width: usize, budget: Budget) -> Result<Plan> {
        if height == 0 || width == 0 {
            return Err(Error::InvalidSetting("empty input size".into()));
        }
        let mut l = Lowering::new(net, height, width, budget);
        let head = l.find_head()?;
        let band_rows = match &head {
            Some(h) if h.pixel_local => l.band_rows(h),
            _ => height,
        };
        l.steps.push(Step::Pack);
        for i in 0..net.convs.len() {
            match &head {
                None => l.steps.push(layer_step(net, i)),
                Some(h) if h.chain.contains(&i) => {}
                Some(h) if i == h.first => l.head_bands(h, band_rows),
                Some(h) => {
                    l.steps.push(layer_step(net, i));
                    l.coarse_partials_after(h, i);
                }
            }
        }
        l.steps.push(Step::Argmax);
        let head_chunk = match &head {
            Some(h) => budget.chunk_channels(
                net.convs[h.first].cout,
                band_rows,
                width,
                budget.max_binding,
            )?,
            None => 4,
        };
        Ok(Plan {
            tensors: l.tensors,
            steps: l.steps,
            band_rows,
            head_chunk,
            logits: net.logits(),
        })
    }

    /// Channels per chunk of tensor `t` under `budget`.
    pub fn chunk_channels(&self, t: TensorId, budget: &Budget) -> Result<usize> {
        let p = &self.tensors[t];
        match p.chunking {
            Chunking::Head => Ok(self.head_chunk),
            Chunking::Whole => budget.chunk_channels(p.channels, p.h, p.w, budget.device_max),
            Chunking::Binding => budget.chunk_channels(p.channels, p.h, p.w, budget.max_binding),
        }
    }

    /// `(first step writing, last step reading)` of every tensor the plan writes (`None` for the
    /// others); tensors in `pinned` live to the end (`usize::MAX`), as does the input.
    pub fn lifetimes(&self, pinned: &[TensorId]) -> Vec<Option<(usize, usize)>> {
        let n = self.tensors.len();
        let (mut first, mut last) = (vec![None; n], vec![None; n]);
        for (s, step) in self.steps.iter().enumerate() {
            for t in step.reads(self.logits) {
                last[t] = Some(s);
            }
            if let Some(t) = step.writes() {
                first[t].get_or_insert(s);
            }
        }
        (0..n)
            .map(|t| {
                let start = first[t]?;
                let end = if t == INPUT || pinned.contains(&t) {
                    usize::MAX
                } else {
                    last[t].unwrap_or(start).max(start)
                };
                Some((start, end))
            })
            .collect()
    }

    /// Pairs of distinct tensors that one step reads and writes: they cannot share a buffer (wgpu
    /// forbids a buffer bound read-only and read-write in one dispatch).
    pub fn conflicts(&self) -> Vec<(TensorId, TensorId)> {
        let mut out = vec![];
        for step in &self.steps {
            let Some(w) = step.writes() else { continue };
            for r in step.reads(self.logits) {
                if r != w && !out.contains(&(r, w)) {
                    out.push((r, w));
                }
            }
        }
        out
    }

    /// Floating-point operations of `step` (2·M·N·K of its convolution; 0 for the others).
    pub fn step_flops(&self, net: &Network, step: &Step) -> u64 {
        let Step::Conv(c) = step else { return 0 };
        let layer = &net.convs[c.conv];
        let (i, o) = (&self.tensors[c.input], &self.tensors[c.output]);
        2 * (o.h * o.w) as u64 * layer.cout as u64 * (i.channels * layer.kernel.pow(2)) as u64
    }

    /// Floating-point operations per stage, in execution order.
    pub fn stage_flops(&self, net: &Network) -> Vec<(String, u64)> {
        let mut out: Vec<(String, u64)> = vec![];
        for step in &self.steps {
            let (stage, flops) = (step.stage(net), self.step_flops(net, step));
            match out.iter_mut().find(|(n, _)| *n == stage) {
                Some(e) => e.1 += flops,
                None => out.push((stage, flops)),
            }
        }
        out
    }
}

/// A whole layer as a [`Step::Conv`].
fn layer_step(net: &Network, i: usize) -> Step {
    let c = &net.convs[i];
    Step::Conv(ConvStep {
        conv: i,
        slice: 0,
        input: c.inputs[0],
        output: c.output,
        residual: c.residual,
        stride: c.stride,
        leaky: c.activation == Activation::LeakyRelu,
        accumulate: false,
        epilogue: true,
    })
}

impl<'a> Lowering<'a> {
    fn new(net: &'a Network, height: usize, width: usize, budget: Budget) -> Self {
        let shapes = net.shapes(height, width);
        let logits = net.logits();
        let tensors = net
            .tensors
            .iter()
            .enumerate()
            .map(|(t, info)| PlanTensor {
                channels: info.channels,
                h: shapes[t].0,
                w: shapes[t].1,
                chunking: if t == INPUT || t == logits {
                    Chunking::Whole
                } else {
                    Chunking::Binding
                },
            })
            .collect();
        Lowering {
            net,
            budget,
            height,
            width,
            tensors,
            steps: vec![],
        }
    }

    fn new_tensor(&mut self, channels: usize, h: usize, w: usize, chunking: Chunking) -> TensorId {
        self.tensors.push(PlanTensor {
            channels,
            h,
            w,
            chunking,
        });
        self.tensors.len() - 1
    }

    /// The head (the first layer with several inputs), its chain and its coarse partials.
    fn find_head(&mut self) -> Result<Option<Head>> {
        let net = self.net;
        let Some(first) = net.convs.iter().position(|c| c.inputs.len() > 1) else {
            return Ok(None);
        };
        // The layers after the head's first form a chain of 1×1 stride-1 layers ending in the logits.
        let mut chain = vec![];
        let mut prev = net.convs[first].output;
        for (j, c) in net.convs.iter().enumerate().skip(first + 1) {
            if c.inputs == [prev] && c.residual.is_none() {
                chain.push(j);
                prev = c.output;
            }
        }
        if chain.len() != net.convs.len() - first - 1 {
            return Err(Error::Internal(
                "unsupported topology: layers after the head that do not form a chain".into(),
            ));
        }
        let pixel_local = prev == net.logits()
            && chain
                .iter()
                .all(|&j| net.convs[j].kernel == 1 && net.convs[j].stride == 1);
        let mut head = Head {
            first,
            chain,
            pixel_local,
            fine: vec![],
            coarse: vec![],
            triggers: vec![],
        };
        self.split_sources(&mut head);
        Ok(Some(head))
    }

    /// Sorts the head's input slices into fine and coarse ones; a coarse one gets a partial tensor
    /// and the layer after which it is convolved (when its source has no other reader left).
    fn split_sources(&mut self, head: &mut Head) {
        let net = self.net;
        let hc = &net.convs[head.first];
        let out = self.tensors[hc.output];
        for (k, &src) in hc.inputs.iter().enumerate() {
            let s = self.tensors[src];
            if (s.h, s.w) == (out.h, out.w) {
                head.fine.push(k);
                continue;
            }
            let id = self.new_tensor(hc.cout, s.h, s.w, Chunking::Head);
            head.coarse.push((k, id));
            let trigger = net
                .convs
                .iter()
                .enumerate()
                .filter(|(j, c)| {
                    *j != head.first && (c.inputs.contains(&src) || c.residual == Some(src))
                })
                .map(|(j, _)| j)
                .chain(net.convs.iter().position(|c| c.output == src))
                .max()
                .unwrap_or(0);
            head.triggers.push((trigger, k));
        }
    }

    /// Band height: the largest head tensor band within [`BAND_BYTES`] and the binding budget.
    fn band_rows(&self, head: &Head) -> usize {
        let net = self.net;
        let widest = std::iter::once(net.convs[head.first].cout)
            .chain(head.chain.iter().map(|&j| net.convs[j].cout))
            .chain(
                net.convs[head.first]
                    .inputs
                    .iter()
                    .map(|&t| net.tensors[t].channels),
            )
            .max()
            .unwrap_or(4);
        let per_row = (widest.div_ceil(4) * self.width) as u64 * self.budget.element_bytes;
        let budget = self.budget.max_binding.min(BAND_BYTES);
        ((budget / per_row.max(1)) as usize).clamp(1, self.height)
    }

    /// The coarse partials whose sources are done after layer `i`.
    fn coarse_partials_after(&mut self, head: &Head, i: usize) {
        let hc = &self.net.convs[head.first];
        for &(trigger, k) in &head.triggers {
            if trigger != i {
                continue;
            }
            let target = head.coarse.iter().find(|c| c.0 == k).map_or(0, |c| c.1);
            self.steps.push(Step::Conv(ConvStep {
                conv: head.first,
                slice: k,
                input: hc.inputs[k],
                output: target,
                residual: None,
                stride: 1,
                leaky: false,
                accumulate: false,
                epilogue: false,
            }));
        }
    }

    /// The whole head, band by band.
    fn head_bands(&mut self, head: &Head, band_rows: usize) {
        for r0 in (0..self.height).step_by(band_rows) {
            let rows = band_rows.min(self.height - r0);
            let band = self.head_first_layer(head, r0, rows);
            self.head_chain(head, band, r0, rows);
        }
    }

    /// The head's first layer on rows `r0 .. r0 + rows`: fine slices, then the coarse partials.
    fn head_first_layer(&mut self, head: &Head, r0: usize, rows: usize) -> TensorId {
        let net = self.net;
        let hc = &net.convs[head.first];
        let act = hc.activation == Activation::LeakyRelu;
        let band = self.new_tensor(hc.cout, rows, self.width, Chunking::Head);
        for (pos, &k) in head.fine.iter().enumerate() {
            let src = hc.inputs[k];
            let band_in = self.new_tensor(
                net.tensors[src].channels,
                rows,
                self.width,
                Chunking::Binding,
            );
            self.steps.push(Step::CopyRows(CopyRowsStep {
                conv: head.first,
                src,
                dst: band_in,
                src_row0: r0,
                dst_row0: 0,
                rows,
            }));
            let last = head.coarse.is_empty() && pos + 1 == head.fine.len();
            self.steps.push(Step::Conv(ConvStep {
                conv: head.first,
                slice: k,
                input: band_in,
                output: band,
                residual: None,
                stride: 1,
                leaky: last && act,
                accumulate: pos > 0,
                epilogue: last,
            }));
        }
        let partials: Vec<TensorId> = head.coarse.iter().map(|c| c.1).collect();
        let groups: Vec<&[TensorId]> = partials.chunks(FID_SOURCES).collect();
        for (g, part) in groups.iter().enumerate() {
            let last = g + 1 == groups.len();
            self.steps.push(Step::FidAdd(FidAddStep {
                conv: head.first,
                target: band,
                partials: part.to_vec(),
                bias: last,
                leaky: last && act,
                row0: r0,
                full_h: self.height,
            }));
        }
        band
    }

    /// The head's 1×1 chain on one band, then the band's logits rows into the logits.
    fn head_chain(&mut self, head: &Head, band: TensorId, r0: usize, rows: usize) {
        let mut prev = band;
        for &j in &head.chain {
            let c = &self.net.convs[j];
            let out = self.new_tensor(c.cout, rows, self.width, Chunking::Binding);
            self.steps.push(Step::Conv(ConvStep {
                conv: j,
                slice: 0,
                input: prev,
                output: out,
                residual: None,
                stride: 1,
                leaky: c.activation == Activation::LeakyRelu,
                accumulate: false,
                epilogue: true,
            }));
            prev = out;
        }
        self.steps.push(Step::CopyRows(CopyRowsStep {
            conv: head.chain.last().copied().unwrap_or(head.first),
            src: prev,
            dst: self.net.logits(),
            src_row0: 0,
            dst_row0: r0,
            rows,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::random::Topology;
    use crate::model::Model;

    fn budget(element_bytes: u64, max_binding: u64) -> Budget {
        Budget {
            element_bytes,
            max_binding,
            device_max: 128 << 20,
        }
    }

    fn released() -> Network {
        Model::random(&Topology::released(), 1).unwrap().net
    }

    #[test]
    fn every_layer_lowers_and_the_head_runs_in_bands() {
        let net = released();
        let plan = Plan::lower(&net, 64, 2048, budget(16, 128 << 20)).unwrap();
        assert_eq!(plan.steps.first(), Some(&Step::Pack));
        assert_eq!(plan.steps.last(), Some(&Step::Argmax));
        // 32 MiB bands of the widest head tensor (512 channels, f32): 32 MiB / (128·2048·16 B) = 8 rows.
        assert_eq!(plan.band_rows, 8);
        let bands = 64 / plan.band_rows;
        let copies = plan
            .steps
            .iter()
            .filter(|s| matches!(s, Step::CopyRows(_)))
            .count();
        // Per band: one gather per fine source (x, x_1) and one scatter of the logits.
        assert_eq!(copies, bands * 3);
        let fid_adds = plan
            .steps
            .iter()
            .filter(|s| matches!(s, Step::FidAdd(_)))
            .count();
        assert_eq!(fid_adds, bands, "three coarse sources: one FidAdd per band");
        // Every layer but the head appears once as a whole-layer conv.
        for (i, c) in net.convs.iter().enumerate() {
            if c.inputs.len() == 1
                && !plan
                    .steps
                    .iter()
                    .any(|s| matches!(s, Step::Conv(x) if x.conv == i))
            {
                panic!("layer {} missing", c.name);
            }
        }
    }

    #[test]
    fn flops_match_the_network_macs() {
        let net = released();
        let plan = Plan::lower(&net, 64, 2048, budget(8, 128 << 20)).unwrap();
        let macs = net.stage_macs(64, 2048);
        let flops = plan.stage_flops(&net);
        for (stage, m) in &macs {
            let f = flops.iter().find(|(n, _)| n == stage).map_or(0, |f| f.1);
            if stage == "head" {
                // The coarse slices of the head's first layer run at their own resolution.
                assert!(f < 2 * m && f > *m, "head {f} vs {m} MACs");
            } else {
                assert_eq!(f, 2 * m, "stage {stage}");
            }
        }
        let names: Vec<&str> = flops.iter().map(|f| f.0.as_str()).collect();
        assert_eq!(names.first(), Some(&"input"));
        assert_eq!(names.last(), Some(&"argmax"));
    }

    #[test]
    fn every_read_follows_a_write_and_lifetimes_cover_them() {
        let net = Model::random(&Topology::narrow(8), 3).unwrap().net;
        let plan = Plan::lower(&net, 16, 64, budget(16, 4096)).unwrap();
        let life = plan.lifetimes(&[plan.logits]);
        for (s, step) in plan.steps.iter().enumerate() {
            for t in step.reads(plan.logits) {
                let (a, b) = life[t].expect("read tensor is written");
                assert!(a < s && s <= b, "tensor {t} read at {s} outside {a}..={b}");
            }
        }
        assert_eq!(life[INPUT].unwrap().1, usize::MAX, "the input stays");
        assert_eq!(life[plan.logits].unwrap().1, usize::MAX, "pinned");
        // A small budget splits the head into many bands of at least one row.
        assert!(plan.band_rows >= 1 && plan.band_rows < 16);
    }

    #[test]
    fn conflicts_pair_what_one_step_reads_and_writes() {
        let net = Model::random(&Topology::narrow(8), 3).unwrap().net;
        let plan = Plan::lower(&net, 16, 64, budget(16, 128 << 20)).unwrap();
        let c = plan.conflicts();
        let first = &net.convs[0];
        assert!(c.contains(&(first.inputs[0], first.output)));
        assert!(c.iter().all(|(a, b)| a != b));
    }

    #[test]
    fn chunks_fit_the_budget() {
        let b = budget(16, 1 << 20);
        // 64×64 pixels × 16 B = 64 KiB per 4 channels → 16 blocks = 64 channels per 1 MiB chunk.
        assert_eq!(b.chunk_channels(128, 64, 64, b.max_binding).unwrap(), 64);
        assert_eq!(b.chunk_channels(10, 64, 64, b.max_binding).unwrap(), 12);
        assert!(matches!(
            b.chunk_channels(4, 1024, 1024, b.max_binding),
            Err(Error::Limit { .. })
        ));
    }
}
