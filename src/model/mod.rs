//! The one description of the network that both executors walk, built from a weight file's keys and
//! shapes (`docs/reference.md` §3–4): FIDNet's `ResNet34_point` backbone, the FID concatenation and the head.
//!
//! Every layer is a [`Conv`] node: a convolution over the channel concatenation of its inputs (each
//! bilinearly upsampled, `align_corners=True`, to the output's resolution when it is coarser), with
//! BatchNorm folded in, an optional residual added, then an optional LeakyReLU. The CPU reference
//! computes exactly that; the GPU executor may reorder linear steps (convolve coarse inputs before
//! upsampling them) but walks the same nodes.

pub mod random;
pub mod shape;
pub mod weights;

use crate::error::{Error, Result};
use crate::stages::projection::{CHANNELS_WITHOUT_NORMALS, CHANNELS_WITH_NORMALS};
use weights::WeightFile;

/// `stem`, `layer1` … `layer4` or `head` for a layer's state_dict prefix (timing tables).
pub fn stage_of(conv_name: &str) -> String {
    if let Some(rest) = conv_name.strip_prefix("backend.layer") {
        format!("layer{}", rest.chars().next().unwrap_or('?'))
    } else if conv_name.starts_with("backend.") {
        "stem".into()
    } else {
        "head".into()
    }
}

/// Index of a tensor in [`Network::tensors`].
pub type TensorId = usize;

/// BatchNorm epsilon (PyTorch default).
pub const BN_EPS: f64 = 1e-5;

/// A feature map of the network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    /// What it is, e.g. `x` (stem output) or `layer2.1` (a block output).
    pub name: String,
    /// Channels.
    pub channels: usize,
}

/// The activation after a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// Identity (the logits).
    None,
    /// LeakyReLU with slope 0.01.
    LeakyRelu,
}

/// One convolution layer with its folded BatchNorm.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Conv {
    /// state_dict prefix of the convolution, e.g. `backend.layer1.0.conv1`.
    pub name: String,
    /// state_dict prefix of the BatchNorm folded into it, if any.
    pub bn: Option<String>,
    /// Whether the convolution has its own bias tensor.
    pub has_bias: bool,
    /// Inputs, concatenated along channels in this order (one for every layer except the head's first).
    pub inputs: Vec<TensorId>,
    /// Output tensor.
    pub output: TensorId,
    /// Input channels (sum over `inputs`).
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size (1 or 3); padding is `(kernel − 1) / 2`.
    pub kernel: usize,
    /// Stride (1 or 2) in both axes.
    pub stride: usize,
    /// Tensor added before the activation (the block's identity or downsample path).
    pub residual: Option<TensorId>,
    /// Activation applied last.
    pub activation: Activation,
}

impl Conv {
    /// Its shape over an `in_h`×`in_w` input of `cin` channels (all of [`Conv::cin`], or one slice
    /// of a concatenated input).
    pub fn shape(&self, cin: usize, in_h: usize, in_w: usize) -> crate::cpu::conv::ConvShape {
        crate::cpu::conv::ConvShape {
            cin,
            cout: self.cout,
            kernel: self.kernel,
            stride: self.stride,
            in_h,
            in_w,
        }
    }
}

/// The name that selects the embedded demo model in [`Model::load_spec`].
pub const DEMO_NAME: &str = "demo";
/// The demo weights' bytes (narrow FIDNet trained on the bundled sample; `data/demo_w4.md`).
const DEMO_WEIGHTS: &[u8] = include_bytes!("../../data/demo_w4.safetensors");

/// The embedded demo weights as they are stored (f16), e.g. to fine-tune from them.
pub fn demo_weight_file() -> Result<WeightFile> {
    WeightFile::from_bytes(DEMO_WEIGHTS, std::path::Path::new(DEMO_NAME))
}

/// Folded parameters of one [`Conv`]: OIHW weight and bias, shared bit for bit by both executors.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvParams {
    /// `[cout][cin][k][k]`.
    pub weight: Vec<f32>,
    /// `[cout]`.
    pub bias: Vec<f32>,
}

/// A named point of the network whose output `fidnet verify` compares.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Stage {
    /// `stem`, `layer1` … `layer4`, `logits`.
    pub name: String,
    /// The tensor at the end of the stage.
    pub tensor: TensorId,
}

/// The network: tensors, layers in execution order, and the stage outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    /// All feature maps; tensor 0 is the input.
    pub tensors: Vec<TensorInfo>,
    /// Layers in an order where every input is computed before it is used.
    pub convs: Vec<Conv>,
    /// Stage outputs, in order.
    pub stages: Vec<Stage>,
    /// Input channels (8 with normals, 5 without).
    pub in_channels: usize,
    /// Output classes (20 for SemanticKITTI).
    pub classes: usize,
    /// Trainable parameters in the weight file (conv weights and biases, BN weights and biases).
    pub trainable_params: usize,
}

/// The input tensor's id.
pub const INPUT: TensorId = 0;

struct Builder<'a> {
    wf: &'a WeightFile,
    net: Network,
    used: std::collections::BTreeSet<String>,
}

impl Builder<'_> {
    fn tensor(&mut self, name: &str, channels: usize) -> TensorId {
        self.net.tensors.push(TensorInfo {
            name: name.into(),
            channels,
        });
        self.net.tensors.len() - 1
    }

    fn cout_of(&self, conv: &str) -> Result<usize> {
        let s = self.wf.shape(&format!("{conv}.weight"))?;
        if s.len() != 4 || s[0] == 0 {
            return Err(Error::Weights {
                path: self.wf.path.clone(),
                msg: format!("tensor '{conv}.weight' has shape {s:?}, expected [out, in, k, k]"),
            });
        }
        Ok(s[0])
    }

    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        name: &str,
        bn: Option<&str>,
        has_bias: bool,
        inputs: Vec<TensorId>,
        out_name: &str,
        kernel: usize,
        stride: usize,
        residual: Option<TensorId>,
        activation: Activation,
    ) -> Result<TensorId> {
        let cin: usize = inputs.iter().map(|&t| self.net.tensors[t].channels).sum();
        let cout = self.cout_of(name)?;
        // Check every tensor this layer reads, so a wrong shape names the tensor and both shapes.
        self.wf
            .get(&format!("{name}.weight"), &[cout, cin, kernel, kernel])?;
        self.used.insert(format!("{name}.weight"));
        if has_bias {
            self.wf.get(&format!("{name}.bias"), &[cout])?;
            self.used.insert(format!("{name}.bias"));
        }
        if let Some(bn) = bn {
            for p in ["weight", "bias", "running_mean", "running_var"] {
                self.wf.get(&format!("{bn}.{p}"), &[cout])?;
                self.used.insert(format!("{bn}.{p}"));
            }
        }
        let output = self.tensor(out_name, cout);
        if let Some(r) = residual {
            if self.net.tensors[r].channels != cout {
                return Err(Error::Weights {
                    path: self.wf.path.clone(),
                    msg: format!(
                        "residual of '{name}' has {} channels, expected {cout}",
                        self.net.tensors[r].channels
                    ),
                });
            }
        }
        self.net.convs.push(Conv {
            name: name.into(),
            bn: bn.map(str::to_string),
            has_bias,
            inputs,
            output,
            cin,
            cout,
            kernel,
            stride,
            residual,
            activation,
        });
        Ok(output)
    }

    fn has(&self, key: &str) -> bool {
        self.wf.tensors.contains_key(key)
    }
}

impl Network {
    /// Whether the input the model takes includes the normals (8 channels rather than 5).
    pub fn wants_normals(&self) -> bool {
        self.in_channels == CHANNELS_WITH_NORMALS
    }

    /// Builds the `ResNet34_point` + `SemanticHead` description from a weight file: input channels,
    /// widths and block counts come from the tensors' shapes and keys; every key must be used and
    /// every expected key present with the expected shape.
    pub fn from_weights(wf: &WeightFile) -> Result<Network> {
        let in_shape = wf.shape("backend.conv1.weight")?;
        if in_shape.len() != 4 {
            return Err(Error::Weights {
                path: wf.path.clone(),
                msg: format!("tensor 'backend.conv1.weight' has shape {in_shape:?}, expected [out, in, 1, 1]"),
            });
        }
        let in_channels = in_shape[1];
        if ![CHANNELS_WITH_NORMALS, CHANNELS_WITHOUT_NORMALS].contains(&in_channels) {
            return Err(Error::Weights {
                path: wf.path.clone(),
                msg: format!(
                    "the model takes {in_channels} input channels; fidnet builds \
                     {CHANNELS_WITH_NORMALS} (with normals) or {CHANNELS_WITHOUT_NORMALS}"
                ),
            });
        }
        let mut b = Builder {
            wf,
            net: Network {
                tensors: vec![],
                convs: vec![],
                stages: vec![],
                in_channels,
                classes: 0,
                trainable_params: 0,
            },
            used: Default::default(),
        };
        let input = b.tensor("input", in_channels);
        debug_assert_eq!(input, INPUT);
        let lr = Activation::LeakyRelu;
        // Stem: four 1×1 conv + BN + LeakyReLU (note the authors' BN names).
        let mut t = input;
        for (i, (conv, bn)) in [
            ("backend.conv1", "backend.bn_0"),
            ("backend.conv2", "backend.bn"),
            ("backend.conv3", "backend.bn_1"),
            ("backend.conv4", "backend.bn_2"),
        ]
        .iter()
        .enumerate()
        {
            let name = if i == 3 {
                "x".to_string()
            } else {
                format!("stem.{i}")
            };
            t = b.conv(conv, Some(bn), true, vec![t], &name, 1, 1, None, lr)?;
        }
        let x = t;
        b.net.stages.push(Stage {
            name: "stem".into(),
            tensor: x,
        });
        // Backbone: layer1 (stride 1) and layer2–4 (stride 2), BasicBlocks counted from the keys.
        let mut layer_outputs = vec![];
        for layer in 1..=4 {
            let prefix = format!("backend.layer{layer}");
            let blocks = (0..)
                .take_while(|j| b.has(&format!("{prefix}.{j}.conv1.weight")))
                .count();
            if blocks == 0 {
                return Err(Error::Weights {
                    path: wf.path.clone(),
                    msg: format!(
                        "missing tensor '{prefix}.0.conv1.weight' (no blocks in layer{layer})"
                    ),
                });
            }
            for j in 0..blocks {
                let p = format!("{prefix}.{j}");
                let stride = if layer > 1 && j == 0 { 2 } else { 1 };
                let cin = b.net.tensors[t].channels;
                let planes = b.cout_of(&format!("{p}.conv1"))?;
                // PyTorch's _make_layer adds a downsample when the stride or the width changes.
                let needs_down = stride != 1 || cin != planes;
                let mid = b.conv(
                    &format!("{p}.conv1"),
                    Some(&format!("{p}.bn1")),
                    false,
                    vec![t],
                    &format!("layer{layer}.{j}.mid"),
                    3,
                    stride,
                    None,
                    lr,
                )?;
                let identity = if needs_down {
                    b.conv(
                        &format!("{p}.downsample.0"),
                        Some(&format!("{p}.downsample.1")),
                        false,
                        vec![t],
                        &format!("layer{layer}.{j}.down"),
                        1,
                        stride,
                        None,
                        Activation::None,
                    )?
                } else {
                    t
                };
                t = b.conv(
                    &format!("{p}.conv2"),
                    Some(&format!("{p}.bn2")),
                    false,
                    vec![mid],
                    &format!("layer{layer}.{j}"),
                    3,
                    1,
                    Some(identity),
                    lr,
                )?;
            }
            layer_outputs.push(t);
            b.net.stages.push(Stage {
                name: format!("layer{layer}"),
                tensor: t,
            });
        }
        // Head: 1×1 over [x, x_1, up(x_2), up(x_3), up(x_4)], then two more 1×1 layers.
        let mut sources = vec![x];
        sources.extend(&layer_outputs);
        let h1 = b.conv(
            "semantic_head.conv_1",
            Some("semantic_head.bn1"),
            true,
            sources,
            "head.1",
            1,
            1,
            None,
            lr,
        )?;
        let h2 = b.conv(
            "semantic_head.conv_2",
            Some("semantic_head.bn2"),
            true,
            vec![h1],
            "head.2",
            1,
            1,
            None,
            lr,
        )?;
        let logits = b.conv(
            "semantic_head.semantic_output",
            None,
            true,
            vec![h2],
            "logits",
            1,
            1,
            None,
            Activation::None,
        )?;
        b.net.classes = b.net.tensors[logits].channels;
        b.net.stages.push(Stage {
            name: "logits".into(),
            tensor: logits,
        });
        if let Some(extra) = wf.tensors.keys().find(|k| !b.used.contains(*k)) {
            return Err(Error::Weights {
                path: wf.path.clone(),
                msg: format!(
                    "unexpected tensor '{extra}' with shape {:?} (not part of ResNet34_point + SemanticHead)",
                    wf.tensors[extra].shape
                ),
            });
        }
        b.net.trainable_params = wf
            .tensors
            .iter()
            .filter(|(k, _)| !k.ends_with("running_mean") && !k.ends_with("running_var"))
            .map(|(_, t)| t.data.len())
            .sum();
        b.net.check_limits(&wf.path)?;
        Ok(b.net)
    }

    /// Refuses a network the executors cannot run or fidnet cannot label with
    /// ([`crate::limits`]): too wide, too deep, or another class count than SemanticKITTI's 20.
    fn check_limits(&self, path: &std::path::Path) -> Result<()> {
        use crate::limits::{MAX_CHANNELS, MAX_CONVS, MODEL_CLASSES};
        let refuse = |msg: String| {
            Err(Error::Weights {
                path: path.to_path_buf(),
                msg,
            })
        };
        if let Some(t) = self.tensors.iter().find(|t| t.channels > MAX_CHANNELS) {
            return refuse(format!(
                "feature map '{}' has {} channels, more than fidnet runs ({MAX_CHANNELS})",
                t.name, t.channels
            ));
        }
        if self.convs.len() > MAX_CONVS {
            return refuse(format!(
                "{} convolutions, more than fidnet runs ({MAX_CONVS})",
                self.convs.len()
            ));
        }
        if self.classes != MODEL_CLASSES {
            return refuse(format!(
                "the model outputs {} classes; fidnet labels with SemanticKITTI's {MODEL_CLASSES} \
                 (tensor 'semantic_head.semantic_output.weight')",
                self.classes
            ));
        }
        Ok(())
    }

    /// The logits tensor.
    pub fn logits(&self) -> TensorId {
        self.stages.last().map(|s| s.tensor).unwrap_or(INPUT)
    }

    /// `(height, width)` of every tensor for an input of `h × w` (stride-2 layers round up).
    pub fn shapes(&self, h: usize, w: usize) -> Vec<(usize, usize)> {
        let mut s = vec![(0usize, 0usize); self.tensors.len()];
        s[INPUT] = (h, w);
        for c in &self.convs {
            let (ih, iw) = s[c.inputs[0]];
            s[c.output] = (
                c.shape(c.cin, ih, iw).out_h(),
                c.shape(c.cin, ih, iw).out_w(),
            );
        }
        s
    }

    /// Multiply-accumulates of one forward pass at `h × w` (convolutions only).
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        self.stage_macs(h, w).iter().map(|s| s.1).sum()
    }

    /// Multiply-accumulates per stage ([`stage_of`]) at `h × w`, in execution order.
    pub fn stage_macs(&self, h: usize, w: usize) -> Vec<(String, u64)> {
        let s = self.shapes(h, w);
        let mut out: Vec<(String, u64)> = vec![];
        for c in &self.convs {
            let (oh, ow) = s[c.output];
            let macs = (oh * ow * c.cout * c.cin * c.kernel * c.kernel) as u64;
            let stage = stage_of(&c.name);
            match out.iter_mut().find(|(n, _)| *n == stage) {
                Some(e) => e.1 += macs,
                None => out.push((stage, macs)),
            }
        }
        out
    }

    /// A one-paragraph summary (for `fidnet info`).
    pub fn summary(&self) -> String {
        let width = |name: &str| {
            self.tensors
                .iter()
                .find(|t| t.name == name)
                .map(|t| t.channels)
                .unwrap_or(0)
        };
        let blocks: Vec<usize> = (1..=4)
            .map(|l| {
                self.convs
                    .iter()
                    .filter(|c| {
                        c.name.starts_with(&format!("backend.layer{l}."))
                            && c.name.ends_with(".conv2")
                    })
                    .count()
            })
            .collect();
        format!(
            "ResNet34_point + SemanticHead: {} input channels, stem {}→{}→{}→{}, blocks {:?} of width {:?}, \
             FID concat {} channels, head {}→{}→{}, {} classes, {} convolution layers",
            self.in_channels,
            width("stem.0"),
            width("stem.1"),
            width("stem.2"),
            width("x"),
            blocks,
            (1..=4).map(|l| width(&format!("layer{l}.0"))).collect::<Vec<_>>(),
            self.convs.iter().find(|c| c.inputs.len() > 1).map(|c| c.cin).unwrap_or(0),
            width("head.1"),
            width("head.2"),
            self.classes,
            self.classes,
            self.convs.len()
        )
    }
}

/// Folds each layer's BatchNorm into its weight and bias (in f64, rounded once to f32):
/// `W' = W·γ/√(var+ε)`, `b' = (b − mean)·γ/√(var+ε) + β`.
pub fn fold_params(net: &Network, wf: &WeightFile) -> Result<Vec<ConvParams>> {
    let params = fold_all(net, wf)?;
    for (c, p) in net.convs.iter().zip(&params) {
        if p.weight.iter().chain(&p.bias).any(|v| !v.is_finite()) {
            let how = match &c.bn {
                Some(bn) => format!("folding BatchNorm '{bn}' into it gives"),
                None => "its weights contain".to_string(),
            };
            return Err(Error::Weights {
                path: wf.path.clone(),
                msg: format!(
                    "convolution '{}': {how} non-finite values (NaN, infinite, or beyond f32's range)",
                    c.name
                ),
            });
        }
    }
    Ok(params)
}

fn fold_all(net: &Network, wf: &WeightFile) -> Result<Vec<ConvParams>> {
    use rayon::prelude::*;
    net.convs
        .par_iter()
        .map(|c| {
            let w = &wf
                .get(
                    &format!("{}.weight", c.name),
                    &[c.cout, c.cin, c.kernel, c.kernel],
                )?
                .data;
            let bias: Vec<f64> = if c.has_bias {
                wf.get(&format!("{}.bias", c.name), &[c.cout])?
                    .data
                    .iter()
                    .map(|&v| v as f64)
                    .collect()
            } else {
                vec![0.0; c.cout]
            };
            let per_out = c.cin * c.kernel * c.kernel;
            match &c.bn {
                None => Ok(ConvParams {
                    weight: w.clone(),
                    bias: bias.iter().map(|&v| v as f32).collect(),
                }),
                Some(bn) => {
                    let g = &wf.get(&format!("{bn}.weight"), &[c.cout])?.data;
                    let beta = &wf.get(&format!("{bn}.bias"), &[c.cout])?.data;
                    let mean = &wf.get(&format!("{bn}.running_mean"), &[c.cout])?.data;
                    let var = &wf.get(&format!("{bn}.running_var"), &[c.cout])?.data;
                    let mut weight = vec![0.0f32; w.len()];
                    let mut b = vec![0.0f32; c.cout];
                    for o in 0..c.cout {
                        if var[o] < 0.0 {
                            return Err(Error::Weights {
                                path: wf.path.clone(),
                                msg: format!(
                                    "tensor '{bn}.running_var' has a negative value at index {o}"
                                ),
                            });
                        }
                        let scale = g[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
                        for i in 0..per_out {
                            weight[o * per_out + i] = (w[o * per_out + i] as f64 * scale) as f32;
                        }
                        b[o] = ((bias[o] - mean[o] as f64) * scale + beta[o] as f64) as f32;
                    }
                    Ok(ConvParams { weight, bias: b })
                }
            }
        })
        .collect()
}

/// A network with its folded parameters: what both executors take.
#[derive(Clone, Debug)]
pub struct Model {
    /// The description.
    pub net: Network,
    /// Folded parameters, one per [`Network::convs`] entry.
    pub params: Vec<ConvParams>,
    /// Dtypes found in the file.
    pub dtype: String,
}

impl Model {
    /// Loads and folds a safetensors weight file.
    pub fn load(path: &std::path::Path) -> Result<Model> {
        let wf = WeightFile::load(path)?;
        Self::from_weight_file(&wf)
    }

    /// A model with seeded random weights of `topo`'s shapes (see [`random`]).
    pub fn random(topo: &random::Topology, seed: u64) -> Result<Model> {
        let tensors = random::random_state_dict(topo, seed)
            .into_iter()
            .map(|(name, shape, data)| {
                (
                    name,
                    weights::RawTensor {
                        shape,
                        data,
                        dtype: "F32".into(),
                    },
                )
            })
            .collect();
        let wf = WeightFile {
            path: format!("random weights (seed {seed})").into(),
            tensors,
        };
        Self::from_weight_file(&wf)
    }

    /// The bundled demo model (`data/demo_w4.safetensors`, see `data/demo_w4.md`), embedded in the
    /// library so that an installed binary needs no file beside it.
    pub fn demo() -> Result<Model> {
        Self::from_weight_file(&demo_weight_file()?)
    }

    /// Loads `spec`: `demo` (the embedded demo model), `random` (seeded random weights of the
    /// released shapes), or a safetensors path.
    pub fn load_spec(spec: &str, seed: u64) -> Result<Model> {
        match spec {
            DEMO_NAME => Self::demo(),
            "random" => Self::random(&random::Topology::released(), seed),
            _ => Self::load(std::path::Path::new(spec)),
        }
    }

    /// Builds the model from parsed weights.
    pub fn from_weight_file(wf: &WeightFile) -> Result<Model> {
        let net = Network::from_weights(wf)?;
        let params = fold_params(&net, wf)?;
        Ok(Model {
            net,
            params,
            dtype: wf.dtype_summary(),
        })
    }
}
