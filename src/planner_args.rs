//! `--planner offline|openai|gemini` and the model options of `run` and `mission`.

use std::time::Duration;

use anyhow::Result;
use capstan_agent::episode::Planner;
use capstan_agent::llm_planner::LlmPlanner;
use capstan_agent::mission::PlannerFactory;
use capstan_agent::planner::SceneVocabulary;
use capstan_vlm::gemini::{GEMINI_BASE_URL, GEMINI_KEY_VAR, GeminiProvider};
use capstan_vlm::openai::{OPENAI_KEY_VAR, OpenAiProvider};
use capstan_vlm::provider::{Budget, ChatProvider, RetryPolicy};
use clap::{Args, ValueEnum};

/// Who plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum PlannerChoice {
    /// The built-in planner: no model, no key, no network.
    Offline,
    /// Any OpenAI-compatible chat-completions endpoint (OpenAI, vLLM, llama.cpp, Ollama, LM
    /// Studio, OpenRouter).
    Openai,
    /// Gemini's generateContent API.
    Gemini,
}

/// The planner and its model.
#[derive(Debug, Clone, Args)]
pub(crate) struct PlannerArgs {
    /// Who plans: `offline` (built in; no key, no network), `openai` (any OpenAI-compatible
    /// endpoint, see --base-url) or `gemini`.
    #[arg(long, value_enum, default_value = "offline")]
    planner: PlannerChoice,
    /// The planner's model (default: gpt-4o for openai, gemini-2.5-flash for gemini).
    #[arg(long)]
    model: Option<String>,
    /// The API's base URL (default: https://api.openai.com/v1, or Gemini's). A local server:
    /// http://127.0.0.1:8000/v1 (vLLM), http://127.0.0.1:11434/v1 (Ollama).
    #[arg(long)]
    base_url: Option<String>,
    /// The environment variable holding the API key (default: OPENAI_API_KEY or
    /// GEMINI_API_KEY). Keys are only ever read from the environment.
    #[arg(long, value_name = "VAR")]
    api_key_env: Option<String>,
    /// Seconds before a model call is given up (and retried).
    #[arg(long, default_value_t = 60.0)]
    model_timeout_s: f64,
    /// Most model calls per trial, retries included.
    #[arg(long, default_value_t = 100)]
    max_model_calls: u64,
}

impl PlannerArgs {
    /// The planner's name for reports.
    pub(crate) fn label(&self) -> String {
        match (self.planner, &self.model) {
            (PlannerChoice::Offline, _) => "offline".into(),
            (_, Some(m)) => m.clone(),
            (PlannerChoice::Openai, None) => "openai".into(),
            (PlannerChoice::Gemini, None) => "gemini".into(),
        }
    }

    /// A provider for the chosen model, checked for a key where the endpoint needs one;
    /// `None` for the offline planner.
    pub(crate) fn provider(&self) -> Result<Option<Box<dyn ChatProvider>>> {
        if !(self.model_timeout_s.is_finite() && self.model_timeout_s > 0.0) {
            anyhow::bail!("--model-timeout-s must be a positive number of seconds");
        }
        let timeout = Duration::from_secs_f64(self.model_timeout_s);
        let (default_url, default_model, default_var) = match self.planner {
            PlannerChoice::Offline => return Ok(None),
            PlannerChoice::Openai => ("https://api.openai.com/v1", "gpt-4o", OPENAI_KEY_VAR),
            PlannerChoice::Gemini => (GEMINI_BASE_URL, "gemini-2.5-flash", GEMINI_KEY_VAR),
        };
        let url = self.base_url.as_deref().unwrap_or(default_url);
        let model = self.model.as_deref().unwrap_or(default_model);
        let var = self.api_key_env.as_deref().unwrap_or(default_var);
        let key = std::env::var(var).ok().filter(|k| !k.trim().is_empty());
        // Local servers need no key; the public APIs do.
        let local = url.contains("://127.0.0.1") || url.contains("://localhost") || url.contains("://[::1]");
        if key.is_none() && !local {
            anyhow::bail!("the {} planner at {url} needs an API key: set {var}", self.label());
        }
        Ok(Some(match self.planner {
            PlannerChoice::Gemini => Box::new(GeminiProvider::new(url, model, key, timeout)),
            _ => Box::new(OpenAiProvider::new(url, model, key, timeout)),
        }))
    }

    /// Makes an LLM planner per trial from a fresh provider.
    pub(crate) fn factory(&self) -> Result<Option<Box<PlannerFactory<'_>>>> {
        if self.provider()?.is_none() {
            return Ok(None);
        }
        Ok(Some(Box::new(move |request: &str, vocabulary: &SceneVocabulary, seed: u64| {
            let provider = self
                .provider()
                .map_err(|e| capstan_agent::AgentError::InvalidConfig(e.to_string()))?
                .ok_or_else(|| capstan_agent::AgentError::InvalidConfig("no provider".into()))?;
            let budget = Budget::new(Some(self.max_model_calls), None);
            let planner = LlmPlanner::new(provider, request, vocabulary, RetryPolicy::default(), budget, seed);
            Ok(Box::new(planner) as Box<dyn Planner>)
        })))
    }
}
