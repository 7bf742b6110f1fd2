//! The model-provider contract: chat messages with text and images, tool definitions and
//! calls, usage and finish reasons, capabilities, classified errors; and what every provider
//! call goes through: retries with exponential backoff, jitter and `Retry-After`, and a per-run
//! budget of calls and tokens.
//!
//! The HTTP providers (OpenAI-compatible chat completions, Gemini generateContent) implement
//! [`ChatProvider`]; planners, pointers and verifiers use only this contract.

use std::time::Duration;

use rand::Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::{Result, VlmError};

/// Who says a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Instructions.
    System,
    /// The user (and, where the protocol takes no images in tool results, the images a tool
    /// produced).
    User,
    /// The model.
    Assistant,
    /// A tool's result.
    Tool,
}

/// A part of a message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ContentPart {
    /// Text.
    Text {
        /// The text.
        text: String,
    },
    /// An encoded image.
    Image {
        /// `image/png` or `image/jpeg`.
        mime: String,
        /// The encoded bytes, base64.
        data_base64: String,
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
    },
}

/// A call the model asks for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolCall {
    /// The provider's id for the call (results refer to it).
    pub id: String,
    /// The tool's name, as the model wrote it (it may not exist).
    pub name: String,
    /// The arguments, as the model wrote them (they may not be valid JSON).
    pub arguments: String,
}

/// One message of a conversation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatMessage {
    /// Who says it.
    pub role: Role,
    /// Text and images.
    pub content: Vec<ContentPart>,
    /// The calls an assistant message makes.
    pub tool_calls: Vec<ToolCall>,
    /// For a tool result: the call it answers.
    pub tool_call_id: Option<String>,
    /// For a tool result: the tool's name (Gemini matches results by name).
    pub tool_name: Option<String>,
    /// An assistant message exactly as the provider sent it, to send back unchanged (Gemini's
    /// thought signatures live there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provider_content: Option<Value>,
}

impl ChatMessage {
    fn new(role: Role, text: &str) -> Self {
        Self {
            role,
            content: vec![ContentPart::Text { text: text.to_string() }],
            tool_calls: Vec::new(),
            tool_call_id: None,
            tool_name: None,
            provider_content: None,
        }
    }

    /// Instructions.
    pub fn system(text: &str) -> Self {
        Self::new(Role::System, text)
    }

    /// A user message with text.
    pub fn user(text: &str) -> Self {
        Self::new(Role::User, text)
    }

    /// A tool's result, answering `call`.
    pub fn tool_result(call: &ToolCall, text: &str) -> Self {
        Self { tool_call_id: Some(call.id.clone()), tool_name: Some(call.name.clone()), ..Self::new(Role::Tool, text) }
    }

    /// Adds an image.
    pub fn with_image(mut self, mime: &str, data_base64: String, width: u32, height: u32) -> Self {
        self.content.push(ContentPart::Image { mime: mime.to_string(), data_base64, width, height });
        self
    }

    /// Adds a camera image, as PNG.
    pub fn with_rgb(self, image: &capstan_robots::RgbImage) -> Self {
        use base64::Engine;
        let data = base64::engine::general_purpose::STANDARD.encode(capstan_robots::rgb_png(image));
        self.with_image("image/png", data, image.width(), image.height())
    }

    /// Adds a text part (between images, for example).
    pub fn with_text(mut self, text: &str) -> Self {
        self.content.push(ContentPart::Text { text: text.to_string() });
        self
    }

    /// The message's text, parts joined.
    pub fn text(&self) -> String {
        let texts: Vec<&str> = self
            .content
            .iter()
            .filter_map(|p| match p {
                ContentPart::Text { text } => Some(text.as_str()),
                ContentPart::Image { .. } => None,
            })
            .collect();
        texts.join("\n")
    }

    /// The images it carries.
    pub fn image_count(&self) -> usize {
        self.content.iter().filter(|p| matches!(p, ContentPart::Image { .. })).count()
    }
}

/// A tool the model may call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolDefinition {
    /// Its name.
    pub name: String,
    /// What it does, for the model.
    pub description: String,
    /// Its arguments, JSON Schema.
    pub parameters: Value,
}

/// Whether and how the model must call tools.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ToolChoice {
    /// The model decides.
    Auto,
    /// It must call a tool.
    Required,
    /// It must not.
    None,
}

/// One request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatRequest {
    /// The conversation so far.
    pub messages: Vec<ChatMessage>,
    /// The tools offered.
    pub tools: Vec<ToolDefinition>,
    /// Whether tools must be called.
    pub tool_choice: ToolChoice,
    /// Ask for a JSON answer.
    pub json_mode: bool,
    /// Longest answer, tokens.
    pub max_output_tokens: Option<u32>,
    /// Sampling temperature.
    pub temperature: Option<f64>,
}

impl ChatRequest {
    /// A request of these messages, no tools.
    pub fn new(messages: Vec<ChatMessage>) -> Self {
        Self {
            messages,
            tools: Vec::new(),
            tool_choice: ToolChoice::Auto,
            json_mode: false,
            max_output_tokens: None,
            temperature: None,
        }
    }
}

/// Why the model stopped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FinishReason {
    /// It finished its answer.
    Stop,
    /// It wants tools called.
    ToolCalls,
    /// It ran into the token limit (the answer is cut).
    Length,
    /// A safety filter stopped it.
    ContentFilter,
    /// Something the provider named otherwise.
    Other(String),
}

/// Tokens used by a call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Usage {
    /// Prompt tokens.
    pub input_tokens: u64,
    /// Answer tokens.
    pub output_tokens: u64,
}

impl Usage {
    /// Both together.
    pub fn total(&self) -> u64 {
        self.input_tokens + self.output_tokens
    }
}

/// One answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatResponse {
    /// The assistant's message (text and tool calls).
    pub message: ChatMessage,
    /// Why it stopped.
    pub finish: FinishReason,
    /// Tokens used.
    pub usage: Usage,
    /// The model that answered, as the provider names it.
    pub model: String,
}

/// What a provider's model can do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Capabilities {
    /// Takes images.
    pub vision: bool,
    /// Calls tools.
    pub tools: bool,
    /// Tool results may carry images (Gemini); else images go in a following user message.
    pub images_in_tool_results: bool,
    /// Has a JSON answer mode.
    pub json_mode: bool,
    /// Most images per request.
    pub max_images: usize,
    /// Longest image side it takes without resizing, px.
    pub max_image_side_px: u32,
}

/// How a provider call failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProviderErrorKind {
    /// Too many requests (HTTP 429); wait `retry_after_s` if the provider said.
    RateLimited {
        /// The provider's `Retry-After`, s.
        retry_after_s: Option<f64>,
    },
    /// No answer in time.
    Timeout,
    /// The connection failed or dropped.
    Transport,
    /// The provider failed (HTTP 5xx).
    Server {
        /// HTTP status.
        status: u16,
    },
    /// The request is wrong (HTTP 400, unknown model); retrying will not help.
    InvalidRequest,
    /// The conversation is longer than the model's context.
    ContextTooLong,
    /// The key is missing, wrong or not allowed (HTTP 401, 403).
    Auth,
    /// The answer is not what the protocol says (truncated or malformed JSON).
    BadResponse,
    /// The run's budget of calls or tokens is spent.
    BudgetExhausted,
}

impl ProviderErrorKind {
    /// Whether trying again may succeed.
    pub fn is_retryable(&self) -> bool {
        matches!(
            self,
            ProviderErrorKind::RateLimited { .. }
                | ProviderErrorKind::Timeout
                | ProviderErrorKind::Transport
                | ProviderErrorKind::Server { .. }
                | ProviderErrorKind::BadResponse
        )
    }
}

/// A chat model behind some API.
pub trait ChatProvider: Send {
    /// The provider and model, for messages ("openai gpt-4o").
    fn name(&self) -> &str;
    /// What the model can do.
    fn capabilities(&self) -> Capabilities;
    /// One request, one answer; no retries (those are [`call_with_retries`]'s).
    fn chat(&mut self, request: &ChatRequest) -> Result<ChatResponse>;
    /// The models the endpoint serves: the cheapest call that proves it is reachable and the
    /// key is accepted (`capstan providers check`).
    fn list_models(&mut self) -> Result<Vec<String>> {
        Err(VlmError::Provider {
            provider: self.name().to_string(),
            kind: ProviderErrorKind::InvalidRequest,
            message: "this provider cannot list its models".into(),
        })
    }
}

/// One attempt of a model call as the recording's `/model` channel holds it: who asked
/// (`role`: planner, pointer, verifier), the attempt number, the request's size and the text
/// of its last message (images are left out: the camera channels hold them), and the answer
/// with its usage, or the error.
pub fn exchange_record(role: &str, attempt: u32, request: &ChatRequest, outcome: &Result<ChatResponse>) -> Value {
    let last = request.messages.last().map(ChatMessage::text).unwrap_or_default();
    let images: usize = request.messages.iter().map(ChatMessage::image_count).sum();
    let mut record = serde_json::json!({"role": role, "attempt": attempt, "request_messages": request.messages.len(),
                                        "request_images": images, "last_message": last});
    match outcome {
        Ok(r) => {
            record["response"] = serde_json::json!(r.message);
            record["finish"] = serde_json::json!(r.finish);
            record["usage"] = serde_json::json!(r.usage);
            record["model"] = r.model.clone().into();
        }
        Err(e) => record["error"] = e.to_string().into(),
    }
    record
}

/// Retries of failed calls: exponential backoff with jitter, `Retry-After` honoured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetryPolicy {
    /// Attempts in all, the first included.
    pub max_attempts: u32,
    /// Delay before the first retry.
    pub base_delay: Duration,
    /// Longest delay.
    pub max_delay: Duration,
    /// Random share taken off each delay (0..1), so that clients do not retry in step.
    pub jitter: f64,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            max_attempts: 4,
            base_delay: Duration::from_millis(500),
            max_delay: Duration::from_secs(20),
            jitter: 0.5,
        }
    }
}

impl RetryPolicy {
    /// The wait before retry number `retry` (1 for the first), after a failure of `kind`.
    pub fn delay(&self, retry: u32, kind: &ProviderErrorKind, rng: &mut impl Rng) -> Duration {
        if let ProviderErrorKind::RateLimited { retry_after_s: Some(s) } = kind
            && s.is_finite()
            && *s >= 0.0
        {
            // The provider knows best; only the cap applies, before the conversion (a server's
            // `Retry-After: 1e20` is more seconds than a Duration holds).
            return Duration::from_secs_f64(s.min(self.max_delay.as_secs_f64()));
        }
        let exponential =
            self.base_delay.as_secs_f64() * 2f64.powi(i32::try_from(retry.saturating_sub(1)).unwrap_or(30));
        let capped = exponential.min(self.max_delay.as_secs_f64());
        let keep = 1.0 - self.jitter.clamp(0.0, 1.0) * rng.random::<f64>();
        Duration::from_secs_f64(capped * keep)
    }
}

/// A run's allowance of model calls and tokens.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Budget {
    /// Most calls (attempts count), `None` for no limit.
    pub max_calls: Option<u64>,
    /// Most tokens, `None` for no limit.
    pub max_tokens: Option<u64>,
    /// Calls made so far.
    pub calls: u64,
    /// Tokens used so far.
    pub tokens: u64,
}

impl Budget {
    /// A budget of `max_calls` calls and `max_tokens` tokens.
    pub fn new(max_calls: Option<u64>, max_tokens: Option<u64>) -> Self {
        Self { max_calls, max_tokens, calls: 0, tokens: 0 }
    }

    /// Takes one call, or says the budget is spent.
    fn take_call(&mut self, provider: &str) -> Result<()> {
        let spent = |what: String| VlmError::Provider {
            provider: provider.to_string(),
            kind: ProviderErrorKind::BudgetExhausted,
            message: what,
        };
        if let Some(max) = self.max_calls
            && self.calls >= max
        {
            return Err(spent(format!("the run's budget of {max} model calls is spent")));
        }
        if let Some(max) = self.max_tokens
            && self.tokens >= max
        {
            return Err(spent(format!("the run's budget of {max} tokens is spent ({} used)", self.tokens)));
        }
        self.calls += 1;
        Ok(())
    }
}

/// One request through `provider` with retries and the budget: a retryable failure waits
/// (through `sleep`) and tries again; anything else, or the last attempt's failure, is returned.
/// Every attempt is told to `on_attempt` (attempt number, its outcome) for recording.
pub fn call_with_retries(
    provider: &mut dyn ChatProvider,
    request: &ChatRequest,
    policy: &RetryPolicy,
    budget: &mut Budget,
    rng: &mut impl Rng,
    sleep: &mut dyn FnMut(Duration),
    on_attempt: &mut dyn FnMut(u32, &Result<ChatResponse>),
) -> Result<ChatResponse> {
    let attempts = policy.max_attempts.max(1);
    let mut attempt = 1;
    loop {
        budget.take_call(provider.name())?;
        let result = provider.chat(request);
        if let Ok(r) = &result {
            budget.tokens += r.usage.total();
        }
        on_attempt(attempt, &result);
        match result {
            Err(VlmError::Provider { kind, .. }) if kind.is_retryable() && attempt < attempts => {
                sleep(policy.delay(attempt, &kind, rng));
                attempt += 1;
            }
            other => return other,
        }
    }
}

/// A provider with what every call of a planner, pointer or verifier needs around it: retries
/// with repeatable jitter, the run's budget, and the record of every attempt for the
/// recording's `/model` channel (under `role`).
pub struct ModelClient {
    provider: Box<dyn ChatProvider>,
    role: &'static str,
    retry: RetryPolicy,
    budget: Budget,
    rng: rand_chacha::ChaCha8Rng,
    sleep: Box<dyn FnMut(Duration) + Send>,
    exchanges: Vec<Value>,
}

impl std::fmt::Debug for ModelClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelClient").field("provider", &self.provider.name()).field("role", &self.role).finish()
    }
}

impl ModelClient {
    /// Calls to `provider` for `role`; `seed` makes the retries' jitter repeatable.
    pub fn new(
        provider: Box<dyn ChatProvider>,
        role: &'static str,
        retry: RetryPolicy,
        budget: Budget,
        seed: u64,
    ) -> Self {
        use rand::SeedableRng;
        Self {
            provider,
            role,
            retry,
            budget,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
            sleep: Box::new(std::thread::sleep),
            exchanges: Vec::new(),
        }
    }

    /// Waits between retries with `sleep` instead of the thread sleeping (tests).
    pub fn with_sleep(mut self, sleep: Box<dyn FnMut(Duration) + Send>) -> Self {
        self.sleep = sleep;
        self
    }

    /// The provider and model.
    pub fn name(&self) -> &str {
        self.provider.name()
    }

    /// Model calls and tokens used.
    pub fn budget(&self) -> &Budget {
        &self.budget
    }

    /// `request` through [`call_with_retries`], every attempt recorded with the fields of
    /// `annotate` added.
    pub fn call(&mut self, request: &ChatRequest, annotate: &[(&str, Value)]) -> Result<ChatResponse> {
        let (exchanges, sleep, role) = (&mut self.exchanges, &mut self.sleep, self.role);
        // When the attempt under way started: each attempt's record says how long it took.
        let started = std::cell::Cell::new(std::time::Instant::now());
        call_with_retries(
            self.provider.as_mut(),
            request,
            &self.retry,
            &mut self.budget,
            &mut self.rng,
            &mut |d| {
                sleep(d);
                started.set(std::time::Instant::now());
            },
            &mut |attempt, outcome| {
                let mut record = exchange_record(role, attempt, request, outcome);
                record["elapsed_s"] = started.get().elapsed().as_secs_f64().into();
                for (k, v) in annotate {
                    record[*k] = v.clone();
                }
                exchanges.push(record);
            },
        )
    }

    /// The record of the last attempt, to add what became of its answer.
    pub fn last_exchange_mut(&mut self) -> Option<&mut Value> {
        self.exchanges.last_mut()
    }

    /// The records not yet taken.
    pub fn take_exchanges(&mut self) -> Vec<Value> {
        std::mem::take(&mut self.exchanges)
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    /// A provider that answers from a script of outcomes.
    struct Scripted {
        outcomes: Vec<Result<ChatResponse>>,
        calls: usize,
    }

    fn answer(text: &str, tokens: u64) -> ChatResponse {
        ChatResponse {
            message: ChatMessage { role: Role::Assistant, ..ChatMessage::user(text) },
            finish: FinishReason::Stop,
            usage: Usage { input_tokens: tokens, output_tokens: 0 },
            model: "scripted".into(),
        }
    }

    fn failure(kind: ProviderErrorKind) -> Result<ChatResponse> {
        Err(VlmError::Provider { provider: "scripted".into(), kind, message: "scripted failure".into() })
    }

    impl ChatProvider for Scripted {
        fn name(&self) -> &str {
            "scripted"
        }
        fn capabilities(&self) -> Capabilities {
            Capabilities {
                vision: true,
                tools: true,
                images_in_tool_results: false,
                json_mode: true,
                max_images: 4,
                max_image_side_px: 1024,
            }
        }
        fn chat(&mut self, _: &ChatRequest) -> Result<ChatResponse> {
            self.calls += 1;
            if self.outcomes.is_empty() { failure(ProviderErrorKind::Transport) } else { self.outcomes.remove(0) }
        }
    }

    fn run(outcomes: Vec<Result<ChatResponse>>, budget: &mut Budget) -> (Result<ChatResponse>, Vec<Duration>, usize) {
        let mut provider = Scripted { outcomes, calls: 0 };
        let mut waits = Vec::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let r = call_with_retries(
            &mut provider,
            &ChatRequest::new(vec![ChatMessage::user("hi")]),
            &RetryPolicy::default(),
            budget,
            &mut rng,
            &mut |d| waits.push(d),
            &mut |_, _| {},
        );
        (r, waits, provider.calls)
    }

    #[test]
    fn an_absurd_retry_after_waits_only_the_cap() {
        let policy = RetryPolicy::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        for s in [1e20, f64::MAX, 1e300] {
            let kind = ProviderErrorKind::RateLimited { retry_after_s: Some(s) };
            assert_eq!(policy.delay(1, &kind, &mut rng), policy.max_delay, "{s}");
        }
        // Not a number of seconds at all: the usual backoff.
        let odd = ProviderErrorKind::RateLimited { retry_after_s: Some(f64::NAN) };
        assert!(policy.delay(1, &odd, &mut rng) <= policy.base_delay);
    }

    #[test]
    fn retryable_failures_are_retried_with_growing_waits_and_retry_after_is_honoured() {
        let outcomes = vec![
            failure(ProviderErrorKind::Server { status: 503 }),
            failure(ProviderErrorKind::RateLimited { retry_after_s: Some(3.0) }),
            failure(ProviderErrorKind::Timeout),
            Ok(answer("done", 7)),
        ];
        let mut budget = Budget::default();
        let (r, waits, calls) = run(outcomes, &mut budget);
        assert_eq!(r.unwrap().message.text(), "done");
        assert_eq!(calls, 4);
        assert_eq!(waits.len(), 3);
        // 0.5 s with up to half taken off; then the 429's 3 s exactly; then 2 s with jitter.
        assert!(waits[0] <= Duration::from_millis(500) && waits[0] >= Duration::from_millis(250), "{waits:?}");
        assert_eq!(waits[1], Duration::from_secs(3));
        assert!(waits[2] <= Duration::from_secs(2) && waits[2] >= Duration::from_secs(1), "{waits:?}");
        assert_eq!((budget.calls, budget.tokens), (4, 7));
    }

    #[test]
    fn errors_that_retrying_cannot_fix_are_returned_at_once() {
        for kind in [ProviderErrorKind::Auth, ProviderErrorKind::InvalidRequest, ProviderErrorKind::ContextTooLong] {
            let (r, waits, calls) = run(vec![failure(kind.clone()), Ok(answer("never", 1))], &mut Budget::default());
            assert!(matches!(r, Err(VlmError::Provider { kind: k, .. }) if k == kind));
            assert!(waits.is_empty() && calls == 1, "{kind:?}");
        }
        // Retryable, but the attempts run out: the last failure comes back.
        let (r, waits, calls) = run(vec![], &mut Budget::default());
        assert!(matches!(r, Err(VlmError::Provider { kind: ProviderErrorKind::Transport, .. })));
        assert_eq!((waits.len(), calls), (3, 4));
    }

    #[test]
    fn the_budget_stops_calls_before_they_are_made() {
        let mut budget = Budget::new(Some(2), None);
        let (r, _, calls) =
            run(vec![failure(ProviderErrorKind::Timeout), failure(ProviderErrorKind::Timeout)], &mut budget);
        assert!(matches!(r, Err(VlmError::Provider { kind: ProviderErrorKind::BudgetExhausted, .. })), "{r:?}");
        assert_eq!(calls, 2);
        let mut budget = Budget::new(None, Some(10));
        assert!(run(vec![Ok(answer("a", 12))], &mut budget).0.is_ok());
        let (r, _, calls) = run(vec![Ok(answer("b", 1))], &mut budget);
        assert!(r.unwrap_err().to_string().contains("10 tokens"));
        assert_eq!(calls, 0);
    }

    #[test]
    fn tool_results_answer_their_call_and_keep_images_apart() {
        let call = ToolCall { id: "call_1".into(), name: "pick".into(), arguments: "{}".into() };
        let m = ChatMessage::tool_result(&call, "ok").with_image("image/png", "AAAA".into(), 2, 2);
        assert_eq!((m.tool_call_id.as_deref(), m.tool_name.as_deref()), (Some("call_1"), Some("pick")));
        assert_eq!((m.text(), m.image_count()), ("ok".to_string(), 1));
        let back: ChatMessage = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
    }
}
