//! Gemini's generateContent API: `POST {base_url}/models/{model}:generateContent`, the key in
//! the `x-goog-api-key` header (never in the URL, which ends up in logs).
//!
//! Tool calls are `functionCall` parts; their results go back as `functionResponse` parts, all
//! of one answer together in one turn, and may carry images (`inlineData`). The model's own
//! turn is sent back as it came (`ChatMessage::provider_content`), so that Gemini 3's thought
//! signatures survive.

use std::time::Duration;

use serde_json::{Value, json};

use crate::http::{JsonClient, Secret, key_from_env};
use crate::provider::{
    Capabilities, ChatMessage, ChatProvider, ChatRequest, ChatResponse, ContentPart, FinishReason, ProviderErrorKind,
    Role, ToolCall, ToolChoice, Usage,
};
use crate::{Result, VlmError};

/// The environment variable the key comes from by default.
pub const GEMINI_KEY_VAR: &str = "GEMINI_API_KEY";

/// Google's endpoint.
pub const GEMINI_BASE_URL: &str = "https://generativelanguage.googleapis.com/v1beta";

/// A Gemini provider.
#[derive(Debug, Clone)]
pub struct GeminiProvider {
    client: JsonClient,
    url: String,
    models_url: String,
    model: String,
    key: Option<Secret>,
    name: String,
}

impl GeminiProvider {
    /// A provider for `model` at `base_url`, the key from the environment variable `key_var`.
    pub fn from_env(base_url: &str, model: &str, key_var: &str, timeout: Duration) -> Self {
        Self::new(base_url, model, key_from_env(key_var), timeout)
    }

    /// A provider with the key given (read from the environment by the caller).
    pub fn new(base_url: &str, model: &str, key: Option<String>, timeout: Duration) -> Self {
        let name = format!("gemini {model}");
        Self {
            client: JsonClient::new(&name, timeout),
            url: format!("{}/models/{model}:generateContent", base_url.trim_end_matches('/')),
            models_url: format!("{}/models", base_url.trim_end_matches('/')),
            model: model.to_string(),
            key: key.map(Secret),
            name,
        }
    }

    /// Whether a key was found.
    pub fn has_key(&self) -> bool {
        self.key.is_some()
    }

    /// The request body for `request`.
    pub fn body(&self, request: &ChatRequest) -> Value {
        let mut contents: Vec<Value> = Vec::new();
        let mut system = Vec::new();
        for m in &request.messages {
            match m.role {
                Role::System => system.push(json!({"text": m.text()})),
                Role::User => contents.push(json!({"role": "user", "parts": parts(&m.content)})),
                Role::Assistant => contents.push(m.provider_content.clone().unwrap_or_else(|| {
                    let mut p: Vec<Value> =
                        if m.text().is_empty() { Vec::new() } else { vec![json!({"text": m.text()})] };
                    p.extend(m.tool_calls.iter().map(|c| {
                        let args: Value = serde_json::from_str(&c.arguments).unwrap_or_else(|_| json!({}));
                        json!({"functionCall": {"name": c.name, "args": args, "id": c.id}})
                    }));
                    json!({"role": "model", "parts": p})
                })),
                Role::Tool => {
                    let result: Value = serde_json::from_str(&m.text()).unwrap_or_else(|_| json!(m.text()));
                    let response = json!({"functionResponse": {"name": m.tool_name, "id": m.tool_call_id,
                                                               "response": {"result": result}}});
                    let images = m.content.iter().filter(|p| matches!(p, ContentPart::Image { .. })).map(part);
                    // The results of one answer go back together, in one turn.
                    match contents.last_mut() {
                        Some(last) if last["role"] == "user" && last["parts"][0].get("functionResponse").is_some() => {
                            if let Some(parts) = last["parts"].as_array_mut() {
                                parts.push(response);
                                parts.extend(images);
                            }
                        }
                        _ => {
                            let mut parts = vec![response];
                            parts.extend(images);
                            contents.push(json!({"role": "user", "parts": parts}));
                        }
                    }
                }
            }
        }
        let mut body = json!({"contents": contents});
        if !system.is_empty() {
            body["systemInstruction"] = json!({"parts": system});
        }
        if !request.tools.is_empty() {
            let declarations: Vec<Value> = request
                .tools
                .iter()
                .map(|t| json!({"name": t.name, "description": t.description, "parametersJsonSchema": t.parameters}))
                .collect();
            body["tools"] = json!([{"functionDeclarations": declarations}]);
            let mode = match request.tool_choice {
                ToolChoice::Auto => "AUTO",
                ToolChoice::Required => "ANY",
                ToolChoice::None => "NONE",
            };
            body["toolConfig"] = json!({"functionCallingConfig": {"mode": mode}});
        }
        let mut generation = serde_json::Map::new();
        if request.json_mode {
            generation.insert("responseMimeType".into(), "application/json".into());
        }
        if let Some(n) = request.max_output_tokens {
            generation.insert("maxOutputTokens".into(), n.into());
        }
        if let Some(t) = request.temperature {
            generation.insert("temperature".into(), t.into());
        }
        if !generation.is_empty() {
            body["generationConfig"] = Value::Object(generation);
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
        let candidate = &body["candidates"][0];
        if candidate.is_null() {
            let blocked = body["promptFeedback"]["blockReason"].as_str();
            return Err(bad(
                &blocked.map_or_else(|| "no candidates".to_string(), |r| format!("the prompt was blocked ({r})"))
            ));
        }
        let content = candidate["content"].clone();
        let mut texts = Vec::new();
        let mut tool_calls = Vec::new();
        for (i, p) in content["parts"].as_array().into_iter().flatten().enumerate() {
            if let Some(t) = p["text"].as_str() {
                if p["thought"] != true {
                    texts.push(t.to_string());
                }
            } else if let Some(fc) = p.get("functionCall") {
                let name = fc["name"].as_str().ok_or_else(|| bad("a functionCall without a name"))?;
                let id = fc["id"].as_str().map_or_else(|| format!("call_{i}"), str::to_string);
                let arguments = if fc["args"].is_null() { "{}".to_string() } else { fc["args"].to_string() };
                tool_calls.push(ToolCall { id, name: name.to_string(), arguments });
            }
        }
        let finish = match candidate["finishReason"].as_str() {
            _ if !tool_calls.is_empty() => FinishReason::ToolCalls,
            Some("STOP") | None => FinishReason::Stop,
            Some("MAX_TOKENS") => FinishReason::Length,
            Some("SAFETY" | "RECITATION" | "BLOCKLIST" | "PROHIBITED_CONTENT") => FinishReason::ContentFilter,
            Some(other) => FinishReason::Other(other.to_string()),
        };
        let usage = Usage {
            input_tokens: body["usageMetadata"]["promptTokenCount"].as_u64().unwrap_or(0),
            output_tokens: body["usageMetadata"]["candidatesTokenCount"].as_u64().unwrap_or(0),
        };
        let mut message = ChatMessage { role: Role::Assistant, tool_calls, ..ChatMessage::user(&texts.join("\n")) };
        message.provider_content = Some(content);
        Ok(ChatResponse {
            message,
            finish,
            usage,
            model: body["modelVersion"].as_str().unwrap_or(&self.model).to_string(),
        })
    }
}

fn part(p: &ContentPart) -> Value {
    match p {
        ContentPart::Text { text } => json!({"text": text}),
        ContentPart::Image { mime, data_base64, .. } => json!({"inlineData": {"mimeType": mime, "data": data_base64}}),
    }
}

fn parts(content: &[ContentPart]) -> Value {
    content.iter().map(part).collect()
}

impl ChatProvider for GeminiProvider {
    fn name(&self) -> &str {
        &self.name
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities {
            vision: true,
            tools: true,
            images_in_tool_results: true,
            json_mode: true,
            max_images: 16,
            max_image_side_px: 3072,
        }
    }

    fn chat(&mut self, request: &ChatRequest) -> Result<ChatResponse> {
        let headers: Vec<(&str, &str)> =
            self.key.as_ref().map(|k| ("x-goog-api-key", k.0.as_str())).into_iter().collect();
        let body = self.client.post(&self.url, &headers, &self.body(request))?;
        self.parse(&body)
    }

    fn list_models(&mut self) -> Result<Vec<String>> {
        let headers: Vec<(&str, &str)> =
            self.key.as_ref().map(|k| ("x-goog-api-key", k.0.as_str())).into_iter().collect();
        let body = self.client.get(&self.models_url, &headers)?;
        let Some(models) = body["models"].as_array() else {
            return Err(VlmError::Provider {
                provider: self.name.clone(),
                kind: ProviderErrorKind::BadResponse,
                message: "the model list has no \"models\" array".into(),
            });
        };
        Ok(models
            .iter()
            .filter_map(|m| m["name"].as_str().map(|n| n.trim_start_matches("models/").to_string()))
            .collect())
    }
}
