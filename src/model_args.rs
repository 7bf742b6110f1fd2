//! The model options of the commands: `--planner` (run, mission), `--vlm` (who points),
//! `--verifier` (who judges), and the limits every model call runs under.
//!
//! Every model is an [`Endpoint`]: a protocol, a base URL, a model name and the environment
//! variable its key is in. Keys are read from the environment only, and checked before a run
//! starts or a recording is opened, so that a missing key costs nothing.

use anyhow::{Result, bail};
use capstan_agent::episode::Planner;
use capstan_agent::llm_planner::{LlmPlanner, PlannerPrompt, PlannerToolChoice};
use capstan_agent::planner::SceneVocabulary;
use capstan_harness::eval::{ModelChoice, PointerKind, VerifierKind};
use capstan_harness::mission::PlannerFactory;
use capstan_harness::oracles::PointingNoise;
use capstan_vlm::provider::{Budget, RetryPolicy};
use capstan_vlm::{Endpoint, PointFormat, Protocol};
use clap::{Args, ValueEnum};

use crate::cli::parse_probability;

/// How long a model call may take and how many there may be.
#[derive(Debug, Clone, Args)]
pub(crate) struct ModelLimits {
    /// Seconds before a model call is given up (and retried).
    #[arg(long, default_value_t = 60.0)]
    model_timeout_s: f64,
    /// Most calls per trial (eval: per episode) for each model, retries included.
    #[arg(long, default_value_t = 100)]
    max_model_calls: u64,
}

impl ModelLimits {
    /// The endpoint of `model` over `protocol`, with these limits.
    fn endpoint(
        &self,
        protocol: Protocol,
        model: &str,
        base_url: Option<&str>,
        key_var: Option<&str>,
    ) -> Result<Endpoint> {
        let endpoint = Endpoint::new(protocol, model, base_url, key_var, self.model_timeout_s);
        endpoint.check()?;
        Ok(endpoint)
    }

    fn choice(&self, endpoint: Endpoint) -> ModelChoice {
        ModelChoice { endpoint, max_calls: self.max_model_calls }
    }
}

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
    /// The planner API's base URL (default: https://api.openai.com/v1, or Gemini's). A local
    /// server: http://127.0.0.1:8000/v1 (vLLM), http://127.0.0.1:11434/v1 (Ollama).
    #[arg(long)]
    base_url: Option<String>,
    /// The environment variable holding the planner's API key (default: OPENAI_API_KEY or
    /// GEMINI_API_KEY). Keys are only ever read from the environment.
    #[arg(long, value_name = "VAR")]
    api_key_env: Option<String>,
    /// The planner model's instructions: `standard`, or `examples` (the same with three worked
    /// plans, for small models).
    #[arg(long, value_enum, default_value = "standard")]
    planner_prompt: PromptChoice,
    /// How the planner model is asked to call tools: `auto` (it may answer in words), or
    /// `required` (it must call one; a server that constrains answers to the tools' schemas then
    /// only lets valid calls through).
    #[arg(long, value_enum, default_value = "auto")]
    planner_tool_choice: ToolChoiceArg,
}

/// `--planner-prompt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PromptChoice {
    /// What the tools do and how to use names and `done`.
    Standard,
    /// The same with three worked plans.
    Examples,
}

/// `--planner-tool-choice`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ToolChoiceArg {
    /// The model may answer in words.
    Auto,
    /// The model must call a tool.
    Required,
}

impl PlannerArgs {
    /// The first planner option given a value other than its default, by its flag.
    pub(crate) fn first_given(&self) -> Option<&'static str> {
        [
            ("--planner", self.planner != PlannerChoice::Offline),
            ("--model", self.model.is_some()),
            ("--base-url", self.base_url.is_some()),
            ("--api-key-env", self.api_key_env.is_some()),
            ("--planner-prompt", self.planner_prompt != PromptChoice::Standard),
            ("--planner-tool-choice", self.planner_tool_choice != ToolChoiceArg::Auto),
        ]
        .into_iter()
        .find_map(|(flag, given)| given.then_some(flag))
    }

    /// The planner's name for reports.
    pub(crate) fn label(&self) -> String {
        match (self.planner, &self.model) {
            (PlannerChoice::Offline, _) => "offline".into(),
            (_, Some(m)) => m.clone(),
            (PlannerChoice::Openai, None) => "openai".into(),
            (PlannerChoice::Gemini, None) => "gemini".into(),
        }
    }

    /// The planner's endpoint, checked for a key where it needs one; `None` offline.
    pub(crate) fn endpoint(&self, limits: &ModelLimits) -> Result<Option<Endpoint>> {
        let (protocol, default_model) = match self.planner {
            PlannerChoice::Offline => return Ok(None),
            PlannerChoice::Openai => (Protocol::OpenAi, "gpt-4o"),
            PlannerChoice::Gemini => (Protocol::Gemini, "gemini-2.5-flash"),
        };
        let model = self.model.as_deref().unwrap_or(default_model);
        Ok(Some(
            limits
                .endpoint(protocol, model, self.base_url.as_deref(), self.api_key_env.as_deref())
                .map_err(|e| anyhow::anyhow!("the {} planner: {e}", self.label()))?,
        ))
    }

    /// Makes an LLM planner per trial from a fresh provider; `None` for the offline planner.
    pub(crate) fn factory<'a>(&self, limits: &'a ModelLimits) -> Result<Option<Box<PlannerFactory<'a>>>> {
        let Some(endpoint) = self.endpoint(limits)? else { return Ok(None) };
        let prompt = match self.planner_prompt {
            PromptChoice::Standard => PlannerPrompt::Standard,
            PromptChoice::Examples => PlannerPrompt::Examples,
        };
        let choice = match self.planner_tool_choice {
            ToolChoiceArg::Auto => PlannerToolChoice::Auto,
            ToolChoiceArg::Required => PlannerToolChoice::Required,
        };
        Ok(Some(Box::new(move |request: &str, vocabulary: &SceneVocabulary, seed: u64| {
            let provider = endpoint.connect()?;
            let budget = Budget::new(Some(limits.max_model_calls), None);
            let planner = LlmPlanner::new(provider, request, vocabulary, RetryPolicy::default(), budget, seed)
                .with_prompt(prompt, choice);
            Ok(Box::new(planner) as Box<dyn Planner>)
        })))
    }
}

/// Who points at contact points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum VlmChoice {
    /// The centre of the target's visible segmentation (the simulator's ground truth).
    Oracle,
    /// The oracle with 4 px noise and a chance of pointing at a distractor that grows with the
    /// number of distractors in view.
    Noisy,
    /// Gemini Robotics-ER over Gemini's API ([y, x] in 0..1000).
    GeminiEr,
    /// A chat model over an OpenAI-compatible API, asked for [y, x] in 0..1000.
    Openai,
    /// Molmo on an OpenAI-compatible server (vLLM): percent point tags.
    Molmo,
    /// Molmo2 on an OpenAI-compatible server: `coords` triples in 0..1000.
    Molmo2,
    /// Moondream on an OpenAI-compatible server: points in 0..1.
    Moondream,
    /// Qwen2.5-VL on an OpenAI-compatible server: pixels.
    Qwen,
}

/// `--vlm` and its model.
#[derive(Debug, Clone, Args)]
pub(crate) struct PointerArgs {
    /// Who gives contact points: `oracle` and `noisy` are built in (simulator only); the others
    /// ask a VLM in its own pointing format, over Gemini's API (gemini-er) or an
    /// OpenAI-compatible one (openai, and your own server for molmo, molmo2, moondream, qwen).
    #[arg(long, value_enum, default_value = "oracle", alias = "pointer")]
    vlm: VlmChoice,
    /// The pointing model (default: gemini-robotics-er-1.5-preview, gpt-4o, or the family's
    /// public checkpoint).
    #[arg(long)]
    vlm_model: Option<String>,
    /// The pointing API's base URL (needed for molmo, molmo2, moondream and qwen, which run on
    /// your own server, e.g. http://127.0.0.1:8000/v1).
    #[arg(long)]
    vlm_base_url: Option<String>,
    /// The environment variable holding the pointing model's key (default: GEMINI_API_KEY or
    /// OPENAI_API_KEY).
    #[arg(long, value_name = "VAR")]
    vlm_api_key_env: Option<String>,
}

impl PointerArgs {
    /// The pointer these options name, its model checked.
    pub(crate) fn kind(&self, limits: &ModelLimits) -> Result<PointerKind> {
        let (format, protocol, default_model, hosted) = match self.vlm {
            VlmChoice::Oracle => return Ok(PointerKind::Oracle),
            VlmChoice::Noisy => return Ok(PointerKind::Noisy(PointingNoise::default())),
            VlmChoice::GeminiEr => (PointFormat::GeminiEr, Protocol::Gemini, "gemini-robotics-er-1.5-preview", true),
            VlmChoice::Openai => (PointFormat::GeminiEr, Protocol::OpenAi, "gpt-4o", true),
            VlmChoice::Molmo => (PointFormat::Molmo, Protocol::OpenAi, "allenai/Molmo-7B-D-0924", false),
            VlmChoice::Molmo2 => (PointFormat::Molmo2, Protocol::OpenAi, "allenai/Molmo2-8B", false),
            VlmChoice::Moondream => (PointFormat::Moondream, Protocol::OpenAi, "vikhyatk/moondream2", false),
            VlmChoice::Qwen => (PointFormat::Qwen, Protocol::OpenAi, "Qwen/Qwen2.5-VL-7B-Instruct", false),
        };
        if !hosted && self.vlm_base_url.is_none() {
            bail!(
                "--vlm {} runs on your own server: give --vlm-base-url (for example http://127.0.0.1:8000/v1)",
                format.name()
            );
        }
        let model = self.vlm_model.as_deref().unwrap_or(default_model);
        let endpoint = limits
            .endpoint(protocol, model, self.vlm_base_url.as_deref(), self.vlm_api_key_env.as_deref())
            .map_err(|e| anyhow::anyhow!("the {} pointer: {e}", format.name()))?;
        Ok(PointerKind::Model { format, model: limits.choice(endpoint) })
    }
}

/// Who judges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum VerifierChoice {
    /// The simulator's ground truth.
    GroundTruth,
    /// Ground truth flipped at the --fp and --fn rates.
    Noisy,
    /// A VLM shown the frames before, during and after the skill (see --verifier-model).
    Vlm,
    /// The robot's gripper, arm motion and depth, no model: something between the fingers (Pick),
    /// the hand open and depth risen around the release point (Drop), the handle pulled out or
    /// pushed in (Open, Close).
    Gripper,
    /// The gripper's verdict first, then the VLM's for what the gripper passes.
    GripperVlm,
}

/// How skill attempts are judged: `--verifier`, `--fp`, `--fn` and the verifier's model.
#[derive(Debug, Clone, Args)]
pub(crate) struct VerifierArgs {
    /// Verifier judging each attempt (and so deciding whether to retry).
    #[arg(long, value_enum, default_value = "ground-truth")]
    verifier: VerifierChoice,
    /// Noisy verifier: probability of calling a failure a success.
    #[arg(long = "fp", default_value = "0.1", value_parser = parse_probability)]
    false_positive_rate: f64,
    /// Noisy verifier: probability of calling a success a failure.
    #[arg(long = "fn", default_value = "0.1", value_parser = parse_probability)]
    false_negative_rate: f64,
    /// VLM verifier: the API's protocol.
    #[arg(long, value_enum, default_value = "openai")]
    verifier_protocol: ProtocolChoice,
    /// VLM verifier: the model (default: gpt-4o, the paper's, or gemini-2.5-flash).
    #[arg(long)]
    verifier_model: Option<String>,
    /// VLM verifier: the API's base URL (default: the protocol's public one).
    #[arg(long)]
    verifier_base_url: Option<String>,
    /// VLM verifier: the environment variable holding the key (default: OPENAI_API_KEY or
    /// GEMINI_API_KEY).
    #[arg(long, value_name = "VAR")]
    verifier_api_key_env: Option<String>,
}

/// An API protocol on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ProtocolChoice {
    /// OpenAI-compatible chat completions.
    Openai,
    /// Gemini's generateContent.
    Gemini,
}

impl VerifierArgs {
    /// The verifier these options name, its model checked.
    pub(crate) fn kind(&self, limits: &ModelLimits) -> Result<VerifierKind> {
        Ok(match self.verifier {
            VerifierChoice::GroundTruth => VerifierKind::GroundTruth,
            VerifierChoice::Noisy => VerifierKind::Noisy {
                false_positive_rate: self.false_positive_rate,
                false_negative_rate: self.false_negative_rate,
            },
            VerifierChoice::Vlm => VerifierKind::Model(self.model(limits)?),
            VerifierChoice::Gripper => VerifierKind::Gripper,
            VerifierChoice::GripperVlm => VerifierKind::GripperAndModel(self.model(limits)?),
        })
    }

    /// The verifier's model, its key checked.
    fn model(&self, limits: &ModelLimits) -> Result<ModelChoice> {
        let (protocol, default_model) = match self.verifier_protocol {
            ProtocolChoice::Openai => (Protocol::OpenAi, "gpt-4o"),
            ProtocolChoice::Gemini => (Protocol::Gemini, "gemini-2.5-flash"),
        };
        let model = self.verifier_model.as_deref().unwrap_or(default_model);
        let endpoint = limits
            .endpoint(protocol, model, self.verifier_base_url.as_deref(), self.verifier_api_key_env.as_deref())
            .map_err(|e| anyhow::anyhow!("the VLM verifier: {e}"))?;
        Ok(limits.choice(endpoint))
    }
}
