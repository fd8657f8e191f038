//! The CPU reference forward pass: walks [`Network::convs`] in order on planar `[C][H][W]` f32 tensors,
//! exactly as PyTorch computes the model (concatenation materialised, upsampling before the conv).

use crate::cpu::conv::{
    add_inplace, argmax_channels, conv2d, leaky_relu_inplace, upsample_bilinear_align_corners,
};
use crate::error::{Error, Result};
use crate::model::{Activation, Model, Network, INPUT};
use crate::stages::projection::InputTensor;

/// A planar feature map.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `[C][H][W]` values.
    pub data: Vec<f32>,
}

/// What a CPU forward pass returns.
#[derive(Clone, Debug)]
pub struct CpuForward {
    /// Stage name and output (`stem`, `layer1` … `layer4`, `logits`); only when requested.
    pub stages: Vec<(String, FeatureMap)>,
    /// Logits `[classes][H][W]`.
    pub logits: FeatureMap,
    /// Argmax class per pixel (lowest index wins ties), H×W.
    pub labels: Vec<u32>,
    /// Milliseconds per stage (`stem`, `layer1` … `layer4`, `head`, `argmax`), in execution order.
    pub times: Vec<(String, f64)>,
}

/// Runs the network on `input`. With `keep_stages`, the stage outputs are returned too.
pub fn forward(model: &Model, input: &InputTensor, keep_stages: bool) -> Result<CpuForward> {
    let net: &Network = &model.net;
    if input.channels != net.in_channels {
        return Err(Error::InvalidSetting(format!(
            "the model takes {} input channels, the input tensor has {}",
            net.in_channels, input.channels
        )));
    }
    let shapes = net.shapes(input.height, input.width);
    // Free each tensor after its last reader (stage outputs survive when they are wanted).
    let mut last_use = vec![0usize; net.tensors.len()];
    for (i, c) in net.convs.iter().enumerate() {
        for &t in c.inputs.iter().chain(c.residual.iter()) {
            last_use[t] = i;
        }
    }
    let keep = |t: usize| keep_stages && net.stages.iter().any(|s| s.tensor == t);
    let mut values: Vec<Option<Vec<f32>>> = vec![None; net.tensors.len()];
    values[INPUT] = Some(input.data.clone());
    let mut stages = vec![];
    let mut times: Vec<(String, f64)> = vec![];
    for (i, (c, p)) in net.convs.iter().zip(&model.params).enumerate() {
        let t = std::time::Instant::now();
        let (oh, ow) = shapes[c.output];
        let (ih, iw) = shapes[c.inputs[0]];
        let concat: Vec<f32>;
        let x: &[f32] = if c.inputs.len() == 1 {
            values[c.inputs[0]]
                .as_deref()
                .expect("input computed before use")
        } else {
            // FID: upsample coarser inputs to the output size and concatenate along channels.
            let mut buf = Vec::with_capacity(c.cin * oh * ow);
            for &t in &c.inputs {
                let v = values[t].as_deref().expect("input computed before use");
                let (th, tw) = shapes[t];
                if (th, tw) == (oh, ow) {
                    buf.extend_from_slice(v);
                } else {
                    buf.extend(upsample_bilinear_align_corners(
                        v,
                        net.tensors[t].channels,
                        th,
                        tw,
                        oh,
                        ow,
                    ));
                }
            }
            concat = buf;
            &concat
        };
        let (mut y, _, _) = conv2d(x, &c.shape(c.cin, ih, iw), &p.weight, Some(&p.bias));
        if let Some(r) = c.residual {
            add_inplace(
                &mut y,
                values[r].as_deref().expect("residual computed before use"),
            );
        }
        if c.activation == Activation::LeakyRelu {
            leaky_relu_inplace(&mut y);
        }
        if keep(c.output) {
            let name = net
                .stages
                .iter()
                .find(|s| s.tensor == c.output)
                .map(|s| s.name.clone());
            if let Some(name) = name {
                stages.push((
                    name,
                    FeatureMap {
                        channels: c.cout,
                        height: oh,
                        width: ow,
                        data: y.clone(),
                    },
                ));
            }
        }
        values[c.output] = Some(y);
        for &t in c.inputs.iter().chain(c.residual.iter()) {
            if last_use[t] == i && t != INPUT {
                values[t] = None;
            }
        }
        let stage = crate::model::stage_of(&c.name);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        match times.last_mut() {
            Some(e) if e.0 == stage => e.1 += ms,
            _ => times.push((stage, ms)),
        }
    }
    let lt = net.logits();
    let (h, w) = shapes[lt];
    let logits = values[lt].take().expect("logits computed");
    let t = std::time::Instant::now();
    let labels = argmax_channels(&logits, net.classes, h * w);
    times.push(("argmax".to_string(), t.elapsed().as_secs_f64() * 1e3));
    Ok(CpuForward {
        stages,
        logits: FeatureMap {
            channels: net.classes,
            height: h,
            width: w,
            data: logits,
        },
        labels,
        times,
    })
}
