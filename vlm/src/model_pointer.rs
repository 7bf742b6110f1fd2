//! A pointer that asks a VLM: the camera image and the family's own prompt go to the model, its
//! native answer is parsed, checked against the observation (inside the image, on valid depth,
//! a sensible count) and becomes the contact pixel.

use std::time::Duration;

use capstan_robots::{Observation, Pixel};
use serde_json::Value;

use crate::describe::{DESCRIBE_PROMPT, parse_description};
use crate::pointing::{PointFormat, choose_point};
use crate::provider::{Budget, ChatMessage, ChatProvider, ChatRequest, ModelClient, RetryPolicy};
use crate::{Pointer, Result};

/// Points asked for.
const POINTS_ASKED: usize = 1;
/// Most points accepted: models often add a second point on the same object; more than this is
/// an answer about something else.
const MAX_POINTS_ACCEPTED: usize = 3;
/// How far from the point valid depth may be, px.
const DEPTH_SEARCH_RADIUS_PX: u32 = 3;
/// Longest pointing answer, tokens.
const MAX_ANSWER_TOKENS: u32 = 512;

/// A VLM's contact points, through any [`ChatProvider`].
pub struct ModelPointer {
    client: ModelClient,
    format: PointFormat,
    name: String,
}

impl std::fmt::Debug for ModelPointer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelPointer").field("name", &self.name).field("format", &self.format).finish()
    }
}

impl ModelPointer {
    /// A pointer asking `provider` in `format`'s idiom; `seed` makes the retries' jitter
    /// repeatable.
    pub fn new(
        provider: Box<dyn ChatProvider>,
        format: PointFormat,
        retry: RetryPolicy,
        budget: Budget,
        seed: u64,
    ) -> Self {
        Self {
            name: format!("{} ({})", format.name(), provider.name()),
            client: ModelClient::new(provider, "pointer", retry, budget, seed),
            format,
        }
    }

    /// Waits between retries with `sleep` instead of the thread sleeping (tests).
    pub fn with_sleep(mut self, sleep: Box<dyn FnMut(Duration) + Send>) -> Self {
        self.client = self.client.with_sleep(sleep);
        self
    }

    /// Model calls and tokens used.
    pub fn budget(&self) -> &Budget {
        self.client.budget()
    }

    /// The request for a contact point on `target` in `observation`'s image.
    pub fn request(&self, observation: &Observation, target: &str) -> ChatRequest {
        let message = ChatMessage::user(&self.format.prompt(target, POINTS_ASKED)).with_rgb(&observation.rgb);
        ChatRequest {
            max_output_tokens: Some(MAX_ANSWER_TOKENS),
            temperature: Some(0.0),
            ..ChatRequest::new(vec![message])
        }
    }
}

impl Pointer for ModelPointer {
    fn name(&self) -> &str {
        &self.name
    }

    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel> {
        let request = self.request(observation, target);
        let response = self.client.call(&request, &[("target", target.into())])?;
        let (width, height) = (observation.rgb.width(), observation.rgb.height());
        let checked = self
            .format
            .parse_answer(&response.message.text(), width, height)
            .and_then(|points| choose_point(&points, observation, MAX_POINTS_ACCEPTED, DEPTH_SEARCH_RADIUS_PX));
        // What became of the answer goes beside it in the recording.
        if let Some(last) = self.client.last_exchange_mut() {
            match &checked {
                Ok(px) => last["pixel"] = serde_json::json!([px.u, px.v]),
                Err(e) => last["rejected"] = e.to_string().into(),
            }
        }
        checked
    }

    fn describe(&mut self, observation: &Observation) -> Result<Vec<String>> {
        let message = ChatMessage::user(DESCRIBE_PROMPT).with_rgb(&observation.rgb);
        let request = ChatRequest {
            max_output_tokens: Some(MAX_ANSWER_TOKENS),
            temperature: Some(0.0),
            ..ChatRequest::new(vec![message])
        };
        let response = self.client.call(&request, &[("query", "describe".into())])?;
        let names = parse_description(&response.message.text());
        if let Some(last) = self.client.last_exchange_mut() {
            match &names {
                Ok(n) => last["names"] = serde_json::json!(n),
                Err(e) => last["rejected"] = e.to_string().into(),
            }
        }
        names
    }

    fn take_exchanges(&mut self) -> Vec<Value> {
        self.client.take_exchanges()
    }
}

#[cfg(test)]
mod tests {
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image};
    use nalgebra::Isometry3;

    use super::*;
    use crate::VlmError;
    use crate::provider::ProviderErrorKind;

    fn observation() -> Observation {
        let (w, h) = (320, 200);
        let mut depth = Image::filled(w, h, 0.8);
        // A hole with no depth around (20, 20), wider than the depth search.
        for v in 0..40 {
            for u in 0..40 {
                if let Some(d) = depth.get_mut(u, v) {
                    d[0] = 0.0;
                }
            }
        }
        let depth = DepthImage { depth_m: depth, convention: DepthConvention::ZDepth };
        Observation::new(
            Image::filled(w, h, 90),
            depth,
            CameraIntrinsics::iphone_resized(w, h),
            Isometry3::identity(),
            1.0,
            0.0,
        )
    }

    fn pointer(answers: Vec<Result<String>>) -> ModelPointer {
        let provider = Box::new(crate::replay::ScriptedText(answers));
        ModelPointer::new(provider, PointFormat::GeminiEr, RetryPolicy::default(), Budget::default(), 1)
            .with_sleep(Box::new(|_| {}))
    }

    #[test]
    fn a_gemini_er_answer_becomes_the_pixel_and_is_recorded() {
        let mut p = pointer(vec![Ok("```json\n[{\"point\": [500, 781], \"label\": \"mug\"}]\n```".into())]);
        let px = p.point(&observation(), "red mug").unwrap();
        assert!((px.u - 0.781 * 320.0).abs() < 1e-9 && (px.v - 100.0).abs() < 1e-9, "{px:?}");
        let ex = p.take_exchanges();
        assert_eq!(ex.len(), 1);
        assert_eq!(
            (ex[0]["role"].as_str(), ex[0]["target"].as_str(), ex[0]["request_images"].as_u64()),
            (Some("pointer"), Some("red mug"), Some(1))
        );
        assert!(ex[0]["pixel"].is_array());
        assert!(p.take_exchanges().is_empty());
    }

    #[test]
    fn bad_answers_are_typed_errors_and_retryable_failures_are_retried() {
        let observation = observation();
        // Outside 0..1000, no depth, nothing, garbled.
        for (answer, check) in [
            ("[{\"point\": [500, 1200]}]", "outside"),
            ("[{\"point\": [100, 62]}]", "depth"),
            ("[]", "no point"),
            ("I think it's the mug on the left", "unreadable"),
        ] {
            let mut p = pointer(vec![Ok(answer.into())]);
            let e = p.point(&observation, "mug").unwrap_err().to_string();
            assert!(e.contains(check), "{answer}: {e}");
            assert!(p.take_exchanges()[0]["rejected"].is_string());
        }
        let busy = VlmError::Provider {
            provider: "scripted".into(),
            kind: ProviderErrorKind::RateLimited { retry_after_s: Some(0.0) },
            message: "429".into(),
        };
        let mut p = pointer(vec![Err(busy), Ok("[{\"point\": [500, 500]}]".into())]);
        assert!(p.point(&observation, "mug").is_ok());
        assert_eq!(p.budget().calls, 2);
    }
}
