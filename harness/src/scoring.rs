//! Scoring beside the robot: the simulator's truth recorded next to what the robot did, without
//! the robot seeing it.
//!
//! - [`ScoredVerifier`] wraps whatever verifier the run uses and notes, at each verdict, whether
//!   the check truly held (into a [`TruthLog`]), for the trial report's false positives and
//!   negatives.
//! - [`TruthAnnotator`] is the recorder's annotator: the truth beside every recorded verdict,
//!   the scene's state after every tool call, where the fingers touch things after every step.

use std::sync::{Arc, Mutex};

use capstan_agent::recording::{Annotator, Topic, stamp};
use capstan_robots::map::MapPlace;
use capstan_sim::truth::{FrameTruth, SceneTruth, TruthHandle};
use capstan_skills::StepEvent;
use capstan_verifier::{Check, Evidence, Judgement, Verdict, Verifier};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::oracles::check_holds;

/// A verdict with the simulator's truth beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredJudgement {
    /// What the verifier said.
    #[serde(flatten)]
    pub judgement: Judgement,
    /// Whether the check truly held when it was judged (`None`: unknown).
    pub ground_truth: Option<bool>,
}

impl ScoredJudgement {
    /// Whether the verdict contradicts the truth (a false positive or negative).
    pub fn is_wrong(&self) -> Option<bool> {
        self.judgement.verdict.is_wrong(self.ground_truth)
    }
}

/// The truth of every verdict of a run, in order. Shared by the [`ScoredVerifier`] that writes it
/// and the report and annotator that read it.
#[derive(Debug, Clone, Default)]
pub struct TruthLog(Arc<Mutex<Vec<Option<bool>>>>);

impl TruthLog {
    fn push(&self, truth: Option<bool>) {
        if let Ok(mut log) = self.0.lock() {
            log.push(truth);
        }
    }

    /// Entry `index` (`None` past the end, or unknown).
    pub fn get(&self, index: usize) -> Option<bool> {
        self.0.lock().ok().and_then(|log| log.get(index).copied().flatten())
    }

    /// Entries so far.
    pub fn len(&self) -> usize {
        self.0.lock().map_or(0, |log| log.len())
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Any verifier, with the truth of each of its verdicts noted in a [`TruthLog`].
pub struct ScoredVerifier {
    inner: Box<dyn Verifier>,
    truth: TruthHandle,
    places: Vec<MapPlace>,
    log: TruthLog,
}

impl std::fmt::Debug for ScoredVerifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScoredVerifier").field("inner", &self.inner.name()).finish()
    }
}

impl ScoredVerifier {
    /// Wraps `inner`; `places` are the scene's (for Drop's check).
    pub fn new(inner: Box<dyn Verifier>, truth: TruthHandle, places: Vec<MapPlace>, log: TruthLog) -> Self {
        Self { inner, truth, places, log }
    }

    fn note(&self, check: &Check) {
        let truth = self.truth.scene().ok().and_then(|scene| check_holds(check, &scene, &self.places));
        self.log.push(truth);
    }
}

impl Verifier for ScoredVerifier {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> capstan_verifier::Result<Judgement> {
        let judged = self.inner.verify(check, evidence);
        if judged.is_ok() {
            self.note(check);
        }
        judged
    }

    fn judge_not_run(&mut self, check: &Check, why: &str) -> Judgement {
        let j = self.inner.judge_not_run(check, why);
        self.note(check);
        j
    }

    fn take_exchanges(&mut self) -> Vec<Value> {
        self.inner.take_exchanges()
    }
}

/// The scene's state as `/sim/ground_truth` records it after a tool call.
pub fn scene_record(after_call: &Value, scene: &SceneTruth) -> Value {
    let objects: Vec<Value> = scene
        .objects
        .iter()
        .map(|o| {
            let (t, q) = (o.world_from_object.translation.vector, o.world_from_object.rotation);
            json!({"name": o.name, "position_m": [t.x, t.y, t.z], "rotation_xyzw": [q.i, q.j, q.k, q.w],
                   "lift_m": o.lift_m, "in_finger_contact": o.in_finger_contact, "in_bin": o.in_bin,
                   "on_table": o.on_table, "on_counter": o.on_counter})
        })
        .collect();
    let parts: Vec<Value> =
        scene.parts.iter().map(|p| json!({"name": p.name, "open_fraction": p.open_fraction})).collect();
    json!({"after_call": after_call, "objects": objects, "parts": parts})
}

/// Where the fingers truly touch things at a step, as `/sim/ground_truth` records it: what
/// hindsight contact labels are measured against.
pub fn finger_contacts_record(frame: &FrameTruth, step: usize) -> Value {
    let contacts: Vec<Value> = frame
        .finger_contacts
        .iter()
        .map(|c| {
            let p = c.point_world;
            json!({"finger": c.finger, "other_id": c.other_id, "on_target": c.on_target,
                   "point_m": {"x": p.x, "y": p.y, "z": p.z}})
        })
        .collect();
    let t = frame.timestamp_s;
    json!({"kind": "finger_contacts", "timestamp": stamp(t), "frame_id": "world", "step": step,
           "target_id": frame.target_id, "contacts": contacts})
}

/// Marks the first touch of the target in each attempt on `/stage` (`"event": "contact"`): the
/// simulator stands in for the person who marks the contact frame of a demonstration, which is
/// how Close demonstrations are labelled.
#[derive(Debug, Default)]
pub struct ContactMarker {
    marked: bool,
}

impl ContactMarker {
    /// The records of a step: its finger contacts, and the contact marker at the first touch.
    pub fn step_records(&mut self, frame: &FrameTruth, step: usize) -> Vec<(Topic, Value)> {
        let mut out = vec![(Topic::GroundTruth, finger_contacts_record(frame, step))];
        if step == 0 {
            self.marked = false;
        }
        if !self.marked && frame.finger_contacts.iter().any(|c| c.on_target) {
            self.marked = true;
            out.push((
                Topic::Stage,
                json!({"event": "contact", "timestamp": stamp(frame.timestamp_s), "step": step,
                       "source": "simulator: the first finger contact with the target"}),
            ));
        }
        out
    }
}

/// The recorder's annotator for a simulated run: the truth beside every verdict (from the run's
/// [`TruthLog`]), the scene after every tool call, the finger contacts after every step.
#[derive(Debug)]
pub struct TruthAnnotator {
    truth: TruthHandle,
    log: TruthLog,
    next_verdict: usize,
    contacts: ContactMarker,
}

impl TruthAnnotator {
    /// An annotator reading `truth`, the verdicts' truths from `log` (from its start).
    pub fn new(truth: TruthHandle, log: TruthLog) -> Self {
        Self { truth, log, next_verdict: 0, contacts: ContactMarker::default() }
    }
}

impl Annotator for TruthAnnotator {
    fn annotate(&mut self, topic: Topic, message: &mut Value) -> Vec<(Topic, Value)> {
        match topic {
            Topic::Verdict => {
                let truth = self.log.get(self.next_verdict);
                self.next_verdict += 1;
                let verdict: Option<Verdict> = serde_json::from_value(message["judgement"]["verdict"].clone()).ok();
                message["judgement"]["ground_truth"] = json!(truth);
                message["wrong"] = json!(verdict.and_then(|v| v.is_wrong(truth)));
                Vec::new()
            }
            Topic::ToolResult => match self.truth.scene() {
                Ok(scene) => vec![(Topic::GroundTruth, scene_record(&message["tool"], &scene))],
                Err(_) => Vec::new(),
            },
            _ => Vec::new(),
        }
    }

    fn after_step(&mut self, event: &StepEvent<'_>) -> Vec<(Topic, Value)> {
        match self.truth.frame_of(event.observation) {
            Ok(frame) => self.contacts.step_records(&frame, event.step),
            Err(_) => Vec::new(),
        }
    }
}
