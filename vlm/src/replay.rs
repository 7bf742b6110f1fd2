//! A scripted HTTP server on 127.0.0.1 that replays provider answers: what the provider tests
//! and fixture replays run against, with faults on demand (error statuses, slow answers,
//! dropped connections). It answers one request per connection, in the order they arrive.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rand::SeedableRng;
use serde_json::Value;

use crate::Result;
use crate::provider::{Budget, ChatProvider, ChatRequest, ChatResponse, RetryPolicy, call_with_retries};

/// What the server does with one request.
#[derive(Debug, Clone)]
pub enum Reply {
    /// Status, extra headers, body.
    Http(u16, Vec<(&'static str, &'static str)>, String),
    /// Wait this long, then answer 200 with the body.
    Slow(Duration, String),
    /// Close the connection without answering.
    Drop,
    /// Answer 200 with the body if the request passes the check, else HTTP 500 with the
    /// check's complaint as a schema validation error, as llama.cpp's Python server does.
    Strict(fn(&Value) -> Option<String>, String),
}

/// The check of a server that takes only strings as message contents (llama.cpp's Python
/// server): the first message whose `content` is not a string, if any.
pub fn content_must_be_a_string(request: &Value) -> Option<String> {
    let messages = request["messages"].as_array()?;
    messages.iter().enumerate().find_map(|(i, m)| {
        let content = &m["content"];
        (!content.is_string() && !content.is_array()).then(|| {
            format!("1 validation error: {{'type': 'string_type', 'loc': ('body', 'messages', {i}, 'content'), 'msg': 'Input should be a valid string', 'input': {content}}}")
        })
    })
}

/// A one-request-per-connection HTTP server that plays `replies` in order and keeps the
/// requests (headers and body) it got.
#[derive(Debug)]
pub struct Server {
    /// `http://127.0.0.1:PORT/v1`.
    pub url: String,
    /// Every request: its head (request line and headers) and its JSON body.
    pub requests: Arc<Mutex<Vec<(String, Value)>>>,
}

fn answer(mut stream: std::net::TcpStream, reply: &Reply, log: &Mutex<Vec<(String, Value)>>) {
    let Ok(clone) = stream.try_clone() else { return };
    let mut reader = BufReader::new(clone);
    let mut head = String::new();
    let mut length = 0;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).is_err() {
            return;
        }
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            length = v.trim().parse().unwrap_or(0);
        }
        if line == "\r\n" || line.is_empty() {
            break;
        }
        head.push_str(&line);
    }
    let mut body = vec![0; length];
    if reader.read_exact(&mut body).is_err() {
        return;
    }
    if let Ok(mut requests) = log.lock() {
        requests.push((head, serde_json::from_slice(&body).unwrap_or(Value::Null)));
    }
    let request = log.lock().ok().and_then(|r| r.last().map(|(_, body)| body.clone())).unwrap_or(Value::Null);
    let (status, headers, text) = match reply.clone() {
        Reply::Http(status, headers, text) => (status, headers, text),
        Reply::Strict(check, text) => match check(&request) {
            None => (200, Vec::new(), text),
            Some(why) => (
                500,
                Vec::new(),
                serde_json::json!({"error": {"message": why, "type": "internal_server_error"}}).to_string(),
            ),
        },
        Reply::Slow(wait, text) => {
            std::thread::sleep(wait);
            (200, Vec::new(), text)
        }
        Reply::Drop => return,
    };
    let mut response = format!("HTTP/1.1 {status} X\r\ncontent-length: {}\r\nconnection: close\r\n", text.len());
    for (k, v) in headers {
        response.push_str(&format!("{k}: {v}\r\n"));
    }
    response.push_str("\r\n");
    response.push_str(&text);
    let _ = stream.write_all(response.as_bytes());
}

/// Starts a server that answers with `replies`, one per connection, then stops accepting.
pub fn serve(replies: Vec<Reply>) -> std::io::Result<Server> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let url = format!("http://{}/v1", listener.local_addr()?);
    let requests = Arc::new(Mutex::new(Vec::new()));
    let log = requests.clone();
    std::thread::spawn(move || {
        // Replies are handed out in the order connections arrive; each is answered on a
        // thread of its own, so that a slow answer does not hold up the next connection.
        for (stream, reply) in listener.incoming().zip(replies) {
            let log = log.clone();
            if let Ok(stream) = stream {
                std::thread::spawn(move || answer(stream, &reply, &log));
            }
        }
    });
    Ok(Server { url, requests })
}

/// An OpenAI chat-completions answer calling one tool, as a model server sends it.
pub fn openai_tool_call(id: &str, name: &str, arguments: &Value) -> String {
    serde_json::json!({"choices": [{"finish_reason": "tool_calls", "message": {"role": "assistant", "content": null,
        "tool_calls": [{"id": id, "type": "function", "function": {"name": name, "arguments": arguments.to_string()}}]}}],
        "usage": {"prompt_tokens": 50, "completion_tokens": 5}})
    .to_string()
}

/// A Gemini generateContent answer calling one function, as Gemini sends it.
pub fn gemini_tool_call(name: &str, args: &Value) -> String {
    serde_json::json!({"candidates": [{"finishReason": "STOP", "content": {"role": "model",
        "parts": [{"functionCall": {"name": name, "args": args}}]}}],
        "usageMetadata": {"promptTokenCount": 50, "candidatesTokenCount": 5}})
    .to_string()
}

/// An OpenAI chat-completions answer of plain text (a pointing or verifier answer).
pub fn openai_text(text: &str) -> String {
    serde_json::json!({"choices": [{"finish_reason": "stop", "message": {"role": "assistant", "content": text}}],
        "usage": {"prompt_tokens": 300, "completion_tokens": 10}})
    .to_string()
}

/// A Gemini generateContent answer of plain text.
pub fn gemini_text(text: &str) -> String {
    serde_json::json!({"candidates": [{"finishReason": "STOP", "content": {"role": "model", "parts": [{"text": text}]}}],
        "usageMetadata": {"promptTokenCount": 300, "candidatesTokenCount": 10}})
    .to_string()
}

/// A provider in process that answers every chat with the next scripted outcome, as assistant
/// text (pointer and verifier tests that need no HTTP).
#[derive(Debug, Default)]
pub struct ScriptedText(pub Vec<crate::Result<String>>);

impl crate::provider::ChatProvider for ScriptedText {
    fn name(&self) -> &str {
        "scripted"
    }

    fn capabilities(&self) -> crate::provider::Capabilities {
        crate::provider::Capabilities {
            vision: true,
            tools: false,
            images_in_tool_results: false,
            json_mode: false,
            max_images: 16,
            max_image_side_px: 1024,
        }
    }

    fn chat(&mut self, _: &crate::provider::ChatRequest) -> crate::Result<crate::provider::ChatResponse> {
        use crate::provider::{ChatMessage, ChatResponse, FinishReason, Role, Usage};
        if self.0.is_empty() {
            return Err(crate::VlmError::Provider {
                provider: "scripted".into(),
                kind: crate::provider::ProviderErrorKind::InvalidRequest,
                message: "the script has no more answers".into(),
            });
        }
        let text = self.0.remove(0)?;
        Ok(ChatResponse {
            message: ChatMessage { role: Role::Assistant, ..ChatMessage::user(&text) },
            finish: FinishReason::Stop,
            usage: Usage { input_tokens: 300, output_tokens: 10 },
            model: "scripted".into(),
        })
    }
}

/// Calls `provider` with `policy`'s retries as a test against this server does: a fixed seed,
/// no budget, every wait recorded instead of slept; `on_attempt` sees each try. Returns the
/// result and the waits.
pub fn call_recording_waits(
    provider: &mut dyn ChatProvider,
    request: &ChatRequest,
    policy: &RetryPolicy,
    on_attempt: &mut dyn FnMut(u32, &Result<ChatResponse>),
) -> (Result<ChatResponse>, Vec<Duration>) {
    let mut waits = Vec::new();
    let r = call_with_retries(
        provider,
        request,
        policy,
        &mut Budget::default(),
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        &mut |d| waits.push(d),
        on_attempt,
    );
    (r, waits)
}
