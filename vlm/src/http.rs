//! JSON over HTTP for the providers, with every failure classified. Keys travel only in
//! request headers; no error message ever contains a request header or body.

use std::time::Duration;

use serde_json::Value;

use crate::provider::ProviderErrorKind;
use crate::{Result, VlmError};

/// Longest answer body read, bytes.
const MAX_BODY_BYTES: u64 = 32 * 1024 * 1024;

/// A blocking HTTP client for one provider.
#[derive(Debug, Clone)]
pub(crate) struct JsonClient {
    agent: ureq::Agent,
    provider: String,
}

impl JsonClient {
    /// A client that gives up on a call after `timeout`.
    pub(crate) fn new(provider: &str, timeout: Duration) -> Self {
        let config = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            // Statuses are classified here, with the provider's error message.
            .http_status_as_error(false)
            .build();
        Self { agent: config.into(), provider: provider.to_string() }
    }

    fn error(&self, kind: ProviderErrorKind, message: String) -> VlmError {
        VlmError::Provider { provider: self.provider.clone(), kind, message }
    }

    /// POSTs `body` to `url` with `headers`; the answer's JSON, or a classified error.
    pub(crate) fn post(&self, url: &str, headers: &[(&str, &str)], body: &Value) -> Result<Value> {
        let mut request = self.agent.post(url).header("content-type", "application/json");
        for (k, v) in headers {
            request = request.header(*k, *v);
        }
        let response = request.send(body.to_string()).map_err(|e| self.transport(e))?;
        self.read(response)
    }

    /// GETs `url` with `headers`; the answer's JSON, or a classified error.
    pub(crate) fn get(&self, url: &str, headers: &[(&str, &str)]) -> Result<Value> {
        let mut request = self.agent.get(url);
        for (k, v) in headers {
            request = request.header(*k, *v);
        }
        let response = request.call().map_err(|e| self.transport(e))?;
        self.read(response)
    }

    /// The JSON of a 2xx answer, or the failure its status says.
    fn read(&self, mut response: ureq::http::Response<ureq::Body>) -> Result<Value> {
        let status = response.status().as_u16();
        let retry_after = response
            .headers()
            .get("retry-after")
            .and_then(|v| v.to_str().ok())
            .and_then(|s| s.trim().parse::<f64>().ok());
        let text =
            response.body_mut().with_config().limit(MAX_BODY_BYTES).read_to_string().map_err(|e| self.transport(e))?;
        let json: std::result::Result<Value, _> = serde_json::from_str(&text);
        if (200..300).contains(&status) {
            return json.map_err(|e| {
                self.error(ProviderErrorKind::BadResponse, format!("the answer is not JSON ({e}): {}", excerpt(&text)))
            });
        }
        let detail = json.as_ref().ok().map_or_else(|| excerpt(&text), error_message);
        let message = format!("HTTP {status}: {detail}");
        let kind = match status {
            429 => ProviderErrorKind::RateLimited {
                retry_after_s: retry_after.or_else(|| json.as_ref().ok().and_then(retry_delay_s)),
            },
            401 | 403 => ProviderErrorKind::Auth,
            408 => ProviderErrorKind::Timeout,
            413 => ProviderErrorKind::ContextTooLong,
            400..=499 if mentions_context_length(&detail) => ProviderErrorKind::ContextTooLong,
            400..=499 => ProviderErrorKind::InvalidRequest,
            // Some servers answer a request their schema rejects with a 500 (llama.cpp's Python
            // server does): the same request fails the same way again.
            _ if is_validation_error(&detail) => ProviderErrorKind::InvalidRequest,
            _ => ProviderErrorKind::Server { status },
        };
        Err(self.error(kind, message))
    }

    fn transport(&self, e: ureq::Error) -> VlmError {
        let kind = match &e {
            ureq::Error::Timeout(_) => ProviderErrorKind::Timeout,
            ureq::Error::BadUri(_) | ureq::Error::Http(_) | ureq::Error::InvalidProxyUrl => {
                ProviderErrorKind::InvalidRequest
            }
            ureq::Error::BodyExceedsLimit(_) => ProviderErrorKind::BadResponse,
            _ => ProviderErrorKind::Transport,
        };
        self.error(kind, e.to_string())
    }
}

/// Whether an error message reports that the request failed the server's schema (pydantic's
/// and FastAPI's words), rather than the server failing.
fn is_validation_error(detail: &str) -> bool {
    ["validation error", "Input should be", "Field required", "'loc':", "\"loc\":"].iter().any(|m| detail.contains(m))
}

/// The first 300 characters of a text.
fn excerpt(text: &str) -> String {
    crate::excerpt(text, 300)
}

/// The message of an error body (`{"error": {"message": ...}}` in both protocols).
fn error_message(v: &Value) -> String {
    v["error"]["message"].as_str().or_else(|| v["error"].as_str()).map_or_else(|| excerpt(&v.to_string()), excerpt)
}

/// Gemini's `RetryInfo` (`"retryDelay": "3s"`) in an error body.
fn retry_delay_s(v: &Value) -> Option<f64> {
    v["error"]["details"].as_array()?.iter().find_map(|d| d["retryDelay"].as_str()?.trim_end_matches('s').parse().ok())
}

fn mentions_context_length(message: &str) -> bool {
    let m = message.to_lowercase();
    m.contains("context length")
        || m.contains("context_length")
        || m.contains("too many tokens")
        || m.contains("maximum context")
}

/// An API key: `Debug` never shows it.
#[derive(Clone)]
pub(crate) struct Secret(pub(crate) String);

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("<redacted>")
    }
}

/// A secret from the environment variable `var`, if set and not empty.
pub(crate) fn key_from_env(var: &str) -> Option<String> {
    std::env::var(var).ok().filter(|k| !k.trim().is_empty())
}
