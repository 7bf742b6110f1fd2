//! `capstan providers check`: which models the options name and whether they answer; and
//! `capstan providers bench`: what the framework adds around a model call, without the model.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Result;
use capstan_agent::llm_planner::planner_tools;
use capstan_harness::eval::{PointerKind, VerifierKind};
use capstan_verifier::ModelVerifier;
use capstan_vlm::endpoint::key_is_set;
use capstan_vlm::gemini::GeminiProvider;
use capstan_vlm::openai::OpenAiProvider;
use capstan_vlm::provider::{Budget, RetryPolicy};
use capstan_vlm::provider::{ChatMessage, ChatProvider, ChatRequest, ToolCall};
use capstan_vlm::replay::{Reply, gemini_tool_call, openai_tool_call, serve};
use capstan_vlm::{ModelPointer, PointFormat, Pointer, Protocol};
use clap::{Args, Subcommand};
use serde_json::json;

use crate::model_args::{ModelLimits, PlannerArgs, PointerArgs, VerifierArgs};

/// `capstan providers ...`.
#[derive(Debug, Subcommand)]
pub(crate) enum ProvidersCommand {
    /// Tell which models the planner, pointer and verifier options name, whether their keys
    /// are set (never what they are), and whether each endpoint answers (it lists its models:
    /// no tokens are spent). Takes the same model options as run, mission and eval.
    Check(Box<ProvidersCheckArgs>),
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

/// `capstan providers check`.
#[derive(Debug, Args)]
pub(crate) struct ProvidersCheckArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    #[command(flatten)]
    pointer: PointerArgs,
    #[command(flatten)]
    verifier: VerifierArgs,
    #[command(flatten)]
    limits: ModelLimits,
    /// Also write the findings as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `capstan providers ...`.
pub(crate) fn run(command: &ProvidersCommand) -> Result<ExitCode> {
    match command {
        ProvidersCommand::Check(args) => check(args),
        ProvidersCommand::Bench(args) => bench(args),
    }
}

/// `capstan providers check`.
fn check(args: &ProvidersCheckArgs) -> Result<ExitCode> {
    let limits = &args.limits;
    let pointer = args.pointer.kind(limits).map(|k| match k {
        PointerKind::Model { model, .. } => Some(model.endpoint),
        _ => None,
    });
    let verifier = args.verifier.kind(limits).map(|k| match k {
        VerifierKind::Model(model) => Some(model.endpoint),
        _ => None,
    });
    let roles = [("planner", args.planner.endpoint(limits)), ("pointer", pointer), ("verifier", verifier)];
    println!("keys in the environment (values never shown):");
    let mut keys = serde_json::Map::new();
    for protocol in [Protocol::OpenAi, Protocol::Gemini] {
        let var = protocol.default_key_var();
        let set = key_is_set(var);
        println!("  {var:16} {}", if set { "set" } else { "not set" });
        keys.insert(var.to_string(), set.into());
    }
    let mut findings = Vec::new();
    let mut all_ok = true;
    for (role, endpoint) in roles {
        let finding = match endpoint {
            Err(error) => {
                let error = format!("{error:#}");
                all_ok = false;
                println!("{role:9} NOT USABLE: {error}");
                json!({"role": role, "ok": false, "error": error})
            }
            Ok(None) => {
                println!("{role:9} built in (no model, no network)");
                json!({"role": role, "ok": true, "model": null})
            }
            Ok(Some(endpoint)) => {
                let key = if endpoint.has_key() { format!("key from {}", endpoint.key_var) } else { "no key".into() };
                let started = Instant::now();
                let listed = endpoint.connect().and_then(|mut p| p.list_models());
                let ms = started.elapsed().as_secs_f64() * 1e3;
                match listed {
                    Ok(models) => {
                        // Some servers list nothing, or list under other names: only a list
                        // that lacks the model is reported as such.
                        let listed = models.iter().any(|m| m == &endpoint.model);
                        let served = if models.is_empty() {
                            "not listed by the server"
                        } else if listed {
                            "served"
                        } else {
                            "NOT in the server's list"
                        };
                        println!(
                            "{role:9} {} ({key}): reachable in {ms:.0} ms, {} model(s), {} {served}",
                            endpoint.label(),
                            models.len(),
                            endpoint.model
                        );
                        json!({"role": role, "ok": true, "endpoint": endpoint, "key_set": endpoint.has_key(),
                               "latency_ms": ms, "models": models.len(), "model_listed": listed})
                    }
                    Err(e) => {
                        all_ok = false;
                        let kind = match &e {
                            capstan_vlm::VlmError::Provider { kind, .. } => format!("{kind:?}"),
                            _ => "other".into(),
                        };
                        println!("{role:9} {} ({key}): NOT REACHABLE after {ms:.0} ms: {e}", endpoint.label());
                        json!({"role": role, "ok": false, "endpoint": endpoint, "key_set": endpoint.has_key(),
                               "error": e.to_string(), "error_kind": kind})
                    }
                }
            }
        };
        findings.push(finding);
    }
    if let Some(path) = &args.json {
        crate::cli::write_json(path, &json!({"keys": keys, "roles": findings}))?;
    }
    Ok(if all_ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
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
    bench_images(args.calls, timeout)?;
    Ok(ExitCode::SUCCESS)
}

/// The pointer's and the verifier's calls, which carry camera frames: a rendered 224x224 view of
/// a pick scene, encoded as PNG and base64 into an OpenAI request (one frame for pointing, three
/// for verifying), and a whole pointing call over loopback (answer parsed, point checked).
fn bench_images(calls: usize, timeout: Duration) -> Result<()> {
    let (_, mut robot) = capstan_sim::pick_task(0, &capstan_sim::PickSceneConfig::default(), Default::default())?;
    let frame = capstan_robots::Observe::observe(&mut robot)?;
    let openai = OpenAiProvider::new("http://127.0.0.1:9/v1", "bench", None, timeout);
    let pointer_request = |p: &ModelPointer| openai.body(&p.request(&frame, "target")).to_string();
    let check = capstan_verifier::Check::new("pick", "target");
    let evidence = capstan_verifier::Evidence { before: Some(&frame), during: Some(&frame), after: &frame, steps: &[] };
    let (w, h) = (frame.rgb.width(), frame.rgb.height());
    let answer = capstan_vlm::replay::openai_text(&PointFormat::GeminiEr.answer_for(
        capstan_robots::Pixel::new(f64::from(w) / 2.0, f64::from(h) / 2.0),
        w,
        h,
    ));
    let server = serve((0..calls).map(|_| Reply::Http(200, Vec::new(), answer.clone())).collect())?;
    let provider = Box::new(OpenAiProvider::new(&server.url, "bench", None, timeout));
    let mut pointer = ModelPointer::new(provider, PointFormat::GeminiEr, RetryPolicy::default(), Budget::default(), 0);
    let time = |f: &mut dyn FnMut() -> Result<usize>| -> Result<(Vec<Duration>, usize)> {
        let mut times = Vec::with_capacity(calls);
        let mut bytes = 0;
        for _ in 0..calls {
            let t = Instant::now();
            bytes = f()?;
            times.push(t.elapsed());
        }
        Ok((times, bytes))
    };
    let (point_encode, point_bytes) = time(&mut || Ok(pointer_request(&pointer).len()))?;
    let (verify_encode, verify_bytes) =
        time(&mut || Ok(openai.body(&ModelVerifier::request(&check, &evidence)).to_string().len()))?;
    let (point_whole, _) = time(&mut || {
        pointer.point(&frame, "target")?;
        pointer.take_exchanges();
        Ok(0)
    })?;
    println!("{w}x{h} camera frames, OpenAI protocol:");
    for (what, times, bytes) in [
        ("pointer request (1 frame) in process", &point_encode, Some(point_bytes)),
        ("verifier request (3 frames) in process", &verify_encode, Some(verify_bytes)),
        ("whole pointing call over loopback", &point_whole, None),
    ] {
        let (q50, q95) = quantiles_us(times);
        let size = bytes.map(|b| format!("  ({:.0} kB)", b as f64 / 1e3)).unwrap_or_default();
        println!("  {what:40} median {q50:8.1} µs  p95 {q95:8.1} µs{size}");
    }
    Ok(())
}
