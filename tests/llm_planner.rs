//! The LLM planner's tool-calling loop over a scripted chat model, on the simulated Stretch: a
//! whole coffee mission, a bad call corrected after its error came back, calls of one answer
//! run in order and cut after a failure, and a model that fails ending the episode cleanly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};

use capstan_agent::episode::{EpisodeEnd, EpisodeLog, run_episode};
use capstan_agent::executor::ReasonCode;
use capstan_agent::llm_planner::LlmPlanner;
use capstan_harness::mission::{TrialConfig, trial_executor, vocabulary};
use capstan_sim::mission::SceneFile;
use capstan_vlm::provider::{
    Budget, Capabilities, ChatMessage, ChatProvider, ChatRequest, ChatResponse, FinishReason, ProviderErrorKind,
    RetryPolicy, Role, ToolCall, Usage,
};
use capstan_vlm::{Result, VlmError};

/// One scripted turn: the calls to make (name, arguments as the model writes them), or a failure.
enum Turn {
    Calls(Vec<(&'static str, &'static str)>),
    Fail(ProviderErrorKind),
}

/// A chat model that plays a script and keeps every request it got.
struct ScriptedModel {
    turns: Vec<Turn>,
    requests: Arc<Mutex<Vec<ChatRequest>>>,
    next_id: usize,
}

impl ChatProvider for ScriptedModel {
    fn name(&self) -> &str {
        "scripted-model"
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            vision: false,
            tools: true,
            images_in_tool_results: false,
            json_mode: false,
            max_images: 0,
            max_image_side_px: 0,
        }
    }
    fn chat(&mut self, request: &ChatRequest) -> Result<ChatResponse> {
        self.requests.lock().unwrap().push(request.clone());
        if self.turns.is_empty() {
            return Ok(reply(Vec::new(), "I have nothing more to do."));
        }
        match self.turns.remove(0) {
            Turn::Fail(kind) => {
                Err(VlmError::Provider { provider: "scripted-model".into(), kind, message: "scripted failure".into() })
            }
            Turn::Calls(calls) => {
                let calls = calls
                    .into_iter()
                    .map(|(name, arguments)| {
                        self.next_id += 1;
                        ToolCall {
                            id: format!("call_{}", self.next_id),
                            name: name.into(),
                            arguments: arguments.into(),
                        }
                    })
                    .collect();
                Ok(reply(calls, ""))
            }
        }
    }
}

fn reply(tool_calls: Vec<ToolCall>, text: &str) -> ChatResponse {
    let finish = if tool_calls.is_empty() { FinishReason::Stop } else { FinishReason::ToolCalls };
    ChatResponse {
        message: ChatMessage { role: Role::Assistant, tool_calls, ..ChatMessage::user(text) },
        finish,
        usage: Usage { input_tokens: 100, output_tokens: 20 },
        model: "scripted".into(),
    }
}

fn run(turns: Vec<Turn>, request: &str) -> (EpisodeLog, Vec<ChatRequest>) {
    let (mut executor, _) =
        trial_executor(&SceneFile::builtin("kitchen").unwrap(), 0, &TrialConfig::default()).unwrap();
    let vocab = vocabulary(executor.map());
    let requests = Arc::new(Mutex::new(Vec::new()));
    let model = ScriptedModel { turns, requests: requests.clone(), next_id: 0 };
    let mut planner = LlmPlanner::new(Box::new(model), request, &vocab, RetryPolicy::default(), Budget::default(), 0)
        .with_sleep(Box::new(|_| {}));
    let log = run_episode(&mut executor, &mut planner, &mut |_, _| {});
    let requests = requests.lock().unwrap().clone();
    (log, requests)
}

/// The tool messages of a request, as (call id, content) pairs.
fn tool_results(request: &ChatRequest) -> Vec<(String, String)> {
    request
        .messages
        .iter()
        .filter(|m| m.role == Role::Tool)
        .map(|m| (m.tool_call_id.clone().unwrap(), m.text()))
        .collect()
}

const COFFEE: &str = "get the coffee beans from the cabinet and put them on the table";

#[test]
fn a_model_carries_out_the_coffee_mission_through_tool_calls() {
    let turns = vec![
        Turn::Calls(vec![("open", r#"{"target": "cabinet door"}"#)]),
        Turn::Calls(vec![("pick", r#"{"target": "yellow bag of coffee beans"}"#)]),
        Turn::Calls(vec![("drop", r#"{"place": "table"}"#)]),
        Turn::Calls(vec![("close", r#"{"target": "cabinet door"}"#)]),
        Turn::Calls(vec![("done", r#"{"summary": "the beans are on the table", "success": true}"#)]),
    ];
    let (log, requests) = run(turns, COFFEE);
    let tools: Vec<&str> = log.calls.iter().map(|c| c.tool.as_str()).collect();
    assert_eq!(tools, ["open", "pick", "drop", "close"], "{log:?}");
    assert!(log.calls.iter().all(|c| c.success), "{log:?}");
    assert_eq!((log.end, log.planner_success), (EpisodeEnd::Finished, Some(true)));
    // The model was told the scene's names and offered every tool.
    let first = &requests[0];
    assert!(first.messages[1].text().contains("yellow bag of coffee beans"));
    assert_eq!(first.tools.len(), 7);
    // Each result went back answering its call, with no ground truth in it.
    let last = requests.last().unwrap();
    let results = tool_results(last);
    assert_eq!(results.len(), 4);
    assert_eq!(results[0].0, "call_1");
    for (_, text) in &results {
        assert!(text.contains("\"success\":true") && !text.contains("ground_truth"), "{text}");
    }
}

#[test]
fn a_bad_call_comes_back_as_an_error_the_model_corrects() {
    let turns = vec![
        Turn::Calls(vec![("fly", r#"{"to": "moon"}"#)]),
        Turn::Calls(vec![("open", r#"{"target": 7}"#)]),
        Turn::Calls(vec![("open", r#"{"target": "cabinet door""#)]),
        Turn::Calls(vec![("open", r#"{"target": "cabinet door"}"#)]),
        Turn::Calls(vec![("done", r#"{"summary": "opened", "success": true}"#)]),
    ];
    let (log, requests) = run(turns, "open the cabinet");
    let reasons: Vec<Option<ReasonCode>> = log.calls.iter().map(|c| c.reason).collect();
    assert_eq!(reasons[..3], [Some(ReasonCode::InvalidCall); 3], "{log:?}");
    assert!(log.calls[3].success, "{log:?}");
    let results = tool_results(requests.last().unwrap());
    assert!(results[0].1.contains("fly"), "{results:?}");
    assert!(results[1].1.contains("target"), "{results:?}");
}

#[test]
fn calls_of_one_answer_run_in_order_and_stop_at_a_failure() {
    // Two calls in one answer run one after the other; in the next answer, the pick of a
    // missing object fails and the drop planned on it is not run.
    let turns = vec![
        Turn::Calls(vec![("look", "{}"), ("open", r#"{"target": "cabinet door"}"#)]),
        Turn::Calls(vec![("pick", r#"{"target": "purple elephant"}"#), ("drop", r#"{"place": "table"}"#)]),
        Turn::Calls(vec![("done", r#"{"summary": "could not", "success": false}"#)]),
    ];
    let (log, requests) = run(turns, "open the cabinet and move the elephant");
    let tools: Vec<&str> = log.calls.iter().map(|c| c.tool.as_str()).collect();
    assert_eq!(tools, ["look", "open", "pick"], "{log:?}");
    assert!(!log.calls[2].success);
    let results = tool_results(requests.last().unwrap());
    assert_eq!(results.len(), 4, "{results:?}");
    assert!(results[3].1.contains("not_run"), "{results:?}");
    assert_eq!(log.planner_success, Some(false));
}

#[test]
fn a_model_that_keeps_failing_ends_the_episode_with_its_error() {
    let turns = vec![
        Turn::Fail(ProviderErrorKind::Server { status: 503 }),
        Turn::Calls(vec![("look", "{}")]),
        Turn::Fail(ProviderErrorKind::Auth),
    ];
    let (log, requests) = run(turns, "look around");
    // The 503 was retried; the auth failure ends it.
    assert_eq!(requests.len(), 3);
    assert_eq!(log.calls.len(), 1);
    assert_eq!((log.end, log.planner_success), (EpisodeEnd::Finished, Some(false)));
    assert!(log.summary.contains("scripted failure"), "{}", log.summary);
}

#[test]
fn the_examples_prompt_and_a_required_tool_choice_reach_the_model() {
    use capstan_agent::episode::Planner;
    use capstan_agent::llm_planner::{PlannerPrompt, PlannerToolChoice};
    use capstan_vlm::provider::ToolChoice;
    let (executor, _) = trial_executor(&SceneFile::builtin("kitchen").unwrap(), 0, &TrialConfig::default()).unwrap();
    let requests = Arc::new(Mutex::new(Vec::new()));
    let planner_for = |model: ScriptedModel| {
        LlmPlanner::new(
            Box::new(model),
            COFFEE,
            &vocabulary(executor.map()),
            RetryPolicy::default(),
            Budget::default(),
            0,
        )
    };
    let model =
        ScriptedModel { turns: vec![Turn::Calls(vec![("look", "{}")])], requests: requests.clone(), next_id: 0 };
    let mut planner = planner_for(model).with_prompt(PlannerPrompt::Examples, PlannerToolChoice::Required);
    let _ = planner.next_step(&[]);
    let sent = requests.lock().unwrap()[0].clone();
    assert_eq!(sent.tool_choice, ToolChoice::Required);
    assert!(sent.messages[0].text().contains("Examples of plans"), "{}", sent.messages[0].text());
    // The standard prompt has no examples.
    let model = ScriptedModel { turns: Vec::new(), requests: requests.clone(), next_id: 0 };
    let mut planner = planner_for(model);
    let _ = planner.next_step(&[]);
    let sent = requests.lock().unwrap()[1].clone();
    assert_eq!(sent.tool_choice, ToolChoice::Auto);
    assert!(!sent.messages[0].text().contains("Examples"));
}
