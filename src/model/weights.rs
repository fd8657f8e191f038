//! Weight files: safetensors with the authors' state_dict key names (`docs/reference.md` §4.2), in f32,
//! f16, bf16 or f64. A leading `module.` (DataParallel) is stripped; `num_batches_tracked` is ignored.

use crate::limits::{MAX_WEIGHT_BYTES, MAX_WEIGHT_HEADER_BYTES};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// One tensor of a weight file, converted to f32.
#[derive(Clone, Debug, PartialEq)]
pub struct RawTensor {
    /// Shape as stored.
    pub shape: Vec<usize>,
    /// Values in C order.
    pub data: Vec<f32>,
    /// The stored dtype (`F32`, `F16`, `BF16`, `F64`).
    pub dtype: String,
}

/// All tensors of a weight file by (prefix-stripped) name.
#[derive(Clone, Debug)]
pub struct WeightFile {
    /// Where it was read from (used in messages).
    pub path: PathBuf,
    /// Tensors by name, sorted.
    pub tensors: BTreeMap<String, RawTensor>,
}

/// Reads the 8-byte header length of a safetensors file and checks it against the file size before
/// the rest is read, so that a lying header is refused at once.
fn check_header_length(path: &Path, file_len: u64) -> Result<()> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut n = [0u8; 8];
    std::io::Read::read_exact(&mut f, &mut n).map_err(|_| Error::Weights {
        path: path.to_path_buf(),
        msg: format!(
            "not a valid safetensors file: {file_len} bytes, shorter than its 8-byte header length"
        ),
    })?;
    let n = u64::from_le_bytes(n);
    if n > MAX_WEIGHT_HEADER_BYTES || n > file_len - 8 {
        return Err(Error::Weights {
            path: path.to_path_buf(),
            msg: format!(
                "not a valid safetensors file: header length {n} bytes, but the file has {} bytes after it \
                 (limit {MAX_WEIGHT_HEADER_BYTES})",
                file_len - 8
            ),
        });
    }
    Ok(())
}

impl WeightFile {
    /// Reads a safetensors file.
    pub fn load(path: &Path) -> Result<WeightFile> {
        let len = crate::io::fsutil::check_input(path, MAX_WEIGHT_BYTES, "weight")?;
        check_header_length(path, len)?;
        let bytes = crate::io::fsutil::read_input(path, MAX_WEIGHT_BYTES, "weight")?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses safetensors bytes; `path` names the source in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<WeightFile> {
        let err = |msg: String| Error::Weights {
            path: path.to_path_buf(),
            msg,
        };
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| err(format!("not a valid safetensors file: {e}")))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.iter() {
            let key = name.strip_prefix("module.").unwrap_or(name).to_string();
            if key.ends_with("num_batches_tracked") {
                continue;
            }
            let shape = view.shape().to_vec();
            let count: usize = shape.iter().product();
            let raw = view.data();
            let (dtype, data): (&str, Vec<f32>) = match view.dtype() {
                safetensors::Dtype::F32 => ("F32", bytemuck::pod_collect_to_vec(raw)),
                safetensors::Dtype::F16 => (
                    "F16",
                    raw.chunks_exact(2)
                        .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                        .collect(),
                ),
                safetensors::Dtype::BF16 => (
                    "BF16",
                    raw.chunks_exact(2)
                        .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                        .collect(),
                ),
                safetensors::Dtype::F64 => (
                    "F64",
                    raw.chunks_exact(8)
                        .map(|b| {
                            f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
                                as f32
                        })
                        .collect(),
                ),
                other => {
                    return Err(err(format!(
                        "tensor '{name}' has dtype {other:?}; expected F32, F16, BF16 or F64"
                    )))
                }
            };
            if data.len() != count {
                return Err(err(format!(
                    "tensor '{name}' holds {} values but its shape {shape:?} needs {count}",
                    data.len()
                )));
            }
            if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
                return Err(err(format!(
                    "tensor '{name}' has a non-finite value at flat index {bad}"
                )));
            }
            if tensors
                .insert(
                    key.clone(),
                    RawTensor {
                        shape,
                        data,
                        dtype: dtype.to_string(),
                    },
                )
                .is_some()
            {
                return Err(err(format!(
                    "tensor '{key}' appears twice (with and without the 'module.' prefix)"
                )));
            }
        }
        Ok(WeightFile {
            path: path.to_path_buf(),
            tensors,
        })
    }

    /// The tensor called `name`, with its shape checked against `expected`.
    pub fn get(&self, name: &str, expected: &[usize]) -> Result<&RawTensor> {
        let t = self.tensors.get(name).ok_or_else(|| Error::Weights {
            path: self.path.clone(),
            msg: format!("missing tensor '{name}' (expected shape {expected:?})"),
        })?;
        if t.shape != expected {
            return Err(Error::Weights {
                path: self.path.clone(),
                msg: format!(
                    "tensor '{name}' has shape {:?}, expected {expected:?}",
                    t.shape
                ),
            });
        }
        Ok(t)
    }

    /// The shape of `name`, or an error naming it.
    pub fn shape(&self, name: &str) -> Result<&[usize]> {
        self.tensors
            .get(name)
            .map(|t| t.shape.as_slice())
            .ok_or_else(|| Error::Weights {
                path: self.path.clone(),
                msg: format!("missing tensor '{name}'"),
            })
    }

    /// The dtypes present, e.g. `"F16"` or `"F32+F16"`.
    pub fn dtype_summary(&self) -> String {
        let mut d: Vec<&str> = self.tensors.values().map(|t| t.dtype.as_str()).collect();
        d.sort();
        d.dedup();
        d.join("+")
    }
}

/// Writes tensors (name, shape, f32 values) as a safetensors file in `dtype` ("F32", "F16" or "BF16"),
/// atomically. Used by tests, tools and `fidnet` itself to make random-weight models.
pub fn write_safetensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    dtype: &str,
) -> Result<()> {
    let bytes = encode_safetensors(tensors, dtype).map_err(|m| Error::Weights {
        path: path.to_path_buf(),
        msg: m,
    })?;
    crate::io::fsutil::write_atomic(path, &bytes)
}

/// Encodes tensors as safetensors bytes.
pub fn encode_safetensors(
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    dtype: &str,
) -> std::result::Result<Vec<u8>, String> {
    encode_safetensors_with_metadata(tensors, dtype, None)
}

/// Encodes tensors as safetensors bytes with the header's `__metadata__` (string pairs; a training
/// run stamps its files with it, `train::checkpoint`).
pub fn encode_safetensors_with_metadata(
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    dtype: &str,
    metadata: Option<std::collections::HashMap<String, String>>,
) -> std::result::Result<Vec<u8>, String> {
    // safetensors' serializer indexes names by position and panics on a repeated one.
    let mut names = std::collections::BTreeSet::new();
    if let Some(t) = tensors.iter().find(|t| !names.insert(t.0.as_str())) {
        return Err(format!("tensor '{}' appears twice", t.0));
    }
    let (dt, bufs): (safetensors::Dtype, Vec<Vec<u8>>) = match dtype {
        "F32" => (
            safetensors::Dtype::F32,
            tensors
                .iter()
                .map(|t| bytemuck::cast_slice(&t.2).to_vec())
                .collect(),
        ),
        "F16" => (
            safetensors::Dtype::F16,
            tensors
                .iter()
                .map(|t| {
                    t.2.iter()
                        .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                        .collect()
                })
                .collect(),
        ),
        "BF16" => (
            safetensors::Dtype::BF16,
            tensors
                .iter()
                .map(|t| {
                    t.2.iter()
                        .flat_map(|&v| half::bf16::from_f32(v).to_le_bytes())
                        .collect()
                })
                .collect(),
        ),
        other => return Err(format!("cannot write dtype {other}")),
    };
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .zip(&bufs)
        .map(|(t, b)| {
            safetensors::tensor::TensorView::new(dt, t.1.clone(), b)
                .map(|v| (t.0.clone(), v))
                .map_err(|e| format!("tensor '{}': {e}", t.0))
        })
        .collect::<std::result::Result<_, _>>()?;
    safetensors::serialize(views, metadata).map_err(|e| e.to_string())
}
