//! Any OpenAI-compatible chat-completions endpoint (OpenAI, vLLM, llama.cpp's server, Ollama,
//! LM Studio, OpenRouter): `POST {base_url}/chat/completions`.
//!
//! Tool results are text only in this protocol, so the images a tool result carries go in a
//! user message right after the results.

use std::time::Duration;

use serde_json::{Value, json};

use crate::http::{JsonClient, Secret, key_from_env};
use crate::provider::{
    Capabilities, ChatMessage, ChatProvider, ChatRequest, ChatResponse, ContentPart, FinishReason, ProviderErrorKind,
    Role, ToolCall, ToolChoice, Usage,
};
use crate::{Result, VlmError};

/// The environment variable the key comes from by default.
pub const OPENAI_KEY_VAR: &str = "OPENAI_API_KEY";

/// An OpenAI-compatible provider.
#[derive(Debug, Clone)]
pub struct OpenAiProvider {
    client: JsonClient,
    url: String,
    models_url: String,
    model: String,
    key: Option<Secret>,
    name: String,
    capabilities: Capabilities,
}

impl OpenAiProvider {
    /// A provider for `model` at `base_url` (for example `https://api.openai.com/v1` or
    /// `http://127.0.0.1:8000/v1`), with the key from the environment variable `key_var` if
    /// set (local servers need none). Keys come only from the environment.
    pub fn from_env(base_url: &str, model: &str, key_var: &str, timeout: Duration) -> Self {
        Self::new(base_url, model, key_from_env(key_var), timeout)
    }

    /// A provider with the key given (read from the environment by the caller).
    pub fn new(base_url: &str, model: &str, key: Option<String>, timeout: Duration) -> Self {
        let name = format!("openai-compatible {model}");
        Self {
            client: JsonClient::new(&name, timeout),
            url: format!("{}/chat/completions", base_url.trim_end_matches('/')),
            models_url: format!("{}/models", base_url.trim_end_matches('/')),
            model: model.to_string(),
            key: key.map(Secret),
            name,
            capabilities: Capabilities {
                vision: true,
                tools: true,
                images_in_tool_results: false,
                json_mode: true,
                max_images: 16,
                max_image_side_px: 2048,
            },
        }
    }

    /// Whether a key was found.
    pub fn has_key(&self) -> bool {
        self.key.is_some()
    }

    /// The request body for `request`.
    pub fn body(&self, request: &ChatRequest) -> Value {
        let mut messages = Vec::new();
        let mut tool_images: Vec<Value> = Vec::new();
        for m in &request.messages {
            if m.role != Role::Tool && !tool_images.is_empty() {
                messages.push(images_after_tools(std::mem::take(&mut tool_images)));
            }
            match m.role {
                Role::System => messages.push(json!({"role": "system", "content": m.text()})),
                Role::User => messages.push(json!({"role": "user", "content": parts(&m.content)})),
                Role::Assistant => {
                    // An empty string, not null: OpenAI takes either, but llama.cpp's Python
                    // server rejects null (HTTP 500) and its chat templates read the field, so
                    // leaving it out fails too.
                    let mut a = json!({"role": "assistant", "content": m.text()});
                    if !m.tool_calls.is_empty() {
                        a["tool_calls"] = m
                            .tool_calls
                            .iter()
                            .map(|c| json!({"id": c.id, "type": "function", "function": {"name": c.name, "arguments": c.arguments}}))
                            .collect();
                    }
                    messages.push(a);
                }
                Role::Tool => {
                    messages.push(json!({"role": "tool", "tool_call_id": m.tool_call_id, "content": m.text()}));
                    tool_images.extend(m.content.iter().filter(|p| matches!(p, ContentPart::Image { .. })).map(part));
                }
            }
        }
        if !tool_images.is_empty() {
            messages.push(images_after_tools(tool_images));
        }
        let mut body = json!({"model": self.model, "messages": messages});
        if !request.tools.is_empty() {
            body["tools"] = request
                .tools
                .iter()
                .map(|t| {
                    json!({"type": "function", "function": {"name": t.name, "description": t.description,
                                                                 "parameters": t.parameters, "strict": true}})
                })
                .collect();
            body["tool_choice"] = match request.tool_choice {
                ToolChoice::Auto => "auto",
                ToolChoice::Required => "required",
                ToolChoice::None => "none",
            }
            .into();
            // Calls are run one at a time anyway; strict schemas are only guaranteed without
            // parallel calls.
            body["parallel_tool_calls"] = false.into();
        }
        if request.json_mode {
            body["response_format"] = json!({"type": "json_object"});
        }
        if let Some(n) = request.max_output_tokens {
            body["max_tokens"] = n.into();
        }
        if let Some(t) = request.temperature {
            body["temperature"] = t.into();
        }
        body
    }

    /// The response in `body`.
    pub fn parse(&self, body: &Value) -> Result<ChatResponse> {
        let bad = |why: &str| VlmError::Provider {
            provider: self.name.clone(),
            kind: ProviderErrorKind::BadResponse,
            message: format!("{why} in the answer"),
        };
        let choice = &body["choices"][0];
        let message = choice.get("message").filter(|m| m.is_object()).ok_or_else(|| bad("no choices[0].message"))?;
        let text = message["content"].as_str().unwrap_or_default();
        let mut tool_calls = Vec::new();
        for (i, c) in message["tool_calls"].as_array().into_iter().flatten().enumerate() {
            let name = c["function"]["name"].as_str().ok_or_else(|| bad("a tool call without a name"))?;
            // Some servers send the arguments as an object rather than a JSON string.
            let arguments = match &c["function"]["arguments"] {
                Value::String(s) => s.clone(),
                Value::Null => "{}".to_string(),
                other => other.to_string(),
            };
            let id = c["id"].as_str().map_or_else(|| format!("call_{i}"), str::to_string);
            tool_calls.push(ToolCall { id, name: name.to_string(), arguments });
        }
        let finish = match choice["finish_reason"].as_str() {
            Some("stop") | None => FinishReason::Stop,
            Some("tool_calls" | "function_call") => FinishReason::ToolCalls,
            Some("length") => FinishReason::Length,
            Some("content_filter") => FinishReason::ContentFilter,
            Some(other) => FinishReason::Other(other.to_string()),
        };
        let usage = Usage {
            input_tokens: body["usage"]["prompt_tokens"].as_u64().unwrap_or(0),
            output_tokens: body["usage"]["completion_tokens"].as_u64().unwrap_or(0),
        };
        Ok(ChatResponse {
            message: ChatMessage { role: Role::Assistant, tool_calls, ..ChatMessage::user(text) },
            finish,
            usage,
            model: body["model"].as_str().unwrap_or(&self.model).to_string(),
        })
    }
}

fn part(p: &ContentPart) -> Value {
    match p {
        ContentPart::Text { text } => json!({"type": "text", "text": text}),
        ContentPart::Image { mime, data_base64, .. } => {
            json!({"type": "image_url", "image_url": {"url": format!("data:{mime};base64,{data_base64}")}})
        }
    }
}

fn parts(content: &[ContentPart]) -> Value {
    content.iter().map(part).collect()
}

/// The user message that carries the images of the tool results just before it.
fn images_after_tools(images: Vec<Value>) -> Value {
    let mut content = vec![json!({"type": "text", "text": "The images the tool calls above returned:"})];
    content.extend(images);
    json!({"role": "user", "content": content})
}

impl ChatProvider for OpenAiProvider {
    fn name(&self) -> &str {
        &self.name
    }

    fn capabilities(&self) -> Capabilities {
        self.capabilities
    }

    fn chat(&mut self, request: &ChatRequest) -> Result<ChatResponse> {
        let auth = self.key.as_ref().map(|k| format!("Bearer {}", k.0));
        let headers: Vec<(&str, &str)> = auth.as_deref().map(|a| ("authorization", a)).into_iter().collect();
        let body = self.client.post(&self.url, &headers, &self.body(request))?;
        self.parse(&body)
    }

    fn list_models(&mut self) -> Result<Vec<String>> {
        let auth = self.key.as_ref().map(|k| format!("Bearer {}", k.0));
        let headers: Vec<(&str, &str)> = auth.as_deref().map(|a| ("authorization", a)).into_iter().collect();
        let body = self.client.get(&self.models_url, &headers)?;
        let Some(models) = body["data"].as_array() else {
            return Err(VlmError::Provider {
                provider: self.name.clone(),
                kind: ProviderErrorKind::BadResponse,
                message: "the model list has no \"data\" array".into(),
            });
        };
        Ok(models.iter().filter_map(|m| m["id"].as_str().map(str::to_string)).collect())
    }
}
