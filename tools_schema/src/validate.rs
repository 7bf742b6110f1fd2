//! Checking raw tool calls from a model, with errors a model can act on.

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::schema::{Schema, tool_definitions};
use crate::tools::{MoveBaseArgs, TOOL_NAMES, ToolCall};

/// One problem with one argument.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FieldError {
    /// Where, as `tool.field` (nested fields joined with dots).
    pub path: String,
    /// What is wrong and what is expected.
    pub problem: String,
}

/// Why a tool call was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ToolCallError {
    /// No tool has this name.
    #[error("unknown tool {name:?}; the tools are: {available}")]
    UnknownTool {
        /// The name given.
        name: String,
        /// The tool names, comma-separated.
        available: String,
    },
    /// The arguments are not JSON at all.
    #[error("the arguments of {tool} are not valid JSON ({reason}); send a JSON object")]
    MalformedJson {
        /// The tool.
        tool: String,
        /// The parser's message.
        reason: String,
    },
    /// The arguments are JSON but do not fit the tool.
    #[error("invalid arguments for {tool}: {}", .errors.iter().map(|e| format!("{}: {}", e.path, e.problem)).collect::<Vec<_>>().join("; "))]
    InvalidArguments {
        /// The tool.
        tool: String,
        /// Every problem found, not just the first.
        errors: Vec<FieldError>,
    },
}

impl ToolCallError {
    /// A short machine-readable kind.
    pub fn kind(&self) -> &'static str {
        match self {
            ToolCallError::UnknownTool { .. } => "unknown_tool",
            ToolCallError::MalformedJson { .. } => "malformed_json",
            ToolCallError::InvalidArguments { .. } => "invalid_arguments",
        }
    }

    /// The text returned to the model as the tool result, so that it can correct the call.
    pub fn model_message(&self) -> String {
        format!("error ({}): {self}. Nothing was executed; correct the call and try again.", self.kind())
    }
}

/// Checks `value` against `schema`, pushing every problem found under `path`.
fn check(schema: &Schema, value: &Value, path: &str, errors: &mut Vec<FieldError>) {
    let mut fail = |problem: String| errors.push(FieldError { path: path.to_string(), problem });
    match (schema, value) {
        (Schema::Nullable(_), Value::Null) => {}
        (Schema::Nullable(inner), v) => check(inner, v, path, errors),
        (Schema::String { enumeration, .. }, Value::String(s)) => {
            if s.trim().is_empty() {
                fail("must not be empty".into());
            } else if let Some(allowed) = enumeration
                && !allowed.iter().any(|a| a == s)
            {
                fail(format!("{s:?} is not allowed; expected one of {}", allowed.join(", ")));
            }
        }
        (Schema::Number { .. }, Value::Number(_)) | (Schema::Boolean { .. }, Value::Bool(_)) => {}
        (Schema::Integer { .. }, Value::Number(n)) if n.is_i64() || n.is_u64() => {}
        (Schema::Array { items, .. }, Value::Array(a)) => {
            for (i, item) in a.iter().enumerate() {
                check(items, item, &format!("{path}[{i}]"), errors);
            }
        }
        (Schema::Object { properties, required, .. }, Value::Object(map)) => {
            for key in map.keys() {
                if !properties.iter().any(|(n, _)| n == key) {
                    let expected: Vec<&str> = properties.iter().map(|(n, _)| n.as_str()).collect();
                    let expected = if expected.is_empty() { "no fields".to_string() } else { expected.join(", ") };
                    errors.push(FieldError {
                        path: format!("{path}.{key}"),
                        problem: format!("unknown field; expected {expected}"),
                    });
                }
            }
            for (name, prop) in properties {
                let sub = format!("{path}.{name}");
                match map.get(name) {
                    Some(v) => check(prop, v, &sub, errors),
                    // Strict mode always sends optional fields as null; tolerate their absence.
                    None if matches!(prop, Schema::Nullable(_)) => {}
                    None if required.contains(name) => {
                        errors
                            .push(FieldError { path: sub, problem: format!("missing; expected {}", prop.type_name()) });
                    }
                    None => {}
                }
            }
        }
        (s, v) => fail(format!("expected {}, got {}", s.type_name(), describe(v))),
    }
}

fn describe(v: &Value) -> String {
    let text = v.to_string();
    let shown: String = text.chars().take(40).collect();
    let kind = match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    };
    if shown.len() < text.len() { format!("{kind} {shown}...") } else { format!("{kind} {shown}") }
}

/// Rules the schema cannot say: `move_base` takes a place or a relative motion, not both, and a
/// relative motion within sane bounds.
fn check_semantics(call: &ToolCall, errors: &mut Vec<FieldError>) {
    if let ToolCall::MoveBase(MoveBaseArgs { to, forward_m, turn_rad }) = call {
        let relative = forward_m.is_some() || turn_rad.is_some();
        let err = |path: &str, problem: &str| FieldError { path: format!("move_base.{path}"), problem: problem.into() };
        match (to, relative) {
            (Some(_), true) => errors.push(err("to", "give either a place or forward_m/turn_rad, not both")),
            (None, false) => errors.push(err("to", "give a place to drive to, or forward_m and/or turn_rad")),
            _ => {}
        }
        if let Some(f) = forward_m
            && f.abs() > 10.0
        {
            errors.push(err("forward_m", "must be within -10..10 m; drive in several moves"));
        }
        if let Some(t) = turn_rad
            && t.abs() > std::f64::consts::TAU
        {
            errors.push(err("turn_rad", "must be within -6.28..6.28 rad"));
        }
    }
}

fn typed<T: DeserializeOwned>(tool: &str, value: Value, wrap: fn(T) -> ToolCall) -> Result<ToolCall, ToolCallError> {
    serde_json::from_value(value).map(wrap).map_err(|e| ToolCallError::InvalidArguments {
        tool: tool.to_string(),
        errors: vec![FieldError { path: tool.to_string(), problem: e.to_string() }],
    })
}

/// Checks a tool call whose arguments are already parsed JSON (Gemini's `functionCall.args`).
/// Empty arguments (`null`) count as an empty object.
pub fn parse_tool_call_value(name: &str, arguments: &Value) -> Result<ToolCall, ToolCallError> {
    let definitions = tool_definitions();
    let Some(def) = definitions.iter().find(|d| d.name == name) else {
        return Err(ToolCallError::UnknownTool {
            name: name.chars().take(64).collect(),
            available: TOOL_NAMES.join(", "),
        });
    };
    let args = if arguments.is_null() { Value::Object(serde_json::Map::new()) } else { arguments.clone() };
    let mut errors = Vec::new();
    check(&def.parameters, &args, name, &mut errors);
    if !errors.is_empty() {
        return Err(ToolCallError::InvalidArguments { tool: name.to_string(), errors });
    }
    let call = match name {
        "pick" => typed(name, args, ToolCall::Pick)?,
        "open" => typed(name, args, ToolCall::Open)?,
        "close" => typed(name, args, ToolCall::Close)?,
        "drop" => typed(name, args, ToolCall::Drop)?,
        "move_base" => typed(name, args, ToolCall::MoveBase)?,
        "look" => typed(name, args, ToolCall::Look)?,
        _ => typed(name, args, ToolCall::Done)?,
    };
    check_semantics(&call, &mut errors);
    if errors.is_empty() { Ok(call) } else { Err(ToolCallError::InvalidArguments { tool: name.to_string(), errors }) }
}

/// Checks a tool call whose arguments arrive as a JSON string (OpenAI's `function.arguments`).
/// An empty string counts as no arguments.
pub fn parse_tool_call(name: &str, arguments: &str) -> Result<ToolCall, ToolCallError> {
    let value = if arguments.trim().is_empty() {
        Value::Null
    } else {
        serde_json::from_str(arguments).map_err(|e| ToolCallError::MalformedJson {
            tool: name.chars().take(64).collect(),
            reason: e.to_string(),
        })?
    };
    parse_tool_call_value(name, &value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tools::{DropArgs, PickArgs};

    fn invalid(name: &str, args: &str) -> Vec<FieldError> {
        match parse_tool_call(name, args) {
            Err(ToolCallError::InvalidArguments { errors, .. }) => errors,
            other => panic!("{name}({args}) gave {other:?}"),
        }
    }

    #[test]
    fn valid_calls_parse() {
        assert_eq!(
            parse_tool_call("pick", r#"{"target": "red mug"}"#).unwrap(),
            ToolCall::Pick(PickArgs { target: "red mug".into() })
        );
        assert_eq!(parse_tool_call("drop", r#"{"place": null}"#).unwrap(), ToolCall::Drop(DropArgs { place: None }));
        // A missing nullable field is tolerated.
        assert_eq!(parse_tool_call("drop", "{}").unwrap(), ToolCall::Drop(DropArgs { place: None }));
        assert!(matches!(parse_tool_call("look", "").unwrap(), ToolCall::Look(_)));
        assert!(parse_tool_call("move_base", r#"{"to": null, "forward_m": 0.5, "turn_rad": null}"#).is_ok());
        assert!(parse_tool_call("done", r#"{"summary": "done", "success": true}"#).is_ok());
    }

    #[test]
    fn errors_name_the_field_and_what_is_expected() {
        let e = invalid("pick", "{}");
        assert_eq!(e, vec![FieldError { path: "pick.target".into(), problem: "missing; expected a string".into() }]);
        let e = invalid("pick", r#"{"target": 3}"#);
        assert_eq!(e[0].path, "pick.target");
        assert!(e[0].problem.contains("expected a string, got a number 3"), "{e:?}");
        let e = invalid("pick", r#"{"target": "mug", "force": 10}"#);
        assert_eq!(e[0].path, "pick.force");
        assert!(e[0].problem.contains("expected target"));
        let e = invalid("done", r#"{"summary": "", "success": "yes"}"#);
        assert_eq!(e.len(), 2, "every problem is reported: {e:?}");
        let e = invalid("move_base", r#"{"to": "bin", "forward_m": 1.0, "turn_rad": null}"#);
        assert!(e[0].problem.contains("not both"));
        let e = invalid("move_base", r#"{"to": null, "forward_m": null, "turn_rad": null}"#);
        assert_eq!(e[0].path, "move_base.to");
    }

    #[test]
    fn unknown_tools_and_broken_json_are_typed_errors() {
        let e = parse_tool_call("pik", "{}").unwrap_err();
        assert_eq!(e.kind(), "unknown_tool");
        assert!(e.model_message().contains("pick, open, close"));
        let e = parse_tool_call("pick", r#"{"target": "mug""#).unwrap_err();
        assert_eq!(e.kind(), "malformed_json");
        let e = parse_tool_call("pick", "[1, 2]").unwrap_err();
        assert_eq!(e.kind(), "invalid_arguments");
    }
}
