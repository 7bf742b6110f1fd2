//! The capstan command line.

mod analyze_cmd;
mod bench_cmd;
mod bridge_cmd;
mod chart;
mod cli;
mod demo;
mod images;
mod jobs_cmd;
mod label_cmd;
mod mcp_cmd;
mod mission_cmd;
mod model_args;
mod policy_cmd;
mod providers_cmd;
mod robots_cmd;
mod shard_cmd;
mod train_cmd;

use std::process::ExitCode;

use clap::Parser;

/// A reader that went away (`capstan plan | head`) makes `println!` panic; end quietly instead,
/// with the status a shell gives a process killed by SIGPIPE.
fn exit_quietly_on_a_closed_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    exit_quietly_on_a_closed_stdout();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
