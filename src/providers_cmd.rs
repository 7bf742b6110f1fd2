//! `capstan providers bench`: what the framework adds around a model call, without the model.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Result;
use capstan_agent::llm_planner::planner_tools;
use capstan_vlm::gemini::GeminiProvider;
use capstan_vlm::openai::OpenAiProvider;
use capstan_vlm::provider::{ChatMessage, ChatProvider, ChatRequest, ToolCall};
use capstan_vlm::replay::{Reply, gemini_tool_call, openai_tool_call, serve};
use clap::{Args, Subcommand};
use serde_json::json;

/// `capstan providers ...`.
#[derive(Debug, Subcommand)]
pub(crate) enum ProvidersCommand {
    /// Time what the framework adds to a model call: building the request and reading the
    /// answer in process, and a whole call over loopback to a local server that answers at once.
    Bench(ProvidersBenchArgs),
}

/// `capstan providers bench`.
#[derive(Debug, Args)]
pub(crate) struct ProvidersBenchArgs {
    /// Calls per measurement.
    #[arg(long, default_value = "200", value_parser = crate::cli::parse_positive)]
    calls: usize,
}

/// Runs `capstan providers ...`.
pub(crate) fn run(command: &ProvidersCommand) -> Result<ExitCode> {
    match command {
        ProvidersCommand::Bench(args) => bench(args),
    }
}

/// A planner conversation of typical size: instructions, the request, three calls made and
/// their results, the seven tools.
fn typical_request() -> ChatRequest {
    let mut messages = vec![
        ChatMessage::system("You control a mobile manipulator robot through tools."),
        ChatMessage::user("Task: get the coffee beans from the cabinet and put them on the table"),
    ];
    for (i, (name, args)) in
        [("open", "cabinet door"), ("pick", "yellow bag of coffee beans"), ("drop", "table")].iter().enumerate()
    {
        let call =
            ToolCall { id: format!("call_{i}"), name: (*name).into(), arguments: json!({"target": args}).to_string() };
        let mut assistant = ChatMessage::user("");
        assistant.role = capstan_vlm::provider::Role::Assistant;
        assistant.tool_calls = vec![call.clone()];
        messages.push(assistant);
        let result = json!({"success": true, "reason": null, "message": format!("{name} {args}: done in 1 attempt(s)"), "attempts": 1});
        messages.push(ChatMessage::tool_result(&call, &result.to_string()));
    }
    ChatRequest { tools: planner_tools(), ..ChatRequest::new(messages) }
}

/// Median and 95th percentile of durations, µs.
fn quantiles_us(samples: &[Duration]) -> (f64, f64) {
    let us: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e6).collect();
    let at = |q| capstan_agent::percentile(&us, q).unwrap_or(f64::NAN);
    (at(0.5), at(0.95))
}

fn bench(args: &ProvidersBenchArgs) -> Result<ExitCode> {
    let request = typical_request();
    let timeout = Duration::from_secs(10);
    println!(
        "{} calls each; a planner request of {} messages and {} tools",
        args.calls,
        request.messages.len(),
        request.tools.len()
    );
    for protocol in ["openai", "gemini"] {
        let close = json!({"target": "cabinet door"});
        let answer = if protocol == "openai" {
            openai_tool_call("call_9", "close", &close)
        } else {
            gemini_tool_call("close", &close)
        };
        let server = serve((0..args.calls).map(|_| Reply::Http(200, Vec::new(), answer.clone())).collect())?;
        let mut provider: Box<dyn ChatProvider> = if protocol == "openai" {
            Box::new(OpenAiProvider::new(&server.url, "bench", None, timeout))
        } else {
            Box::new(GeminiProvider::new(&server.url, "bench", None, timeout))
        };
        // In process: the request body built and serialised, the answer parsed.
        let answer_json: serde_json::Value = serde_json::from_str(&answer)?;
        let (openai, gemini) = (
            OpenAiProvider::new(&server.url, "bench", None, timeout),
            GeminiProvider::new(&server.url, "bench", None, timeout),
        );
        let mut encode = Vec::with_capacity(args.calls);
        for _ in 0..args.calls {
            let t = Instant::now();
            let body = if protocol == "openai" {
                let body = openai.body(&request).to_string();
                openai.parse(&answer_json)?;
                body
            } else {
                let body = gemini.body(&request).to_string();
                gemini.parse(&answer_json)?;
                body
            };
            encode.push(t.elapsed());
            std::hint::black_box(body);
        }
        // Whole calls over loopback to a server that answers at once.
        let mut round_trip = Vec::with_capacity(args.calls);
        for _ in 0..args.calls {
            let t = Instant::now();
            provider.chat(&request)?;
            round_trip.push(t.elapsed());
        }
        let (e50, e95) = quantiles_us(&encode);
        let (r50, r95) = quantiles_us(&round_trip);
        println!("{protocol:7} request and answer in process: median {e50:7.1} µs  p95 {e95:7.1} µs");
        println!("{protocol:7} whole call over loopback:       median {r50:7.1} µs  p95 {r95:7.1} µs");
    }
    Ok(ExitCode::SUCCESS)
}
