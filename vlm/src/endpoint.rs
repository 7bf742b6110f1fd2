//! Where a model lives: the protocol, base URL, model name, the environment variable that holds
//! its key, and the timeout. An [`Endpoint`] is plain data (it never holds the key), so that
//! configurations can be cloned, compared, printed and recorded; [`Endpoint::connect`] reads the
//! key from the environment and builds the provider.

use std::time::Duration;

use serde::Serialize;

use crate::gemini::{GEMINI_BASE_URL, GEMINI_KEY_VAR, GeminiProvider};
use crate::http::key_from_env;
use crate::openai::{OPENAI_KEY_VAR, OpenAiProvider};
use crate::provider::{ChatProvider, ProviderErrorKind};
use crate::{Result, VlmError};

/// OpenAI's public endpoint.
pub const OPENAI_BASE_URL: &str = "https://api.openai.com/v1";

/// Whether the environment variable `var` holds a key (set and not empty); the key itself is
/// never returned.
pub fn key_is_set(var: &str) -> bool {
    key_from_env(var).is_some()
}

/// The wire protocol of an endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Chat completions: OpenAI, vLLM, llama.cpp's server, Ollama, LM Studio, OpenRouter.
    OpenAi,
    /// Gemini's generateContent.
    Gemini,
}

/// Longest timeout a model call may be given, s (an hour).
pub const MAX_TIMEOUT_S: f64 = 3600.0;

impl Protocol {
    /// The protocol's name, as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::OpenAi => "openai",
            Protocol::Gemini => "gemini",
        }
    }

    /// The public endpoint of the protocol's owner.
    pub fn default_base_url(self) -> &'static str {
        match self {
            Protocol::OpenAi => OPENAI_BASE_URL,
            Protocol::Gemini => GEMINI_BASE_URL,
        }
    }

    /// The environment variable its key comes from unless told otherwise.
    pub fn default_key_var(self) -> &'static str {
        match self {
            Protocol::OpenAi => OPENAI_KEY_VAR,
            Protocol::Gemini => GEMINI_KEY_VAR,
        }
    }
}

/// A model behind an API, without its key.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Endpoint {
    /// The protocol.
    pub protocol: Protocol,
    /// The API's base URL (`https://api.openai.com/v1`, `http://127.0.0.1:8000/v1`).
    pub base_url: String,
    /// The model's name.
    pub model: String,
    /// The environment variable holding the key.
    pub key_var: String,
    /// Seconds before a call is given up.
    pub timeout_s: f64,
}

impl Endpoint {
    /// `model` over `protocol`, at the protocol's public URL with its usual key variable unless
    /// `base_url` or `key_var` say otherwise.
    pub fn new(protocol: Protocol, model: &str, base_url: Option<&str>, key_var: Option<&str>, timeout_s: f64) -> Self {
        Self {
            protocol,
            base_url: base_url.unwrap_or(protocol.default_base_url()).trim_end_matches('/').to_string(),
            model: model.to_string(),
            key_var: key_var.unwrap_or(protocol.default_key_var()).to_string(),
            timeout_s,
        }
    }

    /// Whether the endpoint is on this machine (a local server needs no key).
    pub fn is_local(&self) -> bool {
        let u = &self.base_url;
        u.contains("://127.0.0.1") || u.contains("://localhost") || u.contains("://[::1]")
    }

    /// Whether the key's variable is set (and not empty).
    pub fn has_key(&self) -> bool {
        key_is_set(&self.key_var)
    }

    /// "openai gpt-4o at https://api.openai.com/v1".
    pub fn label(&self) -> String {
        format!("{} {} at {}", self.protocol.name(), self.model, self.base_url)
    }

    /// Checks what can be checked without a call: a positive timeout, and a key where the
    /// endpoint is not local.
    pub fn check(&self) -> Result<()> {
        let error = |kind, message: String| VlmError::Provider { provider: self.label(), kind, message };
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= MAX_TIMEOUT_S) {
            return Err(error(
                ProviderErrorKind::InvalidRequest,
                format!(
                    "the timeout must be a positive number of seconds up to {MAX_TIMEOUT_S}, not {}",
                    self.timeout_s
                ),
            ));
        }
        if !self.is_local() && !self.has_key() {
            return Err(error(ProviderErrorKind::Auth, format!("needs an API key: set {}", self.key_var)));
        }
        Ok(())
    }

    /// The provider, with the key read from the environment now.
    pub fn connect(&self) -> Result<Box<dyn ChatProvider>> {
        self.check()?;
        let key = key_from_env(&self.key_var);
        let timeout = Duration::from_secs_f64(self.timeout_s);
        Ok(match self.protocol {
            Protocol::OpenAi => Box::new(OpenAiProvider::new(&self.base_url, &self.model, key, timeout)),
            Protocol::Gemini => Box::new(GeminiProvider::new(&self.base_url, &self.model, key, timeout)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn public_endpoints_need_a_key_and_local_ones_do_not() {
        let var = "CAPSTAN_TEST_KEY_THAT_IS_NEVER_SET";
        let public = Endpoint::new(Protocol::OpenAi, "gpt-4o", None, Some(var), 30.0);
        assert_eq!(public.base_url, OPENAI_BASE_URL);
        let e = public.connect().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains(var), "{e}");
        let local = Endpoint::new(Protocol::Gemini, "g", Some("http://127.0.0.1:9/v1beta/"), Some(var), 30.0);
        assert_eq!(local.base_url, "http://127.0.0.1:9/v1beta");
        assert!(local.connect().is_ok());
        let bad = Endpoint { timeout_s: 0.0, ..local };
        assert!(bad.check().is_err());
    }
}
