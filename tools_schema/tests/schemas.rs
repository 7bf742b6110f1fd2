//! Snapshots of every schema a model sees, and the validator's properties.
//!
//! A changed schema changes what models are told: the snapshot makes that show up in review.
//! Regenerate with `UPDATE_SNAPSHOTS=1 cargo test -p capstan-tools-schema`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use capstan_tools_schema::{
    TOOL_NAMES, ToolCall, parse_tool_call, parse_tool_call_value, render_gemini, render_openai, tool_definitions,
};
use proptest::prelude::*;
use serde_json::{Value, json};

fn snapshot(name: &str, value: &Value) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/snapshots").join(name);
    let text = serde_json::to_string_pretty(value).unwrap() + "\n";
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        std::fs::write(&path, &text).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&path).unwrap_or_else(|_| panic!("missing snapshot {}", path.display()));
    assert_eq!(text, expected, "schema {name} changed; review it and run with UPDATE_SNAPSHOTS=1");
}

#[test]
fn openai_schemas_match_the_snapshot() {
    snapshot("openai.json", &render_openai(&tool_definitions()));
}

#[test]
fn gemini_schemas_match_the_snapshot() {
    snapshot("gemini.json", &render_gemini(&tool_definitions()));
}

/// Walks every object schema.
fn objects(v: &Value, out: &mut Vec<Value>) {
    match v {
        Value::Object(m) => {
            if m.get("type") == Some(&json!("object")) {
                out.push(v.clone());
            }
            m.values().for_each(|c| objects(c, out));
        }
        Value::Array(a) => a.iter().for_each(|c| objects(c, out)),
        _ => {}
    }
}

#[test]
fn openai_schemas_are_strict() {
    let tools = render_openai(&tool_definitions());
    let names: Vec<&str> = tools.as_array().unwrap().iter().map(|t| t["function"]["name"].as_str().unwrap()).collect();
    assert_eq!(names, TOOL_NAMES);
    for t in tools.as_array().unwrap() {
        assert_eq!(t["function"]["strict"], json!(true));
        assert!(!t["function"]["description"].as_str().unwrap().is_empty());
        let mut found = Vec::new();
        objects(&t["function"]["parameters"], &mut found);
        assert!(!found.is_empty());
        for o in found {
            assert_eq!(o["additionalProperties"], json!(false), "{o}");
            let props: Vec<&String> = o["properties"].as_object().unwrap().keys().collect();
            let required: Vec<&str> = o["required"].as_array().unwrap().iter().map(|r| r.as_str().unwrap()).collect();
            assert_eq!(props.len(), required.len(), "every field required: {o}");
        }
        // No JSON Schema keywords that strict mode rejects.
        let text = t.to_string();
        for banned in ["$ref", "$defs", "format", "$schema", "title"] {
            assert!(!text.contains(banned), "{banned} in {text}");
        }
    }
}

#[test]
fn gemini_schemas_use_the_openapi_subset() {
    let text = render_gemini(&tool_definitions()).to_string();
    for banned in ["additionalProperties", "$ref", "anyOf", "\"null\"", "format"] {
        assert!(!text.contains(banned), "{banned} in {text}");
    }
    assert!(text.contains("\"nullable\":true"));
}

fn arbitrary_json() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i32>().prop_map(|i| json!(i)),
        (-1e6f64..1e6).prop_map(|f| json!(f)),
        "[a-z ]{0,12}".prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::btree_map("(target|place|to|forward_m|turn_rad|summary|success|[a-z]{1,6})", inner, 0..4)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

proptest! {
    /// Whatever a model sends, the validator answers without panicking.
    #[test]
    fn never_panics(name in "(pick|open|close|drop|move_base|look|done|[a-z_]{0,10})", args in arbitrary_json(), raw in ".{0,40}") {
        let _ = parse_tool_call_value(&name, &args);
        let _ = parse_tool_call(&name, &raw);
    }

    /// Accepted calls are well formed: they serialise back to arguments that are accepted again
    /// as the same call.
    #[test]
    fn accepted_calls_round_trip(name in prop::sample::select(TOOL_NAMES.to_vec()), args in arbitrary_json()) {
        if let Ok(call) = parse_tool_call_value(name, &args) {
            let v = serde_json::to_value(&call).unwrap();
            prop_assert_eq!(v["name"].as_str(), Some(call.name()));
            let again = parse_tool_call_value(call.name(), &v["arguments"]).unwrap();
            prop_assert_eq!(again, call);
        }
    }

    /// Valid input is accepted.
    #[test]
    fn valid_calls_are_accepted(target in "[a-z]{1,10}( [a-z]{1,10}){0,2}", forward in -5.0f64..5.0, ok in any::<bool>()) {
        for tool in ["pick", "open", "close"] {
            let accepted = matches!(
                parse_tool_call(tool, &json!({ "target": target }).to_string()),
                Ok(ToolCall::Pick(_) | ToolCall::Open(_) | ToolCall::Close(_))
            );
            prop_assert!(accepted);
        }
        let move_base = json!({ "to": null, "forward_m": forward, "turn_rad": null }).to_string();
        prop_assert!(parse_tool_call("move_base", &move_base).is_ok());
        let done = json!({ "summary": target, "success": ok }).to_string();
        prop_assert!(parse_tool_call("done", &done).is_ok());
        let drop = json!({ "place": target }).to_string();
        prop_assert!(parse_tool_call("drop", &drop).is_ok());
    }
}
