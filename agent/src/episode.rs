//! Planners and the episode loop: a planner proposes one raw tool call at a time, the executor
//! validates and runs it, and the typed result goes back to the planner for the next call.
//!
//! The contract is [`Planner`]. Calls travel as a tool name and JSON arguments, exactly as a
//! model sends them, so that a malformed call from an LLM planner (a later issue) reaches the
//! executor's validation and comes back as a field-level error rather than being lost on the way.
//! Two planners live here: [`OfflinePlanner`] (the embedded default, no model, no network) and
//! [`ScriptedPlanner`] (a mission file's fixed list of calls); the model's is
//! [`crate::llm_planner::LlmPlanner`].

use std::time::{Duration, Instant};

use capstan_tools_schema::ToolCall;
use serde::{Deserialize, Serialize};

use crate::executor::{Executor, ReasonCode, ToolResult};
use crate::planner::{PlanError, SceneVocabulary, plan, plan_request};
use crate::recording::Topic;

/// One raw tool call, as a model would send it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RawCall {
    /// Tool name.
    pub tool: String,
    /// Arguments (a JSON object).
    pub arguments: serde_json::Value,
}

impl RawCall {
    /// The raw form of a typed call.
    pub fn from_call(call: &ToolCall) -> Self {
        Self { tool: call.name().to_string(), arguments: crate::executor::call_arguments(call) }
    }
}

/// What a planner does next.
#[derive(Debug, Clone, PartialEq)]
pub enum PlannerStep {
    /// Run this call and report its result.
    Call(RawCall),
    /// The planner is finished; `success` is its own account of the task.
    Finished {
        /// Whether the planner believes the task is done.
        success: bool,
        /// In words.
        summary: String,
    },
}

/// A task planner: sees the results so far, proposes the next call.
pub trait Planner {
    /// A short name for reports ("offline", "script", "gpt-4o").
    fn name(&self) -> &str;
    /// The next step, given every call run so far and its result, in order.
    fn next_step(&mut self, history: &[ToolResult]) -> PlannerStep;
    /// The model requests and responses since the last time asked, for the recording (a
    /// planner without a model has none).
    fn take_exchanges(&mut self) -> Vec<serde_json::Value> {
        Vec::new()
    }
}

/// The offline planner over a fixed plan made at the start from the request.
///
/// Names resolve against what the robot knows: the map's inventory, its doors, drawers and
/// places, and what `look` reports. A request naming something the map does not list starts
/// with a `look`; the plan is made once its answer is in, with what it saw.
///
/// It does not replan otherwise. When a call fails it skips what depended on it: after a
/// failed `pick` the `drop` that would have placed the object; after a failed `open`, the
/// `pick` from behind it and what follows from it, up to the next independent step. A `pick`
/// of something on an open surface that failed because no view showed it (others in front of
/// it) comes back once, with its `drop`, after the rest of the plan: by then what hid it may be
/// gone.
#[derive(Debug, Clone)]
pub struct OfflinePlanner {
    calls: Vec<ToolCall>,
    next: usize,
    /// Set while the plan waits on a `look`: the request and what the map knows.
    pending: Option<(String, SceneVocabulary)>,
    /// Why the plan made after a `look` could not be made.
    refusal: Option<PlanError>,
    /// Unseen picks (with their drops) to try again at the end of the plan.
    deferred: Vec<ToolCall>,
    /// Where in `calls` the picks tried again start, once they are put back in.
    retries_from: Option<usize>,
    /// Failures made good by a pick tried again.
    recovered: usize,
}

impl OfflinePlanner {
    /// Plans `request` against what the robot knows; [`PlanError`] says why not (naming what it
    /// knows of when a target is unknown). An unknown name is looked for first.
    pub fn new(request: &str, vocabulary: &SceneVocabulary) -> Result<Self, PlanError> {
        match plan_request(request, vocabulary) {
            Ok(p) if !p.waits_on_look => Ok(Self::with_calls(p.calls, None)),
            // The look the plan waits on, or one for a name the map does not list.
            Ok(_) | Err(PlanError::UnknownTarget { .. }) => Ok(Self::with_calls(
                vec![ToolCall::Look(capstan_tools_schema::LookArgs {})],
                Some((request.to_string(), vocabulary.clone())),
            )),
            Err(e) => Err(e),
        }
    }

    fn with_calls(calls: Vec<ToolCall>, pending: Option<(String, SceneVocabulary)>) -> Self {
        Self { calls, next: 0, pending, refusal: None, deferred: Vec::new(), retries_from: None, recovered: 0 }
    }

    /// Whether the call at `index` is a pick tried again.
    fn is_retry(&self, index: usize) -> bool {
        self.retries_from.is_some_and(|from| index >= from)
    }

    /// The plan it starts with.
    pub fn plan(&self) -> &[ToolCall] {
        &self.calls
    }

    /// Why it finished without a plan, when the plan it waited on a `look` for could not be made.
    pub fn refusal(&self) -> Option<&PlanError> {
        self.refusal.as_ref()
    }

    /// Makes the plan that waited on a `look`, with the names it reported as objects.
    fn plan_after_look(&mut self, look: &ToolResult) -> Option<PlannerStep> {
        let (request, mut vocabulary) = self.pending.take()?;
        let mut seen_open = Vec::new();
        for reported in crate::executor::seen_in(&look.message) {
            let (name, open) = capstan_vlm::describe::split_open_mark(reported);
            if open {
                seen_open.push(name.to_string());
            }
            let known = vocabulary.objects.iter().chain(&vocabulary.articulated).chain(&vocabulary.places);
            if !known.into_iter().any(|k| k == name) {
                vocabulary.objects.push(name.to_string());
            }
        }
        vocabulary.seen_open = Some(seen_open);
        match plan(&request, &vocabulary) {
            Ok(calls) => {
                self.calls.extend(calls);
                None
            }
            Err(e) => {
                let summary = e.to_string();
                self.refusal = Some(e);
                Some(PlannerStep::Finished { success: false, summary })
            }
        }
    }
}

impl Planner for OfflinePlanner {
    fn name(&self) -> &str {
        "offline"
    }

    fn next_step(&mut self, history: &[ToolResult]) -> PlannerStep {
        if self.pending.is_some()
            && let Some(last) = history.last()
            && let Some(finished) = self.plan_after_look(last)
        {
            return finished;
        }
        if let Some(last) = history.last()
            && self.next > 0
        {
            let index = self.next - 1;
            if last.success && self.is_retry(index) && matches!(self.calls[index], ToolCall::Pick(_)) {
                self.recovered += 1;
            }
            if !last.success {
                // Unseen on an open surface (no `open` before it): try again at the end.
                let failed = self.calls[index].clone();
                let defer = matches!(failed, ToolCall::Pick(_))
                    && last.reason == Some(ReasonCode::NotVisible)
                    && !self.is_retry(index)
                    && !(index > 0 && matches!(self.calls[index - 1], ToolCall::Open(_)));
                if defer {
                    self.deferred.push(failed.clone());
                }
                // Skip the calls that only make sense after the failed one.
                while let Some(call) = self.calls.get(self.next) {
                    let depends = matches!(
                        (&failed, call),
                        (ToolCall::Pick(_) | ToolCall::MoveBase(_), ToolCall::Drop(_))
                            | (ToolCall::Open(_), ToolCall::Pick(_) | ToolCall::Drop(_))
                    );
                    if !depends {
                        break;
                    }
                    if defer {
                        self.deferred.push(call.clone());
                    }
                    self.next += 1;
                }
            }
        }
        // The picks put off go in before the plan ends.
        if !self.deferred.is_empty() && matches!(self.calls.get(self.next), None | Some(ToolCall::Done(_))) {
            self.retries_from = Some(self.next);
            let deferred = std::mem::take(&mut self.deferred);
            self.calls.splice(self.next..self.next, deferred);
        }
        let failures = history.iter().filter(|r| !r.success).count().saturating_sub(self.recovered);
        match self.calls.get(self.next) {
            Some(call) => {
                self.next += 1;
                if let ToolCall::Done(d) = call {
                    return PlannerStep::Finished { success: failures == 0, summary: d.summary.clone() };
                }
                PlannerStep::Call(RawCall::from_call(call))
            }
            None => PlannerStep::Finished {
                success: failures == 0,
                summary: if failures == 0 {
                    "all steps done".into()
                } else {
                    format!("{failures} of {} calls failed", history.len())
                },
            },
        }
    }
}

/// Runs a fixed list of raw calls in order, whatever their results (a mission script).
#[derive(Debug, Clone)]
pub struct ScriptedPlanner {
    calls: Vec<RawCall>,
    next: usize,
}

impl ScriptedPlanner {
    /// A planner that sends `calls` in order.
    pub fn new(calls: Vec<RawCall>) -> Self {
        Self { calls, next: 0 }
    }
}

impl Planner for ScriptedPlanner {
    fn name(&self) -> &str {
        "script"
    }

    fn next_step(&mut self, history: &[ToolResult]) -> PlannerStep {
        match self.calls.get(self.next) {
            Some(call) => {
                self.next += 1;
                PlannerStep::Call(call.clone())
            }
            None => {
                let failures = history.iter().filter(|r| !r.success).count();
                PlannerStep::Finished {
                    success: failures == 0,
                    summary: format!("script finished, {failures} of {} calls failed", history.len()),
                }
            }
        }
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// The planner said it was finished.
    Finished,
    /// The step budget (tool calls) ran out.
    CallBudget,
    /// The wall-clock budget ran out.
    WallBudget,
    /// Stopped by Ctrl-C.
    Cancelled,
}

/// One episode: every call as executed (a [`ToolResult`], or what a scorer made of it), and how
/// it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog<C = ToolResult> {
    /// The planner's name.
    pub planner: String,
    /// Every call with its result, in order.
    pub calls: Vec<C>,
    /// Why it ended.
    pub end: EpisodeEnd,
    /// The planner's own account, when it finished.
    pub planner_success: Option<bool>,
    /// The planner's summary, when it finished.
    pub summary: String,
    /// Wall-clock time, s.
    pub wall_s: f64,
}

impl<C> EpisodeLog<C> {
    /// The same episode with `calls` in place of its calls (a scorer's account of them).
    pub fn with_calls<D>(self, calls: Vec<D>) -> EpisodeLog<D> {
        EpisodeLog {
            planner: self.planner,
            calls,
            end: self.end,
            planner_success: self.planner_success,
            summary: self.summary,
            wall_s: self.wall_s,
        }
    }
}

/// Runs a planner against an executor until it finishes or a budget runs out, calling
/// `after_call` after every call (for stage checks, progress and recording). Calls run strictly
/// one at a time; a cancelled run stops the robot and ends with [`EpisodeEnd::Cancelled`].
pub fn run_episode(
    executor: &mut Executor,
    planner: &mut dyn Planner,
    after_call: &mut dyn FnMut(&mut Executor, &ToolResult),
) -> EpisodeLog {
    let start = Instant::now();
    let (max_calls, wall_budget): (usize, Duration) = (executor.config().max_calls, executor.config().wall_budget);
    let mut calls: Vec<ToolResult> = Vec::new();
    let (end, planner_success, summary) = loop {
        if executor.is_cancelled() {
            executor.stop_robot();
            break (EpisodeEnd::Cancelled, None, "stopped by the user".to_string());
        }
        if calls.len() >= max_calls {
            break (EpisodeEnd::CallBudget, None, format!("the budget of {max_calls} tool calls ran out"));
        }
        if start.elapsed() > wall_budget {
            break (
                EpisodeEnd::WallBudget,
                None,
                format!("the wall-clock budget of {} s ran out", wall_budget.as_secs()),
            );
        }
        let step = planner.next_step(&calls);
        for exchange in planner.take_exchanges() {
            executor.record(Topic::Model, exchange);
        }
        match step {
            PlannerStep::Finished { success, summary } => {
                executor.record(
                    Topic::Planner,
                    serde_json::json!({"planner": planner.name(), "finished": true, "success": success, "summary": summary}),
                );
                break (EpisodeEnd::Finished, Some(success), summary);
            }
            PlannerStep::Call(call) => {
                let raw = serde_json::json!({"tool": call.tool, "arguments": call.arguments, "index": calls.len()});
                executor.record(Topic::Planner, serde_json::json!({"planner": planner.name(), "call": raw.clone()}));
                executor.record(Topic::ToolCall, raw);
                let result = executor.execute_raw(&call.tool, &call.arguments);
                executor.record_result(&result);
                after_call(executor, &result);
                let stopped = result.reason == Some(ReasonCode::Stopped);
                calls.push(result);
                if stopped && executor.is_cancelled() {
                    executor.stop_robot();
                    break (EpisodeEnd::Cancelled, None, "stopped by the user".to_string());
                }
            }
        }
    };
    EpisodeLog {
        planner: planner.name().to_string(),
        calls,
        end,
        planner_success,
        summary,
        wall_s: start.elapsed().as_secs_f64(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(tool: &str, success: bool) -> ToolResult {
        ToolResult {
            tool: tool.into(),
            arguments: serde_json::json!({}),
            success,
            reason: if success { None } else { Some(ReasonCode::AttemptsExhausted) },
            message: String::new(),
            attempts: 1,
            judgements: Vec::new(),
            steps: 0,
        }
    }

    fn vocabulary() -> SceneVocabulary {
        SceneVocabulary {
            objects: vec!["red mug".into(), "blue can".into()],
            articulated: vec!["cabinet door".into()],
            places: vec!["table".into(), "bin".into()],
            object_places: Vec::new(),
            part_places: Vec::new(),
            seen_open: None,
        }
    }

    #[test]
    fn the_offline_planner_skips_the_drop_of_a_failed_pick_and_goes_on() {
        let mut p = OfflinePlanner::new("put all the objects on the table into the bin", &vocabulary()).unwrap();
        let tools: Vec<&str> = p.plan().iter().map(ToolCall::name).collect();
        assert_eq!(&tools[..4], ["pick", "drop", "pick", "drop"]);
        let mut history = Vec::new();
        let PlannerStep::Call(first) = p.next_step(&history) else { panic!("expected a call") };
        assert_eq!(first.tool, "pick");
        history.push(result("pick", false));
        // The drop of the failed pick is skipped: the next call is the other pick.
        let PlannerStep::Call(second) = p.next_step(&history) else { panic!("expected a call") };
        assert_eq!(second.tool, "pick");
        assert_ne!(second.arguments, first.arguments);
        history.push(result("pick", true));
        let PlannerStep::Call(third) = p.next_step(&history) else { panic!("expected a call") };
        assert_eq!(third.tool, "drop");
        history.push(result("drop", true));
        match p.next_step(&history) {
            PlannerStep::Finished { success, .. } => assert!(!success, "one call failed"),
            PlannerStep::Call(c) => panic!("unexpected {c:?}"),
        }
    }

    #[test]
    fn an_unseen_pick_comes_back_once_after_the_rest_of_the_plan() {
        let mut p = OfflinePlanner::new("put all the objects on the table into the bin", &vocabulary()).unwrap();
        let mut unseen = result("pick", false);
        unseen.reason = Some(ReasonCode::NotVisible);
        let mut history = Vec::new();
        let PlannerStep::Call(first) = p.next_step(&history) else { panic!("expected a call") };
        history.push(unseen.clone());
        // The other object first, then the unseen one again with its drop.
        let mut calls = Vec::new();
        for r in [result("pick", true), result("drop", true)] {
            let PlannerStep::Call(c) = p.next_step(&history) else { panic!("expected a call") };
            calls.push(c);
            history.push(r);
        }
        assert_ne!(calls[0].arguments, first.arguments);
        let PlannerStep::Call(again) = p.next_step(&history) else { panic!("expected the pick again") };
        assert_eq!(again, first);
        history.push(result("pick", true));
        let PlannerStep::Call(drop) = p.next_step(&history) else { panic!("expected its drop") };
        assert_eq!(drop.tool, "drop");
        history.push(result("drop", true));
        // Made good: the plan counts as done.
        assert!(matches!(p.next_step(&history), PlannerStep::Finished { success: true, .. }));
        // Unseen a second time, it is not tried a third.
        let mut p = OfflinePlanner::new("put the red mug in the bin", &vocabulary()).unwrap();
        let mut history = Vec::new();
        for _ in 0..2 {
            let PlannerStep::Call(c) = p.next_step(&history) else { panic!("expected a call") };
            assert_eq!(c.tool, "pick");
            history.push(unseen.clone());
        }
        assert!(matches!(p.next_step(&history), PlannerStep::Finished { success: false, .. }));
    }

    #[test]
    fn a_name_the_map_lacks_is_looked_for_and_planned_with_what_look_saw() {
        let mut p = OfflinePlanner::new("pick up the green box and put it in the bin", &vocabulary()).unwrap();
        let PlannerStep::Call(first) = p.next_step(&[]) else { panic!("expected a call") };
        assert_eq!(first.tool, "look");
        let mut seen = result("look", true);
        seen.message = "I see: green box, table".into();
        let PlannerStep::Call(second) = p.next_step(std::slice::from_ref(&seen)) else { panic!("expected a call") };
        assert_eq!((second.tool.as_str(), &second.arguments), ("pick", &serde_json::json!({"target": "green box"})));
        // Not in view either: the planner stops and says what it knows of.
        let mut p = OfflinePlanner::new("pick up the green box", &vocabulary()).unwrap();
        let _ = p.next_step(&[]);
        let mut empty = result("look", true);
        empty.message = "nothing recognisable in view".into();
        match p.next_step(&[empty]) {
            PlannerStep::Finished { success, summary } => {
                assert!(!success && summary.contains("green box") && summary.contains("red mug"), "{summary}");
            }
            PlannerStep::Call(c) => panic!("unexpected {c:?}"),
        }
    }

    #[test]
    fn a_script_runs_every_call_in_order() {
        let calls = vec![
            RawCall { tool: "look".into(), arguments: serde_json::json!({}) },
            RawCall { tool: "fly".into(), arguments: serde_json::json!({"to": "moon"}) },
        ];
        let mut p = ScriptedPlanner::new(calls.clone());
        assert_eq!(p.next_step(&[]), PlannerStep::Call(calls[0].clone()));
        let h = vec![result("look", false)];
        assert_eq!(p.next_step(&h), PlannerStep::Call(calls[1].clone()));
        assert!(matches!(p.next_step(&h), PlannerStep::Finished { success: false, .. }));
    }
}
