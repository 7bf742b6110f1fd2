//! Opening zenoh sessions for the bridge: TCP only, no multicast scouting (nothing leaves the
//! endpoints given), and TLS or authentication from a zenoh configuration file when one is given.

use std::path::Path;

use zenoh::Wait;

use crate::{Error, Result};

fn link_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Link(format!("{what}: {e}"))
}

/// A session in `mode` ("router" for a server, "client" for a client) listening on or
/// connecting to `endpoints` (`tcp/127.0.0.1:7447`), on top of `config_file` if given.
pub(crate) fn open(mode: &str, endpoints: &[String], config_file: Option<&Path>) -> Result<zenoh::Session> {
    let mut config = match config_file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| link_error(&format!("cannot read zenoh configuration {}", path.display()), e))?,
        None => zenoh::Config::default(),
    };
    let endpoint_list = serde_json::to_string(endpoints).map_err(|e| link_error("endpoints", e))?;
    let key = if mode == "client" { "connect/endpoints" } else { "listen/endpoints" };
    for (k, v) in
        [("mode", format!("\"{mode}\"")), (key, endpoint_list), ("scouting/multicast/enabled", "false".to_string())]
    {
        config.insert_json5(k, &v).map_err(|e| link_error(&format!("zenoh setting {k}"), e))?;
    }
    zenoh::open(config).wait().map_err(|e| {
        let verb = if mode == "client" { "cannot reach a robot server at" } else { "cannot listen on" };
        link_error(&format!("{verb} {}", endpoints.join(", ")), e)
    })
}
