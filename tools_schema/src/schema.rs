//! A small schema tree normalised from `schemars` output, and its two renderings.

use schemars::JsonSchema;
use serde_json::{Map, Value, json};

use crate::tools::{CloseArgs, DoneArgs, DropArgs, LookArgs, MoveBaseArgs, OpenArgs, PickArgs};

/// The part of JSON Schema that tool arguments use.
#[derive(Debug, Clone, PartialEq)]
pub enum Schema {
    /// A string, optionally from a fixed set.
    String {
        /// What it means.
        description: Option<String>,
        /// Allowed values, if restricted.
        enumeration: Option<Vec<String>>,
    },
    /// A number.
    Number {
        /// What it means.
        description: Option<String>,
    },
    /// An integer.
    Integer {
        /// What it means.
        description: Option<String>,
    },
    /// A boolean.
    Boolean {
        /// What it means.
        description: Option<String>,
    },
    /// An array of one item type.
    Array {
        /// What it means.
        description: Option<String>,
        /// The item schema.
        items: Box<Schema>,
    },
    /// An object with named properties; no others are allowed.
    Object {
        /// What it means.
        description: Option<String>,
        /// Properties in a fixed order.
        properties: Vec<(String, Schema)>,
        /// Names of the properties that must be present (nullable ones may still be null).
        required: Vec<String>,
    },
    /// A value that may also be null (Rust's `Option`).
    Nullable(Box<Schema>),
}

fn description(v: &Value) -> Option<String> {
    v.get("description").and_then(Value::as_str).map(str::to_owned)
}

impl Schema {
    /// Normalises a `schemars` JSON Schema, resolving `$ref`s against `$defs`.
    fn from_json(v: &Value, defs: &Map<String, Value>) -> Result<Self, String> {
        if let Some(r) = v.get("$ref").and_then(Value::as_str) {
            let name = r.rsplit('/').next().unwrap_or(r);
            let target = defs.get(name).ok_or_else(|| format!("unresolved reference {r}"))?;
            return Self::from_json(target, defs);
        }
        for key in ["anyOf", "oneOf"] {
            if let Some(alts) = v.get(key).and_then(Value::as_array) {
                let non_null: Vec<&Value> = alts.iter().filter(|a| a.get("type") != Some(&json!("null"))).collect();
                if non_null.len() == 1 && alts.len() == 2 {
                    return Ok(Schema::Nullable(Box::new(Self::from_json(non_null[0], defs)?)));
                }
                return Err(format!("{key} with {} alternatives is not supported in tool arguments", alts.len()));
            }
        }
        let ty = match v.get("type") {
            Some(Value::String(t)) => t.clone(),
            Some(Value::Array(ts)) => {
                let names: Vec<&str> = ts.iter().filter_map(Value::as_str).collect();
                let non_null: Vec<&str> = names.iter().copied().filter(|t| *t != "null").collect();
                if non_null.len() == 1 && names.len() == 2 {
                    let mut inner = v.clone();
                    inner["type"] = json!(non_null[0]);
                    return Ok(Schema::Nullable(Box::new(Self::from_json(&inner, defs)?)));
                }
                return Err(format!("type list {names:?} is not supported in tool arguments"));
            }
            _ => return Err(format!("schema without a type: {v}")),
        };
        let description = description(v);
        Ok(match ty.as_str() {
            "string" => Schema::String {
                description,
                enumeration: v
                    .get("enum")
                    .and_then(Value::as_array)
                    .map(|e| e.iter().filter_map(Value::as_str).map(str::to_owned).collect()),
            },
            "number" => Schema::Number { description },
            "integer" => Schema::Integer { description },
            "boolean" => Schema::Boolean { description },
            "array" => Schema::Array {
                description,
                items: Box::new(Self::from_json(v.get("items").ok_or("array without items")?, defs)?),
            },
            "object" => {
                let mut properties = Vec::new();
                if let Some(props) = v.get("properties").and_then(Value::as_object) {
                    for (name, p) in props {
                        properties.push((name.clone(), Self::from_json(p, defs)?));
                    }
                }
                let required = v
                    .get("required")
                    .and_then(Value::as_array)
                    .map(|r| r.iter().filter_map(Value::as_str).map(str::to_owned).collect())
                    .unwrap_or_default();
                Schema::Object { description, properties, required }
            }
            other => return Err(format!("type {other} is not supported in tool arguments")),
        })
    }

    /// A short name of the expected JSON type, for error messages.
    pub fn type_name(&self) -> String {
        match self {
            Schema::String { enumeration: Some(e), .. } => format!("one of {}", e.join(", ")),
            Schema::String { .. } => "a string".into(),
            Schema::Number { .. } => "a number".into(),
            Schema::Integer { .. } => "an integer".into(),
            Schema::Boolean { .. } => "true or false".into(),
            Schema::Array { .. } => "an array".into(),
            Schema::Object { .. } => "an object".into(),
            Schema::Nullable(inner) => format!("{} or null", inner.type_name()),
        }
    }

    /// The schema as JSON Schema in OpenAI's strict form (every property required, optional
    /// ones nullable, no additional properties); also plain JSON Schema for other providers.
    pub fn openai(&self) -> Value {
        match self {
            Schema::Nullable(inner) => match inner.openai() {
                Value::Object(mut m)
                    if matches!(m.get("type"), Some(Value::String(_)))
                        && !matches!(**inner, Schema::Object { .. } | Schema::Array { .. }) =>
                {
                    let t = m.remove("type").unwrap_or(Value::Null);
                    m.insert("type".into(), json!([t, "null"]));
                    Value::Object(m)
                }
                other => json!({ "anyOf": [other, { "type": "null" }] }),
            },
            Schema::Object { description, properties, .. } => {
                let mut props = Map::new();
                for (name, p) in properties {
                    props.insert(name.clone(), p.openai());
                }
                // Strict mode: every property is required; optional ones are null unions.
                let mut m = Map::new();
                m.insert("type".into(), json!("object"));
                if let Some(d) = description {
                    m.insert("description".into(), json!(d));
                }
                m.insert("properties".into(), Value::Object(props));
                m.insert("required".into(), json!(properties.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>()));
                m.insert("additionalProperties".into(), json!(false));
                Value::Object(m)
            }
            Schema::Array { description, items } => {
                with_description(json!({ "type": "array", "items": items.openai() }), description)
            }
            leaf => leaf.leaf("string", "number", "integer", "boolean"),
        }
    }

    fn gemini(&self) -> Value {
        match self {
            Schema::Nullable(inner) => {
                let mut v = inner.gemini();
                v["nullable"] = json!(true);
                v
            }
            Schema::Object { description, properties, required } => {
                let mut props = Map::new();
                for (name, p) in properties {
                    props.insert(name.clone(), p.gemini());
                }
                let required: Vec<&String> = required
                    .iter()
                    .filter(|r| properties.iter().any(|(n, p)| n == *r && !matches!(p, Schema::Nullable(_))))
                    .collect();
                let mut m = Map::new();
                m.insert("type".into(), json!("OBJECT"));
                if let Some(d) = description {
                    m.insert("description".into(), json!(d));
                }
                m.insert("properties".into(), Value::Object(props));
                if !required.is_empty() {
                    m.insert("required".into(), json!(required));
                }
                Value::Object(m)
            }
            Schema::Array { description, items } => {
                with_description(json!({ "type": "ARRAY", "items": items.gemini() }), description)
            }
            leaf => leaf.leaf("STRING", "NUMBER", "INTEGER", "BOOLEAN"),
        }
    }

    fn leaf(&self, s: &str, n: &str, i: &str, b: &str) -> Value {
        match self {
            Schema::String { description, enumeration } => {
                let mut v = json!({ "type": s });
                if let Some(e) = enumeration {
                    v["enum"] = json!(e);
                }
                with_description(v, description)
            }
            Schema::Number { description } => with_description(json!({ "type": n }), description),
            Schema::Integer { description } => with_description(json!({ "type": i }), description),
            Schema::Boolean { description } => with_description(json!({ "type": b }), description),
            _ => Value::Null,
        }
    }
}

fn with_description(mut v: Value, description: &Option<String>) -> Value {
    if let Some(d) = description {
        v["description"] = json!(d);
    }
    v
}

/// One tool as offered to a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolDefinition {
    /// Name (`[a-z_]+`).
    pub name: &'static str,
    /// What the tool does, from the argument type's doc comment.
    pub description: String,
    /// The arguments.
    pub parameters: Schema,
}

fn definition<T: JsonSchema>(name: &'static str) -> ToolDefinition {
    let root = schemars::schema_for!(T);
    let value = root.as_value();
    let defs = value.get("$defs").and_then(Value::as_object).cloned().unwrap_or_default();
    let parameters = Schema::from_json(value, &defs).unwrap_or_else(|e| {
        // The argument types are ours and fixed; a failure here is a bug caught by the tests.
        panic!("tool {name}: unsupported argument schema: {e}")
    });
    // The type's doc comment describes the tool; keep it off the parameters to avoid repeating it.
    let (description, parameters) = match parameters {
        Schema::Object { description, properties, required } => {
            (description.unwrap_or_default(), Schema::Object { description: None, properties, required })
        }
        other => (String::new(), other),
    };
    ToolDefinition { name, description, parameters }
}

/// Every tool, in the order of [`crate::TOOL_NAMES`].
pub fn tool_definitions() -> Vec<ToolDefinition> {
    vec![
        definition::<PickArgs>("pick"),
        definition::<OpenArgs>("open"),
        definition::<CloseArgs>("close"),
        definition::<DropArgs>("drop"),
        definition::<MoveBaseArgs>("move_base"),
        definition::<LookArgs>("look"),
        definition::<DoneArgs>("done"),
    ]
}

/// The tools in OpenAI's Chat Completions form, strict mode.
pub fn render_openai(tools: &[ToolDefinition]) -> Value {
    Value::Array(
        tools
            .iter()
            .map(|t| {
                json!({
                    "type": "function",
                    "function": {
                        "name": t.name,
                        "description": t.description,
                        "parameters": t.parameters.openai(),
                        "strict": true,
                    }
                })
            })
            .collect(),
    )
}

/// The tools in Gemini's `generateContent` form (`parameters` in its OpenAPI subset; a tool
/// without arguments has no `parameters`).
pub fn render_gemini(tools: &[ToolDefinition]) -> Value {
    let declarations: Vec<Value> = tools
        .iter()
        .map(|t| {
            let mut d = json!({ "name": t.name, "description": t.description });
            if !matches!(&t.parameters, Schema::Object { properties, .. } if properties.is_empty()) {
                d["parameters"] = t.parameters.gemini();
            }
            d
        })
        .collect();
    json!([{ "functionDeclarations": declarations }])
}
