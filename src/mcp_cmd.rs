//! `capstan mcp`: the robot's skills as an MCP server, over stdio or streamable HTTP.

use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use capstan_harness::mission::{TrialWorld, load_scene};
use capstan_harness::mission_world::MissionSpec;
use capstan_harness::scoring::TruthLog;
use capstan_mcp::CapstanMcp;
use capstan_skills::runner::CancelToken;
use clap::Args;

/// `capstan mcp`.
#[derive(Debug, Args)]
// The client plans and the session's calls are its resources: the mission's planner options
// and --json do not apply here, so they are hidden from --help and refused if given.
#[command(
    mut_arg("planner", |a| a.hide(true)),
    mut_arg("model", |a| a.hide(true)),
    mut_arg("base_url", |a| a.hide(true)),
    mut_arg("api_key_env", |a| a.hide(true)),
    mut_arg("planner_prompt", |a| a.hide(true)),
    mut_arg("planner_tool_choice", |a| a.hide(true)),
    mut_arg("json", |a| a.hide(true))
)]
pub(crate) struct McpArgs {
    /// Scene of the simulated robot: a built-in one (kitchen, clear_table, drawer_kitchen,
    /// two_cabinets, counter_bin) or a scene file (TOML).
    #[arg(long, default_value = "kitchen")]
    scene: String,
    /// Serve streamable HTTP (endpoint /mcp) instead of stdio, at ADDR or, given alone, at
    /// 127.0.0.1:8765. Keep to a loopback address unless the network between client and robot
    /// is trusted: every request must carry the bearer token either way.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    http: Option<std::net::SocketAddr>,
    /// Over HTTP: the environment variable holding the bearer token clients must send
    /// (`Authorization: Bearer TOKEN`). The server does not start without it.
    #[arg(long, default_value = "CAPSTAN_MCP_TOKEN", value_name = "VAR")]
    token_env: String,
    #[command(flatten)]
    trial: crate::mission_cmd::TrialArgs,
}

/// Starts the robot and serves until the client leaves (stdio) or Ctrl-C (HTTP).
pub(crate) fn mcp(args: &McpArgs) -> Result<ExitCode> {
    if let Some(flag) = args.trial.planner_option_given() {
        bail!(
            "{flag} does not apply to `capstan mcp`: the MCP client plans, and the session's calls are its \
             resources and in the recording"
        );
    }
    // Everything but the protocol goes to stderr: over stdio, stdout is the protocol's.
    let token = match args.http {
        Some(_) => Some(std::env::var(&args.token_env).ok().filter(|t| !t.trim().is_empty()).with_context(|| {
            format!("--http needs a bearer token: set {} (or name another variable with --token-env)", args.token_env)
        })?),
        None => None,
    };
    if let Some(addr) = args.http
        && !addr.ip().is_loopback()
    {
        eprintln!("warning: listening on {addr}, not on a loopback address; clients still need the token");
    }
    let config = args.trial.config()?;
    let scene = load_scene(&args.scene, None)?;
    let seed = args.trial.seed;
    let cancel = CancelToken::new();
    let recorder = crate::cli::start_recording(
        (!args.trial.no_record).then_some(args.trial.record.as_path()),
        "mcp",
        &[("scene", args.scene.clone()), ("seed", seed.to_string())],
        &args.trial.live,
    )?;
    let recording = recorder.as_ref().and_then(|r| r.path().map(|p| p.display().to_string()));
    let executor_cancel = cancel.clone();
    let make: capstan_mcp::ExecutorFactory = Box::new(move || {
        let spec = MissionSpec { scene, seed, map_error: config.map_error, odometry: config.odometry };
        let world = TrialWorld::start(&spec, &config.robot).map_err(|e| e.to_string())?;
        let (mut executor, _truth) =
            world.executor(&config, seed, &executor_cancel, &TruthLog::default()).map_err(|e| e.to_string())?;
        executor.set_recorder(recorder);
        Ok(executor)
    });
    let (server, robot) = CapstanMcp::start(make, cancel, recording)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let outcome = runtime.block_on(async move {
        match (args.http, token) {
            (Some(addr), Some(token)) => {
                let listener =
                    tokio::net::TcpListener::bind(addr).await.with_context(|| format!("cannot listen on {addr}"))?;
                eprintln!("capstan mcp: streamable HTTP at http://{}/mcp (Ctrl-C stops)", listener.local_addr()?);
                tokio::select! {
                    served = server.serve_http(listener, token) => served.map_err(anyhow::Error::from),
                    _ = tokio::signal::ctrl_c() => Ok(()),
                }
            }
            (Some(_), None) => bail!("--http needs a bearer token"),
            (None, _) => server.serve_stdio().await.map_err(anyhow::Error::from),
        }
    });
    // The robot stops and the recording is finished whatever ended the session.
    runtime.shutdown_background();
    if let Some(path) = robot.shutdown() {
        eprintln!("recorded: {}", path.display());
    }
    outcome?;
    Ok(ExitCode::SUCCESS)
}
