//! The OpenAI-compatible provider against a real HTTP server on 127.0.0.1 that replays
//! scripted answers: the request it sends, the answer it reads, and every fault classified
//! (429 with Retry-After, 500, malformed and truncated JSON, a slow answer, a dropped
//! connection, a bad key), retried where that can help; the key never appears in an error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use capstan_vlm::VlmError;
use capstan_vlm::openai::OpenAiProvider;
use capstan_vlm::provider::{
    ChatMessage, ChatProvider, ChatRequest, ProviderErrorKind, RetryPolicy, ToolCall, ToolDefinition,
};
use capstan_vlm::replay::{Reply, Server, call_recording_waits, content_must_be_a_string, serve};
use serde_json::json;

fn ok_body() -> String {
    json!({"model": "served-model", "choices": [{"finish_reason": "tool_calls", "message": {"role": "assistant", "content": null,
           "tool_calls": [{"id": "call_9", "type": "function", "function": {"name": "pick", "arguments": "{\"target\": \"red mug\"}"}}]}}],
           "usage": {"prompt_tokens": 120, "completion_tokens": 15}})
    .to_string()
}

fn request() -> ChatRequest {
    let call = ToolCall { id: "call_1".into(), name: "look".into(), arguments: "{}".into() };
    let mut r = ChatRequest::new(vec![
        ChatMessage::system("be a robot"),
        ChatMessage::user("pick the red mug"),
        ChatMessage { tool_calls: vec![call.clone()], ..ChatMessage::user("") },
        ChatMessage::tool_result(&call, "{\"success\": true}").with_image("image/png", "iVBORw0K".into(), 4, 3),
    ]);
    r.messages[2].role = capstan_vlm::provider::Role::Assistant;
    r.tools = vec![ToolDefinition {
        name: "pick".into(),
        description: "pick an object".into(),
        parameters: json!({"type": "object", "properties": {"target": {"type": "string"}}, "required": ["target"],
                           "additionalProperties": false}),
    }];
    r
}

fn provider(server: &Server, timeout: Duration) -> OpenAiProvider {
    OpenAiProvider::new(&server.url, "test-model", Some("sk-test-secret-123".into()), timeout)
}

#[test]
fn a_call_sends_the_protocol_and_reads_the_tool_call() {
    let server = serve(vec![Reply::Http(200, Vec::new(), ok_body())]).unwrap();
    let mut p = provider(&server, Duration::from_secs(5));
    let r = p.chat(&request()).unwrap();
    assert_eq!(r.message.tool_calls[0].name, "pick");
    assert_eq!(r.message.tool_calls[0].arguments, "{\"target\": \"red mug\"}");
    assert_eq!((r.usage.input_tokens, r.usage.output_tokens, r.model.as_str()), (120, 15, "served-model"));
    let (head, body) = server.requests.lock().unwrap()[0].clone();
    assert!(head.starts_with("POST /v1/chat/completions"), "{head}");
    assert!(head.to_lowercase().contains("authorization: bearer sk-test-secret-123"), "{head}");
    let messages = body["messages"].as_array().unwrap();
    assert_eq!(
        messages.iter().map(|m| m["role"].as_str().unwrap()).collect::<Vec<_>>(),
        ["system", "user", "assistant", "tool", "user"]
    );
    assert_eq!(messages[2]["tool_calls"][0]["function"]["name"], "look");
    assert_eq!(messages[3]["tool_call_id"], "call_1");
    // The tool's image follows its result in a user message, as a data URL.
    assert!(messages[4]["content"][1]["image_url"]["url"].as_str().unwrap().starts_with("data:image/png;base64,"));
    assert_eq!(body["tools"][0]["function"]["strict"], true);
    assert_eq!(body["model"], "test-model");
}

#[test]
fn every_fault_is_retried_or_a_clear_error_and_the_key_never_shows() {
    let server = serve(vec![
        Reply::Http(429, vec![("retry-after", "2")], json!({"error": {"message": "slow down"}}).to_string()),
        Reply::Http(500, Vec::new(), "oops".into()),
        Reply::Http(200, Vec::new(), "{\"choices\": [".into()),
        Reply::Http(200, Vec::new(), "{\"choices\": []}".into()),
        Reply::Drop,
        Reply::Slow(Duration::from_secs(3), ok_body()),
        Reply::Http(200, Vec::new(), ok_body()),
    ])
    .unwrap();
    let mut p = provider(&server, Duration::from_millis(800));
    let mut kinds = Vec::new();
    let policy = RetryPolicy { max_attempts: 8, ..RetryPolicy::default() };
    let (r, waits) = call_recording_waits(&mut p, &request(), &policy, &mut |_, outcome| {
        if let Err(e) = outcome {
            assert!(!e.to_string().contains("sk-test-secret"), "{e}");
            if let VlmError::Provider { kind, .. } = e {
                kinds.push(kind.clone());
            }
        }
    });
    assert_eq!(r.unwrap().message.tool_calls[0].name, "pick");
    assert_eq!(
        kinds,
        [
            ProviderErrorKind::RateLimited { retry_after_s: Some(2.0) },
            ProviderErrorKind::Server { status: 500 },
            ProviderErrorKind::BadResponse,
            ProviderErrorKind::BadResponse,
            ProviderErrorKind::Transport,
            ProviderErrorKind::Timeout,
        ]
    );
    assert_eq!(waits[0], Duration::from_secs(2), "Retry-After is honoured");
}

#[test]
fn a_bad_key_or_a_long_conversation_is_not_retried() {
    for (status, body, kind) in [
        (401, json!({"error": {"message": "Incorrect API key provided: sk-tes****123"}}), ProviderErrorKind::Auth),
        (
            400,
            json!({"error": {"message": "This model's maximum context length is 8192 tokens", "code": "context_length_exceeded"}}),
            ProviderErrorKind::ContextTooLong,
        ),
        (400, json!({"error": {"message": "Invalid schema for function 'pick'"}}), ProviderErrorKind::InvalidRequest),
    ] {
        let server =
            serve(vec![Reply::Http(status, Vec::new(), body.to_string()), Reply::Http(200, Vec::new(), ok_body())])
                .unwrap();
        let mut p = provider(&server, Duration::from_secs(5));
        let (r, _) = call_recording_waits(&mut p, &request(), &RetryPolicy::default(), &mut |_, _| {});
        match r {
            Err(VlmError::Provider { kind: k, message, .. }) => {
                assert_eq!(k, kind);
                assert!(message.contains(&format!("HTTP {status}")), "{message}");
                assert!(!message.contains("sk-test-secret"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(server.requests.lock().unwrap().len(), 1, "{kind:?} was retried");
    }
}

#[test]
fn a_retry_after_of_1e20_seconds_waits_the_cap_and_does_not_panic() {
    let server = serve(vec![
        Reply::Http(429, vec![("retry-after", "1e20")], json!({"error": {"message": "slow down"}}).to_string()),
        Reply::Http(200, Vec::new(), ok_body()),
    ])
    .unwrap();
    let mut p = provider(&server, Duration::from_secs(5));
    let policy = RetryPolicy::default();
    let (r, waits) = call_recording_waits(&mut p, &request(), &policy, &mut |_, _| {});
    assert!(r.is_ok(), "{r:?}");
    assert_eq!(waits, [policy.max_delay]);
}

#[test]
fn a_server_that_rejects_null_contents_takes_the_tool_calls_turn_and_its_schema_errors_are_not_retried() {
    // llama.cpp's Python server takes an assistant turn with tool calls only when its content
    // is a string: what is sent must pass.
    let server = serve(vec![Reply::Strict(content_must_be_a_string, ok_body())]).unwrap();
    let mut p = provider(&server, Duration::from_secs(5));
    let r = p.chat(&request()).unwrap();
    assert_eq!(r.message.tool_calls[0].name, "pick");
    assert_eq!(server.requests.lock().unwrap()[0].1["messages"][2]["content"], "");
    // Its 500 for a request it rejects is our request's fault: retrying sends the same.
    let with_null = |r: &serde_json::Value| {
        let mut r = r.clone();
        r["messages"][0]["content"] = serde_json::Value::Null;
        content_must_be_a_string(&r)
    };
    let server = serve(vec![Reply::Strict(with_null, ok_body()), Reply::Http(200, Vec::new(), ok_body())]).unwrap();
    let mut p = provider(&server, Duration::from_secs(5));
    let (r, _) = call_recording_waits(&mut p, &request(), &RetryPolicy::default(), &mut |_, _| {});
    match r {
        Err(VlmError::Provider { kind, message, .. }) => {
            assert_eq!(kind, ProviderErrorKind::InvalidRequest);
            assert!(message.contains("HTTP 500") && message.contains("Input should be a valid string"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(server.requests.lock().unwrap().len(), 1, "a schema error was retried");
}
