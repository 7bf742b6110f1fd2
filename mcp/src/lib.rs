//! The robot's skills as a Model Context Protocol server, on the official Rust SDK (`rmcp`), so
//! that an MCP client (a desktop assistant, an agent framework) can drive them.
//!
//! It offers the planner's tools with the planner's schemas (`pick`, `open`, `close`, `drop`,
//! `move_base`, `look`, `done`); each call runs on the executor (go there, look, point, run,
//! verify, retry) and answers with its result and the camera's image after it. The robot's map
//! and this session's calls are resources. One call moves the robot at a time: a second one
//! while it runs is refused, not queued. A client that cancels a call (`notifications/cancelled`)
//! stops the robot at its next step. Over HTTP every request must carry the bearer token.
//!
//! The executor lives on a thread of its own and is made there, so nothing of it needs to cross
//! threads: the protocol's tasks only send it calls and wait for the answers.

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use base64::Engine as _;
use bytes::Bytes;
use capstan_agent::executor::{Executor, ToolResult};
use capstan_skills::runner::CancelToken;
use http_body_util::{BodyExt, Full, combinators::BoxBody};
use rmcp::model::{
    CallToolRequestParams, CallToolResponse, CallToolResult, ContentBlock, Implementation, ListResourcesResult,
    ListToolsResult, PaginatedRequestParams, ReadResourceRequestParams, ReadResourceResponse, ReadResourceResult,
    Resource, ResourceContents, ServerCapabilities, ServerConfig, Tool,
};
use rmcp::service::{RequestContext, RoleServer};
use rmcp::{ErrorData, ServerHandler, ServiceExt};
use serde_json::{Value, json};
use tokio::sync::oneshot;

/// The robot's map, as JSON.
pub const MAP_URI: &str = "capstan://map";
/// This session's calls and their results, in order, and the call running, as JSON (with the
/// MCAP file they are recorded to, if any). Readable while a call runs.
pub const RECORDING_URI: &str = "capstan://recording/last";

/// Makes the executor, on the robot's thread.
pub type ExecutorFactory = Box<dyn FnOnce() -> Result<Executor, String> + Send>;

/// Why the server could not start or stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum McpError {
    /// The executor could not be made.
    #[error("cannot start the robot: {0}")]
    Robot(String),
    /// A socket or the standard streams failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The protocol's session failed.
    #[error("MCP session: {0}")]
    Session(String),
}

/// Result alias for this crate.
pub type Result<T, E = McpError> = std::result::Result<T, E>;

/// What the robot's thread is asked.
enum Job {
    /// Run a call, answer with its result and the camera's image after it.
    Call { id: u64, name: String, arguments: Value, reply: oneshot::Sender<(ToolResult, Option<Vec<u8>>)> },
    /// Stop the robot, finish the recording and end the thread.
    Shutdown,
}

/// The robot's thread, to end it cleanly: the robot stopped and the recording finished.
#[derive(Debug)]
pub struct RobotThread {
    jobs: mpsc::Sender<Job>,
    thread: std::thread::JoinHandle<Option<std::path::PathBuf>>,
}

impl RobotThread {
    /// Stops the robot, finishes the recording and waits for the thread; the recording's path.
    pub fn shutdown(self) -> Option<std::path::PathBuf> {
        let _ = self.jobs.send(Job::Shutdown);
        self.thread.join().ok().flatten()
    }
}

/// The server: cheap to clone, every clone drives the same robot.
#[derive(Clone)]
pub struct CapstanMcp {
    jobs: mpsc::Sender<Job>,
    motion: Arc<Motion>,
    tools: Arc<Vec<Tool>>,
}

/// The one call that may move the robot, shared by the protocol's tasks and the robot's thread.
#[derive(Debug, Default)]
struct Motion {
    /// Set while a call is in flight: a second one is refused.
    busy: AtomicBool,
    /// The call the robot's thread is running (0: none). Cancelling and finishing take this
    /// lock, so that a late cancel never stops the next call.
    running: std::sync::Mutex<u64>,
    /// Numbers the calls.
    next_id: std::sync::atomic::AtomicU64,
    /// The executor's token.
    cancel: CancelToken,
    /// The tool of the call running, for the recording resource.
    running_tool: std::sync::Mutex<Option<String>>,
    /// The calls so far and their results: the resources are read while a call runs, so they
    /// are kept here, not on the robot's thread.
    log: std::sync::Mutex<Vec<Value>>,
    /// The robot's map, as JSON (it does not change during a session).
    map: std::sync::OnceLock<Value>,
    /// The MCAP file the session is recorded to.
    recording: Option<String>,
}

impl Motion {
    /// Stops call `id` if it is still the one running.
    fn cancel(&self, id: u64) {
        if let Ok(running) = self.running.lock()
            && *running == id
        {
            self.cancel.cancel();
        }
    }

    fn start(&self, id: u64, tool: &str) {
        if let Ok(mut running) = self.running.lock() {
            *running = id;
        }
        if let Ok(mut t) = self.running_tool.lock() {
            *t = Some(tool.to_string());
        }
    }

    /// The call ended with `entry` for the log: clear the token, and let the next call in.
    fn finish(&self, entry: Value) {
        if let Ok(mut log) = self.log.lock() {
            log.push(entry);
        }
        if let Ok(mut t) = self.running_tool.lock() {
            *t = None;
        }
        if let Ok(mut running) = self.running.lock() {
            *running = 0;
            self.cancel.reset();
        }
        self.busy.store(false, Ordering::SeqCst);
    }

    /// The recording resource: the calls so far, the one running, the MCAP file.
    fn recording_json(&self) -> Value {
        let calls = self.log.lock().map(|l| Value::Array(l.clone())).unwrap_or(Value::Null);
        let running = self.running_tool.lock().ok().and_then(|t| t.clone());
        json!({"calls": calls, "running": running, "mcap": self.recording})
    }
}

impl std::fmt::Debug for CapstanMcp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CapstanMcp").field("motion", &self.motion).finish_non_exhaustive()
    }
}

/// The planner's tools as MCP tools, with the planner's strict JSON schemas.
pub fn mcp_tools() -> Vec<Tool> {
    capstan_tools_schema::tool_definitions()
        .into_iter()
        .map(|t| {
            let schema = match t.parameters.openai() {
                Value::Object(o) => o,
                _ => serde_json::Map::new(),
            };
            Tool::new(t.name, t.description, schema)
        })
        .collect()
}

impl CapstanMcp {
    /// Starts the robot's thread with the executor `make` builds there, and `cancel`, the token
    /// that executor was given (cancelling a call sets it).
    /// `recording` names the MCAP file the executor records to, for the recording resource.
    pub fn start(make: ExecutorFactory, cancel: CancelToken, recording: Option<String>) -> Result<(Self, RobotThread)> {
        let (jobs, inbox) = mpsc::channel::<Job>();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
        let motion = Arc::new(Motion { cancel, recording, ..Motion::default() });
        let robot_motion = motion.clone();
        let thread = std::thread::Builder::new().name("capstan-robot".into()).spawn(move || {
            let mut executor = match make() {
                Ok(e) => e,
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return None;
                }
            };
            let _ = robot_motion.map.set(serde_json::to_value(executor.map()).unwrap_or(Value::Null));
            let _ = ready_tx.send(Ok(()));
            robot_loop(&mut executor, &inbox, &robot_motion)
        })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {
                Ok((Self { jobs: jobs.clone(), motion, tools: Arc::new(mcp_tools()) }, RobotThread { jobs, thread }))
            }
            Ok(Err(e)) => Err(McpError::Robot(e)),
            Err(_) => Err(McpError::Robot("the robot's thread ended while starting".into())),
        }
    }

    fn ask<T>(&self, job: impl FnOnce(oneshot::Sender<T>) -> Job) -> (oneshot::Receiver<T>, bool) {
        let (tx, rx) = oneshot::channel();
        let sent = self.jobs.send(job(tx)).is_ok();
        (rx, sent)
    }

    /// Serves one client over standard input and output until it leaves.
    pub async fn serve_stdio(self) -> Result<()> {
        let running = self.serve(rmcp::transport::stdio()).await.map_err(|e| McpError::Session(e.to_string()))?;
        running.waiting().await.map_err(|e| McpError::Session(e.to_string()))?;
        Ok(())
    }

    /// Serves streamable HTTP on `listener` (at `/mcp`) until the process ends. Every request
    /// must carry `Authorization: Bearer TOKEN`; one without it is refused with 401.
    pub async fn serve_http(self, listener: tokio::net::TcpListener, token: String) -> Result<()> {
        use rmcp::transport::streamable_http_server::{
            StreamableHttpServerConfig, StreamableHttpService, session::local::LocalSessionManager,
        };
        let server = self;
        let service = StreamableHttpService::new(
            move || Ok(server.clone()),
            LocalSessionManager::default().into(),
            StreamableHttpServerConfig::default(),
        );
        let token = Arc::new(token);
        loop {
            let (stream, _) = listener.accept().await?;
            let io = hyper_util::rt::TokioIo::new(stream);
            let (service, token) = (service.clone(), token.clone());
            tokio::spawn(async move {
                let handler = hyper::service::service_fn(move |request: hyper::Request<hyper::body::Incoming>| {
                    let (service, token) = (service.clone(), token.clone());
                    async move {
                        if !authorized(&request, &token) {
                            return Ok::<_, Infallible>(unauthorized());
                        }
                        if request.uri().path() != "/mcp" {
                            return Ok(plain(404, "the MCP endpoint is /mcp"));
                        }
                        Ok(service.handle(request).await)
                    }
                });
                let _ = hyper_util::server::conn::auto::Builder::new(hyper_util::rt::TokioExecutor::new())
                    .serve_connection(io, handler)
                    .await;
            });
        }
    }
}

/// Whether a request carries the bearer token (compared in constant time).
fn authorized<B>(request: &hyper::Request<B>, token: &str) -> bool {
    let Some(given) = request
        .headers()
        .get(hyper::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
    else {
        return false;
    };
    given.len() == token.len() && given.bytes().zip(token.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
}

fn plain(status: u16, text: &'static str) -> hyper::Response<BoxBody<Bytes, Infallible>> {
    let mut response = hyper::Response::new(Full::new(Bytes::from_static(text.as_bytes())).boxed());
    *response.status_mut() = hyper::StatusCode::from_u16(status).unwrap_or(hyper::StatusCode::BAD_REQUEST);
    response
}

fn unauthorized() -> hyper::Response<BoxBody<Bytes, Infallible>> {
    let mut response = plain(401, "a bearer token is required (Authorization: Bearer TOKEN)");
    response.headers_mut().insert(hyper::header::WWW_AUTHENTICATE, hyper::header::HeaderValue::from_static("Bearer"));
    response
}

/// The robot's thread: runs jobs until told to stop or every sender is gone; then stops the
/// robot and finishes the recording, whose path it returns.
fn robot_loop(executor: &mut Executor, inbox: &mpsc::Receiver<Job>, motion: &Motion) -> Option<std::path::PathBuf> {
    let (mut calls, mut failed) = (0usize, 0usize);
    while let Ok(job) = inbox.recv() {
        match job {
            Job::Call { id, name, arguments, reply } => {
                motion.start(id, &name);
                let result = executor.execute_raw(&name, &arguments);
                executor.record_result(&result);
                let cancelled = motion.cancel.is_cancelled();
                if cancelled {
                    executor.stop_robot();
                }
                let image = executor.camera_png().ok();
                calls += 1;
                failed += usize::from(!result.success);
                motion.finish(json!({
                    "tool": result.tool, "arguments": result.arguments, "success": result.success,
                    "reason": result.reason, "message": result.message, "attempts": result.attempts,
                    "steps": result.steps, "cancelled": cancelled,
                }));
                let _ = reply.send((result, image));
            }
            Job::Shutdown => break,
        }
    }
    executor.stop_robot();
    let summary = json!({"calls": calls, "failed": failed});
    executor.take_recorder().and_then(|r| r.finish(&summary).ok().flatten())
}

/// A call's result in words for the client: the result's fields as JSON.
fn result_text(result: &ToolResult) -> String {
    json!({
        "tool": result.tool, "success": result.success, "reason": result.reason, "message": result.message,
        "attempts": result.attempts, "steps": result.steps,
    })
    .to_string()
}

impl ServerHandler for CapstanMcp {
    fn get_info(&self) -> ServerConfig {
        ServerConfig::new(ServerCapabilities::builder().enable_tools().enable_resources().build())
            .with_server_info(Implementation::new("capstan", env!("CARGO_PKG_VERSION")))
            .with_instructions(
                "A mobile manipulator's skills. Call look to see what is in view, move_base to drive to a place, \
                 open and close for doors and drawers, pick and drop for objects, done when the task is over. \
                 Each call answers with its result and the camera's image after it; one call runs at a time. \
                 The map (places, doors, drawers, what is stored where) is the resource capstan://map.",
            )
    }

    async fn list_tools(
        &self,
        _request: Option<PaginatedRequestParams>,
        _context: RequestContext<RoleServer>,
    ) -> Result<ListToolsResult, ErrorData> {
        Ok(ListToolsResult::with_all_items(self.tools.as_ref().clone()))
    }

    async fn call_tool(
        &self,
        request: CallToolRequestParams,
        context: RequestContext<RoleServer>,
    ) -> Result<CallToolResponse, ErrorData> {
        let name = request.name.to_string();
        if !self.tools.iter().any(|t| t.name == name) {
            return Err(ErrorData::invalid_params(format!("no tool named {name:?}"), None));
        }
        if self.motion.busy.swap(true, Ordering::SeqCst) {
            let text = "another call is moving the robot: one motion at a time; wait for it or cancel it";
            return Ok(CallToolResult::error(vec![ContentBlock::text(text)]).into());
        }
        let id = self.motion.next_id.fetch_add(1, Ordering::SeqCst) + 1;
        let arguments = Value::Object(request.arguments.unwrap_or_default());
        let (mut rx, sent) = self.ask(|reply| Job::Call { id, name, arguments, reply });
        let gone = || ErrorData::internal_error("the robot's thread has stopped", None);
        if !sent {
            self.motion.busy.store(false, Ordering::SeqCst);
            return Err(gone());
        }
        let answer = tokio::select! {
            answer = &mut rx => answer,
            () = context.ct.cancelled() => {
                // The call stops at its next step and the robot with it; wait for that.
                self.motion.cancel(id);
                rx.await
            }
        };
        let (result, image) = answer.map_err(|_| gone())?;
        let mut content = vec![ContentBlock::text(result_text(&result))];
        if let Some(png) = image {
            content.push(ContentBlock::image(base64::engine::general_purpose::STANDARD.encode(png), "image/png"));
        }
        Ok(if result.success { CallToolResult::success(content) } else { CallToolResult::error(content) }.into())
    }

    async fn list_resources(
        &self,
        _request: Option<PaginatedRequestParams>,
        _context: RequestContext<RoleServer>,
    ) -> Result<ListResourcesResult, ErrorData> {
        Ok(ListResourcesResult::with_all_items(vec![
            Resource::new(MAP_URI, "map")
                .with_description("The robot's map: places, doors and drawers, what is stored where")
                .with_mime_type("application/json"),
            Resource::new(RECORDING_URI, "recording")
                .with_description("This session's calls and their results, in order")
                .with_mime_type("application/json"),
        ]))
    }

    async fn read_resource(
        &self,
        request: ReadResourceRequestParams,
        _context: RequestContext<RoleServer>,
    ) -> Result<ReadResourceResponse, ErrorData> {
        let value = match request.uri.as_str() {
            MAP_URI => self.motion.map.get().cloned().unwrap_or(Value::Null),
            RECORDING_URI => self.motion.recording_json(),
            other => return Err(ErrorData::resource_not_found(format!("no resource {other:?}"), None)),
        };
        let text = serde_json::to_string_pretty(&value).unwrap_or_default();
        let contents = ResourceContents::text(text, request.uri.clone()).with_mime_type("application/json");
        Ok(ReadResourceResult::new(vec![contents]).into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tools_are_the_planners_with_its_schemas() {
        let tools = mcp_tools();
        let names: Vec<&str> = tools.iter().map(|t| t.name.as_ref()).collect();
        assert_eq!(names, capstan_tools_schema::tool_definitions().iter().map(|t| t.name).collect::<Vec<_>>());
        let pick = tools.iter().find(|t| t.name == "pick").map(|t| Value::Object((*t.input_schema).clone()));
        assert_eq!(pick.as_ref().map(|p| &p["properties"]["target"]["type"]), Some(&json!("string")));
        assert_eq!(pick.as_ref().map(|p| &p["required"]), Some(&json!(["target"])));
    }

    #[test]
    fn only_the_exact_bearer_token_is_let_in() {
        let request = |auth: Option<&str>| {
            let mut b = hyper::Request::builder().uri("/mcp");
            if let Some(a) = auth {
                b = b.header(hyper::header::AUTHORIZATION, a);
            }
            b.body(()).unwrap_or_default()
        };
        assert!(authorized(&request(Some("Bearer s3cret")), "s3cret"));
        for bad in [None, Some("Bearer s3cre"), Some("Bearer s3cret2"), Some("s3cret"), Some("Basic s3cret")] {
            assert!(!authorized(&request(bad), "s3cret"), "{bad:?}");
        }
        assert_eq!(unauthorized().status(), 401);
    }
}
