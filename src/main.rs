//! The capstan command line.

mod analyze_cmd;
mod bridge_cmd;
mod chart;
mod cli;
mod demo;
mod images;
mod label_cmd;
mod mcp_cmd;
mod mission_cmd;
mod model_args;
mod policy_cmd;
mod providers_cmd;
mod robots_cmd;
mod train_cmd;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
