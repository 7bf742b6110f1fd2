//! The LLM planner: a tool-calling loop over any [`ChatProvider`].
//!
//! The model sees the request and the tools (`pick`, `open`, `close`, `drop`, `move_base`,
//! `look`, `done`) and answers with tool calls. Each call goes to the executor exactly as the
//! model wrote it, so a call with bad arguments or an unknown tool name comes back as a tool
//! result the model can correct. Several calls in one answer run one at a time, in order; once
//! one fails, the rest of that answer are not run (they were planned on its success) and the
//! model is told so. Results carry only what the robot could know (success, reason code,
//! message, attempts), never the simulator's ground truth. `done` ends the episode with the
//! model's own account; so does an answer without calls. A provider failure that retries do not
//! cure ends the episode cleanly, with the error as its summary.

use std::collections::VecDeque;
use std::time::Duration;

use capstan_vlm::provider::{
    Budget, ChatMessage, ChatProvider, ChatRequest, ChatResponse, ModelClient, RetryPolicy, ToolCall, ToolChoice,
    ToolDefinition,
};
use serde_json::{Value, json};

use crate::episode::{Planner, PlannerStep, RawCall};
use crate::executor::ToolResult;

/// The planner's instructions.
const SYSTEM_PROMPT: &str = "You control a mobile manipulator robot through tools. Each skill tool runs a \
contact-anchored skill on the named object, checks whether it worked, and retries by itself; its result says \
whether it succeeded and why not. Call one tool at a time when a step depends on the one before. Use the \
names of objects, doors, drawers and places exactly as given. When the task is done, or cannot be done, \
call `done` with a short summary and whether it succeeded.";

/// Worked examples for small models, added to the instructions with [`PlannerPrompt::Examples`]:
/// the shape of a plan in calls, with names written as the map gives them.
const EXAMPLES: &str = "\n\nExamples of plans, one tool call per step:\nTask: put the red mug in the bin. Calls: pick {\"target\": \"red mug\"}; drop {\"place\": \"bin\"}; done {\"summary\": \"the red mug is in the bin\", \"success\": true}.\nTask: get the coffee beans from the cabinet and put them on the table. Calls: open {\"target\": \"cabinet door\"}; pick {\"target\": \"yellow bag of coffee beans\"}; drop {\"place\": \"table\"}; close {\"target\": \"cabinet door\"}; done {\"summary\": \"the beans are on the table\", \"success\": true}.\nTask: close the drawer. Calls: close {\"target\": \"drawer\"}; done {\"summary\": \"the drawer is closed\", \"success\": true}.";

/// Which instructions the model gets.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum PlannerPrompt {
    /// What the tools do and how to use names and `done`.
    #[default]
    Standard,
    /// The same with three worked plans (for small models).
    Examples,
}

/// How the model is asked to call tools.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum PlannerToolChoice {
    /// It may answer in words (an answer without calls ends the episode).
    #[default]
    Auto,
    /// It must call a tool (servers that constrain the answer to the tools' schemas do).
    Required,
}

/// The tools as the model sees them (JSON Schema in OpenAI's strict form).
pub fn planner_tools() -> Vec<ToolDefinition> {
    capstan_tools_schema::tool_definitions()
        .into_iter()
        .map(|t| ToolDefinition {
            name: t.name.to_string(),
            description: t.description.clone(),
            parameters: t.parameters.openai(),
        })
        .collect()
}

/// The text of a tool result for the model: what the robot knows, no ground truth.
fn result_text(r: &ToolResult) -> String {
    json!({"success": r.success, "reason": r.reason, "message": r.message, "attempts": r.attempts}).to_string()
}

/// A planner that asks a chat model which tool to call next.
pub struct LlmPlanner {
    client: ModelClient,
    name: String,
    messages: Vec<ChatMessage>,
    tools: Vec<ToolDefinition>,
    /// Calls of the model's last answer not yet run.
    pending: VecDeque<ToolCall>,
    /// The calls sent to the executor, in order: `history[i]` is the result of `issued[i]`.
    issued: Vec<ToolCall>,
    /// Results already in the conversation.
    answered: usize,
    tool_choice: ToolChoice,
}

impl std::fmt::Debug for LlmPlanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LlmPlanner").field("name", &self.name).field("messages", &self.messages.len()).finish()
    }
}

impl LlmPlanner {
    /// A planner for `request` over `provider`, told the scene's names (`vocabulary`, one per
    /// line in the prompt). `seed` makes the retries' jitter repeatable.
    pub fn new(
        provider: Box<dyn ChatProvider>,
        request: &str,
        vocabulary: &crate::planner::SceneVocabulary,
        retry: RetryPolicy,
        budget: Budget,
        seed: u64,
    ) -> Self {
        let names = |v: &[String]| if v.is_empty() { "none".to_string() } else { v.join(", ") };
        let user = format!(
            "Task: {request}\nObjects: {}\nDoors and drawers: {}\nPlaces: {}",
            names(&vocabulary.objects),
            names(&vocabulary.articulated),
            names(&vocabulary.places)
        );
        Self {
            name: provider.name().to_string(),
            client: ModelClient::new(provider, "planner", retry, budget, seed),
            messages: vec![ChatMessage::system(SYSTEM_PROMPT), ChatMessage::user(&user)],
            tools: planner_tools(),
            pending: VecDeque::new(),
            issued: Vec::new(),
            answered: 0,
            tool_choice: ToolChoice::Auto,
        }
    }

    /// The instructions and the tool choice to ask with.
    pub fn with_prompt(mut self, prompt: PlannerPrompt, tool_choice: PlannerToolChoice) -> Self {
        if prompt == PlannerPrompt::Examples {
            self.messages[0] = ChatMessage::system(&format!("{SYSTEM_PROMPT}{EXAMPLES}"));
        }
        self.tool_choice = match tool_choice {
            PlannerToolChoice::Auto => ToolChoice::Auto,
            PlannerToolChoice::Required => ToolChoice::Required,
        };
        self
    }

    /// Waits between retries with `sleep` instead of the thread sleeping (tests).
    pub fn with_sleep(mut self, sleep: Box<dyn FnMut(Duration) + Send>) -> Self {
        self.client = self.client.with_sleep(sleep);
        self
    }

    /// The conversation so far.
    pub fn messages(&self) -> &[ChatMessage] {
        &self.messages
    }

    /// Model calls and tokens used.
    pub fn budget(&self) -> &Budget {
        self.client.budget()
    }

    /// Adds the results of the calls run since the last step to the conversation.
    fn carry_back(&mut self, history: &[ToolResult]) {
        for (call, result) in self.issued.iter().zip(history).skip(self.answered) {
            self.messages.push(ChatMessage::tool_result(call, &result_text(result)));
        }
        self.answered = history.len().min(self.issued.len());
        // Once a call of an answer failed, the rest of that answer is not run.
        if history.last().is_some_and(|r| !r.success) {
            while let Some(call) = self.pending.pop_front() {
                let text = json!({"success": false, "reason": "not_run",
                                  "message": "not run: an earlier call in the same answer failed"});
                self.messages.push(ChatMessage::tool_result(&call, &text.to_string()));
            }
        }
    }

    fn ask(&mut self) -> capstan_vlm::Result<ChatResponse> {
        let request = ChatRequest {
            tools: self.tools.clone(),
            tool_choice: self.tool_choice.clone(),
            ..ChatRequest::new(self.messages.clone())
        };
        self.client.call(&request, &[])
    }

    fn issue(&mut self, call: ToolCall) -> PlannerStep {
        // Arguments that are not JSON go on as a string: the executor's validation says so.
        let arguments = serde_json::from_str(&call.arguments).unwrap_or_else(|_| Value::String(call.arguments.clone()));
        if call.name == "done" {
            let success = arguments["success"].as_bool().unwrap_or(false);
            let summary = arguments["summary"].as_str().unwrap_or("the model called done").to_string();
            return PlannerStep::Finished { success, summary };
        }
        let step = PlannerStep::Call(RawCall { tool: call.name.clone(), arguments });
        self.issued.push(call);
        step
    }
}

impl Planner for LlmPlanner {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_step(&mut self, history: &[ToolResult]) -> PlannerStep {
        self.carry_back(history);
        if let Some(call) = self.pending.pop_front() {
            return self.issue(call);
        }
        match self.ask() {
            Ok(response) => {
                let calls = response.message.tool_calls.clone();
                let text = response.message.text();
                self.messages.push(response.message);
                if calls.is_empty() {
                    let summary = if text.is_empty() { "the model stopped without calling done".into() } else { text };
                    return PlannerStep::Finished { success: false, summary };
                }
                self.pending.extend(calls);
                match self.pending.pop_front() {
                    Some(call) => self.issue(call),
                    None => PlannerStep::Finished { success: false, summary: "no call".into() },
                }
            }
            Err(e) => PlannerStep::Finished { success: false, summary: format!("the planner model failed: {e}") },
        }
    }

    fn take_exchanges(&mut self) -> Vec<Value> {
        self.client.take_exchanges()
    }
}
