//! The web export's JSON (src/gpu/export/): the JSON Schema `fidnet web` writes beside the plans
//! (`plan_schema`, derived from the serde structs) accepts what the exporter writes — the kernel set on
//! any machine, an exported plan where there is an adapter — and refuses a plan with a field removed,
//! naming the field, through a validator written here (the JSON Schema subset the browser runtime's
//! `web/src/schema.js` reads). Whole-number override constants are JSON integers, as the hand-written
//! writer wrote them.

mod common;

use fidnet::gpu::export::{kernel_set_json, plan_schema, FORMAT_VERSION};
use serde_json::Value;

/// The first problem of `v` against `s` (`None`: it conforms), as `PATH: problem`.
fn check(root: &Value, s: &Value, v: &Value, path: &str) -> Option<String> {
    let Some(s) = s.as_object() else {
        return (s == &Value::Bool(false)).then(|| format!("{path}: not allowed"));
    };
    if let Some(r) = s.get("$ref").and_then(Value::as_str) {
        let name = r.strip_prefix("#/$defs/")?;
        let target = &root["$defs"][name];
        if target.is_null() {
            return Some(format!("{path}: undefined reference {r}"));
        }
        if let Some(e) = check(root, target, v, path) {
            return Some(e);
        }
    }
    if let Some(t) = s.get("type") {
        let types: Vec<&str> = match t {
            Value::String(t) => vec![t.as_str()],
            Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
            _ => vec![],
        };
        let is = |t: &str| match t {
            "null" => v.is_null(),
            "boolean" => v.is_boolean(),
            "integer" => v.is_i64() || v.is_u64(),
            "number" => v.is_number(),
            "string" => v.is_string(),
            "array" => v.is_array(),
            "object" => v.is_object(),
            _ => false,
        };
        if !types.iter().any(|t| is(t)) {
            return Some(format!(
                "{path}: expected {}, found {v}",
                types.join(" or ")
            ));
        }
    }
    if let Some(c) = s.get("const") {
        if c != v {
            return Some(format!("{path}: expected {c}, found {v}"));
        }
    }
    if let Some(e) = s.get("enum").and_then(Value::as_array) {
        if !e.contains(v) {
            return Some(format!("{path}: {v} is none of {e:?}"));
        }
    }
    if let (Some(min), Some(x)) = (s.get("minimum").and_then(Value::as_f64), v.as_f64()) {
        if x < min {
            return Some(format!("{path}: {x} is below the minimum {min}"));
        }
    }
    if let Some(items) = v.as_array() {
        let n = items.len() as u64;
        if s.get("minItems")
            .and_then(Value::as_u64)
            .is_some_and(|m| n < m)
            || s.get("maxItems")
                .and_then(Value::as_u64)
                .is_some_and(|m| n > m)
        {
            return Some(format!("{path}: {n} items"));
        }
        if let Some(item) = s.get("items") {
            for (i, x) in items.iter().enumerate() {
                if let Some(e) = check(root, item, x, &format!("{path}[{i}]")) {
                    return Some(e);
                }
            }
        }
    }
    if let Some(obj) = v.as_object() {
        for key in s
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let key = key.as_str().unwrap_or_default();
            if !obj.contains_key(key) {
                return Some(format!("{path}.{key}: missing"));
            }
        }
        for (key, sub) in s
            .get("properties")
            .and_then(Value::as_object)
            .into_iter()
            .flatten()
        {
            if let Some(x) = obj.get(key) {
                if let Some(e) = check(root, sub, x, &format!("{path}.{key}")) {
                    return Some(e);
                }
            }
        }
    }
    if let Some(alts) = s.get("oneOf").or(s.get("anyOf")).and_then(Value::as_array) {
        let errors: Vec<String> = alts
            .iter()
            .filter_map(|a| check(root, a, v, path))
            .collect();
        if errors.len() == alts.len() {
            // The alternative whose tag (a const property) the value carries, else the first.
            let tagged = alts.iter().position(|a| {
                let a = match a.get("$ref").and_then(Value::as_str) {
                    Some(r) => &root["$defs"][r.trim_start_matches("#/$defs/")],
                    None => a,
                };
                a["properties"].as_object().is_some_and(|p| {
                    p.iter()
                        .any(|(k, s)| s.get("const").is_some_and(|c| v.get(k) == Some(c)))
                })
            });
            return Some(errors[tagged.unwrap_or(0)].clone());
        }
    }
    None
}

fn validate(schema: &Value, v: &Value) -> Option<String> {
    check(schema, schema, v, "plan")
}

/// The schema fixes the format and the version, and requires every field the runtime reads.
fn the_schema_fixes_format_and_version() {
    let schema = plan_schema();
    assert_eq!(schema["properties"]["format"]["const"], "fidnet-plan");
    assert_eq!(schema["properties"]["version"]["const"], FORMAT_VERSION);
    let required: Vec<&str> = schema["required"]
        .as_array()
        .expect("required")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for key in [
        "format",
        "version",
        "height",
        "width",
        "dataBytes",
        "variants",
    ] {
        assert!(required.contains(&key), "{key} is not required");
    }
    // What the runtime dereferences in a dispatch is required there (written here, not derived).
    let dispatch = &schema["$defs"]["Dispatch"]["required"];
    for key in ["kernel", "bindGroup", "workgroups"] {
        assert!(
            dispatch.as_array().unwrap().contains(&Value::from(key)),
            "Dispatch.{key} is not required: {dispatch}"
        );
    }
}

/// Every kernel of the kernel set conforms to the schema's kernel definition; constants are integers.
fn the_kernel_set_conforms_to_the_schema() {
    let schema = plan_schema();
    let text = kernel_set_json().expect("kernel set");
    let set: Value = serde_json::from_str(&text).expect("the kernel set is JSON");
    assert_eq!(set["format"], "fidnet-kernels");
    assert_eq!(set["version"], FORMAT_VERSION);
    let kernels = set["kernels"].as_array().expect("kernels");
    assert!(!kernels.is_empty());
    let def = serde_json::json!({ "$ref": "#/$defs/KernelJson" });
    for (i, k) in kernels.iter().enumerate() {
        if let Some(e) = check(&schema, &def, k, &format!("kernels[{i}]")) {
            panic!("{e}");
        }
        assert!(
            k.get("requires").is_some() != k.get("unsupported").is_some(),
            "{}: exactly one of requires and unsupported",
            k["label"]
        );
    }
    // A 3x3 stride-1 direct convolution's overrides, as the hand-written writer printed f64 3.0.
    assert!(
        text.contains(r#""constants":{"KSIZE":3,"STRIDE":1}"#),
        "conv overrides are not written as integers"
    );
    assert!(!text.contains(r#""KSIZE":3.0"#));
    let mut spoiled = kernels[0].clone();
    spoiled.as_object_mut().unwrap().remove("entry");
    assert_eq!(
        check(&schema, &def, &spoiled, "kernels[0]").as_deref(),
        Some("kernels[0].entry: missing")
    );
}

/// A plan exported on the adapter conforms; with a field removed it is refused, naming the field.
fn an_exported_plan_conforms_and_a_spoiled_one_is_refused(_ctx: &fidnet::gpu::GpuContext) {
    let _g = common::gpu_lock();
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
            .expect("an adapter");
    let model = fidnet::model::Model::load_spec("demo", 0).expect("demo model");
    let sensor = fidnet::sensor::Sensor::preset("hdl64")
        .unwrap()
        .with_overrides(&fidnet::sensor::SensorOverrides {
            height: Some(64),
            width: Some(512),
            ..Default::default()
        });
    let plan = fidnet::gpu::export::export_plan(
        &adapter,
        &model,
        &sensor,
        fidnet::stages::postprocess::PostProcess::Nla,
        1000,
    )
    .expect("export");
    let schema = plan_schema();
    let mut v: Value = serde_json::from_str(&plan.json).expect("the plan is JSON");
    assert_eq!(validate(&schema, &v), None);
    assert_eq!(v["dataBytes"], plan.data.len() as u64);
    let frame = v["variants"][0]["frame"].as_array().unwrap();
    let i = frame
        .iter()
        .position(|s| s["op"] == "pass")
        .expect("a pass");
    v["variants"][0]["frame"][i]["dispatches"][0]
        .as_object_mut()
        .unwrap()
        .remove("workgroups");
    assert_eq!(
        validate(&schema, &v),
        Some(format!(
            "plan.variants[0].frame[{i}].dispatches[0].workgroups: missing"
        ))
    );
    v["variants"][0]["frame"][i]["op"] = "blit".into();
    assert!(validate(&schema, &v).is_some(), "an unknown op passes");
}

test_main!(
    cpu: [
        the_schema_fixes_format_and_version,
        the_kernel_set_conforms_to_the_schema,
    ],
    gpu: [an_exported_plan_conforms_and_a_spoiled_one_is_refused],
);
