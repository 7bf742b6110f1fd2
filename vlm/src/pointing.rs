//! The pointing answers of VLM families: how to ask each for contact points, how to read its
//! native answer, and how to check the answer against the observation before a skill uses it.
//!
//! Every family answers in its own coordinates (`MODEL_FORMATS.md` in the reference notes):
//! Gemini Robotics-ER `[y, x]` in 0..1000 (y first), Molmo percent tags, Molmo2 `id x y`
//! triples in 0..1000, Moondream 0..1, Qwen2.5-VL absolute pixels. All become [`Pixel`]s of the
//! image the model was shown, in the continuous convention where pixel `i` spans `[i, i + 1)`.

use capstan_robots::{Observation, Pixel};
use serde_json::Value;

use crate::{Result, VlmError};

/// A VLM family's pointing format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointFormat {
    /// Gemini Robotics-ER: `[{"point": [y, x], "label": ...}]` (or `box_2d`), 0..1000, y first,
    /// often inside a markdown code fence.
    GeminiEr,
    /// Molmo (v1): `<point x=".." y="..">` or `<points x1=".." y1=".." ...>`, percent.
    Molmo,
    /// Molmo2: `<points coords="IMAGE ID X Y ID X Y ...">`, 0..1000.
    Molmo2,
    /// Moondream: `{"points": [{"x": .., "y": ..}]}` (or detected `objects`), 0..1.
    Moondream,
    /// Qwen2.5-VL: `[{"point_2d": [x, y]}]` or `[{"bbox_2d": [x1, y1, x2, y2]}]`, pixels.
    Qwen,
}

impl PointFormat {
    /// Every format.
    pub const ALL: [PointFormat; 5] =
        [PointFormat::GeminiEr, PointFormat::Molmo, PointFormat::Molmo2, PointFormat::Moondream, PointFormat::Qwen];

    /// The family's name, as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PointFormat::GeminiEr => "gemini-er",
            PointFormat::Molmo => "molmo",
            PointFormat::Molmo2 => "molmo2",
            PointFormat::Moondream => "moondream",
            PointFormat::Qwen => "qwen",
        }
    }

    /// The format of a family name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// The request for at most `max_points` contact points on `target`, in the family's idiom.
    pub fn prompt(self, target: &str, max_points: usize) -> String {
        match self {
            PointFormat::GeminiEr => format!(
                "Point to where a robot gripper should make contact with the {target}, at most {max_points} point(s). \
                 Answer in JSON: [{{\"point\": [y, x], \"label\": \"{target}\"}}] with coordinates normalised to \
                 0-1000. Answer [] if it is not visible."
            ),
            PointFormat::Molmo | PointFormat::Molmo2 => {
                format!("Point to where a robot gripper should make contact with the {target}.")
            }
            PointFormat::Moondream => target.to_string(),
            PointFormat::Qwen => format!(
                "Locate where a robot gripper should make contact with the {target}, at most {max_points} point(s). \
                 Output JSON: [{{\"point_2d\": [x, y], \"label\": \"{target}\"}}] in pixels."
            ),
        }
    }

    /// The answer the family gives for `pixel` of a `width x height` image, in its native
    /// format: the inverse of [`PointFormat::parse_answer`], for fixtures and local test servers.
    pub fn answer_for(self, pixel: Pixel, width: u32, height: u32) -> String {
        let (x, y) = (pixel.u / f64::from(width), pixel.v / f64::from(height));
        match self {
            PointFormat::GeminiEr => {
                format!("```json\n[{{\"point\": [{:.0}, {:.0}], \"label\": \"target\"}}]\n```", y * 1000.0, x * 1000.0)
            }
            PointFormat::Molmo => {
                format!("<point x=\"{:.1}\" y=\"{:.1}\" alt=\"target\">target</point>", x * 100.0, y * 100.0)
            }
            PointFormat::Molmo2 => {
                format!("<points coords=\"1 1 {:.0} {:.0}\">target</points>", x * 1000.0, y * 1000.0)
            }
            PointFormat::Moondream => format!("{{\"points\": [{{\"x\": {x}, \"y\": {y}}}]}}"),
            PointFormat::Qwen => {
                format!("[{{\"point_2d\": [{:.0}, {:.0}], \"label\": \"target\"}}]", pixel.u, pixel.v)
            }
        }
    }

    /// The points of an answer, as pixels of the `width x height` image the model was shown.
    /// An answer with no points is `Ok(vec![])`; an answer that cannot be read, or a point
    /// outside the family's coordinate range, is an error.
    pub fn parse_answer(self, answer: &str, width: u32, height: u32) -> Result<Vec<Pixel>> {
        let (w, h) = (f64::from(width), f64::from(height));
        let normalised = |pairs: Vec<(f64, f64)>, full: f64| -> Result<Vec<Pixel>> {
            pairs
                .into_iter()
                .map(|(x, y)| {
                    if (0.0..=full).contains(&x) && (0.0..=full).contains(&y) {
                        Ok(Pixel::new(x / full * w, y / full * h))
                    } else {
                        Err(self.bad(answer, &format!("({x}, {y}) is outside 0..{full}")))
                    }
                })
                .collect()
        };
        match self {
            PointFormat::GeminiEr => {
                let items = json_array(&strip_code_fence(answer)).ok_or_else(|| self.bad(answer, "no JSON list"))?;
                let mut pairs = Vec::new();
                for item in &items {
                    if let Some([y, x]) = numbers::<2>(&item["point"]) {
                        pairs.push((x, y));
                    } else if let Some([y0, x0, y1, x1]) = numbers::<4>(&item["box_2d"]) {
                        pairs.push(((x0 + x1) / 2.0, (y0 + y1) / 2.0));
                    } else {
                        return Err(self.bad(answer, "an item has neither \"point\": [y, x] nor \"box_2d\""));
                    }
                }
                normalised(pairs, 1000.0)
            }
            PointFormat::Molmo => normalised(molmo_points(answer).map_err(|why| self.bad(answer, &why))?, 100.0),
            PointFormat::Molmo2 => normalised(molmo2_points(answer).map_err(|why| self.bad(answer, &why))?, 1000.0),
            PointFormat::Moondream => {
                let v: Value = serde_json::from_str(strip_code_fence(answer).trim())
                    .map_err(|e| self.bad(answer, &format!("not JSON: {e}")))?;
                let mut pairs = Vec::new();
                if let Some(points) = v["points"].as_array() {
                    for p in points {
                        pairs.push((
                            p["x"].as_f64().ok_or_else(|| self.bad(answer, "a point has no x"))?,
                            p["y"].as_f64().ok_or_else(|| self.bad(answer, "a point has no y"))?,
                        ));
                    }
                } else if let Some(objects) = v["objects"].as_array() {
                    for o in objects {
                        let c = ["x_min", "y_min", "x_max", "y_max"].map(|k| o[k].as_f64());
                        let [Some(x0), Some(y0), Some(x1), Some(y1)] = c else {
                            return Err(self.bad(answer, "an object lacks x_min, y_min, x_max or y_max"));
                        };
                        pairs.push(((x0 + x1) / 2.0, (y0 + y1) / 2.0));
                    }
                } else {
                    return Err(self.bad(answer, "neither \"points\" nor \"objects\""));
                }
                normalised(pairs, 1.0)
            }
            PointFormat::Qwen => {
                let items = json_array(&strip_code_fence(answer)).ok_or_else(|| self.bad(answer, "no JSON list"))?;
                let mut pixels = Vec::new();
                for item in &items {
                    let (x, y) = if let Some([x, y]) = numbers::<2>(&item["point_2d"]) {
                        (x, y)
                    } else if let Some([x0, y0, x1, y1]) = numbers::<4>(&item["bbox_2d"]) {
                        ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
                    } else {
                        return Err(self.bad(answer, "an item has neither \"point_2d\" nor \"bbox_2d\""));
                    };
                    if !((0.0..=w).contains(&x) && (0.0..=h).contains(&y)) {
                        return Err(self.bad(answer, &format!("({x}, {y}) is outside the {width}x{height} image")));
                    }
                    pixels.push(Pixel::new(x, y));
                }
                Ok(pixels)
            }
        }
    }

    fn bad(self, answer: &str, why: &str) -> VlmError {
        VlmError::UnreadableAnswer { family: self.name(), why: why.to_string(), answer: crate::excerpt(answer, 200) }
    }
}

/// The content of a markdown code fence, if the answer has one; else the answer.
fn strip_code_fence(answer: &str) -> String {
    let Some(start) = answer.find("```") else { return answer.to_string() };
    let body = &answer[start + 3..];
    // Skip the language tag ("json") on the fence's line.
    let body = body.split_once('\n').map_or(body, |(_, rest)| rest);
    body.split("```").next().unwrap_or(body).to_string()
}

/// A JSON list in the text: the text itself, or its first `[` to its last `]`.
fn json_array(text: &str) -> Option<Vec<Value>> {
    let trimmed = text.trim();
    if let Ok(Value::Array(items)) = serde_json::from_str(trimmed) {
        return Some(items);
    }
    let (start, end) = (trimmed.find('[')?, trimmed.rfind(']')?);
    match serde_json::from_str(trimmed.get(start..=end)?) {
        Ok(Value::Array(items)) => Some(items),
        _ => None,
    }
}

/// `N` numbers from a JSON list of exactly `N` numbers.
fn numbers<const N: usize>(v: &Value) -> Option<[f64; N]> {
    let items = v.as_array().filter(|a| a.len() == N)?;
    let mut out = [0.0; N];
    for (o, item) in out.iter_mut().zip(items) {
        *o = item.as_f64()?;
    }
    Some(out)
}

/// The value of `name="..."` in a tag's attributes.
fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(i) = rest.find(name) {
        let before_ok = i == 0 || rest.as_bytes()[i - 1].is_ascii_whitespace();
        let after = &rest[i + name.len()..];
        if before_ok && let Some(value) = after.strip_prefix("=\"") {
            return value.split('"').next();
        }
        rest = &rest[i + name.len()..];
    }
    None
}

/// The tags `<name ...>` in a text, as their attribute strings.
fn tags<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
    let open = format!("<{name} ");
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(&open) {
        let after = &rest[i + open.len()..];
        let end = after.find('>').unwrap_or(after.len());
        out.push(&after[..end]);
        rest = &after[end..];
    }
    out
}

fn number(s: &str) -> std::result::Result<f64, String> {
    s.trim().parse::<f64>().map_err(|_| format!("{s:?} is not a number"))
}

/// Molmo v1: `<point x=".." y="..">` and `<points x1=".." y1=".." x2=".." ...>`, percent.
fn molmo_points(answer: &str) -> std::result::Result<Vec<(f64, f64)>, String> {
    let mut out = Vec::new();
    for tag in tags(answer, "point") {
        match (attribute(tag, "x"), attribute(tag, "y")) {
            (Some(x), Some(y)) => out.push((number(x)?, number(y)?)),
            _ => return Err("a <point> tag lacks x or y".into()),
        }
    }
    for tag in tags(answer, "points") {
        for k in 1.. {
            match (attribute(tag, &format!("x{k}")), attribute(tag, &format!("y{k}"))) {
                (Some(x), Some(y)) => out.push((number(x)?, number(y)?)),
                (None, None) if k > 1 => break,
                _ => return Err(format!("a <points> tag lacks x{k} or y{k}")),
            }
        }
    }
    if out.is_empty() && answer.contains('<') && answer.contains("point") {
        return Err("a point tag could not be read".into());
    }
    Ok(out)
}

/// Molmo2: `<points coords="IMAGE ID X Y ID X Y ...">`, 0..1000; separators may be spaces,
/// commas or semicolons.
fn molmo2_points(answer: &str) -> std::result::Result<Vec<(f64, f64)>, String> {
    let mut out = Vec::new();
    for tag in tags(answer, "points") {
        let coords = attribute(tag, "coords").ok_or("a <points> tag has no coords")?;
        let values: Vec<f64> = coords
            .split(|c: char| c.is_whitespace() || c == ',' || c == ';')
            .filter(|s| !s.is_empty())
            .map(number)
            .collect::<std::result::Result<_, _>>()?;
        let triples = values.get(1..).unwrap_or_default();
        if triples.len() % 3 != 0 {
            return Err(format!("coords {coords:?} is not an image index then id x y triples"));
        }
        out.extend(triples.chunks_exact(3).map(|t| (t[1], t[2])));
    }
    Ok(out)
}

/// Checks a family's points against the observation they were asked about and returns the one
/// to use: at least one and at most `max_points`, the first inside the image on valid depth
/// (within `depth_search_radius_px`). The others are not tried: the model ranked them lower.
pub fn choose_point(
    points: &[Pixel],
    observation: &Observation,
    max_points: usize,
    depth_search_radius_px: u32,
) -> Result<Pixel> {
    let Some(&first) = points.first() else { return Err(VlmError::NoPoints) };
    if points.len() > max_points {
        return Err(VlmError::TooManyPoints { count: points.len(), max: max_points });
    }
    let k = &observation.intrinsics;
    if !k.contains(first) {
        return Err(VlmError::OutsideImage { u: first.u, v: first.v, width: k.width, height: k.height });
    }
    capstan_robots::deproject_pixel_robust(k, &observation.depth, first, depth_search_radius_px, 0.0)
        .map_err(|_| VlmError::NoDepth { u: first.u, v: first.v })?;
    Ok(first)
}

#[cfg(test)]
mod tests {
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image};
    use nalgebra::Isometry3;

    use super::*;

    /// A non-square image and a point far from its diagonal: reading y for x, or pixels for
    /// normalised units, lands far away.
    const W: u32 = 320;
    const H: u32 = 200;
    const U: f64 = 250.0;
    const V: f64 = 40.0;

    /// The point (U, V) as each family writes it.
    fn native_answer(f: PointFormat) -> String {
        f.answer_for(Pixel::new(U, V), W, H)
    }

    #[test]
    fn every_family_reads_an_asymmetric_point_in_a_non_square_image() {
        for f in PointFormat::ALL {
            let points = f.parse_answer(&native_answer(f), W, H).unwrap();
            assert_eq!(points.len(), 1, "{}", f.name());
            let p = points[0];
            assert!((p.u - U).abs() <= 1.0 && (p.v - V).abs() <= 1.0, "{}: ({}, {})", f.name(), p.u, p.v);
            // The swap this test exists to catch would be far off.
            let swapped = Pixel::new(p.v / f64::from(H) * f64::from(W), p.u / f64::from(W) * f64::from(H));
            assert!((swapped.u - U).abs() > 100.0, "{}", f.name());
        }
    }

    #[test]
    fn several_points_boxes_and_empty_answers() {
        let two = PointFormat::Molmo.parse_answer(
            "<points x1=\"10\" y1=\"20\" x2=\"50\" y2=\"50\" alt=\"x\">x</points>",
            100,
            100,
        );
        assert_eq!(two.unwrap(), vec![Pixel::new(10.0, 20.0), Pixel::new(50.0, 50.0)]);
        let boxed = PointFormat::GeminiEr.parse_answer("[{\"box_2d\": [100, 200, 300, 600]}]", 1000, 500).unwrap();
        assert_eq!(boxed, vec![Pixel::new(400.0, 100.0)]);
        let objects = PointFormat::Moondream.parse_answer(
            "{\"objects\": [{\"x_min\": 0.1, \"y_min\": 0.2, \"x_max\": 0.3, \"y_max\": 0.4}]}",
            100,
            100,
        );
        let o = objects.unwrap()[0];
        assert!((o.u - 20.0).abs() < 1e-9 && (o.v - 30.0).abs() < 1e-9);
        assert!(PointFormat::GeminiEr.parse_answer("```json\n[]\n```", 100, 100).unwrap().is_empty());
        assert!(PointFormat::Molmo.parse_answer("There is no mug.", 100, 100).unwrap().is_empty());
        let many = PointFormat::Molmo2.parse_answer("<points coords=\"1;1 100 200;2 300 400\">a</points>", 100, 100);
        assert_eq!(many.unwrap().len(), 2);
    }

    #[test]
    fn garbled_answers_are_clear_errors() {
        let cases = [
            (PointFormat::GeminiEr, "I think it's on the left"),
            (PointFormat::GeminiEr, "[{\"point\": [500]}]"),
            (PointFormat::GeminiEr, "[{\"point\": [500, 1500]}]"),
            (PointFormat::Molmo, "<point x=\"abc\" y=\"3\">"),
            (PointFormat::Molmo, "<point y=\"3\">"),
            (PointFormat::Molmo2, "<points coords=\"1 1 100\">"),
            (PointFormat::Moondream, "{\"points\": [{\"x\": 0.5}]}"),
            (PointFormat::Moondream, "{\"points\": [{\"x\": 2.0, \"y\": 0.5}]}"),
            (PointFormat::Moondream, "{\"points\": "),
            (PointFormat::Qwen, "[{\"point_2d\": [400, 10]}]"),
        ];
        for (f, answer) in cases {
            let e = f.parse_answer(answer, 320, 200).unwrap_err();
            let text = e.to_string();
            assert!(text.contains(f.name()), "{text}");
            assert!(matches!(e, VlmError::UnreadableAnswer { .. }), "{f:?} {answer}: {text}");
        }
    }

    fn observation(depth_m: f32) -> Observation {
        let depth = DepthImage { depth_m: Image::filled(W, H, depth_m), convention: DepthConvention::ZDepth };
        let k = CameraIntrinsics::iphone_resized(W, H);
        Observation::new(Image::filled(W, H, 0), depth, k, Isometry3::identity(), 1.0, 0.0)
    }

    #[test]
    fn a_chosen_point_is_in_the_image_on_valid_depth_and_one_of_few() {
        let obs = observation(0.6);
        let p = Pixel::new(U, V);
        assert_eq!(choose_point(&[p], &obs, 3, 4).unwrap(), p);
        assert!(matches!(choose_point(&[], &obs, 3, 4), Err(VlmError::NoPoints)));
        assert!(matches!(choose_point(&[p; 4], &obs, 3, 4), Err(VlmError::TooManyPoints { count: 4, max: 3 })));
        let outside = Pixel::new(f64::from(W) + 5.0, 10.0);
        assert!(matches!(choose_point(&[outside], &obs, 3, 4), Err(VlmError::OutsideImage { .. })));
        assert!(matches!(choose_point(&[p], &observation(0.0), 3, 4), Err(VlmError::NoDepth { .. })));
    }
}
