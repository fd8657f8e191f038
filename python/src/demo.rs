//! The bundled demo model (the CLI's default `data/demo_w4.safetensors`), embedded in the extension so
//! that `Segmenter()` works from an installed wheel. Switch to `fidnet::model::Model::demo()` once the
//! library provides it.

use std::path::Path;

use fidnet::model::weights::WeightFile;
use fidnet::model::Model;

const DEMO_WEIGHTS: &[u8] = include_bytes!("../../data/demo_w4.safetensors");

/// The demo model.
pub fn demo_model() -> fidnet::Result<Model> {
    let wf = WeightFile::from_bytes(DEMO_WEIGHTS, Path::new("data/demo_w4.safetensors"))?;
    Model::from_weight_file(&wf)
}
