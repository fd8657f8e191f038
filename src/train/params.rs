//! The trainable state of a [`Network`], layer by layer in [`Network::convs`] order and unfolded
//! (training needs the convolution and its BatchNorm apart): each conv's weight and bias, its BN's
//! γ, β and running statistics, read by the state_dict names the description records.

use crate::error::Result;
use crate::model::weights::WeightFile;
use crate::model::{Conv, Network};
use crate::train::float::Float;

/// A BatchNorm's parameters (γ, β) and running statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct BnParams<T> {
    /// γ (`weight`).
    pub gamma: Vec<T>,
    /// β (`bias`).
    pub beta: Vec<T>,
    /// `running_mean`.
    pub running_mean: Vec<T>,
    /// `running_var`.
    pub running_var: Vec<T>,
}

/// One [`Conv`] node's state.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerParams<T> {
    /// OIHW weight.
    pub weight: Vec<T>,
    /// The conv's bias, if it has one.
    pub bias: Option<Vec<T>>,
    /// The BatchNorm after it, if any.
    pub bn: Option<BnParams<T>>,
}

/// The gradients of one layer's trainable tensors (the same presence as its [`LayerParams`]).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerGrads<T> {
    /// Of the weight.
    pub weight: Vec<T>,
    /// Of the bias.
    pub bias: Option<Vec<T>>,
    /// Of γ.
    pub gamma: Option<Vec<T>>,
    /// Of β.
    pub beta: Option<Vec<T>>,
}

/// The state_dict names and shapes of one layer's tensors, trainable ones first:
/// weight, bias, γ, β, running mean, running variance (those the layer has).
pub fn tensor_names(c: &Conv) -> Vec<(String, Vec<usize>)> {
    let mut v = vec![(
        format!("{}.weight", c.name),
        vec![c.cout, c.cin, c.kernel, c.kernel],
    )];
    if c.has_bias {
        v.push((format!("{}.bias", c.name), vec![c.cout]));
    }
    if let Some(bn) = &c.bn {
        for p in ["weight", "bias", "running_mean", "running_var"] {
            v.push((format!("{bn}.{p}"), vec![c.cout]));
        }
    }
    v
}

impl<T: Float> LayerParams<T> {
    /// The layer's tensors through `lookup(name, shape)`.
    fn read(c: &Conv, lookup: &mut impl FnMut(&str, &[usize]) -> Result<Vec<T>>) -> Result<Self> {
        let cout = [c.cout];
        let weight = lookup(
            &format!("{}.weight", c.name),
            &[c.cout, c.cin, c.kernel, c.kernel],
        )?;
        let bias = match c.has_bias {
            true => Some(lookup(&format!("{}.bias", c.name), &cout)?),
            false => None,
        };
        let bn = match &c.bn {
            None => None,
            Some(bn) => Some(BnParams {
                gamma: lookup(&format!("{bn}.weight"), &cout)?,
                beta: lookup(&format!("{bn}.bias"), &cout)?,
                running_mean: lookup(&format!("{bn}.running_mean"), &cout)?,
                running_var: lookup(&format!("{bn}.running_var"), &cout)?,
            }),
        };
        Ok(LayerParams { weight, bias, bn })
    }

    /// The trainable tensors in [`tensor_names`] order (weight, bias, γ, β).
    pub fn trainable_mut(&mut self) -> Vec<&mut Vec<T>> {
        let mut v = vec![&mut self.weight];
        v.extend(self.bias.as_mut());
        if let Some(bn) = self.bn.as_mut() {
            v.push(&mut bn.gamma);
            v.push(&mut bn.beta);
        }
        v
    }
}

impl<T: Float> LayerGrads<T> {
    /// The gradients in [`LayerParams::trainable_mut`] order.
    pub fn tensors(&self) -> Vec<&Vec<T>> {
        let mut v = vec![&self.weight];
        v.extend(self.bias.as_ref());
        v.extend(self.gamma.as_ref());
        v.extend(self.beta.as_ref());
        v
    }
}

/// Every layer's state, one per [`Network::convs`] entry.
pub fn read_params<T: Float>(
    net: &Network,
    mut lookup: impl FnMut(&str, &[usize]) -> Result<Vec<T>>,
) -> Result<Vec<LayerParams<T>>> {
    net.convs
        .iter()
        .map(|c| LayerParams::read(c, &mut lookup))
        .collect()
}

/// Every layer's state from a weight file (its f32 values, whatever was stored).
pub fn params_from_weights<T: Float>(
    net: &Network,
    wf: &WeightFile,
) -> Result<Vec<LayerParams<T>>> {
    read_params(net, |name, shape| {
        Ok(wf
            .get(name, shape)?
            .data
            .iter()
            .map(|&v| T::from_f64(v as f64))
            .collect())
    })
}
