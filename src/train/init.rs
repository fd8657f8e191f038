//! Where a run's weights start when it is not fine-tuning: the architecture by name (the released
//! widths, or the demo model's quarter widths) and PyTorch's own initialisation of its modules,
//! which the authors' model keeps (it sets none of its own): every convolution's weight and bias
//! uniform in `±1/√fan_in` (`Conv2d.reset_parameters`: `kaiming_uniform_(a=√5)` and its bias rule),
//! every BatchNorm γ = 1, β = 0, running mean 0, running variance 1.

use serde::{Deserialize, Serialize};

use crate::model::random::Topology;
use crate::train::rng::{Purpose, SplitMix64};

/// An architecture by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    /// The released model (6,054,612 parameters).
    Released,
    /// The demo model's: every width a quarter (381,636 parameters, `data/demo_w4.md`).
    Demo,
}

impl Arch {
    /// Its shapes.
    pub fn topology(self) -> Topology {
        match self {
            Arch::Released => Topology::released(),
            Arch::Demo => Topology::narrow(4),
        }
    }
}

/// What a tensor of the state_dict is, from its name and its place: a convolution's bias is listed
/// right after its weight, a BatchNorm's four tensors after the convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    ConvWeight,
    ConvBias,
    Gamma,
    Beta,
    RunningMean,
    RunningVar,
}

fn role(name: &str, shape: &[usize], previous: Option<Role>) -> Role {
    match () {
        _ if shape.len() == 4 => Role::ConvWeight,
        _ if name.ends_with(".bias") && previous == Some(Role::ConvWeight) => Role::ConvBias,
        _ if name.ends_with("running_mean") => Role::RunningMean,
        _ if name.ends_with("running_var") => Role::RunningVar,
        _ if name.ends_with(".weight") => Role::Gamma,
        _ => Role::Beta,
    }
}

/// A model of `topo` as PyTorch initialises it, drawn from `seed`: (name, shape, values) of every
/// tensor of the state_dict, in module order. A convolution's bias shares its weight's bound
/// `1/√fan_in` (fan_in = in-channels × k × k); each tensor draws from its own stream.
pub fn kaiming_state_dict(topo: &Topology, seed: u64) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let mut previous = None;
    let mut bound = 1.0f64;
    let mut tensors = vec![];
    for (k, (name, shape)) in topo.tensor_shapes().into_iter().enumerate() {
        let r = role(&name, &shape, previous);
        if r == Role::ConvWeight {
            bound = 1.0 / ((shape[1] * shape[2] * shape[3]) as f64).sqrt();
        }
        let mut rng = SplitMix64::stream(seed, Purpose::Init, k as u64, 0);
        let mut uniform = || (bound * (2.0 * rng.next_f64() - 1.0)) as f32;
        let n: usize = shape.iter().product();
        let data = match r {
            Role::ConvWeight | Role::ConvBias => (0..n).map(|_| uniform()).collect(),
            Role::Gamma | Role::RunningVar => vec![1.0; n],
            Role::Beta | Role::RunningMean => vec![0.0; n],
        };
        tensors.push((name, shape, data));
        previous = Some(r);
    }
    tensors
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batchnorm_starts_as_identity_and_convolutions_within_their_bound() {
        let sd = kaiming_state_dict(&Topology::narrow(8), 5);
        let get = |n: &str| &sd.iter().find(|t| t.0 == n).unwrap().2;
        assert!(get("backend.bn_0.weight").iter().all(|&v| v == 1.0));
        assert!(get("backend.bn_0.bias").iter().all(|&v| v == 0.0));
        assert!(get("backend.bn_0.running_var").iter().all(|&v| v == 1.0));
        // conv1: 8 inputs, 1×1: bound 1/√8 for weight and bias, and the draws fill it.
        let bound = 1.0 / 8f32.sqrt();
        for name in ["backend.conv1.weight", "backend.conv1.bias"] {
            let v = get(name);
            assert!(v.iter().all(|x| x.abs() <= bound), "{name}");
            assert!(v.iter().any(|x| x.abs() > 0.5 * bound), "{name}");
        }
        // layer1.0.conv1: 3×3 over the stem's 64 channels.
        let b = 1.0 / (64.0f32 * 9.0).sqrt();
        assert!(get("backend.layer1.0.conv1.weight")
            .iter()
            .all(|x| x.abs() <= b));
        assert!(get("semantic_head.semantic_output.bias")
            .iter()
            .any(|&x| x != 0.0));
    }
}
