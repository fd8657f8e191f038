//! Seeded random weights with the authors' key names, for tests, `fidnet verify` and benchmarks when no
//! trained model is at hand. Weights are He-scaled and BatchNorm statistics non-trivial, so activations
//! stay O(1) through the 40 layers and folding is exercised.

/// The shape of a `ResNet34_point` + `SemanticHead` model.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topology {
    /// Input channels (8 with normals).
    pub in_channels: usize,
    /// Output channels of the four stem 1×1 convs.
    pub stem: [usize; 4],
    /// Width of layer1–4.
    pub widths: [usize; 4],
    /// BasicBlocks in layer1–4.
    pub blocks: [usize; 4],
    /// Output channels of head conv_1 and conv_2.
    pub head: [usize; 2],
    /// Classes.
    pub classes: usize,
}

impl Topology {
    /// The released model's shapes (6,054,612 trainable parameters).
    pub fn released() -> Topology {
        Topology {
            in_channels: 8,
            stem: [64, 128, 256, 512],
            widths: [128; 4],
            blocks: [3, 4, 6, 3],
            head: [512, 128],
            classes: 20,
        }
    }

    /// The same topology with every width divided by `div` (at least 4 channels each).
    pub fn narrow(div: usize) -> Topology {
        let r = Topology::released();
        let d = |c: usize| (c / div).max(4);
        Topology {
            stem: r.stem.map(d),
            widths: r.widths.map(d),
            head: r.head.map(d),
            ..r
        }
    }

    /// (name, shape) of every tensor of the state_dict (without `num_batches_tracked`), in module order.
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v = vec![];
        let conv = |v: &mut Vec<(String, Vec<usize>)>,
                    n: &str,
                    o: usize,
                    i: usize,
                    k: usize,
                    bias: bool| {
            v.push((format!("{n}.weight"), vec![o, i, k, k]));
            if bias {
                v.push((format!("{n}.bias"), vec![o]));
            }
        };
        let bn = |v: &mut Vec<(String, Vec<usize>)>, n: &str, c: usize| {
            for p in ["weight", "bias", "running_mean", "running_var"] {
                v.push((format!("{n}.{p}"), vec![c]));
            }
        };
        let stem_bn = ["backend.bn_0", "backend.bn", "backend.bn_1", "backend.bn_2"];
        let mut c = self.in_channels;
        for (i, &o) in self.stem.iter().enumerate() {
            conv(&mut v, &format!("backend.conv{}", i + 1), o, c, 1, true);
            bn(&mut v, stem_bn[i], o);
            c = o;
        }
        for l in 0..4 {
            let w = self.widths[l];
            for j in 0..self.blocks[l] {
                let p = format!("backend.layer{}.{j}", l + 1);
                let stride = if l > 0 && j == 0 { 2 } else { 1 };
                conv(&mut v, &format!("{p}.conv1"), w, c, 3, false);
                bn(&mut v, &format!("{p}.bn1"), w);
                conv(&mut v, &format!("{p}.conv2"), w, w, 3, false);
                bn(&mut v, &format!("{p}.bn2"), w);
                if stride != 1 || c != w {
                    conv(&mut v, &format!("{p}.downsample.0"), w, c, 1, false);
                    bn(&mut v, &format!("{p}.downsample.1"), w);
                }
                c = w;
            }
        }
        let fid = self.stem[3] + self.widths.iter().sum::<usize>();
        conv(&mut v, "semantic_head.conv_1", self.head[0], fid, 1, true);
        bn(&mut v, "semantic_head.bn1", self.head[0]);
        conv(
            &mut v,
            "semantic_head.conv_2",
            self.head[1],
            self.head[0],
            1,
            true,
        );
        bn(&mut v, "semantic_head.bn2", self.head[1]);
        conv(
            &mut v,
            "semantic_head.semantic_output",
            self.classes,
            self.head[1],
            1,
            true,
        );
        v
    }
}

/// A small deterministic PRNG (xorshift64*), so results do not depend on a crate's version.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// Seeded generator (seed 0 is remapped).
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// Uniform in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (v >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }
}

/// Random tensors for `topo` (name, shape, values).
pub fn random_state_dict(topo: &Topology, seed: u64) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let mut rng = Rng::new(seed);
    topo.tensor_shapes()
        .into_iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let data: Vec<f32> = if name.ends_with(".weight") && shape.len() == 4 {
                // Uniform with the He variance 2/fan_in: U(−a, a), a = √(6/fan_in).
                let fan_in = (shape[1] * shape[2] * shape[3]) as f32;
                let a = (6.0 / fan_in).sqrt();
                (0..n).map(|_| rng.uniform(-a, a)).collect()
            } else if name.ends_with("running_var") {
                (0..n).map(|_| rng.uniform(0.5, 2.0)).collect()
            } else if name.ends_with("running_mean") {
                (0..n).map(|_| rng.uniform(-0.3, 0.3)).collect()
            } else if name.ends_with(".weight") {
                (0..n).map(|_| rng.uniform(0.5, 1.5)).collect()
            } else {
                (0..n).map(|_| rng.uniform(-0.2, 0.2)).collect()
            };
            (name, shape, data)
        })
        .collect()
}
