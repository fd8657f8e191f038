//! Inputs found by fuzzing (`fuzz/`) and the mutation test (`tests/mutation.rs`) that once crashed
//! fidnet, kept as regression tests.

use fidnet::model::weights::encode_safetensors;

/// The mutation test's weight-file builder found that `encode_safetensors` panicked (index out of
/// bounds inside safetensors' serializer) when two tensors had the same name; it is now an error.
#[test]
fn encode_safetensors_rejects_a_repeated_name() {
    let t = vec![
        ("a.weight".to_string(), vec![1], vec![1.0f32]),
        ("a.weight".to_string(), vec![1], vec![2.0f32]),
    ];
    for dtype in ["F32", "F16", "BF16"] {
        let err = encode_safetensors(&t, dtype).unwrap_err();
        assert!(err.contains("'a.weight' appears twice"), "{err}");
    }
}
