//! The Gemini provider against a scripted HTTP server on 127.0.0.1: function calling, tool
//! results returned together with their images, the model's turn sent back unchanged, the key
//! in a header and never in the URL, and rate limits read from Gemini's RetryInfo.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use capstan_vlm::VlmError;
use capstan_vlm::gemini::GeminiProvider;
use capstan_vlm::provider::{ChatMessage, ChatProvider, ChatRequest, ProviderErrorKind, RetryPolicy, ToolDefinition};
use capstan_vlm::replay::{Reply, call_recording_waits, serve};
use serde_json::json;

fn answer_with_calls() -> String {
    json!({"modelVersion": "gemini-test-001",
           "candidates": [{"finishReason": "STOP", "content": {"role": "model", "parts": [
               {"text": "thinking", "thought": true},
               {"functionCall": {"name": "open", "args": {"target": "cabinet door"}, "id": "fc_1"}, "thoughtSignature": "sig=="},
               {"functionCall": {"name": "look", "args": {}}}]}}],
           "usageMetadata": {"promptTokenCount": 300, "candidatesTokenCount": 12}})
    .to_string()
}

#[test]
fn function_calls_and_results_follow_the_protocol() {
    let server = serve(vec![
        Reply::Http(200, Vec::new(), answer_with_calls()),
        Reply::Http(200, Vec::new(), answer_with_calls()),
    ])
    .unwrap();
    let mut p =
        GeminiProvider::new(&server.url, "gemini-test", Some("AIza-test-secret".into()), Duration::from_secs(5));
    let tools = vec![ToolDefinition {
        name: "open".into(),
        description: "open a door".into(),
        parameters: json!({"type": "object", "properties": {"target": {"type": "string"}}, "required": ["target"]}),
    }];
    let mut request = ChatRequest::new(vec![ChatMessage::system("be a robot"), ChatMessage::user("open the cabinet")]);
    request.tools = tools;
    let first = p.chat(&request).unwrap();
    let calls = first.message.tool_calls.clone();
    assert_eq!(calls.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["open", "look"]);
    assert_eq!(calls[0].id, "fc_1");
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&calls[0].arguments).unwrap(),
        json!({"target": "cabinet door"})
    );
    assert_eq!(first.message.text(), "", "thoughts are not the answer");
    assert_eq!((first.usage.input_tokens, first.model.as_str()), (300, "gemini-test-001"));

    // The next turn: the model's content back unchanged, both results in one user turn.
    request.messages.push(first.message.clone());
    request.messages.push(ChatMessage::tool_result(&calls[0], "{\"success\": true}"));
    request.messages.push(ChatMessage::tool_result(&calls[1], "{\"success\": true}").with_image(
        "image/png",
        "iVBOR".into(),
        4,
        3,
    ));
    p.chat(&request).unwrap();
    let requests = server.requests.lock().unwrap().clone();
    let (head, body) = &requests[1];
    assert!(head.starts_with("POST /v1/models/gemini-test:generateContent "), "{head}");
    assert!(!head.lines().next().unwrap().contains("AIza"), "the key is not in the URL");
    assert!(head.to_lowercase().contains("x-goog-api-key: aiza-test-secret"), "{head}");
    assert_eq!(body["systemInstruction"]["parts"][0]["text"], "be a robot");
    assert_eq!(body["tools"][0]["functionDeclarations"][0]["parametersJsonSchema"]["required"][0], "target");
    let contents = body["contents"].as_array().unwrap();
    assert_eq!(contents.len(), 3, "{contents:?}");
    assert_eq!(contents[1]["parts"][1]["thoughtSignature"], "sig==", "the model's turn goes back as it came");
    let results = contents[2]["parts"].as_array().unwrap();
    assert_eq!(results[0]["functionResponse"]["name"], "open");
    assert_eq!(results[0]["functionResponse"]["response"]["result"]["success"], true);
    assert_eq!(results[1]["functionResponse"]["id"], calls[1].id.as_str());
    assert_eq!(results[2]["inlineData"]["mimeType"], "image/png");
}

#[test]
fn rate_limits_blocked_prompts_and_bad_keys() {
    let exhausted = json!({"error": {"code": 429, "status": "RESOURCE_EXHAUSTED", "message": "quota",
        "details": [{"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "7s"}]}});
    let server = serve(vec![
        Reply::Http(429, Vec::new(), exhausted.to_string()),
        Reply::Http(200, Vec::new(), json!({"promptFeedback": {"blockReason": "SAFETY"}}).to_string()),
        Reply::Http(200, Vec::new(), answer_with_calls()),
    ])
    .unwrap();
    let mut p =
        GeminiProvider::new(&server.url, "gemini-test", Some("AIza-test-secret".into()), Duration::from_secs(5));
    let mut kinds = Vec::new();
    let hi = ChatRequest::new(vec![ChatMessage::user("hi")]);
    let (r, waits) = call_recording_waits(&mut p, &hi, &RetryPolicy::default(), &mut |_, outcome| {
        if let Err(VlmError::Provider { kind, message, .. }) = outcome {
            assert!(!message.contains("AIza"), "{message}");
            kinds.push(kind.clone());
        }
    });
    assert!(r.is_ok());
    assert_eq!(kinds, [ProviderErrorKind::RateLimited { retry_after_s: Some(7.0) }, ProviderErrorKind::BadResponse]);
    assert_eq!(waits[0], Duration::from_secs(7));

    let denied = json!({"error": {"code": 403, "status": "PERMISSION_DENIED", "message": "API key not valid"}});
    let server = serve(vec![Reply::Http(403, Vec::new(), denied.to_string())]).unwrap();
    let mut p =
        GeminiProvider::new(&server.url, "gemini-test", Some("AIza-test-secret".into()), Duration::from_secs(5));
    let e = p.chat(&ChatRequest::new(vec![ChatMessage::user("hi")])).unwrap_err();
    assert!(matches!(e, VlmError::Provider { kind: ProviderErrorKind::Auth, .. }), "{e}");
    assert!(e.to_string().contains("API key not valid") && !e.to_string().contains("AIza-test"), "{e}");
}

#[test]
fn a_retry_delay_of_1e20_seconds_waits_the_cap_and_does_not_panic() {
    let exhausted = json!({"error": {"code": 429, "status": "RESOURCE_EXHAUSTED", "message": "quota",
        "details": [{"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "1e20s"}]}});
    let server = serve(vec![
        Reply::Http(429, Vec::new(), exhausted.to_string()),
        Reply::Http(200, Vec::new(), answer_with_calls()),
    ])
    .unwrap();
    let mut p = GeminiProvider::new(&server.url, "gemini-test", Some("AIza-test".into()), Duration::from_secs(5));
    let policy = RetryPolicy::default();
    let hi = ChatRequest::new(vec![ChatMessage::user("hi")]);
    let (r, waits) = call_recording_waits(&mut p, &hi, &policy, &mut |_, _| {});
    assert!(r.is_ok(), "{r:?}");
    assert_eq!(waits, [policy.max_delay]);
}
