//! The planner's tools as Rust types, and everything derived from them.
//!
//! - [`ToolCall`]: the typed calls (`pick`, `open`, `close`, `drop`, `move_base`, `look`, `done`).
//! - [`tool_definitions`]: one [`ToolDefinition`] per tool, its JSON Schema derived from the
//!   argument type with `schemars` and normalised into a small [`Schema`] tree.
//! - [`render_openai`] and [`render_gemini`]: the same tools in OpenAI's strict function-calling
//!   form (every object closed, every field required, optional fields as null unions) and in
//!   Gemini's OpenAPI-subset form (`nullable`, upper-case types).
//! - [`parse_tool_call`]: raw tool-call JSON from a model checked against the schema first, with
//!   one [`FieldError`] per problem and its path, so the model gets an answer it can act on.
//!
//! Argument types stay simple on purpose (no untagged or flattened enums) so that the derived
//! schema is exactly what the model sees.

mod schema;
mod tools;
mod validate;

pub use schema::{Schema, ToolDefinition, render_gemini, render_openai, tool_definitions};
pub use tools::{CloseArgs, DoneArgs, DropArgs, LookArgs, MoveBaseArgs, OpenArgs, PickArgs, TOOL_NAMES, ToolCall};
pub use validate::{FieldError, ToolCallError, parse_tool_call, parse_tool_call_value};
