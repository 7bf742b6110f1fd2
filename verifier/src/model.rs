//! A verifier that asks a VLM, in the style of RUM's: the frames that matter (before the skill,
//! during it, the last), and the check's question (did the robot do X, and is it still true in
//! the last frame). The answer is read by [`parse_yes_no`]; an answer that is neither yes nor no
//! is `Uncertain` and counts as a failure for retrying. The raw text is kept in the judgement.

use std::time::Duration;

use capstan_vlm::provider::{Budget, ChatMessage, ChatProvider, ChatRequest, ModelClient, RetryPolicy};
use serde_json::Value;

use crate::{Check, Evidence, Judgement, Result, Verdict, Verifier, VerifierError, parse_yes_no};

/// Longest verifier answer, tokens (room for a sentence of reasons after the yes or no).
const MAX_ANSWER_TOKENS: u32 = 256;
/// Confidence given to a clear yes or no: a model's word, not the simulator's.
const MODEL_CONFIDENCE: f64 = 0.8;

/// A VLM's judgement, through any [`ChatProvider`].
pub struct ModelVerifier {
    client: ModelClient,
    name: String,
}

impl std::fmt::Debug for ModelVerifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelVerifier").field("name", &self.name).finish()
    }
}

impl ModelVerifier {
    /// A verifier asking `provider`; `seed` makes the retries' jitter repeatable.
    pub fn new(provider: Box<dyn ChatProvider>, retry: RetryPolicy, budget: Budget, seed: u64) -> Self {
        Self {
            name: format!("vlm ({})", provider.name()),
            client: ModelClient::new(provider, "verifier", retry, budget, seed),
        }
    }

    /// Waits between retries with `sleep` instead of the thread sleeping (tests).
    pub fn with_sleep(mut self, sleep: Box<dyn FnMut(Duration) + Send>) -> Self {
        self.client = self.client.with_sleep(sleep);
        self
    }

    /// The request for `check` on `evidence`: each frame there is, labelled, then the question.
    pub fn request(check: &Check, evidence: &Evidence<'_>) -> ChatRequest {
        let mut message = ChatMessage::user(
            "You check the work of a robot arm with a wrist camera. The images are frames from its camera.",
        );
        let frames = [("Before the skill:", evidence.before), ("During the skill:", evidence.during)];
        for (label, frame) in frames {
            if let Some(o) = frame {
                message = message.with_text(label).with_rgb(&o.rgb);
            }
        }
        message = message
            .with_text("The last frame:")
            .with_rgb(&evidence.after.rgb)
            .with_text(&format!("{} Answer \"yes\" or \"no\" first, then one sentence of reasons.", check.question));
        ChatRequest {
            max_output_tokens: Some(MAX_ANSWER_TOKENS),
            temperature: Some(0.0),
            ..ChatRequest::new(vec![message])
        }
    }
}

impl Verifier for ModelVerifier {
    fn name(&self) -> &str {
        &self.name
    }

    fn verify(&mut self, check: &Check, evidence: &Evidence<'_>) -> Result<Judgement> {
        let request = Self::request(check, evidence);
        let response = self
            .client
            .call(&request, &[("check", check.question.clone().into())])
            .map_err(|e| VerifierError::Model(e.to_string()))?;
        let raw = response.message.text();
        let verdict = parse_yes_no(&raw);
        if let Some(last) = self.client.last_exchange_mut() {
            last["verdict"] = serde_json::json!(verdict);
        }
        Ok(Judgement {
            verdict,
            confidence: if verdict == Verdict::Uncertain { 0.0 } else { MODEL_CONFIDENCE },
            rationale: capstan_vlm::excerpt(&raw, 200),
            raw: Some(raw),
        })
    }

    fn take_exchanges(&mut self) -> Vec<Value> {
        self.client.take_exchanges()
    }
}

#[cfg(test)]
mod tests {
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, Observation};
    use capstan_vlm::VlmError;
    use capstan_vlm::provider::ProviderErrorKind;
    use capstan_vlm::replay::ScriptedText;
    use nalgebra::Isometry3;

    use super::*;

    fn obs() -> Observation {
        let depth = DepthImage { depth_m: Image::filled(8, 6, 1.0), convention: DepthConvention::ZDepth };
        Observation::new(
            Image::filled(8, 6, 0),
            depth,
            CameraIntrinsics::iphone_resized(8, 6),
            Isometry3::identity(),
            1.0,
            0.0,
        )
    }

    #[test]
    fn it_shows_before_during_and_last_and_asks_the_question() {
        let o = obs();
        let check = Check::new("pick", "red mug");
        let evidence = Evidence { before: Some(&o), during: Some(&o), after: &o, steps: &[] };
        let request = ModelVerifier::request(&check, &evidence);
        assert_eq!(request.messages[0].image_count(), 3);
        let text = request.messages[0].text();
        assert!(text.contains("Before") && text.contains("During") && text.contains(&check.question), "{text}");
        let only_last = Evidence { before: None, during: None, ..evidence };
        assert_eq!(ModelVerifier::request(&check, &only_last).messages[0].image_count(), 1);
    }

    #[test]
    fn answers_become_verdicts_with_the_raw_text_and_failures_are_errors() {
        let o = obs();
        let check = Check::new("open", "top drawer");
        let evidence = Evidence { before: Some(&o), during: None, after: &o, steps: &[] };
        let timeout = VlmError::Provider {
            provider: "scripted".into(),
            kind: ProviderErrorKind::Timeout,
            message: "slow".into(),
        };
        let answers = vec![Ok("**Yes.** The drawer is open.".into()), Err(timeout), Ok("Maybe".into())];
        let mut v = ModelVerifier::new(Box::new(ScriptedText(answers)), RetryPolicy::default(), Budget::default(), 0)
            .with_sleep(Box::new(|_| {}));
        let j = v.verify(&check, &evidence).unwrap();
        assert_eq!((j.verdict, j.raw.as_deref()), (Verdict::Pass, Some("**Yes.** The drawer is open.")));
        // The timeout is retried; "maybe" is no answer.
        let j = v.verify(&check, &evidence).unwrap();
        assert_eq!(j.verdict, Verdict::Uncertain);
        let ex = v.take_exchanges();
        assert_eq!(ex.len(), 3);
        assert!(ex[1]["error"].is_string() && ex[2]["verdict"] == "uncertain");
        let mut broken =
            ModelVerifier::new(Box::new(ScriptedText(vec![])), RetryPolicy::default(), Budget::new(Some(0), None), 0);
        assert!(matches!(broken.verify(&check, &evidence), Err(VerifierError::Model(_))));
    }
}
