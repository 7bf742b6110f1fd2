//! The request corpus: requests in plain language with the plans a careful robot makes of them
//! (`agent/data/requests.toml`), and a check of the offline planner against it.
//!
//! Each case runs the planner as an episode does: its calls are answered as successful, and a
//! `look` is answered with what the case says the camera shows (`seen`, and `seen_open` for the
//! doors and drawers it shows standing open). The calls it makes, in order, are the plan.

use std::collections::BTreeMap;

use capstan_tools_schema::{ToolCall, parse_tool_call_value};
use serde::Deserialize;

use crate::episode::{OfflinePlanner, Planner, PlannerStep, RawCall};
use crate::executor::{ToolResult, look_message};
use crate::planner::{PlanError, SceneVocabulary};
use crate::{AgentError, Result};

/// The corpus that ships with the planner.
pub const REQUESTS_TOML: &str = include_str!("../data/requests.toml");

/// Most calls a plan may make before the check gives up on it (a planner that never finishes).
const MAX_CALLS: usize = 100;

/// What a scene's map tells the planner.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorpusScene {
    /// Places to put things or drive to.
    pub places: Vec<String>,
    /// Doors and drawers, each with the place it belongs to.
    #[serde(default)]
    pub parts: Vec<(String, String)>,
    /// Objects and the place each is stored at.
    #[serde(default)]
    pub stored: Vec<(String, String)>,
}

impl CorpusScene {
    /// The names the planner may use in this scene.
    pub fn vocabulary(&self) -> SceneVocabulary {
        SceneVocabulary {
            objects: self.stored.iter().map(|(o, _)| o.clone()).collect(),
            articulated: self.parts.iter().map(|(p, _)| p.clone()).collect(),
            places: self.places.clone(),
            object_places: self.stored.clone(),
            part_places: self.parts.clone(),
            seen_open: None,
        }
    }
}

/// One request and what must come of it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorpusCase {
    /// The scene's name.
    pub scene: String,
    /// The request, as a user writes it.
    pub request: String,
    /// The calls expected, in order, without the final `done`.
    #[serde(default)]
    pub plan: Option<Vec<String>>,
    /// The refusal expected instead: its kind.
    #[serde(default)]
    pub refuse: Option<String>,
    /// A phrase the refusal's message must contain.
    #[serde(default)]
    pub naming: Option<String>,
    /// What a `look` reports in view.
    #[serde(default)]
    pub seen: Vec<String>,
    /// The doors and drawers a `look` reports open.
    #[serde(default)]
    pub seen_open: Vec<String>,
}

/// The corpus file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Corpus {
    /// The scenes, by name.
    pub scenes: BTreeMap<String, CorpusScene>,
    /// The cases.
    #[serde(rename = "case")]
    pub cases: Vec<CorpusCase>,
}

impl Corpus {
    /// Reads a corpus; every case must name a scene it defines and say either a plan or a
    /// refusal.
    pub fn from_toml(text: &str) -> Result<Self> {
        let corpus: Corpus =
            toml::from_str(text).map_err(|e| AgentError::InvalidConfig(format!("request corpus: {e}")))?;
        for (i, case) in corpus.cases.iter().enumerate() {
            let what = format!("request corpus case {} ({:?})", i + 1, case.request);
            if !corpus.scenes.contains_key(&case.scene) {
                return Err(AgentError::InvalidConfig(format!("{what}: no scene {:?}", case.scene)));
            }
            if case.plan.is_some() == case.refuse.is_some() {
                return Err(AgentError::InvalidConfig(format!("{what}: say either `plan` or `refuse`")));
            }
        }
        Ok(corpus)
    }

    /// Runs the offline planner on every case.
    pub fn check(&self) -> Vec<CaseOutcome> {
        self.cases.iter().map(|case| check_case(case, &self.scenes[&case.scene])).collect()
    }
}

/// What the planner made of one case.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CaseOutcome {
    /// The request.
    pub request: String,
    /// The scene.
    pub scene: String,
    /// What was expected, in words.
    pub expected: String,
    /// What the planner did, in words.
    pub got: String,
    /// Whether that is what was expected.
    pub right: bool,
}

/// The kind of a refusal, as the corpus names it.
pub fn refusal_kind(e: &PlanError) -> &'static str {
    match e {
        PlanError::Empty => "empty",
        PlanError::UnknownTarget { .. } => "unknown_target",
        PlanError::Ambiguous { .. } => "ambiguous",
        PlanError::NotUnderstood { .. } => "not_understood",
        PlanError::NothingHeld { .. } => "nothing_held",
        PlanError::OneAtATime { .. } => "one_at_a_time",
    }
}

/// A call in the corpus's words ("pick red mug", "move_base turn 1.57").
pub fn call_words(call: &ToolCall) -> String {
    match call {
        ToolCall::Pick(a) => format!("pick {}", a.target),
        ToolCall::Open(a) => format!("open {}", a.target),
        ToolCall::Close(a) => format!("close {}", a.target),
        ToolCall::Drop(a) => a.place.as_ref().map_or_else(|| "drop".to_string(), |p| format!("drop {p}")),
        ToolCall::MoveBase(a) => match (&a.to, a.forward_m, a.turn_rad) {
            (Some(to), _, _) => format!("move_base {to}"),
            (None, Some(f), _) => format!("move_base forward {f}"),
            (None, None, Some(t)) => format!("move_base turn {t:.2}"),
            (None, None, None) => "move_base".into(),
        },
        ToolCall::Look(_) => "look".into(),
        ToolCall::Done(_) => "done".into(),
        other => other.name().to_string(),
    }
}

/// What a `look` answers in a case: the names in view, the open ones marked.
fn look_answer(case: &CorpusCase) -> String {
    let mut seen = case.seen.clone();
    seen.extend(case.seen_open.iter().map(|p| capstan_vlm::describe::mark_open(p)));
    look_message(&seen)
}

fn check_case(case: &CorpusCase, scene: &CorpusScene) -> CaseOutcome {
    let expected = match (&case.plan, &case.refuse) {
        (Some(plan), _) => plan.join(", "),
        (None, Some(kind)) => format!("refuse ({kind}) naming {:?}", case.naming.as_deref().unwrap_or("")),
        (None, None) => String::new(),
    };
    let (got, right) = match run_planner(case, &scene.vocabulary()) {
        Ok(calls) => {
            let got = calls.join(", ");
            let right = case.plan.as_ref().is_some_and(|p| *p == calls);
            (got, right)
        }
        Err(e) => {
            let text = e.to_string();
            let kind = refusal_kind(&e);
            let right = case.refuse.as_deref() == Some(kind)
                && case.naming.as_deref().is_none_or(|n| text.to_lowercase().contains(&n.to_lowercase()));
            (format!("refuse ({kind}): {text}"), right)
        }
    };
    CaseOutcome { request: case.request.clone(), scene: case.scene.clone(), expected, got, right }
}

/// The calls the offline planner makes for a case, without the final `done`, or its refusal.
fn run_planner(case: &CorpusCase, vocabulary: &SceneVocabulary) -> Result<Vec<String>, PlanError> {
    let mut planner = OfflinePlanner::new(&case.request, vocabulary)?;
    let mut history: Vec<ToolResult> = Vec::new();
    let mut calls = Vec::new();
    while calls.len() < MAX_CALLS {
        match planner.next_step(&history) {
            PlannerStep::Call(raw) => {
                let RawCall { tool, arguments } = raw;
                let words = match parse_tool_call_value(&tool, &arguments) {
                    Ok(call) => call_words(&call),
                    Err(e) => format!("invalid call {tool}: {e}"),
                };
                let message = if tool == "look" { look_answer(case) } else { "done".into() };
                history.push(ToolResult {
                    tool,
                    arguments,
                    success: true,
                    reason: None,
                    message,
                    attempts: 1,
                    judgements: Vec::new(),
                    steps: 0,
                });
                calls.push(words);
            }
            PlannerStep::Finished { .. } => {
                if let Some(e) = planner.refusal() {
                    return Err(e.clone());
                }
                break;
            }
        }
    }
    Ok(calls)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_corpus_reads_and_has_at_least_150_requests() {
        let corpus = Corpus::from_toml(REQUESTS_TOML).unwrap();
        assert!(corpus.cases.len() >= 150, "{} cases", corpus.cases.len());
        // The requests written after the parser, to measure it on phrasings it was not built on.
        let unseen = Corpus::from_toml(include_str!("../data/requests_unseen.toml")).unwrap();
        assert!(unseen.cases.len() >= 40, "{} cases", unseen.cases.len());
        let unseen_2 = Corpus::from_toml(include_str!("../data/requests_unseen_2.toml")).unwrap();
        assert!(unseen_2.cases.len() >= 30, "{} cases", unseen_2.cases.len());
    }

    #[test]
    fn the_offline_planner_plans_at_least_95_percent_of_the_corpus_right() {
        let outcomes = Corpus::from_toml(REQUESTS_TOML).unwrap().check();
        let wrong: Vec<&CaseOutcome> = outcomes.iter().filter(|o| !o.right).collect();
        for o in &wrong {
            println!("WRONG [{}] {:?}\n  expected: {}\n  got:      {}", o.scene, o.request, o.expected, o.got);
        }
        let right = outcomes.len() - wrong.len();
        println!("{right} of {} right", outcomes.len());
        assert!(right * 100 >= outcomes.len() * 95, "{right} of {} right", outcomes.len());
    }

    #[test]
    fn a_case_with_neither_plan_nor_refusal_or_an_unknown_scene_is_refused() {
        let scene = "[scenes.s]\nplaces = [\"table\"]\n";
        let neither = format!("{scene}[[case]]\nscene = \"s\"\nrequest = \"go to the table\"\n");
        assert!(Corpus::from_toml(&neither).unwrap_err().to_string().contains("either"));
        let unknown = format!("{scene}[[case]]\nscene = \"t\"\nrequest = \"x\"\nplan = []\n");
        assert!(Corpus::from_toml(&unknown).unwrap_err().to_string().contains("no scene"));
    }
}
