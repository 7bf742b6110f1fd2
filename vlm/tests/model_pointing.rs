//! The VLM pointer end to end over HTTP on 127.0.0.1: for every family, the request carries the
//! camera image and the family's prompt, the server answers in the family's native format, and
//! the pointer turns it into the right pixel of a non-square image; answers that point outside
//! the image, at a hole in the depth, at nothing, or that cannot be read are typed errors, and
//! server faults are retried.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, Observation};
use capstan_vlm::provider::{Budget, ChatProvider, RetryPolicy};
use capstan_vlm::replay::{Reply, gemini_text, openai_text, serve};
use capstan_vlm::{ModelPointer, PointFormat, Pointer, VlmError};
use nalgebra::Isometry3;

const W: u32 = 320;
const H: u32 = 200;
/// The point every answer means: far from the diagonal, so a swapped reading lands far away.
const U: f64 = 250.0;
const V: f64 = 40.0;

fn observation() -> Observation {
    let mut depth = Image::filled(W, H, 0.9);
    // No depth in the bottom-left corner.
    for v in 150..H {
        for u in 0..60 {
            depth.get_mut(u, v).unwrap()[0] = 0.0;
        }
    }
    let depth = DepthImage { depth_m: depth, convention: DepthConvention::ZDepth };
    Observation::new(
        Image::filled(W, H, 120),
        depth,
        CameraIntrinsics::iphone_resized(W, H),
        Isometry3::identity(),
        1.0,
        0.0,
    )
}

/// Each family's native answer for (U, V).
fn native_answer(format: PointFormat) -> String {
    format.answer_for(capstan_robots::Pixel::new(U, V), W, H)
}

fn provider(url: &str, gemini: bool) -> Box<dyn ChatProvider> {
    let timeout = Duration::from_secs(2);
    if gemini {
        Box::new(capstan_vlm::gemini::GeminiProvider::new(url, "er", None, timeout))
    } else {
        Box::new(capstan_vlm::openai::OpenAiProvider::new(url, "vlm", None, timeout))
    }
}

fn pointer(url: &str, format: PointFormat, gemini: bool) -> ModelPointer {
    ModelPointer::new(provider(url, gemini), format, RetryPolicy::default(), Budget::default(), 3)
        .with_sleep(Box::new(|_| {}))
}

#[test]
fn every_family_points_at_the_right_pixel_over_http() {
    let o = observation();
    for format in PointFormat::ALL {
        for gemini in [false, true] {
            let text = native_answer(format);
            let body = if gemini { gemini_text(&text) } else { openai_text(&text) };
            let server = serve(vec![Reply::Http(200, Vec::new(), body)]).unwrap();
            let mut p = pointer(&server.url, format, gemini);
            let px = p.point(&o, "red mug").unwrap_or_else(|e| panic!("{format:?}: {e}"));
            assert!((px.u - U).abs() < 1.0 && (px.v - V).abs() < 1.0, "{format:?} gemini={gemini}: {px:?}");
            // The request showed the image and asked in the family's words.
            let requests = server.requests.lock().unwrap().clone();
            let body = requests[0].1.to_string();
            assert!(body.contains("red mug"), "{format:?}: the prompt names the target");
            let image = if gemini { "inlineData" } else { "data:image/png;base64," };
            assert!(body.contains(image), "{format:?} gemini={gemini}: no image in the request");
            let exchange = &p.take_exchanges()[0];
            assert_eq!(exchange["pixel"][0].as_f64().map(f64::round), Some(U.round()), "{format:?}");
        }
    }
}

#[test]
fn bad_points_are_typed_errors_and_server_faults_are_retried() {
    let o = observation();
    type Expect = fn(&VlmError) -> bool;
    let cases: Vec<(&str, Expect)> = vec![
        // Outside 0..1000.
        ("[{\"point\": [400, 1400]}]", |e| matches!(e, VlmError::UnreadableAnswer { .. })),
        // In the corner without depth.
        ("[{\"point\": [950, 50]}]", |e| matches!(e, VlmError::NoDepth { .. })),
        ("[]", |e| matches!(e, VlmError::NoPoints)),
        ("", |e| matches!(e, VlmError::UnreadableAnswer { .. })),
        ("The mug is on the left.", |e| matches!(e, VlmError::UnreadableAnswer { .. })),
        ("[{\"point\": [1, 1]}, {\"point\": [2, 2]}, {\"point\": [3, 3]}, {\"point\": [4, 4]}]", |e| {
            matches!(e, VlmError::TooManyPoints { count: 4, .. })
        }),
    ];
    for (answer, is_expected) in cases {
        let server = serve(vec![Reply::Http(200, Vec::new(), openai_text(answer))]).unwrap();
        let e = pointer(&server.url, PointFormat::GeminiEr, false).point(&o, "mug").unwrap_err();
        assert!(is_expected(&e), "{answer:?}: {e}");
    }
    // A 500, a 429 with Retry-After, a dropped connection and a truncated answer, then the point.
    let good = openai_text(&native_answer(PointFormat::GeminiEr));
    let replies = vec![
        Reply::Http(500, Vec::new(), "{\"error\": {\"message\": \"overloaded\"}}".into()),
        Reply::Http(429, vec![("retry-after", "0")], "{}".into()),
        Reply::Drop,
        Reply::Http(200, Vec::new(), good[..good.len() / 2].to_string()),
        Reply::Http(200, Vec::new(), good),
    ];
    let server = serve(replies).unwrap();
    let retry = RetryPolicy { max_attempts: 5, ..RetryPolicy::default() };
    let mut p = ModelPointer::new(provider(&server.url, false), PointFormat::GeminiEr, retry, Budget::default(), 3)
        .with_sleep(Box::new(|_| {}));
    let px = p.point(&o, "mug").unwrap();
    assert!((px.u - U).abs() < 1.0, "{px:?}");
    let exchanges = p.take_exchanges();
    assert_eq!(exchanges.len(), 5);
    assert_eq!(exchanges.iter().filter(|e| e["error"].is_string()).count(), 4);
}
