//! A run's safetensors files. Weights (`init`, every `checkpoint-EEEE`, `final`) hold exactly the
//! tensors of the model's state_dict the description names, with their shapes, in f32, BatchNorm
//! running statistics included, so `segment --weights`, `verify` and the authors' PyTorch model
//! read them as any converted checkpoint. The optimizer's state (`optimizer-EEEE`, AdamW's two
//! moments per trainable tensor, `exp_avg.NAME` and `exp_avg_sq.NAME`) is a file of its own beside
//! them. Every file carries a [`Stamp`] in its header's `__metadata__`: the run that wrote it and
//! the step it holds, so that a resumed run knows its own files from anyone else's.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};
use crate::limits::MAX_WEIGHT_HEADER_BYTES;
use crate::model::weights::{encode_safetensors_with_metadata, RawTensor, WeightFile};
use crate::model::Network;
use crate::train::optim::AdamState;
use crate::train::params::{params_from_weights, tensor_names, LayerParams};
use crate::train::recipe::{Optimizer, OptimizerKind, OptimizerState};

/// The `__metadata__` value that marks a file of a fidnet training run.
pub const FORMAT: &str = "fidnet-train 1";

/// Tensors as the weight writer takes them: name, shape, values.
pub type NamedTensors = Vec<(String, Vec<usize>, Vec<f32>)>;

/// Who wrote a file of a run and what it holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Stamp {
    /// The run (`run.json`'s `run_id`).
    pub run_id: String,
    /// Optimizer steps taken before these values.
    pub step: u64,
    /// Seconds of training before these values (all sessions of the run).
    pub seconds: f64,
}

impl Stamp {
    fn to_metadata(&self) -> HashMap<String, String> {
        HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("fidnet_run".to_string(), self.run_id.clone()),
            ("step".to_string(), self.step.to_string()),
            ("seconds".to_string(), format!("{}", self.seconds)),
        ])
    }

    fn from_metadata(m: &HashMap<String, String>) -> Option<Stamp> {
        (m.get("format")? == FORMAT).then_some(())?;
        Some(Stamp {
            run_id: m.get("fidnet_run")?.clone(),
            step: m.get("step")?.parse().ok()?,
            seconds: m.get("seconds")?.parse().ok()?,
        })
    }
}

/// Every tensor's state_dict name and shape, in [`Network::convs`] order: what a weight file of
/// this architecture holds.
pub fn architecture(net: &Network) -> Vec<(String, Vec<usize>)> {
    net.convs.iter().flat_map(tensor_names).collect()
}

/// The weights as named tensors (the state_dict's names and shapes).
pub fn weight_tensors(net: &Network, params: &[LayerParams<f32>]) -> NamedTensors {
    let mut out = vec![];
    for (c, p) in net.convs.iter().zip(params) {
        let mut values = vec![p.weight.clone()];
        values.extend(p.bias.clone());
        if let Some(bn) = &p.bn {
            values.extend([
                bn.gamma.clone(),
                bn.beta.clone(),
                bn.running_mean.clone(),
                bn.running_var.clone(),
            ]);
        }
        for ((name, shape), v) in tensor_names(c).into_iter().zip(values) {
            out.push((name, shape, v));
        }
    }
    out
}

/// The weights as a [`WeightFile`] in memory (what the inference model is built from).
pub fn weight_file(net: &Network, params: &[LayerParams<f32>], what: &str) -> WeightFile {
    let tensors = weight_tensors(net, params)
        .into_iter()
        .map(|(name, shape, data)| {
            let t = RawTensor {
                shape,
                data,
                dtype: "F32".into(),
            };
            (name, t)
        })
        .collect();
    WeightFile {
        path: what.into(),
        tensors,
    }
}

fn encode(tensors: &NamedTensors, stamp: &Stamp, path: &Path) -> Result<Vec<u8>> {
    encode_safetensors_with_metadata(tensors, "F32", Some(stamp.to_metadata())).map_err(|msg| {
        Error::Weights {
            path: path.to_path_buf(),
            msg,
        }
    })
}

/// The bytes of a weights file (`path` names it in errors).
pub fn encode_weights(
    net: &Network,
    params: &[LayerParams<f32>],
    stamp: &Stamp,
    path: &Path,
) -> Result<Vec<u8>> {
    encode(&weight_tensors(net, params), stamp, path)
}

/// The trainable tensors' names in [`LayerParams::trainable_mut`] order.
fn trainable_names(net: &Network) -> Vec<String> {
    net.convs
        .iter()
        .flat_map(tensor_names)
        .map(|(n, _)| n)
        .filter(|n| !n.ends_with("running_mean") && !n.ends_with("running_var"))
        .collect()
}

/// The bytes of an optimizer-state file.
pub fn encode_optimizer(
    net: &Network,
    opt: &Optimizer,
    stamp: &Stamp,
    path: &Path,
) -> Result<Vec<u8>> {
    let mut tensors = vec![];
    if let OptimizerState::AdamW(states) = &opt.state {
        for (name, s) in trainable_names(net).into_iter().zip(states) {
            let shape = vec![s.exp_avg.len()];
            tensors.push((format!("exp_avg.{name}"), shape.clone(), s.exp_avg.clone()));
            tensors.push((format!("exp_avg_sq.{name}"), shape, s.exp_avg_sq.clone()));
        }
    }
    encode(&tensors, stamp, path)
}

/// What a safetensors file's header says: every tensor's shape and the run's stamp, if any.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Shapes by name.
    pub shapes: BTreeMap<String, Vec<usize>>,
    /// The stamp of the run that wrote it.
    pub stamp: Option<Stamp>,
}

/// One tensor's entry in a safetensors header.
#[derive(serde::Deserialize)]
struct HeaderEntry {
    shape: Vec<usize>,
}

/// Reads only the header of the safetensors file at `path` (a run checks every file of its folder
/// before resuming; their data is read only for the one it resumes from).
pub fn read_header(path: &Path) -> Result<Header> {
    let bad = |msg: String| Error::Weights {
        path: path.to_path_buf(),
        msg,
    };
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut n = [0u8; 8];
    f.read_exact(&mut n)
        .map_err(|_| bad("not a safetensors file (shorter than its header length)".into()))?;
    let n = u64::from_le_bytes(n);
    if n > MAX_WEIGHT_HEADER_BYTES {
        return Err(bad(format!("header of {n} bytes is over the limit")));
    }
    let mut json = vec![];
    f.take(n)
        .read_to_end(&mut json)
        .map_err(|e| Error::io(path, e))?;
    let mut entries: BTreeMap<String, serde_json::Value> = serde_json::from_slice(&json)
        .map_err(|e| bad(format!("not a safetensors file: header: {e}")))?;
    let stamp = entries
        .remove("__metadata__")
        .and_then(|m| serde_json::from_value::<HashMap<String, String>>(m).ok())
        .and_then(|m| Stamp::from_metadata(&m));
    let mut shapes = BTreeMap::new();
    for (name, v) in entries {
        let e: HeaderEntry = serde_json::from_value(v)
            .map_err(|e| bad(format!("not a safetensors file: tensor '{name}': {e}")))?;
        shapes.insert(name, e.shape);
    }
    Ok(Header { shapes, stamp })
}

/// Refuses a weights file whose tensors are not exactly `expected`'s names and shapes, naming the
/// first difference.
pub fn check_architecture(
    path: &Path,
    header: &Header,
    expected: &[(String, Vec<usize>)],
) -> Result<()> {
    let wrong = |msg: String| {
        Err(Error::Weights {
            path: path.to_path_buf(),
            msg: format!("is of another architecture than the run: {msg}"),
        })
    };
    for (name, shape) in expected {
        match header.shapes.get(name) {
            None => {
                return wrong(format!(
                    "it has no tensor '{name}' (the run's is {shape:?})"
                ))
            }
            Some(s) if s != shape => {
                return wrong(format!("tensor '{name}' is {s:?}, the run's is {shape:?}"))
            }
            _ => {}
        }
    }
    if let Some(extra) = header
        .shapes
        .keys()
        .find(|k| !expected.iter().any(|(n, _)| n == *k))
    {
        return wrong(format!("it has a tensor '{extra}' the run's model has not"));
    }
    Ok(())
}

/// The weights in the file at `path` for `net` (any dtype, read as f32).
pub fn load_weights(path: &Path, net: &Network) -> Result<Vec<LayerParams<f32>>> {
    params_from_weights(net, &WeightFile::load(path)?)
}

/// The optimizer state in the file at `path`, `steps` steps into the run, for `params`.
pub fn load_optimizer(
    path: &Path,
    net: &Network,
    kind: OptimizerKind,
    weight_decay: f64,
    params: &mut [LayerParams<f32>],
    steps: u64,
) -> Result<Optimizer> {
    let mut opt = Optimizer::new(kind, weight_decay, params);
    if let OptimizerState::AdamW(states) = &mut opt.state {
        let wf = WeightFile::load(path)?;
        for (name, s) in trainable_names(net).into_iter().zip(states.iter_mut()) {
            let shape = [s.exp_avg.len()];
            *s = AdamState {
                step: steps,
                exp_avg: wf.get(&format!("exp_avg.{name}"), &shape)?.data.clone(),
                exp_avg_sq: wf.get(&format!("exp_avg_sq.{name}"), &shape)?.data.clone(),
            };
        }
    }
    Ok(opt)
}
