//! The tool argument types. Their doc comments become the descriptions the model reads.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Grasp an object and lift it, with a contact-anchored Pick skill.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PickArgs {
    /// The object to pick up, by its name in the scene (for example "yellow bag of coffee beans").
    pub target: String,
}

/// Open a door or drawer by its handle, with a contact-anchored Open skill.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OpenArgs {
    /// The door or drawer to open, by its name in the scene (for example "left cabinet door").
    pub target: String,
}

/// Close a door or drawer, with a contact-anchored Close skill.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CloseArgs {
    /// The door or drawer to close, by its name in the scene (for example "top drawer").
    pub target: String,
}

/// Release the held object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DropArgs {
    /// A named place to release the object over or into (for example "bin" or "table"); null
    /// releases it where the gripper is.
    pub place: Option<String>,
}

/// Drive the mobile base: either to a named place, or by a distance and a turn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MoveBaseArgs {
    /// A named place to drive to (for example "kitchen counter"); null to move by distance instead.
    pub to: Option<String>,
    /// Distance to drive straight ahead first, metres (negative backs up); null for none.
    pub forward_m: Option<f64>,
    /// Angle to turn on the spot afterwards, radians, counter-clockwise positive; null for none.
    pub turn_rad: Option<f64>,
}

/// List what the robot can see now: the named objects, doors and drawers in view. Moves nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LookArgs {}

/// Finish the task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DoneArgs {
    /// One or two sentences on what was done, or why the task cannot be done.
    pub summary: String,
    /// Whether the task was accomplished.
    pub success: bool,
}

/// A validated call of one tool.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "name", content = "arguments", rename_all = "snake_case")]
#[non_exhaustive]
pub enum ToolCall {
    /// `pick`.
    Pick(PickArgs),
    /// `open`.
    Open(OpenArgs),
    /// `close`.
    Close(CloseArgs),
    /// `drop`.
    Drop(DropArgs),
    /// `move_base`.
    MoveBase(MoveBaseArgs),
    /// `look`.
    Look(LookArgs),
    /// `done`.
    Done(DoneArgs),
}

impl ToolCall {
    /// The tool's name.
    pub fn name(&self) -> &'static str {
        match self {
            ToolCall::Pick(_) => "pick",
            ToolCall::Open(_) => "open",
            ToolCall::Close(_) => "close",
            ToolCall::Drop(_) => "drop",
            ToolCall::MoveBase(_) => "move_base",
            ToolCall::Look(_) => "look",
            ToolCall::Done(_) => "done",
        }
    }

    /// Whether the call moves the robot (such calls run one at a time, in order).
    pub fn moves_robot(&self) -> bool {
        !matches!(self, ToolCall::Look(_) | ToolCall::Done(_))
    }
}

/// Every tool name, in the order they are offered to a model.
pub const TOOL_NAMES: [&str; 7] = ["pick", "open", "close", "drop", "move_base", "look", "done"];
