//! The weight loader (`WeightFile::from_bytes`) and, for files it accepts, the network build with
//! BatchNorm folding (`Model::from_weight_file`).
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.safetensors");
    let wf = match fidnet::model::weights::WeightFile::from_bytes(data, path) {
        Ok(wf) => wf,
        Err(e) => return common::check_err(&e, "fuzz.safetensors"),
    };
    match fidnet::model::Model::from_weight_file(&wf) {
        Ok(m) => {
            assert_eq!(m.params.len(), m.net.convs.len());
            for (c, p) in m.net.convs.iter().zip(&m.params) {
                assert_eq!(p.weight.len(), c.cout * c.cin * c.kernel * c.kernel);
                assert_eq!(p.bias.len(), c.cout);
            }
            let _ = m.net.summary();
        }
        Err(e) => common::check_err(&e, "fuzz.safetensors"),
    }
});
