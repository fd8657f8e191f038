//! Writes one training batch of the bundled SemanticKITTI frame, as `fidnet train` builds it, for
//! the PyTorch twin's trained-state step (`weights_tools/make_train_fixtures.py --trained`): two
//! 512-column windows of the frame's projection (columns 0..512 as they are, and 1024..1536 of the
//! x-flipped scan rolled by 100), the network input `[2][8][64][512]` f32, the learning class per
//! pixel (i64) and the cross-entropy's mask (f32).
//!
//!     cargo run --release --example write_train_batch -- target/train-fixtures/trained_batch.safetensors

use std::path::Path;

use fidnet::sensor::Sensor;
use fidnet::train::data::{example_from_scan, read_ground_truth, Augmentation, ColumnWindow};
use safetensors::tensor::TensorView;
use safetensors::Dtype;

fn main() {
    let out = std::env::args()
        .nth(1)
        .expect("usage: write_train_batch OUT.safetensors");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scan_path = root.join("data/sample/000000.bin");
    let scan = fidnet::io::scan::read_scan(&scan_path, None).expect("the bundled frame");
    let raw = read_ground_truth(&root.join("data/sample/000000.label"), &scan).expect("labels");
    let sensor = Sensor::default();
    let augs = [
        Augmentation {
            window: Some(ColumnWindow {
                start: 0,
                width: 512,
            }),
            ..Augmentation::default()
        },
        Augmentation {
            flip_x: true,
            roll: 100,
            window: Some(ColumnWindow {
                start: 1024,
                width: 512,
            }),
            ..Augmentation::default()
        },
    ];
    let (mut input, mut labels, mut mask) = (vec![], vec![], vec![]);
    for aug in &augs {
        let e = example_from_scan(scan.clone(), &raw, &sensor, true, aug).expect("projection");
        input.extend(e.input);
        labels.extend(e.labels.iter().map(|&l| l as i64));
        mask.extend(e.mask);
    }
    let h = sensor.height as usize;
    let bytes_f32 = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let (input_b, mask_b) = (bytes_f32(&input), bytes_f32(&mask));
    let labels_b: Vec<u8> = labels.iter().flat_map(|x| x.to_le_bytes()).collect();
    let views = [
        (
            "input",
            TensorView::new(Dtype::F32, vec![2, 8, h, 512], &input_b),
        ),
        (
            "labels",
            TensorView::new(Dtype::I64, vec![2, h, 512], &labels_b),
        ),
        (
            "mask",
            TensorView::new(Dtype::F32, vec![2, h, 512], &mask_b),
        ),
    ];
    let views: Vec<(&str, TensorView)> = views
        .into_iter()
        .map(|(k, v)| (k, v.expect("tensor")))
        .collect();
    let bytes = safetensors::serialize(views, None).expect("serialise");
    if let Some(dir) = Path::new(&out).parent() {
        std::fs::create_dir_all(dir).expect("output directory");
    }
    std::fs::write(&out, bytes).expect("write the batch");
    println!(
        "wrote {out}: 2 windows of 64×512 from {}",
        scan_path.display()
    );
}
